"""The node's ``region_file``: answer a new input at once when a certified region map already proves it.

A region map (``rc-verifier region --out map.json``, docs/region.md) holds boxes of parameters that
are proven for every value in them and every disturbance in the map's input box. ``RegionGate``
loads such a file once and, for one input of the node — problem, its configuration, ε, controller
parameters, disturbance bounds — returns the verified box that covers it, or None. A hit needs

* the same problem name, and the same problem fingerprint (dynamics, spec, boxes, steps, names:
  ``region.problem_fingerprint``), so a map of another problem file with the same name never answers;
* the same ε as the map's (a proof by reach does not depend on it, but a VERIFIED status is reported
  at an ε, and the node's status must say what the map proved);
* every swept parameter inside the box (closed), every other parameter present and equal to the map's
  fixed value, no parameter the map does not know;
* the disturbance box inside the map's (a proof for every disturbance in a larger box covers it).

Only verified boxes answer (a falsified box's witness is for one point; the node's fresh run finds its
own). The node should still run its usual fresh verification to confirm. Despite its folder, this
module imports no ROS: the node imports it, tests run it without rclpy.
"""

from __future__ import annotations

import json
import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from ..core.errors import InputError
from ..core.region import KIND, REGION_SCHEMA_VERSION, VERDICTS, lookup, problem_fingerprint


class RegionMapError(InputError):
    """The region file cannot be read or is not a region map of this version."""


@dataclass(frozen=True)
class GateHit:
    """A verified box of the map that covers the input."""

    file: str
    box: dict[str, Any]

    @property
    def path(self) -> str:
        return str(self.box.get("path", ""))

    def detail(self) -> str:
        """One line for the status detail: the box and the map it comes from."""
        params = ", ".join(f"{k} in [{lo:.6g}, {hi:.6g}]" for k, (lo, hi) in self.box["params"].items())
        method = self.box.get("method") or "the map's method"
        return f"verified box {self.path or 'root'!r} ({params}, proof by {method}) from region map {self.file}"


def _fail(path: str, why: str) -> RegionMapError:
    return RegionMapError(f"region_file {path}: {why}")


def _interval(value: Any) -> bool:
    return (isinstance(value, (list, tuple)) and len(value) == 2
            and all(isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v) for v in value)
            and value[0] <= value[1])


def _check(region: Any, path: str) -> dict[str, Any]:
    """The map itself, after checking what the gate relies on (one line naming the first problem found)."""
    if not isinstance(region, dict) or region.get("kind") != KIND:
        raise _fail(path, f"not a region map (expected kind {KIND!r})")
    if region.get("schema_version") != REGION_SCHEMA_VERSION:
        raise _fail(path, f"schema_version {region.get('schema_version')!r}, this version reads {REGION_SCHEMA_VERSION}")
    for key, kind in (("problem", str), ("problem_fingerprint", str), ("ranges", dict), ("inputs", dict), ("boxes", list)):
        if not isinstance(region.get(key), kind):
            raise _fail(path, f"missing or malformed {key!r} (recompute the map with this version of rc-verifier region)")
    if not isinstance(region.get("fixed_params", {}), dict):
        raise _fail(path, "malformed 'fixed_params'")
    eps = region.get("eps")
    if not (isinstance(eps, (int, float)) and not isinstance(eps, bool) and math.isfinite(eps) and eps > 0):
        raise _fail(path, f"eps must be a number > 0, got {eps!r}")
    for name, group in (("ranges", region["ranges"]), ("inputs", region["inputs"])):
        for k, v in group.items():
            if not _interval(v):
                raise _fail(path, f"{name}[{k!r}] must be [lo, hi] with lo <= hi, got {v!r}")
    for i, box in enumerate(region["boxes"]):
        if not isinstance(box, dict) or box.get("verdict") not in VERDICTS or not isinstance(box.get("params"), dict):
            raise _fail(path, f"box {i} is malformed (needs params and a verdict in {VERDICTS})")
        if set(box["params"]) != set(region["ranges"]) or not all(_interval(v) for v in box["params"].values()):
            raise _fail(path, f"box {i}: params must give [lo, hi] for exactly the swept parameters {sorted(region['ranges'])}")
    return region


class RegionGate:
    """A region map, loaded and checked once; ``lookup`` answers each new input without reading the file again."""

    def __init__(self, path: str | Path) -> None:
        self.file = str(path)
        try:
            text = Path(path).read_text(encoding="utf-8")
        except OSError as exc:
            raise _fail(self.file, f"cannot read it ({exc.strerror or type(exc).__name__})") from None
        except UnicodeDecodeError:  # a binary file: not OSError, and it would have reached the node's configure
            raise _fail(self.file, "not JSON (not UTF-8 text)") from None
        try:
            data = json.loads(text)
        except RecursionError:
            raise _fail(self.file, "not JSON (nested too deeply)") from None
        except ValueError as exc:
            raise _fail(self.file, f"not JSON ({str(exc).splitlines()[0]})") from None
        self.region = _check(data, self.file)
        self.verified = sum(1 for b in self.region["boxes"] if b["verdict"] == "verified")

    @property
    def problem(self) -> str:
        return str(self.region["problem"])

    def lookup(self, problem_name: str, config: Mapping[str, Any] | None, eps: float | None,
               params: Mapping[str, float], inputs: Mapping[str, Sequence[float]]) -> GateHit | None:
        """The verified box covering this input, or None (then the node verifies as it always does).

        ``config``: the node's problem file (``Problem.config``); without one the fingerprint cannot be
        compared and nothing is answered. ``params``: every parameter of the problem, by name.
        ``inputs``: the disturbance bounds, {name: [lo, hi]}.
        """
        region = self.region
        if problem_name != region["problem"] or config is None:
            return None
        try:
            if problem_fingerprint(config) != region["problem_fingerprint"]:
                return None
            if eps is None or float(eps) != float(region["eps"]):
                return None
            fixed = region.get("fixed_params") or {}
            if any(k not in params or float(params[k]) != float(v) for k, v in fixed.items()):
                return None
        except (TypeError, ValueError, AttributeError):
            return None
        box = lookup(region, params, inputs, problem_name, eps)
        if box is None or box.get("verdict") != "verified":
            return None
        return GateHit(self.file, box)


__all__ = ["GateHit", "RegionGate", "RegionMapError"]
