"""Safe parsing of user expressions into sympy.

Problem files carry dynamics and specs as text. ``sympy.sympify`` would ``eval`` it, so the
text is parsed here by a small recursive-descent parser over Python's tokens that knows only
names, numbers, ``+ - * / ** ^``, parentheses and calls of known functions: nothing in a
problem file can import or run code.

Hostile text must give one line naming the limit or the reason, never a traceback, so the
parser bounds its own work before anything can blow up: the text length, the number of
nodes (a chain ``a + b + c`` is a loop, not a recursion), and the nesting depth (each
parenthesis, call, unary sign and exponent is one level), all checked as it goes. Values
that would make the engine compute with ``inf`` or ``nan`` (``1e400``, ``1/0``, ``max()``)
are refused here too.
"""

from __future__ import annotations

import ast
import io
import math
import tokenize
from collections.abc import Iterable, Mapping
from dataclasses import dataclass

import numpy as np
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
#: How many arguments each function takes: (at least, at most); None is unbounded.
ARITY: dict[str, tuple[int, int | None]] = {
    **{name: (1, 1) for name in FUNCTIONS},
    "log": (1, 2),  # log(x, base)
    **{name: (1, None) for name in ("min", "max", "Min", "Max")},
}
CONSTANTS: dict[str, sympy.Expr] = {"pi": sympy.pi, "E": sympy.E}

#: exponents larger than this are refused: exact integer powers could take minutes or gigabytes
MAX_EXPONENT = 64
#: longest expression text; a 10,000-node expression is well under this
MAX_EXPRESSION_CHARS = 100_000
#: most nodes (names, numbers, operators, calls) in one expression: each costs sympy work,
#: derivatives and interval enclosures, and the built-in problems use under 50
MAX_EXPRESSION_NODES = 10_000
#: most nodes in all the expressions of one problem together (see ExpressionBudget)
MAX_PROBLEM_NODES = 50_000
#: deepest nesting (parentheses, calls, unary signs, exponents): sympy, its printers and the
#: interval compiler recurse a few Python frames per level, so this stays far below the
#: interpreter's recursion limit (1000)
MAX_NESTING_DEPTH = 100
#: largest estimated size of one derivative of an expression: the sound Lipschitz bounds
#: need the symbolic Jacobian, and a product of k distinct factors has a derivative of about
#: k times its size (1,000 factors, within MAX_EXPRESSION_NODES, would take sympy minutes)
MAX_DERIVATIVE_NODES = 100_000
#: chains longer than this are built in one sympy call (Add(*terms)); shorter ones
#: operation by operation, exactly as Python's operators would (the built-in problems)
_FOLD_LIMIT = 16

_SKIP = {tokenize.NL, tokenize.NEWLINE, tokenize.COMMENT, tokenize.INDENT, tokenize.DEDENT, tokenize.ENDMARKER}


def shorten(text: str, limit: int = 80) -> str:
    """Text for an error message: a megabyte of input is not echoed back."""
    return text if len(text) <= limit else f"{text[:limit]}… ({len(text):,} characters)"


def shorten_path(path: str, limit: int = 100) -> str:
    """A key path for an error message: ``spec.all[0].all[0]…all[0].always`` keeps both ends."""
    if len(path) <= limit:
        return path
    half = limit // 2
    return f"{path[:half]}…{path[-half:]}"


@dataclass
class ExpressionBudget:
    """Nodes left for the expressions of one problem (MAX_PROBLEM_NODES in all)."""

    limit: int = MAX_PROBLEM_NODES
    used: int = 0

    def charge(self, nodes: int, where: str) -> None:
        self.used += nodes
        if self.used > self.limit:
            raise ProblemError(
                f"{where}: the problem's expressions exceed the size limit of {self.limit:,} nodes in all "
                "(MAX_PROBLEM_NODES)"
            )


