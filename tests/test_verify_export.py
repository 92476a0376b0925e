"""`stlsynth verify` (order statistics, Beta confidence) and `stlsynth export` round trips."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
import torch

from .cli_util import invoke
from .deps import dev_dependency
from stlsynth.dynamics import load_weights_json
from stlsynth.errors import StlsynthError
from stlsynth.train.checkpoint import load_checkpoint
from stlsynth.artifacts import controller_from_checkpoint, make_engine, task_from_checkpoint
from stlsynth.verify import confidence, order_level, verify

ROOT = Path(__file__).resolve().parents[1]
REF_WEIGHTS = ROOT / "examples" / "dubins_K100_reference_weights.json"
VERIFY_KEYS = {"samples", "ell", "R_ell", "guarantee_holds", "coverage", "confidence",
               "empirical_satisfaction", "min_robustness", "worst_initial_state"}




# ------------------------------------------------------------------------------- numbers

def test_paper_numbers():
    assert order_level(100_000) == 99991
    assert confidence(0.9999, 99991, 100_000) == pytest.approx(0.542, abs=5e-4)
    assert confidence(0.9998, 99991, 100_000) == pytest.approx(0.995, abs=5e-4)


def test_order_level_is_exact_at_the_ceiling():
    assert order_level(9999) == 9999          # (M + 1)(1 - 1e-4) = 9999 exactly
    assert order_level(10_000) == 10_000      # 10000.9999 -> 10001, clipped to M
    assert order_level(100, "0.05") == 96     # ceil(101 * 0.95) = ceil(95.95)


def test_confidence_against_the_binomial_sum():
    """delta2 = Pr[Binomial(M, delta1) <= l - 1] (order-statistic identity), computed independently."""
    from scipy.stats import binom
    for M, l, d1 in [(50, 45, 0.8), (1000, 990, 0.985), (200, 200, 0.99)]:
        assert confidence(d1, l, M) == pytest.approx(float(binom.cdf(l - 1, M, d1)), rel=1e-9, abs=1e-12)


# ----------------------------------------------------------------------------- checkpoints

@pytest.fixture(scope="module")
def satisfying(tmp_path_factory) -> Path:
    """The reference code's trained K = 100 Dubins controller (robustness 0.00557) as a checkpoint."""
    out = tmp_path_factory.mktemp("ref")
    r = invoke("train", ROOT / "specs" / "dubins_100" / "task.toml", "--out", out, "--json",
               "--set", f"controller.weights='{REF_WEIGHTS}'", "--set", "controller.time_input=raw")
    assert r.exit_code == 0, r.stderr
    assert json.loads(r.stdout)["iterations"] == 1  # already satisfies: no update
    return out / "controller.pt"


@pytest.fixture(scope="module")
def noisy_untrained(tmp_path_factory) -> Path:
    out = tmp_path_factory.mktemp("noisy")
    r = invoke("train", ROOT / "specs" / "linear2d_noisy" / "task.toml", "--out", out, "--json",
               "--max-iterations", "1")
    assert r.exit_code == 2, r.stderr
    return out / "controller.pt"


@pytest.fixture(scope="module")
def satisfying_box(tmp_path_factory) -> Path:
    """The same controller on the box |x|, |y| <= 0.005: its corners and centre satisfy (no
    update), and the robustness varies over the box (0.0050 .. 0.0060)."""
    out = tmp_path_factory.mktemp("refbox")
    r = invoke("train", ROOT / "specs" / "dubins_100" / "task.toml", "--out", out, "--json",
               "--set", f"controller.weights='{REF_WEIGHTS}'", "--set", "controller.time_input=raw",
               *[a for c in "xy" for a in ("--set", f"initial.low.{c}=-0.005", "--set", f"initial.high.{c}=0.005")])
    assert r.exit_code == 0, r.stderr
    assert json.loads(r.stdout)["iterations"] == 1
    return out / "controller.pt"


def _independent_robustness(ckpt: Path, samples: int, seed: int) -> tuple[np.ndarray, np.ndarray]:
    """The initial states verify draws (uniform in the box) and their robustness, simulated by
    the torch engine and evaluated by the naive reference semantics (tests/reference.py)."""
    from . import reference as ref
    data = load_checkpoint(ckpt)
    task = task_from_checkpoint(data)
    eng = make_engine(task, controller_from_checkpoint(data, task), torch.float64, "cpu", "torch")
    s0 = task.sample_initial(samples, seed)
    states, _ = eng.simulate(data["theta"], s0)
    traces = states.numpy()
    rho = np.array([ref.rob(task.spec.formula, {n: traces[i, :, j].tolist() for j, n in enumerate(task.states)})
                    for i in range(samples)])
    return s0.numpy(), rho


