"""The warm start (train/warmstart.py): plan open loop, imitate, climb; then Algorithm 1."""

from __future__ import annotations

import json
from pathlib import Path

import torch
from torch.nn.utils import parameters_to_vector, vector_to_parameters

from .cli_util import dubins10_with_paper_weights, history, invoke
from stlsynth.artifacts import build_controller_for, make_engine
from stlsynth.dynamics.rollout import rollout
from stlsynth.semantics import robustness
from stlsynth.task import load_task
from stlsynth.train.warmstart import plan_engine, polish, warm_start

ROOT = Path(__file__).resolve().parents[1]
DI = ROOT / "tests" / "data" / "double_integrator" / "task.toml"
KEY_DOOR = ROOT / "specs" / "zoo" / "key_door" / "task.toml"
BOX = ROOT / "specs" / "zoo" / "short_reach_box" / "task.toml"  # an initial box
SHORT = ["--set", "train.warm_start.plan_steps=20", "--set", "train.warm_start.imitate_steps=20",
         "--set", "train.warm_start.climb_steps=0", "--set", "train.warm_start.sample_steps=0",
         "--set", "train.warm_start.teach_steps=0"]


def _report(out) -> dict:
    return json.loads((Path(out) / "report.json").read_text())


def _exact(task, ctrl, s0) -> float:
    with torch.no_grad():
        states, _ = rollout(task.dynamics(), ctrl, s0, task.steps)
        return float(robustness(task.compiled_spec(), states, task.states).min())


def test_the_handed_over_weights_have_the_reported_robustness_and_are_never_worse():
    task = load_task(DI)
    S0 = task.train_states(1)
    for plan_steps, engine in ((0, "auto"), (3, "torch"), (200, "auto")):  # no plan, a poor one, a good one
        cfg = task.config.train.warm_start.model_copy(update={"plan_steps": plan_steps, "imitate_steps": 50,
                                                               "climb_steps": 20})
        ctrl = build_controller_for(task, 1)
        before = _exact(task, ctrl, S0)
        closed = make_engine(task, build_controller_for(task, 1), torch.float64, "cpu", engine)
        lines: list[str] = []
        result = warm_start(task, ctrl, S0, cfg, task.config.train.b, 1, closed,
                            plan_engine(task, torch.float64, "cpu", engine), say=lines.append)
        assert _exact(task, ctrl, S0) == before  # the caller's controller is left alone
        assert result.initial_robustness == before
        assert result.robustness >= before
        vector_to_parameters(result.theta, ctrl.parameters())
        assert abs(_exact(task, ctrl, S0) - result.robustness) < 1e-9  # a torch rollout of the weights
        # the curriculum climb runs exactly when the climb did not satisfy
        again = {"curriculum"} if result.stages["climb"]["robustness"] <= 0 else set()
        # teach: satisfying plans whose fit and climbs did not satisfy (nor the weights before)
        reached = max(result.initial_robustness, *(result.stages[k]["robustness"] for k in ("imitate", "climb", *again)))
        taught = {"teach"} if result.stages["plan"]["robustness"] > 0 >= reached else set()
        climbed = {"teach_climb"} if taught and result.stages["teach"]["robustness"] <= 0 else set()
        # the sampled search: only where neither the gradient plans nor anything fitted to them satisfied
        fitted = max([reached, *(result.stages[k]["robustness"] for k in taught | climbed)])
        searched = {"search"} if result.stages["plan"]["robustness"] <= 0 and fitted <= 0 else set()
        again_on_them = {"sampled"} if searched and result.stages["search"]["then"] > 0 else set()
        assert set(result.stages) == {"plan", "calm", "imitate", "climb"} | again | taught | climbed | searched \
            | again_on_them
        climb_line = [line for line in lines if line.startswith("warm start: climb")]
        assert len(climb_line) == 1 and ("(curriculum)" in climb_line[0]) == bool(again), lines


