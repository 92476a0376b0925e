"""Tied training states: the min-norm combination of their gradients and the trainer's tie mode."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from hypothesis import given, settings, strategies as st
from hypothesis.extra.numpy import arrays

from .cli_util import history, invoke
from stlsynth.train.minnorm import min_norm_direction, min_norm_weights

ROOT = Path(__file__).resolve().parents[1]


def _frank_wolfe(G: np.ndarray, iters: int = 20000) -> np.ndarray:
    """Independent reference: Frank-Wolfe with exact line search on the simplex."""
    Q = G @ G.T
    lam = np.ones(len(G)) / len(G)
    for _ in range(iters):
        j = int(np.argmin(Q @ lam))
        dd = -lam.copy()
        dd[j] += 1
        den = dd @ Q @ dd
        if den <= 0:
            break
        lam = lam + np.clip(-(lam @ Q @ dd) / den, 0, 1) * dd
    return lam


def test_two_gradients_closed_form():
    g1, g2 = np.array([1.0, 0.0]), np.array([-0.5, 1.0])
    lam = min_norm_weights(np.stack([g1, g2]))
    a = float(np.clip((g2 - g1) @ g2 / ((g1 - g2) @ (g1 - g2)), 0, 1))  # weight of g1
    np.testing.assert_allclose(lam, [a, 1 - a], atol=1e-12)
    d = lam @ np.stack([g1, g2])
    assert g1 @ d > 0 and g2 @ d > 0  # one step raises both


def test_single_gradient_and_opposed_gradients():
    g = np.array([[3.0, -4.0]])
    np.testing.assert_array_equal(min_norm_direction(g), g[0])
    assert min_norm_weights(np.array([[1.0, 2.0], [-1.0, -2.0]])) is None  # 0 is in the hull
    assert min_norm_weights(np.zeros((2, 3))) is None


@settings(max_examples=60, deadline=None)
@given(arrays(np.float64, st.tuples(st.integers(2, 6), st.integers(2, 12)),
              elements=st.floats(-10, 10, allow_subnormal=False)))
def test_min_norm_point_is_optimal(G):
    lam = min_norm_weights(G)
    ref = _frank_wolfe(G)
    ref_norm = float(np.linalg.norm(ref @ G))
    if lam is None:  # only when the hull (nearly) contains the origin
        assert ref_norm <= 1e-6 * max(1.0, float(np.abs(G).max()))
        return
    assert lam.min() >= 0 and abs(lam.sum() - 1) < 1e-12
    d = lam @ G
    n2 = float(d @ d)
    # optimality of the nearest point: every row has at least ||d||^2 along d
    assert (G @ d >= n2 - 1e-7 * max(1.0, float(np.abs(G).max()) ** 2)).all()
    assert np.sqrt(n2) <= ref_norm + 1e-7 * max(1.0, float(np.abs(G).max()))


@pytest.mark.parametrize("backoff", ["false", "true"])
def test_tie_mode_trains_several_states_and_never_loses_robustness(tmp_path, backoff):
    """Five training states (a box's corners and centre) tied within the tolerance: the critical
    candidate climbs them together and, with the guard, the min over all states never drops
    (a gradient back-off is accepted only on strict improvement, too)."""
    r = invoke("train", ROOT / "specs" / "dubins_10" / "task.toml", "--out", tmp_path, "--json",
               "--max-iterations", "40", "--set", "initial.high.x=0.05", "--set", "initial.high.y=0.05",
               "--set", "train.ties.tolerance=100", "--set", "train.guard.enabled=true",
               "--set", f"train.gradient_backoff={backoff}", "--set", "train.lr=0.01")
    assert r.exit_code in (0, 2), r.stderr
    hist = history(tmp_path)
    assert max(h.get("tied", 0) for h in hist) == 5  # the box's 4 corners and centre
    rho = [h["robustness"] for h in hist]
    assert all(b >= a - 1e-12 for a, b in zip(rho, rho[1:])), rho
