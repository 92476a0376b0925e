"""Controllers: the MLP feedback policy pi_theta(s, k) and an open-loop action sequence.

The MLP is `[state (+ time), hidden..., actions]`, tanh (relu, softplus: `ACTIVATIONS`) on hidden
layers, linear output (the plant applies its own saturations).  Its time input is the raw step k,
k/K ("normalized") or nothing.  The state inputs pass through a fixed (not trained) affine map
x = (s - input_center) / input_scale first, where the controller has one (stlsynth/normalize.py
derives it; None: raw states).  Parameters flatten layer by layer as weight (row-major) then
bias, the layout of the reference MATLAB code, so its saved weights load unchanged.
"""

from __future__ import annotations

import json
import math
from pathlib import Path

import torch
from torch import nn
from torch.nn import functional as F

from ..errors import StlsynthError
from ..files import read_text

# hidden-layer nonlinearities; torch's relu has derivative 0 at 0 (so do the compiled kernels)
ACTIVATIONS = {"tanh": torch.tanh, "relu": torch.relu, "softplus": F.softplus}


class MLPController(nn.Module):
    input_center: torch.Tensor | None
    input_scale: torch.Tensor | None

    def __init__(self, n_state: int, n_action: int, hidden: list[int], time_input: str, horizon: int,
                 activation: str = "tanh", normalization: tuple[list[float], list[float]] | None = None):
        super().__init__()
        self.n_state, self.n_action = n_state, n_action
        self.activation, self._act = activation, ACTIVATIONS[activation]
        self.time_input, self.horizon = time_input, horizon
        n_in = n_state + (0 if time_input == "none" else 1)
        widths = [n_in, *hidden, n_action]
        self.layers = nn.ModuleList(nn.Linear(i, o) for i, o in zip(widths[:-1], widths[1:]))
        # buffers, not parameters: `.to()` converts them, theta never holds them
        center, scale = normalization if normalization is not None else (None, None)
        if center is not None and scale is not None and not (len(center) == len(scale) == n_state):
            raise ValueError(f"the input map needs {n_state} centers and scales")
        self.register_buffer("input_center", None if center is None else torch.tensor(center, dtype=torch.float64),
                             persistent=False)
        self.register_buffer("input_scale", None if scale is None else torch.tensor(scale, dtype=torch.float64),
                             persistent=False)

    @property
    def normalization(self) -> tuple[list[float], list[float]] | None:
        """(center, scale) of the input map, or None (raw state inputs)."""
        if self.input_center is None or self.input_scale is None:
            return None
        return self.input_center.tolist(), self.input_scale.tolist()

    @property
    def architecture(self) -> list[int]:
        return [self.layers[0].in_features] + [l.out_features for l in self.layers]

    def time_feature(self, k: int) -> float:
        return float(k) if self.time_input == "raw" else float(k) / self.horizon

    def forward(self, s: torch.Tensor, k: int) -> torch.Tensor:
        if self.input_center is not None and self.input_scale is not None:
            s = (s - self.input_center) / self.input_scale
        first = self.layers[0]
        if self.time_input == "none":
            h = first(s)
        else:  # W [s; t] + b without concatenating: W_s s + (b + t W_t)
            w = first.weight
            h = torch.addmm(first.bias + self.time_feature(k) * w[:, -1], s, w[:, :-1].T)
        for layer in self.layers[1:]:
            h = layer(self._act(h))
        return h

    def forward_steps(self, s: torch.Tensor) -> torch.Tensor:
        """pi(s[:, k], k) for every step k at once: s [B, T, n] -> [B, T, m] (one batched pass
        instead of T calls: the warm start's imitation fit)."""
        if self.input_center is not None and self.input_scale is not None:
            s = (s - self.input_center) / self.input_scale
        first = self.layers[0]
        if self.time_input == "none":
            h = first(s)
        else:
            w = first.weight
            t = torch.tensor([self.time_feature(k) for k in range(s.shape[1])], dtype=s.dtype, device=s.device)
            h = s @ w[:, :-1].T + (first.bias + t[:, None] * w[:, -1])
        for layer in self.layers[1:]:
            h = layer(self._act(h))
        return h


class OpenLoopController(nn.Module):
    """A learnable action per step, ignoring the state (the open-loop baseline)."""

    def __init__(self, n_action: int, horizon: int, init: float = 0.0):
        super().__init__()
        self.actions = nn.Parameter(torch.full((horizon, n_action), float(init)))
        self.horizon = horizon

    def forward(self, s: torch.Tensor, k: int) -> torch.Tensor:
        return self.actions[k].expand(s.shape[0], -1)


def build_controller(cfg, n_state: int, n_action: int, horizon: int, seed: int = 0,
                     dtype=torch.float64, normalization=None) -> nn.Module:
    """A controller from a task's [controller] section, initialised from `seed` (N(0, init_std^2)),
    with the input map `normalization` (center, scale) resolved from the task (normalize.py)."""
    gen = torch.Generator().manual_seed(seed)
    if cfg.kind == "open_loop":
        ctrl = OpenLoopController(n_action, horizon)
        with torch.no_grad():
            ctrl.actions.normal_(0.0, cfg.init_std, generator=gen)
        return ctrl.to(dtype)
    ctrl = MLPController(n_state, n_action, list(cfg.hidden), cfg.time_input, horizon, cfg.activation,
                         normalization)
    gain = getattr(cfg, "output_gain", 1.0)
    with torch.no_grad():
        for p in ctrl.parameters():
            p.normal_(0.0, cfg.init_std, generator=gen)
        if gain != 1.0:  # the same draws, the output layer scaled: small initial actions
            ctrl.layers[-1].weight.mul_(gain)
            ctrl.layers[-1].bias.mul_(gain)
    return ctrl.to(dtype)


