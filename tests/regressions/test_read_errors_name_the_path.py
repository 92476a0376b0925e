"""Any failure to read (or write) a file is one line naming the path, exit 1: never an OSError,
zipfile or numpy traceback.  A directory where a file is expected, a permission problem, a
damaged `.npz`, a weights JSON of the wrong shape, a folder that cannot be created."""

from __future__ import annotations

import io
from pathlib import Path

import numpy as np
import pytest

from ..cli_util import invoke

MODEL = 'name = "m"\ndt = 0.1\nstates = ["x"]\nactions = ["a"]\n[update]\nx = "x + 0.1*tanh(a)"\n'
SPEC = "eventually[0, 3] (x > -5)\n"


def _task(folder, spec="spec.stl", model="model.toml"):
    (folder / "model.toml").write_text(MODEL)
    (folder / "spec.stl").write_text(SPEC)
    task = folder / "task.toml"
    task.write_text(f'model = "{model}"\nspec = "{spec}"\n[initial]\nlow = {{ x = 0 }}\nhigh = {{ x = 1 }}\n'
                    '[plot]\nx = "x"\ny = "x"\n')
    return task


def _error(*args) -> str:
    r = invoke(*args)
    assert r.exit_code == 1, r.stdout + r.stderr
    assert "Traceback" not in r.stderr
    lines = r.stderr.rstrip("\n").splitlines()
    assert len(lines) == 1, r.stderr
    return lines[0]


def test_a_directory_where_a_file_is_expected(tmp_path):
    (tmp_path / "d").mkdir()
    d = tmp_path / "d"
    assert _error("check", d) == f"{d}: error: cannot read spec: is a directory, expected a file"
    assert _error("simulate", _task(tmp_path, spec="d")) == \
        f"{d}: error: cannot read spec: is a directory, expected a file"
    assert _error("simulate", _task(tmp_path, model="d")) == f"{d}: error: cannot read: is a directory, expected a file"
    assert _error("simulate", _task(tmp_path), "--weights", d) == \
        f"{d}: error: cannot read weights: is a directory, expected a file"
    (d / "t.csv").mkdir()  # a folder of traces holding a folder named like a trace
    assert _error("monitor", tmp_path / "spec.stl", d) == \
        f"{d / 't.csv'}: error: cannot read CSV: is a directory, expected a file"


def test_permission_denied_names_the_file(tmp_path, monkeypatch):
    task = _task(tmp_path)
    real = Path.read_bytes

    def denied(self):
        if self.name == "spec.stl":
            raise PermissionError(13, "Permission denied", str(self))
        return real(self)
    monkeypatch.setattr(Path, "read_bytes", denied)  # tests may run as root: chmod would not do
    spec = tmp_path / "spec.stl"
    assert _error("simulate", task) == f"{spec}: error: cannot read spec: permission denied"
    assert _error("check", spec) == f"{spec}: error: cannot read spec: permission denied"


def _npz(**arrays) -> bytes:
    buf = io.BytesIO()
    np.savez(buf, **arrays)
    return buf.getvalue()


def _flip(data: bytes, at: int) -> bytes:
    return data[:at] + bytes([data[at] ^ 0xFF]) + data[at + 1:]


GOOD = _npz(traces=np.zeros((2, 4, 1)), signals=np.array(["x"]), names=np.array(["a", "b"]))


@pytest.mark.parametrize("data, fragment", [
    (GOOD[:len(GOOD) // 2], "cannot read .npz"),                              # truncated
    (_flip(GOOD, GOOD.index(b"\x93NUMPY") + 130), "Bad CRC-32"),
    (b"PK\x03\x04" + b"\xff" * 60, "cannot read .npz"),
    (_npz(traces=np.zeros((1, 3, 1)), signals=np.array("x")), "`signals` must be a 1-D array"),
    (_npz(traces=np.zeros((1, 3, 1)), signals=np.array(["x"]), names=np.array("a")), "`names` must be a 1-D"),
    (_npz(traces=np.zeros((2, 3, 1)), signals=np.array(["x"]), names=np.array(["a"])), "`names` has 1 entries"),
    (_npz(traces=np.zeros((1, 3, 2)), signals=np.array(["x", "x"])), "duplicate signal `x`"),
    (_npz(traces=np.ones((1, 3, 1)) * 1j, signals=np.array(["x"])), "must hold real numbers"),
])
def test_damaged_npz(tmp_path, data, fragment):
    path = tmp_path / "t.npz"
    path.write_bytes(data)
    (tmp_path / "spec.stl").write_text(SPEC)
    err = _error("monitor", tmp_path / "spec.stl", path)
    assert err.startswith(f"{path}: error: ") and fragment in err, err


@pytest.mark.parametrize("text", [
    '{"layers": []}', '[1, 2]', '{"layers": [{"weight": 1, "bias": 1}]}',
    '{"layers": [{"weight": [[1]], "bias": [[1]]}]}', "[" * 100_000 + "]" * 100_000])
def test_malformed_weights_json(tmp_path, text):
    w = tmp_path / "w.json"
    w.write_text(text)
    assert _error("simulate", _task(tmp_path), "--weights", w).startswith(
        f"{w}: error: not a controller weights file")


def test_an_output_folder_that_cannot_be_created_is_named(tmp_path):
    task = _task(tmp_path)
    blocker = tmp_path / "file"
    blocker.write_text("")
    assert _error("simulate", task, "--csv", blocker / "csv") == \
        f"{blocker / 'csv'}: error: cannot write: a component of the path is not a directory"
    assert _error("simulate", task, "--plot", blocker / "p.png").startswith(f"{blocker / 'p.png'}: error: ")
