"""The trainer's decisions (Algorithm 1's choose / back-off / re-smoothing, and the extensions)
with a fake engine: robustness, waypoint reward and gradients are scripted functions of theta,
so each test sets up exactly the situation a decision is about.

The fake's trajectory carries theta itself (states[b, t] = [s0[b], theta]); its objectives read
theta back from it.  Gradients are tagged by their cotangent's sum: 1 critical, 2 waypoint,
3 LB4TL (the M subsets' masks partition the steps, so their sum is still 3), 4 the best critical
predicate among the reachable states (the fake's state column 0, s0, is the one no parameter
reaches; the theta columns are reachable).
"""

from __future__ import annotations

import math
from types import SimpleNamespace

import numpy as np
import pytest
import torch

from stlsynth.config import TrainConfig
from stlsynth.train.adam import Moments
from stlsynth.train.algorithm import State, Trainer
from stlsynth.train.engine import Engine, TorchEngine
from stlsynth.train.objectives import Critical

K, F64 = 4, torch.float64
CRITICAL, WAYPOINT, SMOOTH, REACHABLE = 1.0, 2.0, 3.0, 4.0


class FakeEngine:
    name, compiled, steps, device = "FakeEngine", False, K, torch.device("cpu")

    def __init__(self, gradients: dict[float, list[float]]):
        self.gradients = gradients  # tag -> the gradient that objective always has
        self.vjp_calls = 0

    @property
    def n_params(self) -> int:
        return 2

    def get_theta(self):
        return torch.zeros(2, dtype=F64)

    def describe(self) -> str:
        return "fake engine"

    def simulate(self, theta, s0, noise=None):
        s0 = s0.reshape(-1, 1)
        B = s0.shape[0]
        states = torch.cat([s0[:, None, :].expand(B, K + 1, 1), theta.reshape(1, 1, 2).expand(B, K + 1, 2)], dim=2)
        return states.clone(), torch.zeros(B, K, 1, dtype=F64)

    def simulate_many(self, thetas, s0, noise=None):
        return [self.simulate(th, s0, noise) for th in thetas]

    def vjp(self, theta, s0, actions, live, cotangent, noise=None):
        self.vjp_calls += 1
        return torch.tensor(self.gradients[round(float(cotangent.sum()))], dtype=F64)

    def vjp_many(self, requests):
        return [self.vjp(*r) for r in requests]


class FakeObjectives:
    """rho(s0, theta) and J(theta) given as functions; cotangents carry the tags."""

    def __init__(self, rho, J=None, reach=None):
        self.rho, self.J, self.reach = rho, J, reach
        self.has_waypoints = J is not None

    @staticmethod
    def _theta(states):
        return states[:, -1, 1:]  # [B, 2]

    def exact(self, states):
        return torch.tensor([self.rho(float(states[b, 0, 0]), self._theta(states)[b]) for b in range(len(states))],
                            dtype=F64)

    def critical(self, states):
        return Critical(float(self.exact(states)[0]), 0, K)

    def reachable_critical(self, states, reachable):
        assert not reachable[:, 0].any() and reachable[:, 1:].all()
        value = self.reach(self._theta(states)[0]) if self.reach else float(self.exact(states)[0]) - 1
        return Critical(value, 1, K)

    def spread(self, states):
        return 10.0

    def _tagged(self, states, tag, column=0):
        G = torch.zeros(states.shape[-2:], dtype=F64)
        G[K, column] = tag
        return G

    def critical_cotangent(self, states, crit):  # the exact critical predicate reads s0, the reachable one theta
        return self._tagged(states, CRITICAL) if crit.pred == 0 else self._tagged(states, REACHABLE, 1)

    def waypoint_cotangent(self, states, times):
        return self._tagged(states, WAYPOINT)

    def lb4tl_gradient(self, states, b=None):
        self.b_used = b
        return 0.0, self._tagged(states, SMOOTH)

    def waypoint_value(self, states):
        return torch.tensor([self.J(th) for th in self._theta(states)], dtype=F64)


def trainer(rho, J=None, gradients=None, S0=(0.0,), reach=None, **train) -> Trainer:
    gradients = gradients or {1: [1.0, 0.0], 2: [0.0, 1.0], 3: [1.0, 1.0]}
    cfg = TrainConfig(N1=5, N2=2, M=2, N=3, epsilon=1e-6, **train)
    S0 = torch.tensor([[s] for s in S0], dtype=F64)
    return Trainer(SimpleNamespace(steps=K), FakeEngine(gradients), FakeObjectives(rho, J, reach), cfg, S0)


def fresh(theta=(0.0, 0.0)) -> State:
    theta = torch.tensor(theta, dtype=F64)
    return State(theta=theta, moments=Moments.zeros_like(theta), rng=np.random.default_rng(0))


def test_the_fake_and_the_real_engines_implement_the_protocol():
    assert isinstance(FakeEngine({}), Engine)
    assert all(hasattr(TorchEngine, m) for m in ("simulate", "simulate_many", "vjp", "vjp_many", "describe"))


