"""The hypothesis profiles of conftest.py do what they say: ``ci`` replays one example set
whatever ``--hypothesis-seed``; ``explore`` draws new examples per seed, even for a test whose
own ``@settings`` says ``derandomize=True`` (issue 21: seeded reruns had explored nothing)."""

import os
import shutil
import subprocess
import sys
from pathlib import Path

TEST = '''
import os
from hypothesis import given, settings, strategies as st

@settings(max_examples=8, derandomize=True)
@given(st.integers(-10**9, 10**9))
def test_draw(x):
    with open(os.environ["DRAWS"], "a") as f:
        f.write(f"{x}\\n")
'''


def _draws(tmp_path: Path, profile: str, seed: int) -> list[str]:
    folder = tmp_path / "suite"
    if not folder.exists():
        folder.mkdir()
        shutil.copy(Path(__file__).with_name("conftest.py"), folder / "conftest.py")
        (folder / "test_draw.py").write_text(TEST)
    out = tmp_path / f"{profile}-{seed}.txt"
    out.unlink(missing_ok=True)
    env = {**os.environ, "HYPOTHESIS_PROFILE": profile, "DRAWS": str(out),
           "HYPOTHESIS_EXPLORE_FACTOR": "1"}
    r = subprocess.run([sys.executable, "-m", "pytest", "-q", "-p", "no:cacheprovider",
                        f"--hypothesis-seed={seed}", str(folder)],
                       env=env, capture_output=True, text=True, cwd=tmp_path)
    assert r.returncode == 0, r.stdout + r.stderr
    return out.read_text().split()


def test_ci_profile_replays_one_example_set(tmp_path):
    assert _draws(tmp_path, "ci", 1) == _draws(tmp_path, "ci", 2)


def test_explore_profile_honours_the_seed_over_a_tests_own_derandomize(tmp_path):
    one, two = _draws(tmp_path, "explore", 1), _draws(tmp_path, "explore", 2)
    assert one != two
    assert _draws(tmp_path, "explore", 1) == one  # the same seed replays the same examples
