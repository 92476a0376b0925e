"""What reproducible mode (`train --reproducible`) costs, and whether it changes the history here.

    python bench/reproducible.py [--tasks dubins_100,quad_landing] [--repeats 3] [--cap 40]
    python bench/reproducible.py --emulate [--emulate-task quad_landing]   # + other CPUs, emulated
    python bench/reproducible.py --tasks "" --emulate                      # that table alone
    python bench/reproducible.py --quick                                   # smoke test
    python bench/reproducible.py --record bench/reproducible_record.json   # this machine's histories
    python bench/reproducible.py --compare bench/reproducible_record.json  # another machine's, rerun here

Native mode compiles numba's kernels for this CPU and lets torch, MKL and OpenBLAS pick their
code by CPU; reproducible mode pins all of them to portable code (stlsynth/reproducible.py).
Per task, both modes train the same seed: once cold (empty kernel caches: every kernel compiles)
and then `--repeats` times warm, native and reproducible alternating so that a change of load
hits both alike.  Named ratios:

  iteration ratio = reproducible / native training time per iteration (report.json runtime_s /
                    iterations, median of the warm runs; the two histories may differ, so the
                    iterations are not the same work, see "histories");
  kernel ratio    = reproducible / native time of the same work: one rollout and one full-horizon
                    VJP of the compiled engine from the task's first training state (best of 20,
                    warm caches, in a fresh process per mode);
  batch ratio     = the same for one rollout of 2000 runs (best of 3): the batch-major SIMD
                    kernel `verify` uses, where the generic target's narrower vectors show.

"histories": whether the two modes give the same history.jsonl here (timing fields dropped), else
the first iteration where they differ; every warm run must repeat its mode's cold run exactly.

`--emulate` adds a table for one task: each row sets a knob that makes a library on this machine
take the code another CPU would get (numba compiling for an AMD Zen 2, torch's AVX2 kernels, MKL's
AVX2 branch, OpenBLAS's Haswell/Zen kernels, glibc's libm without FMA, one thread), and says
whether the history changes from that mode's own baseline -- the evidence for what reproducible
mode pins and what it cannot.

`--record FILE` trains every task once in reproducible mode (warm caches, the seeds and caps
above) and writes the machine, the versions and each history (timing fields dropped) to FILE;
`--compare FILE` reruns the same runs here and says, per task, whether the history is identical
to the recorded one or from which iteration it differs -- the check across machines that one
machine cannot make (the record in the repository names the machine it was taken on).
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import statistics
import sys
import tempfile
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))

import benchlib as bl  # noqa: E402

MODES = {"native": ["--native"], "reproducible": ["--reproducible"]}
SEED = {"dubins_100": 1}  # its longest of seeds 1-4 (11 iterations); others: seed 0
CAP = {"quad_landing": 20, "quad12_hoops": 10}
TIMING = ("elapsed_s",)
EMULATE = {  # row: (environment, what it stands for)
    "numba for znver2": ({"NUMBA_CPU_NAME": "znver2", "NUMBA_CPU_FEATURES": ""},
                         "numba compiles for an AMD EPYC Zen 2 (AVX2, no AVX-512)"),
    "torch AVX2": ({"ATEN_CPU_CAPABILITY": "avx2"}, "torch's AVX2 kernels (a CPU without AVX-512)"),
    "MKL AVX2": ({"MKL_CBWR": "AVX2"}, "MKL's AVX2 branch"),
    "OpenBLAS Zen": ({"OPENBLAS_CORETYPE": "Zen"}, "OpenBLAS's kernels for AMD Zen (its Haswell ones)"),
    "libm without FMA": ({"GLIBC_TUNABLES": "glibc.cpu.hwcaps=-AVX2,-FMA"},
                         "glibc's libm as on a CPU without FMA/AVX2"),
    "1 thread": ({"OMP_NUM_THREADS": "1", "MKL_NUM_THREADS": "1", "NUMBA_NUM_THREADS": "1"},
                 "a 1-core machine (numba, OpenMP, MKL threads)"),
}

KERNEL_CODE = r"""
import json, sys, time
from stlsynth import reproducible
if reproducible.requested():
    reproducible.enable()
