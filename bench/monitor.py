"""Monitor speed: stlsynth (batched torch) vs rtamt (one trace at a time), same process, same traces.

Spec: always[0,1500] (x > -5) and eventually[1100,1400] always[0,5] (y > -1), 1000 random traces
of 1501 steps.  rtamt is timed on a subset (it is ~100x slower per trace) and compared per trace.
Target (issue 2): stlsynth >= 500x faster per trace.
"""

from __future__ import annotations

import argparse
import time

import numpy as np
import torch

from stlsynth.semantics import compile_spec, robustness
from stlsynth.spec import parse_formula

FORMULA = "always[0,1500] (x > -5) and eventually[1100,1400] always[0,5] (y > -1)"


def best_of(fn, repeat: int) -> float:
    times = []
    for _ in range(repeat):
        t0 = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t0)
    return min(times)


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--traces", type=int, default=1000)
    ap.add_argument("--rtamt-traces", type=int, default=20)
    ap.add_argument("--threads", type=int, default=torch.get_num_threads())
    args = ap.parse_args()
    torch.set_num_threads(args.threads)
    rng = np.random.default_rng(0)
    data = rng.normal(0.0, 3.0, size=(args.traces, 1501, 2))
    t0 = time.perf_counter()
    cs = compile_spec(parse_formula(FORMULA))
    compile_s = time.perf_counter() - t0
    traces = torch.as_tensor(data)
    ours = robustness(cs, traces, ["x", "y"])
    t_ours = best_of(lambda: robustness(cs, traces, ["x", "y"]), 5)
    t32 = best_of(lambda: robustness(cs, traces.float(), ["x", "y"]), 5)
    print(f"formula: {FORMULA}")
    print(f"compile: {compile_s * 1e3:.2f} ms")
    print(f"stlsynth float64, batch {args.traces}: {t_ours * 1e3:.2f} ms total, "
          f"{t_ours / args.traces * 1e6:.1f} us per trace")
    print(f"stlsynth float32, batch {args.traces}: {t32 * 1e3:.2f} ms total, "
          f"{t32 / args.traces * 1e6:.1f} us per trace")
    try:
        import rtamt
    except ImportError:
        print("rtamt not installed: no comparison")
        return
    spec = rtamt.StlDiscreteTimeOfflineSpecification()
    spec.declare_var("x", "float")
    spec.declare_var("y", "float")
    spec.spec = FORMULA
    spec.parse()
    n = min(args.rtamt_traces, args.traces)
    t0 = time.perf_counter()
    theirs = []
    for i in range(n):
        res = spec.evaluate({"time": list(range(1501)), "x": data[i, :, 0].tolist(),
                             "y": data[i, :, 1].tolist()})
        theirs.append(res[0][1])
    t_rtamt = (time.perf_counter() - t0) / n
    agree = np.allclose(np.array(theirs), ours[:n].numpy(), rtol=0, atol=1e-12)
    print(f"rtamt: {t_rtamt * 1e3:.2f} ms per trace ({n} traces); values agree: {agree}")
    print(f"ratio (rtamt / stlsynth per trace): {t_rtamt / (t_ours / args.traces):.0f}x "
          f"(target >= 500x)")


if __name__ == "__main__":
    main()
