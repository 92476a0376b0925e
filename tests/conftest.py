"""Deterministic hypothesis settings for the semantics tests (no example database, no deadline)."""

from hypothesis import HealthCheck, settings

settings.register_profile(
    "stlsynth",
    derandomize=True,
    database=None,
    deadline=None,
    max_examples=100,
    print_blob=True,
    suppress_health_check=[HealthCheck.too_slow, HealthCheck.data_too_large],
)
settings.load_profile("stlsynth")
