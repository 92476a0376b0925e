"""`stlsynth export CONTROLLER.pt --format F --out FILE`: the controller for deployment or verifiers."""

from __future__ import annotations

import sys
from pathlib import Path

import typer

from .base import DType, ExportFormat, app, choice, refuse_existing, user_errors


@app.command("export")
@user_errors
def export_cmd(controller: Path = typer.Argument(..., metavar="CONTROLLER.pt", help="A checkpoint from `stlsynth train`."),
               fmt: ExportFormat = choice(ExportFormat, ..., "--format", "onnx | torchscript | json"),
               out: Path = typer.Option(..., "--out", help="The file to write."),
               dtype: DType = choice(DType, DType.float32, "--dtype", "float32 | float64 (onnx, torchscript)."),
               include_inputs: bool = typer.Option(False, "--include-inputs",
                                                   help="Also output the model's derived \\[inputs] (saturations)."),
               force: bool = typer.Option(False, "--force", help="Overwrite FILE.")) -> None:
    """Export the trained controller for deployment or verification tools."""
    refuse_existing(out, force)
    import torch

    from ..artifacts import load_trained
    from ..export import export
    trained = load_trained(controller, torch.float64)
    task = trained.task
    export(trained.controller, task, fmt.value, out, dtype.torch, include_inputs)
    print(f"wrote {out} ({fmt.value}: inputs state [batch, {len(task.states)}] = ({', '.join(task.states)}) and "
          f"step k [batch, 1]; outputs action [batch, {len(task.model.actions)}]"
          f"{' and plant_input' if include_inputs and fmt.value != 'json' else ''})", file=sys.stderr)
