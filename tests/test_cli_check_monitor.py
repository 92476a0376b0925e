"""Tests of `stlsynth check` and `stlsynth monitor`.

Most invocations go through typer's CliRunner (in process, stdout and stderr captured
separately); a few run the real console script / `python -m stlsynth.cli` in a subprocess to
check the entry points, the absence of tracebacks and that `check` never imports torch.
"""

from __future__ import annotations

import json
import math
import re
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from .cli_util import invoke
from stlsynth.spec import load_spec, parse_formula
from stlsynth.spec.rewrite import evaluation_form

DATA = Path(__file__).with_name("data")
EXAMPLE = DATA / "example.stl"
MONITOR = DATA / "monitor.stl"
OK_CSV = DATA / "ok.csv"              # robustness 0.2: `y >= 0.5` (line 4) at step 1
VIOLATED_CSV = DATA / "violated.csv"  # robustness -0.5: `x > 1` (line 3) at step 1
STLSYNTH = Path(sys.executable).with_name("stlsynth")

CHECK_KEYS = {"file", "params", "definitions", "formula", "nnf", "horizon", "signals", "predicates",
              "warnings", "compact"}
SINGLE_KEYS = {"robustness", "satisfied", "horizon", "semantics"}
BATCH_KEYS = {"semantics", "horizon", "results", "min_robustness", "satisfied"}





def ok_json(*args) -> dict:
    result = invoke(*args, "--json")
    assert result.exit_code == 0, result.stderr
    lines = result.stdout.strip().splitlines()
    assert len(lines) == 1, result.stdout  # exactly one JSON object
    return json.loads(lines[0])


def fails(*args) -> str:
    """The command must fail with exit code 1, print nothing on stdout, and return stderr."""
    result = invoke(*args)
    assert result.exit_code == 1, (result.stdout, result.stderr)
    assert result.stdout == ""
    assert "Traceback" not in result.stderr
    assert result.stderr.strip(), "no error message"
    return result.stderr


def one_line_error(*args) -> str:
    err = fails(*args).strip()
    assert len(err.splitlines()) == 1, err
    assert ": error: " in err
    return err


def run_subprocess(*args, module: bool = True):
    cmd = ([sys.executable, "-m", "stlsynth.cli"] if module else [str(STLSYNTH)]) + [str(a) for a in args]
    return subprocess.run(cmd, capture_output=True, text=True, timeout=180)


# ================================================================================= check

def test_check_json_example():
    out = ok_json("check", EXAMPLE)
    assert set(out) == CHECK_KEYS
    assert out["file"] == str(EXAMPLE)
    assert out["params"] == {"K": 1000.0}
    assert out["horizon"] == 1000
    assert out["signals"] == ["x", "y"]
    assert out["warnings"] == []
    assert [(d["name"], d["kind"], d["line"]) for d in out["definitions"]] == [
        ("K", "param", 2), ("goal", "formula", 3), ("obstacle", "formula", 4)]
    assert out["definitions"][0]["text"] == "1000"
    assert all(set(d) == {"name", "kind", "line", "text"} for d in out["definitions"])
    spec = load_spec(EXAMPLE)
    # `formula` and `nnf` are spec text that parses back to the formula and its normal form
    assert parse_formula(out["formula"]) == spec.formula
    assert parse_formula(out["nnf"]) == evaluation_form(spec.formula)
    assert "not" not in out["nnf"]
    preds = out["predicates"]
    assert [q["id"] for q in preds] == list(range(8))
    assert [q["line"] for q in preds] == [3, 3, 3, 3, 4, 4, 4, 4]
    assert [q["text"] for q in preds] == ["x >= 87.5", "x <= 92.5", "y >= 87.5", "y <= 92.5",
                                         "x < 30", "x > 70", "y < 30", "y > 70"]


def test_check_param_override():
    out = ok_json("check", EXAMPLE, "--param", "K=500")
    assert out["params"] == {"K": 500.0}
    assert out["horizon"] == 500
    assert out["formula"].startswith("eventually[450, 500] ")
    assert out["definitions"][0]["text"] == "500"


