"""Tied training states: the min-norm combination of their gradients and the trainer's tie mode."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from hypothesis import given, settings, strategies as st
from hypothesis.extra.numpy import arrays
from scipy.optimize import linprog

from .cli_util import history, invoke
from stlsynth.train.minnorm import min_norm_direction, min_norm_weights

ROOT = Path(__file__).resolve().parents[1]


_TIGHT = {"primal_feasibility_tolerance": 1e-10, "dual_feasibility_tolerance": 1e-10}
_LP_RES = 1e-8  # what the LP resolves at those tolerances


def _nearest_combination_bound(G: np.ndarray) -> float:
    """An upper bound hi >= m on the min-norm m of conv(rows of G), by LP: hi = ||lam G||_1 at
    the solution of min_{lam in simplex} ||lam G||_1 (<= sqrt(P) m), evaluated from that explicit
    lam, so it holds whatever the solver's tolerances.  hi ~ 0 proves the hull (nearly) contains
    the origin.  The tolerances are absolute: pass G scaled to max|G| = 1."""
    k, P = G.shape
    c = np.concatenate([np.zeros(k), np.ones(P)])  # minimise sum t subject to |lam G| <= t
    r = linprog(c, A_ub=np.block([[G.T, -np.eye(P)], [-G.T, -np.eye(P)]]), b_ub=np.zeros(2 * P),
                A_eq=np.concatenate([np.ones(k), np.zeros(P)])[None], b_eq=[1.0],
                bounds=[(0, None)] * (k + P), method="highs", options=_TIGHT)
    assert r.status == 0, r.message
    lam = np.clip(r.x[:k], 0.0, None)
    return float(np.abs(lam / lam.sum() @ G).sum())


def _raising_margin(G: np.ndarray) -> float:
    """Gordan's alternative to the above, by LP: a direction d (|d|_inf <= 1) maximising the
    least g_i.d / |g_i|_inf; returns that margin evaluated from d, so > 0 proves some direction
    raises every row.  Rows are normalised first: raising them is scale-free per row, and HiGHS
    mis-solves rows 1e-8 times smaller than others (violations of 0.09 reported optimal)."""
    k, P = G.shape
    norms = np.abs(G).max(axis=1, keepdims=True)
    if (norms == 0).any():
        return 0.0  # a zero row: nothing raises it
    Gn = G / norms
    c = np.zeros(P + 1)
    c[-1] = -1.0  # maximise s subject to s <= gn_i.d, |d|_inf <= 1
    r = linprog(c, A_ub=np.hstack([-Gn, np.ones((k, 1))]), b_ub=np.zeros(k),
                bounds=[(-1, 1)] * P + [(None, None)], method="highs", options=_TIGHT)
    assert r.status == 0, r.message
    return float((Gn @ np.clip(r.x[:P], -1.0, 1.0)).min())


def _check_min_norm(G: np.ndarray) -> np.ndarray | None:
    """min_norm_weights(G) certified without an iterative reference: None only when an explicit
    convex combination is within the LP's resolution of the origin, else a simplex point that
    satisfies the KKT conditions of the nearest-point problem."""
    G = np.asarray(G, dtype=np.float64)
    lam = min_norm_weights(G)
    scale = float(np.abs(G).max())
    if scale == 0.0:
        assert lam is None
        return None
    G = G / scale  # every claim below is scale-free; unscaled, tiny G underflow in G @ d
    hi = _nearest_combination_bound(G)
    if lam is None:
        # minnorm's own cut-off is 1e-12 sqrt(P) on its nearest point
        assert hi <= _LP_RES, hi
        return None
    assert lam.shape == (len(G),) and lam.min() >= 0 and abs(lam.sum() - 1) < 1e-12
    d = lam @ G
    n2 = float(d @ d)
    # KKT of min ||lam G||^2 over the simplex: every row has at least ||d||^2 along d (equality
    # where lam_i > 0 follows, since lam.(G d) = ||d||^2).  With slack e, every hull point has
    # squared norm >= n2 - 2e, so d is the nearest point up to that.
    # The slack is rounding (<= ~1e-15 measured), so wherever ||d||^2 exceeds it d raises every
    # row; below that (a nearest point within ~3e-7 of the origin, rows of very different sizes)
    # the computed g_i.d may be -1e-16 although the exact nearest point raises them all.
    slack = n2 - float((G @ d).min())
    assert slack <= 1e-13, slack
    if n2 > 1e-13:
        assert (G @ d > 0).all()
    assert np.sqrt(n2) <= hi + _LP_RES  # no longer than the LP's explicit combination
    if n2 > _LP_RES:  # the LP finds a raising direction too (its margin is >= n2 exactly)
        assert _raising_margin(G) > 0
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
    _check_min_norm(G)


def test_origin_in_the_hull_far_from_frank_wolfe():
    """g1 + g2 = 0: the min-norm point is 0 (None), though Frank-Wolfe from the centre is still
    at norm ~0.005 after 20000 iterations; the LP certifies the branch exactly."""
    G = np.array([[1.0, -1.0], [-1.0, 1.0], [-1.0, -1.0]])
    assert _check_min_norm(G) is None
    assert _nearest_combination_bound(G) == 0.0  # lam = (1/2, 1/2, 0) is exactly the origin


def test_nearly_parallel_rows_get_the_nearest_point():
    """scipy's nnls stops at a non-optimal point here (rows 1 and 3 nearly parallel; hypothesis
    found it): its ||lam G||^2 is 40% above the nearest point's (row 1 itself), and it reports
    the optimum's residual.  minnorm checks the KKT condition and re-solves by BVLS."""
    c = 2.0**-8
    G = np.full((3, 11), -c)
    G[0, 2], G[1, 2] = 0.0, -2.5625
    lam = _check_min_norm(G)
    np.testing.assert_allclose(lam, [1.0, 0.0, 0.0], atol=1e-12)


