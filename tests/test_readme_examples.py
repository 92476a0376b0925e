"""The README's command examples run as written (in process, in a temporary folder).

Every `stlsynth ...` line of a ```sh block and every inline `stlsynth CMD ARGS` example is either
run -- at most with extra arguments that keep it cheap, listed in CHEAPER -- or named in SKIP with
the reason; a new example must be put in one of them.  Every `--flag` the README shows for a
command (its synopsis headings, inline `CMD --flag` mentions) must be one of that command's options.
"""

from __future__ import annotations

import re
import shlex
from pathlib import Path

import pytest
import typer.main

from stlsynth.cli import app
from .cli_util import invoke

ROOT = Path(__file__).resolve().parents[1]
README = (ROOT / "README.md").read_text()
COMMANDS = typer.main.get_command(app).commands

# "When training does not converge": the waypoint example
WAYPOINTS = ("stlsynth train specs/zoo/pendulum_swingup/task.toml "
             "--set \"train.waypoints.coordinates=['theta', 'omega']\" --set \"train.waypoints.points=[[3.14159, 0.0]]\"")
# README line -> arguments appended so that it runs in seconds (the README's run is the real one)
CHEAPER = {
    WAYPOINTS: ["--max-iterations", "1", "--engine", "torch", "--set", "train.N1=2"],
    "stlsynth train specs/dubins_500/task.toml --out runs/dubins_500": ["--max-iterations", "1"],
    "stlsynth verify runs/dubins_500/controller.pt --samples 100000": ["--samples", "200"],
}
# README line -> why it is not run here (its flags are still checked below)
SKIP = {
    "stlsynth export runs/dubins_500/controller.pt --format onnx --out controller.onnx":
        "the ONNX exporter's import alone takes ~7 s; tests/test_verify_export.py::test_onnx_matches_torch "
        "runs the same command (and checks the model with onnxruntime)",
}
# README line -> the exit code it has here: 2 = ran, not satisfied (one training iteration is not
# enough for dubins_500; random or untrained weights violate the spec); 0 otherwise
EXIT = {
    "stlsynth train specs/dubins_500/task.toml --out runs/dubins_500": 2,
    "stlsynth verify runs/dubins_500/controller.pt --samples 100000": 2,
    "stlsynth simulate specs/dubins_100/task.toml --plot out.png --csv traces/": 0,
    WAYPOINTS: 2,
}


def _block_commands() -> list[str]:
    """`stlsynth ...` lines of the ```sh blocks, comments stripped, in README order."""
    out = []
    for block in re.findall(r"```sh\n(.*?)```", README, flags=re.S):
        for line in block.splitlines():
            line = line.split(" #", 1)[0].strip()
            if line.startswith("stlsynth "):
                out.append(" ".join(line.split()))
    return out


def _inline_commands() -> list[str]:
    """Inline `stlsynth CMD ARGS` examples (not `stlsynth train` as a name, not `... ...` sketches)."""
    spans = re.findall(r"`((?:[A-Z_]+=\S+ )?stlsynth [^`]+)`", re.sub(r"```.*?```", "", README, flags=re.S))
    return [s for s in spans if len(s.split()) > 2 and "..." not in s]


def _workspace(tmp_path: Path) -> None:
    """The repository's data where the examples expect it, and the placeholder files they name:
    spec.stl over x, y; trace.csv and traces/ long enough for the Dubins spec at K = 100."""
    for name in ("specs", "models", "examples"):
        (tmp_path / name).symlink_to(ROOT / name)
    (tmp_path / "spec.stl").write_text("let near = x in [0, 2]\nalways[0, 5] near and eventually[0, 5] y > 1\n")
    rows = "\n".join(f"{k},{0.01 * k},{0.02 * k}" for k in range(120))
    (tmp_path / "trace.csv").write_text("k,x,y\n" + rows + "\n")
    (tmp_path / "traces").mkdir()
    for name in ("a", "b"):
        (tmp_path / "traces" / f"{name}.csv").write_text("x,y\n" + "\n".join(f"{k % 3},{k}" for k in range(10)) + "\n")


def test_every_example_is_run_or_skipped_with_a_reason():
    examples = _block_commands() + _inline_commands()
    assert len(examples) >= 10  # the extraction finds the Commands block
    unknown = [e for e in examples if e.split()[1] not in COMMANDS]
    assert not unknown, f"README examples of commands that do not exist: {unknown}"
    stale = (set(CHEAPER) | set(SKIP) | set(EXIT)) - set(examples)
    assert not stale, f"listed here but no longer in the README: {stale}"


def test_readme_examples_run_as_written(tmp_path, monkeypatch):
    _workspace(tmp_path)
    monkeypatch.chdir(tmp_path)
    monkeypatch.setenv("COLUMNS", "200")
    for line in _block_commands() + _inline_commands():
        if line in SKIP:
            continue
        args = shlex.split(line)[1:] + CHEAPER.get(line, [])
        r = invoke(*args)
        assert r.exit_code == EXIT.get(line, 0), f"{line}: exit {r.exit_code}\n{r.stderr}"
        assert "Traceback" not in r.output, line


def _flags(text: str) -> set[str]:
    return {f.split("/")[0] for f in re.findall(r"--[a-z][a-z0-9-]*(?:/--[a-z-]+)?", text)}


def _options(name: str) -> set[str]:
    return {o for p in COMMANDS[name].params for o in (*p.opts, *p.secondary_opts)}


@pytest.mark.parametrize("name", sorted(COMMANDS))
def test_flags_the_readme_shows_exist(name):
    """Synopsis headings (### `verify CONTROLLER.pt [--samples M] ...`) and inline `verify --seed`."""
    shown = set()
    for span in re.findall(rf"`(?:stlsynth )?{name} ([^`]*)`", README):
        shown |= _flags(span)
    for line in _block_commands():
        if line.split()[1] == name:
            shown |= _flags(line)
    assert shown, f"the README shows no option of {name}"
    missing = shown - _options(name)
    assert not missing, f"README shows {name} {sorted(missing)}, which --help does not list"


# the task-file listing's [train] values that are examples, not defaults
EXAMPLE_VALUES = {"M", "stop.time_limit", "waypoints.coordinates", "waypoints.points", "waypoints.scale"}


def _listing() -> dict:
    import tomllib
    start = README.index("## Task files")
    block = README[README.index("```toml\n", start) + len("```toml\n"):]
    return tomllib.loads(block[:block.index("```")])


def test_the_task_file_listing_shows_the_defaults():
    """Every [train] value of the README's task-file listing is the config's default (or named
    an example above): a default changed in config.py and not in the README fails here."""
    from stlsynth.config import TrainConfig

    defaults = TrainConfig().model_dump(by_alias=True)
    wrong = []

    def walk(listed: dict, default: dict, path: str) -> None:
        for key, value in listed.items():
            if isinstance(value, dict):
                walk(value, default[key], f"{path}{key}.")
            elif f"{path}{key}" not in EXAMPLE_VALUES and default[key] != value:
                wrong.append(f"{path}{key}: README {value!r}, default {default[key]!r}")

    walk(_listing()["train"], defaults, "")
    assert not wrong, wrong