# ----------------------------------------------------------------------- choose (step 3)

def test_waypoint_candidate_wins_when_it_improves_more():
    t = trainer(lambda s0, th: float(th[0] + 10 * th[1]) - 1, J=lambda th: 0.0)
    r = t.step(st := fresh())
    assert r.method == "waypoint" and r.rho_waypoint > r.rho_critical > r.robustness
    assert st.theta[0] == 0 and st.theta[1] > 0 and st.updates == {"waypoint": 1, "critical": 0, "smooth": 0}


@pytest.mark.parametrize("keeps_reward", [True, False])
def test_better_critical_candidate_wins_only_if_it_keeps_the_waypoint_reward(keeps_reward):
    J = (lambda th: float(th[0])) if keeps_reward else (lambda th: -float(th[0]))
    t = trainer(lambda s0, th: float(10 * th[0] + th[1]) - 1, J=J)
    r = t.step(st := fresh())
    assert r.rho_critical > r.rho_waypoint > r.robustness
    assert r.method == ("critical" if keeps_reward else "waypoint")
    assert (st.theta[0] > 0) == keeps_reward


def test_critical_candidate_when_the_waypoint_one_loses():
    t = trainer(lambda s0, th: float(th[0] - th[1]) - 1, J=lambda th: 0.0)
    r = t.step(st := fresh())
    assert r.method == "critical" and r.rho_waypoint < r.robustness <= r.rho_critical
    assert st.theta[0] > 0 and st.theta[1] == 0


# ----------------------------------------------------------------------- back-off (step 4)

def rho_peak(s0, th):  # improves only for a small step along theta[0]: 0 < theta0 < 1e-3
    return float(th[0] - 1e3 * th[0] ** 2) - 1


def test_back_off_halves_until_the_step_improves_and_blends_the_moments():
    t = trainer(rho_peak)
    st = fresh()
    r = t.step(st)
    assert r.method == "critical" and r.rho_critical < r.robustness
    scale = r.backoff_scale
    assert scale >= 4 and math.log2(scale).is_integer()
    delta = st.theta * scale  # the accepted point is theta_j + delta / scale, theta_j = 0
    assert rho_peak(0, delta / scale) > -1
    assert all(rho_peak(0, delta / s) <= -1 for s in (2 ** k for k in range(1, int(math.log2(scale)))))
    # the moments moved 1/scale of the way to the candidate's (theta_j's were zero)
    t2 = trainer(rho_peak)
    cand = t2._candidates(t2._iteration(fresh(), 1, None, 0, False)[0])
    torch.testing.assert_close(st.moments.m, cand.critical[1].m / scale, rtol=1e-12, atol=0)
    torch.testing.assert_close(delta, cand.critical[0], rtol=1e-12, atol=0)


def test_failed_back_off_enters_the_smooth_phase_which_the_paper_accepts():
    t = trainer(lambda s0, th: -float(th[0] ** 2 + th[1] ** 2) - 1, gradients={1: [1.0, 0.0], 3: [-1.0, 2.0]})
    st = fresh()
    r = t.step(st)
    assert r.method == "smooth" and r.backoff_scale is None and r.rho_smooth is None
    assert st.theta[0] < 0 < st.theta[1]  # N2 Adam steps along the LB4TL gradient, not checked
    assert st.updates["smooth"] == 1


def test_gradient_backoff_uses_the_gradient_when_the_candidate_direction_fails():
    # the candidate (theta_c - theta_j) is along theta[0]; only theta[1] improves
    t = trainer(lambda s0, th: float(th[1] - 1e3 * th[1] ** 2 - th[0]) - 1,
                gradients={1: [0.0, 1.0], 3: [0.0, 0.0]}, gradient_backoff=True)
    st = fresh()
    st.moments = Moments(torch.tensor([1.0, -1.0], dtype=F64), torch.tensor([1.0, 1.0], dtype=F64))  # old momentum
    r = t.step(st)
    assert r.method == "critical" and r.backoff_scale is None and r.gradient_backoff_scale >= 2
    assert st.theta[0] == 0 and st.theta[1] > 0


@pytest.mark.parametrize("bundle", [True, False])
def test_a_refused_smooth_phase_climbs_the_critical_pieces_instead_of_standing_still(bundle):
    """Regression: after their warm starts the guard refused smooth phase after smooth phase,
    the candidate's back-off failed too, and theta stood still for up to 200 iterations, to the
    next stall (zoo patrol_500, every report seed; two_doors; multi_dubins10).  By default such
    an iteration takes the bundle step (here one piece: a step along the critical gradient at
    theta_j); `bundle = false` keeps it rejected."""
    # the candidate carries old momentum along theta[0] and loses, so does the smooth phase
    # (along theta[0]); only a short step along the critical gradient (theta[1]) improves
    settings = {} if bundle else {"bundle": False}
    t = trainer(lambda s0, th: float(th[1] - 1e3 * th[1] ** 2 - th[0]) - 1,
                gradients={1: [0.0, 1.0], 3: [1.0, 0.0]}, guard={"enabled": True}, **settings)
    st = fresh()
    st.moments = Moments(torch.tensor([1.0, -1.0], dtype=F64), torch.tensor([1.0, 1.0], dtype=F64))  # old momentum
    r = t.step(st)
    assert r.rho_smooth is not None and r.rho_smooth < r.robustness  # the guard refused the smooth phase
    if bundle:
        assert r.method == "critical" and r.backoff_scale is None and r.bundle == 1
        assert st.theta[0] == 0 and st.theta[1] > 0 and st.rejected_smooth == 0 and st.updates["critical"] == 1
    else:
        assert r.method == "rejected" and r.bundle is None and torch.equal(st.theta, torch.zeros(2, dtype=F64))


