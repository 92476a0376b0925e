"""Statistical verification of a trained controller by order statistics (paper: "Statistical
verification of synthesized controllers").

Draw M i.i.d. initial states (and noise, if the task has it), simulate, and let R_i = -rho_i be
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

from .errors import StlsynthError
from .limits import MAX_ELEMENTS

NOISE_BLOCK = 256  # noise is drawn per block of samples, so results do not depend on --batch-size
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

    def to_json(self) -> dict:
        return {"samples": self.samples, "ell": self.ell, "R_ell": self.R_ell,
                "guarantee_holds": self.guarantee_holds, "coverage": self.coverage,
                "confidence": self.confidence, "empirical_satisfaction": self.empirical_satisfaction,
                "min_robustness": self.min_robustness, "worst_initial_state": self.worst_initial_state,
                "worst_index": self.worst_index, "worst_critical": self.worst_critical,
                "table": [{"coverage": c, "confidence": d} for c, d in self.table],
                "noise": self.noise, "runtime_s": self.runtime_s, "simulate_s": self.simulate_s,
                "robustness_s": self.robustness_s}


def _noise(task, seed: int, start: int, stop: int, dtype):
    """(initial noise [B, n], process noise [B, K, n]) for samples start..stop-1 (None if absent).

    A block's draws are generated row by row (the same stream as one [NOISE_BLOCK, K, n] draw), so
    only the rows of samples start..stop-1 are ever held."""
    std_i, std_p = task.initial_std(dtype), task.process_std(dtype)
    n, K = len(task.states), task.steps
    ini, proc = [], []
    for blk in range(start // NOISE_BLOCK, (stop - 1) // NOISE_BLOCK + 1):
        rng = np.random.default_rng([seed, 7, blk])
        zi = rng.standard_normal((NOISE_BLOCK, n))
        lo = max(start - blk * NOISE_BLOCK, 0)
        hi = min(stop - blk * NOISE_BLOCK, NOISE_BLOCK)
        ini.append(zi[lo:hi])
        if std_p is not None:
            rows = []
            for r in range(hi):
                z = rng.standard_normal((K, n))  # rows before lo are drawn to advance the stream
                if r >= lo:
                    rows.append(z)
            proc.append(np.stack(rows))
    d0 = None if std_i is None else std_i * torch.as_tensor(np.concatenate(ini), dtype=dtype)
    w = None if std_p is None else std_p * torch.as_tensor(np.concatenate(proc), dtype=dtype)
    return d0, w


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


BLOCK_RUNS = 10_000  # runs per distributed block (whole batches): a few ms of task overhead per block


class _Fold:
    """verify's running statistics, fed batch by batch in sample order (whoever simulated them)."""

    def __init__(self, samples: int, ell: int, seed: int):
        self.samples, self.ell = samples, ell
        self.low_side = ell <= samples + 1 - ell  # keep the l smallest R, or the M + 1 - l smallest rho
        self.order = _Smallest(ell if self.low_side else samples + 1 - ell)
        MAX_ELEMENTS.check(self.order.k, f"the number of values kept for R_(l), min(l, M + 1 - l) with l = {ell}, "
                           f"M = {samples},", hint="choose --level nearer 1 or M")
        self.hist = _Reservoir(HIST_SAMPLE, seed)
        self.worst_states, self.worst_rho, self.worst = None, math.inf, 0  # kept to explain it (no re-simulation)
        self.satisfied = 0
        self.t_sim = self.t_rob = 0.0

    def push(self, out: "_Batch") -> None:
        rho = out.rho
        self.order.push(-rho if self.low_side else rho)
        self.hist.push(rho)
        self.satisfied += int(np.count_nonzero(rho > 0))
        if self.worst_states is None or rho[out.worst] < self.worst_rho:
            self.worst_states, self.worst_rho, self.worst = out.worst_states, rho[out.worst], out.start + out.worst
        self.t_sim, self.t_rob = self.t_sim + out.sim_s, self.t_rob + out.rob_s

    def R_ell(self) -> float:
        return self.order.value() if self.low_side else -self.order.value()