def test_check_repeated_param_overrides(tmp_path):
    spec = tmp_path / "two.stl"
    spec.write_text("param a = 1\nparam b = 2\nalways[a, b] x > 0\n")
    out = ok_json("check", spec, "--param", "a=3", "--param", "b=7")
    assert out["params"] == {"a": 3.0, "b": 7.0}
    assert out["horizon"] == 7


def test_check_expression_definition_text(tmp_path):
    spec = tmp_path / "expr.stl"
    spec.write_text("signal x\nlet e = x * 2 + 1\ne > 0\n")
    out = ok_json("check", spec)
    assert [(d["name"], d["kind"], d["text"]) for d in out["definitions"]] == [
        ("x", "signal", ""), ("e", "expression", "x * 2 + 1")]


def test_check_unknown_param():
    err = fails("check", EXAMPLE, "--param", "Q=1")
    first = err.splitlines()[0]
    assert first.startswith(str(EXAMPLE))
    assert "error: unknown parameter `Q`" in first


@pytest.mark.parametrize("item", ["K", "K=abc", "=5", "K=", "K:5"])
def test_check_malformed_param(item):
    err = one_line_error("check", EXAMPLE, "--param", item)
    assert "--param" in err


@pytest.mark.parametrize("value", ["nan", "inf", "1e400"])
def test_check_rejects_non_finite_param_override(tmp_path, value):
    spec = tmp_path / "k.stl"
    spec.write_text("param K = 3\nalways[0, 2] x > K\n")
    assert "K" in one_line_error("check", spec, "--param", f"K={value}")


def test_non_finite_param_override_in_a_bound_is_an_error(tmp_path):
    spec = tmp_path / "k.stl"
    spec.write_text("param K = 3\nalways[0, K] x > 0\n")
    err = fails("check", spec, "--param", "K=inf").splitlines()
    assert err[0].startswith("stlsynth: error: --param")  # rejected before the spec is read


def test_check_signals_option():
    assert ok_json("check", EXAMPLE, "--signals", "x,y")["signals"] == ["x", "y"]
    assert ok_json("check", EXAMPLE, "--signals", " y , x ")["signals"] == ["x", "y"]
    err = fails("check", EXAMPLE, "--signals", "x").splitlines()
    line3 = EXAMPLE.read_text().splitlines()[2]
    col = line3.index("y in") + 1
    assert err[0].startswith(f"{EXAMPLE}:3:{col}: error: unknown name `y`")
    assert err[1] == "    " + line3
    assert err[2] == "    " + " " * (col - 1) + "^"


def test_check_human_output():
    result = invoke("check", EXAMPLE)
    assert result.exit_code == 0, result.stderr
    assert f"{EXAMPLE}: ok" in result.stdout
    assert "horizon: 1000" in result.stdout
    assert "signals: x, y" in result.stdout
    assert "x >= 87.5" in result.stdout
    assert result.stderr == ""


def test_check_warning_on_stderr():
    result = invoke("check", DATA / "warn.stl")
    assert result.exit_code == 0
    lines = result.stderr.strip().splitlines()
    assert len(lines) == 1
    assert lines[0].startswith(f"{DATA / 'warn.stl'}:3:1: warning: ")
    assert "`and`" in lines[0]


def test_check_warning_in_json():
    result = invoke("check", DATA / "warn.stl", "--json")
    assert result.exit_code == 0
    out = json.loads(result.stdout)
    assert len(out["warnings"]) == 1
    assert out["warnings"][0].startswith(f"{DATA / 'warn.stl'}:3:1: warning: ")


def test_check_no_warning_when_parenthesised(tmp_path):
    spec = tmp_path / "p.stl"
    spec.write_text("always[0, 5] (a > 0) and b > 0\n")
    result = invoke("check", spec)
    assert result.exit_code == 0
    assert "warning" not in result.stderr
    assert ok_json("check", spec)["warnings"] == []