def test_nearest_point_on_a_face():
    """A hull away from the origin whose nearest point lies inside an edge: the KKT check, the
    LP bound and the closed form (the foot of the perpendicular from 0 onto g1 g2) agree."""
    G = np.array([[2.0, 1.0], [-1.0, 1.0], [0.5, 3.0]])
    lam = _check_min_norm(G)
    np.testing.assert_allclose(lam, [1 / 3, 2 / 3, 0.0], atol=1e-12)
    np.testing.assert_allclose(lam @ G, [0.0, 1.0], atol=1e-12)
    assert _nearest_combination_bound(G) == pytest.approx(1.0, abs=1e-9)  # |(0, 1)|_1
    # rows over their max: (1, 1/2), (-1, 1), (1/6, 1); d = (1/4, 1) gives the first two 3/4
    assert _raising_margin(G / 3) == pytest.approx(0.75, abs=1e-9)


@pytest.mark.parametrize("backoff", ["false", "true"])
def test_tie_mode_trains_several_states_and_never_loses_robustness(tmp_path, backoff):
    """Five training states (a box's corners and centre) tied within the tolerance: the critical
    candidate climbs them together and, with the guard, the min over all states never drops
    (a gradient back-off is accepted only on strict improvement, too)."""
    r = invoke("train", ROOT / "specs" / "dubins_10" / "task.toml", "--out", tmp_path, "--json",
               "--max-iterations", "40", "--set", "initial.high.x=0.05", "--set", "initial.high.y=0.05",
               "--set", "train.ties.tolerance=100", "--set", "train.guard.enabled=true",
               "--set", f"train.gradient_backoff={backoff}", "--set", "train.lr=0.01",
               # no validation states: once the training states satisfy, an iteration climbs the
               # worst validation state, which may cost the training states robustness
               "--set", "train.validate=0")
    assert r.exit_code in (0, 2), r.stderr
    hist = history(tmp_path)
    assert max(h.get("tied", 0) for h in hist) == 5  # the box's 4 corners and centre
    rho = [h["robustness"] for h in hist]
    assert all(b >= a - 1e-12 for a, b in zip(rho, rho[1:])), rho


def test_tied_states_are_the_lowest_and_those_within_the_tolerance():
    import torch

    from stlsynth.config import Ties
    from stlsynth.train.extensions import TieMode
    rho = torch.tensor([-1.0, -5.0, -1.05, -3.0, -5.02])
    assert TieMode.of(Ties()) is None  # the paper: the worst state alone
    assert TieMode.of(Ties(lowest=3)).tied(rho) == [4, 1, 3]  # the 3 lowest, whatever their gaps
    assert TieMode.of(Ties(tolerance=0.1)).tied(rho) == [4, 1]
    assert TieMode.of(Ties(tolerance=0.1, lowest=3)).tied(rho) == [4, 1, 3]
    assert TieMode.of(Ties(tolerance=4.5, lowest=2)).tied(rho) == [4, 1, 3, 2, 0]
    assert TieMode.of(Ties(tolerance=4.5, lowest=2, limit=3)).tied(rho) == [4, 1, 3]


def test_lowest_ties_climb_a_box_without_losing_robustness(tmp_path):
    """`[train.ties] lowest = 3`: the 3 lowest of a box's five training states are climbed at once,
    and candidates are judged by the min over all states (with the guard, the min never drops)."""
    r = invoke("train", ROOT / "specs" / "dubins_10" / "task.toml", "--out", tmp_path, "--json",
               "--max-iterations", "30", "--set", "initial.high.x=0.05", "--set", "initial.high.y=0.05",
               "--set", "train.ties.lowest=3", "--set", "train.guard.enabled=true", "--set", "train.lr=0.01",
               "--set", "train.validate=0")
    assert r.exit_code in (0, 2), r.stderr
    hist = history(tmp_path)
    assert {h.get("tied") for h in hist if h["method"] != "done"} == {3}
    rho = [h["robustness"] for h in hist]
    assert all(b >= a - 1e-12 for a, b in zip(rho, rho[1:])), rho
