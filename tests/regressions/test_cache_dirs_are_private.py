"""What stlsynth caches is executed (kernels) or unpickled (the parser's tables) later, so it
lives in a folder only this user can write (issue 15): created 0700, refused when another user
owns it or others can write it; lark's own cache was a predictable file in the shared /tmp.
The kernel cache key covers every source file a kernel is built from and stlsynth's version.
"""

from __future__ import annotations

import os
import re
import stat
import tempfile
from pathlib import Path

import lark
import pytest
import torch

from stlsynth import cache
from stlsynth.fast import build
from stlsynth.spec import parser
from stlsynth.task import load_task
from stlsynth.artifacts import build_controller_for, make_engine
from stlsynth.train.run import engine_description
from stlsynth.errors import StlsynthError

ROOT = Path(__file__).resolve().parents[2]


def mode(path: Path) -> int:
    return stat.S_IMODE(os.stat(path).st_mode)


def test_created_0700(tmp_path, monkeypatch):
    monkeypatch.setenv("STLSYNTH_CACHE", str(tmp_path / "deep" / "c"))
    old = os.umask(0)  # even with a permissive umask
    try:
        kernels = build.cache_dir()
    finally:
        os.umask(old)
    assert kernels == tmp_path / "deep" / "c" / "kernels"
    assert mode(kernels) == 0o700 and mode(kernels.parent) == 0o700


@pytest.mark.parametrize("bad", [0o777, 0o770, 0o702])
def test_refused_when_others_can_write(tmp_path, monkeypatch, bad):
    root = tmp_path / "c"
    root.mkdir()
    os.chmod(root, bad)
    monkeypatch.setenv("STLSYNTH_CACHE", str(root))
    with pytest.raises(cache.UnsafeCache, match="writable by other users"):
        build.cache_dir()
    assert not (root / "kernels").exists()
    os.chmod(root, 0o700)
    (root / "kernels").mkdir(mode=0o700)
    os.chmod(root / "kernels", 0o777)  # a sub-folder too
    with pytest.raises(cache.UnsafeCache, match="kernels is writable"):
        build.cache_dir()


def test_refused_when_owned_by_another_user(tmp_path, monkeypatch):
    monkeypatch.setenv("STLSYNTH_CACHE", str(tmp_path / "c"))
    (tmp_path / "c").mkdir(mode=0o700)
    monkeypatch.setattr(cache, "_uid", lambda: os.geteuid() + 1)
    with pytest.raises(cache.UnsafeCache, match="belongs to another user"):
        cache.private_dir()


def test_unsafe_cache_falls_back_to_torch_and_says_why(tmp_path, monkeypatch):
    root = tmp_path / "shared"
    root.mkdir()
    os.chmod(root, 0o777)
    monkeypatch.setenv("STLSYNTH_CACHE", str(root))
    monkeypatch.setattr(build, "_loaded", {})
    task = load_task(ROOT / "specs" / "dubins_10" / "task.toml")
    ctrl = build_controller_for(task, 0)
    engine = make_engine(task, ctrl, torch.float64, "cpu", "auto")
    desc = engine_description(engine)
    assert type(engine).__name__ == "TorchEngine"
    assert desc.startswith("torch engine on cpu (compiled engine unavailable: cache folder ")
    assert "writable by other users" in desc
    with pytest.raises(StlsynthError, match="--engine numba: cache folder .* writable by other users"):
        make_engine(task, ctrl, torch.float64, "cpu", "numba")
    assert engine_description(make_engine(task, ctrl, torch.float64, "cpu", "torch")) == "torch engine on cpu"
    assert list(root.iterdir()) == []


def test_kernel_key_covers_sources_and_version(monkeypatch):
    deps = set(build.DEPENDS)
    assert {"kernels.py.in", "vmath.py", "codegen.py", "build.py"} <= deps
    imported = re.findall(r"from stlsynth\.fast\.(\w+) import", build.HEADER)
    assert imported and {f"{m}.py" for m in imported} <= deps  # whatever the generated module imports
    key = build._depends_hash.__wrapped__()
    monkeypatch.setattr(build, "__version__", "99.0")
    assert build._depends_hash.__wrapped__() != key
    monkeypatch.undo()
    real = build.resources.files

    class Edited:
        def __init__(self, pkg):
            self.pkg = real(pkg)

        def joinpath(self, name):
            p = self.pkg.joinpath(name)
            if name != "vmath.py":
                return p

            class Changed:
                def read_bytes(self):
                    return p.read_bytes() + b"# edited\n"
            return Changed()
    monkeypatch.setattr(build.resources, "files", Edited)
    assert build._depends_hash.__wrapped__() != key


def test_grammar_cache_is_private(tmp_path, monkeypatch):
    """Lark reads and writes its tables only in the private folder, never the shared temp dir."""
    shared = tmp_path / "tmp"
    shared.mkdir()
    monkeypatch.setattr(tempfile, "gettempdir", lambda: str(shared))
    opened = []
    real_open = lark.lark.FS.open
    monkeypatch.setattr(lark.lark.FS, "open", lambda name, mode="r", **kw: (opened.append(name), real_open(name, mode, **kw))[1])
    monkeypatch.setenv("STLSYNTH_CACHE", str(tmp_path / "c"))
    for _ in range(2):  # written, then read back
        p = parser._parser.__wrapped__()
        assert p.parse("always[0, 1] x >= 0")
    assert opened and all(Path(f).parent == tmp_path / "c" for f in opened), opened
    assert mode(tmp_path / "c") == 0o700 and list(shared.iterdir()) == []
    # an unsafe folder: no cache at all (slower start, same parser)
    opened.clear()
    os.chmod(tmp_path / "c", 0o777)
    assert parser._parser.__wrapped__().parse("x >= 0") and opened == []
    assert list(shared.iterdir()) == []
