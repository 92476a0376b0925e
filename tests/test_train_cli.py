"""`stlsynth train` end to end on the small Dubins task (K = 10): outputs, safety, resume."""

from __future__ import annotations

import json
from pathlib import Path

import pytest
import torch

from .cli_util import history, invoke
from stlsynth.train import run as run_mod
from stlsynth.train.algorithm import Trainer
from stlsynth.train.checkpoint import load_checkpoint
from stlsynth.train.engine import TorchEngine
from stlsynth.errors import StlsynthError
from stlsynth.fast.engine import NumbaEngine

ROOT = Path(__file__).resolve().parents[1]
DUBINS10 = ROOT / "specs" / "dubins_10" / "task.toml"
JSON_KEYS = {"robustness", "iterations", "runtime_s", "controller", "updates"}





def train(out, *extra):
    """Train dubins_10; at lr = 1e-4 it needs ~20 iterations, so short caps stop early."""
    lr = [] if any("train.lr" in str(e) for e in extra) else ["--set", "train.lr=1e-4"]
    return invoke("train", DUBINS10, "--out", out, "--json", *lr, *extra)


def summary(result) -> dict:
    lines = result.stdout.strip().splitlines()
    assert len(lines) == 1, result.stdout
    return json.loads(lines[0])




@pytest.mark.parametrize("engine", ["torch", "numba"])
def test_train_reaches_positive_robustness_and_writes_everything(tmp_path, engine):
    out = tmp_path / "run"
    r = train(out, "--set", "train.lr=3e-3", "--engine", engine)
    assert r.exit_code == 0, r.stderr
    s = summary(r)
    assert JSON_KEYS <= set(s)
    assert s["robustness"] > 0 and s["controller"] == str(out / "controller.pt")
    assert set(s["updates"]) == {"waypoint", "critical", "smooth"}
    for f in run_mod.OUTPUTS:
        assert (out / f).stat().st_size > 0, f
    report = json.loads((out / "report.json").read_text())
    assert report["robustness"] == s["robustness"] and report["satisfied"]
    assert report["engine"] == {"torch": "TorchEngine", "numba": "NumbaEngine"}[engine]
    hist = history(out)
    assert [h["iteration"] for h in hist] == list(range(1, s["iterations"] + 1))
    assert hist[-1]["method"] == "done" and hist[-1]["robustness"] == s["robustness"]
    # no pickled code: loads with weights_only=True, and holds the texts it was trained on
    data = torch.load(out / "controller.pt", weights_only=True)
    assert data["task"]["text"] == DUBINS10.read_text()
    assert data["controller"]["architecture"] == [3, 20, 2]
    # simulate the checkpoint: the same robustness
    sim = invoke("simulate", out / "controller.pt", "--json")
    assert sim.exit_code == 0, sim.stderr
    assert json.loads(sim.stdout)["min_robustness"] == pytest.approx(s["robustness"], abs=1e-12)


def test_existing_run_is_never_clobbered(tmp_path):
    out = tmp_path / "run"
    assert train(out, "--max-iterations", "2").exit_code == 2  # not satisfied yet: exit 2
    before = (out / "controller.pt").read_bytes()
    r = train(out, "--max-iterations", "2")
    assert r.exit_code == 1 and "--force" in r.stderr and r.stdout == ""
    assert (out / "controller.pt").read_bytes() == before
    assert train(out, "--max-iterations", "3", "--force").exit_code == 2
    assert len(history(out)) == 3


def test_seeded_runs_are_reproducible(tmp_path):
    for name in ("a", "b"):
        assert train(tmp_path / name, "--max-iterations", "3", "--seed", "7").exit_code in (0, 2)
    a = load_checkpoint(tmp_path / "a" / "controller.pt")
    b = load_checkpoint(tmp_path / "b" / "controller.pt")
    assert torch.equal(a["training"]["theta_current"], b["training"]["theta_current"])
    assert train(tmp_path / "c", "--max-iterations", "3", "--seed", "8").exit_code in (0, 2)
    c = load_checkpoint(tmp_path / "c" / "controller.pt")
    assert not torch.equal(a["training"]["theta_current"], c["training"]["theta_current"])


def strip(h):
    return [{k: v for k, v in r.items() if k != "elapsed_s"} for r in h]


def test_resume_continues_the_same_run(tmp_path):
    assert train(tmp_path / "straight", "--max-iterations", "6").exit_code == 2
    assert train(tmp_path / "split", "--max-iterations", "3").exit_code == 2
    r = invoke("train", DUBINS10, "--out", tmp_path / "split", "--resume", "--max-iterations", "6", "--json")
    assert r.exit_code == 2, r.stderr
    a = load_checkpoint(tmp_path / "straight" / "controller.pt")["training"]
    b = load_checkpoint(tmp_path / "split" / "controller.pt")["training"]
    assert torch.equal(a["theta_current"], b["theta_current"])
    assert strip(history(tmp_path / "straight")) == strip(history(tmp_path / "split"))