def test_the_bundle_step_raises_two_tied_pieces_where_each_gradient_alone_loses():
    """rho = min(p1, p2) with p1 = th1 + 3 th0, p2 = th1 - 3 th0, tied at 0: g1 = (3, 1) lowers p2
    and g2 = (-3, 1) lowers p1, so no step along either gains; the min-norm point of their hull,
    (0, 1), raises both (PieceBundle)."""
    from stlsynth.train.extensions import PieceBundle
    pieces = {1: lambda th: float(th[1] + 3 * th[0]), 2: lambda th: float(th[1] - 3 * th[0])}
    grads = {1: [3.0, 1.0], 2: [-3.0, 1.0]}

    def gradient_at(th):
        k = 1 if pieces[1](th) <= pieces[2](th) else 2
        return (k, 0), torch.tensor(grads[k], dtype=F64)
    judge = lambda th: (min(pieces[1](th), pieces[2](th)), None)  # noqa: E731
    theta = torch.zeros(2, dtype=F64)
    it = SimpleNamespace(theta=theta, moments=Moments.zeros_like(theta), judge=judge, rho=0.0)
    for one in ([3.0, 1.0], [-3.0, 1.0]):  # each gradient alone: no step gains
        assert Trainer._backoff_along(it, torch.tensor(one, dtype=F64), 20) is None
    up = PieceBundle().try_(it, 0.1, 10, gradient_at, Trainer._backoff_along)
    assert up is not None and up.method == "critical" and up.bundle == 2
    assert judge(up.theta)[0] > 0 and abs(float(up.theta[0])) < 1e-12
    assert PieceBundle(rounds=1).try_(it, 0.1, 10, gradient_at, Trainer._backoff_along) is None


# ----------------------------------------------------------------------- the guard

def test_guard_refuses_a_smooth_phase_that_loses():
    t = trainer(lambda s0, th: -float(th[0] ** 2 + th[1] ** 2) - 1, guard={"enabled": True})
    st = fresh()
    r = t.step(st)
    assert r.method == "rejected" and r.rho_smooth < r.robustness and r.smooth_backoff_scale is None
    assert torch.equal(st.theta, torch.zeros(2, dtype=F64)) and st.rejected_smooth == 1


# ----------------------------------------------------------------------- faithful

EXTENSIONS = dict(lr=0.05, ties={"tolerance": 10.0, "limit": 2}, guard={"enabled": True, "tolerance": 0.5},
                  stall={"iterations": 1, "action": "restart"}, gradient_backoff=True, perturbation=0.1)


def history(t: Trainer, n: int = 6):
    st = fresh()
    return [t.step(st).to_json() | {"elapsed_s": 0} for _ in range(n)], st.theta


def test_faithful_ignores_every_extension():
    def rho(s0, th):
        return s0 - float(th[0] ** 2 + th[1] ** 2) - 1
    paper = trainer(rho, J=lambda th: 0.0, S0=(0.0, 0.01), faithful=True)
    ext = trainer(rho, J=lambda th: 0.0, S0=(0.0, 0.01), faithful=True, **EXTENSIONS)
    assert ext.cfg.lr == 1e-3 and {k.split(" ")[0].split(".")[0] for k in ext.cfg.ignored_by_faithful} == set(EXTENSIONS)
    assert (ext.ties, ext.guard, ext.stall, ext.perturbation, ext.gradient_backoff, ext.soft) == (None,) * 6
    assert not ext.cfg.strict_progress
    h_paper, th_paper = history(paper)
    h_ext, th_ext = history(ext)
    assert h_ext == h_paper and torch.equal(th_ext, th_paper)
    h_on, _ = history(trainer(rho, J=lambda th: 0.0, S0=(0.0, 0.01), **EXTENSIONS))
    assert h_on != h_paper  # the extensions do change this run


# ----------------------------------------------------------------------- stall handling

@pytest.mark.parametrize("action", ["escape", "restart"])
def test_stall_acts_after_the_given_iterations_without_progress(action):
    # every step loses, and the guard refuses every smooth phase: no progress
    t = trainer(lambda s0, th: -float(th[0] ** 2 + th[1] ** 2) - 1, guard={"enabled": True},
                stall={"iterations": 2, "action": action})
    st = fresh()
    records = [t.step(st) for _ in range(4)]
    flags = [getattr(r, action) for r in records]
    assert flags == [None, None, True, None]  # since_best: 0, 1, 2 -> act, then counting again
    assert st.restarts == 1
    if action == "escape":  # the soft smooth phase instead of the candidates, unchecked by the guard
        assert records[2].method == "smooth" and records[2].rho_smooth is None
        assert records[2].rho_critical is None and records[2].soft_b == pytest.approx(0.2)  # sharpness 2 / spread 10
    else:
        assert records[2].method == "rejected"  # guarded as usual, from the best iterate


