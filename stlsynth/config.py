"""Model and task files (TOML) loaded into immutable pydantic configs.

A *model* file describes a plant: states, raw controller actions, derived inputs (saturations),
and either continuous-time `[derivatives]` (integrated with Euler or RK4, optionally sub-stepped)
or a discrete `[update]`.  A *task* file joins a model, a spec and a controller, and holds the
training settings.  Paths inside a task are relative to the task file.  Every name in either
file follows the spec language's identifier rule (spec/names.py) and every number is finite.

Errors are `FILE:LINE: message` (the line of the offending key when it can be found), never a
pydantic dump or a traceback.
"""

from __future__ import annotations

import json
import re
import tomllib
from pathlib import Path
from typing import Annotated, Literal, Union

from pydantic import (AfterValidator, BaseModel, ConfigDict, Field, PrivateAttr, ValidationError, field_validator,
                      model_validator)

from .errors import Span, StlsynthError
from .spec.names import check_name, show

#: a state, action, input or parameter name (the spec language's identifier rule)
Name = Annotated[str, AfterValidator(check_name)]
from .files import read_text


class _Frozen(BaseModel):
    # every number in a model or task file is finite (TOML allows nan and inf)
    model_config = ConfigDict(extra="forbid", frozen=True, allow_inf_nan=False)


# --------------------------------------------------------------------------- model

class Integrator(_Frozen):
    method: Literal["euler", "rk4"] = "euler"
    substeps: int = Field(1, ge=1)


class ModelConfig(_Frozen):
    """A plant `s[k+1] = f(s[k], a[k])`; every equation is a string in the spec expression language."""

    name: str
    dt: float = Field(gt=0)
    states: list[Name] = Field(min_length=1)
    actions: list[Name] = Field(min_length=1)
    inputs: dict[Name, str] = {}
    derivatives: dict[Name, str] | None = None
    update: dict[Name, str] | None = None
    integrator: Integrator = Integrator()
    parameters: dict[Name, float] = {}

    @model_validator(mode="after")
    def _equations(self) -> "ModelConfig":
        if (self.derivatives is None) == (self.update is None):
            raise ValueError("give exactly one of [derivatives] (continuous time) or [update] (discrete)")
        eqs = self.derivatives if self.derivatives is not None else self.update
        section = "derivatives" if self.derivatives is not None else "update"
        for s in self.states:
            if s not in eqs:
                raise ValueError(f"[{section}] has no equation for state `{s}`")
        for k in eqs:
            if k not in self.states:
                raise ValueError(f"[{section}] defines `{k}`, which is not a state")
        names = self.states + self.actions + list(self.inputs) + list(self.parameters)
        dup = next((n for n in names if names.count(n) > 1), None)
        if dup:
            raise ValueError(f"`{dup}` is defined twice (states, actions, inputs and parameters share one namespace)")
        return self


# ---------------------------------------------------------------------------- task

Point = dict[Name, float]
_PER_AGENT = re.compile(r"[A-Za-z_][A-Za-z0-9_]*\[[A-Za-z_][A-Za-z0-9_]*\]")


def _point_key(name: str) -> str:
    """A state, or `NAME[i]`: a per-agent state of a model with `[agents]` (task.py expands it)."""
    return name if _PER_AGENT.fullmatch(name) else check_name(name)


#: values per state; a per-agent key `"x[i]"` takes one number (every agent) or one per agent
AgentPoint = dict[Annotated[str, AfterValidator(_point_key)], Union[float, list[float]]]


def _flat_values(point: dict) -> dict:
    for k, v in point.items():
        if isinstance(v, list) and not _PER_AGENT.fullmatch(k):
            raise ValueError(f"`{k}` takes one number (a list is for a per-agent key `{k}[i]`)")
    return point


class InitialSet(_Frozen):
    """A box over the states (a point where low == high); unnamed states are 0."""

    low: AgentPoint
    high: AgentPoint
    train_samples: Union[Literal["corners+center", "corners", "center"], int, list[Point]] = "corners+center"
    distribution: Literal["uniform"] = "uniform"

    _values = field_validator("low", "high")(_flat_values)

    @model_validator(mode="after")
    def _box(self) -> "InitialSet":
        if set(self.low) != set(self.high):
            raise ValueError("[initial] low and high must name the same states")
        for k in self.low:
            lo, hi = self.low[k], self.high[k]
            n = max(len(v) if isinstance(v, list) else 1 for v in (lo, hi))
            los, his = (v if isinstance(v, list) else [v] * n for v in (lo, hi))
            if len(los) != len(his):
                raise ValueError(f"[initial] low.{k} and high.{k} give {len(los)} and {len(his)} per-agent values")
            for j, (a, b) in enumerate(zip(los, his, strict=True)):
                if a > b:
                    at = f"[{j + 1}]" if n > 1 else ""
                    raise ValueError(f"[initial] low.{k}{at} = {a} exceeds high.{k}{at} = {b}")
        if isinstance(self.train_samples, int) and self.train_samples < 1:
            raise ValueError("[initial] train_samples must be >= 1")
        return self

    @property
    def has_extent(self) -> bool:
        """Whether the box is more than a point (some state has low < high)."""
        for k in self.low:
            lo, hi = self.low[k], self.high[k]
            n = max(len(v) if isinstance(v, list) else 1 for v in (lo, hi))
            los, his = (v if isinstance(v, list) else [v] * n for v in (lo, hi))
            if any(a != b for a, b in zip(los, his, strict=True)):
                return True
        return False


