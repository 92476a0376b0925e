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
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, field
from fractions import Fraction

import numpy as np
import torch
from scipy.special import betainc

from .draws import NOISE_BLOCK, Runs, has_noise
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


def verify(task, engine, theta: torch.Tensor, samples: int = 100_000, coverage: float = 0.9998,
           miss: float | str = "1e-4", ell: int | None = None, seed: int = 0, noise: bool | None = None,
           batch_size: int = 2000, progress=None) -> VerifyResult:
    """Verify `theta` on `task` with `samples` i.i.d. initial states, in chunks of `batch_size`."""
    from .semantics import compile_spec, critical, robustness
    t0 = time.perf_counter()
    dtype = torch.float64
    noisy = has_noise(task)
    use_noise = noisy if noise is None else (noise and noisy)
    ell = ell if ell is not None else order_level(samples, miss)
    # R_(l) is the l-th smallest R = -rho: keep the l smallest R, or the M + 1 - l smallest rho
    low_side = ell <= samples + 1 - ell
    order = _Smallest(ell if low_side else samples + 1 - ell)
    MAX_ELEMENTS.check(order.k, f"the number of values kept for R_(l), min(l, M + 1 - l) with l = {ell}, M = {samples},",
                       hint="choose --level nearer 1 or M")
    task.check_batch(min(batch_size, samples), "a verification batch", hint="lower --batch-size")
    cs = compile_spec(task.spec)
    fast = None
    if engine.compiled:
        from .fast.spec_engine import fast_critical
        fast = fast_critical(cs, task.states)
    runs = Runs(task, seed, use_noise, dtype)
    hist = _Reservoir(HIST_SAMPLE, seed)
    worst_states, worst_rho, worst = None, math.inf, 0  # the worst run, kept to explain it (no re-simulation)
    satisfied = 0
    t_sim = t_rob = 0.0
    for start in range(0, samples, batch_size):
        stop = min(start + batch_size, samples)
        s0, w = runs.take(stop - start)
        t1 = time.perf_counter()
        states, _ = engine.simulate(theta, s0, w)
        t2 = time.perf_counter()
        if fast is not None:
            r = torch.from_numpy(fast(states.numpy())[0])
        else:
            r = robustness(cs, states, task.states)
        rho = torch.nan_to_num(r, nan=-math.inf, posinf=math.inf, neginf=-math.inf).cpu().numpy()
        t_sim, t_rob = t_sim + t2 - t1, t_rob + time.perf_counter() - t2
        order.push(-rho if low_side else rho)
        hist.push(rho)
        satisfied += int(np.count_nonzero(rho > 0))
        i = int(np.argmin(rho))
        if worst_states is None or rho[i] < worst_rho:
            worst_states, worst_rho, worst = states[i:i + 1].clone(), rho[i], start + i
        if progress is not None:
            progress(stop, samples)
    R_ell = order.value() if low_side else -order.value()
    s0 = worst_states[:, 0]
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
        empirical_satisfaction=satisfied / samples, min_robustness=float(worst_rho),
        worst_initial_state={n: float(v) for n, v in zip(task.states, s0[0].tolist(), strict=True)},
        worst_index=worst, worst_critical=crit, table=table, noise=use_noise,
        runtime_s=time.perf_counter() - t0, robustness=hist.values, simulate_s=t_sim, robustness_s=t_rob,
        worst_trajectory=worst_states[0].cpu().numpy())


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
    from .errors import StlsynthError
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
