"""The task zoo as a benchmark: does `stlsynth train` with its defaults solve tasks it was not tuned on?

    python bench/zoo.py [--tasks a,b] [--seeds 100-107] [--time-cap 300] [--mode default|faithful|both]
        [--max-iterations N] [--set KEY=VALUE ...] [--label NAME] [--out DIR]
        [--verify M] [--markdown FILE] [--raw FILE.json] [--workers 1] [--backend local|ray] [--quick]

For every task under specs/zoo/ (or those named: a zoo name, or the path of any task file or
its folder, e.g. specs/dubins_100) and every seed, one `train` run with that seed (plus
`train.faithful = true` in the faithful mode, and `--max-iterations N` and every
`--set KEY=VALUE` given, e.g. `--set controller.normalize=auto`), stopped at the time cap as
`train --time-limit` stops (checkpoint and reports kept).  The runs are one `stlsynth sweep`
grid (`stlsynth.sweep.run_sweep`, one setting per task and mode): `--workers` at once on the
local process pool (single-threaded workers) or on a Ray cluster (`--backend ray`), every
task's runs in one pool, so a slow run does not leave a worker idle.  Its rows give the
iterations, the trainer's own runtime, the run's wall clock on its worker (task load and kernel
build included; the pool's interpreter start-up and imports, about 3 s, are not) and whether
the spec was satisfied.  A run that fails counts in the medians with what it used.
With `--verify M`, a satisfied run is then checked on M fresh initial states from the task's
initial set (`stlsynth verify CONTROLLER --samples M --seed 7`, never the training or validation
draws): the tables add the median and the worst fraction that satisfy (generalisation over the
initial set; 1 for a task whose initial set is a point).
On a loaded machine compare settings by iterations under an iteration cap (`--max-iterations`),
not by seconds; `--label` names the runs of one setting in the tables and the --raw rows.

Prints, and with --markdown writes, one table per mode: success count, median / p90 iterations,
median / p90 wall seconds.  The default seeds 100-107 are meant to be disjoint from the seeds
anyone tunes on (0-9); report results on seeds nobody looked at.  `--quick` (1 seed, a 60 s cap)
only checks that the script and the tasks work.  This is a benchmark, not a test: its timings
depend on the machine and its load.
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import subprocess
import sys
import tempfile
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

import benchlib as bl  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]
ZOO = ROOT / "specs" / "zoo"


def zoo_tasks(selected: str | None) -> list[Path]:
    """The zoo's task files, or those named (zoo names, or paths of task files or their folders)."""
    tasks = sorted(p.parent.name for p in ZOO.glob("*/task.toml"))
    if not selected:
        return [ZOO / t / "task.toml" for t in tasks]
    out = []
    for name in (t.strip() for t in selected.split(",") if t.strip()):
        path = Path(name) if "/" in name else ZOO / name
        path = (path / "task.toml" if path.is_dir() else path).resolve()
        if not path.is_file():
            raise SystemExit(f"unknown task `{name}`: not a task file or folder, nor a zoo task "
                             f"({', '.join(tasks)})")
        out.append(path)
    return out


def horizon(task: Path) -> int | None:
    """The rollout length K, via `stlsynth.task` (None if the task does not load)."""
    try:
        from stlsynth.task import load_task
        return load_task(task).steps
    except Exception:  # a broken task shows up as failed runs, with the error in --raw
        return None


VERIFY_SEED = 7  # the seed of --verify's initial states (stlsynth verify --seed)


def settings_for(tasks: list[Path], modes: list[str], sets: list[str], name) -> list:
    """One sweep setting per (mode, task): labelled `task mode`, the --set overrides (and faithful)."""
    from stlsynth.cli.base import parse_sets
    from stlsynth.sweep import Setting, merge
    base = parse_sets(sets)
    settings = []
    for mode in modes:
        over = merge(base, {"train": {"faithful": True}}) if mode == "faithful" else base
        settings += [Setting(f"{t.parent.name} {name(mode)}", f"{t.parent.name}/{mode}", over, t) for t in tasks]
    return settings