def test_a_stall_escape_starts_from_the_best_iterate_when_the_current_one_is_worse():
    def rho(s0, th):
        return -1.0 - float(th[0] ** 2 + th[1] ** 2)  # theta = 0, the first iterate, is the best
    runs = {}
    for from_best in (True, False):  # every unguarded smooth phase moves theta away from 0 (off by default)
        t = trainer(rho, stall={"iterations": 2, "from_best": from_best})
        st = fresh()
        runs[from_best] = [t.step(st) for _ in range(4)], st
    (on, st_on), (off, st_off) = runs[True], runs[False]
    assert [r.robustness for r in on[:3]] == [r.robustness for r in off[:3]]  # the same until the stall
    assert on[2].robustness < on[0].robustness  # iteration 3 stalls behind the best
    assert on[2].escape and on[2].from_best and off[2].escape and off[2].from_best is None
    assert on[2].soft_b is not None and off[2].soft_b is not None  # both the soft smooth phase
    assert on[3].robustness > on[2].robustness > off[3].robustness  # one phase from 0 vs one more from the drift
    assert st_on.best_robustness == -1.0 and st_on.restarts == st_off.restarts == 1
    # at the best iterate already there is nothing to go back to: the plain escape
    t = trainer(lambda s0, th: -1.0, stall={"iterations": 2, "from_best": True})
    st = fresh()
    assert [t.step(st).from_best for _ in range(4)] == [None] * 4
    assert TrainConfig().stall.from_best is False  # measured no gain on the zoo (config.py)


def test_a_satisfying_warm_start_ends_the_run_with_its_weights():
    """Regression: the warm start's weights satisfied the spec, then the same iteration's update
    replaced them, unrecorded (zoo narrow_passage seed 106: 0.11, then -0.59, never again > 0)."""
    def rho(s0, th):
        return 1.0 if float(th[0]) == 5.0 else -1.0  # only the warm start's weights satisfy
    t = trainer(rho, stall={"iterations": 2})

    def warm(state):
        state.theta = torch.tensor([5.0, 0.0], dtype=F64)
        state.warm_start = {"robustness": 1.0}
        return 1.0
    t.warm_starter = warm
    st = fresh()
    records = [t.step(st) for _ in range(3)]
    last = records[-1]
    assert last.warm_start == 1.0 and last.method == "done" and st.done
    assert st.theta[0] == 5.0 and st.robustness == 1.0
    # weights that beat the best but do not satisfy are kept as the best iterate, and training goes on
    t = trainer(lambda s0, th: -0.5 if float(th[0]) == 5.0 else -1.0, stall={"iterations": 2})
    t.warm_starter = lambda state: (setattr(state, "theta", torch.tensor([5.0, 0.0], dtype=F64)), -0.5)[1]
    st = fresh()
    records = [t.step(st) for _ in range(3)]
    assert records[-1].method != "done" and not st.done and st.best_robustness == -0.5
    assert st.best_theta[0] == 5.0 and st.theta[0] != 5.0  # the update moved on; the best is kept


@pytest.mark.parametrize("guard", [True, False])
def test_after_a_warm_start_a_smooth_phase_may_not_lose(guard):
    """Regression: the paper's smooth phase, accepted as is, threw away the warm start's weights
    (zoo two_doors, selection seeds 1, 3, 4, 6: -0.12 to -0.27 handed over, -3.4 to -5.8 one
    smooth phase later).  Before the warm start the smooth phase is the paper's."""
    t = trainer(lambda s0, th: -float(th[0] ** 2 + th[1] ** 2) - 1, stall={"iterations": 2},
                warm_start={"guard": guard})

    def warm(state):
        state.theta = torch.zeros(2, dtype=F64)  # the optimum: every step from it loses
        state.warm_start = {"robustness": -1.0}
        return -1.0
    t.warm_starter = warm
    st = fresh()
    records = [t.step(st) for _ in range(4)]  # the warm start at the stall of iteration 3
    assert [r.warm_start is not None for r in records] == [False, False, True, False]
    assert all(r.method == "smooth" for r in records[:2])  # unguarded before it
    after = records[2:]
    if guard:
        assert all(r.method == "rejected" and r.rho_smooth < -1.0 for r in after)
        assert torch.equal(st.theta, torch.zeros(2, dtype=F64))
    else:
        assert all(r.method == "smooth" for r in after) and not torch.equal(st.theta, torch.zeros(2, dtype=F64))