class _Parser:
    """Recursive descent over tokens, with Python's precedence and associativity.

    expr := term (('+'|'-') term)*;  term := factor (('*'|'/') factor)*;
    factor := ('+'|'-') factor | power;  power := atom ['**' factor];
    atom := NUMBER | NAME | NAME '(' expr (',' expr)* ')' | '(' expr ')'.
    Recursion happens only where the text nests, and the depth is checked first.
    """

    def __init__(self, text: str, symbols: Mapping[str, sympy.Symbol]) -> None:
        self.text = text
        self.symbols = symbols
        self.tokens: list[tokenize.TokenInfo] = []
        self.pos = 0
        self.depth = 0
        self.nodes = 0
        self._tokenize(text.replace("^", "**"))

    # -- tokens

    def _tokenize(self, source: str) -> None:
        """Python's tokenizer (iterative, linear); stops as soon as the node limit is passed."""
        try:
            for tok in tokenize.generate_tokens(io.StringIO(source).readline):
                if tok.type in _SKIP:
                    continue
                if tok.type == tokenize.STRING or tok.type == getattr(tokenize, "FSTRING_START", -1):
                    raise self.error("only numeric constants are allowed")
                if tok.type == tokenize.ERRORTOKEN and not tok.string.isspace():
                    raise self.error(f"unexpected character {tok.string!r}")
                if tok.type == tokenize.ERRORTOKEN:
                    continue
                self.tokens.append(tok)
                if len(self.tokens) > 2 * MAX_EXPRESSION_NODES + 2:
                    raise self._too_big()
        except (tokenize.TokenError, SyntaxError) as exc:  # unbalanced brackets, bad characters
            reason = exc.args[0] if exc.args else type(exc).__name__
            if "EOF" in str(reason):
                reason = "unbalanced parentheses"
            raise self.error(f"cannot parse: {reason}") from None

    def error(self, reason: str) -> ProblemError:
        return ProblemError(f"{reason} in {shorten(self.text)!r}")

    def _too_big(self) -> ProblemError:
        return self.error(f"expression exceeds the size limit of {MAX_EXPRESSION_NODES:,} nodes (MAX_EXPRESSION_NODES)")

    def peek(self) -> str | None:
        return self.tokens[self.pos].string if self.pos < len(self.tokens) else None

    def take(self) -> tokenize.TokenInfo:
        if self.pos >= len(self.tokens):
            raise self.error("cannot parse: the expression ends too early")
        tok = self.tokens[self.pos]
        self.pos += 1
        return tok

    def expect(self, string: str) -> None:
        tok = self.take() if self.pos < len(self.tokens) else None
        if tok is None or tok.string != string:
            found = "the end" if tok is None else repr(tok.string)
            raise self.error(f"cannot parse: expected {string!r}, found {found}")

    def count(self) -> None:
        self.nodes += 1
        if self.nodes > MAX_EXPRESSION_NODES:
            raise self._too_big()

    def enter(self) -> None:
        self.depth += 1
        if self.depth > MAX_NESTING_DEPTH:
            raise self.error(
                f"expression nests deeper than the limit of {MAX_NESTING_DEPTH} levels "
                "(parentheses, calls, unary signs, exponents; MAX_NESTING_DEPTH)"
            )

    # -- grammar

    def parse(self) -> sympy.Expr:
        if not self.tokens:
            raise self.error("cannot parse: empty expression")
        expr = self.expr()
        if self.pos < len(self.tokens):
            tok = self.tokens[self.pos]
            raise self.error(f"cannot parse: unexpected {tok.string!r} at column {tok.start[1] + 1}")
        return expr

    def expr(self) -> sympy.Expr:
        terms = [self.term()]
        while self.peek() in ("+", "-"):
            negate = self.take().string == "-"
            self.count()
            term = self.term()
            terms.append(-term if negate else term)
        if len(terms) > _FOLD_LIMIT:
            return sympy.Add(*terms)
        out = terms[0]
        for term in terms[1:]:
            out = out + term
        return out

    def term(self) -> sympy.Expr:
        factors: list[tuple[bool, sympy.Expr]] = [(False, self.factor())]
        while self.peek() in ("*", "/"):
            divide = self.take().string == "/"
            self.count()
            factors.append((divide, self.factor()))
        if len(factors) > _FOLD_LIMIT:
            return sympy.Mul(*(sympy.Pow(f, -1) if d else f for d, f in factors))
        out = factors[0][1]
        for divide, factor in factors[1:]:
            out = out / factor if divide else out * factor
        return out

    def factor(self) -> sympy.Expr:
        signs = []
        while self.peek() in ("+", "-"):  # a run of unary signs: a loop, each sign one level
            signs.append(self.take().string)
            self.count()
            self.enter()
        out = self.power()
        for sign in reversed(signs):
            if sign == "-":
                out = -out
        self.depth -= len(signs)
        return out

    def power(self) -> sympy.Expr:
        base = self.atom()
        if self.peek() != "**":
            return base
        self.take()
        self.count()
        self.enter()
        exponent = self.factor()
        self.depth -= 1
        try:
            return _power(base, exponent)
        except ProblemError as exc:
            raise self.error(str(exc)) from None

    def atom(self) -> sympy.Expr:
        tok = self.take()
        self.count()
        if tok.type == tokenize.NUMBER:
            try:
                return _number_literal(tok.string)
            except ProblemError as exc:
                raise self.error(str(exc)) from None
        if tok.string == "(":
            self.enter()
            out = self.expr()
            self.expect(")")
            self.depth -= 1
            return out
        if tok.type != tokenize.NAME:
            raise self.error(f"cannot parse: unexpected {tok.string!r} at column {tok.start[1] + 1}")
        name = tok.string
        if self.peek() == ".":
            while self.peek() == ".":
                self.take()
                name += "." + self.take().string
            if self.peek() != "(":
                raise self.error(f"attribute access {name!r} is not allowed")
        if self.peek() == "(":
            return self.call(name)
        if name in self.symbols:
            return self.symbols[name]
        if name in CONSTANTS:
            return CONSTANTS[name]
        if name in FUNCTIONS:
            raise self.error(f"{name!r} is a function: call it as {name}(...)")
        raise self.error(f"unknown name {name!r}; known: {sorted(self.symbols)}")

    def call(self, name: str) -> sympy.Expr:
        if name not in FUNCTIONS:
            raise self.error(f"unknown function {name!r}; known: {sorted(FUNCTIONS)}")
        self.take()  # (
        self.enter()
        args: list[sympy.Expr] = []
        if self.peek() != ")":
            args.append(self.expr())
            while self.peek() == ",":
                self.take()
                if self.peek() == ")":
                    break
                args.append(self.expr())
        if self.peek() == "=":
            raise self.error("keyword arguments are not allowed")
        self.expect(")")
        self.depth -= 1
        least, most = ARITY[name]
        if len(args) < least or (most is not None and len(args) > most):
            wanted = f"{least}" if least == most else f"at least {least}" if most is None else f"{least} to {most}"
            noun = "argument" if wanted.endswith(" 1") or wanted == "1" else "arguments"
            raise self.error(f"{name}() takes {wanted} {noun}, got {len(args)}")
        return FUNCTIONS[name](*args)  # type: ignore[operator]


