"""What `stlsynth train` tells the user when training is stuck (issue 17): the time limit, the
validation flag, one progress line per stall or vanished-gradient event, and which iterate the
checkpoint holds."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from .cli_util import dubins10_with_paper_weights, history, invoke
from stlsynth.train.events import Events
from stlsynth.train.history import Record

ROOT = Path(__file__).resolve().parents[1]
DUBINS10 = ROOT / "specs" / "dubins_10" / "task.toml"
DI = ROOT / "tests" / "data" / "double_integrator" / "task.toml"
SLOW = ["--set", "train.lr=1e-9"]  # dubins_10 at this lr does not satisfy for many iterations
NO_WARM = ["--set", "train.warm_start.when=never"]  # the stall actions themselves, not the first stall's warm start


def _train(out, task=DUBINS10, *flags):
    return invoke("train", task, "--out", out, "--engine", "torch", *flags)


def _report(out) -> dict:
    return json.loads((Path(out) / "report.json").read_text())


def _strip(h):
    return [{k: v for k, v in r.items() if k != "elapsed_s"} for r in h]


# ------------------------------------------------------------------ --time-limit

def test_time_limit_stops_after_the_iteration_in_progress_with_everything_written(tmp_path):
    out = tmp_path / "run"
    r = _train(out, DUBINS10, "--time-limit", "0.001", "--json", *SLOW)
    assert r.exit_code == 2, r.stderr
    s = json.loads(r.stdout)
    assert s["stop_reason"] == "time_limit" and not s["satisfied"] and s["iterations"] == 1
    assert "stopped at the time limit (0.001 s) after iteration 1" in r.stderr
    for f in ("controller.pt", "history.jsonl", "report.json", "report.md", "learning_curve.png", "signals.png"):
        assert (out / f).stat().st_size > 0, f
    report = _report(out)
    assert report["stop_reason"] == "time_limit" and report["time_limit_s"] == 0.001
    assert len(history(out)) == 1
    assert "stopped at the time limit" in (out / "report.md").read_text()


def test_a_time_limited_run_resumes_exactly(tmp_path):
    assert _train(tmp_path / "straight", DUBINS10, "--quiet", "--max-iterations", "4", *SLOW).exit_code == 2
    assert _train(tmp_path / "split", DUBINS10, "--quiet", "--max-iterations", "4", "--time-limit", "0.001",
                  *SLOW).exit_code == 2
    assert len(history(tmp_path / "split")) == 1
    r = invoke("train", DUBINS10, "--out", tmp_path / "split", "--resume", "--time-limit", "600", "--json",
               "--engine", "torch")
    assert r.exit_code == 2, r.stderr
    assert json.loads(r.stdout)["stop_reason"] == "max_iterations"
    assert _strip(history(tmp_path / "straight")) == _strip(history(tmp_path / "split"))


def test_a_run_that_satisfies_before_the_limit_ends_normally(tmp_path):
    r = _train(tmp_path / "run", DUBINS10, "--time-limit", "600", "--json")
    assert r.exit_code == 0, r.stderr
    assert json.loads(r.stdout)["stop_reason"] == "satisfied" and "time limit" not in r.stderr


def test_the_task_file_key_and_bad_values(tmp_path):
    r = _train(tmp_path / "key", DUBINS10, "--json", "--set", "train.stop.time_limit=0.001", *SLOW)
    assert r.exit_code == 2 and json.loads(r.stdout)["stop_reason"] == "time_limit"
    assert _report(tmp_path / "key")["settings"]["stop"]["time_limit"] == 0.001
    for bad in ("0", "-1", "nan", "inf"):
        r = _train(tmp_path / "bad", DUBINS10, "--time-limit", bad)
        assert r.exit_code == 1 and "--time-limit must be a positive number" in r.stderr, bad
    r = _train(tmp_path / "cap", DUBINS10, "--max-iterations", "2", "--json", *SLOW)
    assert json.loads(r.stdout)["stop_reason"] == "max_iterations"


def test_time_limit_bounds_a_portfolio(tmp_path):
    """Two attempts on one worker: the first stops at the limit, the second never starts."""
    r = _train(tmp_path, DUBINS10, "--restarts", "2", "--workers", "1", "--time-limit", "0.001", "--json", *SLOW)
    assert r.exit_code == 2, r.stderr
    assert json.loads(r.stdout)["stop_reason"] == "time_limit" and "stopped at the time limit" in r.stderr
    attempts = _report(tmp_path)["portfolio"]["attempts"]
    assert attempts[0]["stop_reason"] == "time_limit" and attempts[1].get("skipped")


# ------------------------------------------------------------------ --validate

def test_validate_flag_reaches_the_report_and_json(tmp_path):
    r = _train(tmp_path / "v", DUBINS10, "--validate", "4", "--json", "--max-iterations", "2", *SLOW)
    assert r.exit_code == 2, r.stderr
    s = json.loads(r.stdout)
    report = _report(tmp_path / "v")
    assert report["settings"]["validate"] == 4
    assert s["validation_rate"] == report["validation_rate"] and s["validation_rate"] in (0.0, 0.25, 0.5, 0.75, 1.0)
    r = _train(tmp_path / "none", DUBINS10, "--json", "--max-iterations", "1", *SLOW)
    assert json.loads(r.stdout)["validation_rate"] is None
    # the flag overrides the task file's key
    r = _train(tmp_path / "off", DUBINS10, "--json", "--max-iterations", "1", "--set", "train.validate=4",
               "--validate", "0", *SLOW)
    assert json.loads(r.stdout)["validation_rate"] is None
    r = _train(tmp_path / "bad", DUBINS10, "--validate", "-1")
    assert r.exit_code == 1 and "--validate must be >= 0" in r.stderr


def test_validate_auto_checks_a_box_and_not_a_point():
    """`[train] validate = "auto"` (the default): 100 states for a box, none for a point, none
    under --faithful; an explicit value wins."""
    from stlsynth.config import AUTO_VALIDATE
    from stlsynth.task import load_task
    box, point = ROOT / "specs" / "zoo" / "corridor" / "task.toml", ROOT / "specs" / "zoo" / "key_door" / "task.toml"
    assert load_task(box).config.train.validate_n == AUTO_VALIDATE == 100
    assert load_task(point).config.train.validate_n == 0
    assert load_task(box, overrides={"train": {"faithful": True}}).config.train.validate_n == 0
    assert load_task(box, overrides={"train": {"validate": 0}}).config.train.validate_n == 0
    assert load_task(point, overrides={"train": {"validate": 7}}).config.train.validate_n == 7
    per_agent = load_task(ROOT / "specs" / "zoo" / "two_agent_swap" / "task.toml")
    assert per_agent.config.initial.has_extent is False


def test_a_box_task_with_the_defaults_reports_its_validation(tmp_path):
    task = ROOT / "specs" / "zoo" / "either_or" / "task.toml"
    s = json.loads(_train(tmp_path / "run", task, "--json", "--max-iterations", "60").stdout)
    assert _report(tmp_path / "run")["settings"]["validate"] == 100
    assert s["validation_rate"] is not None and (s["validation_rate"] == 1.0) == s["satisfied"]


def test_validation_states_keep_training_going(tmp_path):
    """Trained from the centre of its box alone (and --validate 0), short_reach_box satisfies at
    iteration 6; with --validate the run goes on from the worst validation state, says how many satisfy, and at the
    cap does not call the training states' success a stop (the validation states fail)."""
    task, centre = ROOT / "specs" / "zoo" / "short_reach_box" / "task.toml", ["--set", "initial.train_samples=center"]
    plain = json.loads(_train(tmp_path / "plain", task, "--json", "--max-iterations", "8", "--validate", "0",
                              *centre).stdout)
    assert plain["satisfied"] and plain["iterations"] < 8 and plain["stop_reason"] == "satisfied"
    s = json.loads(_train(tmp_path / "val", task, "--json", "--validate", "20", "--max-iterations", "8",
                          *centre).stdout)
    checked = [h["validation_rate"] for h in history(tmp_path / "val") if "validation_rate" in h]
    assert s["iterations"] == 8 and checked and max(checked) < 1.0
    assert s["validation_rate"] is not None and s["validation_rate"] < 1.0
    assert s["stop_reason"] == "max_iterations" and s["satisfied"] is False  # not while validation states fail


