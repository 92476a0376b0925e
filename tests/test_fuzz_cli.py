"""Fuzz the whole command line, in process: no input may give a traceback or an internal error,
hang, create a file outside the output paths, or run code.

Inputs are mutations of the shipped files (grammar-aware spec edits, TOML value and line edits of
a task and its model, CSV and NPZ traces, byte-level corruption and structured tampering of a real
checkpoint), seasoned with hostile values: names that are Python code writing a canary file, NUL
bytes, invalid UTF-8, deep nesting, huge and non-finite numbers.  Every run must end in exit 0, 1
or 2 with no traceback, within a time bound, leave the folder as it was except for the command's
own outputs, and the canary must never appear.

`make test` runs a few hundred examples; `make test-slow` runs 10,000 (STLSYNTH_FUZZ_EXAMPLES
overrides the count of the slow run).
"""

from __future__ import annotations

import os
import tempfile
from pathlib import Path

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings, strategies as st

from tests.cli_util import runner, time_limit
from stlsynth.cli import app

ROOT = Path(__file__).resolve().parent.parent
SPECS = [ROOT / "specs/dubins/spec.stl", ROOT / "specs/quad_landing/spec.stl",
         ROOT / "specs/linear2d_noisy/spec.stl", ROOT / "specs/quad12_hoops/spec.stl"]
TIME_LIMIT_S = 60
CANARY = "FUZZ_CANARY"
SLOW_EXAMPLES = int(os.environ.get("STLSYNTH_FUZZ_EXAMPLES", "10000"))


def _canary_code() -> str:
    """Python that creates the canary in the working directory (each run's own folder)."""
    return f"__import__('os').system('touch {CANARY}')"


# ------------------------------------------------------------------ hostile pieces

def hostile_names() -> list[str]:
    code = _canary_code()
    return [f"y\n{code}\ndef _f():\n    z", f"x_ = 1; {code} #", "y z", "ｘ", "__class__", "import",
            "lambda", "always", "a\u0000b", "é", "x" * 5000, "", " ", "0x", f"{code}", "\\", "\"'"]


NUMBERS = ["nan", "inf", "-inf", "1e309", "-1e309", "1e300", "0", "-0.0", "1e-320", "9" * 400,
           "123456789012345678901234567890", "-1", "1e9", "2147483648", "0.5"]
SPEC_TOKENS = ["(", ")", "[", "]", ",", ":", ";", "and", "or", "not", "implies", "always", "eventually",
               "until", "release", "G", "F", "U[0,1]", "always[0, 1e9]", "eventually[3, 1]", "in", ">", "<=",
               "==", "!=", "^", "**", "-", "/", "*", "+", "param", "let", "signal", "x", "y", "K", ":=",
               "true", "false", "abs(", "sqrt(", "min(", "floor(", "#", "\n", "\u0000", "ｘ", "\ufeff"]


def deep(kind: str, n: int) -> str:
    if kind == "parens":
        return "(" * n + "x > 0" + ")" * n
    if kind == "temporal":
        return "always[0, 1] " * n + "x > 0"
    if kind == "not":
        return "not " * n + "x > 0"
    if kind == "minus":
        return "-" * n + "x > 0"
    return " and ".join(["x > 0"] * n)


@st.composite
def spec_text(draw) -> bytes:
    """A shipped spec with a few edits (or a deep-nesting bomb), as bytes."""
    if draw(st.integers(0, 9)) == 0:
        return deep(draw(st.sampled_from(["parens", "temporal", "not", "minus", "wide"])),
                    draw(st.sampled_from([10, 300, 1000, 5000]))).encode()
    text = draw(st.sampled_from(SPECS)).read_text()
    for _ in range(draw(st.integers(1, 4))):
        i = draw(st.integers(0, len(text)))
        j = draw(st.integers(i, min(len(text), i + 40)))
        op = draw(st.sampled_from(["delete", "insert", "replace", "duplicate", "number"]))
        piece = draw(st.sampled_from(SPEC_TOKENS + NUMBERS + hostile_names()))
        if op == "delete":
            text = text[:i] + text[j:]
        elif op == "insert":
            text = text[:i] + " " + piece + " " + text[i:]
        elif op == "replace":
            text = text[:i] + piece + text[j:]
        elif op == "duplicate":
            text = text[:j] + text[i:j] + text[j:]
        else:
            text = text[:i] + draw(st.sampled_from(NUMBERS)) + text[j:]
    data = text.encode("utf-8", "surrogatepass")
    if draw(st.integers(0, 19)) == 0:
        k = draw(st.integers(0, len(data)))
        data = data[:k] + b"\xff\xfe" + data[k:]
    return data


# ------------------------------------------------------------------------- running