def test_check_error_file_fixture():
    text = (DATA / "syntax_error.stl").read_text().splitlines()
    err = fails("check", DATA / "syntax_error.stl").rstrip("\n").splitlines()
    assert err[0].startswith(f"{DATA / 'syntax_error.stl'}:3:5: error: `==` is not supported")
    assert err[1:] == ["    " + text[2], "    " + " " * 4 + "^"]


SPEC_ERRORS = [
    # (spec text, line, col, message fragment)
    ("param K = 10\nalways[0, K] x > 0 and\n", 2, 23, "syntax error"),
    ("x > 0\ny > 0\n", 2, 1, "syntax error"),
    ("signal x\nx > 0 and speed > 1\n", 2, 11, "unknown name `speed`"),
    ("let g = g and x > 0\ng\n", 1, 9, "recursive definition"),
    ("let a = b > 0\nlet b = x > 0\na\n", 1, 9, "used before its definition on line 2"),
    ("always[0 x > 0\n", 1, 10, "syntax error"),
    ("param K = 2.5\nalways[0, K] x > 0\n", 2, 11, "not an integer"),
    ("always[-2, 3] x > 0\n", 1, 8, "negative"),
    ("eventually[4, 3] x > 0\n", 1, 11, "empty interval [4, 3]"),
    ("# equality\nx == 1\n", 2, 3, "`==` is not supported"),
    ("x > 0 and foo(y) < 1\n", 1, 11, "unknown function `foo`"),
    ("x > 0 and max(y) < 1\n", 1, 11, "`max` takes at least 2"),
    ("let e = x - 1\nalways[0, 2] e\n", 2, 14, "`e` is an expression, not a formula"),
    ("always[0, 2] x\n", 1, 14, "`x` is a signal, not a formula"),
    ("param K = 1\nparam K = 2\nx > K\n", 2, 7, "already defined on line 1"),
]


@pytest.mark.parametrize("text, line, col, fragment", SPEC_ERRORS)
def test_check_spec_errors_are_located(tmp_path, text, line, col, fragment):
    spec = tmp_path / "bad.stl"
    spec.write_text(text)
    err = fails("check", spec).rstrip("\n").splitlines()
    assert len(err) == 3, err
    assert err[0].startswith(f"{spec}:{line}:{col}: error: "), err[0]
    assert fragment in err[0]
    assert err[1] == "    " + text.splitlines()[line - 1]
    assert err[2] == "    " + " " * (col - 1) + "^"
    # the JSON flag does not change how errors are reported
    assert fails("check", spec, "--json").rstrip("\n").splitlines() == err


def test_check_missing_spec_file(tmp_path):
    err = one_line_error("check", tmp_path / "missing.stl")
    assert err == f"{tmp_path / 'missing.stl'}: error: no such file"


def test_check_unreadable_spec_file(tmp_path):
    spec = tmp_path / "bin.stl"
    spec.write_bytes(b"\xff\xfe\x00 x > 0")
    assert "cannot read spec" in one_line_error("check", spec)
    assert "cannot read spec" in one_line_error("check", tmp_path)  # a directory


def test_check_does_not_import_torch():
    code = (
        "import sys\n"
        "from stlsynth.cli import app\n"
        "def run(args):\n"
        "    try:\n"
        "        app(args, standalone_mode=False)\n"
        "    except SystemExit:\n"
        "        pass\n"
        f"run(['check', {str(EXAMPLE)!r}, '--json'])\n"
        f"run(['check', {str(EXAMPLE)!r}])\n"
        f"run(['check', {str(DATA / 'syntax_error.stl')!r}])\n"
        "assert 'torch' not in sys.modules, 'stlsynth check imported torch'\n"
        "print('NO-TORCH')\n"
    )
    proc = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)
    assert proc.returncode == 0, proc.stderr
    assert "NO-TORCH" in proc.stdout


def test_check_via_python_m_subprocess():
    proc = run_subprocess("check", EXAMPLE, "--json", "--param", "K=500")
    assert proc.returncode == 0, proc.stderr
    out = json.loads(proc.stdout)
    assert out["horizon"] == 500