def load_weights_json(path: str | Path, n_state: int, n_action: int, horizon: int,
                      dtype=torch.float64) -> MLPController:
    """An MLP from a weights JSON: stlsynth's export format or the reference code's format.

    Export: {"inputs", "time_input": raw|normalized|none, "outputs", "layers": [{"weight",
    "bias", "activation"}]} (one of ACTIVATIONS on every hidden layer, "linear" on the last),
    and where the controller normalises its inputs "input_center" and "input_scale" (one per state).
    Reference: {"architecture", "time_input": "raw step k", "layers": [{"weight", "bias"}]}
    (tanh hidden, linear output, raw k).
    """
    path = Path(path)
    text = read_text(path, "weights")
    try:
        data = json.loads(text)
        layers = data["layers"]
        weights = [torch.tensor(l["weight"], dtype=dtype) for l in layers]
        biases = [torch.tensor(l["bias"], dtype=dtype) for l in layers]
        if not weights or not isinstance(data, dict):
            raise ValueError("no layers")
        if any(w.ndim != 2 for w in weights) or any(b.ndim != 1 for b in biases):
            raise ValueError("every weight must be a matrix and every bias a vector")
    except (ValueError, KeyError, TypeError, IndexError, RecursionError) as exc:
        raise StlsynthError(f"not a controller weights file ({type(exc).__name__}: {exc})",
                            file=str(path)) from None
    if not all(bool(torch.isfinite(t).all()) for t in weights + biases):
        raise StlsynthError("the weights are not all finite numbers (NaN or infinity)", file=str(path))
    tin = str(data.get("time_input", "raw"))
    time_input = "raw" if tin.startswith("raw") else tin
    if time_input not in ("raw", "normalized", "none"):
        raise StlsynthError(f"unknown time_input `{tin}`", file=str(path))
    activation = _hidden_activation(layers, data.get("activation_hidden"), path)
    n_in = n_state + (0 if time_input == "none" else 1)
    if weights[0].ndim != 2 or weights[0].shape[1] != n_in or weights[-1].shape[0] != n_action:
        raise StlsynthError(f"weights expect {weights[0].shape[1] if weights[0].ndim == 2 else '?'} inputs "
                            f"and {weights[-1].shape[0]} outputs; the model needs {n_in} inputs "
                            f"({n_state} states{'' if time_input == 'none' else ' + time'}) and {n_action} outputs",
                            file=str(path))
    hidden = [w.shape[0] for w in weights[:-1]]
    ctrl = MLPController(n_state, n_action, hidden, time_input, horizon, activation,
                         _input_map(data, n_state, path)).to(dtype)
    with torch.no_grad():
        for layer, w, b in zip(ctrl.layers, weights, biases):
            if layer.weight.shape != w.shape or layer.bias.shape != b.shape:
                raise StlsynthError("inconsistent layer shapes in the weights file", file=str(path))
            layer.weight.copy_(w)
            layer.bias.copy_(b)
    return ctrl


def _input_map(data: dict, n_state: int, path: Path) -> tuple[list[float], list[float]] | None:
    """A weights file's input map (center, scale), or None where it has none."""
    if "input_center" not in data and "input_scale" not in data:
        return None
    center, scale = data.get("input_center"), data.get("input_scale")
    ok = all(isinstance(v, list) and len(v) == n_state
             and all(isinstance(x, (int, float)) and not isinstance(x, bool) and math.isfinite(x) for x in v)
             for v in (center, scale))
    if not ok or any(x <= 0 for x in scale):  # type: ignore[union-attr]
        raise StlsynthError(f"`input_center` and `input_scale` must be lists of {n_state} finite numbers "
                            f"(one per state), the scales > 0", file=str(path))
    return [float(x) for x in center], [float(x) for x in scale]  # type: ignore[union-attr]


def _hidden_activation(layers: list, default, path: Path) -> str:
    """The one activation of a weights file's hidden layers (per layer, else the reference
    format's `activation_hidden`, else tanh); the output layer is linear."""
    names = [l.get("activation") if isinstance(l, dict) else None for l in layers]
    for n in [*names, default]:
        if n is not None and (not isinstance(n, str) or (n not in ACTIVATIONS and n != "linear")):
            raise StlsynthError(f"unsupported activation `{n}` (supported: {', '.join(ACTIVATIONS)}, "
                                f"linear)", file=str(path))
    hidden = {n for n in names[:-1] if n is not None} or {default or "tanh"}
    if names[-1] not in (None, "linear"):
        raise StlsynthError(f"the output layer's activation must be linear, not `{names[-1]}`", file=str(path))
    if len(hidden) > 1 or "linear" in hidden:
        raise StlsynthError(f"the hidden layers must share one activation of {', '.join(ACTIVATIONS)} "
                            f"(found {', '.join(sorted(hidden))})", file=str(path))
    return hidden.pop()
