"""Statistical verification of a trained controller by order statistics (paper: "Statistical
verification of synthesized controllers").

Draw M i.i.d. initial states (and noise, if the task has it: the runs of a seed, `draws.py`), simulate, and let R_i = -rho_i be
the negated exact robustness, sorted ascending.  For the l-th order statistic R_(l),

    Pr[ Pr[R < R_(l)] >= delta1 ] >= delta2,   delta2 = 1 - I_{delta1}(l, M + 1 - l)

(I = the regularised incomplete Beta function).  If R_(l) < 0, every run in that probability
mass has rho > 0: with confidence delta2, the controller satisfies the spec with probability at
least delta1.  The default l = ceil((M + 1)(1 - 1e-4)); M = 10^5 gives l = 99991 and
delta2 = 0.542 at delta1 = 0.9999, 0.995 at delta1 = 0.9998 (the paper's numbers).

Memory does not grow with M: initial states and noise are drawn per batch, and each batch is
folded into running statistics -- min robustness and the first run attaining it (with its
trajectory, to explain it), the number of satisfying runs, and for R_(l) only the
min(l, M + 1 - l) values on the short side of it (a partial sort every time the buffer doubles;
at most MAX_ELEMENTS of them).  Every figure equals the one from sorting all M values.  The
histogram is drawn from all M robustness values when M <= HIST_SAMPLE, else from a uniform
reservoir sample of HIST_SAMPLE of them (seeded), scaled to M runs.

On another backend (`--backend ray`) blocks of whole batches are jobs on other workers: each
gets the checkpoint's contents and the random stream's position at its first run, and the
driver folds the blocks' values in run order, so every figure is the one of the local run.
"""

from __future__ import annotations

import math
import time
import uuid
from dataclasses import dataclass, field
from fractions import Fraction

import numpy as np
import torch
from scipy.special import betainc

from .draws import NOISE_BLOCK, Runs, has_noise
from .errors import StlsynthError
from .limits import MAX_ELEMENTS
from .train.rundir import VERIFY_OUTPUTS as OUTPUTS  # the files a verification adds to a run folder

__all__ = ["NOISE_BLOCK", "OUTPUTS", "VerifyResult", "confidence", "headline", "markdown", "order_level",
           "plot_histogram", "prepare_folder", "save", "verify"]
HIST_SAMPLE = 100_000  # robustness values kept for the histogram (every value when M <= this)


def order_level(samples: int, miss: float | str = "1e-4") -> int:
    """l = ceil((M + 1)(1 - miss)), computed exactly (no float rounding at the ceiling)."""
    l = math.ceil((samples + 1) * (1 - Fraction(str(miss))))
    return max(1, min(samples, l))


def confidence(coverage: float, ell: int, samples: int) -> float:
    """delta2 = 1 - I_{delta1}(l, M + 1 - l)."""
    return float(1.0 - betainc(ell, samples + 1 - ell, coverage))


@dataclass
class VerifyResult:
    samples: int
    ell: int
    R_ell: float
    guarantee_holds: bool
    coverage: float
    confidence: float
    empirical_satisfaction: float
    min_robustness: float
    worst_initial_state: dict
    worst_index: int
    worst_critical: dict
    table: list[tuple[float, float]]
    noise: bool
    runtime_s: float
    robustness: np.ndarray = field(repr=False)  # all M values in order, or a HIST_SAMPLE reservoir
    simulate_s: float = 0.0    # of runtime_s: closed-loop rollouts
    robustness_s: float = 0.0  # of runtime_s: exact robustness
    worst_trajectory: np.ndarray | None = field(default=None, repr=False)  # [T, n], for its plot

    @property
    def margin(self) -> float:
        """-R_(l): the robustness that at least a delta1 share of initial states reach (> 0: holds)."""
        return -self.R_ell

    @property
    def violations(self) -> int:
        """Runs with robustness <= 0."""
        return self.samples - round(self.empirical_satisfaction * self.samples)

    def to_json(self) -> dict:
        return {"samples": self.samples, "ell": self.ell, "R_ell": self.R_ell, "margin": self.margin,
                "guarantee_holds": self.guarantee_holds, "coverage": self.coverage,
                "confidence": self.confidence, "empirical_satisfaction": self.empirical_satisfaction,
                "min_robustness": self.min_robustness, "worst_initial_state": self.worst_initial_state,
                "worst_index": self.worst_index, "worst_critical": self.worst_critical,
                "table": [{"coverage": c, "confidence": d} for c, d in self.table],
                "noise": self.noise, "runtime_s": self.runtime_s, "simulate_s": self.simulate_s,
                "robustness_s": self.robustness_s}


