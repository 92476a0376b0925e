"""Controller input normalisation (`[controller] normalize`, stlsynth/normalize.py): the rule,
explicit values, `faithful`, and the map travelling with the controller: checkpoint, report,
simulate and every export format."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
import torch

from .cli_util import invoke
from .deps import dev_dependency
from stlsynth.artifacts import build_controller_for, controller_from_checkpoint, task_from_checkpoint
from stlsynth.dynamics import load_weights_json
from stlsynth.errors import StlsynthError
from stlsynth.normalize import FLOOR, auto, resolve, thresholds
from stlsynth.spec import parse_spec
from stlsynth.task import load_task
from stlsynth.train.checkpoint import load_checkpoint

ROOT = Path(__file__).resolve().parents[1]
DUBINS10 = ROOT / "specs" / "dubins_10" / "task.toml"
AUTO = {"controller": {"normalize": "auto", "weights": ""}}


# ------------------------------------------------------------------------------- the rule

def test_thresholds_are_the_single_signal_affine_predicates():
    spec = parse_spec("param K = 10\n"
                      "always[0, K] (px in [2, 4] and 2*py - 1 <= 3 and -vx >= -0.5 and px/4 >= 2)"
                      " and eventually[0, K] (px - py >= 1 or cos(vy) <= 0.5 or 0*px + vy >= 7)\n",
                      signals=["px", "py", "vx", "vy"])
    got = thresholds(spec.formula, ["px", "py", "vx", "vy"])
    # px - py reads two signals and cos(vy) is not affine: neither is attributed
    assert got == {"px": [2.0, 4.0, 8.0], "py": [2.0], "vx": [0.5], "vy": [7.0]}


def test_auto_rule():
    center, scale = auto([0.0, -0.1, 3.0, 5.0, 1.0], [0.0, 0.1, 3.0, 5.0, 1.0],
                         [[6.0, 7.0], [], [], [5.0], [1.0 + 1e-6]])
    assert center == [3.5, 0.0, 3.0, 5.0, 1.0 + 5e-7]
    # the hull's half width; an initial box alone never amplifies (max(r, 1)); a degenerate hull: 1
    assert scale == [3.5, 1.0, 1.0, 1.0, 1.0]
    assert auto([-4.0], [4.0], [[]]) == ([0.0], [4.0])  # a box wider than 2 shrinks
    r = 2 * FLOOR  # just above the floor: kept
    assert auto([0.0], [0.0], [[2 * r]]) == ([r], [r])


def test_auto_on_a_shipped_task_and_explicit_values():
    task = load_task(ROOT / "specs" / "dubins_100" / "task.toml", overrides=AUTO)
    assert resolve(task) == ([4.625, 4.625], [4.625, 4.625])  # the origin and the goal at 9.25
    task = load_task(ROOT / "specs" / "dubins_100" / "task.toml",
                     overrides={"controller": {"normalize": "auto", "input_scale": {"y": 2.0}}})
    assert resolve(task) == ([4.625, 4.625], [4.625, 2.0])
    # without auto, the named states only (the rest raw: 0 and 1); nothing named: no map at all
    task = load_task(ROOT / "specs" / "dubins_100" / "task.toml", overrides={"controller": {"input_center": {"x": 1.5}}})
    assert resolve(task) == ([1.5, 0.0], [1.0, 1.0])
    assert resolve(load_task(ROOT / "specs" / "dubins_100" / "task.toml")) is None


def test_per_agent_keys_expand():
    task = load_task(ROOT / "specs" / "multi_dubins10" / "task.toml",
                     overrides={"controller": {"input_scale": {"x[i]": 5.0, "y[i]": list(range(1, 11))}}})
    center, scale = resolve(task)
    assert center == [0.0] * 20
    assert scale == [v for i in range(1, 11) for v in (5.0, float(i))]


@pytest.mark.parametrize("setting,message", [
    ("controller.input_scale={ x = 0 }", "input_scale.x must be > 0"),
    ("controller.input_center={ z = 1 }", "`z` is not a state"),
    ("controller.normalize=\"always\"", "controller.normalize"),
])
def test_bad_settings_are_one_line_errors(tmp_path, setting, message):
    r = invoke("train", DUBINS10, "--out", tmp_path / "run", "--set", setting)
    assert r.exit_code == 1 and message in r.stderr and "Traceback" not in r.stderr, r.stderr


def test_faithful_uses_raw_inputs_and_says_so(tmp_path):
    task = load_task(DUBINS10, overrides={"train": {"faithful": True},
                                          "controller": {"normalize": "auto", "input_scale": {"x": 2.0}}})
    assert resolve(task) is None
    warning = [line for line in task.config.notices if "faithful" in line]
    assert len(warning) == 1
    assert 'controller.normalize = "auto"' in warning[0] and "controller.input_scale" in warning[0]


def test_weights_file_must_carry_the_tasks_map(trained_auto, tmp_path):
    weights = tmp_path / "w.json"
    assert invoke("export", trained_auto, "--format", "json", "--out", weights).exit_code == 0
    base = ("train", DUBINS10, "--max-iterations", "1", "--quiet", "--set", f"controller.weights='{weights}'")
    r = invoke(*base, "--out", tmp_path / "a")
    assert r.exit_code == 1 and "input map" in r.stderr and "none (raw states)" in r.stderr, r.stderr
    r = invoke(*base, "--set", "controller.normalize=auto", "--out", tmp_path / "b")
    assert r.exit_code in (0, 2), r.stderr


# ------------------------------------------------------------- the map travels with the controller

@pytest.fixture(scope="module")
def trained_auto(tmp_path_factory) -> Path:
    """dubins_10 from random weights with normalize = "auto", a few iterations."""
    out = tmp_path_factory.mktemp("auto")
    r = invoke("train", DUBINS10, "--out", out, "--json", "--set", "controller.normalize=auto",
               "--set", 'controller.weights=""', "--max-iterations", "3")
    assert r.exit_code in (0, 2), r.stderr
    return out / "controller.pt"


def test_checkpoint_and_report_hold_the_resolved_map(trained_auto):
    data = load_checkpoint(trained_auto)
    task = task_from_checkpoint(data)
    want = resolve(task)
    assert want is not None and want != ([0.0, 0.0], [1.0, 1.0])
    assert (data["controller"]["input_center"], data["controller"]["input_scale"]) == want
    report = json.loads((trained_auto.parent / "report.json").read_text())
    assert report["settings"]["input_normalization"] == {
        s: {"center": c, "scale": d} for s, c, d in zip(task.states, *want)}


def test_simulate_uses_the_stored_map_not_a_recomputed_one(trained_auto, tmp_path):
    """A checkpoint's map is what its controller computes with, whatever the rule says today."""
    data = torch.load(trained_auto, weights_only=True)
    sim = json.loads(invoke("simulate", trained_auto, "--json").stdout)["min_robustness"]
    data["controller"]["input_scale"] = [s * 3 for s in data["controller"]["input_scale"]]
    other = tmp_path / "other.pt"
    torch.save(data, other)
    ctrl = controller_from_checkpoint(load_checkpoint(other), task_from_checkpoint(data))
    assert ctrl.normalization[1] == data["controller"]["input_scale"]
    r = invoke("simulate", other, "--json")
    assert r.exit_code == 0 and json.loads(r.stdout)["min_robustness"] != sim


