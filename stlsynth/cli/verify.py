"""`stlsynth verify CONTROLLER.pt`: the statistical guarantee by order statistics."""

from __future__ import annotations

import sys
import time
from contextlib import contextmanager
from pathlib import Path

import typer

from .. import jsonout
from ..errors import StlsynthError
from .base import (
    ADDRESS_HELP,
    BACKEND_HELP,
    Backend,
    EngineName,
    app,
    choice,
    reproducible_option,
    torch_device,
    use_reproducible,
    user_errors,
)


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
           reproducible: bool | None = reproducible_option(),
           as_json: bool = typer.Option(False, "--json", help="Print the result as JSON."),
           backend: Backend = choice(Backend, Backend.local, "--backend", BACKEND_HELP),
           address: str | None = typer.Option(None, "--address", help=ADDRESS_HELP)) -> None:
    """Statistical verification: simulate M random initial states and bound the satisfaction probability."""
    use_reproducible(reproducible)  # first: before torch loads
    from ..backends import check_backend
    check_backend(backend.value, address)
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
    from ..backends import distributed
    from ..verify import Source, save, verify as run_verify
    trained = load_trained(controller, torch.float64)
    dev = str(torch_device(device))
    eng = make_engine(trained.task, trained.controller, torch.float64, dev, engine.value)
    with distributed(backend.value, address) as ex, _progress(samples, quiet=as_json) as progress:
        res = run_verify(trained.task, eng, trained.theta, samples=samples, coverage=coverage, ell=level,
                         seed=seed, noise=noise, batch_size=batch_size, progress=progress, executor=ex,
                         source=None if ex is None else Source(trained.data, engine.value, dev),
                         on_retry=lambda line: print(f"stlsynth: {line}", file=sys.stderr, flush=True))
    save(res, out, str(controller), trained.task)
    if as_json:
        print(jsonout.dumps(res.to_json()))
    else:
        _print(res, out, OUTPUTS)
    if not res.guarantee_holds:
        raise typer.Exit(2)


@contextmanager
def _progress(samples: int, quiet: bool):
    """A live bar on a terminal; elsewhere (a pipe, a log) plain lines on stderr, flushed as they
    happen -- a start line and one per tenth of the runs -- so they come before the report."""
    from rich.console import Console
    con = Console(stderr=True, highlight=False)
    if quiet:
        yield None
    elif con.is_terminal:
        from rich.progress import BarColumn, MofNCompleteColumn, Progress, TimeElapsedColumn, TimeRemainingColumn
        with Progress("verify", BarColumn(), MofNCompleteColumn(), TimeElapsedColumn(), TimeRemainingColumn(),
                      console=con) as bar:
            job = bar.add_task("runs", total=samples)
            yield lambda done, total: bar.update(job, completed=done)
    else:
        t0, shown = time.monotonic(), [0]
        print(f"verify: simulating {samples} runs", file=sys.stderr, flush=True)

        def line(done: int, total: int) -> None:
            if 10 * done // total > shown[0] or done == total:
                shown[0] = 10 * done // total
                print(f"verify: {done}/{total} runs, {time.monotonic() - t0:.1f} s", file=sys.stderr, flush=True)
        yield line


def _print(res, out: Path, outputs: tuple[str, ...]) -> None:
    """The plain verdict first, then the order statistic and the delta1 -> delta2 table; every
    user text is escaped (it is not rich markup)."""
    from rich.console import Console
    from rich.markup import escape
    from rich.table import Table

    from ..verify import details, headline
    pr = Console(highlight=False)
    verdict, text = headline(res)
    colour = "green" if res.guarantee_holds else "red"
    pr.print(f"[{colour}]{verdict}[/{colour}]: {escape(text)}")
    init = ", ".join(f"{k} = {v:.6g}" for k, v in res.worst_initial_state.items())
    pr.print(f"worst run from ({escape(init)}); empirical satisfaction {100 * res.empirical_satisfaction:.3f} %")
    pr.print(f"\n{escape(details(res))}")
    t = Table("coverage delta1", "confidence delta2", title="Pr\\[ Pr\\[R < R_(l)] >= delta1 ] >= delta2")
    for c, d in res.table:
        t.add_row(f"{c:g}", f"{d:.4g}")
    pr.print(t)
    o = escape(str(out))
    pr.print(f"reports: {o}/verify.md, {o}/verify.json, {o}/robustness_hist.png, {o}/verify_signals.png "
             f"({res.runtime_s:.1f} s)")
