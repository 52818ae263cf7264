"""Checks for configuration dataclasses, so every bad number is reported the same way:
"<Class>.<field> must be a finite number > 0, got <value>"."""

from __future__ import annotations

import math
from numbers import Real


def _finite_number(v) -> bool:
    return isinstance(v, Real) and not isinstance(v, bool) and math.isfinite(v)


def require_positive(obj, *names: str) -> None:
    """Raise ValueError unless each named field of obj is a finite number > 0."""
    for name in names:
        v = getattr(obj, name)
        if not (_finite_number(v) and v > 0):
            raise ValueError(f"{type(obj).__name__}.{name} must be a finite number > 0, got {v!r}")


def require_non_negative(obj, *names: str) -> None:
    """Raise ValueError unless each named field of obj is a finite number >= 0."""
    for name in names:
        v = getattr(obj, name)
        if not (_finite_number(v) and v >= 0):
            raise ValueError(f"{type(obj).__name__}.{name} must be a finite number >= 0, got {v!r}")
