"""Print the README's task table from the zoo's task files and witness records.

    PYTHONPATH=. python specs/zoo/readme_table.py
"""

from __future__ import annotations

import json
from pathlib import Path

from stlsynth.task import load_task

ZOO = Path(__file__).resolve().parent


def init_kind(task) -> str:
    low, high = task._box()
    n = len(task.train_states())
    return "point" if bool((low == high).all()) else f"box ({n} train states)"


def bounded(task) -> str:
    return "tanh-saturated" if task.model.inputs or "tanh" in str(task.model.derivatives) else "unbounded"


def main() -> None:
    print("| task | model | K | initial set | actions | witness | witness robustness |")
    print("|---|---|---:|---|---|---|---:|")
    for path in sorted(ZOO.glob("*/task.toml")):
        task = load_task(path)
        rec_path = path.parent / "witness" / "witness.json"
        if rec_path.exists():
            rec = json.loads(rec_path.read_text())
            how = {"open_loop": "open loop", "mlp": "MLP"}[rec["kind"]]
            if rec["method"].startswith("an LQR"):
                how += " (an LQR gain, lqr_witness.py)"
            elif rec.get("warm_start") and rec["iterations"] == 0:
                how += f", a hand-drawn path ({Path(rec['warm_start']).with_suffix('.py').name})"
            else:
                how += f", seed {rec['seed']}, {rec['iterations']} Adam steps"
            if "box_samples" in rec:
                bs = rec["box_samples"]
                how += f"; {bs['satisfied']}/{bs['n']} box samples satisfy"
            rob = f"{rec['min_robustness']:.4f}"
        else:
            how, rob = "none", "-"
        print(f"| [{path.parent.name}]({path.parent.name}/task.toml) | {task.model.name} | {task.steps} | "
              f"{init_kind(task)} | {bounded(task)} | {how} | {rob} |")


if __name__ == "__main__":
    main()