def zoo_row(row: dict, task: str, mode: str, folder: Path, verify: int) -> dict:
    """A sweep row as the zoo's tables and --raw rows read it (plus --verify's fresh-state rate)."""
    out = {"task": task, "seed": row["seed"], "mode": mode, "wall_s": row.get("wall_s"),
           "timed_out": row.get("stop") == "time_limit", "iterations": row.get("iterations"),
           "runtime_s": row.get("seconds"), "robustness": row.get("robustness"),
           "satisfied": bool(row.get("success"))}
    try:
        rep = json.loads((folder / "report.json").read_text())
    except (OSError, ValueError):
        rep = {}
    if rep.get("warm_start"):
        out["warm_start"] = rep["warm_start"]  # what each of its steps reached (the --raw rows)
    if row.get("error"):
        out["error"] = [row["error"]]
    if verify and out["satisfied"]:
        out["verify_rate"] = _verify(folder / "controller.pt", verify)
    return out


def _verify(ckpt: Path, samples: int) -> float | None:
    """The fraction of `samples` fresh initial states the controller satisfies (None on failure)."""
    cmd = [sys.executable, "-m", "stlsynth.cli", "verify", str(ckpt), "--samples", str(samples),
           "--seed", str(VERIFY_SEED), "--json"]
    env = {**os.environ, "PYTHONPATH": str(ROOT) + os.pathsep + os.environ.get("PYTHONPATH", "")}
    proc = subprocess.run(cmd, cwd=ROOT, env=env, capture_output=True, text=True)
    try:
        return float(json.loads(proc.stdout)["empirical_satisfaction"])
    except (ValueError, KeyError, TypeError):
        return None


def _pct(values: list[float], q: float) -> float | None:
    vals = [v for v in values if v is not None]
    return float(np.percentile(vals, q)) if vals else None


def _fmt(v: float | None, digits: int = 0) -> str:
    return "-" if v is None else f"{v:.{digits}f}"