class Noise(_Frozen):
    """Gaussian noise: `process` std per state added after every step, `initial` std per state."""

    process: AgentPoint = {}
    initial: AgentPoint = {}
    enabled: bool = True

    _values = field_validator("process", "initial")(_flat_values)


class ControllerConfig(_Frozen):
    kind: Literal["mlp", "open_loop"] = "mlp"
    hidden: list[int] = [20]
    activation: Literal["tanh", "relu", "softplus"] = "tanh"  # hidden layers
    time_input: Literal["raw", "normalized", "none"] = "normalized"
    init_std: float = Field(0.5, gt=0)  # std of N(0, std^2) initial weights (seeded)
    # the output layer's initial weights are init_std * output_gain (small initial actions keep the
    # first rollout near where the plant starts).  Measured: 0.1 slowed the Dubins tasks (seed 0:
    # dubins_100 7 -> over 40 iterations, dubins_50 5 -> 11), so the default is the plain N(0, std^2)
    output_gain: float = Field(1.0, gt=0)
    # a fixed affine map x = (s - center) / scale on the state inputs, before the first layer
    # (stlsynth/normalize.py states the rule): "auto" derives it per state from the initial set
    # and the spec's thresholds; `input_center` / `input_scale` set states explicitly (either mode)
    normalize: Literal["none", "auto"] = "none"
    input_center: AgentPoint = {}
    input_scale: AgentPoint = {}
    weights: str | None = None  # optional initial weights (export JSON or reference JSON), relative path

    _points = field_validator("input_center", "input_scale")(_flat_values)

    @field_validator("input_scale")
    @classmethod
    def _positive(cls, v: dict) -> dict:
        for k, x in v.items():
            if any(y <= 0 for y in (x if isinstance(x, list) else [x])):
                raise ValueError(f"input_scale.{k} must be > 0")
        return v

    @field_validator("hidden")
    @classmethod
    def _widths(cls, v: list[int]) -> list[int]:
        if any(w < 1 for w in v):
            raise ValueError("hidden layer widths must be >= 1")
        return v


class Waypoints(_Frozen):
    """J^wp = sum_i exp(-||p(s) - w_i||^2 / scale^2) over the listed coordinates.

    Giving points turns them on: `enabled` defaults to whether there are any, so a
    `--set train.waypoints.points=...` is never a silent no-op; an explicit `enabled = false`
    keeps them off (an ablation), `enabled = true` without points is an error."""

    enabled: bool | None = None  # resolved below (None: whether points are given)
    coordinates: list[Name] = []
    points: list[list[float]] = []
    scale: float = Field(1.0, gt=0)

    @model_validator(mode="after")
    def _resolve(self) -> "Waypoints":
        if self.enabled is None:
            object.__setattr__(self, "enabled", bool(self.points))
        elif self.enabled and not self.points:
            raise ValueError("waypoints are enabled but no `points` are given (add points = [[...], ...] "
                             "and coordinates, or delete `enabled`)")
        if self.points and not self.coordinates:
            raise ValueError("waypoint points need `coordinates`: the states each point gives values of "
                             "(e.g. coordinates = [\"x\", \"y\"])")
        for i, p in enumerate(self.points, 1):
            if len(p) != len(self.coordinates):
                raise ValueError(f"waypoint {i} has {len(p)} values but there are {len(self.coordinates)} "
                                 f"coordinates ({', '.join(self.coordinates)})")
        return self


# Algorithm settings ([train]).  The paper's parameters are flat keys; every behaviour beyond
# the paper is a key whose default is the paper's behaviour, grouped in a table where it has
# several settings.  `faithful = true` resets all of them to the paper (see TrainConfig).

DEFAULT_LR = 3e-3   # beyond the paper's 1e-3 (docs/results.md)
PAPER_LR = 1e-3     # MATLAB adamupdate's default, which the reference implementation uses
AUTO_VALIDATE = 100  # validation states of `[train] validate = "auto"` for a box initial set