def test_the_guard_after_a_warm_start_holds_until_the_next_stall():
    """Regression: guarded to the end of the run, multi_dubins10 seed 0 refused smooth phase
    after smooth phase and ended its 5000 iterations unsatisfied (-0.073)."""
    t = trainer(lambda s0, th: -float(th[0] ** 2 + th[1] ** 2) - 1, stall={"iterations": 2})

    def warm(state):
        state.theta = torch.zeros(2, dtype=F64)
        state.warm_start = {"robustness": -1.0}
        return -1.0
    t.warm_starter = warm
    st = fresh()
    records = [t.step(st) for _ in range(8)]  # the warm start at iteration 3, the next stall after
    stalls = [i for i, r in enumerate(records) if r.escape]
    assert records[2].warm_start is not None and stalls and stalls[0] > 2
    assert all(r.method == "rejected" for r in records[2:stalls[0]])
    assert all(r.method == "smooth" for r in records[stalls[0]:])  # the escape, then the paper's
    resumed = type(st).from_dict(st.to_dict(), "cpu", F64)
    assert resumed.warm_start_restarts == st.warm_start_restarts >= 1


def test_a_stall_after_the_warm_start_polishes_the_best_iterate_once_per_significant_best():
    """The polish (warm_start.polish) replaces the stall's escape once the attempt had its warm
    start, from the best iterate; it runs again only when the best rose by min_progress since,
    its weights satisfying end the run as a warm start's, and a resumed run decides the same."""
    gains = {"next": -0.5}

    def rho(s0, th):  # the polish's weights are marked by theta[0] = 7: their robustness is theta[1] - 1
        return float(th[1]) - 1.0 if float(th[0]) == 7.0 else -1.0
    t = trainer(rho, stall={"iterations": 2, "reinit": 0})
    t.warm_starter = lambda state: (setattr(state, "warm_start", {"robustness": -1.0}), -1.0)[1]
    polished = []

    def polisher(state):
        polished.append((state.iteration, state.best_robustness))
        state.theta = torch.tensor([7.0, 1.0 + gains["next"]], dtype=F64)
        return gains["next"]
    t.polisher = polisher
    st = fresh()
    records = [t.step(st) for _ in range(9)]
    marks = [(r.iteration, "warm" if r.warm_start is not None else "polish" if r.polish is not None else "escape")
             for r in records if r.warm_start is not None or r.polish is not None or r.escape]
    # 3: warm start; 5: polish (best -1.0); 8: the best is -0.5 since the polish: polish again
    assert marks == [(3, "warm"), (5, "polish"), (8, "polish")] and polished == [(5, -1.0), (8, -0.5)]
    assert st.polishes == 2 and records[4].polish == -0.5
    records = [t.step(st) for _ in range(3)]  # the second polish handed -0.5 again: no new best
    assert [bool(r.escape) for r in records] == [True, False, True] and st.polishes == 2  # 10, 12
    resumed = type(st).from_dict(st.to_dict(), "cpu", F64)
    assert (resumed.polished_best, resumed.polishes) == (st.polished_best, 2)
    gains["next"] = 0.5  # a polish whose weights satisfy: the run ends with them
    t2 = trainer(rho, stall={"iterations": 2, "reinit": 0})
    t2.warm_starter, t2.polisher = t.warm_starter, polisher
    st = fresh()
    last = [t2.step(st) for _ in range(5)][-1]  # 3: warm start, 5: the polish
    assert last.polish == 0.5 and last.method == "done" and st.done and st.robustness == 0.5


def test_a_fresh_attempt_polishes_its_own_best_iterate_not_the_runs():
    """The polish is per attempt, like the warm start: after a fresh draw, the attempt's first
    stall after its own warm start polishes the attempt's peak, though the run's best (an
    earlier attempt's, polished there) is higher."""
    def rho(s0, th):
        return -2.0 if float(th[0]) == 5.0 else -1.0  # the fresh draw is worse than the first weights
    cfg = TrainConfig(N1=5, N2=2, M=2, N=3, epsilon=1e-6, stall={"iterations": 2, "reinit": 2})
    t = Trainer(SimpleNamespace(steps=K), FakeEngine({1: [0.0, 0.0], 3: [0.0, 0.0], 4: [0.0, 0.0]}),
                FakeObjectives(rho), cfg, torch.zeros(1, 1, dtype=F64),
                initializer=lambda k: torch.tensor([5.0, 0.0], dtype=F64))
    t.warm_starter = lambda state: (setattr(state, "warm_start", {"robustness": -1.0}), -1.0)[1]
    seen = []
    t.polisher = lambda state: (seen.append((state.iteration, state.attempt_peak, state.best_robustness,
                                             float(state.attempt_peak_theta[0]))), state.attempt_peak)[1]
    st = fresh()
    records = [t.step(st) for _ in range(12)]
    marks = [(r.iteration, "warm" if r.warm_start is not None else "polish" if r.polish is not None else
              "reinit" if r.reinit else "escape") for r in records if r.warm_start is not None or r.polish is not None
             or r.reinit or r.escape]
    assert marks == [(3, "warm"), (5, "polish"), (7, "reinit"), (10, "warm"), (12, "polish")], marks
    assert seen == [(5, -1.0, -1.0, 0.0), (12, -2.0, -1.0, 5.0)]


