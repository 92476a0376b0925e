"""A truncated or garbled controller.pt is "FILE: error: not a stlsynth checkpoint (...)" (or,
where the bytes still decode, any other one-line error or a clean load) -- never a traceback
from torch's readers.  A planted global is still refused as such."""

from __future__ import annotations

from pathlib import Path

import pytest
import torch

from ..cli_util import invoke
from stlsynth.errors import StlsynthError
from stlsynth.train.checkpoint import load_checkpoint

ROOT = Path(__file__).resolve().parents[2]
DUBINS10 = ROOT / "specs" / "dubins_10" / "task.toml"


@pytest.fixture(scope="module")
def real(tmp_path_factory) -> bytes:
    out = tmp_path_factory.mktemp("run")
    r = invoke("train", DUBINS10, "--out", out, "--json", "--max-iterations", "1", "--set", "train.lr=1e-4")
    assert r.exit_code == 2, r.stderr
    return (out / "controller.pt").read_bytes()


def test_truncation_at_any_offset_is_not_a_checkpoint(real, tmp_path):
    bad = tmp_path / "controller.pt"
    cuts = sorted({*range(0, len(real), max(1, len(real) // 150)), 1, len(real) - 1, len(real) - 22})
    for cut in cuts:
        bad.write_bytes(real[:cut])
        with pytest.raises(StlsynthError) as exc:
            load_checkpoint(bad)
        assert str(exc.value).startswith(f"{bad}: error: not a stlsynth checkpoint ("), (cut, str(exc.value))


def test_corruption_at_any_offset_loads_or_is_one_line(real, tmp_path):
    bad = tmp_path / "controller.pt"
    refused = 0
    for off in range(0, len(real), max(1, len(real) // 200)):
        b = bytearray(real)
        b[off] ^= 0xFF
        bad.write_bytes(bytes(b))
        try:
            load_checkpoint(bad)
        except StlsynthError as exc:
            refused += 1
            assert str(exc).startswith(f"{bad}: error: ") and "\n" not in str(exc), off
    assert refused > 0


@pytest.mark.parametrize("cut", [0.1, 0.5, 0.9, 0.999])
@pytest.mark.parametrize("cmd", ["simulate", "verify", "export"])
def test_cli_on_a_truncated_checkpoint(real, tmp_path, cut, cmd):
    bad = tmp_path / "controller.pt"
    bad.write_bytes(real[:int(len(real) * cut)])
    extra = {"simulate": [], "verify": ["--samples", "10"],
             "export": ["--format", "json", "--out", tmp_path / "c.json"]}[cmd]
    r = invoke(cmd, bad, *extra)
    assert r.exit_code == 1 and r.stderr.startswith(f"{bad}: error: not a stlsynth checkpoint (")
    assert len(r.stderr.splitlines()) == 1 and "Traceback" not in r.stderr
    assert not (tmp_path / "c.json").exists()


def test_resume_from_a_truncated_checkpoint(real, tmp_path):
    out = tmp_path / "run"
    out.mkdir()
    (out / "controller.pt").write_bytes(real[:len(real) // 2])
    r = invoke("train", DUBINS10, "--out", out, "--resume")
    assert r.exit_code == 1 and "not a stlsynth checkpoint" in r.stderr


class Evil:
    def __reduce__(self):
        return (print, ("pwned",))


def test_a_planted_global_is_still_refused_as_such(tmp_path):
    evil = tmp_path / "evil.pt"
    torch.save({"format": "stlsynth-controller", "x": Evil()}, evil)
    with pytest.raises(StlsynthError, match="refusing to load: it references `(builtins\\.)?print`"):
        load_checkpoint(evil)


def test_torch_warnings_about_a_garbled_file_are_not_shown(tmp_path):
    """A flipped byte in data.pkl's protocol header made torch warn "Detected pickle protocol 175"
    on stderr before stlsynth's own one-line error (found by tests/test_fuzz_cli.py)."""
    import io
    buf = io.BytesIO()
    torch.save({"format": "x"}, buf)
    raw = bytearray(buf.getvalue())
    start = raw.index(b"\x80\x02", raw.index(b"data.pkl"))  # the PROTO opcode and protocol 2
    raw[start + 1] = 175
    path = tmp_path / "c.pt"
    path.write_bytes(bytes(raw))
    r = invoke("simulate", path, "--json")
    assert r.exit_code == 1 and r.stderr.startswith(f"{path}: error: "), r.stderr
    assert len(r.stderr.strip().splitlines()) == 1, r.stderr