class Ties(_Frozen):
    """Tie mode: climb the training states nearly tied for the worst at once: the `lowest`
    lowest, and every one within `tolerance` of the worst, at most `limit`."""

    tolerance: float = Field(0.0, ge=0)  # > 0: every state within this of the worst (the spec's units)
    # the lowest this many states whatever their gaps (1: the worst state s0* alone, the paper).
    # Measured (selection seeds 0-7, docs/results.md): lowest = 3 solved 29/40 runs of the zoo's
    # box tasks against 23/40 (nested_sequence 7/8 against 1/8) and quad_landing 7/8 against 6/8,
    # but each iteration costs 2-3x (quad_landing's median wall 232 s against 103 s): not a default
    lowest: int = Field(1, ge=1)
    limit: int = Field(10, ge=2)         # at most this many tied states, lowest first


class Guard(_Frozen):
    """Guarded re-smoothing: refuse a smooth phase that loses more than `tolerance`."""

    enabled: bool = False
    tolerance: float = Field(0.0, ge=0)


class Stall(_Frozen):
    """Stall handling: after `iterations` iterations without progress, act."""

    # 0: off (the paper).  200: never triggered on quad_landing seeds 0-3 (docs/results.md), so it
    # costs the tasks that progress nothing; shorter windows are unmeasured on the long tasks
    iterations: int = Field(200, ge=0)
    action: Literal["escape", "restart"] = "escape"  # one unguarded smooth phase | back to the best iterate
    # after this many stall actions in a row without a new best of the attempt (a rise above its
    # best by more than `min_progress` of |best|, as progress), once it has gone without one at
    # least as long as it took to reach its best, the next stall action starts a
    # fresh attempt: fresh random initial weights, its own stall window and warm start (the best
    # iterate is kept for the final controller); 0: never.  Measured (docs/results.md, "Fresh
    # attempts"): zoo two_doors seeds 8-23, 300 s cap, 16/16 with fresh attempts against 12/16;
    # the saved histories of multi_dubins10, quad_landing, the noise experiment and the
    # portfolio meet the rule nowhere (a slow climber keeps its attempt)
    reinit: int = Field(2, ge=0)
    # progress that resets the window: the robustness rising by more than this fraction of its
    # distance |rho| since the window's last progress (0: any rise above the best by 1e-6, which
    # a creep of 1e-4 per iteration passes for ever: bicycle_parking seed 2 at -2.36)
    min_progress: float = Field(0.01, ge=0)
    # escape: when the current iterate is below the best, the unguarded smooth phase starts from
    # the best iterate (fresh Adam moments) instead: the unguarded smooth phases before a stall
    # can leave the best region far behind (zoo two_doors seed 100: -0.32 best, -6.0 at its stall).
    # Measured (zoo, selection seeds 0-7, 1000-iteration cap): 87/128 runs against 86/128 without
    # (pendulum_swingup +2, corridor +1, cartpole_balance +1, nested_sequence -2, deadline -1): off
    from_best: bool = False


class Soft(_Frozen):
    """The soft smooth objective, used where the critical direction cannot improve: LB4TL with
    sharpness b_soft = min(b, sharpness / spread), spread = the standard deviation of every
    predicate's value over the trajectory (the user's units), so that the smooth max/min weighs
    every step instead of the current extremum alone."""

    enabled: bool = True                  # false: the paper (re-smoothing with b only)
    sharpness: float = Field(2.0, gt=0)   # b_soft * spread
    # anneal the regular smooth phase too: b_j = min(b, sharpness / |rho_j|), soft while the
    # robustness is far from 0 (in the user's units), the task's b as it nears 0
    # Measured (selection seed 0, 600 iterations): pendulum_swingup stays at -1.8131 either way
    anneal: bool = False