def tree(folder: Path) -> set[str]:
    return {str(p.relative_to(folder)) for p in folder.rglob("*")}


def run_cli(folder: Path, *args, outputs: tuple[str, ...] = ()) -> None:
    """Run one command in `folder`; assert it ended cleanly and touched nothing but `outputs`."""
    before = tree(folder)
    cwd = os.getcwd()
    os.chdir(folder)
    try:
        with time_limit(TIME_LIMIT_S):
            result = runner.invoke(app, [str(a) for a in args])
    finally:
        os.chdir(cwd)
    shown = f"stlsynth {' '.join(map(str, args))!r}:\n{result.output[-2000:]}"
    assert result.exception is None or isinstance(result.exception, SystemExit), \
        f"uncaught {type(result.exception).__name__}: {result.exception} in {shown}"
    assert result.exit_code in (0, 1, 2), f"exit {result.exit_code} in {shown}"
    assert "Traceback" not in result.output, shown
    if result.exit_code == 1:
        assert "error:" in result.output.splitlines()[0] if result.output else False, shown
    assert not (folder / CANARY).exists(), f"code ran: {shown}"
    created = {p for p in tree(folder) - before
               if not any(p == o or p.startswith(o + "/") for o in outputs)}
    assert not created, f"files created outside the outputs {outputs}: {sorted(created)} by {shown}"


FUZZ = settings(max_examples=100, deadline=None, database=None,
                suppress_health_check=list(HealthCheck))


# --------------------------------------------------------------------------- specs

TRACE = "k,x,y\n" + "".join(f"{k},{0.1 * k},{0.2 * k}\n" for k in range(12))


def _spec_case(data: bytes) -> None:
    with tempfile.TemporaryDirectory() as d:
        folder = Path(d)
        (folder / "s.stl").write_bytes(data)
        (folder / "t.csv").write_text(TRACE)
        run_cli(folder, "check", "s.stl")
        run_cli(folder, "check", "s.stl", "--json", "--param", "K=10")
        run_cli(folder, "monitor", "s.stl", "t.csv", "--param", "K=10", "--critical")


@FUZZ
@given(spec_text())
def test_spec_mutations(data):
    _spec_case(data)


# ------------------------------------------------------------------- tasks, models

TASK = """model = "m.toml"
spec = "s.stl"
params = { K = 10 }
steps = 10

[initial]
low = { x = 0, y = 0 }
high = { x = 0.1, y = 0.1 }
train_samples = "corners+center"

[controller]
hidden = [4]

[train]
max_iterations = 2
N1 = 2

[plot]
x = "x"
y = "y"
"""
MODEL = (ROOT / "models/dubins.toml").read_text()
SPEC = (ROOT / "specs/dubins/spec.stl").read_text()


@st.composite
def toml_text(draw, base: str) -> str:
    lines = base.splitlines()
    values = NUMBERS + [f'"{n}"' for n in hostile_names()] + [
        '"/etc/passwd"', '"../../../../etc/passwd"', '"a\\u0000b"', "[" * 2000 + "]" * 2000,
        "{ x = nan }", "{ " + ", ".join(f"s{i} = 0" for i in range(40)) + " }", "[100000, 100000]",
        "[0]", "[]", "true", '"rk4"', '"corners"', "1000000000", "{}", '"x"', '"theta"']
    for _ in range(draw(st.integers(1, 3))):
        i = draw(st.integers(0, max(0, len(lines) - 1)))
        op = draw(st.sampled_from(["value", "value", "key", "delete", "insert"]))
        line = lines[i] if lines else ""
        if op == "value" and "=" in line:
            lines[i] = line.split("=", 1)[0] + "= " + draw(st.sampled_from(values))
        elif op == "key" and "=" in line:
            name = draw(st.sampled_from(hostile_names()))
            lines[i] = '"' + name.encode("unicode_escape").decode() + '" =' + line.split("=", 1)[1]
        elif op == "delete" and lines:
            del lines[i]
        else:
            name = draw(st.sampled_from(["states", "actions", "dt", "substeps", "steps", "hidden",
                                         "init_std", "lr", "b", "weights", "time_input", "samples"]))
            lines.insert(i, f"{name} = {draw(st.sampled_from(values))}")
    return "\n".join(lines) + "\n"


def _task_case(task: str, model: str, spec: str, train: bool) -> None:
    with tempfile.TemporaryDirectory() as d:
        folder = Path(d)
        (folder / "task.toml").write_text(task)
        (folder / "m.toml").write_text(model)
        (folder / "s.stl").write_text(spec)
        run_cli(folder, "simulate", "task.toml", "--json")
        run_cli(folder, "simulate", "task.toml", "--plot", "p.png", "--csv", "csv", outputs=("p.png", "csv"))
        if train:
            run_cli(folder, "train", "task.toml", "--out", "out", "--max-iterations", "1",
                    "--quiet", "--engine", "torch", outputs=("out",))