# ----------------------------------------------------------------------- no silent fixed points

def test_an_unchanged_robustness_is_progress_for_the_paper_only():
    flat = trainer(lambda s0, th: -6.0)  # the critical candidate moves theta but not rho
    r = flat.step(fresh())
    assert r.method == "smooth" and r.rho_critical == r.robustness == -6.0
    paper = trainer(lambda s0, th: -6.0, faithful=True)
    assert paper.step(fresh()).method == "critical"  # rho_c >= rho_cur: the paper's fixed point


def test_a_vanished_critical_gradient_climbs_the_best_reachable_predicate():
    t = trainer(lambda s0, th: float(th[0]) - 1, gradients={1: [0.0, 0.0], 3: [1.0, 1.0], 4: [1.0, 0.0]})
    r = t.step(st := fresh())
    assert r.zero_gradient and r.reachable and r.method == "critical"
    assert r.rho_critical > r.robustness and st.theta[0] > 0 and st.theta[1] == 0  # along tag 4's gradient


def test_the_reachable_predicate_counts_as_progress_while_the_robustness_cannot_move():
    # rho is pinned at -6 (an unreachable step); the reachable piece th[0] - 10 rises
    t = trainer(lambda s0, th: -6.0, reach=lambda th: float(th[0]) - 10,
                gradients={1: [0.0, 0.0], 3: [1.0, 1.0], 4: [1.0, 0.0]})
    r = t.step(st := fresh())
    assert r.method == "critical" and r.reachable and r.rho_critical == r.robustness and st.theta[0] > 0
    t = trainer(lambda s0, th: -6.0, reach=lambda th: -float(th[0]) - 10,  # it falls: not progress
                gradients={1: [0.0, 0.0], 3: [1.0, 1.0], 4: [1.0, 0.0]})
    assert t.step(fresh()).method == "smooth"


def test_no_gradient_anywhere_runs_the_soft_smooth_phase():
    t = trainer(lambda s0, th: float(th[0] + th[1]) - 1, gradients={1: [0.0, 0.0], 3: [1.0, 1.0], 4: [0.0, 0.0]})
    r = t.step(st := fresh())
    assert r.zero_gradient and r.reachable is None and r.rho_critical is None
    assert r.method == "smooth" and r.soft_b == pytest.approx(0.2)  # sharpness 2 / spread 10 (< b = 15)
    assert t.obj.b_used == pytest.approx(0.2) and st.theta[0] > 0 and st.theta[1] > 0
    paper = trainer(lambda s0, th: float(th[0] + th[1]) - 1, gradients={1: [0.0, 0.0], 3: [1.0, 1.0]}, faithful=True)
    r = paper.step(st := fresh())
    assert r.method == "critical" and r.zero_gradient is None and torch.equal(st.theta, torch.zeros(2, dtype=F64))


# ----------------------------------------------------------------------- validation states

def test_training_stops_only_when_the_validation_states_satisfy_too():
    cfg = TrainConfig(N1=5, N2=2, M=2, N=3, epsilon=1e-6, validate=2, lr=0.05)
    V = torch.tensor([[0.0], [0.5]], dtype=F64)
    t = Trainer(SimpleNamespace(steps=K), FakeEngine({1: [1.0, 0.0], 2: [0.0, 1.0], 3: [1.0, 1.0]}),
                FakeObjectives(lambda s0, th: float(th[0]) - s0), cfg, torch.zeros(1, 1, dtype=F64),
                validation_states=V)
    st = fresh((0.1, 0.0))
    first = t.step(st)
    assert first.robustness > 0 and first.validation_rate == 0.5 and first.method == "critical"
    records = [first]
    while not st.done and len(records) < 50:
        records.append(t.step(st))
    assert st.done and records[-1].validation_rate == 1.0 and st.theta[0] > 0.5
    assert TrainConfig(validate=2, faithful=True).validate_n == 0
    assert trainer(lambda s0, th: 1.0).step(fresh()).validation_rate is None  # off by default


def _validated(rho, V, **train) -> Trainer:
    cfg = TrainConfig(N1=5, N2=2, M=2, N=3, epsilon=1e-6, validate=len(V), lr=0.05, **train)
    return Trainer(SimpleNamespace(steps=K), FakeEngine({1: [1.0, 0.0], 2: [0.0, 1.0], 3: [1.0, 1.0]}),
                   FakeObjectives(rho), cfg, torch.zeros(1, 1, dtype=F64),
                   validation_states=torch.tensor([[v] for v in V], dtype=F64))


def test_a_validation_step_may_not_break_the_satisfied_training_states():
    """Regression: judged from the failing validation state alone, a step that helped it but broke
    the training states was accepted (zoo nested_sequence, short_reach_box: the training states
    lost again and again).  Here the training state (s0 = 0) satisfies while theta_0 < 0.12."""
    def rho(s0, th):
        if s0 == 0.0:
            return 0.2 if float(th[0]) < 0.12 else -5.0
        return float(th[0]) - s0  # the validation state 0.5 wants theta_0 > 0.5
    t = _validated(rho, [0.5])
    st = fresh((0.1, 0.0))
    records = [t.step(st) for _ in range(3)]
    assert records[0].validation_rate == 0.0
    assert all(r.robustness > 0 for r in records), [r.robustness for r in records]