@pytest.mark.parametrize("level", [None, 250])
def test_verify_a_satisfying_controller_on_a_box(satisfying_box, tmp_path, level):
    """The order statistic, the confidence and the worst run against a brute-force recomputation
    from the raw robustness values (reference semantics, torch engine, scipy's Beta)."""
    from scipy.stats import beta
    M = 300
    extra = () if level is None else ("--level", level)
    r = invoke("verify", satisfying_box, "--samples", M, "--seed", 5, *extra, "--out", tmp_path, "--json")
    assert r.exit_code == 0, r.stderr
    res = json.loads(r.stdout)
    assert VERIFY_KEYS <= set(res)
    s0, rho = _independent_robustness(satisfying_box, M, seed=5)
    assert rho.max() - rho.min() > 5e-4  # the runs differ: the order statistic means something
    ell = level or min(M, -(-(M + 1) * 9999 // 10000))  # ceil((M + 1)(1 - 1e-4)), clipped to M
    assert res["ell"] == ell
    R_ell = np.sort(-rho)[ell - 1]  # the l-th smallest negated robustness
    assert res["R_ell"] == pytest.approx(R_ell, abs=1e-9)
    assert (res["R_ell"] == pytest.approx(-rho.min(), abs=1e-9)) == (ell == M)
    assert res["guarantee_holds"] == (R_ell < 0)
    assert res["confidence"] == pytest.approx(beta.sf(0.9998, ell, M + 1 - ell), rel=1e-9, abs=1e-15)
    assert res["empirical_satisfaction"] == pytest.approx(float(np.mean(rho > 0)))
    assert res["min_robustness"] == pytest.approx(rho.min(), abs=1e-9)
    np.testing.assert_allclose(list(res["worst_initial_state"].values()), s0[np.argmin(rho)], atol=1e-12)
    assert res["margin"] == -res["R_ell"]
    for f in ("verify.json", "verify.md", "robustness_hist.png", "verify_signals.png"):
        assert (tmp_path / f).stat().st_size > 0
    assert json.loads((tmp_path / "verify.json").read_text())["margin"] == res["margin"]
    lead = (tmp_path / "verify.md").read_text().split("\n")[2]
    assert lead.startswith("**guarantee holds**: with confidence ") and f"worst of {M} runs has robustness +" in lead
    again = invoke("verify", satisfying_box, "--samples", "300", "--out", tmp_path)
    assert again.exit_code == 1 and "--force" in again.stderr


def test_verify_a_failing_controller(noisy_untrained, tmp_path):
    r = invoke("verify", noisy_untrained, "--samples", "200", "--out", tmp_path, "--json")
    assert r.exit_code == 2
    res = json.loads(r.stdout)
    assert not res["guarantee_holds"] and res["R_ell"] >= 0 and res["empirical_satisfaction"] < 1
    assert res["min_robustness"] < 0


def test_verify_leads_with_the_plain_verdict(satisfying_box, noisy_untrained, tmp_path, monkeypatch):
    """The first line says what holds, with the robustness as is (positive when all is well);
    R_(l), minus the robustness, comes after it, among the details."""
    monkeypatch.setenv("COLUMNS", "300")
    r = invoke("verify", satisfying_box, "--samples", "50", "--out", tmp_path / "ok")
    assert r.exit_code == 0, r.stderr
    lines = r.stdout.splitlines()
    assert lines[0].startswith("guarantee holds: with confidence 0.009951 at least 99.98 % of initial states "
                               "satisfy the spec; the worst of 50 runs has robustness +0.00")
    assert "`y > 7`" in lines[0] and "R_(l)" not in lines[0]
    assert any(l.startswith("order statistic l = 50 of M = 50: R_(l) = -0.00") for l in lines[1:])
    r = invoke("verify", noisy_untrained, "--samples", "200", "--out", tmp_path / "bad")
    assert r.exit_code == 2
    res = json.loads((tmp_path / "bad" / "verify.json").read_text())
    bad = round(200 * (1 - res["empirical_satisfaction"]))
    assert r.stdout.startswith(f"guarantee does NOT hold: {bad} of 200 runs (with noise) violate the spec")
    assert f"the worst has robustness {res['min_robustness']:+.4g} (run #{res['worst_index']}, step " in r.stdout
    md = (tmp_path / "bad" / "verify.md").read_text()
    assert md.split("\n")[2].startswith(f"**guarantee does NOT hold**: {bad} of 200 runs")


def test_chunked_equals_unchunked(noisy_untrained):
    data = load_checkpoint(noisy_untrained)
    task = task_from_checkpoint(data)
    ctrl = controller_from_checkpoint(data, task)
    results = []
    for engine in ("torch", "numba"):
        eng = make_engine(task, ctrl, torch.float64, "cpu", engine)
        for bs in (7, 300, 1000):
            results.append(verify(task, eng, data["theta"], samples=300, batch_size=bs, seed=3))
    base = results[0]
    assert base.noise
    for r in results[1:]:
        np.testing.assert_allclose(r.robustness, base.robustness, rtol=0, atol=1e-9)
        assert r.ell == base.ell and r.worst_index == base.worst_index
    no_noise = verify(task, make_engine(task, ctrl, torch.float64, "cpu", "numba"), data["theta"],
                      samples=300, seed=3, noise=False)
    assert not no_noise.noise and not np.allclose(no_noise.robustness, base.robustness)


def test_verify_rejects_bad_input(tmp_path, satisfying):
    junk = tmp_path / "junk.pt"
    junk.write_text("hello")
    r = invoke("verify", junk)
    assert r.exit_code == 1 and "not a stlsynth checkpoint" in r.stderr
    r = invoke("verify", satisfying, "--samples", "0")
    assert r.exit_code == 1 and "--samples" in r.stderr
    r = invoke("verify", satisfying, "--coverage", "1.5")
    assert r.exit_code == 1 and "--coverage" in r.stderr


# ----------------------------------------------------------------------------------- export

def reference_outputs(ckpt: Path, states: torch.Tensor, ks: torch.Tensor):
    data = load_checkpoint(ckpt)
    task = task_from_checkpoint(data)
    ctrl = controller_from_checkpoint(data, task)
    with torch.no_grad():
        acts = torch.cat([ctrl(states[i:i + 1], int(ks[i])) for i in range(len(ks))])
        inputs = task.dynamics().inputs(states, acts)
    return task, ctrl, acts, torch.stack([inputs[n] for n in inputs], dim=1)


def random_inputs(n: int, batch: int, K: int, seed: int = 0):
    g = torch.Generator().manual_seed(seed)
    return (torch.randn(batch, n, dtype=torch.float64, generator=g) * 5,
            torch.randint(0, K, (batch,), generator=g))


def test_onnx_matches_torch(satisfying, tmp_path):
    ort = dev_dependency("onnxruntime")
    out = tmp_path / "c.onnx"
    r = invoke("export", satisfying, "--format", "onnx", "--out", out, "--include-inputs")
    assert r.exit_code == 0, r.stderr
    assert r.stdout == ""
    sess = ort.InferenceSession(str(out), providers=["CPUExecutionProvider"])
    assert [i.name for i in sess.get_inputs()] == ["state", "k"]
    for batch in (1, 5, 17):
        s, k = random_inputs(2, batch, 100, seed=batch)
        task, ctrl, acts, plant = reference_outputs(satisfying, s, k)
        got_a, got_p = sess.run(None, {"state": s.float().numpy(), "k": k[:, None].float().numpy()})
        assert np.abs(got_a - acts.numpy()).max() <= 1e-5 * max(1.0, float(acts.abs().max()))
        assert np.abs(got_p - plant.numpy()).max() <= 1e-5 * max(1.0, float(plant.abs().max()))


def test_torchscript_round_trip(satisfying, tmp_path):
    out = tmp_path / "c.pt"
    assert invoke("export", satisfying, "--format", "torchscript", "--out", out, "--dtype", "float64").exit_code == 0
    m = torch.jit.load(str(out))
    for batch in (1, 9):
        s, k = random_inputs(2, batch, 100, seed=10 + batch)
        _, _, acts, _ = reference_outputs(satisfying, s, k)
        got = m(s, k[:, None].double())
        assert torch.allclose(got, acts, rtol=1e-10, atol=1e-10)  # cat vs addmm rounding


def test_json_round_trip(satisfying, tmp_path):
    out = tmp_path / "c.json"
    assert invoke("export", satisfying, "--format", "json", "--out", out).exit_code == 0
    doc = json.loads(out.read_text())
    assert doc["inputs"] == ["x", "y"] and doc["outputs"] == ["a1", "a2"]
    assert doc["time_input"] == "raw" and doc["horizon"] == 100
    assert [l["activation"] for l in doc["layers"]] == ["tanh", "linear"]
    ctrl = load_weights_json(out, 2, 2, 100)
    s, k = random_inputs(2, 6, 100, seed=2)
    _, _, acts, _ = reference_outputs(satisfying, s, k)
    with torch.no_grad():
        got = torch.cat([ctrl(s[i:i + 1], int(k[i])) for i in range(6)])
    assert torch.equal(got, acts)
    # by hand, from the JSON alone (what any language would do)
    x = np.concatenate([s.numpy(), k.numpy()[:, None].astype(float)], axis=1)
    for l in doc["layers"]:
        x = x @ np.array(l["weight"]).T + np.array(l["bias"])
        x = np.tanh(x) if l["activation"] == "tanh" else x
    np.testing.assert_allclose(x, acts.numpy(), rtol=1e-10, atol=1e-10)


def test_export_refuses_to_clobber_and_bad_format(satisfying, tmp_path):
    out = tmp_path / "c.json"
    out.write_text("keep me")
    r = invoke("export", satisfying, "--format", "json", "--out", out)
    assert r.exit_code == 1 and out.read_text() == "keep me"
    r = invoke("export", satisfying, "--format", "tflite", "--out", tmp_path / "x")
    assert r.exit_code == 1 and "--format must be" in r.stderr


# ------------------------------------------------------------------------ activations

@pytest.fixture(scope="module", params=["relu", "softplus"])
def other_activation(request, tmp_path_factory) -> tuple[str, Path]:
    """A dubins_10 controller with relu / softplus hidden layers, trained a few iterations."""
    out = tmp_path_factory.mktemp(request.param)
    r = invoke("train", ROOT / "specs" / "dubins_10" / "task.toml", "--out", out, "--json",
               "--set", f"controller.activation={request.param}", "--set", 'controller.weights=""',
               "--set", "controller.hidden=[12, 7]", "--max-iterations", "3")
    assert r.exit_code in (0, 2), r.stderr
    assert json.loads(r.stdout)["iterations"] >= 1
    return request.param, out / "controller.pt"


def test_checkpoint_records_and_restores_the_activation(other_activation):
    act, ckpt = other_activation
    data = load_checkpoint(ckpt)
    assert data["controller"]["activation"] == act
    ctrl = controller_from_checkpoint(data, task_from_checkpoint(data))
    assert ctrl.activation == act


def test_exports_compute_the_controller_with_its_activation(other_activation, tmp_path):
    """ONNX (onnxruntime), TorchScript and the JSON (reloaded, and by hand) match the checkpoint's
    controller; the JSON names the activation per layer."""
    ort = dev_dependency("onnxruntime")
    act, ckpt = other_activation
    s, k = random_inputs(2, 13, 10, seed=4)
    _, _, acts, _ = reference_outputs(ckpt, s, k)
    for fmt, dtype in (("onnx", "float32"), ("torchscript", "float64"), ("json", "float64")):
        r = invoke("export", ckpt, "--format", fmt, "--out", tmp_path / fmt, "--dtype", dtype)
        assert r.exit_code == 0, r.stderr
    # float32: onnxruntime has no float64 Softplus kernel
    sess = ort.InferenceSession(str(tmp_path / "onnx"), providers=["CPUExecutionProvider"])
    (got,) = sess.run(None, {"state": s.float().numpy(), "k": k[:, None].float().numpy()})
    assert np.abs(got - acts.numpy()).max() <= 1e-5 * max(1.0, float(acts.abs().max()))
    got = torch.jit.load(str(tmp_path / "torchscript"))(s, k[:, None].double())
    assert torch.allclose(got, acts, rtol=1e-10, atol=1e-10)
    doc = json.loads((tmp_path / "json").read_text())
    assert [l["activation"] for l in doc["layers"]] == [act, act, "linear"]
    ctrl = load_weights_json(tmp_path / "json", 2, 2, 10)
    assert ctrl.activation == act
    with torch.no_grad():
        assert torch.equal(torch.cat([ctrl(s[i:i + 1], int(k[i])) for i in range(13)]), acts)
    assert doc["time_input"] == "normalized" and doc["horizon"] == 10  # dubins_10's: k / K
    x = np.concatenate([s.numpy(), k.numpy()[:, None].astype(float) / 10], axis=1)
    fn = {"relu": lambda v: np.maximum(v, 0.0), "softplus": lambda v: np.where(v > 20, v, np.log1p(np.exp(v)))}[act]
    for l in doc["layers"]:
        x = x @ np.array(l["weight"]).T + np.array(l["bias"])
        x = fn(x) if l["activation"] == act else x
    np.testing.assert_allclose(x, acts.numpy(), rtol=1e-10, atol=1e-10)


def test_verify_and_simulate_with_an_activation(other_activation, tmp_path):
    """verify (compiled engine) agrees with an independent torch-engine recomputation."""
    _, ckpt = other_activation
    r = invoke("verify", ckpt, "--samples", 50, "--seed", 2, "--out", tmp_path, "--json")
    assert r.exit_code in (0, 2), r.stderr
    res = json.loads(r.stdout)
    _, rho = _independent_robustness(ckpt, 50, seed=2)
    assert res["min_robustness"] == pytest.approx(rho.min(), abs=1e-9)
    sim = invoke("simulate", ckpt, "--json")
    assert sim.exit_code == 0, sim.stderr
    assert json.loads(sim.stdout)["min_robustness"] == pytest.approx(rho.min(), abs=1e-9)  # one start


def test_checkpoints_without_an_activation_are_tanh(satisfying, tmp_path):
    data = torch.load(satisfying, weights_only=True)
    del data["controller"]["activation"]
    old = tmp_path / "old.pt"
    torch.save(data, old)
    loaded = load_checkpoint(old)
    assert controller_from_checkpoint(loaded, task_from_checkpoint(loaded)).activation == "tanh"
    data["controller"]["activation"] = "sigmoid"
    torch.save(data, old)
    r = invoke("verify", old)
    assert r.exit_code == 1 and "damaged checkpoint" in r.stderr and "controller.activation" in r.stderr


@pytest.mark.parametrize("acts,message", [
    (["sigmoid", "linear"], "unsupported activation `sigmoid`"),
    (["relu", "tanh", "linear"], "share one activation"),
    (["relu", "relu"], "output layer's activation must be linear"),
    (["linear", "linear"], "share one activation"),
])
def test_weights_json_activation_errors(tmp_path, acts, message):
    widths = [3] + [4] * (len(acts) - 1) + [2]
    layers = [{"weight": np.zeros((o, i)).tolist(), "bias": [0.0] * o, "activation": a}
              for a, i, o in zip(acts, widths[:-1], widths[1:])]
    p = tmp_path / "w.json"
    p.write_text(json.dumps({"time_input": "raw", "layers": layers}))
    with pytest.raises(StlsynthError, match=message):
        load_weights_json(p, 2, 2, 10)


def test_initial_weights_must_match_the_configured_activation(other_activation, tmp_path):
    act, ckpt = other_activation
    weights = tmp_path / "w.json"
    assert invoke("export", ckpt, "--format", "json", "--out", weights).exit_code == 0
    base = ("train", ROOT / "specs" / "dubins_10" / "task.toml", "--max-iterations", "1", "--quiet",
            "--set", f"controller.weights='{weights}'", "--set", "controller.hidden=[12, 7]")
    r = invoke(*base, "--out", tmp_path / "a")
    assert r.exit_code == 1 and f"activation = {act}" in r.stderr and "do not match" in r.stderr
    r = invoke(*base, "--set", f"controller.activation={act}", "--out", tmp_path / "b", "--json")
    assert r.exit_code in (0, 2), r.stderr


def test_weights_json_activation_of_the_wrong_type(tmp_path):
    p = tmp_path / "w.json"
    p.write_text(json.dumps({"time_input": "raw", "layers": [
        {"weight": [[0.0] * 3] * 4, "bias": [0.0] * 4, "activation": ["relu"]},
        {"weight": [[0.0] * 4] * 2, "bias": [0.0] * 2}]}))
    with pytest.raises(StlsynthError, match="unsupported activation"):
        load_weights_json(p, 2, 2, 10)