@pytest.mark.parametrize("change,message", [
    ({"input_scale": None}, "come together"),
    ({"input_center": [0.0]}, "one value per state"),
    ({"input_scale": [1.0, 0.0]}, "controller.input_scale"),
])
def test_a_damaged_map_is_a_damaged_checkpoint(trained_auto, tmp_path, change, message):
    data = torch.load(trained_auto, weights_only=True)
    for k, v in change.items():
        if v is None:
            del data["controller"][k]
        else:
            data["controller"][k] = v
    bad = tmp_path / "bad.pt"
    torch.save(data, bad)
    r = invoke("simulate", bad)
    assert r.exit_code == 1 and "damaged checkpoint" in r.stderr and message in r.stderr, r.stderr


def _reference(ckpt: Path, s: torch.Tensor, k: torch.Tensor) -> torch.Tensor:
    data = load_checkpoint(ckpt)
    ctrl = controller_from_checkpoint(data, task_from_checkpoint(data))
    with torch.no_grad():
        return torch.cat([ctrl(s[i:i + 1], int(k[i])) for i in range(len(k))])


def test_exports_apply_the_map(trained_auto, tmp_path):
    """ONNX (onnxruntime), TorchScript and the JSON (reloaded, and by hand from its fields)
    compute the checkpoint's controller, input map included."""
    g = torch.Generator().manual_seed(0)
    s, k = torch.randn(11, 2, dtype=torch.float64, generator=g) * 5, torch.randint(0, 10, (11,), generator=g)
    acts = _reference(trained_auto, s, k)
    for fmt, dtype in (("onnx", "float32"), ("torchscript", "float64"), ("json", "float64")):
        r = invoke("export", trained_auto, "--format", fmt, "--out", tmp_path / fmt, "--dtype", dtype)
        assert r.exit_code == 0, r.stderr
    got = torch.jit.load(str(tmp_path / "torchscript"))(s, k[:, None].double())
    assert torch.allclose(got, acts, rtol=1e-10, atol=1e-10)
    doc = json.loads((tmp_path / "json").read_text())
    center, scale = np.array(doc["input_center"]), np.array(doc["input_scale"])
    assert not np.allclose(scale, 1.0)
    ctrl = load_weights_json(tmp_path / "json", 2, 2, 10)
    with torch.no_grad():
        assert torch.equal(torch.cat([ctrl(s[i:i + 1], int(k[i])) for i in range(11)]), acts)
    assert doc["time_input"] == "normalized" and doc["horizon"] == 10  # dubins_10's: k / K
    x = np.concatenate([(s.numpy() - center) / scale, k.numpy()[:, None].astype(float) / 10], axis=1)
    for layer in doc["layers"]:
        x = x @ np.array(layer["weight"]).T + np.array(layer["bias"])
        x = np.tanh(x) if layer["activation"] == "tanh" else x
    np.testing.assert_allclose(x, acts.numpy(), rtol=1e-10, atol=1e-10)
    ort = dev_dependency("onnxruntime")
    sess = ort.InferenceSession(str(tmp_path / "onnx"), providers=["CPUExecutionProvider"])
    (got,) = sess.run(None, {"state": s.float().numpy(), "k": k[:, None].float().numpy()})
    assert np.abs(got - acts.numpy()).max() <= 1e-5 * max(1.0, float(acts.abs().max()))


