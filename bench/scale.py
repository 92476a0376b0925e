"""Local processes vs Ray on the same cores: verify's blocks, train --restarts, a sweep.

    python bench/scale.py [--quick] [--markdown FILE]     # needs `pip install 'stlsynth[ray]'`

1. `verify` of quad_landing, M = 10^6 (--quick: 2 x 10^4), --backend local (one process, the
   compiled kernels on every core) vs --backend ray (one block task per core): wall-clock of
   the whole command (Ray's start included) and verify.json's runtime_s (the verification alone);
   the ratio ray / local is Ray's overhead.
2. `train --restarts 8` (--quick: 2) of dubins_10, seeds 0.., local pool vs Ray.
3. `sweep` of dubins_10, 2 settings (train.lr) x 8 seeds (--quick: x 2), cap 300 (--quick: 5).
Every command runs as its own process, timed from outside; the Ray instance is started for the
call and shut down after it (no --address).  The checkpoint verified is a 1-iteration
quad_landing controller: verification time does not depend on its quality.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))

import benchlib as bl  # noqa: E402

CLI = [sys.executable, "-m", "stlsynth.cli"]


def timed(args: list, ok=(0, 2)) -> float:
    t0 = time.perf_counter()
    r = subprocess.run(CLI + [str(a) for a in args], cwd=bl.ROOT, capture_output=True, text=True,
                       env={**os.environ, "PYTHONPATH": str(bl.ROOT)})
    if r.returncode not in ok:
        raise SystemExit(f"{' '.join(map(str, args))} failed ({r.returncode}): {r.stderr.strip()[-500:]}")
    return time.perf_counter() - t0


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--quick", action="store_true", help="small sizes: a smoke test (the numbers mean little)")
    ap.add_argument("--markdown", default=None)
    args = ap.parse_args()
    try:
        import ray  # noqa: F401
    except ImportError:
        raise SystemExit("bench/scale.py compares against Ray: pip install 'stlsynth[ray]'") from None
    q = args.quick
    M, restarts, seeds, cap = (20_000, 2, "0-1", 5) if q else (1_000_000, 8, "0-7", 300)
    tmp = Path(tempfile.mkdtemp(prefix="stlsynth-scale-"))
    head = bl.header("bench/scale.py", [f"local vs ray on {os.cpu_count()} cores{' (--quick)' if q else ''}; "
                                        "wall = the whole command timed from outside (Ray's start and stop included)"])
    quad = bl.task_path("quad_landing")
    timed(["train", quad, "--out", tmp / "quad", "--max-iterations", "1", "--quiet"])
    ckpt = tmp / "quad" / "controller.pt"
    rows = []
    for backend in ("local", "ray"):
        w = timed(["verify", ckpt, "--samples", M, "--out", tmp / f"v-{backend}", "--json", "--backend", backend])
        inner = json.loads((tmp / f"v-{backend}" / "verify.json").read_text())["runtime_s"]
        rows.append((backend, w, inner))
    v1 = json.loads((tmp / "v-local" / "verify.json").read_text())
    v2 = json.loads((tmp / "v-ray" / "verify.json").read_text())
    same = all(v1[k] == v2[k] for k in v1 if k not in ("runtime_s", "simulate_s", "robustness_s"))
    t = bl.Table([f"verify quad_landing, M = {M}; verify.json identical: {same}"],
                 ["backend", "wall s", "runtime_s", "ratio (wall)", "ratio (runtime_s)"])
    for b, w, inner in rows:
        t.add(b, f"{w:.1f}", f"{inner:.1f}", f"{w / rows[0][1]:.2f}", f"{inner / rows[0][2]:.2f}")
    tables = [t.show()]
    dub = bl.task_path("dubins_10")
    t2 = bl.Table([f"train dubins_10 --restarts {restarts} --seed 0"], ["backend", "wall s", "ratio"])
    walls = [timed(["train", dub, "--out", tmp / f"r-{b}", "--restarts", restarts, "--seed", 0, "--quiet",
                    "--backend", b]) for b in ("local", "ray")]
    for b, w in zip(("local", "ray"), walls):
        t2.add(b, f"{w:.1f}", f"{w / walls[0]:.2f}")
    tables.append(t2.show())
    t3 = bl.Table([f"sweep dubins_10 --set train.lr=0.01,0.003 --seeds {seeds} --max-iterations {cap}"],
                  ["backend", "wall s", "ratio", "successes"])
    walls = []
    for b in ("local", "ray"):
        walls.append(timed(["sweep", dub, "--set", "train.lr=0.01,0.003", "--seeds", seeds, "--max-iterations", cap,
                            "--out", tmp / f"s-{b}", "--backend", b, "--json"]))
        doc = json.loads((tmp / f"s-{b}" / "sweep.json").read_text())
        t3.add(b, f"{walls[-1]:.1f}", f"{walls[-1] / walls[0]:.2f}",
               " / ".join(f"{e['successes']}/{e['runs']}" for e in doc["summary"]))
    tables.append(t3.show())
    bl.write_markdown(args.markdown, head, tables)
    print(f"runs kept in {tmp}")


if __name__ == "__main__":
    main()
