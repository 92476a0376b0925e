"""Running the CLI in process for tests (typer's CliRunner, stdout and stderr apart)."""

from __future__ import annotations

import json
import signal
from contextlib import contextmanager
from pathlib import Path

from typer.testing import CliRunner

from stlsynth.cli import INTERNAL_ERROR, app

runner = CliRunner()


def invoke(*args):
    """Run the CLI in process; a traceback or the internal-error guard (exit 70) fails the test."""
    result = runner.invoke(app, [str(a) for a in args])
    assert result.exception is None or isinstance(result.exception, SystemExit), (
        f"uncaught {type(result.exception).__name__}: {result.exception}")
    assert result.exit_code != INTERNAL_ERROR, f"internal error (a bug): {result.stderr.strip()}"
    return result


def history(out) -> list[dict]:
    """The lines of a training run's history.jsonl."""
    return [json.loads(l) for l in (Path(out) / "history.jsonl").read_text().splitlines()]


@contextmanager
def time_limit(seconds: int):
    """Fail (TimeoutError) instead of hanging the suite when the block runs past `seconds`."""
    def expired(signum, frame):
        raise TimeoutError(f"did not finish within {seconds} s")
    old = signal.signal(signal.SIGALRM, expired)
    signal.alarm(seconds)
    try:
        yield
    finally:
        signal.alarm(0)
        signal.signal(signal.SIGALRM, old)


def dubins10_with_paper_weights(dest: Path) -> Path:
    """dubins_10 as a task file in `dest` that starts from the paper's initial guess (its
    theta0.json, raw step k as time input): the shipped task starts from random weights."""
    root = Path(__file__).resolve().parents[1]
    text = (root / "specs" / "dubins_10" / "task.toml").read_text()
    text = text.replace('"../../models/dubins.toml"', json.dumps(str(root / "models" / "dubins.toml")))
    text = text.replace('"../dubins/spec.stl"', json.dumps(str(root / "specs" / "dubins" / "spec.stl")))
    weights = json.dumps(str(root / "specs" / "dubins_10" / "theta0.json"))
    text = text.replace("hidden = [20]\n", f'hidden = [20]\nweights = {weights}\ntime_input = "raw"\n', 1)
    assert "theta0.json" in text
    dest.mkdir(parents=True, exist_ok=True)
    (dest / "task.toml").write_text(text)
    return dest / "task.toml"
