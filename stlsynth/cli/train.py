"""`stlsynth train TASK.toml`: one run, or a portfolio of seeded attempts (--restarts)."""

from __future__ import annotations

import sys
import time
from dataclasses import replace
from pathlib import Path

import typer

from .. import jsonout
from ..errors import StlsynthError
from ..train.request import TrainRequest
from .base import (
    ADDRESS_HELP,
    BACKEND_HELP,
    Algorithm,
    Backend,
    EngineName,
    app,
    check_time_limit,
    choice,
    parse_params,
    parse_sets,
    reproducible_option,
    torch_device,
    use_reproducible,
    user_errors,
)

JSON_KEYS = ("robustness", "iterations", "runtime_s", "controller", "updates", "satisfied", "stop_reason",
             "validation_rate")


@app.command()
@user_errors
def train(task_file: Path = typer.Argument(..., metavar="TASK.toml", help="The task to train."),
          out: Path | None = typer.Option(None, "--out", help="Output folder (default: runs/<task folder name>)."),
          seed: int | None = typer.Option(None, help="Seed (initial weights and all sampling); overrides train.seed."),
          algorithm: Algorithm | None = choice(Algorithm, None, "--algorithm",
                                                  "dropout (Algorithm 1) | standard (Algorithm 2)."),
          max_iterations: int | None = typer.Option(None, "--max-iterations", help="Iteration cap."),
          time_limit: float | None = typer.Option(None, "--time-limit", metavar="SECONDS",
                                                  help="Stop after the iteration in progress once this much "
                                                  "wall-clock time has passed (checkpoint and reports as "
                                                  "at the cap; exit 2); overrides train.stop.time_limit."),
          validate: int | None = typer.Option(None, "--validate", metavar="N",
                                              help="Also check N initial states drawn from the initial box "
                                              "(stop only when they satisfy too); overrides train.validate."),
          device: str = typer.Option("cpu", help="cpu | cuda"),
          engine: EngineName = choice(EngineName, EngineName.auto, "--engine",
                                      "auto (compiled numba kernels on CPU, else torch) | numba | torch."),
          resume: bool = typer.Option(False, "--resume", help="Continue the run in --out from its checkpoint."),
          force: bool = typer.Option(False, "--force", help="Overwrite an existing run in --out."),
          faithful: bool = typer.Option(False, "--faithful", help="The paper's Algorithm 1 as published (lr 1e-3, "
                                        "unguarded re-smoothing, no restarts): to rerun its tables."),
          quiet: bool = typer.Option(False, "--quiet", help="No progress bar; a plain log line every 50 iterations."),
          as_json: bool = typer.Option(False, "--json", help="Print the summary as JSON."),
          restarts: int = typer.Option(1, "--restarts", help="Independent attempts (seeds S, S+1, ...) in parallel; "
                                       "the first to satisfy the spec stops the others."),
          workers: int | None = typer.Option(None, "--workers", help="Worker processes for --restarts "
                                                "(default: min(restarts, CPU cores); on Ray: all at once)."),
          reproducible: bool | None = reproducible_option(),
          set_: list[str] | None = typer.Option(None, "--set", help="Override a task key, e.g. train.N1=60."),
          param: list[str] | None = typer.Option(None, "--param", help="Override a spec param, e.g. K=500."),
          backend: Backend = choice(Backend, Backend.local, "--backend", "Where --restarts' attempts run: "
                                    + BACKEND_HELP),
          address: str | None = typer.Option(None, "--address", help=ADDRESS_HELP)) -> None:
    """Train a controller for a task (Algorithm 1 by default) and write checkpoint and reports."""
    portable = use_reproducible(reproducible)  # first: before torch loads
    from ..backends import check_backend
    check_backend(backend.value, address)
    if backend != Backend.local and restarts < 2:
        raise StlsynthError("--backend ray runs the attempts of --restarts R (R >= 2); a single run trains here")
    started = time.time()  # --time-limit counts from here
    overrides = parse_sets(set_)
    if seed is not None:
        overrides.setdefault("train", {})["seed"] = seed
    if faithful:
        overrides.setdefault("train", {})["faithful"] = True
    if algorithm is not None:
        overrides.setdefault("train", {})["algorithm"] = algorithm.value
    if validate is not None:
        if validate < 0:
            raise StlsynthError("--validate must be >= 0 (0: no validation states)")
        overrides.setdefault("train", {})["validate"] = validate
    if max_iterations is not None and max_iterations < 1:
        raise StlsynthError("--max-iterations must be >= 1")
    check_time_limit(time_limit)
    if resume and (overrides or param):
        raise StlsynthError("--resume continues the run as it was; only --max-iterations and --time-limit may change")
    dev = str(torch_device(device))
    if restarts < 1:
        raise StlsynthError("--restarts must be >= 1")
    if restarts > 1 and resume:
        raise StlsynthError("--resume continues a single run; resume one of DIR/attempts/N instead")
    request = TrainRequest(task=task_file, out=out if out is not None else Path("runs") / task_file.resolve().parent.name,
                           params=parse_params(param), overrides=overrides, device=dev, engine=engine.value,
                           resume=resume, force=force, max_iterations=max_iterations, restarts=restarts,
                           workers=workers, time_limit_s=time_limit, started=started,
                           backend=backend.value, address=address,
                           reproducible=portable)
    run = _portfolio if restarts > 1 else _single
    summary = run(request, quiet=quiet or as_json, report=not as_json)
    if as_json:
        extra = {}
        if restarts > 1:
            pf = summary["portfolio"]
            extra = {"attempt": pf["winner"], "seed": pf["seed"], "restarts": restarts}
        print(jsonout.dumps({**{k: summary[k] for k in JSON_KEYS}, **extra}))
    if not summary["satisfied"]:
        raise typer.Exit(2)


