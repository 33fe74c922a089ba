"""Compiled point-to-segment distances for the path geometry's blend sizes and deviation checks.

The reference is ``planner.path_geometry``'s numpy formulation (``_segment_distance``), which this
kernel computes with the same operations in the same order (sums over a point's coordinates
left to right, as numpy reduces fewer than eight values), so the blends, and the path, are the
reference's bit for bit (tests compare them). Units: those of the points (rad in joint space).
"""
from __future__ import annotations

import planner.kernels  # noqa: F401  (chooses the numba cache directory before numba loads)

import math

import numpy as np
from numba import njit


@njit(cache=True)
def leg_distances(P, A, C, B):
    """(n, M): distance of each point P[i, m] (n, M, k) from the nearer of the legs A[i]-C[i], C[i]-B[i]."""
    n, M, k = P.shape
    out = np.empty((n, M))
    for i in range(n):
        for m in range(M):
            d1 = _segment_distance(P[i, m], A[i], C[i])
            d2 = _segment_distance(P[i, m], C[i], B[i])
            out[i, m] = min(d1, d2)
    return out


@njit(cache=True)
def _segment_distance(p, a, b):
    k = p.shape[0]
    dot = 0.0
    ab2 = 0.0
    for j in range(k):
        ab = b[j] - a[j]
        dot += (p[j] - a[j]) * ab
        ab2 += ab * ab
    t = dot / max(ab2, 1e-300)
    t = min(max(t, 0.0), 1.0)
    s = 0.0
    for j in range(k):
        r = (p[j] - a[j]) - t * (b[j] - a[j])
        s += r * r
    return math.sqrt(s)


def warm() -> None:
    P = np.zeros((1, 2, 2))
    A = np.zeros((1, 2))
    leg_distances(P, A, A + 1.0, A + 2.0)
    leg_distances(np.zeros((1, 2, 6)), np.zeros((1, 6)), np.ones((1, 6)), np.full((1, 6), 2.0))