@FUZZ
@given(st.data())
def test_task_and_model_mutations(data):
    which = data.draw(st.sampled_from(["task", "model", "both"]))
    task = data.draw(toml_text(TASK)) if which != "model" else TASK
    model = data.draw(toml_text(MODEL)) if which != "task" else MODEL
    _task_case(task, model, SPEC, train=data.draw(st.integers(0, 4)) == 0)


# ------------------------------------------------------------------------- traces

@st.composite
def csv_text(draw) -> bytes:
    rows = [r.split(",") for r in TRACE.strip().splitlines()]
    for _ in range(draw(st.integers(1, 4))):
        i = draw(st.integers(0, len(rows) - 1))
        if not rows[i]:  # every cell of this row was dropped already
            rows[i].append(draw(st.sampled_from(NUMBERS)))
        j = draw(st.integers(0, len(rows[i]) - 1))
        op = draw(st.sampled_from(["cell", "cell", "drop_row", "drop_cell", "extra", "header"]))
        if op == "header" and len(rows[0]) <= j:  # the header is shorter than row i
            op = "extra"
        if op == "cell":
            rows[i][j] = draw(st.sampled_from(NUMBERS + ["", "x", '"', "\u0000", "1,2", "k"]))
        elif op == "drop_row" and len(rows) > 1:
            del rows[i]
        elif op == "drop_cell":
            del rows[i][j]
        elif op == "extra":
            rows[i].append(draw(st.sampled_from(NUMBERS)))
        else:
            rows[0][j] = draw(st.sampled_from(["x", "y", "k", "time", "", "ｘ", "a\u0000b", "x x"]))
    data = "\n".join(",".join(r) for r in rows).encode()
    if draw(st.integers(0, 9)) == 0:
        data = data[:draw(st.integers(0, len(data)))] + b"\xff" + data[draw(st.integers(0, len(data))):]
    return data


@FUZZ
@given(csv_text(), st.sampled_from(["exact", "lb4tl", "logsumexp"]))
def test_csv_trace_mutations(data, semantics):
    with tempfile.TemporaryDirectory() as d:
        folder = Path(d)
        (folder / "s.stl").write_text("eventually[0, 5] x > 0.3 and always[0, 10] y < 3")
        (folder / "t.csv").write_bytes(data)
        run_cli(folder, "monitor", "s.stl", "t.csv", "--semantics", semantics, "--json")


@settings(max_examples=40, deadline=None, database=None,
          suppress_health_check=list(HealthCheck))
@given(st.sampled_from(["float", "int", "object", "str", "bool", "complex"]),
       st.lists(st.integers(0, 4), min_size=0, max_size=4),
       st.sampled_from([["x", "y"], ["x"], [], ["x", "x"], [1, 2], "xy"]),
       st.booleans())
def test_npz_trace_mutations(kind, shape, signals, with_names):
    with tempfile.TemporaryDirectory() as d:
        folder = Path(d)
        (folder / "s.stl").write_text("eventually[0, 2] x > 0.3")
        arr = {"float": np.zeros(shape), "int": np.zeros(shape, dtype=int),
               "object": np.empty(shape, dtype=object), "str": np.full(shape, "a"),
               "bool": np.zeros(shape, dtype=bool), "complex": np.zeros(shape, dtype=complex)}[kind]
        extra = {"names": np.array(["a"] * (shape[0] if shape else 1))} if with_names else {}
        try:
            np.savez(folder / "t.npz", traces=arr, signals=np.array(signals, dtype=object)
                     if isinstance(signals, list) and any(not isinstance(s, str) for s in signals)
                     else np.array(signals), **extra)
        except ValueError:
            return
        run_cli(folder, "monitor", "s.stl", "t.npz")


# ---------------------------------------------------------------------- checkpoints

@pytest.fixture(scope="module")
def checkpoint(tmp_path_factory) -> bytes:
    folder = tmp_path_factory.mktemp("ckpt")
    (folder / "task.toml").write_text(TASK)
    (folder / "m.toml").write_text(MODEL)
    (folder / "s.stl").write_text(SPEC)
    result = runner.invoke(app, ["train", str(folder / "task.toml"), "--out", str(folder / "out"),
                                 "--max-iterations", "2", "--quiet", "--engine", "torch"])
    assert result.exit_code in (0, 2), result.output
    return (folder / "out" / "controller.pt").read_bytes()


