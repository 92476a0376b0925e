"""Refactoring check: train every shipped task for a few iterations and compare the histories.

    python bench/same_history.py record DIR [--iterations 40]   # write DIR/<task>.jsonl
    python bench/same_history.py compare DIR [--iterations 40]  # rerun and diff against DIR

A restructuring that claims "histories bit-identical" records with the old code, then compares
with the new one.  Timing fields (`elapsed_s`) are dropped; everything else must match exactly
(JSON text of every record).  Runs use each task's shipped settings and seed, on the engine
`auto` picks, one after the other.
"""

from __future__ import annotations

import argparse
import json
import sys
import tempfile
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
TASKS = sorted(p.parent.name for p in (ROOT / "specs").glob("*/task.toml"))
TIMING = ("elapsed_s",)
# the long-horizon and many-agent tasks cost more per iteration: fewer suffice to diverge
SHORT = {"dubins_1000": 10, "multi_dubins10": 15, "quad12_hoops": 20}


def history(task: str, iterations: int, extra: list[str]) -> list[str]:
    from typer.testing import CliRunner

    from stlsynth.cli import app
    with tempfile.TemporaryDirectory() as out:
        n = min(iterations, SHORT.get(task, iterations))
        args = ["train", str(ROOT / "specs" / task / "task.toml"), "--out", out, "--quiet",
                "--max-iterations", str(n), *extra]
        result = CliRunner().invoke(app, args)
        if result.exit_code not in (0, 2):
            raise SystemExit(f"{task}: train failed ({result.exit_code}): {result.output[-500:]}")
        lines = (Path(out) / "history.jsonl").read_text().splitlines()
    rows = []
    for line in lines:
        rec = json.loads(line)
        for k in TIMING:
            rec.pop(k, None)
        rows.append(json.dumps(rec, sort_keys=True))
    return rows


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("mode", choices=["record", "compare"])
    ap.add_argument("dir", type=Path)
    ap.add_argument("--iterations", type=int, default=40)
    ap.add_argument("--tasks", default=",".join(TASKS))
    ap.add_argument("--faithful", action="store_true", help="train with --faithful")
    a = ap.parse_args()
    extra = ["--faithful"] if a.faithful else []
    a.dir.mkdir(parents=True, exist_ok=True)
    bad = 0
    for task in a.tasks.split(","):
        rows = history(task, a.iterations, extra)
        path = a.dir / f"{task}.jsonl"
        if a.mode == "record":
            path.write_text("".join(r + "\n" for r in rows))
            print(f"{task}: recorded {len(rows)} iterations")
            continue
        old = path.read_text().splitlines()
        same = old == rows
        first = next((i for i, (x, y) in enumerate(zip(old, rows)) if x != y), min(len(old), len(rows)))
        print(f"{task}: {'identical' if same else f'DIFFERENT from iteration {first + 1}'} "
              f"({len(rows)} iterations)")
        bad += not same
    sys.exit(1 if bad else 0)


if __name__ == "__main__":
    main()