@dataclass
class _Batch:
    """One batch's robustness values, its first worst run's trajectory and timings."""
    start: int
    rho: np.ndarray
    worst: int
    worst_states: torch.Tensor
    sim_s: float
    rob_s: float


class _Runner:
    """Simulates and scores batches: the same code on the driver and on a worker."""

    def __init__(self, task, engine, theta, use_noise: bool, seed: int):
        from .semantics import compile_spec
        self.task, self.engine, self.theta, self.use_noise, self.seed = task, engine, theta, use_noise, seed
        self.cs = compile_spec(task.spec)
        self.fast = None
        if engine.compiled:
            from .fast.spec_engine import fast_critical
            self.fast = fast_critical(self.cs, task.states)

    def batch(self, start: int, s0: torch.Tensor) -> _Batch:
        from .semantics import robustness
        stop = start + len(s0)
        w = None
        if self.use_noise:
            d0, w = _noise(self.task, self.seed, start, stop, torch.float64)
            if d0 is not None:
                s0 = s0 + d0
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
    path), the engine's name and device."""
    checkpoint: dict
    engine: str = "auto"
    device: str = "cpu"
    token: str = field(default_factory=lambda: uuid.uuid4().hex)  # names this Source in a worker's cache

    def build(self):
        from .train.run import controller_from_checkpoint, make_engine, task_from_checkpoint
        task = task_from_checkpoint(self.checkpoint)
        ctrl = controller_from_checkpoint(self.checkpoint, task, torch.float64)
        engine = make_engine(task, ctrl, torch.float64, self.device, self.engine)
        return task, engine, self.checkpoint["theta"].to(torch.float64)


def verify(task, engine, theta: torch.Tensor, samples: int = 100_000, coverage: float = 0.9998,
           miss: float | str = "1e-4", ell: int | None = None, seed: int = 0, noise: bool | None = None,
           batch_size: int = 2000, progress=None, executor=None, source: Source | None = None,
           block_runs: int | None = None, on_retry=None) -> VerifyResult:
    """Verify `theta` on `task` with `samples` i.i.d. initial states, in chunks of `batch_size`.

    With an `executor` (and the `source` its workers rebuild the task from), blocks of whole
    batches run as its jobs and are folded here in sample order: every figure is the local one."""
    from .semantics import compile_spec, critical
    t0 = time.perf_counter()
    dtype = torch.float64
    has_noise = task.process_std() is not None or task.initial_std() is not None
    use_noise = has_noise if noise is None else (noise and has_noise)
    ell = ell if ell is not None else order_level(samples, miss)
    fold = _Fold(samples, ell, seed)
    task.check_batch(min(batch_size, samples), "a verification batch", hint="lower --batch-size")
    draw = task.initial_draws(seed, dtype)
    if executor is None:
        runner = _Runner(task, engine, theta, use_noise, seed)
        for start in range(0, samples, batch_size):
            stop = min(start + batch_size, samples)
            fold.push(runner.batch(start, draw(stop - start)))
            if progress is not None:
                progress(stop, samples)
    else:
        if source is None:
            raise ValueError("a distributed verify needs the Source its workers rebuild the task from")
        _distributed(executor, source, draw, fold, samples, batch_size, block_runs, use_noise, seed,
                     progress, on_retry)
    R_ell = fold.R_ell()
    worst_states = fold.worst_states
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
        worst_initial_state={n: float(v) for n, v in zip(task.states, s0[0].tolist())},
        worst_index=fold.worst, worst_critical=crit, table=table, noise=use_noise,
        runtime_s=time.perf_counter() - t0, robustness=fold.hist.values, simulate_s=fold.t_sim,
        robustness_s=fold.t_rob)


BLOCK_RETRIES = 2  # a block lost with its worker is rerun (exactly: it is seeded) this many times


