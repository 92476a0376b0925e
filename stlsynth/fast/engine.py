"""`NumbaEngine`: the trainer's engine interface (see train/engine.py) on compiled kernels.

Same contract as `TorchEngine` -- `simulate(theta, s0, noise)` and `vjp(theta, s0, actions, live,
cotangent, noise)` -- on CPU in float64.  The VJP replays the recorded actions once, keeping the
exact per-step plant Jacobians (through every sub-step), then runs one adjoint sweep per sampled
set; the controller's parameter and input Jacobians are applied only at live steps.
"""

from __future__ import annotations

import math
import threading
import time

import numpy as np
import torch
from torch.nn.utils import parameters_to_vector

from ..cache import UnsafeCache
from ..dynamics.controller import MLPController, OpenLoopController
from ..errors import Unsupported
from . import build


PARALLEL_BATCH = 64  # batches at least this large are split over threads
PAIR_ROLLOUT_S = 2.5e-4  # two candidates (or the halves of a small batch) go to two threads when one
                       # rollout takes longer than this (handing work to a thread costs ~0.3 ms;
                       # bench/fast_path.py's pairing and split tables)


__all__ = ["NumbaEngine", "Unsupported"]

HELPER = "stlsynth-candidate"  # the helper thread's name prefix


def _on_helper() -> bool:
    """Whether this is the helper thread (which must not wait on itself)."""
    return threading.current_thread().name.startswith(HELPER)


