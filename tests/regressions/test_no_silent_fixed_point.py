"""A critical predicate no parameter can change is not a place to stop (issue 17).

A 2-D double integrator at the origin (tests/data/double_integrator): for seeds 1 and 2 the
random controller flies off, so `eventually (px in [6, 7] ...)` peaks at step 0, where `px >= 6`
reads the initial state.  Its gradient is zero and the paper accepts rho_c >= rho_cur: the run
sat at -6.0 for 300 iterations.  The default now climbs the best reachable critical predicate and
counts an unchanged robustness as no progress."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from ..cli_util import history, invoke

TASK = Path(__file__).resolve().parents[1] / "data" / "double_integrator" / "task.toml"


def _train(tmp_path, seed: int, *flags) -> tuple[dict, list[dict]]:
    out = tmp_path / f"run{seed}{''.join(flags)}"
    r = invoke("train", TASK, "--out", out, "--quiet", "--seed", seed, "--max-iterations", 40, *flags)
    assert r.exit_code in (0, 2), r.stderr
    return json.loads((out / "report.json").read_text()), history(out)


@pytest.mark.parametrize("seed", [1, 2])
def test_a_zero_critical_gradient_at_step_0_does_not_stall_training(tmp_path, seed):
    report, hist = _train(tmp_path, seed)
    assert report["satisfied"] and report["iterations"] <= 10, report["iterations"]
    assert hist[0]["robustness"] == -6.0 and hist[0].get("zero_gradient")  # detected, not silent
    assert hist[0]["rho_critical"] > -6.0 or hist[0]["method"] == "smooth"


def test_the_paper_still_sits_at_the_fixed_point(tmp_path):
    report, hist = _train(tmp_path, 1, "--faithful")
    assert not report["satisfied"] and {h["robustness"] for h in hist} == {-6.0}
    assert {h["method"] for h in hist} == {"critical"}
