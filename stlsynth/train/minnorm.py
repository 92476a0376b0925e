"""The min-norm point of the convex hull of a few gradients: one step that raises all of them.

When several training initial states are (nearly) tied for the worst robustness, the gradient of
one of them may lower another, and Algorithm 1 then see-saws between them (docs/results.md).  The
minimum over tied objectives h_1..h_k has, as its steepest-ascent direction, the point of
conv{g_1..g_k} nearest to the origin (the multiple-gradient descent direction):

    d = sum_i lam_i g_i,   lam = argmin_{lam >= 0, sum lam = 1} || sum_i lam_i g_i ||^2,

and by optimality g_i . d >= ||d||^2 for every i: a short step along d raises every h_i.  The
weights come from one non-negative least-squares solve (Lawson and Hanson's reduction of the
nearest-point problem): mu = argmin_{mu >= 0} || [G^T; 1^T] mu - e ||, lam = mu / sum(mu).
"""

from __future__ import annotations

import numpy as np


def min_norm_weights(G: np.ndarray) -> np.ndarray | None:
    """Simplex weights [k] of the min-norm point of the rows of G [k, P]; None if that point is 0
    (no direction raises every row: the tied objectives are Pareto-stationary)."""
    G = np.asarray(G, dtype=np.float64)
    k = G.shape[0]
    if k == 1:
        return np.ones(1)
    from scipy.optimize import lsq_linear, nnls  # here: tie mode only, and scipy.optimize takes ~0.5 s to import
    scale = float(np.abs(G).max())
    if not np.isfinite(scale) or scale == 0.0:
        return None
    A = np.vstack([G.T / scale, np.ones((1, k))])
    b = np.zeros(A.shape[0])
    b[-1] = 1.0
    mu, _ = nnls(A, b)
    if not _is_nearest(mu, G / scale):
        # scipy's nnls (the 1.15+ port) can stop at a non-optimal point (scipy issue 25389,
        # e.g. two nearly parallel rows); BVLS solves the same problem by another active set
        alt = lsq_linear(A, b, bounds=(0.0, np.inf), method="bvls").x
        if np.linalg.norm(A @ alt - b) < np.linalg.norm(A @ mu - b):
            mu = alt
    total = float(mu.sum())
    if total <= 0.0:
        return None
    lam = mu / total
    d = lam @ (G / scale)
    if float(np.linalg.norm(d)) <= 1e-12 * np.sqrt(G.shape[1]):
        return None
    return lam


def _is_nearest(mu: np.ndarray, G: np.ndarray, tol: float = 1e-12) -> bool:
    """The KKT condition of the nearest point d = lam G (lam = mu / sum mu): every row has at
    least ||d||^2 along d (G scaled to max|G| = 1; correct solves leave ~1e-15 of slack)."""
    total = float(mu.sum())
    if total <= 0.0:
        return True  # left to the caller (the origin)
    d = (mu / total) @ G
    return float((G @ d).min()) >= float(d @ d) - tol


def min_norm_direction(G: np.ndarray) -> np.ndarray | None:
    """The min-norm point of conv(rows of G), or None when it is (numerically) the origin."""
    lam = min_norm_weights(G)
    return None if lam is None else lam @ np.asarray(G, dtype=np.float64)