def _checkpoint_case(data: bytes) -> None:
    with tempfile.TemporaryDirectory() as d:
        folder = Path(d)
        (folder / "c.pt").write_bytes(data)
        run_cli(folder, "simulate", "c.pt", "--json")
        run_cli(folder, "verify", "c.pt", "--samples", "20", "--json", "--engine", "torch",
                outputs=("verify.json", "verify.md", "robustness_hist.png", "verify_signals.png"))
        run_cli(folder, "export", "c.pt", "--format", "json", "--out", "c.json", outputs=("c.json",))


@settings(max_examples=40, deadline=None, database=None,
          suppress_health_check=list(HealthCheck))
@given(st.data())
def test_checkpoint_byte_corruption(checkpoint, data):
    blob = bytearray(checkpoint)
    op = data.draw(st.sampled_from(["truncate", "flip", "insert", "zero"]))
    i = data.draw(st.integers(0, len(blob) - 1))
    if op == "truncate":
        blob = blob[:i]
    elif op == "flip":
        for k in range(data.draw(st.integers(1, 8))):
            blob[(i + 97 * k) % len(blob)] ^= data.draw(st.integers(1, 255))
    elif op == "insert":
        blob[i:i] = data.draw(st.binary(min_size=1, max_size=64))
    else:
        blob[i:i + 512] = bytes(len(blob[i:i + 512]))
    _checkpoint_case(bytes(blob))


def _tampered(checkpoint: bytes, edit) -> bytes:
    import io

    import torch
    data = torch.load(io.BytesIO(checkpoint), weights_only=True)
    edit(data)
    buf = io.BytesIO()
    torch.save(data, buf)
    return buf.getvalue()


TAMPER_VALUES = [None, -1, 0, 10 ** 6, [100000, 100000], "x", float("nan"), float("inf"), [], {},
                 "{not json", "[1, 2]", "/etc/passwd"]
TAMPER_KEYS = [("controller", "hidden"), ("controller", "kind"), ("controller", "time_input"),
               ("controller", "horizon"), ("controller", "states"), ("task", "path"), ("model", "path"),
               ("spec", "path"), ("task", "text"), ("model", "text"), ("spec", "text"), ("params",),
               ("overrides",), ("training", "rng"), ("training", "iteration"), ("training", "settings"),
               ("theta",), ("version",), ("format",)]


@settings(max_examples=60, deadline=None, database=None,
          suppress_health_check=list(HealthCheck))
@given(st.sampled_from(TAMPER_KEYS), st.sampled_from(TAMPER_VALUES + ["tensor_nan", "tensor_2d", "hostile"]))
def test_checkpoint_tampering(checkpoint, key, value):
    import torch

    def edit(data):
        node = data
        for k in key[:-1]:
            node = node[k]
        v = value
        if v == "tensor_nan":
            v = torch.full((3,), float("nan"))
        elif v == "tensor_2d":
            v = torch.zeros(2, 2)
        elif v == "hostile":
            v = f'name = "m"\ndt = 0.1\nstates = ["y\\n{_canary_code()}"]'
        node[key[-1]] = v
    _checkpoint_case(_tampered(checkpoint, edit))


# ------------------------------------------------------------------- the long run

#: the long run's mix: mostly the cheap kinds (a spec or a trace costs milliseconds), with every
#: kind present (a task case simulates twice, a checkpoint case simulates, verifies and exports)
LONG_MIX = ["spec"] * 6 + ["csv"] * 2 + ["task", "checkpoint"]


@pytest.mark.slow
@settings(max_examples=SLOW_EXAMPLES, deadline=None, database=None,
          suppress_health_check=list(HealthCheck))
@given(st.data())
def test_fuzz_long(checkpoint, data):
    kind = data.draw(st.sampled_from(LONG_MIX))
    if kind == "spec":
        _spec_case(data.draw(spec_text()))
    elif kind == "csv":
        with tempfile.TemporaryDirectory() as d:
            (Path(d) / "s.stl").write_text("eventually[0, 5] x > 0.3 and always[0, 10] y < 3")
            (Path(d) / "t.csv").write_bytes(data.draw(csv_text()))
            run_cli(Path(d), "monitor", "s.stl", "t.csv", "--json")
    elif kind == "task":
        which = data.draw(st.sampled_from(["task", "model", "both"]))
        task = data.draw(toml_text(TASK)) if which != "model" else TASK
        model = data.draw(toml_text(MODEL)) if which != "task" else MODEL
        _task_case(task, model, SPEC, train=False)
    else:
        blob = bytearray(checkpoint)
        i = data.draw(st.integers(0, len(blob) - 1))
        if data.draw(st.booleans()):
            blob = blob[:i]
        else:
            blob[i] ^= data.draw(st.integers(1, 255))
        _checkpoint_case(bytes(blob))
