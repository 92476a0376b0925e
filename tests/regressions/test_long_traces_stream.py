"""`monitor` reads only the steps the spec needs (horizon + 1), streaming: a 10^6-row CSV used to
take 5 s and 408 MB for a horizon of 5.  Directories and .npz batches stay within bounded memory,
and an .npz whose header claims a huge array is refused before anything is allocated."""

from __future__ import annotations

import itertools
import json
import time
import tracemalloc
import zipfile
from pathlib import Path

import numpy as np
import pytest

from stlsynth.errors import StlsynthError
from stlsynth.traces import load_traces

from ..cli_util import invoke

SPEC = "signal x, y\nalways[0, 4] (x > 1) and eventually[0, 5] (y > 0.5)\n"


@pytest.fixture(scope="module")
def long_csv(tmp_path_factory) -> Path:
    path = tmp_path_factory.mktemp("long") / "long.csv"
    rows = "".join(f"{k},{3 + k % 5},0.{k % 10}\n" for k in range(1_000_000))
    path.write_text("time,x,y\n" + rows)
    return path


def _spec(tmp_path) -> Path:
    spec = tmp_path / "spec.stl"
    spec.write_text(SPEC)
    return spec


def _monitor(*args) -> dict:
    r = invoke("monitor", *args, "--json", "--critical")
    assert r.exit_code == 0, r.stderr
    return json.loads(r.stdout)


def test_a_long_csv_is_read_only_as_far_as_the_horizon(tmp_path, long_csv):
    head = tmp_path / "head.csv"
    with open(long_csv) as fh:
        head.write_text("".join(itertools.islice(fh, 7)))  # the header and steps 0..5
    t0 = time.monotonic()
    out = _monitor(_spec(tmp_path), long_csv)
    assert time.monotonic() - t0 < 20
    assert out == _monitor(_spec(tmp_path), head)
    tracemalloc.start()
    ts = load_traces(long_csv, rows=6)
    peak = tracemalloc.get_traced_memory()[1]
    tracemalloc.stop()
    assert ts.data.shape == (1, 6, 3) and peak < 2_000_000, peak


def test_rows_past_the_horizon_are_not_parsed(tmp_path):
    trace = tmp_path / "t.csv"
    trace.write_text("x,y\n" + "3,0.9\n" * 6 + "not,a number\n1,2,3,4\n")
    assert _monitor(_spec(tmp_path), trace)["satisfied"] is True
    short = tmp_path / "short.csv"
    short.write_text("x,y\n" + "3,0.9\n" * 5)
    r = invoke("monitor", _spec(tmp_path), short)
    assert r.exit_code == 1 and "the trace has 5 steps but the spec's horizon is 5: at least 6" in r.stderr


def test_directories_still_need_equal_lengths_and_are_bounded(tmp_path, monkeypatch):
    d = tmp_path / "d"
    d.mkdir()
    (d / "a.csv").write_text("x,y\n" + "3,0.9\n" * 8)
    (d / "b.csv").write_text("x,y\n" + "3,0.9\n" * 9)
    r = invoke("monitor", _spec(tmp_path), d)
    assert r.exit_code == 1 and "same length (a.csv has 8 steps, this one 9)" in r.stderr
    (d / "b.csv").write_text("x,y\n" + "3,0.9\n" * 8)
    assert _monitor(_spec(tmp_path), d)["satisfied"] == 2
    monkeypatch.setenv("STLSYNTH_MAX_ELEMENTS", "20")  # each file keeps 6 x 2 values
    r = invoke("monitor", _spec(tmp_path), d)
    assert r.exit_code == 1 and "up to b.csv" in r.stderr and "STLSYNTH_MAX_ELEMENTS" in r.stderr


def test_a_long_npz_keeps_only_the_needed_steps(tmp_path):
    rng = np.random.default_rng(0)
    traces = rng.uniform(0, 3, (3, 200_000, 2))
    path = tmp_path / "b.npz"
    np.savez(path, traces=traces, signals=np.array(["x", "y"]))
    (tmp_path / "short").mkdir()
    short = tmp_path / "short" / "b.npz"
    np.savez(short, traces=traces[:, :6], signals=np.array(["x", "y"]))
    assert _monitor(_spec(tmp_path), path) == _monitor(_spec(tmp_path), short)
    tracemalloc.start()
    ts = load_traces(path, rows=6)
    peak = tracemalloc.get_traced_memory()[1]
    tracemalloc.stop()
    np.testing.assert_array_equal(ts.data, traces[:, :6])
    assert peak < 3_000_000, peak  # the array is 9.6 MB


def _fake_npz(path, shape, data=b"", descr="<f8"):
    """An .npz whose `traces` header claims `shape`, followed by `data` bytes only."""
    with zipfile.ZipFile(path, "w") as zf:
        with zf.open("traces.npy", "w") as fh:
            np.lib.format.write_array_header_1_0(fh, {"descr": descr, "fortran_order": False, "shape": shape})
            fh.write(data)
        with zf.open("signals.npy", "w") as fh:
            np.save(fh, np.array(["x", "y"]))
    return path


def test_npz_headers_are_checked_before_loading(tmp_path):
    spec = _spec(tmp_path)
    cases = [((10**12, 6, 2), "STLSYNTH_MAX_ELEMENTS"), ((2, 10**15, 2), "truncated"),
             ((4, 6, 2), "truncated"), ((4, 6, 3), "`traces` must be [batch >= 1, time, 2], got (4, 6, 3)")]
    for shape, fragment in cases:
        path = _fake_npz(tmp_path / "f.npz", shape, data=b"\0" * 64)
        t0 = time.monotonic()
        r = invoke("monitor", spec, path)
        assert time.monotonic() - t0 < 20
        assert r.exit_code == 1 and "Traceback" not in r.stderr, r.stderr
        assert r.stderr.startswith(f"{path}: error: ") and fragment in r.stderr, r.stderr
    path = _fake_npz(tmp_path / "s.npz", (1, 6, 2), data=b"\0" * 96, descr="|S8")
    with pytest.raises(StlsynthError, match="must hold real numbers"):
        load_traces(path, rows=6)
