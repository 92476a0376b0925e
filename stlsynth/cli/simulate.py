"""`stlsynth simulate TARGET`: roll the closed loop out, report the robustness per initial state."""

from __future__ import annotations

from pathlib import Path

import typer

from .. import jsonout
from ..errors import StlsynthError
from .base import (
    DType,
    app,
    choice,
    parse_params,
    refuse_existing,
    reproducible_option,
    torch_device,
    use_reproducible,
    user_errors,
)


@app.command()
@user_errors
def simulate(target: Path = typer.Argument(..., help="A task .toml (random initial weights from --seed) "
                                           "or a trained controller .pt."),
             samples: int | None = typer.Option(None, help="Simulate the first N runs of --seed (uniform "
                                                   "initial states, the task's noise: the runs `verify --seed` "
                                                   "draws first) instead of the training states."),
             seed: int = typer.Option(0, help="Seed for initial weights and sampled states."),
             csv: Path | None = typer.Option(None, "--csv", help="Write one CSV per trajectory here."),
             plot: Path | None = typer.Option(None, "--plot", help="Write a PNG of the signals over time (beside the task's \\[plot] plane if it has one)."),
             as_json: bool = typer.Option(False, "--json", help="Print one JSON object."),
             device: str = typer.Option("cpu", help="cpu or cuda."),
             dtype: DType = choice(DType, DType.float64, "--dtype", "float32 or float64."),
             weights: Path | None = typer.Option(None, "--weights", help="Controller weights JSON "
                                                    "(export format or the reference code's format)."),
             param: list[str] | None = typer.Option(None, "--param", help="Override a spec param."),
             reproducible: bool | None = reproducible_option(),
             force: bool = typer.Option(False, "--force", help="Overwrite existing output files.")) -> None:
    """Roll the closed loop out and report the robustness per initial state."""
    use_reproducible(reproducible)  # first: before torch loads
    from .. import simulate as sim
    if samples is not None and samples < 1:
        raise StlsynthError("--samples must be >= 1")
    refuse_existing(plot, force)
    dt = dtype.torch
    task, ctrl = sim.controller(target, parse_params(param), weights, seed, dt)
    dev = torch_device(device)
    s0, noise = sim.start_states(task, samples, seed, dt)
    run = sim.simulate(task, ctrl, s0, noise, dev)
    rob = run.robustness
    states_np, actions_np = run.states.cpu().numpy(), run.actions.cpu().numpy()
    if csv is not None:
        sim.write_csvs(csv, task, states_np, actions_np, force)
    if plot is not None:
        from ..plot import plot_simulation
        plot_simulation(plot, task, states_np, rob.numpy(), run.critical)
    if as_json:
        print(jsonout.dumps({"robustness": [float(r) for r in rob], "min_robustness": float(rob.min()),
                             "initial_states": run.s0.cpu().tolist()}))
        return
    _print(task, run, plot, csv)


def _print(task, run, plot: Path | None, csv: Path | None) -> None:
    """The table of runs; every user text is escaped (it is not rich markup)."""
    from rich.console import Console
    from rich.markup import escape
    from rich.table import Table
    rob, crit = run.robustness, run.critical
    con = Console(highlight=False)
    t = Table("#", "initial state", "robustness", "", "critical predicate (step)",
              title=f"{escape(str(task.path))} ({len(rob)} initial states, K = {task.steps})")
    for i in range(len(rob)):
        init = ", ".join(f"{v:.4g}" for v in run.s0[i].cpu().tolist())
        r = float(rob[i])
        pid = int(crit.pred[i])
        t.add_row(str(i), init, f"{r:.6g}", "[green]ok[/green]" if r > 0 else "[red]violated[/red]",
                  f"{escape(run.spec.predicate_text(pid))} ({int(crit.time[i])})")
    con.print(t)
    con.print(f"min robustness {float(rob.min()):.6g}; {int((rob > 0).sum())}/{len(rob)} satisfy the spec")
    if plot is not None:
        con.print(f"plot: {escape(str(plot))}")
    if csv is not None:
        con.print(f"CSV traces: {escape(str(csv))}/")
