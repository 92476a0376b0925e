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
