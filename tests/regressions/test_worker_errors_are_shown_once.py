"""A portfolio whose every attempt failed re-raises the first attempt's error: its text, rendered
once on the worker, must reach the user as it is -- not wrapped in a second `stlsynth: error:`
(seen with `--reproducible` on a Ray cluster whose workers had loaded numpy natively)."""

from __future__ import annotations

from pathlib import Path

import pytest

from stlsynth.errors import StlsynthError
from stlsynth.train.portfolio import _finish
from stlsynth.train.request import TrainRequest


def test_every_attempt_failed_shows_the_first_error_once(tmp_path):
    worker = str(StlsynthError("reproducible mode must be set before native code runs"))
    results = [{"attempt": i, "seed": i, "satisfied": False, "error": worker} for i in range(2)]
    with pytest.raises(StlsynthError) as info:
        _finish(TrainRequest(task=Path("task.toml"), out=tmp_path, restarts=2), results, 2, 0.0)
    assert str(info.value) == "stlsynth: error: reproducible mode must be set before native code runs"


def test_no_attempt_ran_is_one_plain_error(tmp_path):
    with pytest.raises(StlsynthError) as info:
        _finish(TrainRequest(task=Path("task.toml"), out=tmp_path, restarts=1), [], 1, 0.0)
    assert str(info.value) == "stlsynth: error: no attempt ran"
