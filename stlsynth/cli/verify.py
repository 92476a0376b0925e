"""`stlsynth verify CONTROLLER.pt`: the statistical guarantee by order statistics."""

from __future__ import annotations

from pathlib import Path

import typer

from .. import jsonout
from ..errors import StlsynthError
from .base import EngineName, app, choice, torch_device, user_errors


@app.command()
@user_errors
def verify(controller: Path = typer.Argument(..., metavar="CONTROLLER.pt", help="A checkpoint from `stlsynth train`."),
           samples: int = typer.Option(100_000, "--samples", help="M, the number of i.i.d. initial states."),
           coverage: float = typer.Option(0.9998, help="delta1 of the guarantee Pr\\[Pr\\[satisfy] >= delta1] >= delta2."),
           level: int | None = typer.Option(None, "--level", help="The order statistic l (default ceil((M+1)(1-1e-4)))."),
           seed: int = typer.Option(0, help="Seed of the initial states and noise."),
           noise: bool | None = typer.Option(None, "--noise/--no-noise", help="Simulate the task's noise (default: if it has any)."),
           batch_size: int = typer.Option(2000, "--batch-size", help="Runs simulated at once (bounds memory)."),
           device: str = typer.Option("cpu", help="cpu | cuda"),
           engine: EngineName = choice(EngineName, EngineName.auto, "--engine", "auto | numba | torch"),
           out: Path | None = typer.Option(None, "--out", help="Folder for verify.json/.md and robustness_hist.png "
                                              "(default: the checkpoint's folder)."),
           force: bool = typer.Option(False, "--force", help="Overwrite existing verification files."),
           as_json: bool = typer.Option(False, "--json", help="Print the result as JSON.")) -> None:
    """Statistical verification: simulate M random initial states and bound the satisfaction probability."""
    if samples < 1:
        raise StlsynthError("--samples must be >= 1")
    if batch_size < 1:
        raise StlsynthError("--batch-size must be >= 1")
    if not 0 < coverage < 1:
        raise StlsynthError("--coverage must be in (0, 1)")
    if level is not None and not 1 <= level <= samples:
        raise StlsynthError(f"--level must be in 1..{samples}")
    from ..verify import OUTPUTS, prepare_folder
    out = out if out is not None else controller.parent
    prepare_folder(out, force)  # before the runs: a folder that cannot be written fails fast
    import torch

    from ..artifacts import load_trained, make_engine
    from ..verify import save, verify as run_verify
    trained = load_trained(controller, torch.float64)
    dev = str(torch_device(device))
    eng = make_engine(trained.task, trained.controller, torch.float64, dev, engine.value)
    from rich.console import Console
    from rich.progress import BarColumn, MofNCompleteColumn, Progress, TimeElapsedColumn, TimeRemainingColumn
    con = Console(stderr=True, highlight=False)
    bar = Progress("verify", BarColumn(), MofNCompleteColumn(), TimeElapsedColumn(), TimeRemainingColumn(),
                   console=con, disable=as_json)
    with bar:
        job = bar.add_task("runs", total=samples)
        res = run_verify(trained.task, eng, trained.theta, samples=samples, coverage=coverage, ell=level,
                         seed=seed, noise=noise, batch_size=batch_size,
                         progress=lambda done, total: bar.update(job, completed=done))
    save(res, out, str(controller))
    if as_json:
        print(jsonout.dumps(res.to_json()))
    else:
        _print(res, out, OUTPUTS)
    if not res.guarantee_holds:
        raise typer.Exit(2)


def _print(res, out: Path, outputs: tuple[str, ...]) -> None:
    """The guarantee table and the worst run; every user text is escaped (it is not rich markup)."""
    from rich.console import Console
    from rich.markup import escape
    from rich.table import Table
    pr = Console(highlight=False)
    t = Table("coverage delta1", "confidence delta2", title=f"l = {res.ell} of M = {res.samples}, R_(l) = {res.R_ell:.6g}")
    for c, d in res.table:
        t.add_row(f"{c:g}", f"{d:.4g}")
    pr.print(t)
    if res.guarantee_holds:
        pr.print(f"[green]guarantee holds[/green]: Pr\\[ Pr\\[satisfy] >= {res.coverage:g} ] >= {res.confidence:.4g}")
    else:
        pr.print(f"[red]guarantee does not hold[/red]: R_(l) = {res.R_ell:.6g} >= 0")
    pr.print(f"empirical satisfaction {100 * res.empirical_satisfaction:.3f} % of {res.samples} runs"
             f"{' (with noise)' if res.noise else ''}; min robustness {res.min_robustness:.6g}")
    init = ", ".join(f"{k} = {v:.6g}" for k, v in res.worst_initial_state.items())
    cr = res.worst_critical
    where = "" if cr["line"] is None else f" (line {cr['line']})"
    pr.print(f"worst run #{res.worst_index} from ({escape(init)}): `{escape(cr['predicate'])}` "
             f"at step {cr['time']}{where}")
    o = escape(str(out))
    pr.print(f"reports: {o}/verify.md, {o}/verify.json, {o}/robustness_hist.png ({res.runtime_s:.1f} s)")
