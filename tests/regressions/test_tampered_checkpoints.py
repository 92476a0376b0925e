"""A checkpoint is untrusted input: every part of it is validated before anything is built from
it, and anything malformed is a one-line "damaged checkpoint" error (never a traceback, a huge
allocation, or NaN weights reaching a run)."""

from __future__ import annotations

import json
from pathlib import Path

import pytest
import torch

from ..cli_util import invoke
from stlsynth.errors import StlsynthError
from stlsynth.train.checkpoint import load_checkpoint

ROOT = Path(__file__).resolve().parents[2]
DUBINS10 = ROOT / "specs" / "dubins_10" / "task.toml"


@pytest.fixture(scope="module")
def real(tmp_path_factory) -> Path:
    out = tmp_path_factory.mktemp("run")
    r = invoke("train", DUBINS10, "--out", out, "--json", "--max-iterations", "2", "--set", "train.lr=1e-4")
    assert r.exit_code == 2, r.stderr
    return out / "controller.pt"


def _set(data, key, value):
    *path, last = key.split(".")
    node = data
    for p in path:
        node = node[p]
    if value is DELETE:
        del node[last]
    else:
        node[last] = value(node[last]) if callable(value) else value


DELETE = object()
NAN = float("nan")


def _with_nan(t):
    t = t.clone()
    t[0] = NAN
    return t


TAMPERINGS = [
    ("theta", DELETE, "missing `theta`"),
    ("controller", DELETE, "missing `controller`"),
    ("controller.kind", "rnn", "controller.kind"),
    ("controller.hidden", [100000, 100000], "does not match"),
    ("controller.hidden", [-3], "controller.hidden.0"),
    ("controller.hidden", [0], "controller.hidden.0"),
    ("controller.hidden", "20", "controller.hidden"),
    ("controller.time_input", "bogus", "controller.time_input"),
    ("controller.time_input", DELETE, "needs `hidden` and `time_input`"),
    ("controller.states", [1, 2], "controller.states.0"),
    ("controller.horizon", 0, "controller.horizon"),
    ("controller.architecture", [3, 7, 2], "does not match"),
    ("theta", lambda t: t.reshape(1, -1), "not a vector"),
    ("theta", lambda t: t.to(torch.int64), "not floating point"),
    ("theta", _with_nan, "`theta`: not finite"),
    ("theta", lambda t: t[:-1], "weights for a controller with"),
    ("theta", [0.0, 1.0], "not a tensor"),
    ("training.theta_current", _with_nan, "training.theta_current"),
    ("training.adam_v", lambda t: torch.cat([t, t]), "training.adam_v"),
    ("training.best_theta", DELETE, "missing `training.best_theta`"),
    ("training.iteration", -1, "training.iteration"),
    ("training.iteration", 2.5, "training.iteration"),
    ("training.done", "yes", "training.done"),
    ("training.elapsed_s", float("inf"), "training.elapsed_s"),
    ("training.robustness", NAN, "training.robustness"),
    ("training.updates", {"critical": 1}, "updates"),
    ("training.rng", "garbage", "training.rng"),
    ("training.rng", json.dumps({"bit_generator": "MT19937", "state": {"key": [1], "pos": 0}}), "training.rng"),
    ("training.rng", "[" * 100000, "training.rng"),
    ("overrides", "[1, 2]", "overrides"),
    ("overrides", "{", "overrides"),
    ("overrides", "[" * 100000, "overrides"),
    ("params", {"K": NAN}, "params.K"),
    ("params", {"K": "10"}, "params.K"),
    ("task.text", DELETE, "missing `task.text`"),
    ("model", "a model", "model"),
]


@pytest.mark.parametrize("key,value,needle", TAMPERINGS, ids=[f"{k}-{i}" for i, (k, _, _) in enumerate(TAMPERINGS)])
def test_tampered_checkpoint_is_a_one_line_error(real, tmp_path, key, value, needle):
    data = torch.load(real, weights_only=True)
    _set(data, key, value)
    bad = tmp_path / "controller.pt"
    torch.save(data, bad)
    with pytest.raises(StlsynthError, match="damaged checkpoint") as exc:
        load_checkpoint(bad)
    assert needle in str(exc.value) and str(exc.value).startswith(f"{bad}: error: ")
    assert "\n" not in str(exc.value)


def test_architecture_is_checked_before_anything_is_allocated(real, tmp_path):
    """hidden = [100000, 100000] would be 10^10 weights (80 GB): refused from the sizes alone."""
    data = torch.load(real, weights_only=True)
    data["controller"].update(hidden=[100000, 100000], architecture=[3, 100000, 100000, 2])
    bad = tmp_path / "big.pt"
    torch.save(data, bad)
    assert bad.stat().st_size < 100_000
    for cmd in (("simulate", bad), ("verify", bad, "--samples", "10"), ("export", bad, "--format", "json",
                                                                          "--out", tmp_path / "x.json")):
        r = invoke(*cmd)
        assert r.exit_code == 1 and "the limit is" in r.stderr and len(r.stderr.splitlines()) == 1, r.stderr



def test_parameter_count_is_capped(real, tmp_path, monkeypatch):
    """As many weights as the architecture claims, but more than the cap (lowered here to keep
    the test small): refused."""
    from stlsynth.train import checkpoint
    monkeypatch.setattr(checkpoint, "MAX_PARAMETERS", 500)
    data = torch.load(real, weights_only=True)
    data["controller"].update(hidden=[200], architecture=[3, 200, 2])
    data["theta"] = torch.zeros(3 * 200 + 200 + 200 * 2 + 2, dtype=torch.float64)
    del data["training"]
    with pytest.raises(StlsynthError, match="the limit is 500"):
        load_checkpoint(_save(data, tmp_path / "huge.pt"))


def _save(data, path):
    torch.save(data, path)
    return path


def test_controller_section_must_match_the_embedded_task(real, tmp_path):
    data = torch.load(real, weights_only=True)
    data["controller"]["states"] = ["y", "x"]
    bad = _save(data, tmp_path / "swapped.pt")
    r = invoke("simulate", bad, "--json")
    assert r.exit_code == 1 and "does not match its task" in r.stderr, r.stderr


def test_resume_refuses_a_nan_training_state(real, tmp_path):
    data = torch.load(real, weights_only=True)
    data["training"]["theta_current"][0] = NAN
    out = tmp_path / "run"
    out.mkdir()
    _save(data, out / "controller.pt")
    before = (out / "controller.pt").read_bytes()
    r = invoke("train", DUBINS10, "--out", out, "--resume", "--json")
    assert r.exit_code == 1 and "damaged checkpoint" in r.stderr and "theta_current" in r.stderr
    assert (out / "controller.pt").read_bytes() == before


def test_the_real_checkpoint_still_loads(real):
    data = load_checkpoint(real)
    assert data["training"]["iteration"] == 2 and data["controller"]["architecture"] == [3, 20, 2]
