"""`stlsynth sweep TASK --seeds 0-7 [--set key=v1,v2 ...] --out DIR`: the grid of (setting, seed)
training runs, each one `train` run, on the local process pool or a Ray cluster.

Every run trains in a scratch folder on its worker and sends its files back as bytes (no
shared file system); DIR/runs/<setting>/seed-<S>/ holds them.  DIR/sweep.csv and sweep.json
are rewritten after every finished run, so Ctrl-C (which cancels the rest) keeps what is done.

Plain tasks rather than Ray Tune: the grid is fixed up front and a run stops itself at its
iteration cap, so Tune's trial scheduling and early stopping have nothing to decide, while its
per-trial actors and result logging cost seconds per run (see bench/scale.py).
"""

from __future__ import annotations

import csv
import io
import itertools
import json
import re
import tempfile
import time
from pathlib import Path
from typing import Optional

import numpy as np

from . import jsonout
from .atomic import atomic_text, atomic_write
from .errors import StlsynthError

COLUMNS = ("setting", "seed", "success", "iterations", "seconds", "robustness", "error")


def parse_seeds(text: str) -> list[int]:
    """`0-7`, `0,3,5` or `100-103,200` -> the seed list."""
    out: list[int] = []
    for part in text.split(","):
        lo, sep, hi = part.strip().partition("-")
        try:
            out += list(range(int(lo), int(hi) + 1)) if sep else [int(lo)]
        except ValueError:
            raise StlsynthError(f"--seeds: expected e.g. 0-7 or 0,3,5, got `{text}`") from None
    if not out:
        raise StlsynthError(f"--seeds: no seeds in `{text}`")
    return sorted(set(out))


def grid(sets: list[str] | None) -> list[list[str]]:
    """`["train.lr=1e-3,3e-3", "train.N1=30"]` -> every combination as `--set` items."""
    axes = []
    for item in sets or []:
        key, sep, values = item.partition("=")
        if not sep or not key.strip() or not values.strip():
            raise StlsynthError(f"--set expects key=v1,v2,..., got `{item}`")
        axes.append([f"{key.strip()}={v.strip()}" for v in _split(values)])
    return [list(c) for c in itertools.product(*axes)] if axes else [[]]


def _split(values: str) -> list[str]:
    """Split on commas outside brackets and quotes, so `{x=1,y=2}` and `[1,2]` stay one value."""
    out, depth, quote, cur = [], 0, None, ""
    for ch in values:
        if quote:
            quote = None if ch == quote else quote
        elif ch in "\"'":
            quote = ch
        elif ch in "[{":
            depth += 1
        elif ch in "]}":
            depth -= 1
        elif ch == "," and depth == 0:
            out.append(cur)
            cur = ""
            continue
        cur += ch
    out.append(cur)
    return [v for v in out if v.strip()]


def label(items: list[str]) -> str:
    return " ".join(items) if items else "default"


def slug(items: list[str]) -> str:
    return re.sub(r"[^A-Za-z0-9_.=+-]+", "_", "+".join(items)) or "default"


def sweep_run(task_path: str, texts: dict, overrides: dict, params: dict, seed: int, max_iterations,
              device: str, engine_name: str) -> dict:
    """One (setting, seed) run on a worker: its row and its files."""
    from .backends import fault_point, single_threaded
    single_threaded()
    fault_point("sweep", seed)
    from .train.run import OUTPUTS, Interrupted, train
    over = json.loads(json.dumps(overrides))
    over.setdefault("train", {})["seed"] = seed
    with tempfile.TemporaryDirectory(prefix="stlsynth-sweep-") as tmp:
        out = Path(tmp) / "run"
        try:
            s = train(Path(task_path), out, params=params, overrides=over, device=device, engine_name=engine_name,
                      force=True, max_iterations=max_iterations, texts=texts)
        except Interrupted as exc:
            s = exc.summary
        except StlsynthError as exc:
            return {"row": {"seed": seed, "success": False, "error": str(exc)}, "files": {}}
        files = {f: (out / f).read_bytes() for f in OUTPUTS if (out / f).exists()}
    return {"row": {"seed": seed, "success": bool(s["satisfied"]), "iterations": int(s["iterations"]),
                    "seconds": round(float(s["runtime_s"]), 3), "robustness": float(s["robustness"])},
            "files": files}