def test_the_polish_plans_from_the_controllers_own_actions_and_is_never_worse():
    task = load_task(DI)
    S0 = task.train_states(1)
    closed = make_engine(task, build_controller_for(task, 1), torch.float64, "cpu", "auto")
    plans = plan_engine(task, torch.float64, "cpu", "auto")
    cfg = task.config.train.warm_start.model_copy(update={"plan_steps": 200, "imitate_steps": 200,
                                                           "climb_steps": 20, "teach_steps": 0})
    near = build_controller_for(task, 1)  # a short warm start's fit: near the goal, not in it
    short = cfg.model_copy(update={"plan_steps": 30, "imitate_steps": 50, "climb_steps": 0, "sample_steps": 0,
                                   "calm_steps": 0, "imitate_from": "current"})
    vector_to_parameters(warm_start(task, near, S0, short, task.config.train.b, 1, closed, plans).theta,
                         near.parameters())
    # random weights (pinned at -6: issue 17's fixed point, the sharp plan has no gradient), then near ones
    for ctrl in (build_controller_for(task, 1), near):
        before = _exact(task, ctrl, S0)
        lines: list[str] = []
        result = polish(task, ctrl, S0, cfg, task.config.train.b, 1, closed, plans, say=lines.append)
        assert _exact(task, ctrl, S0) == before  # the caller's controller is left alone
        plan = result.stages["plan"]
        # one initial state: the plans start as the closed loop's own actions, at its robustness
        assert abs(plan["from"] - before) < 1e-9 and plan["robustness"] >= plan["from"]
        assert abs(result.initial_robustness - before) < 1e-9 and result.robustness >= result.initial_robustness
        vector_to_parameters(result.theta, ctrl.parameters())
        assert abs(_exact(task, ctrl, S0) - result.robustness) < 1e-9
        assert ("imitate" in result.stages) == (plan["robustness"] > plan["from"])  # a fit only of better plans
        assert lines[0].startswith("polish: plan from the best iterate's own actions")
        assert lines[-1].startswith("polish: Algorithm 1 goes on from the best weights")
    assert -2 < before < 0 < result.robustness  # the near weights: polished to satisfaction


def test_the_sampled_search_runs_only_after_the_fit_of_the_gradient_plans_failed():
    """The search is the costliest step (zoo cartpole_balance: 42 of its warm start's 67 s) and
    its plans were not needed where the fit of the gradient plans satisfies."""
    from stlsynth.train.reports import warm_start_line
    task = load_task(DI)
    S0 = task.train_states(1)
    runs = {}
    for plan_steps, climb_steps in ((3, 100), (0, 300)):
        cfg = task.config.train.warm_start.model_copy(update={"plan_steps": plan_steps, "imitate_steps": 50,
                                                               "climb_steps": climb_steps})
        lines: list[str] = []
        closed = make_engine(task, build_controller_for(task, 1), torch.float64, "cpu", "auto")
        result = warm_start(task, build_controller_for(task, 1), S0, cfg, task.config.train.b, 1, closed,
                            plan_engine(task, torch.float64, "cpu", "auto"), say=lines.append)
        runs[plan_steps] = result, lines
    # poor plans (3 steps), but their fit climbs to satisfaction: no search
    result, lines = runs[3]
    assert result.stages["plan"]["robustness"] < 0 < result.stages["climb"]["robustness"] == result.robustness
    assert "search" not in result.stages and not any("sampled search" in line for line in lines)
    # no plan steps and a fit that fails: the search, and the fit again on its plans, which satisfy
    result, lines = runs[0]
    assert max(result.stages[k]["robustness"] for k in ("imitate", "climb", "curriculum")) <= 0
    assert result.stages["search"]["then"] > 0 and {"imitate", "climb"} <= set(result.stages["sampled"])
    assert result.robustness == max(result.stages["sampled"][k]["robustness"] for k in result.stages["sampled"]
                                    if k != "calm") > 0
    assert any(line.startswith("warm start, the sampled plans: imitate") for line in lines), lines
    line = warm_start_line(result.to_dict())  # report.md says both rounds
    assert "sampled search" in line and "from the sampled plans: calm" in line and line.count("imitate") == 2


def test_imitating_from_fresh_weights_still_hands_over_weights_no_worse_than_before():
    task = load_task(DI)
    S0 = task.train_states(1)
    cfg = task.config.train.warm_start.model_copy(update={"plan_steps": 200, "imitate_steps": 50, "climb_steps": 0,
                                                           "imitate_from": "fresh"})
    ctrl = build_controller_for(task, 1)
    before = _exact(task, ctrl, S0)
    closed = make_engine(task, build_controller_for(task, 1), torch.float64, "cpu", "auto")
    result = warm_start(task, ctrl, S0, cfg, task.config.train.b, 1, closed, plan_engine(task, torch.float64, "cpu", "auto"))
    assert _exact(task, ctrl, S0) == before and result.initial_robustness == before
    assert result.robustness >= before
    vector_to_parameters(result.theta, ctrl.parameters())
    assert abs(_exact(task, ctrl, S0) - result.robustness) < 1e-9


def test_imitating_from_both_keeps_the_fit_with_the_more_robust_closed_loop():
    task = load_task(DI)
    S0 = task.train_states(1)
    base = task.config.train.warm_start.model_copy(update={"plan_steps": 200, "imitate_steps": 50, "climb_steps": 0})
    runs = {}
    for start in ("current", "fresh", "both"):
        ctrl = build_controller_for(task, 1)
        closed = make_engine(task, build_controller_for(task, 1), torch.float64, "cpu", "auto")
        runs[start] = warm_start(task, ctrl, S0, base.model_copy(update={"imitate_from": start}), task.config.train.b,
                                 1, closed, plan_engine(task, torch.float64, "cpu", "auto"))
    both = runs["both"].stages["imitate"]
    assert both["tried"] == {k: runs[k].stages["imitate"]["robustness"] for k in ("current", "fresh")}
    assert both["robustness"] == max(both["tried"].values())
    assert both["from"] == max(both["tried"], key=both["tried"].get)
    assert runs["both"].robustness == max(runs["current"].robustness, runs["fresh"].robustness)


