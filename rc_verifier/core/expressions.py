"""Safe parsing of user expressions into sympy.

Problem files carry dynamics and specs as text. ``sympy.sympify`` would ``eval`` it,
so the text is first checked against a whitelist of Python syntax (names, numbers,
arithmetic, calls of known functions): nothing in a problem file can import or run code.
"""

from __future__ import annotations

import ast
from collections.abc import Iterable, Mapping

import sympy

from .errors import ProblemError

#: Functions a problem file may call, mapped to their sympy implementation.
FUNCTIONS: dict[str, object] = {
    "sin": sympy.sin,
    "cos": sympy.cos,
    "tan": sympy.tan,
    "exp": sympy.exp,
    "log": sympy.log,
    "sqrt": sympy.sqrt,
    "tanh": sympy.tanh,
    "atan": sympy.atan,
    "sinh": sympy.sinh,
    "cosh": sympy.cosh,
    "asin": sympy.asin,
    "acos": sympy.acos,
    "abs": sympy.Abs,
    "Abs": sympy.Abs,
    "sign": sympy.sign,
    "min": sympy.Min,
    "max": sympy.Max,
    "Min": sympy.Min,
    "Max": sympy.Max,
}
CONSTANTS: dict[str, sympy.Expr] = {"pi": sympy.pi, "E": sympy.E}

#: exponents larger than this are refused: exact integer powers could take minutes or gigabytes
MAX_EXPONENT = 64

_ALLOWED_NODES = (
    ast.Expression,
    ast.BinOp,
    ast.UnaryOp,
    ast.Call,
    ast.Name,
    ast.Load,
    ast.Constant,
    ast.Add,
    ast.Sub,
    ast.Mult,
    ast.Div,
    ast.Pow,
    ast.USub,
    ast.UAdd,
)


def parse_expression(text: object, symbols: Mapping[str, sympy.Symbol], where: str) -> sympy.Expr:
    """Parse ``text`` into a sympy expression over ``symbols``; raise ProblemError naming ``where``."""
    if isinstance(text, bool):
        raise ProblemError(f"{where}: expected an expression, got a boolean")
    if isinstance(text, (int, float)):
        return sympy.Float(text) if isinstance(text, float) else sympy.Integer(text)
    if not isinstance(text, str) or not text.strip():
        raise ProblemError(f"{where}: expected an expression string, got {text!r}")
    source = text.replace("^", "**")
    try:
        tree = ast.parse(source, mode="eval")
    except SyntaxError as exc:
        raise ProblemError(f"{where}: cannot parse {text!r}: {exc.msg}") from None
    for node in ast.walk(tree):
        if not isinstance(node, _ALLOWED_NODES):
            raise ProblemError(f"{where}: {type(node).__name__} is not allowed in {text!r}")
        if isinstance(node, ast.Constant) and not isinstance(node.value, (int, float)):
            raise ProblemError(f"{where}: only numeric constants are allowed in {text!r}")
        if isinstance(node, ast.Call):
            if not isinstance(node.func, ast.Name) or node.func.id not in FUNCTIONS:
                name = getattr(node.func, "id", ast.unparse(node.func))
                raise ProblemError(f"{where}: unknown function {name!r} in {text!r}; known: {sorted(FUNCTIONS)}")
            if node.keywords:
                raise ProblemError(f"{where}: keyword arguments are not allowed in {text!r}")
        if isinstance(node, ast.Name) and node.id not in symbols and node.id not in FUNCTIONS and node.id not in CONSTANTS:
            raise ProblemError(f"{where}: unknown name {node.id!r} in {text!r}; known: {sorted(symbols)}")
    try:
        return _build(tree.body, symbols)
    except ProblemError as exc:
        raise ProblemError(f"{where}: {exc}") from None


def _build(node: ast.AST, symbols: Mapping[str, sympy.Symbol]) -> sympy.Expr:
    """Turn a whitelisted AST into sympy without eval."""
    if isinstance(node, ast.Constant):
        value = node.value
        return sympy.Integer(value) if isinstance(value, int) else sympy.Float(value)
    if isinstance(node, ast.Name):
        if node.id in symbols:
            return symbols[node.id]
        return CONSTANTS[node.id]
    if isinstance(node, ast.UnaryOp):
        operand = _build(node.operand, symbols)
        return -operand if isinstance(node.op, ast.USub) else operand
    if isinstance(node, ast.BinOp):
        left, right = _build(node.left, symbols), _build(node.right, symbols)
        if isinstance(node.op, ast.Add):
            return left + right
        if isinstance(node.op, ast.Sub):
            return left - right
        if isinstance(node.op, ast.Mult):
            return left * right
        if isinstance(node.op, ast.Div):
            return left / right
        if right.is_number and (not right.is_finite or abs(float(right)) > MAX_EXPONENT):
            raise ProblemError(f"exponent {right} is too large (at most {MAX_EXPONENT} in absolute value)")
        if left.is_number and right.is_number and abs(float(left)) > 1e6:
            left = sympy.Float(left)
        return left**right
    assert isinstance(node, ast.Call) and isinstance(node.func, ast.Name)
    func = FUNCTIONS[node.func.id]
    return func(*(_build(arg, symbols) for arg in node.args))  # type: ignore[operator]


def make_symbols(names: Iterable[str], kind: str) -> dict[str, sympy.Symbol]:
    """Create real sympy symbols for identifiers, rejecting names that clash with functions."""
    out: dict[str, sympy.Symbol] = {}
    for name in names:
        if not isinstance(name, str) or not name.isidentifier():
            raise ProblemError(f"{kind} name {name!r} is not an identifier")
        if name in FUNCTIONS or name in CONSTANTS:
            raise ProblemError(f"{kind} name {name!r} clashes with a built-in function or constant")
        if name in out:
            raise ProblemError(f"{kind} name {name!r} appears twice")
        out[name] = sympy.Symbol(name, real=True)
    return out
