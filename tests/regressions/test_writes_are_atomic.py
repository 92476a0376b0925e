"""Every output goes through the atomic writer, which never touches the process umask, and a
failed write (full disk, a folder that cannot be created) is one line naming the path, with no
temporary file left behind."""

from __future__ import annotations

import errno
import os
import threading
from pathlib import Path

import pytest

from ..cli_util import invoke
from stlsynth import atomic
from stlsynth.errors import StlsynthError

ROOT = Path(__file__).resolve().parents[2]
DUBINS10 = ROOT / "specs" / "dubins_10" / "task.toml"


def _current_umask() -> int:
    mask = os.umask(0o022)
    os.umask(mask)
    return mask


def test_atomic_write_leaves_the_umask_alone(tmp_path, monkeypatch):
    mask = _current_umask()

    def no_umask(_):
        raise AssertionError("atomic_write changed the process umask")
    monkeypatch.setattr(os, "umask", no_umask)
    errors = []

    def worker(i):
        try:
            for k in range(20):
                atomic.atomic_text(tmp_path / f"f{i}_{k}.txt", "x")
        except BaseException as exc:  # noqa: BLE001 - reported below
            errors.append(exc)
    threads = [threading.Thread(target=worker, args=(i,)) for i in range(4)]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    assert not errors, errors
    files = sorted(tmp_path.iterdir())
    assert len(files) == 80 and all(not f.name.endswith(".tmp") for f in files)
    assert {f.stat().st_mode & 0o777 for f in files} == {0o666 & ~mask}


def _full_disk_after(monkeypatch, name_part: str, nbytes: int = 10):
    """Writing a file whose name contains `name_part` fails with ENOSPC after `nbytes` bytes."""
    real = Path.write_text

    def write_text(self, data, *args, **kwargs):
        if name_part in self.name:
            real(self, data[:nbytes], *args, **kwargs)
            raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC))
        return real(self, data, *args, **kwargs)
    monkeypatch.setattr(Path, "write_text", write_text)


def test_full_disk_is_one_line_and_leaves_no_tmp(tmp_path, monkeypatch):
    _full_disk_after(monkeypatch, "report")
    with pytest.raises(StlsynthError, match="no space left on the device") as exc:
        atomic.atomic_text(tmp_path / "report.json", "{}" * 100)
    assert str(exc.value) == f"{tmp_path / 'report.json'}: error: cannot write: no space left on the device"
    assert list(tmp_path.iterdir()) == []


def test_simulate_csv_on_a_full_disk(tmp_path, monkeypatch):
    _full_disk_after(monkeypatch, "trajectory_0002")
    out = tmp_path / "csv"
    r = invoke("simulate", DUBINS10, "--samples", "5", "--csv", out)
    assert r.exit_code == 1 and len(r.stderr.splitlines()) == 1, r.stderr
    assert r.stderr.startswith(f"{out / 'trajectory_0002.csv'}: error: cannot write: no space left on the device")
    assert sorted(p.name for p in out.iterdir()) == ["trajectory_0000.csv", "trajectory_0001.csv"]


def test_simulate_csv_checks_every_target_first(tmp_path):
    out = tmp_path / "csv"
    out.mkdir()
    (out / "trajectory_0003.csv").write_text("mine\n")
    r = invoke("simulate", DUBINS10, "--samples", "5", "--csv", out)
    assert r.exit_code == 1 and "trajectory_0003.csv exists" in r.stderr
    assert sorted(p.name for p in out.iterdir()) == ["trajectory_0003.csv"]  # nothing written


@pytest.mark.parametrize("cmd", ["train", "simulate", "verify", "plot"])
def test_an_output_folder_that_cannot_be_created(tmp_path, cmd):
    blocker = tmp_path / "file"
    blocker.write_text("a file, not a folder\n")
    target = blocker / "sub"
    if cmd == "train":
        r = invoke("train", DUBINS10, "--out", target, "--max-iterations", "1")
    elif cmd == "simulate":
        r = invoke("simulate", DUBINS10, "--csv", target)
    elif cmd == "plot":
        r = invoke("simulate", DUBINS10, "--plot", target / "p.png")
    else:
        run = tmp_path / "run"
        assert invoke("train", DUBINS10, "--out", run, "--max-iterations", "1").exit_code == 2
        r = invoke("verify", run / "controller.pt", "--samples", "10", "--out", target)
    assert r.exit_code == 1 and len(r.stderr.splitlines()) == 1, r.stderr
    assert r.stderr.startswith(str(blocker)) and ": error: " in r.stderr, r.stderr


def test_plots_are_written_through_a_temporary_file(tmp_path, monkeypatch):
    from matplotlib.figure import Figure
    real = Figure.savefig
    seen = []

    def savefig(self, fname, *args, **kwargs):
        seen.append(Path(fname))
        return real(self, fname, *args, **kwargs)
    monkeypatch.setattr(Figure, "savefig", savefig)
    run = tmp_path / "run"
    assert invoke("train", DUBINS10, "--out", run, "--max-iterations", "1").exit_code == 2
    assert invoke("verify", run / "controller.pt", "--samples", "20").exit_code in (0, 2)
    assert invoke("simulate", DUBINS10, "--plot", tmp_path / "sim.svg").exit_code == 0
    assert len(seen) == 6 and all(p.name.endswith(".tmp") for p in seen), seen
    assert {p.parent for p in seen} == {run, tmp_path}
    for f in (run / "learning_curve.png", run / "trajectories.png", run / "signals.png",
              run / "robustness_hist.png", run / "verify_signals.png"):
        assert f.read_bytes().startswith(b"\x89PNG")
    assert b"<svg" in (tmp_path / "sim.svg").read_bytes()[:500]
    assert not [p for p in (*run.iterdir(), *tmp_path.iterdir()) if p.name.endswith(".tmp")]


def test_history_truncation_on_resume_is_atomic(tmp_path, monkeypatch):
    from stlsynth.train import rundir
    out = tmp_path / "run"
    assert invoke("train", DUBINS10, "--out", out, "--max-iterations", "1").exit_code == 2
    with (out / "history.jsonl").open("a") as fh:
        fh.write('{"iteration": 7}\n')  # written after the checkpoint, before a crash
    written = []
    monkeypatch.setattr(rundir, "atomic_text", lambda p, t: written.append(Path(p).name) or atomic.atomic_text(p, t))
    assert invoke("train", DUBINS10, "--out", out, "--resume", "--max-iterations", "2").exit_code == 2
    assert written[0] == "history.jsonl"
    assert [__import__("json").loads(l)["iteration"] for l in (out / "history.jsonl").read_text().splitlines()] == [1, 2]
