"""Ray Tune vs `stlsynth sweep`'s plain Ray tasks on the same grid, in one process (issue 20's
"use Tune if it fits, or plain Ray tasks if measurements say the overhead is not worth it").

    python bench/tune.py [--quick] [--repeats 2] [--markdown FILE]   # needs `pip install 'ray[tune]'`

The grid is bench/scale.py's sweep: dubins_10, train.lr = 0.01, 0.003, seeds 0-7 (--quick: 0-1),
iteration cap 300 (--quick: 5).  Both sides run the same function on a worker
(`stlsynth.sweep.sweep_run`: one training run in a scratch folder, its files returned as bytes),
one CPU per run, on a Ray instance of this machine's cores started for the measurement and shut
down after it (its start and stop are timed, as a user's call pays them):
  plain  `stlsynth.sweep.run_sweep(backend="ray")`: the driver submits ray tasks and writes the
         tables and each run's files as runs finish (what `stlsynth sweep --backend ray` does);
  tune   `ray.tune.Tuner` over `tune.grid_search` of (setting, seed) with a function trainable
         calling sweep_run and `tune.report`-ing its row (the files stay in the reported dict),
         max_concurrent_trials = cores, results in a scratch storage_path.
Alternating order, best of --repeats.  The ratio tune / plain is Tune's overhead on this grid.
The rows (success, iterations, robustness) of the two must be identical: it is printed.
"""

from __future__ import annotations

import argparse
import os
import sys
import tempfile
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))

import benchlib as bl  # noqa: E402

LRS = ("0.01", "0.003")


def settings():
    from stlsynth.sweep import Setting
    return [Setting.of([f"train.lr={lr}"], {"train": {"lr": float(lr)}}) for lr in LRS]


def plain(task: Path, seeds: list[int], cap: int, out: Path) -> tuple[float, dict]:
    from stlsynth.sweep import run_sweep
    t0 = time.perf_counter()
    doc = run_sweep(task, out, seeds, settings(), max_iterations=cap, backend="ray", force=True)
    wall = time.perf_counter() - t0
    return wall, {(r["setting"], r["seed"]): (r["success"], r["iterations"], r["robustness"]) for r in doc["rows"]}


def tuned(task: Path, seeds: list[int], cap: int, out: Path) -> tuple[float, dict]:
    import ray
    from ray import tune
    from stlsynth.sweep import requests, sweep_run
    from stlsynth.train.request import TrainRequest

    t0 = time.perf_counter()
    ray.init(address="local", num_cpus=os.cpu_count() or 1, include_dashboard=False, logging_level="ERROR",
             log_to_driver=False)
    try:
        base = TrainRequest(task=task.resolve(), out=out, force=True, max_iterations=cap)
        jobs = {(st.label, r.overrides["train"]["seed"]): r for st, r in requests(base, seeds, settings())}
        keys = list(jobs)

        def trainable(config):
            res = sweep_run(jobs[keys[config["run"]]])
            tune.report({**res["row"], "files": res["files"]})

        tuner = tune.Tuner(
            tune.with_resources(trainable, {"cpu": 1}),
            param_space={"run": tune.grid_search(list(range(len(keys))))},
            tune_config=tune.TuneConfig(max_concurrent_trials=os.cpu_count() or 1),
            run_config=tune.RunConfig(storage_path=str(out.resolve() / "tune"), name="grid", verbose=0),
        )
        results = tuner.fit()
        rows = {}
        for r in results:
            m = r.metrics
            rows[keys[r.config["run"]]] = (m["success"], m["iterations"], m["robustness"])
    finally:
        ray.shutdown()
    return time.perf_counter() - t0, rows


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--quick", action="store_true", help="small sizes: a smoke test (the numbers mean little)")
    ap.add_argument("--repeats", type=int, default=2)
    ap.add_argument("--markdown", default=None)
    args = ap.parse_args()
    try:
        import ray.tune  # noqa: F401
    except ImportError:
        raise SystemExit("bench/tune.py compares against Ray Tune: pip install 'ray[tune]'") from None
    seeds, cap = ([0, 1], 5) if args.quick else (list(range(8)), 300)
    task = bl.task_path("dubins_10")
    tmp = Path(tempfile.mkdtemp(prefix="stlsynth-tune-"))
    walls: dict = {"plain": [], "tune": []}
    rows: dict = {}
    for rep in range(args.repeats):
        order = ("plain", "tune") if rep % 2 == 0 else ("tune", "plain")
        for kind in order:
            fn = plain if kind == "plain" else tuned
            w, r = fn(task, seeds, cap, tmp / f"{kind}-{rep}")
            walls[kind].append(w)
            rows.setdefault(kind, r)
    same = rows["plain"] == rows["tune"]
    head = bl.header("bench/tune.py", [f"{len(LRS)} settings x {len(seeds)} seeds of dubins_10, cap {cap}, "
                                       f"one CPU per run; best of {args.repeats}, alternating order"
                                       f"{' (--quick)' if args.quick else ''}"])
    t = bl.Table([f"sweep grid: plain Ray tasks vs Ray Tune; rows identical: {same}"],
                 ["driver", "wall s (best)", "all", "ratio (best)"])
    best = {k: min(v) for k, v in walls.items()}
    for k in ("plain", "tune"):
        t.add(k, f"{best[k]:.1f}", " ".join(f"{w:.1f}" for w in walls[k]), f"{best[k] / best['plain']:.2f}")
    bl.write_markdown(args.markdown, head, [t.show()])
    succ = {k: sum(v[0] for v in r.values()) for k, r in rows.items()}
    print(f"successes: plain {succ['plain']}/{len(rows['plain'])}, tune {succ['tune']}/{len(rows['tune'])}; runs in {tmp}")


if __name__ == "__main__":
    main()