def test_weights_json_map_errors(tmp_path):
    layers = [{"weight": np.zeros((4, 3)).tolist(), "bias": [0.0] * 4}, {"weight": np.zeros((2, 4)).tolist(), "bias": [0.0] * 2}]
    for extra in ({"input_center": [0.0, 0.0]}, {"input_center": [0.0], "input_scale": [1.0]},
                  {"input_center": [0.0, 0.0], "input_scale": [1.0, -1.0]},
                  {"input_center": [0.0, "a"], "input_scale": [1.0, 1.0]}):
        p = tmp_path / "w.json"
        p.write_text(json.dumps({"time_input": "raw", "layers": layers, **extra}))
        with pytest.raises(StlsynthError, match="input_center` and `input_scale` must be lists of 2"):
            load_weights_json(p, 2, 2, 10)


def test_normalized_controller_is_built_from_the_same_draws():
    """The map adds no parameters: theta and its seeded draws are those of the raw controller."""
    plain = build_controller_for(load_task(DUBINS10, overrides={"controller": {"weights": ""}}), seed=3)
    mapped = build_controller_for(load_task(DUBINS10, overrides=AUTO), seed=3)
    assert all(torch.equal(a, b) for a, b in zip(plain.parameters(), mapped.parameters()))
    assert plain.normalization is None and mapped.normalization is not None
