"""The task zoo (specs/zoo/): every task loads and simulates, and every stored feasibility
witness replays to the robustness recorded with it (> 0), so the zoo's tasks are known to be
satisfiable whatever the trainer does on them."""

from __future__ import annotations

import csv
import json
from pathlib import Path

import pytest
import torch

from stlsynth.semantics import robustness
from stlsynth.task import load_task
from tests.cli_util import invoke

ZOO = Path(__file__).resolve().parents[1] / "specs" / "zoo"
TASKS = sorted(p.parent.name for p in ZOO.glob("*/task.toml"))


def _record(name: str) -> dict:
    return json.loads((ZOO / name / "witness" / "witness.json").read_text())


def test_the_zoo_is_large_enough_and_every_task_has_a_witness():
    assert len(TASKS) >= 16
    missing = [t for t in TASKS if not (ZOO / t / "witness" / "witness.json").exists()]
    assert not missing, f"zoo tasks without a witness: {missing}"


@pytest.mark.parametrize("name", TASKS)
def test_task_loads_and_simulates(name):
    task = load_task(ZOO / name / "task.toml")
    res = invoke("simulate", ZOO / name / "task.toml", "--json")
    assert res.exit_code == 0, res.stderr
    out = json.loads(res.stdout)
    assert len(out["robustness"]) == len(task.train_states())


def _read_csv(path: Path, task) -> tuple[torch.Tensor, torch.Tensor]:
    rows = list(csv.DictReader(path.read_text().splitlines()))
    states = torch.tensor([[float(r[s]) for s in task.states] for r in rows], dtype=torch.float64)
    actions = torch.tensor([[float(r[a]) for a in task.model.actions] for r in rows[:-1]], dtype=torch.float64)
    return states, actions


def _witnesses(kind: str) -> list[str]:
    return [t for t in TASKS if (ZOO / t / "witness" / "witness.json").exists()
            and _record(t)["kind"] == kind]


@pytest.mark.parametrize("name", _witnesses("open_loop"))
def test_open_loop_witness_replays(name):
    """The stored actions, replayed through the model from the stored start, give the stored
    states (to rounding) and the recorded robustness; `monitor` agrees on the stored trace."""
    task = load_task(ZOO / name / "task.toml")
    rec = _record(name)
    files = sorted((ZOO / name / "witness").glob("trajectory_*.csv"))
    assert len(files) == len(rec["robustness"]) == len(task.train_states())
    dyn, cs = task.dynamics(), task.compiled_spec()
    params = [a for k, v in task.config.params.items() for a in ("--param", f"{k}={v:g}")]
    for path, s0, recorded in zip(files, task.train_states(), rec["robustness"]):
        states, actions = _read_csv(path, task)
        assert torch.equal(states[0], s0)
        s, replay = states[:1], [states[:1]]
        for k in range(task.steps):
            s = dyn.step(s, actions[k:k + 1])
            replay.append(s)
        replay = torch.cat(replay)
        assert torch.allclose(replay, states, rtol=1e-9, atol=1e-9)
        rho = float(robustness(cs, replay[None], task.states)[0])
        assert rho > 0 and rho == pytest.approx(recorded, abs=1e-8)
        res = invoke("monitor", task.spec_path, path, "--json", *params)
        assert res.exit_code == 0, res.stderr
        assert json.loads(res.stdout)["robustness"] == pytest.approx(recorded, abs=1e-8)


@pytest.mark.parametrize("name", _witnesses("mlp"))
def test_mlp_witness_replays(name):
    """The stored controller, simulated with `simulate --weights`, satisfies the task from every
    training state with the recorded robustness."""
    rec = _record(name)
    res = invoke("simulate", ZOO / name / "task.toml", "--weights", ZOO / name / "witness" / "controller.json",
                 "--json")
    assert res.exit_code == 0, res.stderr
    rob = json.loads(res.stdout)["robustness"]
    assert min(rob) > 0
    assert rob == pytest.approx(rec["robustness"], abs=1e-8)
