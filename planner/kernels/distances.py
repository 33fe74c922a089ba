"""Compiled exact distances of the collision checker's primitives, and its per-pair kinds.

Segment-segment, point-box, segment-box and box-box distances with their separating-axis bounds,
and the pair kinds built on them. The reference is ``planner.collision_reference`` (with
``collision_models.geometry``); python-fcl stays the authority for every pair the values here do
not decide (tests hold both against python-fcl and brute force).

Conventions (all metres, base frame): a moving body is a segment (ends ``A``, ``B`` per state)
swept by a radius; world bodies are segments ``wp0 -> wp1`` with radius ``wr`` (spheres, capsules,
and the enclosing capsule of cylinders) or boxes (centre ``wc``, axes ``wR`` as columns, half
extents ``wh``); an attached box has its pose per state (``BC``, ``BR``) and half extents ``mbh``.
The values here are signed distances without margins; ``lb``/``ub`` bound them, equal where exact.

Pair kinds (``ekind``): 0 capsule-capsule exact (both bodies are their segment + radius),
1 capsule-capsule where one side is only enclosed (a cylinder), 2 a box against an exact moving
capsule, 3 a box against an enclosing capsule (an attached cylinder: a lower bound only), 4 an
attached box against a box, 5 an attached box against a capsule or sphere. Kinds 0, 2, 4, 5 are
exact (0 also deep inside; 2, 5 while separated; 4 separated and penetrating).
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

SEPARATED_M = 1e-9  # a segment distance above this is not a touch: distance - radii is exact


@njit(cache=True)
def segseg(p1x, p1y, p1z, q1x, q1y, q1z, p2x, p2y, p2z, q2x, q2y, q2z):
    """Exact distance between segments p1q1 and p2q2 (closest points by clamped parameters; handles
    degenerate segments). Same case analysis as the numpy reference ``collision_models.geometry.segment_distance``."""
    d1x, d1y, d1z = q1x - p1x, q1y - p1y, q1z - p1z
    d2x, d2y, d2z = q2x - p2x, q2y - p2y, q2z - p2z
    rx, ry, rz = p1x - p2x, p1y - p2y, p1z - p2z
    a = d1x * d1x + d1y * d1y + d1z * d1z
    e = d2x * d2x + d2y * d2y + d2z * d2z
    f = d2x * rx + d2y * ry + d2z * rz
    eps = 1e-14
    if a <= eps and e <= eps:
        s = 0.0
        t = 0.0
    elif a <= eps:
        s = 0.0
        t = min(max(f / e, 0.0), 1.0)
    else:
        c = d1x * rx + d1y * ry + d1z * rz
        if e <= eps:
            t = 0.0
            s = min(max(-c / a, 0.0), 1.0)
        else:
            b = d1x * d2x + d1y * d2y + d1z * d2z
            denom = a * e - b * b
            if denom > eps * max(a * e, eps):
                s = min(max((b * f - c * e) / denom, 0.0), 1.0)
            else:
                s = 0.0
            t = (b * s + f) / e
            if t < 0.0:
                t = 0.0
                s = min(max(-c / a, 0.0), 1.0)
            elif t > 1.0:
                t = 1.0
                s = min(max((b - c) / a, 0.0), 1.0)
    x = rx + d1x * s - d2x * t
    y = ry + d1y * s - d2y * t
    z = rz + d1z * s - d2z * t
    return math.sqrt(x * x + y * y + z * z)


@njit(cache=True)
def _point_box_sq(px, py, pz, h):
    """Squared distance of a point (box frame) to the box of half extents h (0 inside)."""
    ex = max(abs(px) - h[0], 0.0)
    ey = max(abs(py) - h[1], 0.0)
    ez = max(abs(pz) - h[2], 0.0)
    return ex * ex + ey * ey + ez * ez


@njit(cache=True)
def _point_box_signed(px, py, pz, h):
    qx = abs(px) - h[0]
    qy = abs(py) - h[1]
    qz = abs(pz) - h[2]
    out = math.sqrt(max(qx, 0.0) ** 2 + max(qy, 0.0) ** 2 + max(qz, 0.0) ** 2)
    return out + min(max(qx, max(qy, qz)), 0.0)


@njit(cache=True)
def seg_box(ax, ay, az, bx, by, bz, wc, wR, wh, m, ts, lazy=np.inf):
    """(exact distance, separating-axis lower bound, upper bound) of segment ab to a box.

    Exact: the squared distance of a + t (b - a) to the box is a convex piecewise quadratic of t
    whose pieces change where a coordinate crosses a face plane; its minimum lies at a breakpoint or
    at a piece's vertex, so evaluating those candidates gives the distance (0 when they touch).
    The two bounds are the reference's (signed, also valid when penetrating): the largest gap along
    the box axes, and the signed point-to-box distance at both ends and nearest the box centre.
    The box is number ``m`` of the arrays ``wc`` (centres), ``wR`` (axes), ``wh`` (half extents);
    ``ts`` is scratch space for 8 values. When the gap exceeds ``lazy`` only the gap is computed
    (the other two values are then +inf).
    """
    R = wR[m]
    h = (wh[m, 0], wh[m, 1], wh[m, 2])
    ax -= wc[m, 0]
    ay -= wc[m, 1]
    az -= wc[m, 2]
    bx -= wc[m, 0]
    by -= wc[m, 1]
    bz -= wc[m, 2]
    la = (R[0, 0] * ax + R[1, 0] * ay + R[2, 0] * az,
          R[0, 1] * ax + R[1, 1] * ay + R[2, 1] * az,
          R[0, 2] * ax + R[1, 2] * ay + R[2, 2] * az)
    lb = (R[0, 0] * bx + R[1, 0] * by + R[2, 0] * bz,
          R[0, 1] * bx + R[1, 1] * by + R[2, 1] * bz,
          R[0, 2] * bx + R[1, 2] * by + R[2, 2] * bz)
    gap = -np.inf
    for i in range(3):
        g = max(min(la[i], lb[i]) - h[i], -h[i] - max(la[i], lb[i]))
        if g > gap:
            gap = g
    if gap > lazy:
        return np.inf, gap, np.inf
    d = (lb[0] - la[0], lb[1] - la[1], lb[2] - la[2])
    # candidates: the ends, every face-plane crossing in (0, 1), every piece's vertex
    ts[0] = 0.0
    ts[1] = 1.0
    nt = 2
    for i in range(3):
        if d[i] != 0.0:
            t = (h[i] - la[i]) / d[i]
            if 0.0 < t < 1.0:
                ts[nt] = t
                nt += 1
            t = (-h[i] - la[i]) / d[i]
            if 0.0 < t < 1.0:
                ts[nt] = t
                nt += 1
    for u in range(1, nt):  # insertion sort of at most 8 values
        v = ts[u]
        j = u - 1
        while j >= 0 and ts[j] > v:
            ts[j + 1] = ts[j]
            j -= 1
        ts[j + 1] = v
    best = np.inf
    for u in range(nt):
        t = ts[u]
        v = _point_box_sq(la[0] + t * d[0], la[1] + t * d[1], la[2] + t * d[2], h)
        if v < best:
            best = v
    for u in range(nt - 1):
        t0 = ts[u]
        t1 = ts[u + 1]
        tm = 0.5 * (t0 + t1)
        num = 0.0
        den = 0.0
        for i in range(3):
            p = la[i] + tm * d[i]
            if p > h[i]:
                num += (la[i] - h[i]) * d[i]
                den += d[i] * d[i]
            elif p < -h[i]:
                num += (la[i] + h[i]) * d[i]
                den += d[i] * d[i]
        if den > 0.0:
            t = min(max(-num / den, t0), t1)
            v = _point_box_sq(la[0] + t * d[0], la[1] + t * d[1], la[2] + t * d[2], h)
            if v < best:
                best = v
    exact = math.sqrt(best)
    dd = d[0] * d[0] + d[1] * d[1] + d[2] * d[2]
    tmid = 0.0
    if dd > 0.0:
        tmid = min(max(-(la[0] * d[0] + la[1] * d[1] + la[2] * d[2]) / dd, 0.0), 1.0)
    ub = min(_point_box_signed(la[0], la[1], la[2], h), _point_box_signed(lb[0], lb[1], lb[2], h))
    ub = min(ub, _point_box_signed(la[0] + tmid * d[0], la[1] + tmid * d[1], la[2] + tmid * d[2], h))
    return exact, gap, ub


@njit(cache=True)
def _box_extent(R, h, ux, uy, uz):
    """Half width of a box (axes R as columns, half extents h) along the unit direction u."""
    return (h[0] * abs(R[0, 0] * ux + R[1, 0] * uy + R[2, 0] * uz)
            + h[1] * abs(R[0, 1] * ux + R[1, 1] * uy + R[2, 1] * uz)
            + h[2] * abs(R[0, 2] * ux + R[1, 2] * uy + R[2, 2] * uz))


@njit(cache=True)
def box_box(Ca, Ra, Ha, ia, Cb, Rb, Hb, ib, ts, lazy=np.inf):
    """(exact signed distance, separating-axis gap) of box ``ia`` of the arrays (Ca centres, Ra axes
    as columns, Ha half extents) and box ``ib`` of (Cb, Rb, Hb), metres.

    The gap is the largest separation over the 15 candidate axes (both boxes' face normals and the
    cross products of their edge directions): a lower bound of the signed distance everywhere and,
    while the boxes overlap on every axis (they intersect), minus the penetration depth itself (the
    Minkowski difference of two boxes has its face normals among those axes). Separated, the closest
    points lie on an edge of A or at a vertex of B, so the distance is the least of the 12 edges of
    A to box B (``seg_box``) and the 8 vertices of B to box A. As soon as one axis separates by more
    than ``lazy``, (+inf, that separation) is returned: a lower bound above ``lazy``, not the
    largest. ``ts``: scratch space for 8 values."""
    ca = Ca[ia]
    A = Ra[ia]
    ha = Ha[ia]
    cb = Cb[ib]
    B = Rb[ib]
    hb = Hb[ib]
    dx = cb[0] - ca[0]
    dy = cb[1] - ca[1]
    dz = cb[2] - ca[2]
    gap = -np.inf
    for a in range(2):
        for i in range(3):
            ux = A[0, i] if a == 0 else B[0, i]
            uy = A[1, i] if a == 0 else B[1, i]
            uz = A[2, i] if a == 0 else B[2, i]
            g = abs(dx * ux + dy * uy + dz * uz) - _box_extent(A, ha, ux, uy, uz) - _box_extent(B, hb, ux, uy, uz)
            if g > lazy:
                return np.inf, g
            if g > gap:
                gap = g
    for i in range(3):
        for j in range(3):
            ux = A[1, i] * B[2, j] - A[2, i] * B[1, j]
            uy = A[2, i] * B[0, j] - A[0, i] * B[2, j]
            uz = A[0, i] * B[1, j] - A[1, i] * B[0, j]
            L = math.sqrt(ux * ux + uy * uy + uz * uz)
            if L < 1e-9:  # parallel edges: their plane's normal is already a face normal
                continue
            ux /= L
            uy /= L
            uz /= L
            g = abs(dx * ux + dy * uy + dz * uz) - _box_extent(A, ha, ux, uy, uz) - _box_extent(B, hb, ux, uy, uz)
            if g > lazy:
                return np.inf, g
            if g > gap:
                gap = g
    if gap <= 0.0:
        return gap, gap
    best = np.inf
    # the 12 edges of A: along axis i, through the corners (+-1, +-1) of the other two axes
    for i in range(3):
        j = (i + 1) % 3
        l = (i + 2) % 3
        ex, ey, ez = ha[i] * A[0, i], ha[i] * A[1, i], ha[i] * A[2, i]
        for c in range(4):
            sj = 1.0 if c & 1 else -1.0
            sl = 1.0 if c & 2 else -1.0
            ox = ca[0] + sj * ha[j] * A[0, j] + sl * ha[l] * A[0, l]
            oy = ca[1] + sj * ha[j] * A[1, j] + sl * ha[l] * A[1, l]
            oz = ca[2] + sj * ha[j] * A[2, j] + sl * ha[l] * A[2, l]
            d, _, _ = seg_box(ox - ex, oy - ey, oz - ez, ox + ex, oy + ey, oz + ez, Cb, Rb, Hb, ib, ts, best)
            if d < best:
                best = d
    # the 8 vertices of B against A
    for c in range(8):
        s0 = 1.0 if c & 1 else -1.0
        s1 = 1.0 if c & 2 else -1.0
        s2 = 1.0 if c & 4 else -1.0
        vx = cb[0] + s0 * hb[0] * B[0, 0] + s1 * hb[1] * B[0, 1] + s2 * hb[2] * B[0, 2] - ca[0]
        vy = cb[1] + s0 * hb[0] * B[1, 0] + s1 * hb[1] * B[1, 1] + s2 * hb[2] * B[1, 2] - ca[1]
        vz = cb[2] + s0 * hb[0] * B[2, 0] + s1 * hb[1] * B[2, 1] + s2 * hb[2] * B[2, 2] - ca[2]
        d2 = _point_box_sq(A[0, 0] * vx + A[1, 0] * vy + A[2, 0] * vz,
                           A[0, 1] * vx + A[1, 1] * vy + A[2, 1] * vz,
                           A[0, 2] * vx + A[1, 2] * vy + A[2, 2] * vz, (ha[0], ha[1], ha[2]))
        if d2 < best * best:
            best = math.sqrt(d2)
    return best, gap


@njit(cache=True)
def _env_pair(A, B, s, k, r, kind, m, wp0, wp1, wr, wc, wR, wh, ts, lazy):
    """(lb, ub) of the signed distance of capsule k of state s (ends A, B, radius r) to world body m
    (no margin), pair kinds 0-3. A box whose separating-axis gap exceeds ``lazy`` gets only that lower bound."""
    ax, ay, az = A[s, k, 0], A[s, k, 1], A[s, k, 2]
    bx, by, bz = B[s, k, 0], B[s, k, 1], B[s, k, 2]
    if kind <= 1:
        sd = segseg(ax, ay, az, bx, by, bz, wp0[m, 0], wp0[m, 1], wp0[m, 2], wp1[m, 0], wp1[m, 1], wp1[m, 2])
        dd = sd - r - wr[m]
        lo = dd if sd > SEPARATED_M else -np.inf  # crossing axes: depth unknown, no finite bound
        return lo, (dd if kind == 0 else np.inf)
    exact, gap, ub = seg_box(ax, ay, az, bx, by, bz, wc, wR, wh, m, ts, lazy)
    if gap > lazy:
        return gap - r, np.inf
    if exact > SEPARATED_M:
        return exact - r, (exact - r if kind == 2 else np.inf)
    # the segment touches the box: only the reference bounds (python-fcl decides)
    return gap - r, (ub - r if kind == 2 else np.inf)


@njit(cache=True)
def _attached_box_pair(A, B, BC, BR, mbh, s, k, r, kind, m, wp0, wp1, wr, wc, wR, wh, ts, lazy, decide):
    """(lb, ub) of the signed distance of attached box k of state s (enclosing segment ends A, B,
    radius r; box poses BC, BR, half extents mbh) to world body m (no margin): kind 4 a box, 5 a
    capsule/sphere. A pair whose separating-axis gap exceeds ``lazy`` (a distance) gets only that
    lower bound. Against a box, the enclosing capsule's bound comes first; the exact box distance is
    computed only when that bound is at most ``decide`` and ``lazy`` (it could hold the minimum, or
    decide a verdict)."""
    if kind == 4:
        cap, gap, _ = seg_box(A[s, k, 0], A[s, k, 1], A[s, k, 2], B[s, k, 0], B[s, k, 1], B[s, k, 2],
                              wc, wR, wh, m, ts, lazy + r)
        lo = (cap if cap > SEPARATED_M else gap) - r
        if lo > lazy or lo > decide:
            return lo, np.inf
        exact, gap = box_box(BC[s], BR[s], mbh, k, wc, wR, wh, m, ts, lazy)
        if gap > lazy:
            return gap, np.inf
        if exact > SEPARATED_M or exact < -SEPARATED_M:
            return exact, exact
        return gap, np.inf  # touching: python-fcl decides
    # the world capsule's axis against the attached box, less the capsule's radius
    exact, gap, ub = seg_box(wp0[m, 0], wp0[m, 1], wp0[m, 2], wp1[m, 0], wp1[m, 1], wp1[m, 2],
                             BC[s], BR[s], mbh, k, ts, lazy + wr[m])
    if gap > lazy + wr[m]:
        return gap - wr[m], np.inf
    if exact > SEPARATED_M:
        return exact - wr[m], exact - wr[m]
    return gap - wr[m], ub - wr[m]


@njit(cache=True)
def _self_pair(A, B, BC, BR, mbh, s, k, k2, mr, kind, ts, lazy):
    """(lb, ub) of the signed distance of moving bodies k and k2 of state s (no margin) for the self
    pairs with an attached box (``skind``; 0 two capsules/spheres, exact, and 1 one only enclosed by
    its capsule are ``_pairs``' own): 2 body k2 an attached box and k a capsule/sphere, 3 both attached boxes (exact while separated or
    penetrating; touching: python-fcl decides). A box pair whose gap exceeds ``lazy`` gets that bound."""
    if kind == 3:
        exact, gap = box_box(BC[s], BR[s], mbh, k, BC[s], BR[s], mbh, k2, ts, lazy)
        if gap > lazy:
            return gap, np.inf
        if exact > SEPARATED_M or exact < -SEPARATED_M:
            return exact, exact
        return gap, np.inf
    r = mr[k]
    exact, gap, ub = seg_box(A[s, k, 0], A[s, k, 1], A[s, k, 2], B[s, k, 0], B[s, k, 1], B[s, k, 2],
                             BC[s], BR[s], mbh, k2, ts, lazy + r)
    if gap > lazy + r:
        return gap - r, np.inf
    if exact > SEPARATED_M:
        return exact - r, exact - r
    return gap - r, ub - r

def warm() -> None:
    """Compile (or load from the disk cache) every kernel on small inputs of the planner's types."""
    ts = np.empty(8)
    A = np.zeros((1, 2, 3))
    B = np.array([[[0.0, 0.0, 0.1], [0.0, 0.0, 0.1]]])
    BC = np.zeros((1, 2, 3))
    BR = np.tile(np.eye(3), (1, 2, 1, 1))
    mbh = np.array([[0.0, 0.0, 0.0], [0.05, 0.02, 0.1]])  # body 1: an attached box
    wp = np.array([[0.5, 0.0, 0.0], [0.0, 0.5, 0.0]])
    wr = np.full(2, 0.1)
    wR = np.tile(np.eye(3), (2, 1, 1))
    wh = np.full((2, 3), 0.1)
    segseg(0.0, 0.0, 0.0, 0.0, 0.0, 0.1, 0.5, 0.0, 0.0, 0.5, 0.1, 0.0)
    seg_box(0.0, 0.0, 0.0, 0.0, 0.0, 0.1, wp, wR, wh, 0, ts, math.inf)
    box_box(BC[0], BR[0], mbh, 1, wp, wR, wh, 0, ts, math.inf)
    for kind in (0, 2):
        _env_pair(A, B, 0, 0, 0.05, kind, 0, wp, wp, wr, wp, wR, wh, ts, math.inf)
    for kind in (4, 5):
        _attached_box_pair(A, B, BC, BR, mbh, 0, 1, 0.05, kind, 0, wp, wp, wr, wp, wR, wh, ts, math.inf, math.inf)
    for kind in (2, 3):
        _self_pair(A, B, BC, BR, mbh, 0, 0, 1, wr, kind, ts, math.inf)


__all__ = ["SEPARATED_M", "segseg", "seg_box", "box_box", "warm"]
