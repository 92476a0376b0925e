"""Export a trained controller: ONNX (for NN verifiers and runtimes), TorchScript (libtorch/C++)
and a plain JSON of the layers (any language).

Every format computes the same function: `action = pi(state, k)`, the raw network output; the
time feature (k, k/K, or none, per the checkpoint) is computed inside the exported graph from
the integer step k, so a caller passes the step as is; so is the controller's fixed input map
x = (state - input_center) / input_scale where it has one (ONNX Sub and Div nodes; the JSON's
"input_center" and "input_scale", one per input, absent for raw states).  Hidden layers use the controller's
activation (tanh, relu or softplus: ONNX Tanh, Relu and Softplus nodes -- ONNX's Softplus has
no linear threshold, so past 20 it differs from torch's by under 2e-9 -- and the JSON's per-layer
"activation"); the output layer is linear.  `include_inputs` adds a second output,
the model's derived `[inputs]` (saturations such as `v = tanh(0.5*a1) + 1`), i.e. what the plant
actually receives.
"""

from __future__ import annotations

import contextlib
import logging
import sys
import warnings
from pathlib import Path

import torch
from torch import nn

from . import jsonout
from .atomic import atomic_write
from .errors import StlsynthError

FORMATS = ("onnx", "torchscript", "json")


class Policy(nn.Module):
    """pi(state [B, n], k [B, 1]) -> action [B, m] (and plant inputs [B, p] if `dynamics`)."""

    input_center: torch.Tensor
    input_scale: torch.Tensor

    def __init__(self, ctrl, dynamics=None):
        super().__init__()
        self.layers = nn.ModuleList(nn.Linear(l.in_features, l.out_features, dtype=l.weight.dtype)
                                    for l in ctrl.layers)
        with torch.no_grad():
            for dst, src in zip(self.layers, ctrl.layers):
                dst.weight.copy_(src.weight)
                dst.bias.copy_(src.bias)
        self.time_input = ctrl.time_input
        norm = ctrl.normalization
        self.normalized = norm is not None
        dtype = ctrl.layers[0].weight.dtype
        self.register_buffer("input_center", torch.tensor(norm[0] if norm else [], dtype=dtype))
        self.register_buffer("input_scale", torch.tensor(norm[1] if norm else [], dtype=dtype))
        from .dynamics.controller import ACTIVATIONS
        self.activation, self._act = ctrl.activation, ACTIVATIONS[ctrl.activation]
        self.time_scale = 1.0 if ctrl.time_input == "raw" else 1.0 / ctrl.horizon
        self.dynamics = dynamics
        self.input_names = [n for n, _ in dynamics.input_exprs] if dynamics is not None else []

    def forward(self, state: torch.Tensor, k: torch.Tensor):
        x = (state - self.input_center) / self.input_scale if self.normalized else state
        if self.time_input != "none":
            x = torch.cat([x, k.to(state.dtype) * self.time_scale], dim=1)
        last = len(self.layers) - 1
        for i, layer in enumerate(self.layers):
            x = layer(x)
            if i < last:
                x = self._act(x)
        if self.dynamics is None:
            return x
        env = self.dynamics.inputs(state, x)
        return x, torch.stack([env[n] for n in self.input_names], dim=1)


def to_json(ctrl, task) -> dict:
    layers = list(ctrl.layers)
    doc = {
        "format": "stlsynth-controller-json", "version": 1,
        "inputs": list(task.states), "time_input": ctrl.time_input, "horizon": task.steps,
        "outputs": list(task.model.actions),
    }
    if ctrl.normalization is not None:  # x = (state - input_center) / input_scale enters the first layer
        doc.update(input_center=ctrl.normalization[0], input_scale=ctrl.normalization[1])
    doc["layers"] = [{"weight": l.weight.detach().double().tolist(), "bias": l.bias.detach().double().tolist(),
                      "activation": ctrl.activation if i < len(layers) - 1 else "linear"}
                     for i, l in enumerate(layers)]
    return doc


def export(ctrl, task, fmt: str, out: Path, dtype=torch.float32, include_inputs: bool = False) -> None:
    from .dynamics.controller import MLPController
    if fmt not in FORMATS:
        raise StlsynthError(f"--format must be one of {', '.join(FORMATS)}, got `{fmt}`")
    if not isinstance(ctrl, MLPController):
        raise StlsynthError("only MLP feedback controllers can be exported (this one is open loop)")
    if fmt == "json":
        atomic_write(out, lambda p: p.write_text(jsonout.dumps(to_json(ctrl, task)) + "\n"))
        return
    with warnings.catch_warnings():  # tracer/exporter chatter about constants and deprecations
        warnings.simplefilter("ignore")
        logging.getLogger("torch.onnx").setLevel(logging.ERROR)
        _export_graph(ctrl, task, fmt, out, dtype, include_inputs)


def _export_graph(ctrl, task, fmt: str, out: Path, dtype, include_inputs: bool) -> None:
    policy = Policy(ctrl, task.dynamics() if include_inputs else None).to(dtype).eval()
    n = len(task.states)
    example = (torch.zeros(2, n, dtype=dtype), torch.zeros(2, 1, dtype=dtype))
    if fmt == "torchscript":
        with torch.no_grad():
            traced = torch.jit.trace(policy, example, check_trace=False)
        atomic_write(out, lambda p: traced.save(str(p)))
        return
    outputs = ["action", "plant_input"] if include_inputs else ["action"]

    def write_onnx(p: Path) -> None:
        batch = torch.export.Dim("batch", min=1)
        with contextlib.redirect_stdout(sys.stderr), torch.no_grad():
            prog = torch.onnx.export(policy, example, input_names=["state", "k"], output_names=outputs,
                                     dynamic_shapes=({0: batch}, {0: batch}), dynamo=True, verbose=False)
            prog.save(str(p))
    atomic_write(out, write_onnx)
