"""Strict JSON for everything stlsynth prints or writes.

JSON has no infinity or NaN, yet robustness can be +-inf (a spec that folds to `true` or
`false`, a diverged trajectory).  Python's `json` would emit `Infinity`, which strict parsers
(jq, JavaScript, Go) reject, so non-finite floats are written as the strings "inf", "-inf" and
"nan" -- `float()` in Python reads them back.
"""

from __future__ import annotations

import json
import math


def _clean(x):
    if isinstance(x, float) and not math.isfinite(x):
        return "nan" if math.isnan(x) else ("inf" if x > 0 else "-inf")
    if isinstance(x, dict):
        return {k: _clean(v) for k, v in x.items()}
    if isinstance(x, (list, tuple)):
        return [_clean(v) for v in x]
    return x


def dumps(obj, **kw) -> str:
    """`json.dumps` that never writes Infinity/NaN (see the module docstring)."""
    return json.dumps(_clean(obj), allow_nan=False, **kw)


_NON_FINITE = {"inf": math.inf, "-inf": -math.inf, "nan": math.nan}


def restore(x):
    """The inverse of `dumps`' cleaning for records whose strings are never "inf", "-inf" or
    "nan" otherwise (the warm start's record in a checkpoint): those strings become floats."""
    if isinstance(x, str):
        return _NON_FINITE.get(x, x)
    if isinstance(x, dict):
        return {k: restore(v) for k, v in x.items()}
    if isinstance(x, list):
        return [restore(v) for v in x]
    return x
