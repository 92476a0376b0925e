"""Cost of compiling and evaluating robustness flavours on the 6-D quad-rotor spec (horizon 1500).

The paper reports 7.74 s to build the LB4TL network for this spec (~3000-way conjunction); the
issue's targets: compile < 0.1 s, LB4TL forward+backward for 9 trajectories of 1501 steps in a
few milliseconds.  Exact and critical evaluation are timed beside it.
"""

from __future__ import annotations

import time
from pathlib import Path

import torch

from stlsynth.semantics import compile_spec, critical, robustness
from stlsynth.spec import load_spec

SPEC = Path(__file__).resolve().parents[1] / "specs" / "quad_landing" / "spec.stl"
SIGNALS = ["x", "y", "z", "vx", "vy", "vz", "xf"]


def best_of(fn, repeat: int = 20) -> float:
    out = []
    for _ in range(repeat):
        t0 = time.perf_counter()
        fn()
        out.append(time.perf_counter() - t0)
    return min(out)


def main() -> None:
    load_spec(SPEC)  # builds the Lark parser once (cached on disk afterwards)
    t_parse = best_of(lambda: load_spec(SPEC), 5)
    spec = load_spec(SPEC)
    t_compile = best_of(lambda: compile_spec(spec), 5)
    cs = compile_spec(spec)
    torch.manual_seed(0)
    traj = torch.randn(9, 1501, 7, dtype=torch.float64) * 5

    def lb4tl_fwd_bwd():
        x = traj.clone().requires_grad_(True)
        robustness(cs, x, SIGNALS, "lb4tl", 15.0).sum().backward()

    rows = [
        ("parse spec file", t_parse),
        ("compile (NNF, fold, number predicates)", t_compile),
        ("exact robustness, batch 9", best_of(lambda: robustness(cs, traj, SIGNALS))),
        ("critical predicate + time, batch 9", best_of(lambda: critical(cs, traj, SIGNALS))),
        ("LB4TL forward, batch 9", best_of(lambda: robustness(cs, traj, SIGNALS, "lb4tl"))),
        ("LB4TL forward + backward, batch 9", best_of(lb4tl_fwd_bwd)),
    ]
    print(f"spec: {SPEC.name} (quad_landing), horizon {cs.horizon}, {len(cs.predicates)} predicates, "
          f"float64, {torch.get_num_threads()} threads")
    for name, t in rows:
        print(f"  {name:42s} {t * 1e3:9.3f} ms")
    print(f"  paper (MATLAB): LB4TL build 7740 ms -> compile ratio {7.74 / t_compile:.0f}x")


if __name__ == "__main__":
    main()
