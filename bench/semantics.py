"""Cost of parsing, compiling and evaluating robustness flavours on the 6-D quad-rotor spec
(quad_landing, horizon 1500), torch engine.

    python bench/semantics.py [--repeat 20] [--markdown FILE] [--quick]

Every row: the first call in a fresh process (cold: empty STLSYNTH_CACHE, so the spec parser's
tables are built; warm: the cache that process filled) and the best of `--repeat` calls in
this process.  `compile` is stlsynth's compile step (NNF, constant folding, predicate
numbering); stlsynth builds no network, so the paper's 7.74 s LB4TL network build (MATLAB, Core
i9, Run1 in the reference results; its evaluation not included) is compared with the whole way
from spec text to a first LB4TL value here (parse + compile + one LB4TL forward): the ratio says
exactly that.  Issue targets: compile < 0.1 s; LB4TL forward + backward for 9 trajectories of
1501 steps in a few milliseconds.
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import torch

sys.path.insert(0, str(Path(__file__).resolve().parent))
sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

import benchlib as bl  # noqa: E402
from stlsynth.semantics import compile_spec, critical, robustness  # noqa: E402
from stlsynth.semantics.algebra import Prefix, algebra  # noqa: E402
from stlsynth.semantics.robustness import robustness_in  # noqa: E402
from stlsynth.spec import load_spec  # noqa: E402

SPEC = bl.ROOT / "specs" / "quad_landing" / "spec.stl"
SIGNALS = ["x", "y", "z", "vx", "vy", "vz", "xf"]
PAPER_BUILD_S = 7.74

FIRST_CODE = f"""
import json, time
import torch
from stlsynth.semantics import compile_spec, robustness
from stlsynth.spec import load_spec
torch.manual_seed(0)
traj = torch.randn(9, 1501, 7, dtype=torch.float64) * 5
t0 = time.perf_counter()
spec = load_spec({str(SPEC)!r})
t1 = time.perf_counter()
cs = compile_spec(spec)
t2 = time.perf_counter()
robustness(cs, traj, {SIGNALS!r}, "lb4tl", 15.0)
t3 = time.perf_counter()
print(json.dumps({{"parse": t1 - t0, "compile": t2 - t1, "lb4tl": t3 - t2, "text_to_value": t3 - t0}}))
"""


def best_of(fn, repeat: int) -> float:
    out = []
    for _ in range(repeat):
        t0 = time.perf_counter()
        fn()
        out.append(time.perf_counter() - t0)
    return min(out)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--repeat", type=int, default=20)
    ap.add_argument("--markdown", default=None)
    ap.add_argument("--quick", action="store_true", help="3 repeats")
    args = ap.parse_args()
    if args.quick:
        args.repeat = 3
    threads = torch.get_num_threads()
    head = bl.header("bench/semantics.py", [
        f"spec {SPEC.name} (quad_landing), batch 9 random trajectories of 1501 steps, float64, torch {threads} "
        f"thread(s); first call in a fresh process (cold / warm cache) and best of {args.repeat} in this one"
        + (" (--quick)" if args.quick else "")], threads)
    first = bl.cold_warm(FIRST_CODE, threads)
    spec = load_spec(SPEC)
    cs = compile_spec(spec)
    torch.manual_seed(0)
    traj = torch.randn(9, 1501, 7, dtype=torch.float64) * 5

    def lb4tl_fwd_bwd():
        x = traj.clone().requires_grad_(True)
        robustness(cs, x, SIGNALS, "lb4tl", 15.0).sum().backward()

    known = 375  # the first quarter of the trace (the warm start's curriculum climb)

    def prefix_fwd_bwd():
        x = traj.clone().requires_grad_(True)
        robustness(cs, x, SIGNALS, "lb4tl", 15.0, known=known).clamp(max=1.0).sum().backward()

    def guarded_prefix_fwd_bwd():
        """The same prefix with +inf for the unknown steps, so the smooth algebra is guarded."""
        x = traj.clone().requires_grad_(True)
        robustness_in(Prefix(algebra("lb4tl", 15.0, True), known), cs, x, SIGNALS).clamp(max=1.0).sum().backward()

    r = args.repeat
    rows = [
        ("parse spec file", "parse", best_of(lambda: load_spec(SPEC), r)),
        ("compile (NNF, constant folding, predicate numbering)", "compile", best_of(lambda: compile_spec(spec), r)),
        ("exact robustness, batch 9", None, best_of(lambda: robustness(cs, traj, SIGNALS), r)),
        ("critical predicate + time, batch 9", None, best_of(lambda: critical(cs, traj, SIGNALS), r)),
        ("LB4TL forward, batch 9", "lb4tl", best_of(lambda: robustness(cs, traj, SIGNALS, "lb4tl"), r)),
        ("LB4TL forward + backward, batch 9", None, best_of(lb4tl_fwd_bwd, r)),
        (f"LB4TL of the first {known} steps (finite stand-in), forward + backward, batch 9", None,
         best_of(prefix_fwd_bwd, r)),
        (f"LB4TL of the first {known} steps, +inf and the guarded algebra, forward + backward, batch 9", None,
         best_of(guarded_prefix_fwd_bwd, r)),
    ]
    t = bl.Table([f"Robustness on {SPEC.name} (quad_landing: horizon {cs.horizon}, {len(cs.predicates)} predicates), "
                  f"torch, {threads} thread(s); times in ms"],
                 ["step", "first call, cold process", "first call, warm process", f"best of {r}"])
    for name, key, best in rows:
        c = f"{1e3 * first['cold'][key]:.3f}" if key else "-"
        w = f"{1e3 * first['warm'][key]:.3f}" if key else "-"
        t.add(name, c, w, f"{1e3 * best:.3f}")
    tc, tw = first["cold"]["text_to_value"], first["warm"]["text_to_value"]
    t.add("spec text -> first LB4TL value (parse + compile + one forward)", f"{1e3 * tc:.3f}", f"{1e3 * tw:.3f}", "-")
    t.add(f"ratio: the paper's LB4TL network build ({PAPER_BUILD_S} s) / spec text -> first LB4TL value",
          bl.ratio(PAPER_BUILD_S, tc), bl.ratio(PAPER_BUILD_S, tw), "-")
    t.add("ratio: guarded / finite stand-in prefix, forward + backward", "-", "-", bl.ratio(rows[-1][2], rows[-2][2]))
    bl.write_markdown(args.markdown, head, [t.show()])


if __name__ == "__main__":
    main()
