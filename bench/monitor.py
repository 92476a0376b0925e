"""Monitor speed: stlsynth (torch) vs rtamt, same process, same traces, same repeat counts.

    python bench/monitor.py [--traces 1000] [--rtamt-traces 20] [--repeat 3] [--markdown FILE]

Spec: always[0,1500] (x > -5) and eventually[1100,1400] always[0,5] (y > -1), random traces of
1501 steps.  Two comparisons, each ratio named:
  batch-1 vs batch-1: stlsynth one trace at a time against rtamt one trace at a time, on the
                      same `--rtamt-traces` traces (rtamt has no batch interface);
  throughput:         stlsynth batched over `--traces` traces (time per trace) against rtamt one
                      trace at a time.
Every timing is the best of `--repeat` passes over its traces.  Issue 2's target (>= 500x per
trace) was stated for the throughput ratio.
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import numpy as np
import torch

sys.path.insert(0, str(Path(__file__).resolve().parent))
sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

import benchlib as bl  # noqa: E402
from stlsynth.semantics import compile_spec, robustness  # noqa: E402
from stlsynth.spec import parse_formula  # noqa: E402

FORMULA = "always[0,1500] (x > -5) and eventually[1100,1400] always[0,5] (y > -1)"


def best_of(fn, repeat: int) -> float:
    times = []
    for _ in range(repeat):
        t0 = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t0)
    return min(times)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--traces", type=int, default=1000)
    ap.add_argument("--rtamt-traces", type=int, default=20)
    ap.add_argument("--repeat", type=int, default=3)
    ap.add_argument("--threads", type=int, default=torch.get_num_threads())
    ap.add_argument("--markdown", default=None)
    ap.add_argument("--quick", action="store_true", help="100 traces, 5 for rtamt, 2 repeats")
    args = ap.parse_args()
    if args.quick:
        args.traces, args.rtamt_traces, args.repeat = 100, 5, 2
    torch.set_num_threads(args.threads)
    n = min(args.rtamt_traces, args.traces)
    head = bl.header("bench/monitor.py", [
        f"formula: {FORMULA}; {args.traces} random traces of 1501 steps (rtamt and batch-1: the first {n}); "
        f"every time is the best of {args.repeat} passes; torch {args.threads} thread(s); float64 unless noted",
        "per trace = pass time / traces in the pass; ratios = rtamt per trace / stlsynth per trace"], args.threads)
    rng = np.random.default_rng(0)
    data = rng.normal(0.0, 3.0, size=(args.traces, 1501, 2))
    t0 = time.perf_counter()
    cs = compile_spec(parse_formula(FORMULA))
    compile_s = time.perf_counter() - t0
    traces = torch.as_tensor(data)
    ours = robustness(cs, traces, ["x", "y"])
    t_batch = best_of(lambda: robustness(cs, traces, ["x", "y"]), args.repeat) / args.traces
    t32 = best_of(lambda: robustness(cs, traces.float(), ["x", "y"]), args.repeat) / args.traces
    one = [traces[i:i + 1] for i in range(n)]
    t_one = best_of(lambda: [robustness(cs, x, ["x", "y"]) for x in one], args.repeat) / n
    rows = [("stlsynth parse + compile (first call)", compile_s, "")]
    rows += [(f"stlsynth float64, batch {args.traces}", t_batch, "per trace"),
             (f"stlsynth float32, batch {args.traces}", t32, "per trace"),
             (f"stlsynth float64, batch 1 ({n} traces one at a time)", t_one, "per trace")]
    t = bl.Table(head[2:], ["measurement", "time", "unit"])
    for name, s, unit in rows:
        t.add(name, f"{s * 1e3:.3f} ms", unit)
    try:
        import rtamt
    except ImportError:
        print("rtamt not installed: no comparison")
        bl.write_markdown(args.markdown, head, [t.show()])
        return
    spec = rtamt.StlDiscreteTimeOfflineSpecification()
    spec.declare_var("x", "float")
    spec.declare_var("y", "float")
    spec.spec = FORMULA
    spec.parse()
    inputs = [{"time": list(range(1501)), "x": data[i, :, 0].tolist(), "y": data[i, :, 1].tolist()}
              for i in range(n)]
    theirs = [spec.evaluate(x)[0][1] for x in inputs]
    t_rtamt = best_of(lambda: [spec.evaluate(x) for x in inputs], args.repeat) / n
    agree = np.allclose(np.array(theirs), ours[:n].numpy(), rtol=0, atol=1e-12)
    t.add(f"rtamt, one trace at a time ({n} traces)", f"{t_rtamt * 1e3:.3f} ms", "per trace")
    t.add("values agree (atol 1e-12)", str(agree), "")
    t.add("ratio batch-1 vs batch-1 (rtamt / stlsynth batch 1)", bl.ratio(t_rtamt, t_one), "")
    t.add(f"ratio throughput (rtamt one at a time / stlsynth batch {args.traces})", bl.ratio(t_rtamt, t_batch),
          "target >= 500x")
    bl.write_markdown(args.markdown, head, [t.show()])


if __name__ == "__main__":
    main()