from pathlib import Path
import torch
from stlsynth.artifacts import build_controller_for, make_engine
from stlsynth.task import load_task
task = load_task(Path(sys.argv[1]))
ctrl = build_controller_for(task, 0, torch.float64)
eng = make_engine(task, ctrl, torch.float64, "cpu", "numba")
s0 = task.train_states(0, torch.float64)[:1]
theta = eng.get_theta()
K, n = task.steps, len(task.states)
best = float("inf")
for _ in range(20):
    t0 = time.perf_counter()
    states, actions = eng.simulate(theta, s0)
    live = torch.ones(1, K, dtype=torch.bool)
    eng.vjp(theta, s0[0], actions[0], live, torch.ones(1, K + 1, n, dtype=torch.float64))
    best = min(best, time.perf_counter() - t0)
batch, S0 = float("inf"), s0.repeat(2000, 1)  # verify's path: the batch-major (SIMD) kernel
for _ in range(3):
    t0 = time.perf_counter()
    eng.simulate(theta, S0)
    batch = min(batch, time.perf_counter() - t0)
print(json.dumps({"kernel_s": best, "batch_s": batch, "cpu": reproducible.targets()}))
"""


def history(out: Path) -> list[str]:
    rows = []
    for line in (out / "history.jsonl").read_text().splitlines():
        rec = json.loads(line)
        for k in TIMING:
            rec.pop(k, None)
        rows.append(json.dumps(rec, sort_keys=True))
    return rows


def first_difference(a: list[str], b: list[str]) -> str:
    if a == b:
        return "identical"
    i = next((i for i, (x, y) in enumerate(zip(a, b)) if x != y), min(len(a), len(b)))
    return f"differ from iteration {i + 1}"


def per_iteration(run: bl.Run) -> float:
    return run.iter_s / max(run.it, 1)


def kernel_time(task: str, env: dict, reproducible: bool) -> dict:
    env = dict(env, STLSYNTH_REPRODUCIBLE="1" if reproducible else "0")
    code = KERNEL_CODE.replace("sys.argv[1]", repr(str(bl.task_path(task))))
    _, out = bl.timed_python(code, env)
    return json.loads(out.strip().splitlines()[-1])


def measure(task: str, seed: int, cap: int, repeats: int, threads: int, root: Path) -> dict:
    """Cold runs of both modes, then `repeats` warm runs of each, alternating; kernel timings."""
    envs = {m: bl.fresh_cache_env(bl.thread_env(threads)) for m in MODES}
    runs: dict[str, list[bl.Run]] = {m: [] for m in MODES}
    hists: dict[str, list[list[str]]] = {m: [] for m in MODES}
    try:
        for i in range(repeats + 1):
            for mode, extra in MODES.items():
                out = root / f"{task}_{mode}_{i}"
                r = bl.train_process(task, out, seed, cap, extra, envs[mode][0], mode, "cold" if i == 0 else "warm")
                runs[mode].append(r)
                hists[mode].append(history(out))
                print(f"{task} {mode} {r.cache}: it {r.it}, {per_iteration(r) * 1e3:.1f} ms/iteration, "
                      f"wall {r.wall_s:.1f} s", flush=True)
        kernels = {m: kernel_time(task, envs[m][0], m == "reproducible") for m in MODES}
    finally:
        for _, d in envs.values():
            shutil.rmtree(d, ignore_errors=True)
    for mode in MODES:
        bad = [i for i, h in enumerate(hists[mode]) if h != hists[mode][0]]
        if bad:
            print(f"WARNING {task} {mode}: runs {bad} differ from the cold run (not deterministic?)")
    return {"runs": runs, "hists": hists, "kernels": kernels,
            "cpu": {m: runs[m][0].report.get("cpu_code", {}) for m in MODES}}


def cost_table(results: dict, caption: list[str]) -> str:
    t = bl.Table(caption, ["task", "seed", "iterations native / reproducible", "ms per iteration native",
                           "ms per iteration reproducible", "iteration ratio", "kernel ms native",
                           "kernel ms reproducible", "kernel ratio", "batch ratio",
                           "wall s cold native / reproducible",
                           "histories native vs reproducible"])
    for (task, seed), res in results.items():
        runs, k = res["runs"], res["kernels"]
        warm = {m: statistics.median(per_iteration(r) for r in runs[m][1:]) for m in MODES}
        t.add(task, seed, f"{runs['native'][0].it} / {runs['reproducible'][0].it}",
              f"{warm['native'] * 1e3:.1f}", f"{warm['reproducible'] * 1e3:.1f}",
              bl.ratio(warm["reproducible"], warm["native"]), f"{k['native']['kernel_s'] * 1e3:.2f}",
              f"{k['reproducible']['kernel_s'] * 1e3:.2f}",
              bl.ratio(k["reproducible"]["kernel_s"], k["native"]["kernel_s"]),
              bl.ratio(k["reproducible"]["batch_s"], k["native"]["batch_s"]),
              f"{bl.fmt_s(runs['native'][0].wall_s)} / {bl.fmt_s(runs['reproducible'][0].wall_s)}",
              first_difference(res["hists"]["native"][0], res["hists"]["reproducible"][0]))
    return t.show()


def emulate_table(task: str, seed: int, cap: int | None, threads: int, root: Path) -> str:
    """Each knob of EMULATE in both modes, against that mode's own run without it (warm caches)."""
    env, d = bl.fresh_cache_env(bl.thread_env(threads))
    t = bl.Table([f"Other CPUs emulated on this machine: {task} seed {seed}, cap "
                  f"{cap if cap else 'the task file' + chr(39) + 's'}; each row trains with one knob set and "
                  f"compares the history with the same mode's run without it (iterations to satisfy or the cap)"],
                 ["knob", "stands for", "native: history", "native: iterations", "reproducible: history",
                  "reproducible: iterations"])
    try:
        base = {}
        for mode, extra in MODES.items():
            out = root / f"emulate_{mode}_base"
            r = bl.train_process(task, out, seed, cap, extra, env, mode, "warm")
            base[mode] = (history(out), r.it)
        t.add("(none)", "this machine", "baseline", base["native"][1], "baseline", base["reproducible"][1])
        for name, (knob, what) in EMULATE.items():
            cells = []
            for mode, extra in MODES.items():
                out = root / f"emulate_{mode}_{len(t.rows)}"
                r = bl.train_process(task, out, seed, cap, extra, {**env, **knob}, mode, "warm")
                cells += [first_difference(base[mode][0], history(out)), r.it]
            print(f"emulate {name}: native {cells[0]} ({cells[1]}), reproducible {cells[2]} ({cells[3]})", flush=True)
            t.add(name, what, *cells)
    finally:
        shutil.rmtree(d, ignore_errors=True)
    return t.show()