def test_the_track_stage_pulls_the_closed_loop_toward_the_plans_states():
    from stlsynth.train.warmstart import _Problem, plan, imitate, track
    task = load_task(DI)
    S0 = task.train_states(1)
    cfg = task.config.train.warm_start.model_copy(update={"plan_steps": 200, "imitate_steps": 20, "track_steps": 60})
    ctrl = build_controller_for(task, 1)
    closed = make_engine(task, build_controller_for(task, 1), torch.float64, "cpu", "auto")
    p = _Problem(task, task.compiled_spec(), plan_engine(task, torch.float64, "cpu", "auto"), closed, S0, cfg,
                 task.config.train.b, 1, None)
    _, planned, actions, _ = plan(p, torch.Generator().manual_seed(1))
    imitate(p, ctrl, planned[:, :task.steps], actions)  # a short fit: the closed loop is still off the plans
    fitted = parameters_to_vector(ctrl.parameters()).detach()
    seen = []
    theta, record = track(p, fitted, planned, lambda th, r: seen.append((th.clone(), r)))

    def distance(th):
        return float(((closed.simulate(th, S0)[0] - planned) ** 2).mean())
    assert distance(seen[-1][0]) < distance(fitted)  # toward the plans
    assert record["robustness"] == max(r for _, r in seen) and record["steps"] > 0
    assert any(torch.equal(theta, th) for th, r in seen if r == record["robustness"])  # its best iterate


def test_the_calm_stage_lowers_the_plans_effort_and_keeps_their_robustness():
    from stlsynth.train.warmstart import _Problem, _rollouts, calm, plan
    task = load_task(DI)
    S0 = task.train_states(1)
    cfg = task.config.train.warm_start.model_copy(update={"plan_steps": 300, "calm_steps": 200, "calm_keep": 0.5})
    closed = make_engine(task, build_controller_for(task, 1), torch.float64, "cpu", "auto")
    p = _Problem(task, task.compiled_spec(), plan_engine(task, torch.float64, "cpu", "auto"), closed, S0, cfg,
                 task.config.train.b, 1, None)
    plans, planned, actions, record = plan(p, torch.Generator().manual_seed(1))
    assert record["robustness"] > 0  # the plans satisfy: calm acts
    states, calmed, rec = calm(p, plans, planned, actions)
    assert rec["steps"] == 200 and rec["effort_before"] == float((plans ** 2).mean())
    assert rec["effort"] == float((calmed ** 2).mean()) < 0.9 * rec["effort_before"]
    rho = robustness(task.compiled_spec(), states, task.states)
    assert bool((rho >= 0.5 * robustness(task.compiled_spec(), planned, task.states)).all())
    assert torch.equal(states[:, 0], S0) and abs(rec["robustness"] - float(rho.min())) < 1e-12
    # plans that do not satisfy are handed back as they are
    p.cfg = cfg.model_copy(update={"calm_keep": 1.0})
    far = plans * 0.0
    st0, ac0 = _rollouts(p.plans, far, S0)
    assert float(robustness(task.compiled_spec(), st0, task.states).max()) <= 0
    st1, ac1, rec1 = calm(p, far, st0, ac0)
    assert rec1["steps"] == 0 and torch.equal(ac1, ac0)


CARTPOLE = ROOT / "specs" / "zoo" / "cartpole_balance" / "task.toml"


def test_the_climbs_horizon_curriculum_balances_a_cart_pole_from_random_weights():
    """The pole kept up for 5 steps, then 10, ...: from random weights (robustness below -40) the
    curriculum satisfies the training and validation states; the whole-trace objective, with
    the same steps, leaves the pole fallen."""
    from stlsynth.train.warmstart import _Problem, climb
    task = load_task(CARTPOLE)
    S0 = task.train_states(1)
    V = task.sample_initial(20, 11, torch.float64)
    theta0 = parameters_to_vector(build_controller_for(task, 1).parameters()).detach()
    out = {}
    for curriculum in (True, False):
        cfg = task.config.train.warm_start.model_copy(update={"climb_steps": 150})
        closed = make_engine(task, build_controller_for(task, 1), torch.float64, "cpu", "auto")
        p = _Problem(task, task.compiled_spec(), plan_engine(task, torch.float64, "cpu", "auto"), closed, S0, cfg,
                     task.config.train.b, 1, None, V=V)
        assert p.score(theta0) < -40
        seen: list = []
        out[curriculum] = climb(p, theta0, lambda th, r, seen=seen: seen.append(r), curriculum=curriculum)
        assert out[curriculum]["robustness"] == max(seen)
    assert out[True]["robustness"] > 0 and out[True]["known"] == task.steps + 1 and out[True]["steps"] < 150
    assert out[False]["robustness"] < -1 and "known" not in out[False]


