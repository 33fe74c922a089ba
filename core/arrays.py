"""Read-only arrays for the frozen result types: a frozen dataclass that holds a writable numpy
array is only shallowly immutable (``result.q[0] = ...`` would change a verified stream)."""

from __future__ import annotations

import dataclasses

import numpy as np


def read_only(value):
    """``value``'s numpy arrays (itself, or inside a tuple) made read-only, in place; returns ``value``."""
    if isinstance(value, np.ndarray):
        value.flags.writeable = False
    elif isinstance(value, tuple):
        for v in value:
            read_only(v)
    return value


def freeze_arrays(obj) -> None:
    """Every numpy array field of the dataclass instance ``obj`` (and those in its tuple fields)
    made read-only; called by each frozen result type's ``__post_init__``."""
    for f in dataclasses.fields(obj):
        read_only(getattr(obj, f.name))