def summarize(rows: list[dict], settings: list[str]) -> list[dict]:
    """Per setting: successes, and the median and p90 of iterations, seconds and robustness."""
    out = []
    for s in settings:
        mine = [r for r in rows if r["setting"] == s and "iterations" in r]
        entry = {"setting": s, "runs": len([r for r in rows if r["setting"] == s]),
                 "successes": sum(bool(r["success"]) for r in mine)}
        for col in ("iterations", "seconds", "robustness"):
            vals = np.array([r[col] for r in mine], dtype=float)
            entry[f"median_{col}"] = float(np.median(vals)) if len(vals) else None
            entry[f"p90_{col}"] = float(np.percentile(vals, 90)) if len(vals) else None
        out.append(entry)
    return out


def write_tables(out: Path, rows: list[dict], settings: list[str], meta: dict) -> dict:
    rows = sorted(rows, key=lambda r: (settings.index(r["setting"]), r["seed"]))
    buf = io.StringIO()
    w = csv.DictWriter(buf, fieldnames=COLUMNS, lineterminator="\n")
    w.writeheader()
    for r in rows:
        w.writerow({k: r.get(k, "") for k in COLUMNS})
    atomic_text(out / "sweep.csv", buf.getvalue())
    doc = {**meta, "rows": rows, "summary": summarize(rows, settings)}
    atomic_text(out / "sweep.json", jsonout.dumps(doc, indent=2) + "\n")
    return doc


def run_sweep(task_path: Path, out: Path, seeds: list[int], sets: list[str] | None, *, params=None,
              base_overrides=None, max_iterations=None, device="cpu", engine_name="auto", backend="local",
              address=None, workers=None, force=False, on_row=None, on_notice=None) -> dict:
    """Every (setting, seed) run; the tables are written as runs finish (and on Ctrl-C)."""
    from .backends import WorkerLost, open_executor
    from .cli import parse_sets
    from .train.remote import task_texts
    combos = grid(sets)
    settings = [label(c) for c in combos]
    if not force and any((out / f).exists() for f in ("sweep.csv", "sweep.json")):
        raise StlsynthError(f"{out / 'sweep.json'} exists; pass --force to overwrite it")
    jobs_spec = []
    for c in combos:
        over = _merge(json.loads(json.dumps(base_overrides or {})), parse_sets(c))
        texts = task_texts(task_path, params, over)  # validates every setting before any run
        jobs_spec += [(label(c), slug(c), over, texts, s) for s in seeds]
    out.mkdir(parents=True, exist_ok=True)
    meta = {"task": str(Path(task_path).resolve()), "seeds": seeds, "settings": settings, "backend": backend,
            "max_iterations": max_iterations}
    rows: list[dict] = []
    t0 = time.perf_counter()
    path = str(Path(task_path).resolve())
    with open_executor(backend, address, workers) as ex:
        pending = list(jobs_spec)
        running: dict = {}
        try:
            while pending or running:
                while pending and len(running) < ex.slots:
                    setting, sl, over, texts, seed = pending.pop(0)
                    job = ex.submit(sweep_run, path, texts, over, dict(params or {}), seed, max_iterations,
                                    device, engine_name)
                    running[job] = (setting, sl, seed)
                for job in ex.wait(list(running), timeout=0.5):
                    setting, sl, seed = running.pop(job)
                    try:
                        res = ex.result(job)
                    except WorkerLost as exc:
                        res = {"row": {"seed": seed, "success": False, "error": f"its worker died ({exc})"},
                               "files": {}}
                        if on_notice is not None:
                            on_notice(f"sweep: run {setting} seed {seed} lost: its worker died")
                    row = {"setting": setting, **res["row"]}
                    folder = out / "runs" / sl / f"seed-{seed}"
                    for name, data in res["files"].items():
                        atomic_write(folder / name, lambda tmp, data=data: tmp.write_bytes(data))
                    rows.append(row)
                    doc = write_tables(out, rows, settings, {**meta, "wall_s": round(time.perf_counter() - t0, 3)})
                    if on_row is not None:
                        on_row(row)
        except KeyboardInterrupt:
            for job in running:
                ex.cancel(job)
            write_tables(out, rows, settings, {**meta, "interrupted": True,
                                               "wall_s": round(time.perf_counter() - t0, 3)})
            raise
    return doc