class _Smallest:
    """The k-th smallest value of a stream, holding at most about 2k + one batch of values."""

    def __init__(self, k: int):
        self.k, self.kept, self.buffer, self.buffered = k, np.empty(0), [], 0

    def push(self, values: np.ndarray) -> None:
        self.buffer.append(values)
        self.buffered += len(values)
        if self.buffered >= max(self.k, 1024):
            self._compact()

    def _compact(self) -> None:
        vals = np.concatenate([self.kept, *self.buffer])
        self.kept = vals if len(vals) <= self.k else np.partition(vals, self.k - 1)[:self.k]
        self.buffer, self.buffered = [], 0

    def value(self) -> float:
        self._compact()
        return float(np.partition(self.kept, self.k - 1)[self.k - 1])


class _Reservoir:
    """A uniform sample of at most `size` values of a stream (all of them, in order, if it is shorter).

    One uniform draw per value past `size` (algorithm R), so the sample does not depend on how the
    stream is chunked."""

    def __init__(self, size: int, seed: int):
        self.size, self.seen, self.values = size, 0, np.empty(0)
        self.rng = np.random.default_rng([seed, 13])

    def push(self, values: np.ndarray) -> None:
        fill = min(len(values), self.size - len(self.values))
        if fill:
            self.values = np.concatenate([self.values, values[:fill]])
        rest = values[fill:]
        if len(rest):
            index = self.seen + fill + np.arange(len(rest))  # 0-based position in the stream
            slot = np.floor(self.rng.random(len(rest)) * (index + 1)).astype(np.int64)
            hit = np.nonzero(slot < self.size)[0]
            # replacements happen in stream order: for a slot hit twice, the later value stays
            _, last = np.unique(slot[hit][::-1], return_index=True)
            pick = hit[len(hit) - 1 - last]
            self.values[slot[pick]] = rest[pick]
        self.seen += len(values)


class _Fold:
    """verify's running statistics, fed batch by batch in run order (whoever simulated them)."""

    def __init__(self, samples: int, ell: int, seed: int):
        # R_(l) is the l-th smallest R = -rho: keep the l smallest R, or the M + 1 - l smallest rho
        self.low_side = ell <= samples + 1 - ell
        self.order = _Smallest(ell if self.low_side else samples + 1 - ell)
        MAX_ELEMENTS.check(self.order.k, f"the number of values kept for R_(l), min(l, M + 1 - l) with l = {ell}, "
                           f"M = {samples},", hint="choose --level nearer 1 or M")
        self.hist = _Reservoir(HIST_SAMPLE, seed)
        self.worst_states: torch.Tensor | None = None  # the worst run, kept to explain it (no re-simulation)
        self.worst_rho, self.worst = math.inf, 0
        self.satisfied = 0
        self.t_sim = self.t_rob = 0.0

    def push(self, b: _Batch) -> None:
        rho = b.rho
        self.order.push(-rho if self.low_side else rho)
        self.hist.push(rho)
        self.satisfied += int(np.count_nonzero(rho > 0))
        if self.worst_states is None or rho[b.worst] < self.worst_rho:
            self.worst_states, self.worst_rho, self.worst = b.worst_states, rho[b.worst], b.start + b.worst
        self.t_sim, self.t_rob = self.t_sim + b.sim_s, self.t_rob + b.rob_s

    def R_ell(self) -> float:
        return self.order.value() if self.low_side else -self.order.value()


@dataclass
class _Batch:
    """One batch of runs: its robustness values, its first worst run (index and trajectory), timings."""
    start: int
    rho: np.ndarray
    worst: int
    worst_states: torch.Tensor
    sim_s: float
    rob_s: float