def test_with_validation_states_the_warm_start_scores_them_too():
    """Regression: scored on the training states alone, zoo nested_sequence's fit satisfied its
    box's corners and centre (0.18) while its validation states sat at -5.25, and the climb, which
    stops once satisfied, never ran."""
    task = load_task(DI)
    S0 = task.train_states(1)
    V = S0 + torch.tensor([[2.0] + [0.0] * (S0.shape[1] - 1)], dtype=S0.dtype)  # a state elsewhere
    cfg = task.config.train.warm_start.model_copy(update={"plan_steps": 200, "imitate_steps": 50, "climb_steps": 20})
    ctrl = build_controller_for(task, 1)
    closed = make_engine(task, build_controller_for(task, 1), torch.float64, "cpu", "auto")
    result = warm_start(task, ctrl, S0, cfg, task.config.train.b, 1, closed,
                        plan_engine(task, torch.float64, "cpu", "auto"), validation=V)
    vector_to_parameters(result.theta, ctrl.parameters())
    both = torch.cat([S0, V])
    assert abs(_exact(task, ctrl, both) - result.robustness) < 1e-9
    assert result.initial_robustness == _exact(task, build_controller_for(task, 1), both)


def test_plan_draws_plan_from_extra_box_states_beside_the_training_states():
    from stlsynth.train.warmstart import _Problem, plan
    task = load_task(BOX)
    S0 = task.train_states(1)
    cfg = task.config.train.warm_start.model_copy(update={"plan_steps": 20, "plan_draws": 3})
    closed = make_engine(task, build_controller_for(task, 1), torch.float64, "cpu", "auto")
    extra = task.sample_initial(3, 5, S0.dtype)
    p = _Problem(task, task.compiled_spec(), plan_engine(task, torch.float64, "cpu", "auto"), closed, S0, cfg,
                 task.config.train.b, 1, None, P0=torch.cat([S0, extra]))
    assert torch.equal(p.P0, torch.cat([S0, extra]))
    _, planned, actions, _ = plan(p, torch.Generator().manual_seed(1))
    assert planned.shape[0] == len(S0) + 3 and actions.shape[0] == len(S0) + 3
    assert torch.equal(planned[:, 0], p.P0)  # each plan starts from its own state
    result = warm_start(task, build_controller_for(task, 1), S0, cfg.model_copy(update={"imitate_steps": 5, "climb_steps": 0}),
                        task.config.train.b, 1, closed, plan_engine(task, torch.float64, "cpu", "auto"))
    assert result.stages["plan"]["steps"] > 0


def test_trust_plan_hands_over_the_warm_starts_own_weights_only_when_the_plans_won():
    from stlsynth.train.warmstart import _Best, hand_over
    theta = torch.zeros(2)
    old, own = _Best(-1.8, theta), _Best(-1.9, theta + 1)  # a parked pendulum beats its first swing-up fit
    assert hand_over(old, own, plan_rho=-0.9, rho0=-1.8, trust_plan=False) == (old, False)
    assert hand_over(old, own, plan_rho=-0.9, rho0=-1.8, trust_plan=True) == (own, True)
    assert hand_over(old, own, plan_rho=-2.0, rho0=-1.8, trust_plan=True) == (old, False)  # the plans lost
    better = _Best(-0.5, theta + 2)
    assert hand_over(better, better, plan_rho=-0.9, rho0=-1.8, trust_plan=True) == (better, False)  # own is the best


def test_key_door_leaves_its_saturated_local_optimum_at_the_first_stall(tmp_path):
    # Regression: with Algorithm 1 alone, key_door seed 0 crept towards -3.0 with a saturated
    # speed at the until's witness time (docs/results.md); at the first stall
    # the warm start's plan finds the way round the door (with the calm plans its fit hands over
    # about -0.8 at this stall window, Algorithm 1 satisfies from there)
    r = invoke("train", KEY_DOOR, "--out", tmp_path / "kd", "--seed", "0", "--max-iterations", "300", "--json",
               "--quiet", "--set", "train.stall.iterations=50")  # the default window is 200: same stall, sooner
    assert r.exit_code == 0, r.stderr
    s = json.loads(r.stdout)
    assert s["satisfied"]
    w = _report(tmp_path / "kd")["warm_start"]
    assert w["initial_robustness"] < -2.5 and w["robustness"] > w["initial_robustness"] + 1.5 and w["iteration"] > 50
    marked = [rec for rec in history(tmp_path / "kd") if "warm_start" in rec]
    assert len(marked) == 1 and marked[0]["warm_start"] == w["robustness"]
    assert f"iteration {marked[0]['iteration']}: stall" in r.stderr
    assert w["seconds"] <= s["runtime_s"]  # the warm start counts as training time, once
    h = history(tmp_path / "kd")
    at = next(i for i, rec in enumerate(h) if "warm_start" in rec)
    assert h[at]["elapsed_s"] - h[at - 1]["elapsed_s"] < 1.5 * w["seconds"] + 0.5  # (not twice)
    for stage in ("plan", "imitate", "climb"):
        assert f"warm start: {stage}" in r.stderr
    assert "warm start" in (tmp_path / "kd" / "report.md").read_text()