def _single(request: TrainRequest, quiet: bool, report: bool) -> dict:
    from ..train.progress import Progress
    from ..train.run import Interrupted, train as run_train
    progress = Progress(quiet=quiet)
    try:
        with progress:
            summary = run_train(request, on_start=progress.start, on_record=progress.update,
                                on_event=progress.say)
    except Interrupted as exc:
        print(f"stlsynth: interrupted; checkpoint saved to {exc.summary['controller']} "
              f"(continue with --resume)", file=sys.stderr)
        raise typer.Exit(130) from None
    _announce_stop(summary)
    if report:
        progress.summary(summary, request.out)
    return summary


def _portfolio(request: TrainRequest, quiet: bool, report: bool) -> dict:
    from ..task import load_task
    from ..train.portfolio import train_portfolio
    from ..train.progress import PortfolioProgress
    task = load_task(request.task, request.params, request.overrides or None)  # validate before spawning
    for line in task.config.notices:
        print(line, file=sys.stderr)
    task.check_training(len(task.train_states(task.config.train.seed)))
    if request.time_limit_s is None and task.config.train.stop.time_limit is not None:
        request = replace(request, time_limit_s=task.config.train.stop.time_limit)  # one deadline for all
    out = request.out
    try:
        cap = request.max_iterations or task.config.train.max_iterations
        with PortfolioProgress(request.restarts, cap, quiet, task.config.train.stall.iterations) as prog:
            summary = train_portfolio(request, seed=task.config.train.seed, on_event=prog.update,
                                      on_notice=lambda line: print(f"stlsynth: {line}", file=sys.stderr))
    except KeyboardInterrupt:  # the attempts checkpoint themselves, like a single run
        print(f"stlsynth: interrupted; each attempt's checkpoint is in {out / 'attempts'}/N "
              f"(continue one with --resume --out {out / 'attempts'}/N)", file=sys.stderr)
        raise typer.Exit(130) from None
    _announce_stop(summary)
    if report:
        prog.summary(summary, out)
    return summary


def _announce_stop(summary: dict) -> None:
    """A run that stopped at its time limit says so (also with --json: on stderr)."""
    from ..train.reports import stop_line
    line = stop_line(summary)
    if line is not None:
        print(f"stlsynth: {line}", file=sys.stderr, flush=True)
