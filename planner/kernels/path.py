"""Compiled point-to-segment distances for the path geometry's blend sizes and deviation checks,
the follower's distance from its path and the grasp check's nearest point of a handle's path.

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
def polyline_blend_deviations(c, x, A, C, B):
    """(n,): for each corner i, the largest distance over the samples ``x`` (M,) of the planar
    polynomial curve with coefficients ``c`` (K, 2n; descending powers, column 2i + d for
    coordinate d, evaluated by Horner's rule as ``numpy.polyval``) from the nearer of the legs
    A[i]-C[i], C[i]-B[i] (n, 2): ``leg_distances`` of the evaluated points, without storing them."""
    K = c.shape[0]
    n = A.shape[0]
    out = np.empty(n)
    p = np.empty(2)
    for i in range(n):
        worst = -np.inf
        for m in range(x.shape[0]):
            for d in range(2):
                y = 0.0
                for k in range(K):
                    y = y * x[m] + c[k, 2 * i + d]
                p[d] = y
            dist = min(_segment_distance(p, A[i], C[i]), _segment_distance(p, C[i], B[i]))
            worst = max(worst, dist)
        out[i] = worst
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


@njit(cache=True)
def nearest_on_polyline(Q, P, j):
    """Distance (N,) and point (N, k) of each Q[i] nearest on the two polyline segments of P (n, k)
    that meet at its nearest vertex j[i] (P[j-1]-P[j], P[j]-P[j+1], clipped to the polyline's
    ends); on a tie the first. The follower's path deviation (``setpoints.path_deviation``)."""
    N, k = Q.shape
    n = P.shape[0]
    best = np.full(N, np.inf)
    proj = np.empty((N, k))
    X = np.empty(k)
    for i in range(N):
        for side in range(2):
            lo = min(max(j[i] - 1 + side, 0), n - 2)
            dot = 0.0
            ab2 = 0.0
            for c in range(k):
                ab = P[lo + 1, c] - P[lo, c]
                dot += (Q[i, c] - P[lo, c]) * ab
                ab2 += ab * ab
            u = min(max(dot / max(ab2, 1e-300), 0.0), 1.0)
            s = 0.0
            for c in range(k):
                X[c] = P[lo, c] + u * (P[lo + 1, c] - P[lo, c])
                r = Q[i, c] - X[c]
                s += r * r
            d = math.sqrt(s)
            if d < best[i]:
                best[i] = d
                proj[i] = X
    return best, proj


@njit(cache=True)
def nearest_pieces(X, A, D, L2):
    """For each point X[i] (S, k), the nearest of the polyline's pieces A[m] -> A[m] + D[m] (M, k;
    L2 (M,) their squared lengths, floored): its index (first on a tie), the fraction along it
    (clipped to [0, 1]) and the distance. The grasp check's nearest point of the handle's path
    (``constrained_path.handle_deviation``), without the (S, M, k) arrays of its numpy form."""
    S, k = X.shape
    M = A.shape[0]
    idx = np.zeros(S, np.int64)
    frac = np.zeros(S)
    dist = np.full(S, np.inf)
    for i in range(S):
        for m in range(M):
            dot = 0.0
            for c in range(k):
                dot += (X[i, c] - A[m, c]) * D[m, c]
            u = min(max(dot / L2[m], 0.0), 1.0)
            r2 = 0.0
            for c in range(k):
                r = (X[i, c] - A[m, c]) - u * D[m, c]
                r2 += r * r
            d = math.sqrt(r2)
            if d < dist[i]:
                dist[i], idx[i], frac[i] = d, m, u
    return idx, frac, dist


def warm() -> None:
    P = np.zeros((1, 2, 2))
    A = np.zeros((1, 2))
    leg_distances(P, A, A + 1.0, A + 2.0)
    leg_distances(np.zeros((1, 2, 6)), np.zeros((1, 6)), np.ones((1, 6)), np.full((1, 6), 2.0))
    polyline_blend_deviations(np.zeros((6, 2)), np.zeros(3), A, A + 1.0, A + 2.0)
    nearest_on_polyline(np.zeros((1, 6)), np.ones((2, 6)), np.zeros(1, np.int64))
    nearest_pieces(np.zeros((1, 3)), np.zeros((1, 3)), np.ones((1, 3)), np.ones(1))