def test_check_console_script_error_subprocess():
    assert STLSYNTH.exists()
    proc = run_subprocess("check", DATA / "syntax_error.stl", module=False)
    assert proc.returncode == 1
    assert proc.stdout == ""
    assert "Traceback" not in proc.stderr
    assert proc.stderr.startswith(f"{DATA / 'syntax_error.stl'}:3:5: error: ")


def test_version():
    result = invoke("--version")
    assert result.exit_code == 0
    assert result.stdout.startswith("stlsynth ")


# =============================================================================== monitor

def test_monitor_json_satisfied():
    out = ok_json("monitor", MONITOR, OK_CSV)
    assert set(out) == SINGLE_KEYS
    assert out["robustness"] == pytest.approx(0.2)
    assert out["satisfied"] is True
    assert out["horizon"] == 2
    assert out["semantics"] == "exact"


def test_monitor_json_violated():
    out = ok_json("monitor", MONITOR, VIOLATED_CSV)
    assert set(out) == SINGLE_KEYS
    assert out["robustness"] == pytest.approx(-0.5)
    assert out["satisfied"] is False


def _strict(text: str):
    def reject(token):
        raise ValueError(f"non-standard JSON token {token}")
    return json.loads(text, parse_constant=reject)


# Regression: a spec that folds to `true` printed `"robustness": Infinity` (not strict JSON).
@pytest.mark.parametrize("formula,word", [("x > 0 or true", "inf"), ("x > 0 and false", "-inf")])
def test_monitor_json_is_strict_for_folded_specs(tmp_path, formula, word):
    spec = tmp_path / "folded.stl"
    spec.write_text(formula + "\n")
    result = invoke("monitor", spec, OK_CSV, "--json", "--critical")
    assert result.exit_code == 0, result.stderr
    out = _strict(result.stdout)
    assert out["robustness"] == word and float(out["robustness"]) == float(word)
    assert out["satisfied"] is (word == "inf")
    assert out["critical"]["predicate"] == ("true" if word == "inf" else "false")


def test_monitor_critical():
    out = ok_json("monitor", MONITOR, VIOLATED_CSV, "--critical")
    assert set(out) == SINGLE_KEYS | {"critical"}
    assert out["critical"] == {"time": 1, "value": pytest.approx(-0.5), "predicate": "x > 1", "line": 3}
    out = ok_json("monitor", MONITOR, OK_CSV, "--critical")
    assert out["critical"] == {"time": 1, "value": pytest.approx(0.2), "predicate": "y >= 0.5", "line": 4}
    assert out["critical"]["value"] == out["robustness"]


def test_monitor_critical_reports_negated_predicate_in_user_terms(tmp_path):
    spec = tmp_path / "avoid.stl"
    spec.write_text("# stay out of [3, 7]\nalways[0, 2] not (x in [3, 7])\n")
    trace = tmp_path / "t.csv"
    trace.write_text("x\n0\n4\n10\n")
    out = ok_json("monitor", spec, trace, "--critical")
    assert out["robustness"] == pytest.approx(-1.0)
    assert out["critical"]["time"] == 1
    assert out["critical"]["predicate"] == "x < 3"
    assert out["critical"]["line"] == 2


def test_monitor_human_output():
    result = invoke("monitor", MONITOR, VIOLATED_CSV, "--critical")
    assert result.exit_code == 0
    assert "robustness -0.5" in result.stdout
    assert "violated" in result.stdout
    assert "x > 1" in result.stdout and "step 1" in result.stdout
    result = invoke("monitor", MONITOR, OK_CSV)
    assert result.exit_code == 0
    assert "satisfied" in result.stdout