def _merge(base: dict, extra: dict) -> dict:
    for k, v in extra.items():
        if isinstance(v, dict) and isinstance(base.get(k), dict):
            _merge(base[k], v)
        else:
            base[k] = v
    return base


def print_table(doc: dict) -> None:
    from rich.console import Console
    from rich.table import Table
    t = Table("setting", "success", "median it", "p90 it", "median s", "p90 s", "median rho", "p90 rho",
              title=f"sweep of {len(doc['seeds'])} seed(s) x {len(doc['settings'])} setting(s)")

    def f(x, fmt):
        return "-" if x is None else format(x, fmt)
    for e in doc["summary"]:
        t.add_row(e["setting"], f"{e['successes']}/{e['runs']}", f(e["median_iterations"], ".0f"),
                  f(e["p90_iterations"], ".0f"), f(e["median_seconds"], ".1f"), f(e["p90_seconds"], ".1f"),
                  f(e["median_robustness"], ".4g"), f(e["p90_robustness"], ".4g"))
    Console(highlight=False).print(t)


def register(app) -> None:
    """Add the `sweep` command to a typer app."""
    import typer

    from .cli import ADDRESS_HELP, BACKEND_HELP, parse_params, user_errors

    @app.command()
    @user_errors
    def sweep(task_file: Path = typer.Argument(..., metavar="TASK.toml", help="The task to train."),
              seeds: str = typer.Option("0-7", "--seeds", help="Seeds, e.g. 0-7 or 0,3,5."),
              set_: Optional[list[str]] = typer.Option(None, "--set", help="A grid axis key=v1,v2 (repeat for more)."),
              validate: Optional[int] = typer.Option(None, "--validate", help="Held-out check samples per run "
                                                     "(sets train.validate=N)."),
              param: Optional[list[str]] = typer.Option(None, "--param", help="Override a spec param, e.g. K=500."),
              max_iterations: Optional[int] = typer.Option(None, "--max-iterations", help="Iteration cap per run."),
              out: Path = typer.Option(..., "--out", help="Folder for sweep.csv, sweep.json and runs/."),
              backend: str = typer.Option("local", "--backend", help=BACKEND_HELP),
              address: Optional[str] = typer.Option(None, "--address", help=ADDRESS_HELP),
              workers: Optional[int] = typer.Option(None, "--workers", help="Runs at once (default: all cores)."),
              device: str = typer.Option("cpu", help="cpu | cuda"),
              engine: str = typer.Option("auto", help="auto | numba | torch"),
              force: bool = typer.Option(False, "--force", help="Overwrite an earlier sweep's tables."),
              as_json: bool = typer.Option(False, "--json", help="Print sweep.json's summary as JSON.")) -> None:
        """Train every (setting, seed) of a grid; tabulate success, iterations, seconds and robustness."""
        from .backends import check_backend
        check_backend(backend, address)
        if max_iterations is not None and max_iterations < 1:
            raise StlsynthError("--max-iterations must be >= 1")
        base = {}
        if validate is not None:
            if validate < 0:
                raise StlsynthError("--validate must be >= 0")
            base = {"train": {"validate": validate}}
        import sys

        def row(r):
            if not as_json:
                what = "ok " if r["success"] else ("ERR" if "error" in r else "DNF")
                print(f"{r['setting']} seed {r['seed']}: {what} " + (
                    r["error"] if "error" in r else f"it {r['iterations']} {r['seconds']:.1f} s rho {r['robustness']:.4g}"),
                    file=sys.stderr, flush=True)
        try:
            doc = run_sweep(task_file, out, parse_seeds(seeds), set_, params=parse_params(param), base_overrides=base,
                            max_iterations=max_iterations, device=device, engine_name=engine, backend=backend,
                            address=address, workers=workers, force=force, on_row=row,
                            on_notice=lambda line: print(f"stlsynth: {line}", file=sys.stderr))
        except KeyboardInterrupt:
            print(f"stlsynth: interrupted; the finished runs are in {out / 'sweep.csv'}", file=sys.stderr)
            raise typer.Exit(130)
        if as_json:
            print(jsonout.dumps(doc["summary"]))
        else:
            print_table(doc)