def test_standard_algorithm_and_time_sampling_variant(tmp_path):
    r = train(tmp_path / "std", "--algorithm", "standard", "--max-iterations", "3")
    assert summary(r)["updates"] == {"waypoint": 0, "critical": 0, "smooth": 3}
    r = train(tmp_path / "std_ts", "--algorithm", "standard", "--max-iterations", "2",
              "--set", "train.time_sampling=true", "--set", "train.N2=2")
    assert summary(r)["updates"]["smooth"] == 2


def test_non_finite_gradients_are_rejected(tmp_path, monkeypatch):
    def nan_vjp(self, theta, *args, **kwargs):
        return torch.full_like(theta, float("nan"))
    monkeypatch.setattr(TorchEngine, "vjp", nan_vjp)
    monkeypatch.setattr(NumbaEngine, "vjp", nan_vjp)
    out = tmp_path / "nan"
    assert train(out, "--max-iterations", "2").exit_code == 2
    t = load_checkpoint(out / "controller.pt")["training"]
    assert t["rejected_steps"] > 0
    assert torch.isfinite(t["theta_current"]).all()
    assert torch.equal(t["theta_current"], t["best_theta"])  # never moved


def test_ctrl_c_saves_a_checkpoint_that_resumes(tmp_path, monkeypatch):
    real = Trainer.step

    def step(self, state):
        if state.iteration == 2:
            raise KeyboardInterrupt
        return real(self, state)
    monkeypatch.setattr(Trainer, "step", step)
    out = tmp_path / "int"
    r = train(out, "--max-iterations", "5")
    assert r.exit_code == 130 and "--resume" in r.stderr
    assert load_checkpoint(out / "controller.pt")["training"]["iteration"] == 2
    monkeypatch.setattr(Trainer, "step", real)
    r = invoke("train", DUBINS10, "--out", out, "--resume", "--json")
    assert r.exit_code in (0, 2) and summary(r)["iterations"] > 2


@pytest.mark.parametrize("args,needle", [
    (["--set", "train.bogus=1"], "unknown key `train.bogus`"),
    (["--set", "train.N1=0"], "train.N1"),
    (["--set", "nonsense"], "--set expects"),
    (["--algorithm", "adam"], "--algorithm must be"),
    (["--device", "tpu"], "--device must be"),
    (["--engine", "jax"], "--engine must be"),
])
def test_bad_options_are_one_line_errors(tmp_path, args, needle):
    r = train(tmp_path / "x", *args)
    assert r.exit_code == 1 and needle in r.stderr and "Traceback" not in r.stderr
    assert not (tmp_path / "x" / "controller.pt").exists()


class Evil:
    def __reduce__(self):
        return (print, ("pwned",))


def test_tampered_and_foreign_checkpoints_are_rejected(tmp_path):
    evil = tmp_path / "evil.pt"
    torch.save({"format": "stlsynth-controller", "x": Evil()}, evil)
    with pytest.raises(StlsynthError, match="refusing to load"):
        load_checkpoint(evil)
    junk = tmp_path / "junk.pt"
    junk.write_bytes(b"\x00not a checkpoint" * 10)
    with pytest.raises(StlsynthError, match="not a stlsynth checkpoint"):
        load_checkpoint(junk)
    tensor = tmp_path / "tensor.pt"
    torch.save(torch.zeros(3), tensor)
    with pytest.raises(StlsynthError, match="not a stlsynth controller checkpoint"):
        load_checkpoint(tensor)
    newer = tmp_path / "newer.pt"
    torch.save({"format": "stlsynth-controller", "version": 99}, newer)
    with pytest.raises(StlsynthError, match="upgrade stlsynth"):
        load_checkpoint(newer)
    r = invoke("simulate", evil)
    assert r.exit_code == 1 and "refusing to load" in r.stderr


def test_engines_train_the_same_run(tmp_path):
    """The compiled and torch engines follow the same iterates on a short run (K = 10)."""
    for eng in ("torch", "numba"):
        assert train(tmp_path / eng, "--max-iterations", "4", "--engine", eng).exit_code in (0, 2)
    a = history(tmp_path / "torch")
    b = history(tmp_path / "numba")
    assert [h["method"] for h in a] == [h["method"] for h in b]
    for x, y in zip(a, b):
        assert x["robustness"] == pytest.approx(y["robustness"], rel=1e-9, abs=1e-12)


@pytest.mark.skipif(torch.cuda.is_available(), reason="this machine has CUDA")
@pytest.mark.parametrize("cmd", ["train", "verify", "simulate"])
def test_device_cuda_without_cuda_is_a_clear_error(tmp_path, cmd):
    target = DUBINS10
    if cmd == "verify":
        r0 = train(tmp_path / "run", "--max-iterations", "1")
        target = tmp_path / "run" / "controller.pt"
        assert r0.exit_code in (0, 2), r0.stderr
    extra = ["--out", tmp_path / "out"] if cmd != "simulate" else []
    r = invoke(cmd, target, "--device", "cuda", *extra)
    assert r.exit_code == 1 and "CUDA is not available" in r.stderr and "Traceback" not in r.stderr