def test_once_per_run_at_the_first_stall_then_the_usual_stall_action(tmp_path):
    still = [*SHORT, "--set", "train.warm_start.lr=1e-12", "--set", "train.lr=1e-12",
             "--set", "train.stall.iterations=3", "--set", "train.stall.reinit=0"]  # nothing improves: a stall every 3 iterations
    for on in ("true", "false"):
        out = tmp_path / on
        r = invoke("train", DI, "--out", out, "--max-iterations", "12", "--quiet", *still,
                   "--set", f"train.warm_start.polish={on}")
        assert r.exit_code == 2, r.stderr
        marks = [("warm" if "warm_start" in rec else "polish" if "polish" in rec else "escape")
                 for rec in history(out) if "warm_start" in rec or "polish" in rec or rec.get("escape")]
        # the polish of the best iterate: at the stall after the warm start, then only once the
        # best has moved (it cannot here), so the later stalls escape as before
        assert marks[0] == "warm" and len(marks) >= 3, marks
        assert marks[1:] == (["polish"] if on == "true" else []) + ["escape"] * (len(marks) - 1 - (on == "true"))
        assert r.stderr.count("warm start: plan") == 1
        assert r.stderr.count("polish: plan from the best iterate's own actions") == (on == "true")
        assert r.stderr.count("-> polish of the best iterate (plan from its own actions, imitate)") == (on == "true")
        assert _report(out)["polishes"] == (on == "true")


def test_off_in_faithful_mode_with_given_weights_and_when_disabled(tmp_path):
    cases = {"faithful": ["--faithful", "--set", "train.warm_start.when=start"],
             "off": ["--set", "train.warm_start.when=never"]}
    for name, flags in cases.items():
        r = invoke("train", DI, "--out", tmp_path / name, "--max-iterations", "2", "--quiet", *flags)
        assert r.exit_code in (0, 2), r.stderr
        assert _report(tmp_path / name)["warm_start"] is None, name
        assert "warm start" not in r.stderr
    dubins = dubins10_with_paper_weights(tmp_path / "task")  # [controller] weights given
    r = invoke("train", dubins, "--out", tmp_path / "weights", "--max-iterations", "1", "--quiet",
               "--set", "train.warm_start.when=start")
    assert r.exit_code in (0, 2), r.stderr
    assert _report(tmp_path / "weights")["warm_start"] is None


def test_resume_continues_after_the_warm_start_without_repeating_it(tmp_path):
    off = ["--set", "train.warm_start.when=start", *SHORT, "--set", "train.lr=1e-9"]
    assert invoke("train", DI, "--out", tmp_path / "straight", "--max-iterations", "4", "--quiet", "--seed", "1",
                  *off).exit_code == 2
    assert invoke("train", DI, "--out", tmp_path / "split", "--max-iterations", "2", "--quiet", "--seed", "1",
                  *off).exit_code == 2
    first = _report(tmp_path / "split")["warm_start"]
    r = invoke("train", DI, "--out", tmp_path / "split", "--resume", "--max-iterations", "4", "--quiet")
    assert r.exit_code == 2, r.stderr
    assert "warm start" not in r.stderr
    assert _report(tmp_path / "split")["warm_start"] == first

    def strip(h):
        return [{k: v for k, v in rec.items() if k != "elapsed_s"} for rec in h]
    assert strip(history(tmp_path / "straight")) == strip(history(tmp_path / "split"))


def test_the_time_limit_cuts_the_warm_start_short(tmp_path):
    long = ["--set", "train.warm_start.when=start", "--set", "train.warm_start.plan_steps=100000", "--set", "train.warm_start.imitate_steps=10000000",
            "--set", "train.warm_start.lr=1e-12", "--set", "train.lr=1e-12"]  # nothing satisfies
    r = invoke("train", DI, "--out", tmp_path / "t", "--time-limit", "2", "--json", "--quiet", *long)
    assert r.exit_code == 2, r.stderr
    s = json.loads(r.stdout)
    assert s["stop_reason"] == "time_limit" and s["iterations"] == 1
    w = _report(tmp_path / "t")["warm_start"]
    assert w["stages"]["imitate"]["steps"] < 10000000 and w["seconds"] < 30


def test_forward_steps_is_the_controller_at_every_step():
    from stlsynth.config import ControllerConfig
    from stlsynth.dynamics import build_controller
    X = torch.randn(3, 7, 4, dtype=torch.float64)
    for time_input in ("normalized", "raw", "none"):
        cfg = ControllerConfig(hidden=[5, 6], time_input=time_input)
        ctrl = build_controller(cfg, 4, 2, 7, 3, torch.float64, ([1.0, 0, 0, 2], [2.0, 1, 1, 3]))
        each = torch.stack([ctrl(X[:, k], k) for k in range(7)], 1)
        assert torch.allclose(ctrl.forward_steps(X), each, rtol=1e-12, atol=1e-12), time_input