# ------------------------------------------------------------------ progress events

def test_stall_escapes_and_restarts_get_one_line_each(tmp_path):
    for action, says in (("escape", "soft smooth phase (b = "), ("restart", "back to the best iterate")):
        out = tmp_path / action
        r = _train(out, DUBINS10, "--quiet", "--max-iterations", "9", "--set", "train.stall.iterations=3",
                   "--set", f"train.stall.action={action}", *SLOW, *NO_WARM)
        assert r.exit_code == 2, r.stderr
        events = [line for line in r.stderr.splitlines() if "stall:" in line]
        stalled = [h["iteration"] for h in history(out) if h.get("escape") or h.get("restart")]
        assert stalled == [4, 7]
        assert [line.split(":")[0] for line in events] == ["iteration 4", "iteration 7"]
        assert all("no improvement of the robustness for 3 iterations" in e and says in e for e in events)


def test_a_stall_reinit_gets_its_line_and_the_best_iterate_is_kept(tmp_path):
    out = tmp_path / "reinit"
    r = _train(out, DUBINS10, "--quiet", "--max-iterations", "9", "--set", "train.stall.iterations=3",
               "--set", "train.stall.reinit=1", *SLOW, *NO_WARM)
    assert r.exit_code == 2, r.stderr
    h = history(out)
    assert [x["iteration"] for x in h if x.get("escape")] == [4] and [x["iteration"] for x in h if x.get("reinit")] == [7]
    assert [line.split(":")[0] for line in r.stderr.splitlines() if "stall:" in line] == ["iteration 4", "iteration 7"]
    assert "fresh random initial weights, draw 1" in r.stderr
    assert _report(out)["best_robustness"] >= max(x["robustness"] for x in h)  # (the cap evaluates the last update too)