def versions() -> dict:
    """The versions a reproducible history depends on (README: what must match across machines)."""
    import platform
    from importlib.metadata import version
    out = {"python": platform.python_version(), "glibc": "-".join(platform.libc_ver())}
    try:  # the SIMD features that pick libm's, numpy's and the BLAS libraries' native code
        flags = next(line for line in Path("/proc/cpuinfo").read_text().splitlines() if line.startswith("flags"))
        out["cpu_features"] = " ".join(f for f in flags.split(":", 1)[1].split()
                                       if f in ("sse4_2", "avx", "avx2", "fma", "fma4", "avx512f"))
    except (OSError, StopIteration):
        out["cpu_features"] = "?"
    for pkg in ("stlsynth", "torch", "numpy", "scipy", "numba", "llvmlite"):
        try:
            out[pkg] = version(pkg)
        except Exception:  # not installed as a distribution (stlsynth from a checkout)
            out[pkg] = "?"
    return out


def record_runs(jobs: list[tuple[str, int, int]], threads: int, root: Path) -> dict:
    """One reproducible run per (task, seed, cap) on fresh caches: {task: {seed, cap, iterations, history}}."""
    env, d = bl.fresh_cache_env(bl.thread_env(threads))
    runs = {}
    try:
        for task, seed, cap in jobs:
            out = root / f"record_{task}"
            r = bl.train_process(task, out, seed, cap, MODES["reproducible"], env, "reproducible", "cold")
            runs[task] = {"seed": seed, "cap": cap, "iterations": r.it, "cpu_code": r.report.get("cpu_code", {}),
                          "history": history(out)}
            print(f"{task} seed {seed}: {r.it} iterations, robustness {r.rho:.6g}", flush=True)
    finally:
        shutil.rmtree(d, ignore_errors=True)
    return runs


def record(path: Path, tasks: list[str], args, root: Path) -> None:
    jobs = [(t, args.seed if args.seed is not None else SEED.get(t, 0),
             args.cap if args.cap is not None else CAP.get(t, 40)) for t in tasks]
    doc = {"machine": bl.machine_line(args.threads), "versions": versions(),
           "runs": record_runs(jobs, args.threads, root)}
    path.write_text(json.dumps(doc, indent=1) + "\n")
    print(f"recorded {len(doc['runs'])} histories in {path}")


