"""The compiled fast path (numba): rollouts and sampled-trajectory gradients at machine speed.

The torch engine stays the reference semantics; this one must agree with it (tests/test_fast.py).
"""