def test_a_warm_start_satisfying_the_training_states_only_goes_on_from_the_worst_validation_state():
    """Regression: the warm start's weights satisfied the training states but not the validation
    states, and the same iteration went on from the worst training state, already satisfied (zoo
    nested_sequence seed 1: 0.18, then -2.53, never satisfied again)."""
    t = _validated(lambda s0, th: 0.5 if s0 == 0.0 and float(th[0]) == 5.0 else
                   (float(th[0]) - 5.0 - s0 if s0 != 0.0 else -1.0), [0.5, 0.25], stall={"iterations": 2})

    def warm(state):
        state.theta = torch.tensor([5.0, 0.0], dtype=F64)
        state.warm_start = {"robustness": 0.5}
        return 0.5
    t.warm_starter = warm
    starts = []
    iteration = t._iteration

    def spy(*args, **kw):
        starts.append(kw.get("s0"))
        return iteration(*args, **kw)
    t._iteration = spy  # type: ignore[method-assign]
    st = fresh()
    records = [t.step(st) for _ in range(3)]
    assert records[-1].warm_start == 0.5 and not st.done and st.best_robustness == 0.5
    assert starts[-1] is not None and float(starts[-1][0]) == 0.5  # the worst validation state


def test_a_stall_is_detected_and_escaped_by_default():
    t = trainer(lambda s0, th: -1.0)  # nothing ever changes the robustness
    st = fresh()
    records = [t.step(st) for _ in range(t.cfg.stall.iterations + 2)]
    escapes = [r.iteration for r in records if r.escape]
    assert escapes == [t.cfg.stall.iterations + 1] and st.restarts == 1
    assert records[escapes[0] - 1].soft_b is not None and records[escapes[0] - 1].method == "smooth"
    assert trainer(lambda s0, th: -1.0, faithful=True).stall is None


def test_the_stall_escape_of_the_standard_algorithm_is_a_soft_step():
    t = trainer(lambda s0, th: -1.0, algorithm="standard", stall={"iterations": 2})
    st = fresh()
    records = [t.step(st) for _ in range(4)]
    assert [r.escape for r in records] == [None, None, True, None]
    assert records[2].soft_b == pytest.approx(0.2) and records[1].soft_b is None


def test_annealing_softens_the_regular_smooth_phase_far_from_satisfaction():
    # b_j = sharpness 2 / |rho|, capped by the task's b = 15 near 0
    for rho, b in ((-20.0, 0.1), (-0.5, 4.0), (-0.01, 15.0)):  # near 0 the task's b = 15 caps it
        t = trainer(lambda s0, th, rho=rho: rho, soft={"anneal": True})
        r = t.step(fresh())
        assert r.method == "smooth" and r.soft_b == pytest.approx(b) and t.obj.b_used == pytest.approx(b)
    plain = trainer(lambda s0, th: -20.0)  # off by default: the task's b
    r = plain.step(fresh())
    assert r.method == "smooth" and r.soft_b is None and plain.obj.b_used is None
    assert TrainConfig(soft={"anneal": True}, faithful=True).soft.anneal is False


def test_repeated_stalls_start_again_from_fresh_weights_and_keep_the_best():
    draws = []

    def initializer(k):
        draws.append(k)
        return torch.tensor([5.0 + k, 0.0], dtype=F64)
    cfg = TrainConfig(N1=5, N2=2, M=2, N=3, epsilon=1e-6, stall={"iterations": 2, "reinit": 1})
    t = Trainer(SimpleNamespace(steps=K), FakeEngine({1: [0.0, 0.0], 3: [0.0, 0.0], 4: [0.0, 0.0]}),
                FakeObjectives(lambda s0, th: -1.0), cfg, torch.zeros(1, 1, dtype=F64), initializer=initializer)
    st = fresh()
    records = [t.step(st) for _ in range(8)]
    # stalls every 2 iterations without progress: 3 (escape), 5 (the second in a row without a
    # new best: fresh weights), 8 (escape again: the streak starts over, and the fresh attempt's
    # progress counts from its own first iterate, 6)
    assert [r.iteration for r in records if r.escape] == [3, 8]
    assert [(r.iteration, r.reinit) for r in records if r.reinit] == [(5, 1)] and draws == [0]
    assert st.reinits == 1 and torch.equal(st.theta, torch.tensor([5.0, 0.0], dtype=F64))
    assert torch.equal(st.best_theta, torch.zeros(2, dtype=F64))  # the best iterate is kept
    no_init = Trainer(SimpleNamespace(steps=K), FakeEngine({1: [0.0, 0.0], 3: [0.0, 0.0], 4: [0.0, 0.0]}),
                      FakeObjectives(lambda s0, th: -1.0), cfg, torch.zeros(1, 1, dtype=F64))
    st = fresh()
    assert not any(no_init.step(st).reinit for _ in range(8)) and st.reinits == 0