class WarmStart(_Frozen):
    """Plan one action sequence per training state, fit the controller to the plans, climb the
    smooth objective in closed loop (train/warmstart.py); Algorithm 1 goes on from the result.
    `when`: "stall" at the first stall (`[train.stall] iterations` without progress; the stall
    window must be on), "start" before the first iteration from random weights (skipped when the
    task gives `[controller] weights`), "never" (the paper).  MLP controllers only."""

    when: Literal["stall", "start", "never"] = "stall"
    plan_steps: int = Field(2000, ge=0)         # Adam steps on the plans (stops early at the margin)
    # Adam steps that lower the plans' effort mean(a^2) while each keeps at least calm_keep of its
    # robustness (0: no such stage): calmer plans are easier to fit with a feedback controller.
    # Zoo selection seeds 0-7: 106/136 runs against 101/136 without (nested_sequence 6/8 against
    # 2/8, corridor 8/8 against 6/8, key_door 7/8 against 8/8); calm_keep 0.5: key_door 5/8
    calm_steps: int = Field(500, ge=0)
    calm_keep: float = Field(0.8, ge=0, le=1)
    # the sampled search, where no gradient plan satisfies: a cross-entropy search per training
    # state over piecewise-linear action sequences (`sample_knots` knots, `sample_rows`
    # rollouts per iteration, the knots' first spread `sample_std` in the actions' units), scored
    # by exact robustness, for at most `sample_steps` iterations and stopped after
    # `sample_patience` without progress; the gradient plan then starts again from its best
    # sequences (0 steps: no such search)
    sample_steps: int = Field(100, ge=0)
    sample_rows: int = Field(1024, ge=2)
    sample_knots: int = Field(20, ge=1)
    sample_std: float = Field(1.0, gt=0)
    sample_patience: int = Field(20, ge=1)
    # the search's cost bound, in plant evaluations (one evaluation of the derivatives or the
    # update: substeps per step, 4 x that for RK4): at most sample_budget // (states x rows x K x
    # evaluations per step) iterations, no search where not one fits.  Above every zoo task's
    # whole search (the cart-pole's 100 iterations: 2.0e8 evaluations, 16-22 s); quad12_hoops'
    # 100 sub-steps per step make its 100 iterations 4.1e9, and 85 of them took 932 s of a warm
    # start (twenty-third session)
    sample_budget: int = Field(256_000_000, ge=0)
    imitate_steps: int = Field(1000, ge=0)      # Adam steps of the least-squares fit (from each start)
    # where the plans satisfy, the fit goes on for `teach_steps` Adam steps on their actions and
    # those of a teacher, a time-varying LQR controller along each plan, along its rollouts
    # under process noise (max(1, `teach_rollouts` // N) per plan, N plans) (`teach_noise` x the plans' spread
    # per state variable and step), so that the controller learns how to return to a plan it
    # has left; the best fit by closed-loop robustness is kept (0 steps: no such stage)
    teach_steps: int = Field(2000, ge=0)
    teach_rollouts: int = Field(16, ge=1)
    teach_noise: float = Field(0.05, ge=0)
    # closed-loop Adam steps on the distance to the plans' states between imitate and climb
    # (0: no such stage; stops early when satisfied)
    track_steps: int = Field(0, ge=0)
    climb_steps: int = Field(500, ge=0)         # closed-loop Adam steps (stops early when satisfied)
    # the climb's horizon curriculum: its objective is the optimistic robustness of the first k
    # steps (the rest unknown), k growing by `grow` steps (auto: K // 20, at least 1) whenever every
    # rollout of the batch satisfies it, up to the whole trace.  An unstable plant is learned step
    # by step: the pole kept up for 5 steps, then 10, ...; from random weights, zoo
    # cartpole_balance's climb satisfied 100 validation states in 23-63 steps (seeds 0-4), without
    # it the whole-trace objective left the pole fallen (-3.5)
    curriculum: bool = True
    grow: Annotated[int, Field(ge=1)] | Literal["auto"] = "auto"
    plan_lr: float = Field(0.05, gt=0)
    # the gradient plan from the sampled search's sequences: a finer step, as they are near
    # (zoo patrol_500, K = 500, selection seeds 0-3: 2 of 4 refined plans satisfied at 0.005,
    # none at 0.05, which moved every action of a long sequence too far at once)
    refine_lr: float = Field(0.005, gt=0)
    lr: float = Field(0.01, gt=0)               # imitate and climb
    plan_init_std: float = Field(0.1, gt=0)     # the plans start as small random actions
    sharpness: float = Field(2.0, gt=0)         # b_0 * spread (then annealed to the task's b)
    margin_fraction: float = Field(0.05, ge=0)  # the objective's cap, as a fraction of the spread
    draws: int = Field(16, ge=0)                # fresh initial-box draws per climb step
    # initial states drawn from the box and planned (and imitated) beside the training states: a
    # fit of plans from the box's corners and centre alone may not generalise over the box
    plan_draws: int = Field(0, ge=0)
    clip: float = Field(10.0, gt=0)             # gradient norm cap of the climb
    # after the warm start, until the next stall, Algorithm 1's smooth phases may not lose
    # robustness (backed off along, else refused; train/algorithm.py AFTER_WARM_START); stall escapes and the soft
    # phase after a vanished critical gradient stay unguarded; an enabled [train.guard] reviews
    # them with its own tolerance instead; no effect with algorithm = "standard"
    guard: bool = True
    # the cost bound of long horizons: plan and climb take at most budget // K steps each (a step
    # back-propagates through K plant steps in torch); 240000 binds from K = 121 (plan) and
    # K = 481 (climb); below 400 plan steps (K > 600) the warm start is skipped
    budget: int = Field(240_000, ge=0)
    # true: when the plans beat the weights the warm start started from, Algorithm 1 goes on from
    # the warm start's own best weights (imitation or climb) even where their closed-loop
    # robustness is below the old weights' (a saturated local optimum, e.g. a pendulum parked at
    # its static balance, scores better than a first imitation of a swing-up); the run's best
    # iterate is kept either way.  false: from the best of all of them
    trust_plan: bool = False
    # the weights the imitation starts from: the current controller's, or fresh random ones drawn
    # like a new controller's (current weights parked in a saturated optimum may not fit a plan:
    # zoo pendulum_swingup's plans satisfied the spec on two seeds, their imitations gave -1.89);
    # "both": fit from each, go on from the fit whose closed loop is more robust (zoo selection
    # seeds 0-7: 101/136 runs against "current"'s 95/136; pendulum_swingup 6/8 against 0/8)
    imitate_from: Literal["current", "fresh", "both"] = "both"
    # true: at a stall of an attempt whose warm start ran, when the attempt's best iterate has
    # risen (by `[train.stall] min_progress`) since its last polish, polish it (train/warmstart.py
    # `polish`: plan from its own closed-loop actions, fit from its weights, scored often);
    # Algorithm 1 goes on from the best of those (never worse), in place of the stall's escape or
    # restart.  Off by default: zoo patrol_500 selection seeds 0-7 (300 s protocol) 6/8 against
    # 4/8, but its report seeds 5/8 against 6/8, two_doors report seeds 103 and 105 0/2
    # against 2/2, and multi_dubins10 seed 100 575 s against 254 s, its polishes up to 95 s each
    # (docs/results.md, "The polish")
    polish: bool = False


