"""JSON for reports: nested dicts, lists and tuples with non-finite floats as null (JSON has no NaN)."""

from __future__ import annotations

import math


def jsonable(o):
    """`o` with every tuple a list and every NaN/inf float None; other values as they are."""
    if isinstance(o, dict):
        return {k: jsonable(v) for k, v in o.items()}
    if isinstance(o, (list, tuple)):
        return [jsonable(v) for v in o]
    if isinstance(o, float) and not math.isfinite(o):
        return None
    return o