def test_a_fresh_draw_is_an_attempt_of_its_own_with_its_own_warm_start():
    """Regression: a fresh draw (stall.reinit) was judged against the run's best and never warm
    started, so it met a stall 200 iterations in, before it could climb (zoo two_doors seed 103:
    eleven draws in 5000 iterations, none past -2).  Its first stall warm-starts it, and its
    progress counts from its own start; a resumed run does the same."""
    cfg = TrainConfig(N1=5, N2=2, M=2, N=3, epsilon=1e-6, stall={"iterations": 2, "reinit": 1})

    def make():
        t = Trainer(SimpleNamespace(steps=K), FakeEngine({1: [0.0, 0.0], 3: [0.0, 0.0], 4: [0.0, 0.0]}),
                    FakeObjectives(lambda s0, th: -1.0), cfg,
                    torch.zeros(1, 1, dtype=F64), initializer=lambda k: torch.tensor([5.0 + k, 0.0], dtype=F64))
        starts = []

        def warm(state):
            starts.append(state.iteration)
            state.warm_start = {"robustness": -1.0}
            return -1.0
        t.warm_starter = warm
        return t, starts
    t, starts = make()
    st = fresh()
    records = [t.step(st) for _ in range(12)]
    reinits = [r.iteration for r in records if r.reinit]
    warm = [r.iteration for r in records if r.warm_start is not None]
    # 3: warm start (the first stall), 5: fresh draw (the second stall in a row without a new
    # best), 6: its first iterate (progress), 8: its own warm start, 10: the next draw
    assert warm == [3, 8] and reinits == [5, 10] and starts == [3, 8]
    assert st.warm_start_attempt == 1 and st.reinits == 2 and st.warm_start_due()
    # the same run resumed after the first draw (iteration 5) takes the same decisions
    t2, starts2 = make()
    st2 = fresh()
    for _ in range(5):
        t2.step(st2)
    st2 = type(st2).from_dict(st2.to_dict(), "cpu", F64)
    assert st2.warm_start_due() and st2.stall_anchor == -math.inf
    rest = [t2.step(st2) for _ in range(7)]
    assert [r.iteration for r in rest if r.warm_start is not None] == [8] and starts2 == [3, 8]


@pytest.mark.parametrize("climb, actions", [
    # best at 300 after 300 iterations of climbing: stalls at 500 (escape), 700 (stuck 400 >= 299)
    (300, [(500, "escape"), (700, "reinit")]),
    # best at 450: at 850 it has been stuck 400 < 449 iterations, so it escapes again
    (450, [(650, "escape"), (850, "escape"), (1050, "reinit")]),
])
def test_a_fresh_attempt_waits_until_the_attempt_is_stuck_as_long_as_it_climbed(climb, actions):
    """A run that took long to climb keeps its attempt as long again before a fresh draw
    (multi_dubins10's report seeds climb for thousands of iterations between stalls and satisfy;
    two_doors' stuck seeds sit at -0.25 from iteration ~350 on)."""
    seen, _ = _stall_actions(lambda j: -3.0 + 0.01 * min(j, climb), 1100, reinit=1)
    assert seen == actions


def _stall_actions(rho, n: int, reinit: int):
    """The stall policy's actions on the robustness curve rho(j), j = 1..n, up to a fresh attempt."""
    from stlsynth.config import Stall
    from stlsynth.train.extensions import StallPolicy
    policy = StallPolicy.of(Stall(iterations=200, reinit=reinit), can_reinit=True)
    st, seen = fresh(), []
    for j in range(1, n + 1):
        st.observe(j, rho(j), 0.01)
        if st.best_theta is None:
            st.best_theta = st.theta.clone()
        act = policy.act(st)
        if act is not None:
            seen.append((j, act))
        if act == "reinit":
            break
    return seen, st


def test_a_creep_of_tiny_new_bests_does_not_keep_a_parked_attempt_alive():
    """Regression: zoo patrol_500 seed 2 (selection) crept from -3.509 to -3.502 over 3600
    iterations in 74 new bests of 1e-6 to 1e-4, each of which reset the stall streak and the
    age, so no fresh attempt came.  A new best of the attempt must be as significant as
    progress (min_progress, 1 % of |rho|)."""
    # climbs to -3.5 by iteration 100, then creeps: a new best of 1e-5 every 50 iterations
    seen, st = _stall_actions(lambda j: -4.0 + 0.005 * min(j, 100) + 1e-5 * (j // 50), 2000, reinit=2)
    # the climb's last 1 % step is at iteration 97; stalls every 200 iterations from there
    # (each creep is < 1 % of |rho|); at the third the streak is 2 and the attempt stuck (600 >= 96).
    # Counting every creep as a new best, no fresh attempt came in the 2000 iterations.
    assert seen == [(297, "escape"), (497, "escape"), (697, "reinit")]
    assert st.attempt_best_iteration == 97