def test_a_vanished_critical_gradient_is_said_once(tmp_path):
    r = _train(tmp_path / "di", DI, "--quiet", "--seed", "1", "--max-iterations", "10")
    assert r.exit_code == 0, r.stderr
    lines = [line for line in r.stderr.splitlines() if "critical gradient vanished" in line]
    assert len(lines) == 1 and lines[0].startswith("iteration 1:")
    assert "climbing the best critical predicate among the reachable states" in lines[0]


def test_events_faithful_runs_stay_silent(tmp_path):
    r = _train(tmp_path / "f", DI, "--quiet", "--seed", "1", "--max-iterations", "5", "--faithful")
    assert r.exit_code == 2 and "vanished" not in r.stderr and "stall" not in r.stderr


def _vanished(j: int, reachable=True, soft_b=None) -> Record:
    return Record(iteration=j, robustness=-1.0, worst_sample=0, zero_gradient=True,
                  reachable=True if reachable else None, soft_b=soft_b, method="smooth" if soft_b else "critical")


def test_a_recurring_event_is_summarised_not_repeated():
    ev = Events(stall_iterations=200, every=50)
    said = {j: ev.lines(_vanished(j)) for j in range(1, 121)}
    shown = {j: lines for j, lines in said.items() if lines}
    assert list(shown) == [1, 51, 101]
    assert "50 times since iteration 1" in shown[51][0]
    soft = ev.lines(_vanished(121, reachable=False, soft_b=0.25))  # another kind: its own first line
    assert len(soft) == 1 and "no reachable one has a gradient -> soft smooth phase (b = 0.25)" in soft[0]


