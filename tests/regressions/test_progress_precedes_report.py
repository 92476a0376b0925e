"""Without a terminal (a pipe, a log file, CliRunner), progress comes before the report it leads
to, as plain lines written as they happen -- no live bar, which rich would draw only once, when it
stops, so that a log showed nothing while the run went on."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import pytest

from ..cli_util import invoke

ROOT = Path(__file__).resolve().parents[2]


def _no_bar(output: str) -> bool:
    """No live-bar line (`it 2/2 ━━━...`, `verify ━━━... 30/30`); a table's rules are fine."""
    return not any("━" in l and l.split()[0] in ("it", "verify") for l in output.splitlines() if l.strip())


def _tiny_task(folder: Path) -> Path:
    folder.mkdir(parents=True)
    (folder / "model.toml").write_text('name = "m"\ndt = 0.1\nstates = ["x"]\nactions = ["a"]\n'
                                       '[update]\nx = "x + 0.1*tanh(a)"\n')
    (folder / "spec.stl").write_text("eventually[0, 3] (x > 5)\n")
    (folder / "task.toml").write_text('model = "model.toml"\nspec = "spec.stl"\n'
                                      '[initial]\nlow = { x = 0 }\nhigh = { x = 1 }\n[controller]\nhidden = [2]\n')
    return folder / "task.toml"


def _order(output: str, *starts: str) -> list[int]:
    lines = output.splitlines()
    return [next(i for i, l in enumerate(lines) if l.startswith(s)) for s in starts]


@pytest.fixture(scope="module")
def trained(tmp_path_factory) -> tuple[Path, str]:
    """A two-iteration run of the tiny task and what train printed."""
    tmp = tmp_path_factory.mktemp("progress")
    out = tmp / "run"
    r = invoke("train", _tiny_task(tmp / "t"), "--out", out, "--engine", "torch", "--max-iterations", "2")
    return out, r


def test_train_and_verify_progress_come_first_as_lines(trained):
    out, r = trained
    assert r.exit_code == 2, r.stderr
    assert _no_bar(r.output)
    head, it1, verdict, ctrl = _order(r.output, "training t (", "it 1: min robustness", "NOT satisfied:", "controller:")
    assert head < it1 < verdict < ctrl
    r = invoke("verify", out / "controller.pt", "--samples", "30", "--batch-size", "10", "--engine", "torch")
    assert r.exit_code == 2, r.stderr
    assert _no_bar(r.output)
    start, a, b, c, verdict, details = _order(r.output, "verify: simulating 30 runs", "verify: 10/30", "verify: 20/30",
                                              "verify: 30/30", "guarantee does NOT hold:", "order statistic")
    assert start < a < b < c < verdict < details


def test_verify_progress_precedes_the_report_through_a_pipe(trained, tmp_path):
    """A real pipe, stdout and stderr into one: stdout is block-buffered there, stderr is not."""
    out = trained[0]
    env = {**os.environ, "PYTHONPATH": str(ROOT), "COLUMNS": "200"}
    env.pop("FORCE_COLOR", None)
    env.pop("TTY_COMPATIBLE", None)
    p = subprocess.run([sys.executable, "-m", "stlsynth.cli", "verify", str(out / "controller.pt"), "--samples", "20",
                        "--engine", "torch", "--out", str(tmp_path)], stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True, env=env,
                       timeout=120)
    assert p.returncode == 2, p.stdout
    start, done, verdict, reports = _order(p.stdout, "verify: simulating 20 runs", "verify: 20/20 runs",
                                           "guarantee does NOT hold:", "reports:")
    assert start < done < verdict < reports
