"""Every number in a model or task file, an override or a weights file is finite (issue 15).

TOML and JSON both spell NaN and infinity; `dt = inf` gave a NameError traceback, a NaN
parameter silently dropped the compiled engine, an infinite `lr` or `init_std` trained a NaN
controller.  Each is a one-line error naming the key (and its line, for files).
"""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import pytest

from ..cli_util import invoke

ROOT = Path(__file__).resolve().parents[2]

MODEL = """name = "tiny"
dt = {dt}
states = ["x"]
actions = ["a"]

[parameters]
p = {p}

[derivatives]
x = "p*a"
"""

TASK = """model = "model.toml"
spec = "spec.stl"
params = {{ c = {c} }}

[initial]
low = {{ x = {low} }}
high = {{ x = 1 }}
{extra}
"""


def write(tmp_path, dt="0.1", p="1.0", c="-10", low="0", extra=""):
    (tmp_path / "model.toml").write_text(MODEL.format(dt=dt, p=p))
    (tmp_path / "task.toml").write_text(TASK.format(c=c, low=low, extra=extra))
    (tmp_path / "spec.stl").write_text("param c = 0\nalways[0, 3] x >= c\n")
    return tmp_path / "task.toml"


def assert_error(r, prefix, *words):
    assert r.exit_code == 1, r.stdout + r.stderr
    err = r.stderr.strip()
    assert "\n" not in err and "Traceback" not in err, err
    assert err.startswith(prefix), err
    for w in words:
        assert w in err, err


@pytest.mark.parametrize("dt, p, line, key, value", [
    ("inf", "1.0", 2, "dt", "inf"),
    ("0.1", "nan", 7, "parameters.p", "nan"),
    ("0.1", "-inf", 7, "parameters.p", "-inf"),
    ("0.1", "1e999", 7, "parameters.p", "inf"),  # overflows to infinity in TOML
])
def test_model_numbers(tmp_path, dt, p, line, key, value):
    r = invoke("simulate", write(tmp_path, dt=dt, p=p))
    assert_error(r, f"{tmp_path / 'model.toml'}:{line}: error: ", f"`{key}`: must be a finite number, got {value}")


@pytest.mark.parametrize("kw, extra, key", [
    ({"c": "nan"}, "", "params.c"),
    ({"low": "-inf"}, "", "initial.low.x"),
    ({}, "train_samples = [{ x = nan }]", "initial.train_samples.0.x"),
    ({}, "[noise]\nprocess = { x = inf }", "noise.process.x"),
    ({}, "[controller]\ninit_std = inf", "controller.init_std"),
    ({}, "[train]\nlr = inf", "train.lr"),
    ({}, "[train]\nepsilon = nan", "train.epsilon"),
    ({}, "[train]\nb = inf", "train.b"),
    ({}, "[train]\ntarget = nan", "train.target"),
    ({}, "[train.guard]\ntolerance = inf", "train.guard.tolerance"),
    ({}, "[train.waypoints]\ncoordinates = [\"x\"]\npoints = [[nan]]", "train.waypoints.points.0.0"),
    ({}, "[train.waypoints]\nscale = inf", "train.waypoints.scale"),
])
def test_task_numbers(tmp_path, kw, extra, key):
    r = invoke("simulate", write(tmp_path, extra=extra, **kw))
    assert_error(r, str(tmp_path / "task.toml"), f"`{key}`: must be a finite number")
    assert r.stderr.split(": error:")[0].rsplit(":", 1)[1].isdigit(), r.stderr  # with its line


@pytest.mark.parametrize("setting", ["train.lr=inf", "train.target=nan", "controller.init_std=inf"])
def test_set_overrides(tmp_path, setting):
    r = invoke("train", write(tmp_path), "--out", tmp_path / "run", "--set", setting, "--max-iterations", "1")
    assert_error(r, str(tmp_path / "task.toml"), f"`{setting.split('=')[0]}`: must be a finite number")


def test_param_overrides(tmp_path):
    r = invoke("simulate", write(tmp_path), "--param", "c=nan")
    assert_error(r, "stlsynth: error: ", "finite")


def _weights_with(tmp_path, value) -> Path:
    src = ROOT / "specs" / "dubins_10" / "theta0.json"
    data = json.loads(src.read_text())
    data["layers"][0]["weight"][0][0] = value
    out = tmp_path / "weights.json"
    out.write_text(json.dumps(data))  # json writes NaN / Infinity
    return out


@pytest.mark.parametrize("value", [float("nan"), float("inf")])
def test_weights_json_option(tmp_path, value):
    r = invoke("simulate", ROOT / "specs" / "dubins_10" / "task.toml", "--weights", _weights_with(tmp_path, value))
    assert_error(r, f"{tmp_path / 'weights.json'}: error: ", "not all finite")


def test_weights_json_in_the_task(tmp_path):
    task_dir = tmp_path / "specs" / "dubins_10"
    task_dir.mkdir(parents=True)
    text = (ROOT / "specs" / "dubins_10" / "task.toml").read_text()  # given a weights file:
    (task_dir / "task.toml").write_text(text.replace("hidden = [20]\n", 'hidden = [20]\nweights = "theta0.json"\n', 1))
    shutil.copytree(ROOT / "specs" / "dubins", tmp_path / "specs" / "dubins")
    shutil.copytree(ROOT / "models", tmp_path / "models")
    shutil.move(_weights_with(tmp_path, float("nan")), task_dir / "theta0.json")
    r = invoke("train", task_dir / "task.toml", "--out", tmp_path / "run", "--max-iterations", "1")
    assert_error(r, f"{task_dir / 'theta0.json'}: error: ", "not all finite")
    assert not (tmp_path / "run" / "controller.pt").exists()