def test_long_horizons_skip_it_within_the_budget():
    from stlsynth.config import WarmStart
    from stlsynth.train.warmstart import affordable
    cfg = WarmStart()
    assert affordable(cfg, 600) and not affordable(cfg, 601)
    assert affordable(cfg.model_copy(update={"budget": 1_000_000}), 1500)  # the quads, with a larger budget


def test_the_plan_gradient_is_the_same_on_both_engines():
    # the compiled kernels and torch's autograd pull the same cotangent back to the plans
    task = load_task(KEY_DOOR)
    S0 = task.train_states(0)
    P = 0.3 * torch.randn(task.steps * len(task.model.actions), generator=torch.Generator().manual_seed(2),
                          dtype=torch.float64)
    cot = torch.randn(task.steps + 1, len(task.states), generator=torch.Generator().manual_seed(3),
                      dtype=torch.float64)
    live = torch.ones(1, task.steps, dtype=torch.bool)
    grads = []
    for name in ("numba", "torch"):
        engine = plan_engine(task, torch.float64, "cpu", name)
        _, actions = engine.simulate(P, S0[:1])
        grads.append(engine.vjp(P, S0[0], actions[0], live, cot[None]))
    assert torch.allclose(grads[0], grads[1], rtol=1e-8, atol=1e-10)


def test_a_curriculum_increment_below_one_is_a_clear_error(tmp_path):
    r = invoke("train", DI, "--out", tmp_path, "--set", "train.warm_start.grow=0")
    assert r.exit_code != 0 and "grow" in r.stderr and "Traceback" not in r.stderr, r.stderr


def test_runs_of_different_seeds_get_different_warm_starts():
    """Regression: the warm start's seed was seed + iteration, so zoo runs of seeds 0, 1 and 2
    that stalled at iterations 203, 202 and 201 planned from the same first actions and fitted
    the same fresh weights (a point task's plans were identical)."""
    from stlsynth.train.warmstart import warm_seed
    pairs = [(s, it) for s in range(8) for it in range(150, 1000)]
    assert len({warm_seed(s, it) for s, it in pairs}) == len(pairs)
    assert warm_seed(0, 203) != warm_seed(2, 201)
    assert 0 <= warm_seed(2 ** 40, 10 ** 6) < 2 ** 31  # big seeds stay in the generators' range


PENDULUM = ROOT / "specs" / "zoo" / "pendulum_swingup" / "task.toml"


def _problem(task, cfg, seed=1):
    from stlsynth.train.warmstart import _Problem
    closed = make_engine(task, build_controller_for(task, seed), torch.float64, "cpu", "auto")
    return _Problem(task, task.compiled_spec(), plan_engine(task, torch.float64, "cpu", "auto"), closed,
                    task.train_states(seed), cfg, task.config.train.b, seed, None)


def test_piecewise_linear_sequences_are_the_plans_parameters_they_expand_to():
    from stlsynth.train.warmstart import _expand, _Knots
    task = load_task(KEY_DOOR)
    S0 = task.train_states(1)
    K, m = task.steps, len(task.model.actions)
    knots = torch.randn(len(S0), 7, m, dtype=torch.float64, generator=torch.Generator().manual_seed(3))
    eager, acts = rollout(task.dynamics(), _Knots(knots, K), S0, K)
    assert torch.equal(acts[:, 0], knots[:, 0]) and torch.equal(acts[:, -1], knots[:, -1])
    for k in range(K):  # between knots j and j+1 (at steps j (K-1) / 6 and (j+1) (K-1) / 6) linearly
        t = k * 6 / (K - 1)
        j = min(int(t), 5)
        assert torch.allclose(acts[:, k], knots[:, j] + (t - j) * (knots[:, j + 1] - knots[:, j]), atol=1e-12)
    # one knot: constant; as many knots as steps: the knots themselves; one step: the first knot
    line = torch.arange(5, dtype=torch.float64)[None, :, None]  # knots 0, 1, 2, 3, 4
    assert torch.equal(_expand(line[:, :1], 7), torch.zeros(1, 7))
    assert torch.equal(_expand(line, 5), line.reshape(1, 5))
    assert torch.equal(_expand(line, 9), torch.arange(9, dtype=torch.float64)[None] / 2)  # midpoints between knots
    assert torch.equal(_expand(line, 1), torch.zeros(1, 1))
    engine = plan_engine(task, torch.float64, "cpu", "auto")
    plans = _expand(knots, K)
    for i in range(len(S0)):
        states, actions = engine.simulate(plans[i], S0[i:i + 1])
        assert torch.equal(actions[0], acts[i])
        assert torch.allclose(states[0], eager[i], atol=1e-9)