def compare(path: Path, args, root: Path) -> int:
    """Rerun the recorded runs here; 0 when every history is identical, 1 otherwise."""
    doc = json.loads(path.read_text())
    here = versions()
    for k, v in doc["versions"].items():
        if here.get(k) != v:
            print(f"note: {k} {here.get(k)} here, {v} in the record (the README's guarantee needs the same)")
    bad = 0
    for task, rec in doc["runs"].items():
        mine = record_runs([(task, rec["seed"], rec["cap"])], args.threads, root)[task]
        verdict = first_difference(rec["history"], mine["history"])
        bad += verdict != "identical"
        print(f"{task} seed {rec['seed']} cap {rec['cap']}: {verdict} (recorded {rec['iterations']} iterations, "
              f"here {mine['iterations']})")
    print(f"recorded on: {doc['machine']}\nhere:        {bl.machine_line(args.threads)}")
    return 1 if bad else 0


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--tasks", default="dubins_100,quad_landing,quad12_hoops")
    ap.add_argument("--seed", type=int, default=None, help="one seed for every task (default: per task, "
                                                           "one that trains past the cap)")
    ap.add_argument("--cap", type=int, default=None, help="iteration cap (default: quad_landing 20, quad12_hoops 10, others 40)")
    ap.add_argument("--repeats", type=int, default=3, help="warm runs per mode (equal for both)")
    ap.add_argument("--threads", type=int, default=os.cpu_count() or 1)
    ap.add_argument("--emulate", action="store_true", help="also the table of emulated CPUs (minutes per row)")
    ap.add_argument("--emulate-task", default="quad_landing")
    ap.add_argument("--emulate-cap", type=int, default=None, help="default: the task file's")
    ap.add_argument("--out", default=None, help="keep the runs here (default: a temporary folder)")
    ap.add_argument("--markdown", default=None, help="also write the tables to this markdown file")
    ap.add_argument("--quick", action="store_true", help="smoke test: dubins_10, cap 5, 1 repeat")
    ap.add_argument("--record", type=Path, default=None, help="write this machine's reproducible histories here")
    ap.add_argument("--compare", type=Path, default=None, help="rerun a --record file's runs and compare")
    args = ap.parse_args()
    if args.quick:
        args.tasks, args.cap, args.repeats = "dubins_10", args.cap or 5, 1
    if args.repeats < 1:
        raise SystemExit("--repeats must be >= 1")
    root = Path(args.out) if args.out else Path(tempfile.mkdtemp(prefix="stlsynth-bench-"))
    if args.record or args.compare:
        bl.header("bench/reproducible.py", ["reproducible-mode histories, " +
                                            ("recorded" if args.record else f"compared with {args.compare}")],
                  args.threads)
        if args.compare:
            raise SystemExit(compare(args.compare, args, root))
        return record(args.record, list(filter(None, args.tasks.split(","))), args, root)
    caption = ["Reproducible mode (`--reproducible`) against native mode (`--native`), the same seed; "
               f"{args.repeats} warm runs per mode after one cold run each, alternating; runs one at a time, "
               f"{args.threads} thread(s) each",
               "iteration ratio = reproducible / native ms per iteration (median of the warm runs); kernel ratio = "
               "reproducible / native time of one rollout + one full-horizon VJP (same work, best of 20); batch ratio = "
               "the same for one 2000-run rollout (verify's batch kernel, best of 3); "
               + bl.WALL_NOTE]
    head = bl.header("bench/reproducible.py", caption, args.threads)
    results = {}
    for task in filter(None, args.tasks.split(",")):  # --tasks "": the --emulate table alone
        seed = args.seed if args.seed is not None else SEED.get(task, 0)
        cap = args.cap if args.cap is not None else CAP.get(task, 40)
        results[(task, seed)] = measure(task, seed, cap, args.repeats, args.threads, root / task)
    tables = []
    if results:
        first = next(iter(results.values()))
        cpu = "; ".join(f"{m}: " + ", ".join(f"{k} {v}" for k, v in first["cpu"][m].items()) for m in MODES)
        tables.append(cost_table(results, caption[:1] + [f"CPU code (report.json cpu_code): {cpu}"] + caption[1:]))
    if args.emulate:
        seed = args.seed if args.seed is not None else SEED.get(args.emulate_task, 0)
        tables.append(emulate_table(args.emulate_task, seed, args.emulate_cap, args.threads, root / "emulate"))
    bl.write_markdown(args.markdown, head, tables)
    print(f"\nruns kept in {root}")


if __name__ == "__main__":
    main()