def _smooth_ok_csv(semantics: str, b: float) -> float:
    """ok.csv's smooth robustness, by hand: always[0,2] x > 1 and eventually[0,2] y >= 0.5 over
    x = 3, 2, 5 and y = 0, 0.7, 0.  Both flavours meet by -log sum e^{-b v} / b (associative, so
    the and of the always's three steps and the eventually is one n-ary meet); eventually joins
    by log sum e^{b v} / b (logsumexp) or by LB4TL's smax(a, c) = c + (a - c) sigmoid(b (a - c))
    as a balanced tree, (step 0 with step 1) with step 2."""
    def meet(v):
        return -float(np.logaddexp.reduce(-b * np.asarray(v))) / b

    def smax(a, c):
        return c + (a - c) / (1 + math.exp(-b * (a - c)))

    y = [-0.5, 0.2, -0.5]  # y - 0.5
    ev = (float(np.logaddexp.reduce(b * np.asarray(y))) / b if semantics == "logsumexp"
          else smax(smax(y[0], y[1]), y[2]))
    return meet([2.0, 1.0, 4.0, ev])  # x - 1


@pytest.mark.parametrize("semantics", ["lb4tl", "logsumexp"])
def test_monitor_smooth_semantics(semantics):
    exact = ok_json("monitor", MONITOR, OK_CSV)["robustness"]
    out = ok_json("monitor", MONITOR, OK_CSV, "--semantics", semantics)
    assert set(out) == SINGLE_KEYS | {"b"}
    assert out["semantics"] == semantics
    assert out["b"] == 15.0
    assert out["robustness"] == pytest.approx(_smooth_ok_csv(semantics, 15.0), abs=1e-12)
    out3 = ok_json("monitor", MONITOR, OK_CSV, "--semantics", semantics, "--b", "3")
    assert out3["b"] == 3.0
    assert out3["robustness"] == pytest.approx(_smooth_ok_csv(semantics, 3.0), abs=1e-12)
    # the two flavours differ visibly at b = 3 (0.0213 vs 0.2357), so neither stands in for the other
    assert abs(out3["robustness"] - exact) > 0.01
    if semantics == "lb4tl":  # a lower bound of the exact robustness
        assert out["robustness"] <= exact + 1e-12
        assert out3["robustness"] <= exact + 1e-12


def test_monitor_dtype():
    r64 = ok_json("monitor", MONITOR, OK_CSV, "--dtype", "float64")["robustness"]
    r32 = ok_json("monitor", MONITOR, OK_CSV, "--dtype", "float32")["robustness"]
    assert r64 == pytest.approx(0.2, abs=1e-12)
    assert r32 == pytest.approx(0.2, abs=1e-6)


def test_monitor_param_override():
    # with H = 0 only step 0 of `x > 1` counts: min(3 - 1, 0.9 - 0.5) = 0.4
    out = ok_json("monitor", MONITOR, VIOLATED_CSV, "--param", "H=0")
    assert out["robustness"] == pytest.approx(0.4)
    assert out["satisfied"] is True


def test_monitor_issue_example_against_numpy(tmp_path):
    K = 20
    steps = K + 1
    t = np.arange(steps)
    # x moves right first (below the obstacle), then y moves up into the goal region
    x = np.minimum(t * 0.2, 1.8)
    y = np.where(t > 9, np.minimum((t - 9) * 0.2, 1.8), 0.0)
    trace = tmp_path / "path.csv"
    trace.write_text("k,x,y\n" + "".join(f"{k},{float(a)!r},{float(b)!r}\n" for k, a, b in zip(t, x, y)))
    goal = np.minimum.reduce([x - 0.0875 * K, 0.0925 * K - x, y - 0.0875 * K, 0.0925 * K - y])
    free = np.maximum.reduce([0.03 * K - x, x - 0.07 * K, 0.03 * K - y, y - 0.07 * K])
    expected = min(goal[18:21].max(), free[0:21].min())
    out = ok_json("monitor", EXAMPLE, trace, "--param", f"K={K}")
    assert out["horizon"] == K
    assert out["robustness"] == pytest.approx(expected, abs=1e-12)
    assert out["satisfied"] == (expected > 0)


def test_monitor_time_columns_accepted(tmp_path):
    for col, values in [("time", ["0", "1", "2"]), ("k", ["0.0", "1.0", "2e0"])]:
        trace = tmp_path / f"{col}.csv"
        trace.write_text(f"y,{col},x\n" + "".join(f"{yv},{tv},{xv}\n" for yv, tv, xv in
                                                 zip([0, 0.7, 0], values, [3, 2, 5])))
        assert ok_json("monitor", MONITOR, trace)["robustness"] == pytest.approx(0.2)