def test_the_sampled_search_swings_the_pendulum_up_where_the_gradient_plan_did_not():
    from stlsynth.train.warmstart import _rollouts, plan
    task = load_task(PENDULUM)
    # no gradient steps: the plans are the first small random actions (robustness about -1.9)
    cfg = task.config.train.warm_start.model_copy(update={"plan_steps": 0})
    p = _problem(task, cfg, seed=3)
    sequences, planned, _, record = plan(p, torch.Generator().manual_seed(3))
    sampled = record["sample"]
    assert sampled["steps"] <= cfg.sample_steps and sampled["rows"] == cfg.sample_rows
    assert sampled["robustness"] > 0.0  # a swing-up and hold
    assert record["robustness"] == sampled["then"] >= sampled["robustness"]
    states, _ = _rollouts(p.plans, sequences, p.P0)  # the plans returned are the ones scored
    assert torch.equal(states, planned) and p.robustness(states) == record["robustness"]


def test_the_sampled_search_runs_only_where_no_gradient_plan_satisfies():
    from stlsynth.train.warmstart import plan
    task = load_task(DI)
    base = task.config.train.warm_start
    _, _, _, good = plan(_problem(task, base.model_copy(update={"plan_steps": 200})), torch.Generator().manual_seed(1))
    assert good["robustness"] > 0 and "sample" not in good
    poor = base.model_copy(update={"plan_steps": 0})
    _, _, _, off = plan(_problem(task, poor.model_copy(update={"sample_steps": 0})), torch.Generator().manual_seed(1))
    assert off["robustness"] <= 0 and "sample" not in off
    _, _, _, on = plan(_problem(task, poor), torch.Generator().manual_seed(1))
    assert "sample" in on and on["robustness"] >= off["robustness"]  # never worse than the gradient plans
    # the sampled plans replace the gradient plans only where they satisfy
    replaced = "then" in on["sample"] and on["sample"]["then"] > 0
    assert on["robustness"] == (on["sample"]["then"] if replaced else off["robustness"])


def test_the_sampled_search_returns_each_states_best_sequence_and_its_robustness():
    from stlsynth.train.warmstart import _rollouts, plan, sample
    task = load_task(BOX)  # several training states, each searched on its own
    p = _problem(task, task.config.train.warm_start.model_copy(update={"plan_steps": 0, "sample_steps": 5}))
    plan(p, torch.Generator().manual_seed(1))  # sets the objective's margin
    sequences, rho, record = sample(p, torch.Generator().manual_seed(2))
    assert sequences.shape == (len(p.P0), task.steps * len(task.model.actions)) and rho.shape == (len(p.P0),)
    states, _ = _rollouts(p.plans, sequences, p.P0)
    assert torch.allclose(robustness(p.cs, states, task.states), rho, atol=1e-9)
    assert record["robustness"] == float(rho.min()) and 1 <= record["steps"] <= 5


def test_the_lqr_teacher_brings_a_perturbed_state_back_toward_its_plan():
    from stlsynth.train.warmstart import _rollouts, lqr_gains, plan
    task = load_task(DI)  # a double integrator: replaying the plan's actions keeps an offset forever
    p = _problem(task, task.config.train.warm_start.model_copy(update={"plan_steps": 200}))
    sequences, planned, actions, _ = plan(p, torch.Generator().manual_seed(1))
    assert torch.equal(_rollouts(p.plans, sequences, p.P0)[0], planned)
    L = lqr_gains(task.dynamics(), planned, actions)
    assert L.shape == (len(planned), task.steps, len(task.model.actions), len(task.states))
    dyn = task.dynamics()
    offset = 0.3 * planned.reshape(-1, planned.shape[-1]).std(dim=0)
    taught = replayed = planned[:, 0] + offset
    with torch.no_grad():
        for k in range(task.steps):
            taught = dyn.step(taught, actions[:, k] - (L[:, k] @ (taught - planned[:, k])[..., None])[..., 0])
            replayed = dyn.step(replayed, actions[:, k])
    end = planned[:, -1]
    assert float((taught - end).norm()) < 0.5 * float((replayed - end).norm())