def _number_literal(text: str) -> sympy.Expr:
    """A number token: a finite double or an exact integer within the double range."""
    if len(text) > 400 and not any(c in text for c in ".eEjJ"):
        raise ProblemError(f"the literal {shorten(text, 20)} overflows a double (at most ~1.8e308)")
    try:
        value = ast.literal_eval(text)  # one NUMBER token: no recursion, nothing to run
    except (ValueError, SyntaxError):
        raise ProblemError(f"cannot read the number {shorten(text, 20)!r}") from None
    if isinstance(value, complex):
        raise ProblemError(f"complex literal {text!r} is not allowed")
    if isinstance(value, float):
        if not math.isfinite(value):
            raise ProblemError(f"the literal {text} is not a finite double")
        return sympy.Float(value)
    if abs(value) > np.finfo(np.float64).max:
        raise ProblemError(f"the literal {shorten(text, 20)} overflows a double (at most ~1.8e308)")
    return sympy.Integer(value)


def _power(left: sympy.Expr, right: sympy.Expr) -> sympy.Expr:
    """left**right, refusing exponents that would make sympy compute for minutes."""
    if right.is_number:
        if right.is_real is not True or right.is_finite is not True:
            raise ProblemError(f"exponent {right} is not a finite real number")
        if abs(float(right)) > MAX_EXPONENT:
            raise ProblemError(f"exponent {right} is too large (at most {MAX_EXPONENT} in absolute value)")
    if left.is_number and right.is_number and left.is_real and abs(float(left)) > 1e6:
        left = sympy.Float(left)
    return left**right


_NOT_FINITE = {sympy.zoo: "division by zero (zoo)", sympy.nan: "an undefined value (nan)",
               sympy.oo: "infinity", -sympy.oo: "minus infinity"}


def check_finite(expr: sympy.Expr) -> None:
    """Refuse an expression that holds zoo, nan, ±oo, a complex unit or a constant that overflows.

    Walked with an explicit stack (never recursion); each maximal constant subexpression is
    enclosed by interval arithmetic once, so exp(1000) and asin(2) are caught here.
    """
    from .interval import IntervalFunction  # interval imports errors only; no cycle

    stack = [expr]
    while stack:
        node = stack.pop()
        if node in _NOT_FINITE:
            raise ProblemError(f"the expression evaluates to {_NOT_FINITE[node]}")
        if node is sympy.I or (isinstance(node, sympy.Number) and not node.is_real):
            raise ProblemError("the expression has a complex value")
        if isinstance(node, sympy.Number):
            try:
                finite = math.isfinite(float(node))
            except (OverflowError, TypeError, ValueError):
                finite = False
            if not finite:
                raise ProblemError(f"the constant {shorten(str(node), 30)} overflows a double")
            continue
        if node.is_Atom:
            continue
        if not node.free_symbols and not isinstance(node, sympy.NumberSymbol):
            try:
                lo, hi = IntervalFunction([node], [])(np.zeros((0, 1)), np.zeros((0, 1)))
            except ProblemError as exc:
                raise ProblemError(f"the constant {shorten(sympy.sstr(node), 60)} is not a finite real number ({exc})") from None
            if not (np.isfinite(lo).all() and np.isfinite(hi).all()):
                raise ProblemError(f"the constant {shorten(sympy.sstr(node), 60)} overflows a double")
            continue
        stack.extend(node.args)


