"""Shared pieces of the bench scripts: the machine header, seed lists, markdown tables, fresh
kernel caches, and `stlsynth train` timed from outside as a subprocess (wall-clock).

Every table a script prints goes through `Table`, so `--markdown FILE` writes exactly what was
printed, with its caption (what each number is, seeds, machine) above it.
"""

from __future__ import annotations

import json
import os
import platform
import shutil
import subprocess
import sys
import tempfile
import time
from dataclasses import dataclass, field
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]

# Settings `--faithful` must produce (the paper's Algorithm 1); a report that differs is flagged.
PAPER_ALGORITHM = {"lr": 1e-3, "guard.enabled": False, "stall.iterations": 0, "ties.tolerance": 0.0,
                   "gradient_backoff": False, "bundle": False,
                   "perturbation": 0.0}


# ------------------------------------------------------------------ machine and seeds

def machine_line(threads: int | None = None) -> str:
    """One line naming the machine and the conditions a timing was taken under."""
    cpu = platform.processor() or platform.machine()
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                cpu = line.split(":", 1)[1].strip()
                break
    except OSError:
        pass
    load = "n/a"
    if hasattr(os, "getloadavg"):
        load = " / ".join(f"{x:.2f}" for x in os.getloadavg())
    versions = [f"python {platform.python_version()}"]
    for mod in ("torch", "numba"):
        try:
            versions.append(f"{mod} {__import__(mod).__version__}")
        except ImportError:
            pass
    t = f", {threads} thread(s) per run" if threads is not None else ""
    return (f"machine: {cpu}, {os.cpu_count()} cores{t}; load average (1/5/15 min) at start {load}; "
            f"{', '.join(versions)}")


def header(script: str, what: list[str], threads: int | None = None) -> list[str]:
    """Print (and return) the header: the machine line, then what each printed number is."""
    lines = [f"# {script}", machine_line(threads)] + [f"  {w}" for w in what]
    print("\n".join(lines), flush=True)
    return lines


def parse_seeds(text: str) -> list[int]:
    """`100-107`, `0,3,5` or `100-103,200` -> the sorted seed list (a bare `8` is seed 8, not 8
    seeds): `stlsynth sweep --seeds`' rule, with its error as the script's exit message."""
    if str(ROOT) not in sys.path:
        sys.path.insert(0, str(ROOT))
    from stlsynth.errors import StlsynthError
    from stlsynth.sweep import parse_seeds as parse
    try:
        return parse(text)
    except StlsynthError as exc:
        raise SystemExit(str(exc)) from None


def seeds_text(seeds: list[int]) -> str:
    """The compact form of a seed list, for captions."""
    if seeds == list(range(seeds[0], seeds[0] + len(seeds))) and len(seeds) > 1:
        return f"{seeds[0]}-{seeds[-1]}"
    return ",".join(map(str, seeds))


# ------------------------------------------------------------------ tables

@dataclass
class Table:
    """A markdown table with a caption; `show()` prints it and keeps it for `--markdown`."""

    caption: list[str]
    columns: list[str]
    rows: list[list[str]] = field(default_factory=list)

    def add(self, *cells) -> None:
        self.rows.append([str(c) for c in cells])

    def text(self) -> str:
        lines = [*self.caption, "", "| " + " | ".join(self.columns) + " |",
                 "|" + "---|" * len(self.columns)]
        lines += ["| " + " | ".join(r) + " |" for r in self.rows]
        return "\n".join(lines) + "\n"

    def show(self) -> str:
        out = self.text()
        print("\n" + out, flush=True)
        return out


def write_markdown(path: str | None, head: list[str], tables: list[str], quiet: bool = False) -> None:
    """Write the header (as an HTML comment, so a pasted table keeps its provenance) and tables."""
    if not path:
        return
    body = "<!--\n" + "\n".join(head) + "\n-->\n\n" + "\n".join(tables)
    Path(path).write_text(body)
    if not quiet:
        print(f"markdown written to {path}")


def ratio(a: float | None, b: float | None) -> str:
    """a / b as `12x` (two significant digits below 10)."""
    if not a or not b:
        return "-"
    r = a / b
    return f"{r:.2g}x" if r < 10 else f"{r:.0f}x"


def fmt_s(x: float | None) -> str:
    return "-" if x is None else (f"{x:.2f}" if x < 10 else f"{x:.1f}")


# ------------------------------------------------------------------ caches

def fresh_cache_env(base: dict | None = None) -> tuple[dict, Path]:
    """An environment with empty stlsynth and numba caches (a cold start: every kernel compiles)."""
    d = Path(tempfile.mkdtemp(prefix="stlsynth-cold-"))
    env = dict(os.environ if base is None else base)
    env["STLSYNTH_CACHE"] = str(d / "stlsynth")
    env["NUMBA_CACHE_DIR"] = str(d / "numba")
    return env, d