def table(rows: list[dict], mode: str, tasks: list[Path], horizons: dict, cap: float, verify: int = 0) -> list[str]:
    gen = (f" | fresh states satisfied (median, worst of {verify})", "|---:") if verify else ("", "")
    lines = [f"mode `{mode}`, time cap {cap:g} s per run (`train --time-limit`, on the run's own clock from its "
             "start on its worker: task load and kernel build included; wall s: the same span)", "",
             "| task | K | success | median it | p90 it | median wall s | p90 wall s | median train s" + gen[0] + " |",
             "|---|---:|---:|---:|---:|---:|---:|---:" + gen[1] + "|"]
    total, ok = 0, 0
    for task in tasks:
        rs = [r for r in rows if r["task"] == task.parent.name and r["mode"] == mode]
        if not rs:
            continue
        n_ok = sum(r["satisfied"] for r in rs)
        total, ok = total + len(rs), ok + n_ok
        its = [r["iterations"] for r in rs]
        walls = [r["wall_s"] for r in rs]
        train_s = [r["runtime_s"] for r in rs]
        cell = ""
        if verify:
            rates = [r["verify_rate"] for r in rs if r.get("verify_rate") is not None]
            cell = f" | {_fmt(_pct(rates, 50), 3)}, {_fmt(min(rates) if rates else None, 3)}"
        lines.append(f"| {task.parent.name} | {horizons.get(task, '?')} | {n_ok}/{len(rs)} | "
                     f"{_fmt(_pct(its, 50))} | {_fmt(_pct(its, 90))} | {_fmt(_pct(walls, 50), 1)} | "
                     f"{_fmt(_pct(walls, 90), 1)} | {_fmt(_pct(train_s, 50), 1)}{cell} |")
    if total:
        lines += ["", f"all runs: {ok}/{total} satisfied ({100.0 * ok / total:.0f} %)"]
    return lines


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--tasks", help="comma-separated zoo task names (default: all of specs/zoo/)")
    ap.add_argument("--seeds", default="100-107", help="e.g. 100-107 or 1,5,9 (default 100-107)")
    ap.add_argument("--time-cap", type=float, default=300.0, help="seconds per run (default 300)")
    ap.add_argument("--mode", choices=["default", "faithful", "both"], default="default")
    ap.add_argument("--markdown", type=Path, help="also write the tables to this file")
    ap.add_argument("--raw", type=Path, help="write every run's row as JSON here")
    ap.add_argument("--workers", type=int, default=1, help="runs at once (default 1: timings stay honest)")
    ap.add_argument("--verify", type=int, default=0, metavar="M",
                    help="check each satisfied run on M fresh initial states (stlsynth verify)")
    ap.add_argument("--quick", action="store_true", help="1 seed and a 60 s cap: check the script")
    ap.add_argument("--max-iterations", type=int, help="passed to every run (an iteration cap)")
    ap.add_argument("--set", action="append", default=[], metavar="KEY=VALUE",
                    help="passed to every run as `--set KEY=VALUE` (repeatable)")
    ap.add_argument("--label", help="the name of these runs in the tables and --raw (default: the mode)")
    ap.add_argument("--out", type=Path, help="keep the runs here (DIR/runs/<task>/<mode>/seed-<S>/, "
                    "DIR/sweep.json; default: a temporary folder)")
    ap.add_argument("--backend", choices=["local", "ray"], default="local",
                    help="where the runs train (as stlsynth sweep --backend)")
    ap.add_argument("--address", help="the Ray cluster for --backend ray (as stlsynth sweep --address)")
    args = ap.parse_args()
    extra = ([] if args.max_iterations is None else ["--max-iterations", str(args.max_iterations)]) \
        + [a for kv in args.set for a in ("--set", kv)]
    seeds = bl.parse_seeds(args.seeds)
    cap = args.time_cap
    if args.quick:
        seeds, cap = seeds[:1], min(cap, 60.0)
    tasks = zoo_tasks(args.tasks)
    modes = ["default", "faithful"] if args.mode == "both" else [args.mode]
    horizons = {t: horizon(t) for t in tasks}
    print(f"{len(modes) * len(tasks) * len(seeds)} runs: {len(tasks)} tasks x {len(seeds)} seeds ({args.seeds if not args.quick else seeds[0]}) "
          f"x {len(modes)} mode(s), cap {cap:g} s, {args.workers} at once"
          + (f", arguments {' '.join(extra)}" if extra else ""), flush=True)

    def name(mode: str) -> str:
        return f"{args.label} ({mode})" if args.label and len(modes) > 1 else (args.label or mode)
    from stlsynth.sweep import run_sweep
    keep = args.out or Path(tempfile.mkdtemp(prefix="zoo-"))
    rows: list[dict] = []
    by_label = {f"{t.parent.name} {name(m)}": (t.parent.name, m) for m in modes for t in tasks}
    position = {label: i for i, label in enumerate(by_label)}  # the settings' order: modes, then tasks

    def on_row(row: dict) -> None:
        task, mode = by_label[row["setting"]]
        r = zoo_row(row, task, name(mode), keep / "runs" / task / mode / f"seed-{row['seed']}", args.verify)
        rows.append(r)
        status = "ok" if r["satisfied"] else ("TIMEOUT" if r["timed_out"] else "fail")
        print(f"  {r['task']:<20} seed {r['seed']:<4} {r['mode']:<8} {status:<7} "
              f"it {r['iterations']} rob {r['robustness']} wall {r['wall_s']} s"
              + (f" fresh {r['verify_rate']}" if r.get("verify_rate") is not None else "")
              + (f"  error: {r['error'][0]}" if "error" in r else ""), flush=True)
        if args.raw:  # --raw keeps every finished row, so an interrupted benchmark loses nothing
            args.raw.write_text(json.dumps(rows, indent=1) + "\n")

    run_sweep(tasks[0], keep, seeds, settings_for(tasks, modes, args.set, name),
              max_iterations=args.max_iterations, time_limit=cap, backend=args.backend,
              address=args.address, workers=max(1, args.workers), force=True, on_row=on_row)
    rows.sort(key=lambda r: (position[f"{r['task']} {r['mode']}"], r["seed"]))
    out = []
    for mode in modes:
        out += table(rows, name(mode), tasks, horizons, cap, args.verify) + [""]
    print("\n".join(out))
    if args.markdown:
        args.markdown.write_text(f"# Zoo benchmark (`python bench/zoo.py {' '.join(sys.argv[1:])}`)\n\n"
                                 + "\n".join(out))
    if args.raw:
        args.raw.write_text(json.dumps(rows, indent=1) + "\n")
    if not args.out:
        shutil.rmtree(keep, ignore_errors=True)


if __name__ == "__main__":
    main()
