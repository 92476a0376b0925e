"""Infinite robustness (a spec that folds to `true` or `false`) stays infinite everywhere it is
reported -- history, summary, report, verification -- written as the strings "inf"/"-inf", never
clipped to +-1.797e308."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from ..cli_util import history, invoke

ROOT = Path(__file__).resolve().parents[2]
DUBINS10 = ROOT / "specs" / "dubins_10" / "task.toml"


def _task(tmp_path: Path, formula: str, extra: str = "") -> Path:
    text = DUBINS10.read_text() + extra
    text = text.replace('"../../models/dubins.toml"', json.dumps(str(ROOT / "models" / "dubins.toml")))
    text = text.replace('"../dubins/spec.stl"', '"spec.stl"')
    text = text.replace('"theta0.json"', json.dumps(str(DUBINS10.parent / "theta0.json")))
    (tmp_path / "spec.stl").write_text(f"param K = 10\n{formula}\n")
    (tmp_path / "task.toml").write_text(text)
    return tmp_path / "task.toml"


@pytest.mark.parametrize("formula,value,code", [
    ("eventually[0, K] (x >= 0 and false)", "-inf", 2),
    ("eventually[0, K] (x >= 0 or true)", "inf", 0),
])
def test_train_and_verify_report_infinite_robustness(tmp_path, formula, value, code):
    # a spec that is `false` from a noise-free start is refused before training (train/ceiling.py);
    # with noise that refusal is a warning, so the run -- and its -inf reporting -- goes on
    noise = "\n[noise]\ninitial = { x = 1e-9 }\n" if value == "-inf" else ""
    task = _task(tmp_path, formula, noise)
    out = tmp_path / "run"
    r = invoke("train", task, "--out", out, "--max-iterations", "2", "--json")
    assert r.exit_code == code, r.stderr
    assert ("warning: no controller can satisfy the spec" in r.stderr) == (value == "-inf")
    assert json.loads(r.stdout)["robustness"] == value
    assert all(h["robustness"] == value for h in history(out))
    report = json.loads((out / "report.json").read_text())
    assert report["robustness"] == value and report["best_robustness"] == value
    assert set(report["per_sample_robustness"]) == {value}
    assert f"= {value} (target" in (out / "report.md").read_text()
    r = invoke("verify", out / "controller.pt", "--samples", "20", "--json")
    res = json.loads(r.stdout)
    assert res["min_robustness"] == value and res["R_ell"] == {"-inf": "inf", "inf": "-inf"}[value]
    assert json.loads((out / "verify.json").read_text())["min_robustness"] == value


def test_a_spec_that_is_false_is_refused_before_training(tmp_path):
    r = invoke("train", _task(tmp_path, "eventually[0, K] (x >= 0 and false)"), "--out", tmp_path / "run")
    assert r.exit_code == 1 and "the spec simplifies to `false` whatever the trajectory" in r.stderr, r.stderr
    assert len(r.stderr.strip().splitlines()) == 1