def derivative_size(expr: sympy.Expr) -> int:
    """An estimate (from above, for trees) of the node count of d expr / d v for any variable v.

    Post-order over an explicit stack: a product's derivative repeats the product once per
    factor (Σ_i (S - s_i + d_i)), a sum's is the sum of its terms', and any other node's is its
    arguments' plus a copy of them (the chain rule). Constants count 0.
    """
    size: dict[int, int] = {}
    deriv: dict[int, int] = {}
    stack: list[tuple[sympy.Basic, bool]] = [(expr, False)]
    while stack:
        node, ready = stack.pop()
        key = id(node)
        if key in size:
            continue
        if not node.args:
            size[key], deriv[key] = 1, (1 if node.free_symbols else 0)
            continue
        if not ready:
            stack.append((node, True))
            stack.extend((a, False) for a in node.args if id(a) not in size)
            continue
        sizes = [size[id(a)] for a in node.args]
        derivs = [deriv[id(a)] for a in node.args]
        total = 1 + sum(sizes)
        if not node.free_symbols:
            d = 0
        elif isinstance(node, sympy.Add):
            d = sum(derivs)
        elif isinstance(node, sympy.Mul):
            d = sum(total - s + dv for s, dv in zip(sizes, derivs) if dv)
        else:
            d = total + sum(derivs)
        size[key], deriv[key] = total, d
    return deriv[id(expr)]


def parse_expression(
    text: object, symbols: Mapping[str, sympy.Symbol], where: str, budget: ExpressionBudget | None = None
) -> sympy.Expr:
    """Parse ``text`` into a sympy expression over ``symbols``; raise ProblemError naming ``where``.

    ``budget`` (one per problem) caps the nodes of all its expressions together.
    """
    if isinstance(text, bool):
        raise ProblemError(f"{where}: expected an expression, got a boolean")
    if isinstance(text, (int, float)):
        if isinstance(text, float) and not math.isfinite(text):
            raise ProblemError(f"{where}: {text} is not a finite number")
        if isinstance(text, int) and abs(text) > np.finfo(np.float64).max:
            raise ProblemError(f"{where}: {shorten(str(text), 20)} overflows a double")
        if budget is not None:
            budget.charge(1, where)
        return sympy.Float(text) if isinstance(text, float) else sympy.Integer(text)
    if not isinstance(text, str) or not text.strip():
        raise ProblemError(f"{where}: expected an expression string, got {shorten(repr(text))}")
    if len(text) > MAX_EXPRESSION_CHARS:
        raise ProblemError(
            f"{where}: expression of {len(text):,} characters exceeds the limit of {MAX_EXPRESSION_CHARS:,} "
            "(MAX_EXPRESSION_CHARS)"
        )
    try:
        parser = _Parser(text, symbols)
        expr = parser.parse()
    except ProblemError as exc:
        raise ProblemError(f"{where}: {exc}") from None
    except RecursionError:  # a safety net: the depth limit should make this unreachable
        raise ProblemError(f"{where}: expression {shorten(text)!r} nests too deeply for sympy") from None
    try:
        check_finite(expr)
    except ProblemError as exc:
        raise ProblemError(f"{where}: {shorten(text)!r}: {exc}") from None
    estimate = derivative_size(expr)
    if estimate > MAX_DERIVATIVE_NODES:
        raise ProblemError(
            f"{where}: {shorten(text)!r}: its derivative would have about {estimate:,} nodes, over the limit of "
            f"{MAX_DERIVATIVE_NODES:,} (MAX_DERIVATIVE_NODES; the sound bounds need the Jacobian): "
            "a product of many distinct factors is the usual cause"
        )
    if budget is not None:
        budget.charge(parser.nodes, where)
    return expr


def make_symbols(names: Iterable[str], kind: str) -> dict[str, sympy.Symbol]:
    """Create real sympy symbols for identifiers, rejecting names that clash with functions."""
    out: dict[str, sympy.Symbol] = {}
    for name in names:
        if not isinstance(name, str) or not name.isidentifier():
            raise ProblemError(f"{kind} name {shorten(repr(name))} is not an identifier")
        if name in FUNCTIONS or name in CONSTANTS:
            raise ProblemError(f"{kind} name {name!r} clashes with a built-in function or constant")
        if name in out:
            raise ProblemError(f"{kind} name {name!r} appears twice")
        out[name] = sympy.Symbol(name, real=True)
    return out