def test_monitor_longer_trace_and_blank_lines(tmp_path):
    trace = tmp_path / "long.csv"
    trace.write_text("x, y\n\n3, 0\n2, 0.7\n\n5, 0\n7, 0\n")
    assert ok_json("monitor", MONITOR, trace)["robustness"] == pytest.approx(0.2)


# ------------------------------------------------------------------------------- batches

def _check_batch(out, names, robs, semantics="exact"):
    assert BATCH_KEYS <= set(out)
    if semantics == "exact":
        assert set(out) == BATCH_KEYS
    assert out["semantics"] == semantics
    assert out["horizon"] == 2
    assert [r["trace"] for r in out["results"]] == names
    assert [r["robustness"] for r in out["results"]] == pytest.approx(robs)
    assert [r["satisfied"] for r in out["results"]] == [r > 0 for r in robs]
    assert out["min_robustness"] == pytest.approx(min(robs))
    # "satisfied" of a batch is the number of satisfying traces (README), never a bool
    assert type(out["satisfied"]) is int and out["satisfied"] == sum(r > 0 for r in robs)


def test_monitor_directory_of_csvs():
    out = ok_json("monitor", MONITOR, DATA / "batch")
    _check_batch(out, ["a_ok.csv", "b_violated.csv"], [0.2, -0.5])


def test_monitor_directory_with_critical():
    out = ok_json("monitor", MONITOR, DATA / "batch", "--critical")
    crit = [r["critical"] for r in out["results"]]
    assert crit[0] == {"time": 1, "value": pytest.approx(0.2), "predicate": "y >= 0.5", "line": 4}
    assert crit[1] == {"time": 1, "value": pytest.approx(-0.5), "predicate": "x > 1", "line": 3}


def test_monitor_directory_human_output():
    result = invoke("monitor", MONITOR, DATA / "batch")
    assert result.exit_code == 0
    assert "a_ok.csv" in result.stdout and "b_violated.csv" in result.stdout
    assert "1/2" in result.stdout


def test_monitor_directory_smooth_semantics():
    out = ok_json("monitor", MONITOR, DATA / "batch", "--semantics", "lb4tl")
    assert out["semantics"] == "lb4tl"
    assert len(out["results"]) == 2


def _npz(path, traces, signals=("x", "y"), **extra):
    np.savez(path, traces=np.asarray(traces, dtype=float), signals=np.array(signals), **extra)
    return path


OK_ROWS = [[3, 0], [2, 0.7], [5, 0]]
BAD_ROWS = [[3, 0], [0.5, 0.9], [5, 0]]


def test_monitor_npz_batch(tmp_path):
    path = _npz(tmp_path / "b.npz", [OK_ROWS, BAD_ROWS])
    out = ok_json("monitor", MONITOR, path)
    _check_batch(out, [r["trace"] for r in out["results"]], [0.2, -0.5])
    assert len({r["trace"] for r in out["results"]}) == 2


def test_monitor_npz_batch_names_and_signal_order(tmp_path):
    swapped = [[[r[1], r[0]] for r in rows] for rows in (OK_ROWS, BAD_ROWS)]
    path = _npz(tmp_path / "b.npz", swapped, signals=("y", "x"), names=np.array(["first", "second"]))
    _check_batch(ok_json("monitor", MONITOR, path), ["first", "second"], [0.2, -0.5])


def test_monitor_npz_batch_of_one_keeps_batch_format(tmp_path):
    out = ok_json("monitor", MONITOR, _npz(tmp_path / "one.npz", [OK_ROWS]))
    assert set(out) == BATCH_KEYS


def test_monitor_directory_with_different_extra_columns():
    out = ok_json("monitor", MONITOR, DATA / "batch_extra")
    _check_batch(out, ["a_ok.csv", "b_violated.csv"], [0.2, -0.5])


def test_monitor_empty_npz_batch_is_a_clean_error(tmp_path):
    one_line_error("monitor", MONITOR, _npz(tmp_path / "empty.npz", np.zeros((0, 3, 2))), "--json")


