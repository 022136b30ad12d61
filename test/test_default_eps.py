"""A problem that names no ε still gets an answer: ε is 10 % of its spec's scale, and the result says so.

The spec's scale is the least, over the spec's predicates, of its largest value over X (by interval
arithmetic, so never too small); the CLI, verify(), the node's parameter, replay and region all take it.
"""

from __future__ import annotations

import copy
import json
from typing import Any

import pytest
from test_problem_file import BASE

from rc_verifier.cli import main
from rc_verifier.core.problem_file import problem_from_config
from rc_verifier.core.result import Verdict, VerificationResult
from rc_verifier.core.spec_bounds import EPS_SHARE, default_eps, spec_scale
from rc_verifier.core.verify import verify

#: test_problem_file's small valid problem (a damped oscillator, |x| ≤ 1.5 always, X = [-2, 2] × [-3, 3]) without its
#: ε and its grid search, under a small push
CONFIG: dict[str, Any] = {k: v for k, v in BASE.items() if k not in ("eps", "mode")} | {
    "name": "no-eps", "inputs": {"u": [-0.2, 0.2]},
}


def _problem(**changes: Any) -> Any:
    config = copy.deepcopy(CONFIG)
    config.update(changes)
    return problem_from_config(config, "test")


def test_spec_scale_is_the_deepest_a_state_can_be_inside_the_spec() -> None:
    scale = spec_scale(_problem())
    assert scale is not None and 1.5 <= scale <= 1.5 * (1 + 1e-12)
    # two predicates: the smaller scale counts (a ball of radius 0.4 around the origin of (x, v))
    both = {"all": [CONFIG["spec"], {"always": {"inside_ball": {"coords": ["x", "v"], "center": [0, 0], "radius": 0.4}}}]}
    scale = spec_scale(_problem(spec=both))
    assert scale is not None and 0.4 <= scale <= 0.4 * (1 + 1e-12)


def test_default_eps_is_the_problems_own_else_a_share_of_the_scale() -> None:
    assert default_eps(_problem(eps=0.3)) == (0.3, "the problem's")
    eps, source = default_eps(_problem())
    assert eps == pytest.approx(EPS_SHARE * 1.5) and eps <= EPS_SHARE * spec_scale(_problem())  # rounded down, not up
    assert "none given" in source and "spec's scale" in source


def test_verify_without_eps_decides_and_says_which_eps_it_used() -> None:
    result = verify(_problem(), time_limit=30)
    assert result.verdict is Verdict.VERIFIED, result.message
    assert result.eps == pytest.approx(0.15)
    assert result.checks[0].startswith("ε = 0.15: none given, so 10%"), result.checks[:2]
    assert result.eps_source == "derived"
    again = VerificationResult.from_dict(json.loads(json.dumps(result.to_dict())))
    assert again.eps_source == "derived" and again.checks[0] == result.checks[0]
    # the same problem with its own ε: that one, and no such line
    own = verify(_problem(eps=0.3), time_limit=30)
    assert own.eps == 0.3 and own.eps_source == "problem" and not any(c.startswith("ε = ") for c in own.checks)
    given = verify(_problem(eps=0.3), eps=0.2, time_limit=30)
    assert given.eps == 0.2 and given.eps_source == "given" and not any(c.startswith("ε = ") for c in given.checks)
    # an unsafe push is falsified without an ε too
    unsafe = verify(_problem(inputs={"u": [2.5, 3.0]}, horizon=6), time_limit=30)
    assert unsafe.verdict is Verdict.FALSIFIED, unsafe.message


def test_cli_verify_without_eps(tmp_path: Any, capsys: pytest.CaptureFixture[str]) -> None:
    import yaml

    path = tmp_path / "no_eps.yaml"
    path.write_text(yaml.safe_dump(CONFIG), encoding="utf-8")
    code = main(["verify", "--problem-file", str(path), "--time-limit", "30"])
    out = capsys.readouterr().out
    assert code == 0 and "no-eps: VERIFIED" in out, out
    assert "ε = 0.15, margin = " in out and "(none given, so 10% of the spec" in out
    code = main(["bounds", "--problem-file", str(path)])
    assert code == 0, capsys.readouterr()


def test_a_bad_eps_is_still_refused() -> None:
    from rc_verifier.core.errors import InputError

    for bad in (0.0, -1.0, float("nan"), float("inf")):
        with pytest.raises(InputError, match="ε must be a finite number > 0"):
            verify(_problem(), bad)


def test_a_region_map_of_a_problem_without_eps_names_the_eps_its_boxes_used(tmp_path: Any) -> None:
    """The region request resolves ε once (10 % of the spec's scale here), its boxes run at it, and the map
    records it: the node's region gate refuses a map whose ε is not a number."""
    import json

    from rc_verifier.core.region import RegionRequest, RegionSettings, pave
    from rc_verifier.ros.region_gate import RegionGate

    cfg = copy.deepcopy(CONFIG)
    cfg["params"] = {"k": 1.0}
    cfg["dynamics"] = {"x": "v", "v": "-k*x - 0.5*v + u"}
    problem = problem_from_config(cfg)
    request = RegionRequest.of(problem, {"k": (0.8, 1.2)}, settings=RegionSettings(budget=400), depth=0)
    assert request.settings.eps == default_eps(problem)[0] == pytest.approx(0.15)
    region = pave(request)
    assert region["eps"] == request.settings.eps, region["eps"]
    path = tmp_path / "map.json"
    path.write_text(json.dumps(region))
    RegionGate(path)  # loads: a map without a numeric ε would be refused here
