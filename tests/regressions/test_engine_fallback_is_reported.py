"""Falling back from the compiled engine to torch is never silent (issue 15): the training
header says why (a NaN parameter used to break the kernels and quietly train on torch)."""

from __future__ import annotations

import json
import os
from pathlib import Path

import pytest

from stlsynth.fast import build

from ..cli_util import invoke

ROOT = Path(__file__).resolve().parents[2]
TASK = ROOT / "specs" / "dubins_10" / "task.toml"


def header(r) -> str:
    return next(l for l in r.stderr.splitlines() if l.startswith("training "))


def train(out):
    return invoke("train", TASK, "--out", out, "--max-iterations", "1", "--json", "--set", "train.lr=1e-4")


@pytest.mark.parametrize("cause", ["numba missing", "unsafe cache"])
def test_the_header_says_why(tmp_path, monkeypatch, cause):
    if cause == "numba missing":
        monkeypatch.setattr(build, "available", lambda: False)
        why = "numba is not installed"
    else:
        shared = tmp_path / "shared"
        shared.mkdir()
        os.chmod(shared, 0o777)
        monkeypatch.setenv("STLSYNTH_CACHE", str(shared))
        monkeypatch.setattr(build, "_loaded", {})
        why = f"cache folder {shared} is writable by other users"
    r = train(tmp_path / "run")
    assert r.exit_code in (0, 2), r.stderr
    head = " ".join(r.stderr.split())  # the console may wrap the line
    assert f"torch engine on cpu (compiled engine unavailable: {why}" in head, r.stderr
    assert json.loads((tmp_path / "run" / "report.json").read_text())["engine"] == "TorchEngine"


def test_no_reason_when_compiled_or_asked_for_torch(tmp_path):
    r = train(tmp_path / "a")
    assert r.exit_code in (0, 2) and "numba engine, kernels ready" in header(r), r.stderr
    r = invoke("train", TASK, "--out", tmp_path / "b", "--max-iterations", "1", "--json", "--engine", "torch")
    assert r.exit_code in (0, 2) and "unavailable" not in r.stderr and "torch engine on cpu" in r.stderr


def test_the_spec_evaluator_fallback_is_reported_too(tmp_path, monkeypatch):
    """The compiled engine with a spec the compiled evaluator cannot take: the header says so."""
    from stlsynth.fast import spec_engine, spec_program

    def refuse(*args, **kwargs):
        raise spec_program.Unsupported("an operator the evaluator lacks")
    monkeypatch.setattr(spec_engine, "FastCritical", refuse)
    r = train(tmp_path / "run")
    assert r.exit_code in (0, 2), r.stderr
    head = " ".join(r.stderr.split())
    assert "spec evaluated by torch (compiled evaluator unavailable: an operator the evaluator lacks)" in head, r.stderr
