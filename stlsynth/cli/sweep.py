"""`stlsynth sweep TASK.toml --seeds 0-7 [--set key=v1,v2 ...] --out DIR`: train every (setting,
seed) of a grid on the local pool or Ray, and tabulate how each setting did."""

from __future__ import annotations

import sys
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
    check_time_limit,
    choice,
    parse_params,
    parse_sets,
    reproducible_option,
    torch_device,
    use_reproducible,
    user_errors,
)


@app.command()
@user_errors
def sweep(task_file: Path = typer.Argument(..., metavar="TASK.toml", help="The task to train."),
          out: Path = typer.Option(..., "--out", help="Folder for sweep.csv, sweep.json and runs/<setting>/seed-<S>/."),
          seeds: str = typer.Option("0-7", "--seeds", help="Seeds, e.g. 0-7 or 0,3,5."),
          set_: list[str] | None = typer.Option(None, "--set", help="A grid axis KEY=V1,V2,... (repeat for more "
                                                "axes; one value: the same for every run)."),
          validate: int | None = typer.Option(None, "--validate", help="Held-out check samples per run "
                                              "(sets train.validate = N)."),
          param: list[str] | None = typer.Option(None, "--param", help="Override a spec param, e.g. K=500."),
          max_iterations: int | None = typer.Option(None, "--max-iterations", help="Iteration cap per run."),
          time_limit: float | None = typer.Option(None, "--time-limit", metavar="SECONDS",
                                                  help="Stop each run after SECONDS of its own (checkpoint and "
                                                  "reports kept; it counts as not satisfied)."),
          backend: Backend = choice(Backend, Backend.local, "--backend", BACKEND_HELP),
          address: str | None = typer.Option(None, "--address", help=ADDRESS_HELP),
          workers: int | None = typer.Option(None, "--workers", help="Runs at once (default: every core of "
                                             "this machine, or of the Ray cluster)."),
          device: str = typer.Option("cpu", help="cpu | cuda"),
          engine: EngineName = choice(EngineName, EngineName.auto, "--engine", "auto | numba | torch"),
          force: bool = typer.Option(False, "--force", help="Overwrite an earlier sweep's tables in --out."),
          reproducible: bool | None = reproducible_option(),
          as_json: bool = typer.Option(False, "--json", help="Print the per-setting summary as JSON.")) -> None:
    """Train every (setting, seed) of a grid; tabulate success, iterations, seconds and final robustness."""
    portable = use_reproducible(reproducible)  # first: before torch loads (the pool's workers inherit it)
    from ..backends import check_backend
    from ..sweep import Setting, grid, merge, parse_seeds, run_sweep
    check_backend(backend.value, address)
    if max_iterations is not None and max_iterations < 1:
        raise StlsynthError("--max-iterations must be >= 1")
    check_time_limit(time_limit)
    if workers is not None and workers < 1:
        raise StlsynthError("--workers must be >= 1")
    base: dict = {}
    if validate is not None:
        if validate < 0:
            raise StlsynthError("--validate must be >= 0")
        base = {"train": {"validate": validate}}
    settings = [Setting.of(items, merge(base, parse_sets(items))) for items in grid(set_)]
    try:
        doc = run_sweep(task_file, out, parse_seeds(seeds), settings, params=parse_params(param),
                        max_iterations=max_iterations, time_limit=time_limit, device=str(torch_device(device)),
                        engine=engine.value,
                        backend=backend.value, address=address, workers=workers, force=force,
                        reproducible=portable,
                        on_row=None if as_json else _row,
                        on_notice=lambda line: print(f"stlsynth: {line}", file=sys.stderr, flush=True))
    except KeyboardInterrupt:
        print(f"stlsynth: interrupted; the finished runs are in {out / 'sweep.csv'}", file=sys.stderr)
        raise typer.Exit(130) from None
    if as_json:
        print(jsonout.dumps(doc["summary"]))
    else:
        _table(doc, out)


def _row(r: dict) -> None:
    """One line per finished run, on stderr as it happens."""
    if "error" in r:
        what = f"ERR {r['error']}"
    else:
        what = (f"{'ok ' if r['success'] else 'DNF'} it {r['iterations']} {r['seconds']:.1f} s "
                f"(wall {r['wall_s']:.1f} s{', ' + r['stop'] if r['stop'] == 'time_limit' else ''}) "
                f"rho {r['robustness']:.4g}" + (f" validation {r['validation']:.3f}" if "validation" in r else ""))
    print(f"{r['setting']} seed {r['seed']}: {what}", file=sys.stderr, flush=True)


def _table(doc: dict, out: Path) -> None:
    """Per setting: successes, the median and p90 of iterations, seconds and final robustness."""
    from rich.console import Console
    from rich.markup import escape
    from rich.table import Table
    validated = any(e["median_validation"] is not None for e in doc["summary"])
    t = Table("setting", "success", "median it", "p90 it", "median s", "p90 s", "median wall s", "p90 wall s",
              "median rho", "p90 rho",
              *(["median validation"] if validated else []),
              title=f"sweep of {len(doc['seeds'])} seed(s) x {len(doc['settings'])} setting(s)")

    def f(x, fmt: str) -> str:
        return "-" if x is None else format(x, fmt)
    for e in doc["summary"]:
        t.add_row(escape(e["setting"]), f"{e['successes']}/{e['runs']}", f(e["median_iterations"], ".0f"),
                  f(e["p90_iterations"], ".0f"), f(e["median_seconds"], ".1f"), f(e["p90_seconds"], ".1f"),
                  f(e["median_wall_s"], ".1f"), f(e["p90_wall_s"], ".1f"),
                  f(e["median_robustness"], ".4g"), f(e["p90_robustness"], ".4g"),
                  *([f(e["median_validation"], ".3f")] if validated else []))
    con = Console(highlight=False)
    con.print(t)
    o = escape(str(out))
    con.print(f"tables: {o}/sweep.csv, {o}/sweep.json; each run's files in {o}/runs/")