def test_monitor_npy_content_in_npz_is_a_clean_error(tmp_path):
    path = tmp_path / "fake.npz"
    with open(path, "wb") as fh:
        np.save(fh, np.zeros((1, 3, 2)))
    one_line_error("monitor", MONITOR, path, "--json")


# ------------------------------------------------------------------------ bad trace input

def _write(tmp_path, name, content):
    path = tmp_path / name
    if isinstance(content, bytes):
        path.write_bytes(content)
    else:
        path.write_text(content)
    return path


CSV_ERRORS = [
    # (file name, content, line of the error or None, message pattern)
    ("nan.csv", "x,y\n1,2\nnan,3\n4,5\n", 3, r"finite.*`x`|`x`.*finite"),
    ("nan2.csv", "x,y\n1,2\n3,NaN\n4,5\n", 3, r"finite.*`y`|`y`.*finite"),
    ("inf.csv", "x,y\n1,2\n3,4\n-inf,5\n", 4, r"finite"),
    ("text.csv", "x,y\n1,2\nabc,3\n4,5\n", 3, r"non-numeric value `abc` in column `x`"),
    ("blank.csv", "x,y\n1,2\n3,\n4,5\n", 3, r"non-numeric|missing"),
    ("time.csv", "time,x,y\n0,1,2\n2,3,4\n3,4,5\n", 3, r"column `time` must read 0, 1, 2"),
    ("time_frac.csv", "time,x,y\n0,1,2\n0.5,3,4\n1,4,5\n", 3, r"column `time` must read 0, 1, 2"),
    ("k.csv", "k,x,y\n1,1,2\n2,3,4\n3,4,5\n", 2, r"column `k` must read 0, 1, 2"),
    ("ragged.csv", "x,y\n1,2\n3\n4,5\n", 3, r"expected 2 values, found 1"),
    ("dup.csv", "x,x,y\n1,1,2\n1,1,2\n1,1,2\n", 1, r"duplicate column `x`"),
    ("empty.csv", "", None, r"empty CSV"),
    ("binary.csv", b"\xff\xfe\x00\x01x,y\n", None, r"cannot read CSV"),
    ("missing_col.csv", "x,z\n1,2\n3,4\n5,6\n", None, r"no (signal|column) `y`"),
    ("short.csv", "x,y\n3,0\n2,1\n", None, r"at least 3 steps"),
    ("header_only.csv", "x,y\n", None, r"at least 3 steps"),
]


@pytest.mark.parametrize("name, content, line, pattern", CSV_ERRORS, ids=[c[0] for c in CSV_ERRORS])
def test_monitor_bad_csv(tmp_path, name, content, line, pattern):
    path = _write(tmp_path, name, content)
    err = one_line_error("monitor", MONITOR, path, "--json")
    where = re.escape(str(path)) + (rf":{line}(:\d+)?" if line is not None else "")
    assert re.match(where + ": error: ", err), err
    assert re.search(pattern, err), err


def test_monitor_missing_values_in_unused_columns_are_ignored(tmp_path):
    # extra columns are ignored, whatever they hold
    trace = _write(tmp_path, "extra.csv", "x,y,note\n3,0,\n2,0.7,nan\n5,0,inf\n")
    assert ok_json("monitor", MONITOR, trace)["robustness"] == pytest.approx(0.2)


def test_monitor_missing_files(tmp_path):
    assert one_line_error("monitor", MONITOR, tmp_path / "none.csv") == f"{tmp_path / 'none.csv'}: error: no such file"
    assert "no such file" in one_line_error("monitor", MONITOR, tmp_path / "none.npz", "--json")
    assert one_line_error("monitor", tmp_path / "none.stl", OK_CSV) == f"{tmp_path / 'none.stl'}: error: no such file"