class StopRule(_Frozen):
    """When training stops: `samples` = exact robustness > target from every training initial
    state; `success_rate` = every `every` iterations, the fraction of `samples` random (noisy)
    rollouts that satisfy the spec exceeds `rate` (for tasks with [noise]); and in any case at
    `time_limit` seconds."""

    rule: Literal["samples", "success_rate"] = "samples"
    rate: float = Field(0.95, gt=0, le=1)
    every: int = Field(50, ge=1)
    samples: int = Field(100, ge=1)
    # seconds of wall-clock time a run may take (`train --time-limit`): it then stops after the
    # iteration in progress, with its checkpoint and reports, unsatisfied
    time_limit: float | None = Field(None, gt=0)


class TrainConfig(_Frozen):
    """Algorithm settings (read by the trainer); names follow the paper.

    Defaults that depend on other keys are resolved by the validator: `lr`, `time_sampling`
    (on for dropout, off for standard) and, with `faithful = true`, every beyond-the-paper key
    (set back to the paper's value; `ignored_by_faithful` names those the task had set).  `M`
    depends on the horizon and is resolved with the task (`with_steps`).
    """

    model_config = ConfigDict(extra="forbid", frozen=True, allow_inf_nan=False, populate_by_name=True)

    algorithm: Literal["dropout", "standard"] = "dropout"
    M: int | None = Field(None, ge=1)      # number of disjoint subsets for the smooth gradient (default K // 5)
    N: int = Field(5, ge=1)                 # critical-predicate samples
    N1: int = Field(30, ge=1)               # inner steps per candidate
    N2: int = Field(3, ge=1)                # smooth (re-smoothing) steps
    epsilon: float = Field(1e-5, gt=0)      # back-off threshold
    b: float = Field(15.0, gt=0)            # LB4TL sharpness
    max_iterations: int = Field(5000, ge=1)
    target: float = 0.0
    initial_state: Literal["worst", "random"] = "worst"
    critical: bool = True
    time_sampling: bool | None = None
    seed: int = 0
    stop: StopRule = StopRule()
    waypoints: Waypoints = Waypoints()
    faithful: bool = False                  # exactly the paper's Algorithm 1: the keys below are reset
    # stop only when N more initial states drawn from the initial box (a fixed, seeded set, not
    # the training states) satisfy too; until then iterations work from the worst of them.
    # "auto" (resolved with the task): AUTO_VALIDATE for a box with extent, 0 for a point
    validate_n: int | Literal["auto"] = Field("auto", alias="validate")  # the key is `validate` (a pydantic method name)
    # beyond the paper
    lr: float = Field(DEFAULT_LR, gt=0)
    ties: Ties = Ties()
    guard: Guard = Guard()
    stall: Stall = Stall()
    # a critical candidate that leaves the robustness unchanged is not progress (the paper
    # accepts rho_c >= rho_cur, a fixed point where the critical gradient is zero)
    strict_progress: bool = True
    soft: Soft = Soft()
    warm_start: WarmStart = WarmStart()
    # when the back-off along the critical candidate fails, back off along the critical gradient
    # at theta_j itself (an ascent direction there; the candidate's carries old Adam momentum)
    gradient_backoff: bool = False
    # where a guard refused the smooth phase (the iteration would leave theta_j as it is, and the
    # next one try the same again: a fixed point), climb the critical predicates that take over
    # from one another at once instead (`PieceBundle`); false: the iteration is rejected
    bundle: bool = True
    perturbation: float = Field(0.0, ge=0)  # gradients from s0 + U[-p, p]^n each iteration (the reference's multi-agent case)

    _ignored: tuple[str, ...] = PrivateAttr(default=())

    @model_validator(mode="after")
    def _resolve(self) -> "TrainConfig":
        # frozen: the resolved values are written once, here, before anyone sees the model
        if self.time_sampling is None:
            object.__setattr__(self, "time_sampling", self.algorithm == "dropout")
        if self.faithful:
            paper = _paper_values()
            self._ignored = tuple(self._differing(paper))
            for key, value in paper.items():
                object.__setattr__(self, key, value)
        return self

    def _differing(self, paper: dict) -> list[str]:
        out = []
        for key, value in paper.items():
            mine = getattr(self, key)
            if isinstance(value, BaseModel):  # the table's keys the task set (defaults may differ from the paper)
                out += [f"{key}.{k} = {_toml(getattr(mine, k))}" for k in type(mine).model_fields if k in mine.model_fields_set
                        if key in self.model_fields_set and getattr(mine, k) != getattr(value, k)]
            elif key in self.model_fields_set and mine != value:
                out.append(f"{type(self).model_fields[key].alias or key} = {_toml(mine)}")
        return out

    @property
    def ignored_by_faithful(self) -> tuple[str, ...]:
        """The beyond-the-paper settings `faithful` overrode ("ties.tolerance = 0.1", ...)."""
        return self._ignored

    @field_validator("validate_n")
    @classmethod
    def _validate_count(cls, v):
        if isinstance(v, int) and v < 0:
            raise ValueError("must be >= 0 (or \"auto\")")
        return v

    @property
    def uses_waypoints(self) -> bool:
        return bool(self.waypoints.enabled) and len(self.waypoints.points) > 0

    def with_steps(self, K: int) -> "TrainConfig":
        """These settings with `M` resolved for a horizon of K steps."""
        return self if self.M is not None else self.model_copy(update={"M": max(1, K // 5)})

    def summary(self) -> dict:
        """The resolved settings for reports (the waypoint list as whether it is used)."""
        return {**self.model_dump(exclude={"waypoints"}, by_alias=True), "waypoints": self.uses_waypoints}


def _paper_values() -> dict:
    """The beyond-the-paper keys at the paper's values."""
    return {"lr": PAPER_LR, "ties": Ties(), "guard": Guard(), "stall": Stall(iterations=0),
            "strict_progress": False, "soft": Soft(enabled=False), "warm_start": WarmStart(when="never", guard=False, polish=False),
            "validate_n": 0,
            "gradient_backoff": False, "bundle": False, "perturbation": 0.0}


#: the [controller] keys beyond the paper, at the paper's values (`faithful` resets them)
PAPER_CONTROLLER = {"output_gain": 1.0, "normalize": "none", "input_center": {}, "input_scale": {}}


def _toml(v) -> str:
    return json.dumps(v) if not isinstance(v, float) else f"{v:g}"


# Old flat [train] keys: renamed into tables, or removed (only their default behaviour remains).
RENAMED = {"stop": ("stop", "rule"), "success_rate": ("stop", "rate"), "check_every": ("stop", "every"),
           "check_samples": ("stop", "samples"), "tie_tolerance": ("ties", "tolerance"),
           "tie_limit": ("ties", "limit"), "smooth_guard": ("guard", "enabled"),
           "smooth_tolerance": ("guard", "tolerance"), "stall_iterations": ("stall", "iterations"),
           "stall_action": ("stall", "action")}
REMOVED = {"smooth_moments": "shared", "accept_all": False, "tie_conjuncts": False}


class PlotConfig(_Frozen):
    x: Name
    y: Name


class TaskConfig(_Frozen):
    name: str | None = None  # shown in plot titles; default: the task file's folder
    model: str
    spec: str
    params: dict[Name, float] = {}
    steps: int | None = Field(None, ge=1)  # rollout length K; default: the spec's horizon
    initial: InitialSet
    noise: Noise | None = None
    controller: ControllerConfig = ControllerConfig()
    train: TrainConfig = TrainConfig()
    plot: PlotConfig | None = None

    _notices: tuple[str, ...] = PrivateAttr(default=())
    _ignored_controller: tuple[str, ...] = PrivateAttr(default=())

    @model_validator(mode="after")
    def _resolve_validate(self) -> "TaskConfig":
        # `validate = "auto"`: a box with extent is validated on AUTO_VALIDATE fresh draws (measured
        # on the zoo's box tasks, docs/results.md: without, runs that satisfied their training
        # states satisfied as few as 62 % of 1000 fresh states; with 100, every one >= 99.9 %)
        if self.train.validate_n == "auto":
            n = AUTO_VALIDATE if self.initial.has_extent else 0
            object.__setattr__(self, "train", self.train.model_copy(update={"validate_n": n}))
        return self

    @model_validator(mode="after")
    def _faithful_controller(self) -> "TaskConfig":
        # the paper's controller: its initialisation and raw state inputs (the same rule as the
        # [train] keys: those the task set are named in the faithful warning)
        if self.train.faithful:
            ctrl = self.controller
            paper = PAPER_CONTROLLER
            self._ignored_controller = tuple(f"{k} = {_toml(getattr(ctrl, k))}" for k in paper
                                             if k in ctrl.model_fields_set and getattr(ctrl, k) != paper[k])
            object.__setattr__(self, "controller", ctrl.model_copy(update=paper))
        return self

    @property
    def ignored_by_faithful(self) -> tuple[str, ...]:
        """Every beyond-the-paper setting `faithful` overrode, with its table ("train.lr = 0.01")."""
        return (tuple(f"train.{k}" for k in self.train.ignored_by_faithful)
                + tuple(f"controller.{k}" for k in self._ignored_controller))

    @property
    def notices(self) -> tuple[str, ...]:
        """Warning lines about this config (old key spellings, settings `faithful` ignored)."""
        return self._notices


# ------------------------------------------------------------------------- loading

def _read_toml(path: Path, text: str | None = None) -> tuple[str, dict]:
    if text is None:
        text = read_text(path)
    try:
        return text, tomllib.loads(text)
    except RecursionError:  # tomllib recurses per nested array or inline table
        raise StlsynthError("invalid TOML: arrays or inline tables nested too deeply",
                            file=str(path)) from None
    except tomllib.TOMLDecodeError as exc:
        m = re.search(r"\(at line (\d+), column (\d+)\)", str(exc))
        msg = str(exc)[:m.start()].rstrip() + str(exc)[m.end():] if m else str(exc)
        span = Span(int(m.group(1)), int(m.group(2))) if m else None
        raise StlsynthError(f"invalid TOML: {msg}", file=str(path), span=span, source=text) from None


def _table_header(line: str) -> str | None:
    """`[a.b]` or `[[a]]` -> "a.b" / "a" (string methods, not a regex: linear in the line)."""
    if not (line.startswith("[") and line.endswith("]")):
        return None
    inner = line.lstrip("[").rstrip("]").strip()
    return inner if inner and "]" not in inner else None


def key_line(text: str, loc: tuple) -> int | None:
    """Best-effort line of the TOML key at `loc` (e.g. ("derivatives", "x")), for error messages.

    Every regex here must match in linear time: a TOML line can be arbitrarily long.
    """
    keys = [str(k) for k in loc if not isinstance(k, int)]
    table: list[str] = []
    best = None
    for i, raw in enumerate(text.splitlines(), 1):
        line = raw.split("#", 1)[0].strip()
        header = _table_header(line)
        if header is not None:
            table = [p.strip().strip('"') for p in header.split(".")]
            if table == keys[:len(table)] and len(table) == len(keys):
                best = best or i
            continue
        m = re.match(r'^"?([A-Za-z0-9_.\-]+)"?\s*=', line)
        if not m:
            continue
        path = table + [p.strip().strip('"') for p in m.group(1).split(".")]
        if path == keys[:len(path)]:
            if len(path) == len(keys):
                return i
            best = i  # an inline table or array holding the key
    return best


def _data_loc(data: dict, loc: tuple) -> tuple:
    """pydantic's `loc` as a path through `data`: without union-member labels and `[key]`."""
    out, cur = [], data
    for k in loc:
        if k == "[key]":
            continue
        if isinstance(cur, dict):
            out.append(k)
            cur = cur.get(k)
        elif isinstance(cur, list) and isinstance(k, int):
            out.append(k)
            cur = cur[k] if 0 <= k < len(cur) else None
        # else: the label of a union member (e.g. train_samples' list form), not a key
    return tuple(out)


def _quoted_key_line(text: str, key: str) -> int | None:
    """The first line that starts with `key` as a quoted TOML key (a name key_line cannot match)."""
    spellings = (json.dumps(key, ensure_ascii=False), f"'{key}'", key)
    for i, raw in enumerate(text.splitlines(), 1):
        line = raw.lstrip()
        if any(line.startswith(q) and line[len(q):].lstrip().startswith("=") for q in spellings):
            return i
    return None


def _first_error(exc: ValidationError) -> dict:
    """The first failing field's most specific error (for a union: the member that got furthest)."""
    errors = exc.errors()
    top = errors[0]["loc"][:1]
    return max((e for e in errors if e["loc"][:1] == top), key=lambda e: len(e["loc"]))


def _validate(cls, data: dict, path: Path, text: str):
    try:
        return cls.model_validate(data)
    except ValidationError as exc:
        err = _first_error(exc)
        loc = _data_loc(data, tuple(err["loc"]))
        of_key = bool(err["loc"]) and err["loc"][-1] == "[key]"  # the key itself is wrong
        where = show(".".join(str(x) for x in (loc[:-1] if of_key else loc)), limit=80)
        msg = err["msg"].removeprefix("Value error, ")
        if err["type"] == "extra_forbidden":
            msg = f"unknown key `{where}`"
        elif err["type"] == "missing":
            msg = f"missing key `{where}`"
        elif err["type"] == "finite_number":
            msg = f"`{where}`: must be a finite number, got {err['input']}"
        elif of_key:
            msg = f"in `{where}`: {msg}" if where else msg
        elif where:
            msg = f"`{where}`: {msg}"
        line = key_line(text, loc) if loc else None
        if line is None and of_key and loc:
            line = _quoted_key_line(text, str(loc[-1])) or (key_line(text, loc[:-1]) if len(loc) > 1 else None)
        raise StlsynthError(msg, file=str(path), span=Span(line, 0) if line else None) from None


def load_model(path: str | Path) -> ModelConfig:
    """A model file as its flat ModelConfig (an `[agents]` block expanded: stlsynth/agents.py)."""
    from .agents import model_from_data
    path = Path(path)
    text, data = _read_toml(path)
    return model_from_data(data, path, text)[0]


def load_task_config(path: str | Path, text: str | None = None,
                     overrides: dict | None = None) -> tuple[TaskConfig, str]:
    """The task config and the task file's text (read from `path` unless `text` is given), with
    `overrides` (nested keys, e.g. from `--set`) applied on top of the file's keys."""
    path = Path(path)
    text, data = _read_toml(path, text)
    data, notes = migrate(data, path, text)
    cfg = _validate(TaskConfig, data, path, text)  # the file alone: its errors point into it
    if overrides:
        overrides, more = migrate(overrides, path, text)
        notes += [n for n in more if n not in notes]
        cfg = _validate(TaskConfig, _deep_merge(data, overrides), path, text)
    lines = []
    disabled = _disabled_waypoints(cfg, overrides or {}, path, text)
    if disabled is not None:
        lines.append(disabled)
    if notes:
        lines.append(f"{path}: warning: old [train] keys: {', '.join(notes)} (they still load; "
                     f"write the new names)")
    if cfg.ignored_by_faithful:
        lines.append(f"{path}: warning: faithful runs the paper's Algorithm 1 and ignores "
                     + ", ".join(cfg.ignored_by_faithful))
    cfg._notices = tuple(lines)
    return cfg, text


def _disabled_waypoints(cfg: TaskConfig, overrides: dict, path: Path, text: str) -> str | None:
    """Waypoint points that `enabled = false` in the task file keeps off: a warning line, or an
    error where the points come from the overrides (--set) alone -- then they were meant to be used."""
    wp = cfg.train.waypoints
    if wp.enabled or not wp.points:
        return None
    given = overrides.get("train", {}).get("waypoints", {})
    if "enabled" in given:
        return None  # disabled right here (an ablation): nothing to warn about
    if "points" in given:
        line = key_line(text, ("train", "waypoints", "enabled"))
        raise StlsynthError("the waypoint points given with --set are not used: the task file sets "
                            "`train.waypoints.enabled = false` (add --set train.waypoints.enabled=true)",
                            file=str(path), span=Span(line, 0) if line else None)
    return (f"{path}: warning: train.waypoints.enabled = false, so its {len(wp.points)} waypoint(s) are "
            f"not used (delete `enabled` to use them)")


def migrate(data: dict, path: Path, text: str) -> tuple[dict, list[str]]:
    """`data` with old flat [train] keys in their new places, and a note per old key.

    A renamed key moves into its table; a removed option at its default value is dropped, and
    set to anything else it is an error (the option no longer exists)."""
    train = data.get("train")
    if not isinstance(train, dict):
        return data, []
    train, notes = dict(train), []

    def error(msg: str, key: str) -> StlsynthError:
        line = key_line(text, ("train", key))
        return StlsynthError(msg, file=str(path), span=Span(line, 0) if line else None)
    for old, default in REMOVED.items():
        if old in train:
            value = train.pop(old)
            if type(value) is not type(default) or value != default:
                raise error(f"`train.{old}` was removed (only its default, {old} = {_toml(default)}, "
                            f"remains; docs/results.md has the measurements): delete the key", old)
            notes.append(f"{old} (removed: delete it)")
    for old, (table, key) in RENAMED.items():
        if old not in train or (old == table and not isinstance(train[old], str)):
            continue  # absent, or already the new table
        value = train.pop(old)
        group = train.get(table, {})
        if not isinstance(group, dict):
            raise error(f"`train.{table}` must be a table", table)
        if key in group:
            raise error(f"`train.{old}` is the old name of `train.{table}.{key}`, which is set too: "
                        f"keep one", old)
        train[table] = {**group, key: value}
        notes.append(f"{old} -> {table}.{key}")
    return {**data, "train": train}, notes


def _deep_merge(a: dict, b: dict) -> dict:
    out = dict(a)
    for k, v in b.items():
        out[k] = _deep_merge(out[k], v) if isinstance(v, dict) and isinstance(out.get(k), dict) else v
    return out