class NumbaEngine:
    """The `Engine` protocol (train/engine.py) on compiled kernels; raises `Unsupported` where
    they do not apply (not CPU float64, no numba, a controller without kernels)."""

    name = "NumbaEngine"
    compiled = True

    def __init__(self, dynamics, controller: torch.nn.Module, steps: int,
                 dtype=torch.float64, device="cpu"):
        if dtype != torch.float64 or torch.device(device).type != "cpu":
            raise Unsupported("the compiled engine runs on the CPU in float64")
        if not build.available():
            raise Unsupported("numba is not installed")
        self.dynamics, self.controller, self.steps = dynamics, controller, steps
        self.dtype, self.device = dtype, torch.device("cpu")
        self.n, self.m = len(dynamics.states), len(dynamics.actions)
        if isinstance(controller, MLPController):
            self.kind = 0
            self.activation = build.ACTIVATIONS[controller.activation]
            self.widths = np.array(controller.architecture, dtype=np.int64)
            self.tmode = 0 if controller.time_input == "none" else 1
            self.tscale = 1.0 if controller.time_input == "raw" else 1.0 / controller.horizon
        elif isinstance(controller, OpenLoopController):
            self.kind, self.widths, self.tmode, self.tscale = 1, np.array([self.n, self.m], dtype=np.int64), 0, 0.0
            self.activation = 0  # unused by open-loop kernels
        else:
            raise Unsupported(f"no compiled kernels for {type(controller).__name__}")
        # the input map; raw states are (s - 0) / 1, exactly s
        norm = controller.normalization if isinstance(controller, MLPController) else None
        self.center = np.array(norm[0] if norm else [0.0] * self.n, dtype=np.float64)
        self.scale = np.array(norm[1] if norm else [1.0] * self.n, dtype=np.float64)
        self._theta0 = parameters_to_vector(controller.parameters()).detach().to(torch.float64).clone()
        self.work = build.make_work(self.n, self.m)
        self.work2 = build.make_work(self.n, self.m)  # the helper thread's
        self._pool = None
        t0 = time.perf_counter()
        try:
            self.k = build.load(dynamics, self.activation)
        except UnsafeCache as exc:
            raise Unsupported(exc.message) from None
        except (OSError, ValueError, SyntaxError) as exc:
            raise Unsupported(f"the compiled kernels could not be generated ({type(exc).__name__}: {exc})") from None
        try:
            self._warmup()
        except Exception:  # a stale or foreign numba cache: rebuild once, then give up cleanly
            build.clear_numba_cache(self.k)
            self.k = build.load(dynamics, self.activation)
            try:
                self._warmup()
            except Exception as exc:
                raise Unsupported(f"the compiled kernels could not be built ({type(exc).__name__}: {exc})") from None
        self.compile_s = time.perf_counter() - t0
        self._rollout_s: float | None = None  # timed on first need (see _paired)

    @property
    def n_params(self) -> int:
        return self._theta0.numel()

    def get_theta(self) -> torch.Tensor:
        return self._theta0.clone()

    def describe(self) -> str:
        return f"numba engine, kernels ready in {self.compile_s:.1f} s"

    def set_theta(self, theta: torch.Tensor) -> None:
        self._theta0 = theta.detach().to(torch.float64).clone()

    def _warmup(self) -> None:
        """Compile (or load from numba's cache) every kernel once, on a 2-step problem."""
        theta = self._theta0.numpy()
        s0 = np.zeros((1, self.n))
        K = min(2, self.steps)
        st, ac = np.zeros((1, K + 1, self.n)), np.zeros((1, K, self.m))
        nz = np.zeros((1, K, self.n))
        self.k.rollout_kernel(theta, self.widths, self.center, self.scale, self.kind, self.tmode, self.tscale,
                              s0, K, nz, False, st, ac)
        S, Js, Ja = np.zeros((K + 1, self.n)), np.zeros((K, self.n, self.n)), np.zeros((K, self.n, self.m))
        self.k.replay_jacobians(s0[0], ac[0], K, nz[0], False, S, Js, Ja, build.make_work(self.n, self.m))
        self.k.vjp_kernel(theta, self.widths, self.center, self.scale, self.kind, self.tmode, self.tscale,
                          S, Js, Ja, np.ones((1, K), dtype=np.bool_), np.zeros((1, K + 1, self.n)), K,
                          np.zeros_like(theta))

    @staticmethod
    def _np(x: torch.Tensor | None) -> np.ndarray | None:
        return None if x is None else np.ascontiguousarray(x.detach().cpu().numpy(), dtype=np.float64)

    def simulate(self, theta: torch.Tensor, s0: torch.Tensor, noise: torch.Tensor | None = None):
        s0n = self._np(s0).reshape(-1, self.n)
        B, K = s0n.shape[0], self.steps
        states = np.empty((B, K + 1, self.n))
        actions = np.empty((B, K, self.m))
        nz = self._np(noise)
        nz = np.zeros((1, 1, self.n)) if nz is None else nz.reshape(B, K, self.n)
        net = (self._np(theta), self.widths, self.center, self.scale, self.kind, self.tmode, self.tscale)
        has_noise = noise is not None
        if B >= PARALLEL_BATCH:  # large batches: blocks of trajectories over threads, the controller batch-major (SIMD)
            self.k.rollout_batch_kernel(*net, s0n, K, nz, has_noise, states, actions)
        elif B >= 2 and self._paired() and not _on_helper():
            # a few long trajectories (the training states): the second half on the helper thread,
            # each trajectory computed by the same scalar kernel, so bit-identical to one call
            h = B // 2
            nz1, nz2 = (nz[:h], nz[h:]) if has_noise else (nz, nz)
            second = self._helper().submit(self.k.rollout_kernel, *net, s0n[h:], K, nz2, has_noise,
                                           states[h:], actions[h:])
            self.k.rollout_kernel(*net, s0n[:h], K, nz1, has_noise, states[:h], actions[:h])
            second.result()
        else:
            self.k.rollout_kernel(*net, s0n, K, nz, has_noise, states, actions)
        return torch.from_numpy(states), torch.from_numpy(actions)

    # -- two candidates at once (Algorithm 1's critical and waypoint candidates are independent):
    # the kernels release the GIL, so the second runs on a helper thread beside the first
    @property
    def rollout_s(self) -> float:
        """One full-horizon rollout's time (best of 3), measured once: does pairing pay off?"""
        if self._rollout_s is None:
            best = math.inf
            for _ in range(3):
                t1 = time.perf_counter()
                self.simulate(self._theta0, torch.zeros(1, self.n, dtype=torch.float64))
                best = min(best, time.perf_counter() - t1)
            self._rollout_s = best
        return self._rollout_s

    def _paired(self) -> bool:
        import numba
        return numba.get_num_threads() >= 2 and self.rollout_s >= PAIR_ROLLOUT_S

    def _helper(self):
        if self._pool is None:
            from concurrent.futures import ThreadPoolExecutor
            self._pool = ThreadPoolExecutor(max_workers=1, thread_name_prefix=HELPER)
        return self._pool

    def simulate_many(self, thetas, s0, noise=None):
        """[(states, actions)] of several parameter vectors from one start."""
        if len(thetas) != 2 or not self._paired():
            return [self.simulate(th, s0, noise) for th in thetas]
        second = self._helper().submit(self.simulate, thetas[1], s0, noise)
        return [self.simulate(thetas[0], s0, noise), second.result()]

    def vjp_many(self, requests):
        """[vjp(*r)] for independent requests (train.engine.Vjp: theta, s0, actions, live,
        cotangent, noise); two of them run on two threads."""
        if len(requests) != 2 or not self._paired():
            return [self.vjp(*r) for r in requests]
        second = self._helper().submit(self.vjp, *requests[1], work=self.work2)
        return [self.vjp(*requests[0]), second.result()]

    def vjp(self, theta, s0, actions, live, cotangent, noise=None, work=None) -> torch.Tensor:
        cot = self._np(cotangent)
        nzt = np.abs(cot).sum(axis=(0, 2)) > 0
        grad = np.zeros(self.n_params)
        if not nzt.any():
            return torch.from_numpy(grad)
        last = int(np.flatnonzero(nzt)[-1])
        if last == 0:
            return torch.from_numpy(grad)
        acts = self._np(actions).reshape(-1, self.m)
        nz = self._np(noise)
        has_noise = nz is not None
        nz = np.zeros((1, self.n)) if nz is None else nz.reshape(-1, self.n)
        S = np.empty((last + 1, self.n))
        Js = np.empty((last, self.n, self.n))
        Ja = np.empty((last, self.n, self.m))
        self.k.replay_jacobians(self._np(s0).reshape(-1), acts, last, nz, has_noise, S, Js, Ja,
                                self.work if work is None else work)
        lv = np.ascontiguousarray(live.detach().cpu().numpy(), dtype=np.bool_)
        self.k.vjp_kernel(self._np(theta), self.widths, self.center, self.scale, self.kind, self.tmode,
                          self.tscale, S, Js, Ja, lv, cot, last, grad)
        return torch.from_numpy(grad)
