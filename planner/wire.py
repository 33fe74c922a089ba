"""Strict JSON for the wire: the one conversion every reply, file and log line goes through."""

from __future__ import annotations

import math

import numpy as np


def jsonable(x):
    """NaN/inf -> null, numpy scalars and arrays -> Python, tuples -> lists (recursively)."""
    if isinstance(x, float):
        return x if math.isfinite(x) else None
    if isinstance(x, dict):
        return {k: jsonable(v) for k, v in x.items()}
    if isinstance(x, (list, tuple)):
        return [jsonable(v) for v in x]
    if isinstance(x, np.generic):
        return jsonable(x.item())
    if isinstance(x, np.ndarray):
        return jsonable(x.tolist())
    return x