def test_without_noise_the_teachers_rollouts_are_the_plans():
    from stlsynth.train.warmstart import plan, taught
    task = load_task(KEY_DOOR)
    cfg = task.config.train.warm_start.model_copy(update={"plan_steps": 50, "teach_rollouts": 3, "teach_noise": 0.0})
    p = _problem(task, cfg)
    _, planned, actions, _ = plan(p, torch.Generator().manual_seed(1))
    X, U, record = taught(p, planned, actions, torch.Generator().manual_seed(2))
    N, K = len(planned), task.steps
    B = N + N * max(1, 3 // N)  # the plans, then max(1, teach_rollouts // N) rollouts of each
    assert X.shape == (B, K, planned.shape[-1]) and U.shape == (B, K, actions.shape[-1])
    assert torch.equal(X[:N], planned[:, :K]) and torch.equal(U[:N], actions)
    for r in range(3):  # the teacher's action at a plan's state is the plan's action
        assert torch.allclose(X[N * (r + 1):N * (r + 2)], planned[:, :K], atol=1e-9)
        assert torch.allclose(U[N * (r + 1):N * (r + 2)], actions, atol=1e-9)
    assert record["rollouts"] == 3 * N and abs(record["rollout_robustness"] - p.robustness(planned)) < 1e-9


def test_teach_keeps_the_best_scored_fit_and_stops_once_it_satisfies():
    from stlsynth.train.warmstart import IMITATE_CHECK, imitate, plan, teach
    task = load_task(DI)
    cfg = task.config.train.warm_start.model_copy(update={"plan_steps": 200, "imitate_steps": 50, "teach_steps": 1200})
    p = _problem(task, cfg)
    _, planned, actions, _ = plan(p, torch.Generator().manual_seed(1))
    ctrl = build_controller_for(task, 1)
    fit = imitate(p, ctrl, planned[:, :task.steps], actions)  # a short fit
    theta0 = parameters_to_vector(ctrl.parameters()).detach().clone()
    theta, record = teach(p, ctrl, (fit["robustness"], theta0), planned, actions, torch.Generator().manual_seed(2))
    assert record["rollouts"] == 16 and record["robustness"] == p.score(theta)
    assert record["robustness"] >= fit["robustness"]
    # the fit scores every IMITATE_CHECK steps; this one satisfies at its first score and stops there
    assert record["robustness"] > 0 and record["steps"] == IMITATE_CHECK
    assert torch.equal(parameters_to_vector(ctrl.parameters()).detach(), theta)
    # a fit that only gets worse (a huge step): the weights it started from come back, unchanged
    wild = _problem(task, cfg.model_copy(update={"lr": 1e3}))
    _, bad = teach(wild, ctrl, (fit["robustness"], theta0.clone()), planned, actions, torch.Generator().manual_seed(2))
    assert bad["steps"] == 1200 and bad["robustness"] == fit["robustness"]
    assert torch.equal(parameters_to_vector(ctrl.parameters()).detach(), theta0)


def test_where_nothing_beats_them_the_weights_it_started_from_come_back_unchanged():
    # regression: the fit from the current weights changed them in place (vector_to_parameters
    # makes the parameters views of the vector), so they came back as the fit's, reported as
    # the weights before
    task = load_task(DI)  # from random weights its robustness is pinned at -6 (issue 17's fixed point)
    S0 = task.train_states(1)
    cfg = task.config.train.warm_start.model_copy(update={
        "plan_steps": 0, "sample_steps": 0, "calm_steps": 0, "teach_steps": 0, "imitate_steps": 5,
        "lr": 1e3, "climb_steps": 0, "imitate_from": "current"})  # a fit far worse than the weights
    ctrl = build_controller_for(task, 1)
    before = parameters_to_vector(ctrl.parameters()).detach().clone()
    closed = make_engine(task, build_controller_for(task, 1), torch.float64, "cpu", "auto")
    result = warm_start(task, ctrl, S0, cfg, task.config.train.b, 1, closed, plan_engine(task, torch.float64, "cpu", "auto"))
    assert result.stages["imitate"]["robustness"] <= result.initial_robustness
    assert result.robustness == result.initial_robustness
    assert torch.equal(result.theta, before)


def test_the_sampled_search_stays_within_its_budget_of_plant_evaluations():
    from stlsynth.train.warmstart import plan, sample, sample_iterations
    cfg = load_task(DI).config.train.warm_start
    rows = cfg.sample_rows
    assert sample_iterations(cfg, 1, 15, 1) == cfg.sample_steps  # well within the default
    # quad12_hoops: 9 states, K = 45, 100 Euler sub-steps per step: 4.1e9 evaluations for 100 iterations
    quad = load_task(ROOT / "specs" / "quad12_hoops" / "task.toml").dynamics()
    assert quad.evaluations_per_step == 100
    assert sample_iterations(cfg, 9, 45, quad.evaluations_per_step) == 256_000_000 // (9 * rows * 45 * 100) == 6
    assert load_task(PENDULUM).dynamics().evaluations_per_step == 4  # RK4, one sub-step
    assert load_task(ROOT / "specs" / "quad_landing" / "task.toml").dynamics().evaluations_per_step == 1  # an update
    assert sample_iterations(cfg, 1, 10, 8) == min(cfg.sample_steps, 256_000_000 // (rows * 10 * 8))
    task = load_task(DI)
    tight = cfg.model_copy(update={"plan_steps": 0, "sample_budget": 3 * rows * task.steps})
    p = _problem(task, tight)
    plan(p, torch.Generator().manual_seed(1), search=False)  # sets the objective's margin
    assert sample(p, torch.Generator().manual_seed(2))[2]["steps"] <= 3
    # a budget below one iteration: no search at all
    none = cfg.model_copy(update={"plan_steps": 0, "sample_budget": rows * task.steps - 1})
    assert "sample" not in plan(_problem(task, none), torch.Generator().manual_seed(1))[3]
