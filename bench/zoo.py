"""The task zoo as a benchmark: does `stlsynth train` with its defaults solve tasks it was not tuned on?

    python bench/zoo.py [--tasks a,b] [--seeds 100-107] [--time-cap 300] [--mode default|faithful|both]
        [--max-iterations N] [--set KEY=VALUE ...] [--label NAME]
        [--verify M] [--markdown FILE] [--raw FILE.json] [--workers 1] [--quick]

For every task under specs/zoo/ (or those named: a zoo name, or the path of any task file or
its folder, e.g. specs/dubins_100) and every seed, runs
`stlsynth train TASK --seed S --out TMP --json --quiet` (plus `--faithful` in the faithful mode,
and `--max-iterations N` and every `--set KEY=VALUE` given, e.g. `--set controller.normalize=auto`)
in a subprocess, timed from outside (wall clock: start-up and kernel compilation included), and
stopped at the time cap (SIGTERM, then SIGKILL).  It reads report.json (or, for a run that was
stopped, the last line of history.jsonl) for the iterations, the trainer's own runtime and
whether the spec was satisfied.  A run that fails counts in the medians with what it used.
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
import signal
import subprocess
import sys
import tempfile
import threading
import time
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))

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
    sys.path.insert(0, str(ROOT))
    try:
        from stlsynth.task import load_task
        return load_task(task).steps
    except Exception:  # a broken task shows up as failed runs, with the error in --raw
        return None


def _last_history(out: Path) -> dict:
    try:
        lines = (out / "history.jsonl").read_text().splitlines()
        return json.loads(lines[-1]) if lines else {}
    except (OSError, ValueError):
        return {}


VERIFY_SEED = 7  # the seed of --verify's initial states (stlsynth verify --seed)


def run_one(task: Path, seed: int, mode: str, cap: float, extra: list[str] = (), label: str | None = None,
            verify: int = 0) -> dict:
    """One training run in a subprocess, timed from outside and stopped at `cap` seconds;
    `extra`: more `stlsynth train` arguments; `verify`: samples of the check on fresh initial
    states (0: none)."""
    with tempfile.TemporaryDirectory(prefix="zoo-") as tmp:
        out = Path(tmp) / "run"
        cmd = [sys.executable, "-m", "stlsynth.cli", "train", str(task), "--seed", str(seed),
               "--out", str(out), "--json", "--quiet"] + (["--faithful"] if mode == "faithful" else []) + list(extra)
        env = {**os.environ, "PYTHONPATH": str(ROOT) + os.pathsep + os.environ.get("PYTHONPATH", "")}
        t0 = time.perf_counter()
        proc = subprocess.Popen(cmd, cwd=ROOT, env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                                text=True, start_new_session=True)
        timed_out = False
        try:
            stdout, stderr = proc.communicate(timeout=cap)
        except subprocess.TimeoutExpired:
            timed_out = True
            os.killpg(proc.pid, signal.SIGTERM)  # the trainer checkpoints and reports on SIGTERM
            try:
                stdout, stderr = proc.communicate(timeout=15)
            except subprocess.TimeoutExpired:
                os.killpg(proc.pid, signal.SIGKILL)
                stdout, stderr = proc.communicate()
        wall = time.perf_counter() - t0
        row = {"task": task.parent.name, "seed": seed, "mode": label or mode, "wall_s": round(wall, 2),
               "exit": proc.returncode, "timed_out": timed_out}
        try:
            rep = json.loads((out / "report.json").read_text())
        except (OSError, ValueError):
            rep = {}
        last = _last_history(out)
        row["iterations"] = rep.get("iterations", last.get("iteration"))
        row["runtime_s"] = rep.get("runtime_s", last.get("elapsed_s"))
        row["robustness"] = rep.get("robustness", last.get("robustness"))
        row["satisfied"] = bool(rep.get("satisfied", False)) and not timed_out and proc.returncode == 0
        if rep.get("warm_start"):
            row["warm_start"] = rep["warm_start"]  # what each of its steps reached (the --raw rows)
        if proc.returncode not in (0, 2) and not timed_out:
            row["error"] = (stderr or stdout or "").strip().splitlines()[-1:] or ["(no output)"]
        if verify and row["satisfied"]:
            row["verify_rate"] = _verify(out / "controller.pt", verify, env)
        return row


def _verify(ckpt: Path, samples: int, env: dict) -> float | None:
    """The fraction of `samples` fresh initial states the controller satisfies (None on failure)."""
    cmd = [sys.executable, "-m", "stlsynth.cli", "verify", str(ckpt), "--samples", str(samples),
           "--seed", str(VERIFY_SEED), "--json"]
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
    lines = [f"mode `{mode}`, time cap {cap:g} s per run (wall clock, start-up included)", "",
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
    jobs = [(t, s, m) for m in modes for t in tasks for s in seeds]
    print(f"{len(jobs)} runs: {len(tasks)} tasks x {len(seeds)} seeds ({args.seeds if not args.quick else seeds[0]}) "
          f"x {len(modes)} mode(s), cap {cap:g} s, {args.workers} at once"
          + (f", arguments {' '.join(extra)}" if extra else ""), flush=True)

    def name(mode: str) -> str:
        return f"{args.label} ({mode})" if args.label and len(modes) > 1 else (args.label or mode)
    rows: list[dict] = []

    def job(j):
        row = run_one(j[0], j[1], j[2], cap, extra, name(j[2]), args.verify)
        status = "ok" if row["satisfied"] else ("TIMEOUT" if row["timed_out"] else "fail")
        print(f"  {row['task']:<20} seed {row['seed']:<4} {row['mode']:<8} {status:<7} "
              f"it {row['iterations']} rob {row['robustness']} wall {row['wall_s']} s"
              + (f" fresh {row['verify_rate']}" if row.get("verify_rate") is not None else "")
              + (f"  error: {row['error'][0]}" if "error" in row else ""), flush=True)
        with lock:  # --raw keeps every finished row, so an interrupted benchmark loses nothing
            done.append(row)
            if args.raw:
                args.raw.write_text(json.dumps(done, indent=1) + "\n")
        return row

    lock, done = threading.Lock(), []
    with ThreadPoolExecutor(max_workers=max(1, args.workers)) as pool:
        rows = list(pool.map(job, jobs))
    out = []
    for mode in modes:
        out += table(rows, name(mode), tasks, horizons, cap, args.verify) + [""]
    print("\n".join(out))
    if args.markdown:
        args.markdown.write_text(f"# Zoo benchmark (`python bench/zoo.py {' '.join(sys.argv[1:])}`)\n\n"
                                 + "\n".join(out))
    if args.raw:
        args.raw.write_text(json.dumps(rows, indent=1) + "\n")


if __name__ == "__main__":
    main()
