"""The warm start's record in a checkpoint is strict JSON.

A stage cut short by the time limit before its first step records robustness -inf; the
checkpoint's `training.warm_start` string was `json.dumps` of it, i.e. `-Infinity`, which jq,
JavaScript and Go reject (report.json was already clean through `jsonout`).  It now goes through
`jsonout.dumps` and reads back with the same floats.
"""

from __future__ import annotations

import json
import math

import numpy as np
import torch

from stlsynth.train.adam import Moments
from stlsynth.train.algorithm import State


def _strict(text: str):
    def refuse(name):
        raise ValueError(f"not strict JSON: {name}")
    return json.loads(text, parse_constant=refuse)


def test_a_non_finite_warm_start_robustness_round_trips_as_strict_json():
    theta = torch.zeros(2)
    record = {"iteration": 3, "seconds": 0.5, "initial_robustness": -1.0, "robustness": -1.0,
              "stages": {"plan": {"robustness": -0.5, "steps": 10}, "sample": {"robustness": -math.inf, "steps": 0}}}
    state = State(theta=theta, moments=Moments.zeros_like(theta), rng=np.random.default_rng(0), warm_start=record)
    written = state.to_dict()["warm_start"]
    assert _strict(written)["stages"]["sample"]["robustness"] == "-inf"
    back = State.from_dict(state.to_dict(), torch.device("cpu"), torch.float32).warm_start
    assert back == record and back["stages"]["sample"]["robustness"] == -math.inf
    # a checkpoint written before the fix (`-Infinity` in the string) still loads
    old = {**state.to_dict(), "warm_start": json.dumps(record)}
    assert "-Infinity" in old["warm_start"]
    assert State.from_dict(old, torch.device("cpu"), torch.float32).warm_start == record
