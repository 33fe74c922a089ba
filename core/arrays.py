"""Read-only arrays for the frozen result types: a frozen dataclass that holds a writable numpy array
is only shallowly immutable (``result.q[0] = ...`` would change a verified stream)."""

from __future__ import annotations

import dataclasses

import numpy as np


def read_only(value):
    """A read-only view of ``value`` (an array, or a plain tuple of them, nested); anything else as it is.
    A view, not a copy: the caller's own array stays as it was (writable if it was)."""
    if isinstance(value, np.ndarray):
        if not value.flags.writeable:
            return value
        view = value.view()
        view.flags.writeable = False
        return view
    if type(value) is tuple and any(isinstance(v, (np.ndarray, tuple)) for v in value):
        return tuple(read_only(v) for v in value)
    return value


def freeze_arrays(obj) -> None:
    """Every numpy array field of the (frozen) dataclass instance ``obj``, and those in its tuple fields,
    replaced by a read-only view; called by each frozen result type's ``__post_init__``."""
    for f in dataclasses.fields(obj):
        value = getattr(obj, f.name)
        frozen = read_only(value)
        if frozen is not value:
            object.__setattr__(obj, f.name, frozen)


def kernel_input(value, dtype=float) -> np.ndarray:
    """``value`` as a C-contiguous, writable array for a compiled kernel: numba compiles one
    signature per read-only combination of its arguments, so a read-only result array is copied
    (a few microseconds) rather than costing a compilation at first use."""
    return np.require(value, dtype=dtype, requirements=("C", "W"))
