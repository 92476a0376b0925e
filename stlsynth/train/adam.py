"""A functional Adam over a flat parameter vector (gradient *ascent*).

Algorithm 1 copies the moments for each candidate, keeps the chosen candidate's moments and blends
them on back-off, so the optimiser state is plain data (`Moments`) rather than a torch optimiser.

    m <- b1 m + (1 - b1) g,   v <- b2 v + (1 - b2) g^2,
    theta <- theta + lr * sqrt(1 - b2^t) / (1 - b1^t) * m / (sqrt(v) + eps)

As in the reference code, the bias-correction count `t` is the *outer* iteration, held fixed over
the inner steps of one iteration.
"""

from __future__ import annotations

from dataclasses import dataclass

import torch

BETA1, BETA2, EPS = 0.9, 0.999, 1e-8


@dataclass(frozen=True)
class Moments:
    m: torch.Tensor
    v: torch.Tensor

    @staticmethod
    def zeros_like(theta: torch.Tensor) -> Moments:
        return Moments(torch.zeros_like(theta), torch.zeros_like(theta))

    def blend(self, other: Moments, weight: float) -> Moments:
        """self + (other - self) * weight (the back-off step's moment update)."""
        return Moments(self.m + (other.m - self.m) * weight, self.v + (other.v - self.v) * weight)


def adam_ascent(theta: torch.Tensor, grad: torch.Tensor, mom: Moments, t: int,
                lr: float) -> tuple[torch.Tensor, Moments]:
    """One Adam ascent step; returns new (theta, moments), never mutating its inputs."""
    m = BETA1 * mom.m + (1 - BETA1) * grad
    v = BETA2 * mom.v + (1 - BETA2) * grad * grad
    step = lr * (1 - BETA2 ** t) ** 0.5 / (1 - BETA1 ** t)
    return theta + step * m / (v.sqrt() + EPS), Moments(m, v)
