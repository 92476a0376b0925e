"""The backend options without Ray: refused clearly where they cannot apply."""

from __future__ import annotations

import importlib.util
from pathlib import Path

import pytest

from .cli_util import invoke

ROOT = Path(__file__).resolve().parents[1]


def test_unknown_backend_is_refused(tmp_path):
    r = invoke("verify", tmp_path / "missing.pt", "--backend", "slurm")
    assert r.exit_code == 1
    assert "--backend must be local or ray, got `slurm`" in r.stderr


def test_address_needs_the_ray_backend(tmp_path):
    r = invoke("verify", tmp_path / "missing.pt", "--address", "10.0.0.1:6379")
    assert r.exit_code == 1
    assert "--address names a Ray cluster" in r.stderr


@pytest.mark.skipif(importlib.util.find_spec("ray") is not None, reason="Ray is installed")
def test_ray_backend_without_ray_names_the_extra(tmp_path):
    r = invoke("verify", tmp_path / "missing.pt", "--backend", "ray")
    assert r.exit_code == 1
    assert "pip install 'stlsynth[ray]'" in r.stderr


def test_core_never_imports_ray():
    import subprocess
    import sys
    code = ("import sys, stlsynth.cli, stlsynth.verify, stlsynth.train.portfolio, stlsynth.backends; "
            "assert 'ray' not in sys.modules, 'ray imported'")
    subprocess.run([sys.executable, "-c", code], check=True, cwd=ROOT)