class _Runner:
    """Simulates and scores batches of runs: the same code on the driver and on a worker."""

    def __init__(self, task, engine, theta: torch.Tensor):
        from .semantics import compile_spec
        self.task, self.engine, self.theta = task, engine, theta
        self.cs = compile_spec(task.spec)
        self.fast = None
        if engine.compiled:
            from .fast.spec_engine import fast_critical
            self.fast = fast_critical(self.cs, task.states)

    def batch(self, runs: Runs, n: int) -> _Batch:
        """The next n runs of `runs`."""
        from .semantics import robustness
        start = runs.start
        s0, w = runs.take(n)
        t1 = time.perf_counter()
        states, _ = self.engine.simulate(self.theta, s0, w)
        t2 = time.perf_counter()
        if self.fast is not None:
            r = torch.from_numpy(self.fast(states.numpy())[0])
        else:
            r = robustness(self.cs, states, self.task.states)
        rho = torch.nan_to_num(r, nan=-math.inf, posinf=math.inf, neginf=-math.inf).cpu().numpy()
        i = int(np.argmin(rho))
        return _Batch(start, rho, i, states[i:i + 1].clone(), t2 - t1, time.perf_counter() - t2)


@dataclass(frozen=True)
class Source:
    """How a worker rebuilds what verify needs: the checkpoint's contents (texts and weights, never a
    path: no file system is shared), the engine's name and the device."""
    checkpoint: dict
    engine: str = "auto"
    device: str = "cpu"
    token: str = field(default_factory=lambda: uuid.uuid4().hex)  # names this Source in a worker's cache

    def build(self):
        from .artifacts import controller_from_checkpoint, make_engine, task_from_checkpoint
        task = task_from_checkpoint(self.checkpoint)
        ctrl = controller_from_checkpoint(self.checkpoint, task, torch.float64)
        engine = make_engine(task, ctrl, torch.float64, self.device, self.engine)
        return task, engine, self.checkpoint["theta"].to(torch.float64)


def verify(task, engine, theta: torch.Tensor, samples: int = 100_000, coverage: float = 0.9998,
           miss: float | str = "1e-4", ell: int | None = None, seed: int = 0, noise: bool | None = None,
           batch_size: int = 2000, progress=None, executor=None, source: Source | None = None,
           on_retry=None) -> VerifyResult:
    """Verify `theta` on `task` with `samples` i.i.d. initial states, in chunks of `batch_size`.

    With an `executor` (`backends.open_executor`; `source` is what its workers rebuild the task
    from), blocks of whole batches run as its jobs and are folded here in run order: every
    figure is the one of the run without it.  `on_retry(line)` when a lost block is rerun."""
    from .semantics import compile_spec, critical
    t0 = time.perf_counter()
    dtype = torch.float64
    noisy = has_noise(task)
    use_noise = noisy if noise is None else (noise and noisy)
    ell = ell if ell is not None else order_level(samples, miss)
    fold = _Fold(samples, ell, seed)
    task.check_batch(min(batch_size, samples), "a verification batch", hint="lower --batch-size")
    runs = Runs(task, seed, use_noise, dtype)
    if executor is None:
        runner = _Runner(task, engine, theta)
        for start in range(0, samples, batch_size):
            stop = min(start + batch_size, samples)
            fold.push(runner.batch(runs, stop - start))
            if progress is not None:
                progress(stop, samples)
    else:
        if source is None:
            raise ValueError("a distributed verify needs the Source its workers rebuild the task from")
        _distributed(executor, source, runs, fold, samples, batch_size, progress, on_retry)
    R_ell = fold.R_ell()
    worst_states = fold.worst_states
    assert worst_states is not None  # samples >= 1
    s0 = worst_states[:, 0]
    cs = compile_spec(task.spec)
    c = critical(cs, worst_states, task.states)
    pid = int(c.pred[0])
    crit = {"predicate": cs.predicate_text(pid), "line": cs.predicate_line(pid), "time": int(c.time[0]),
            "value": float(c.value[0])}
    table = [(d1, confidence(d1, ell, samples)) for d1 in (0.99, 0.999, 0.9995, 0.9998, 0.9999)]
    if coverage not in [d for d, _ in table]:
        table.append((coverage, confidence(coverage, ell, samples)))
        table.sort()
    return VerifyResult(
        samples=samples, ell=ell, R_ell=R_ell, guarantee_holds=R_ell < 0, coverage=coverage,
        confidence=confidence(coverage, ell, samples),
        empirical_satisfaction=fold.satisfied / samples, min_robustness=float(fold.worst_rho),
        worst_initial_state={n: float(v) for n, v in zip(task.states, s0[0].tolist(), strict=True)},
        worst_index=fold.worst, worst_critical=crit, table=table, noise=use_noise,
        runtime_s=time.perf_counter() - t0, robustness=fold.hist.values, simulate_s=fold.t_sim,
        robustness_s=fold.t_rob, worst_trajectory=worst_states[0].cpu().numpy())


