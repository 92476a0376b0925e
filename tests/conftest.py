"""Hypothesis profiles: a deterministic one for CI, a random one for exploration.

- ``ci`` (the default): ``derandomize=True``, so every run replays the same examples per test and
  CI is reproducible.  It ignores ``--hypothesis-seed``: a "seeded rerun" under it explores nothing
  new.
- ``explore`` (``HYPOTHESIS_PROFILE=explore``, or ``--hypothesis-profile=explore``): random
  examples, ``--hypothesis-seed=N`` honoured (the same seed replays the same examples), and each
  test's ``max_examples`` multiplied by ``HYPOTHESIS_EXPLORE_FACTOR`` (default 5).  Run it as
  ``make test-explore SEED=N``; a failure prints its seed and a ``@reproduce_failure`` blob.

Neither keeps an example database, and neither has a deadline (numba compiles on first use).
"""

import os

from hypothesis import HealthCheck, settings

_COMMON = dict(
    database=None,
    deadline=None,
    print_blob=True,
    suppress_health_check=[HealthCheck.too_slow, HealthCheck.data_too_large],
)
settings.register_profile("ci", derandomize=True, max_examples=100, **_COMMON)
settings.register_profile("explore", derandomize=False, max_examples=100, **_COMMON)
settings.load_profile(os.environ.get("HYPOTHESIS_PROFILE", "ci"))


def pytest_collection_modifyitems(config, items):
    """Under ``explore``, scale every hypothesis test's ``max_examples`` and turn off its
    ``derandomize`` (most set their own ``@settings``, whose values a profile does not override:
    a test's own ``derandomize=True`` would replay one example set whatever the seed)."""
    if settings.get_current_profile_name() != "explore":
        return
    factor = int(os.environ.get("HYPOTHESIS_EXPLORE_FACTOR", "5"))
    seen = set()
    for item in items:
        fn = getattr(item, "obj", None)
        own = getattr(fn, "_hypothesis_internal_use_settings", None)
        if own is None or id(fn) in seen:
            continue
        seen.add(id(fn))
        fn._hypothesis_internal_use_settings = settings(own, max_examples=own.max_examples * factor,
                                                            derandomize=False)