def thread_env(threads: int, base: dict | None = None) -> dict:
    env = dict(os.environ if base is None else base)
    for k in ("OMP_NUM_THREADS", "MKL_NUM_THREADS", "NUMBA_NUM_THREADS"):
        env[k] = str(threads)
    env["PYTHONPATH"] = str(ROOT) + (os.pathsep + env["PYTHONPATH"] if env.get("PYTHONPATH") else "")
    return env


def timed_python(code: str, env: dict) -> tuple[float, str]:
    """Run `python -c code` in a fresh process; (wall seconds, its stdout)."""
    t0 = time.perf_counter()
    p = subprocess.run([sys.executable, "-c", code], env=env, capture_output=True, text=True, cwd=ROOT)
    wall = time.perf_counter() - t0
    if p.returncode != 0:
        raise SystemExit(f"child process failed ({p.returncode}):\n{p.stderr[-2000:]}")
    return wall, p.stdout


def cold_warm(code: str, threads: int) -> dict:
    """Run `code` twice in fresh processes: with empty caches (cold), then again on the caches
    the first run filled (warm).  Each child prints one JSON object; returns {cold, warm} of
    {"wall_s": process wall-clock, **child's JSON}."""
    env, d = fresh_cache_env(thread_env(threads))
    try:
        out = {}
        for name in ("cold", "warm"):
            wall, stdout = timed_python(code, env)
            out[name] = {"wall_s": wall, **json.loads(stdout.strip().splitlines()[-1])}
        return out
    finally:
        shutil.rmtree(d, ignore_errors=True)


# ------------------------------------------------------------------ training runs, timed from outside

@dataclass
class Run:
    """One `stlsynth train` process: its report.json and the wall-clock of the whole process."""

    task: str
    label: str
    seed: int
    cache: str            # "cold" (empty caches) or "warm" (caches already filled for this task)
    wall_s: float
    report: dict

    @property
    def ok(self) -> bool:
        return bool(self.report["satisfied"])

    @property
    def it(self) -> int:
        return int(self.report["iterations"])

    @property
    def iter_s(self) -> float:
        return float(self.report["runtime_s"])

    @property
    def rho(self) -> float:
        return float(self.report["robustness"])

    def cell(self) -> str:
        return str(self.it) if self.ok else f"DNF[{self.rho:.3g}] at {self.it}"

    def not_paper(self) -> list[str]:
        """The paper-algorithm settings this run did not have (for runs that claim --faithful)."""
        s = _flat(self.report.get("settings", {}))
        return [f"{k}={s.get(k)!r}" for k, v in PAPER_ALGORITHM.items() if k in s and s[k] != v]


def _flat(d: dict, prefix: str = "") -> dict:
    """{"ties": {"tolerance": 0.1}} -> {"ties.tolerance": 0.1} (report.json's grouped settings)."""
    out: dict = {}
    for k, v in d.items():
        if isinstance(v, dict):
            out.update(_flat(v, f"{prefix}{k}."))
        else:
            out[f"{prefix}{k}"] = v
    return out


def toml_value(v) -> str:
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, (int, float)):
        return repr(v)
    return json.dumps(str(v))


def set_args(overrides: dict, prefix: str = "") -> list[str]:
    """Nested overrides -> `--set a.b=value` arguments for the CLI."""
    out: list[str] = []
    for k, v in overrides.items():
        key = f"{prefix}{k}"
        if isinstance(v, dict):
            out += set_args(v, key + ".")
        else:
            out += ["--set", f"{key}={toml_value(v)}"]
    return out


def task_path(task: str) -> Path:
    return Path(task).resolve() if task.endswith(".toml") else ROOT / "specs" / task / "task.toml"


def train_process(task: str, out: Path, seed: int, cap: int | None, extra: list[str], env: dict,
                  label: str, cache: str) -> Run:
    """`python -m stlsynth.cli train` in its own process, timed from outside: interpreter start,
    imports, task load, kernel build (cold or warm), training and reports."""
    cmd = [sys.executable, "-m", "stlsynth.cli", "train", str(task_path(task)), "--out", str(out), "--force",
           "--json", "--seed", str(seed), *extra]
    if cap is not None:
        cmd += ["--max-iterations", str(cap)]
    t0 = time.perf_counter()
    p = subprocess.run(cmd, env=env, capture_output=True, text=True, cwd=ROOT)
    wall = time.perf_counter() - t0
    if p.returncode not in (0, 2):  # 2: trained, spec not satisfied
        raise SystemExit(f"{' '.join(cmd)}\nfailed ({p.returncode}): {p.stderr.strip()[-2000:]}")
    report = json.loads((out / "report.json").read_text())
    return Run(task_path(task).parent.name, label, seed, cache, wall, report)