def _distributed(executor, source, draw, fold, samples, batch_size, block_runs, use_noise, seed,
                 progress, on_retry) -> None:
    """Blocks of whole batches as executor jobs, at most 2 per worker slot in flight (so the driver
    holds O(blocks in flight) values), folded in sample order as their predecessors arrive.

    A block gets the initial-state generator's state at its first sample (the driver advances
    the stream, draw by draw as the local run does, without keeping the draws)."""
    from .backends import WorkerLost
    per_block = max(1, (block_runs or BLOCK_RUNS) // batch_size) * batch_size
    shared = executor.share(source)
    window = 2 * executor.slots
    gen = draw.generator
    blocks = iter(range(0, samples, per_block))
    running: dict = {}   # job -> (block start, its spec, tries)
    ready: dict = {}     # block start -> its batches, waiting for earlier blocks
    nxt = 0              # the next sample to fold
    try:
        while True:
            while len(running) < window:
                start = next(blocks, None)
                if start is None:
                    break
                stop = min(start + per_block, samples)
                spec = (start, stop, batch_size, gen.get_state(), use_noise, seed)
                for a in range(start, stop, batch_size):
                    draw(min(a + batch_size, stop) - a)  # advance the stream past this block
                running[executor.submit(verify_block, shared, spec)] = (start, spec, 0)
            if not running:
                break
            for job in executor.wait(list(running), timeout=None):
                start, spec, tries = running.pop(job)
                try:
                    ready[start] = executor.result(job)
                except WorkerLost as exc:
                    if tries >= BLOCK_RETRIES:
                        raise StlsynthError(f"verify: block of runs {start}..{spec[1] - 1} lost {tries + 1} "
                                            f"times with its worker ({exc})") from None
                    if on_retry is not None:
                        on_retry(f"verify: block of runs {start}..{spec[1] - 1} lost with its worker ({exc}); "
                                 f"rerunning it (try {tries + 2} of {BLOCK_RETRIES + 1})")
                    running[executor.submit(verify_block, shared, spec)] = (start, spec, tries + 1)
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


_BUILT: dict = {}  # per worker process: the task and engine of the last Source, built once


def verify_block(source: Source, spec) -> list[_Batch]:
    """A worker's block: the batches of runs start..stop-1, from the generator state given."""
    from .backends import fault_point, single_threaded
    start, stop, batch_size, gen_state, use_noise, seed = spec
    fault_point("verify", start)
    key = source.token
    if _BUILT.get("key") != (key, use_noise, seed):
        single_threaded()
        task, engine, theta = source.build()
        _BUILT.clear()
        _BUILT.update(key=(key, use_noise, seed), runner=_Runner(task, engine, theta, use_noise, seed))
    runner = _BUILT["runner"]
    draw = runner.task.initial_draws(0, torch.float64)
    draw.generator.set_state(gen_state)
    return [runner.batch(a, draw(min(a + batch_size, stop) - a)) for a in range(start, stop, batch_size)]


def markdown(res: VerifyResult, controller: str) -> str:
    verdict = "holds" if res.guarantee_holds else "does NOT hold"
    lines = [
        f"# Verification of `{controller}`", "",
        f"- samples M = {res.samples} i.i.d. initial states{' with noise' if res.noise else ''}; "
        f"order statistic l = {res.ell}; R_(l) = {res.R_ell:.6g}",
        f"- guarantee {verdict}: Pr[ Pr[satisfy] >= {res.coverage:g} ] >= {res.confidence:.4g}"
        if res.guarantee_holds else f"- guarantee {verdict} (R_(l) >= 0)",
        f"- empirical satisfaction: {100 * res.empirical_satisfaction:.3f} %; min robustness "
        f"{res.min_robustness:.6g} from {res.worst_initial_state}",
        f"- worst run decided by `{res.worst_critical['predicate']}` at step {res.worst_critical['time']}",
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