# ------------------------------------------------------------------ blocks on other workers

BLOCK_RUNS = 10_000   # runs per distributed block (whole batches): a few ms of job overhead per block
BLOCK_RETRIES = 2     # a block lost with its worker is rerun (exactly: it is seeded) this many times


@dataclass(frozen=True)
class _Block:
    """Runs start..stop-1 in batches of `batch_size`, from the stream's `position` at `start`."""
    start: int
    stop: int
    batch_size: int
    position: tuple
    noise: bool
    seed: int


def _distributed(executor, source: Source, runs: Runs, fold: _Fold, samples: int, batch_size: int,
                 progress, on_retry) -> None:
    """Blocks of whole batches as executor jobs, folded in run order as their predecessors arrive;
    at most 2 per worker slot running or waiting for an earlier one, so the driver holds the values
    of O(worker slots) blocks whatever M is.

    Each block gets the stream's position at its first run; the driver passes over its runs batch
    by batch, as the local loop draws them, without keeping the draws."""
    from .backends import WorkerLost
    per_block = max(1, BLOCK_RUNS // batch_size) * batch_size
    shared = executor.share(source)
    window = 2 * executor.slots
    starts = iter(range(0, samples, per_block))
    running: dict = {}   # job -> (its block, tries so far)
    ready: dict = {}     # block start -> its batches, waiting for earlier blocks
    nxt = 0              # the next run to fold
    try:
        while True:
            while len(running) + len(ready) < window:
                start = next(starts, None)
                if start is None:
                    break
                stop = min(start + per_block, samples)
                block = _Block(start, stop, batch_size, runs.position(), runs.noise, runs.seed)
                for a in range(start, stop, batch_size):
                    runs.skip(min(a + batch_size, stop) - a)
                running[executor.submit(verify_block, shared, block)] = (block, 0)
            if not running:
                break
            for job in executor.wait(list(running), timeout=None):
                block, tries = running.pop(job)
                try:
                    ready[block.start] = executor.result(job)
                except WorkerLost as exc:
                    what = f"verify: block of runs {block.start}..{block.stop - 1}"
                    if tries >= BLOCK_RETRIES:
                        raise StlsynthError(f"{what} lost {tries + 1} times with its worker ({exc})") from None
                    if on_retry is not None:
                        on_retry(f"{what} lost with its worker ({exc}); rerunning it "
                                 f"(try {tries + 2} of {BLOCK_RETRIES + 1})")
                    running[executor.submit(verify_block, shared, block)] = (block, tries + 1)
            while nxt in ready:
                batches = ready.pop(nxt)
                for b in batches:
                    fold.push(b)
                nxt = batches[-1].start + len(batches[-1].rho)
                if progress is not None:
                    progress(nxt, samples)
    finally:
        for job in running:
            executor.cancel(job)


_BUILT: dict = {}  # per worker process: the runner of the last Source, built once


def verify_block(source: Source, block: _Block) -> list[_Batch]:
    """A worker's block: its batches, simulated and scored as the local loop does them."""
    from .backends import fault_point, single_threaded
    fault_point("verify", block.start)
    if _BUILT.get("key") != source.token:
        single_threaded()
        _BUILT.clear()
        _BUILT.update(key=source.token, runner=_Runner(*source.build()))
    runner = _BUILT["runner"]
    runs = Runs(runner.task, block.seed, block.noise, torch.float64).resume(block.position)
    return [runner.batch(runs, min(a + block.batch_size, block.stop) - a)
            for a in range(block.start, block.stop, block.batch_size)]


def headline(res: VerifyResult) -> tuple[str, str]:
    """The verdict and its plain statement, R_(l) left out: R is minus the robustness, negative
    when all is well, which reads as a failure.  Plain text (the console escapes it)."""
    runs = f"{res.samples} runs{' (with noise)' if res.noise else ''}"
    worst = f"robustness {res.min_robustness:+.4g} ({worst_where(res)})"
    if res.guarantee_holds:
        bad = f"; {res.violations} of them violate the spec" if res.violations else ""
        return "guarantee holds", (f"with confidence {res.confidence:.4g} at least {100 * res.coverage:g} % of "
                                   f"initial states satisfy the spec; the worst of {runs} has {worst}{bad}")
    return "guarantee does NOT hold", (f"{res.violations} of {runs} violate the spec "
                                       f"({100 * res.empirical_satisfaction:.3f} % satisfy); the worst has {worst}")


def worst_where(res: VerifyResult) -> str:
    """Where the worst run is decided: run, step, predicate, line."""
    cr = res.worst_critical
    line = "" if cr["line"] is None else f", line {cr['line']}"
    return f"run #{res.worst_index}, step {cr['time']}, `{cr['predicate']}`{line}"


def details(res: VerifyResult) -> str:
    """The order statistic behind the verdict, for those who want it."""
    return (f"order statistic l = {res.ell} of M = {res.samples}: R_(l) = {res.R_ell:.6g} (R = -robustness; "
            f"margin -R_(l) = {res.margin:+.6g}, the guarantee holds when it is > 0)")


def markdown(res: VerifyResult, controller: str) -> str:
    verdict, text = headline(res)
    init = ", ".join(f"{k} = {v:.6g}" for k, v in res.worst_initial_state.items())
    lines = [
        f"# Verification of `{controller}`", "",
        f"**{verdict}**: {text}.", "",
        "## Details", "",
        f"- {details(res)}",
        f"- Pr[ Pr[satisfy] >= {res.coverage:g} ] >= {res.confidence:.4g}" if res.guarantee_holds
        else "- R_(l) >= 0: this order statistic gives no guarantee",
        f"- empirical satisfaction: {100 * res.empirical_satisfaction:.3f} % of {res.samples} i.i.d. initial states"
        f"{' with noise' if res.noise else ''}",
        f"- worst run: robustness {res.min_robustness:.6g} from ({init}), decided at {worst_where(res)}",
        f"- runtime {res.runtime_s:.1f} s", "",
        "| coverage delta1 | confidence delta2 |", "|---|---|",
        *[f"| {c:g} | {d:.4g} |" for c, d in res.table], "",
    ]
    return "\n".join(lines)


def plot_histogram(path, res: VerifyResult) -> None:
    from .plot import _plt, save_figure
    plt = _plt()
    fig, ax = plt.subplots(figsize=(6.4, 4.0))
    finite = res.robustness[np.isfinite(res.robustness)]
    scale = res.samples / len(res.robustness)  # 1 unless the values are a reservoir sample
    ax.hist(finite, bins=80, color="tab:blue", alpha=0.8,
            weights=None if scale == 1 else np.full(len(finite), scale))
    ax.axvline(0.0, color="tab:red", lw=1.0, ls="--", label="robustness 0")
    ax.axvline(-res.R_ell, color="black", lw=1.0, label=f"-R_(l), l = {res.ell}")
    ax.set_xlabel("exact robustness")
    ax.set_ylabel("runs")
    ax.set_title(f"{res.samples} runs: {100 * res.empirical_satisfaction:.2f} % satisfy")
    ax.legend(loc="best")
    save_figure(fig, path)


def prepare_folder(out, force: bool) -> None:
    """Refuse to overwrite an earlier verification without `force`; create `out` (before the runs,
    so a folder that cannot be written fails fast)."""
    from .atomic import write_error
    files = [out / f for f in OUTPUTS]
    if not force and any(f.exists() for f in files):
        raise StlsynthError(f"{next(f for f in files if f.exists())} exists; pass --force to overwrite it")
    try:
        out.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise write_error(out, exc) from None


def save(res: VerifyResult, out, controller: str, task) -> None:
    """verify.json, verify.md, robustness_hist.png and verify_signals.png in `out`, each atomic."""
    from . import jsonout
    from .atomic import atomic_text
    atomic_text(out / "verify.json", jsonout.dumps(res.to_json(), indent=2) + "\n")
    atomic_text(out / "verify.md", markdown(res, controller))
    plot_histogram(out / "robustness_hist.png", res)
    plot_worst_run(out / "verify_signals.png", task, res)


def plot_worst_run(path, task, res: VerifyResult) -> None:
    """The worst run's signals over time, its critical predicate and step marked."""
    from .plot import plot_signals, task_title
    plot_signals(path, res.worst_trajectory[None], task.states, task.spec,
                 task_title(task, f"worst of {res.samples} verification runs (#{res.worst_index}), "
                                  f"robustness {res.min_robustness:.4g}"), [res.min_robustness])