def test_stall_lines_name_the_window_the_best_and_the_action():
    ev = Events(stall_iterations=200)
    rec = Record(iteration=412, robustness=-2.08, worst_sample=0, escape=True, soft_b=0.31, method="smooth")
    assert ev.lines(rec, best=-2.0) == [
        "iteration 412: stall: no improvement of the robustness for 200 iterations (best -2) -> soft smooth "
        "phase (b = 0.31) this iteration, unguarded (stall escape)"]
    back = Record(iteration=612, robustness=-6.0, worst_sample=0, escape=True, from_best=True, soft_b=0.31,
                  method="smooth")
    assert ev.lines(back, best=-0.3) == [
        "iteration 612: stall: no improvement of the robustness for 200 iterations (best -0.3) -> soft smooth "
        "phase (b = 0.31) from the best iterate (fresh Adam moments) this iteration, unguarded (stall escape)"]
    done = Record(iteration=461, robustness=-0.395, worst_sample=0, warm_start=0.1086, method="done")
    assert ev.lines(done, best=-0.2) == [
        "iteration 461: stall: no improvement of the robustness for 200 iterations (best -0.2) -> warm start "
        "(plan, imitate, climb): its weights satisfy the spec, robustness 0.1086; training stops"]
    assert ev.lines(Record(iteration=3, robustness=0.0, worst_sample=0, method="critical")) == []


# ------------------------------------------------------------------ the checkpoint's iterate

def test_summary_says_the_checkpoint_holds_the_best_iterate(tmp_path):
    """Algorithm 2 at a large lr: the robustness falls after iteration 2, so the checkpoint (the
    best iterate) is not the last iteration's, and the summary says so."""
    out = tmp_path / "std"
    task = dubins10_with_paper_weights(tmp_path / "task")  # from the paper's initial guess
    r = _train(out, task, "--max-iterations", "6", "--algorithm", "standard", "--set", "train.lr=0.05")
    assert r.exit_code == 2, r.stderr
    hist = [h["robustness"] for h in history(out)]
    best = max(range(len(hist)), key=hist.__getitem__) + 1
    assert best < len(hist)  # the premise: the best iterate is an earlier one
    c = _report(out)["checkpoint"]
    assert c == {"iterate": "best", "iteration": best, "robustness": pytest.approx(hist[best - 1], abs=1e-12)}
    line = f"checkpoint: best iterate, iteration {best}, robustness {hist[best - 1]:.6g} (last iteration, 6: "
    assert line in (out / "report.md").read_text()
    assert line in " ".join(r.stderr.split())  # rich may wrap the line


def test_a_satisfying_run_reports_its_last_iterate(tmp_path):
    r = _train(tmp_path / "ok", DUBINS10, "--json")
    assert r.exit_code == 0
    s = json.loads(r.stdout)
    assert _report(tmp_path / "ok")["checkpoint"] == {"iterate": "last", "iteration": s["iterations"],
                                                      "robustness": s["robustness"]}


def test_the_live_bar_prints_event_lines_above_it():
    """With a terminal the event line goes through the bar's console (above the live bar)."""
    import io
    from types import SimpleNamespace

    from rich.console import Console

    from stlsynth.task import load_task
    from stlsynth.train.progress import Progress
    task = load_task(DUBINS10)
    p = Progress()
    buf = io.StringIO()
    p.console = Console(file=buf, force_terminal=True, width=200, highlight=False, color_system=None)
    p.quiet = False
    state = SimpleNamespace(iteration=0, best_robustness=-1.5)
    with p:
        p.start(task, task.config.train, state, "torch")
        p.update(Record(iteration=7, robustness=-1.6, worst_sample=0, restart=True, method="critical",
                        updates={"waypoint": 0, "critical": 7, "smooth": 0}), state)
    assert "iteration 7: stall: no improvement of the robustness for 200 iterations (best -1.5) -> back to the " \
           "best iterate" in buf.getvalue()


def test_portfolio_log_names_the_attempt(capsys):
    from stlsynth.train.progress import PortfolioProgress
    with PortfolioProgress(2, 100, quiet=True, stall_iterations=50) as prog:
        prog.update(1, Record(iteration=51, robustness=-1.0, worst_sample=0, escape=True, soft_b=0.5, method="smooth"))
        prog.update(0, Record(iteration=3, robustness=0.1, worst_sample=0, method="done"))
    err = capsys.readouterr().err.splitlines()
    assert err[0].startswith("attempt 1: iteration 51: stall: no improvement of the robustness for 50 iterations")
    assert "attempt 0: satisfied at iteration 3; the other attempts stop" in err
