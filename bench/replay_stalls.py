"""Which finished runs would a stall rule have changed?  Replays a run's recorded robustness
through the trainer's own stall bookkeeping (`State.observe`, `StallPolicy.act`) and prints,
per history, the first iteration where the rule's action differs from the recorded one.

    python bench/replay_stalls.py HISTORY.jsonl ... [--window 200] [--reinit 2] [--min-progress 0.01]

A run's history up to its first differing stall action is the one it would have run with the
rule, so a run the rule never reaches (`same`) is unchanged by it, to the last digit.  The
replay checks itself: with the rule's reinit switched off it must stall exactly where the
history did (`MISMATCH` otherwise: another window, or a history written with other settings).
Used for `[train.stall] reinit` (docs/results.md, "Fresh attempts"): the saved histories of
multi_dubins10, quad_landing, the noise experiment and the portfolio.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import numpy as np
import torch

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from stlsynth.config import Stall  # noqa: E402
from stlsynth.train.adam import Moments  # noqa: E402
from stlsynth.train.algorithm import State  # noqa: E402
from stlsynth.train.extensions import StallPolicy  # noqa: E402

STALL_FLAGS = ("escape", "restart", "reinit")  # and a warm start: `warm_start` not None


def replay(records: list[dict], policy: StallPolicy, min_progress: float) -> list[tuple[int, str]]:
    """The stall actions the policy takes on the recorded robustness, until its first reinit."""
    theta = torch.zeros(1, dtype=torch.float64)
    st = State(theta=theta, moments=Moments.zeros_like(theta), rng=np.random.default_rng(0))
    out = []
    for r in records:
        st.observe(r["iteration"], float(r["robustness"]), min_progress)
        act = policy.act(st)
        if act is not None:
            out.append((r["iteration"], act))
            if act == "reinit":
                break
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("histories", nargs="+")
    ap.add_argument("--window", type=int, default=200, help="[train.stall] iterations of the runs")
    ap.add_argument("--reinit", type=int, default=Stall().reinit)
    ap.add_argument("--min-progress", type=float, default=Stall().min_progress)
    args = ap.parse_args()
    plain = StallPolicy(args.window, "escape", 0)
    rule = StallPolicy(args.window, "escape", args.reinit)
    changed = 0
    for h in args.histories:
        records = [json.loads(line) for line in Path(h).read_text().splitlines() if line.strip()]
        recorded = [r["iteration"] for r in records
                    if any(r.get(k) for k in STALL_FLAGS) or r.get("warm_start") is not None]
        first_reinit = next((r["iteration"] for r in records if r.get("reinit")), None)
        until = [j for j in recorded if first_reinit is None or j < first_reinit]
        mine = [j for j, _ in replay(records, plain, args.min_progress)]
        if mine[:len(until)] != until:
            print(f"MISMATCH  {h}: recorded stalls {until[:6]}, replayed {mine[:6]}")
            continue
        hit = next((j for j, a in replay(records, rule, args.min_progress) if a == "reinit"), None)
        if hit is not None and (first_reinit is None or hit != first_reinit):
            changed += 1
        last = records[-1]
        verdict = f"changed at {hit}" if hit is not None else "same"
        print(f"{verdict:>16}  last iteration {last['iteration']:>5}"
              f" ({last.get('method')}), stalls {recorded[:6]}{' ...' if len(recorded) > 6 else ''}  {h}")
    print(f"{changed} of {len(args.histories)} runs reach the rule (reinit = {args.reinit}, window {args.window})")


if __name__ == "__main__":
    main()