class Caches:
    """Kernel caches for a bench run: `cold()` gives an empty one per run; `warm(task)` a shared
    one, filled for `task` first by a 1-iteration run that is not timed."""

    def __init__(self, root: Path, threads: int):
        self.root, self.threads = root, threads
        self.shared, self._dir = fresh_cache_env(thread_env(threads))
        self.primed: set[str] = set()

    def cold(self) -> dict:
        return fresh_cache_env(thread_env(self.threads))[0]

    def warm(self, task: str, extra: list[str]) -> dict:
        # kernels depend on the model and the controller, not on [train] settings
        key = task + " " + " ".join(v for k, v in zip(extra, extra[1:]) if k == "--set" and not v.startswith("train."))
        if key not in self.primed:
            train_process(task, self.root / f"prime_{len(self.primed)}", 0, 1, extra, self.shared, "prime", "cold")
            self.primed.add(key)
        return self.shared

    def close(self) -> None:
        shutil.rmtree(self._dir, ignore_errors=True)


def run_case(task: str, seed: int, cap: int | None, extra: list[str], caches: Caches, modes: str, out: Path,
             label: str) -> list[Run]:
    """Train `task` at `seed` cold, warm, or both (cold first; the warm run then reuses the caches
    the cold run filled, and must repeat its iterations exactly)."""
    runs = []
    if modes in ("cold", "both"):
        env = caches.cold()
        runs.append(train_process(task, out / "cold", seed, cap, extra, env, label, "cold"))
        if modes == "both":
            runs.append(train_process(task, out / "warm", seed, cap, extra, env, label, "warm"))
            shutil.rmtree(Path(env["STLSYNTH_CACHE"]).parent, ignore_errors=True)
            a, b = runs
            if (a.it, a.rho) != (b.it, b.rho):
                print(f"WARNING {task} seed {seed}: cold and warm runs differ ({a.cell()} vs {b.cell()})")
        else:
            shutil.rmtree(Path(env["STLSYNTH_CACHE"]).parent, ignore_errors=True)
    else:
        runs.append(train_process(task, out / "warm", seed, cap, extra, caches.warm(task, extra), label, "warm"))
    return runs


WALL_NOTE = ("iteration s = `runtime_s` of report.json (time inside the training iterations only); "
             "wall s = the whole `python -m stlsynth.cli train` process timed from outside (interpreter start, "
             "imports, task load, kernel build, training, reports); cold = empty STLSYNTH_CACHE and "
             "NUMBA_CACHE_DIR (every kernel compiles), warm = caches already filled for the task")


# ------------------------------------------------------------------ the paper's settings

REF = ROOT / "tests" / "data" / "reference"
# The reference code's initial guesses (seed_code.md section 4); multi_dubins10's
# (`random_init.mat`) is not in the reference repository, so it starts from random weights.
PAPER_INIT = {
    "dubins_10": REF / "dubins_K10_50_100_theta0.json", "dubins_50": REF / "dubins_K10_50_100_theta0.json",
    "dubins_100": REF / "dubins_K10_50_100_theta0.json", "dubins_500": REF / "dubins_K500_1000_theta0.json",
    "dubins_1000": REF / "dubins_K500_1000_theta0.json", "quad_landing": REF / "quad6_platform_theta0.json",
    "quad12_hoops": REF / "quad12_theta0.json",
}
# Paper hyperparameters pinned for the faithful tables (beyond `--faithful`'s algorithm switches),
# whatever the shipped task file says (multi_dubins10 ships the paper's N1 since the eleventh session).
PAPER_KEYS = {"multi_dubins10": {"train": {"N1": 30}}}


def paper_overrides(task: str) -> dict:
    """--set overrides that give `task` the paper's initial weights (raw step k as time input, as
    those weights expect) and hyperparameters; with `--faithful` this is the paper's run."""
    over: dict = {}
    name = task_path(task).parent.name
    if name in PAPER_INIT:
        over["controller"] = {"weights": str(PAPER_INIT[name]), "time_input": "raw"}
    for section, keys in PAPER_KEYS.get(name, {}).items():
        over.setdefault(section, {}).update(keys)
    return over


def init_label(task: str, overrides: dict) -> str:
    """Which initial weights a run starts from, for the table."""
    w = overrides.get("controller", {}).get("weights")
    if w is None:
        import tomllib
        w = tomllib.loads(task_path(task).read_text()).get("controller", {}).get("weights")
    if w is None:
        return "random (seeded)"
    return "the paper's" if Path(w).name in {p.name for p in PAPER_INIT.values()} or Path(w).name == "theta0.json" \
        else Path(w).name
