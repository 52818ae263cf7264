"""`Frozen`: the base of the frozen dataclasses in pilot.compiled's modules, so they pickle and
copy through their constructor.

mypyc compiles a dataclass to a native class, and a native class restores a pickle by setting
each field, which a frozen dataclass refuses (FrozenInstanceError): a worker's result holding a
switch event, or copy.deepcopy of a config, would fail. A pickle that names the class and its
field values (what `__reduce__` here gives) loads the same compiled and from source, in either
direction. Every field must be an __init__ argument in field order (a plain dataclass's)."""

from __future__ import annotations

import dataclasses


class Frozen:
    def __reduce__(self) -> tuple:
        return (type(self), tuple([getattr(self, f.name) for f in dataclasses.fields(self)]))  # type: ignore[arg-type]