def test_monitor_bad_directories(tmp_path):
    empty = tmp_path / "empty"
    empty.mkdir()
    assert "no .csv traces" in one_line_error("monitor", MONITOR, empty, "--json")
    mixed = tmp_path / "mixed"
    mixed.mkdir()
    _write(mixed, "a.csv", "x,y\n1,2\n3,4\n5,6\n")
    _write(mixed, "b.csv", "x,y\n1,2\n3,4\n5,6\n7,8\n")
    assert "same length" in one_line_error("monitor", MONITOR, mixed, "--json")
    bad = tmp_path / "bad"
    bad.mkdir()
    _write(bad, "a.csv", "x,y\n1,2\n3,4\n5,6\n")
    path = _write(bad, "b.csv", "x,y\n1,2\nnan,4\n5,6\n")
    assert re.match(re.escape(str(path)) + r":3(:\d+)?: error: ", one_line_error("monitor", MONITOR, bad))


def test_monitor_bad_npz(tmp_path):
    path = tmp_path / "noarrays.npz"
    np.savez(path, foo=np.zeros(3))
    assert "needs arrays `traces`" in one_line_error("monitor", MONITOR, path)
    path = _npz(tmp_path / "nan.npz", [[[np.nan, 0], [2, 0.7], [5, 0]]])
    err = one_line_error("monitor", MONITOR, path)
    assert str(path) in err and "finite" in err and "`x`" in err
    path = _npz(tmp_path / "shape.npz", np.zeros((2, 3, 3)))
    err = one_line_error("monitor", MONITOR, path)
    assert "`traces` must be [" in err and "(2, 3, 3)" in err
    path = _write(tmp_path, "garbage.npz", b"this is not a zip file")
    assert "cannot read .npz" in one_line_error("monitor", MONITOR, path)
    path = _npz(tmp_path / "short.npz", [OK_ROWS[:2], BAD_ROWS[:2]])
    assert "at least 3 steps" in one_line_error("monitor", MONITOR, path, "--json")


@pytest.mark.parametrize("option, fragment", [
    (["--dtype", "float16"], "--dtype must be float32 or float64"),
    (["--dtype", "int"], "--dtype"),
    (["--semantics", "smooth"], "--semantics must be"),
    (["--b", "0"], "--b must be positive"),
    (["--b", "-1"], "--b must be positive"),
    (["--param", "Q=1"], "unknown parameter `Q`"),
    (["--param", "H"], "--param expects NAME=NUMBER"),
])
def test_monitor_bad_options(option, fragment):
    assert fragment in one_line_error("monitor", MONITOR, OK_CSV, "--json", *option)


def test_monitor_spec_error_is_located(tmp_path):
    spec = _write(tmp_path, "bad.stl", "let g = x > 0\nalways[0, 2] g and y = 1\n")
    err = fails("monitor", spec, OK_CSV, "--json").rstrip("\n").splitlines()
    assert err[0].startswith(f"{spec}:2:22: error: syntax error")
    assert len(err) == 3


# ------------------------------------------------------------ real processes (torch: few)

def test_monitor_console_script_json_subprocess():
    proc = run_subprocess("monitor", MONITOR, OK_CSV, "--json", "--critical", module=False)
    assert proc.returncode == 0, proc.stderr
    out = json.loads(proc.stdout)  # the whole of stdout is one JSON object
    assert out["robustness"] == pytest.approx(0.2)
    assert out["satisfied"] is True
    assert out["critical"]["predicate"] == "y >= 0.5"


def test_monitor_python_m_errors_subprocess(tmp_path):
    # a trace error found before torch is imported, and one found after
    nan = _write(tmp_path, "nan.csv", "x,y\n1,2\nnan,3\n4,5\n")
    short = _write(tmp_path, "short.csv", "x,y\n1,2\n")
    for trace, pattern in [(nan, re.escape(str(nan)) + r":3(:\d+)?: error: "),
                           (short, re.escape(str(short)) + ": error: ")]:
        proc = run_subprocess("monitor", MONITOR, trace, "--json")
        assert proc.returncode == 1
        assert proc.stdout == ""
        assert "Traceback" not in proc.stderr
        assert re.match(pattern, proc.stderr), proc.stderr
        assert len(proc.stderr.strip().splitlines()) == 1
