"""Compiled culling and search of the collision checker: per-pair bounds, the clearance search and
the per-region distances (the motion check of a joint segment, built on the pair bounds, is
``planner.kernels.motion``).

The reference is ``planner.collision_reference`` (``CollisionChecker(..., compiled=False)``) with
``planner.kinematics.Kinematics`` for the frames; python-fcl stays the authority for every
pair the values here do not decide (tests hold both against python-fcl and brute force). The
frames are ``planner.kernels.frames``'s, the exact distances and pair kinds
``planner.kernels.distances``' (both re-exported here for the checker).

Conventions (all metres, base frame):

- frames ``F`` (N, 8, 4, 4): 0 the base (identity), 1..6 the MDH link frames, 7 the TCP;
- a moving body k is the segment ``ma[k] -> mb[k]`` in frame ``mf[k]`` swept by radius ``mr[k]``;
- world bodies are segments ``wp0 -> wp1`` with radius ``wr`` (spheres, capsules, and the enclosing
  capsule of cylinders) or boxes (centre ``wc``, axes ``wR`` as columns, half extents ``wh``);
- a pair's value is its clearance, signed distance minus the pair's margin. ``lb``/``ub`` are
  lower/upper bounds of it; ``lb == ub`` where the value is exact.

A moving body that is a box (an attached box) also has its box in its frame: centre ``mbc``,
axes ``mbR`` (columns), half extents ``mbh`` (all zero for other bodies). The pair kinds
(``ekind``, ``skind``) are ``planner.kernels.distances``'.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

from .distances import SEPARATED_M, _attached_box_pair, _env_pair, _point_box_sq, _self_pair, box_box, seg_box, segseg
from .frames import _joint_transform, _matmul_into, box_poses, fk_frames, segments, tcp_points


VERDICT, VALUES, FULL, SEARCH_STATES, SEARCH_ALL = 0, 1, 2, 3, 4  # modes of ``_pairs``


@njit(cache=True)
def _pairs(F, mf, ma, mb, mr, mhalf, mbc, mbR, mbh, ek, em, ekind, emargin, wp0, wp1, wr, wc, wR, wh, wrad,
           sa, sb, skind, smargin, mode, band, floor, Q, rho, pair_rho, want):
    """The one pass over (state, pair) behind ``pair_bounds`` (modes VERDICT, VALUES, FULL),
    ``clearance_search`` (SEARCH_STATES, SEARCH_ALL) and the motion check's samples; the first two
    document what they return. Only the pair columns p with ``want[p]`` are looked at (the bound
    arrays' other columns are left unset); an empty ``want``: every pair.

    Per pair: stage 1 (bounding spheres; for a box first its enclosing sphere, then the body centre's
    distance to the box, which bounds the clearance only while the centre is at least the body's
    half-size outside) culls a pair whose bound clears the threshold: the band for bounds, the
    current minimum for a search. Stage 2 gives the pair's (lo, hi) clearance bounds (equal where
    exact). The per-pair code stays inline: numba calls with array arguments cost more than a pair.

    SEARCH_ALL with the joint states ``Q`` (N, 6) of the frames (else an empty Q) carries each pair's
    last lower bound from state to state, less how far the pair can have closed in between (``rho``
    (K, 6) per moving body, ``pair_rho`` (P, 6) per pair, m per rad: the motion check's bounds, valid
    between any two states): a pair whose carried bound is at or above the running minimum is
    skipped without being looked at (consecutive setpoints are millimetres apart).
    """
    n = F.shape[0]
    Pe = ek.shape[0]
    P = Pe + sa.shape[0]
    search = mode >= SEARCH_STATES
    nb = 0 if search else n
    lb = np.empty((nb, P))
    ub = np.empty((nb, P))
    status = np.zeros(nb, np.int8)
    best = np.full(n, np.inf)
    arg = np.full(n, -1, np.int64)
    cap = 64 if search else 0
    cs = np.empty(cap, np.int64)
    cp = np.empty(cap, np.int64)
    clo = np.empty(cap)
    chi = np.empty(cap)
    nc = 0
    ts = np.empty(8)
    A, B = segments(F, mf, ma, mb)
    BC, BR = box_poses(F, mf, mbc, mbR, mbh)
    run = floor
    # a search over all states seeds its running minimum from every 16th state
    stride = 16 if mode == SEARCH_ALL and n >= 64 else 1
    carry = mode == SEARCH_ALL and Q.shape[0] == n
    subset = want.shape[0] > 0  # an empty ``want``: every pair
    K = mf.shape[0]
    slack = np.full(P, -np.inf)  # a lower bound of each pair's clearance at the current state
    moved = np.zeros(K)  # how far each moving body can have moved since the last state
    dq = np.zeros(6)
    last = -1
    for phase in range(2 if stride > 1 else 1):
        for s in range(n):
            if stride > 1 and (phase == 0) != (s % stride == 0):
                continue
            if carry and last >= 0:
                for j in range(6):
                    dq[j] = abs(Q[s, j] - Q[last, j])
                for k in range(K):
                    moved[k] = (rho[k, 0] * dq[0] + rho[k, 1] * dq[1] + rho[k, 2] * dq[2]
                                + rho[k, 3] * dq[3] + rho[k, 4] * dq[4] + rho[k, 5] * dq[5])
            last = s
            hit = False
            amb = False
            for p in range(P):
                if carry:
                    if p < Pe:
                        slack[p] -= moved[ek[p]]
                    else:
                        slack[p] -= (pair_rho[p, 0] * dq[0] + pair_rho[p, 1] * dq[1] + pair_rho[p, 2] * dq[2]
                                     + pair_rho[p, 3] * dq[3] + pair_rho[p, 4] * dq[4] + pair_rho[p, 5] * dq[5])
                    if slack[p] >= run:
                        continue
                if subset and not want[p]:  # (after the carry: a carried search skips most pairs above)
                    continue
                if hit and mode == VERDICT:
                    lb[s, p] = np.inf
                    ub[s, p] = np.inf
                    continue
                if mode == SEARCH_STATES:
                    thr = min(best[s], floor)
                elif mode == SEARCH_ALL:
                    thr = run
                else:
                    thr = band
                if p < Pe:
                    k = ek[p]
                    m = em[p]
                    mg = emargin[p]
                    kind = ekind[p]
                else:
                    q = p - Pe
                    k = sa[q]
                    k2 = sb[q]
                    mg = smargin[q]
                    kind = -1
                if mode != FULL:
                    if kind >= 0:
                        cx = 0.5 * (A[s, k, 0] + B[s, k, 0]) - wc[m, 0]
                        cy = 0.5 * (A[s, k, 1] + B[s, k, 1]) - wc[m, 1]
                        cz = 0.5 * (A[s, k, 2] + B[s, k, 2]) - wc[m, 2]
                        reach = mhalf[k] + wrad[m] + mg
                    else:
                        cx = 0.5 * (A[s, k, 0] + B[s, k, 0] - A[s, k2, 0] - B[s, k2, 0])
                        cy = 0.5 * (A[s, k, 1] + B[s, k, 1] - A[s, k2, 1] - B[s, k2, 1])
                        cz = 0.5 * (A[s, k, 2] + B[s, k, 2] - A[s, k2, 2] - B[s, k2, 2])
                        reach = mhalf[k] + mhalf[k2] + mg
                    d2 = cx * cx + cy * cy + cz * cz
                    x = reach + thr
                    culled = x <= 0.0 or d2 > x * x
                    # VALUES keeps the tighter centre-to-box bound of every box pair (the motion
                    # check's coverage reads it); the others try the enclosing sphere first
                    if kind >= 2 and kind <= 4 and (mode == VALUES or not culled):
                        R = wR[m]
                        d2 = _point_box_sq(R[0, 0] * cx + R[1, 0] * cy + R[2, 0] * cz,
                                           R[0, 1] * cx + R[1, 1] * cy + R[2, 1] * cz,
                                           R[0, 2] * cx + R[1, 2] * cy + R[2, 2] * cz,
                                           (wh[m, 0], wh[m, 1], wh[m, 2]))
                        reach = mhalf[k] + mg
                        x = max(reach + thr, mhalf[k])
                        culled = d2 > x * x
                    if culled:
                        if not search:
                            lb[s, p] = math.sqrt(d2) - reach if mode == VALUES else np.inf
                            ub[s, p] = np.inf
                        elif carry:
                            slack[p] = math.sqrt(d2) - reach
                        continue
                lazy = np.inf if mode == VALUES or mode == FULL else thr
                if kind >= 0:
                    if kind <= 3:
                        lo, hi = _env_pair(A, B, s, k, mr[k], kind, m, wp0, wp1, wr, wc, wR, wh, ts, lazy + mg + mr[k])
                    else:  # VALUES (the motion check's coverage) takes a capsule bound that clears the band
                        lo, hi = _attached_box_pair(A, B, BC, BR, mbh, s, k, mr[k], kind, m, wp0, wp1, wr, wc, wR, wh, ts,
                                                    lazy + mg, band + mg if mode == VALUES else np.inf)
                    lo -= mg
                    hi -= mg
                elif skind[q] <= 1:  # two capsules (the most pairs: inline, as numba calls with arrays cost)
                    sd = segseg(A[s, k, 0], A[s, k, 1], A[s, k, 2], B[s, k, 0], B[s, k, 1], B[s, k, 2],
                                A[s, k2, 0], A[s, k2, 1], A[s, k2, 2], B[s, k2, 0], B[s, k2, 1], B[s, k2, 2])
                    dd = sd - mr[k] - mr[k2] - mg
                    lo = dd if sd > SEPARATED_M else -np.inf
                    hi = dd if skind[q] == 0 else np.inf
                else:
                    lo, hi = _self_pair(A, B, BC, BR, mbh, s, k, k2, mr, skind[q], ts, lazy + mg)
                    lo -= mg
                    hi -= mg
                if carry:
                    slack[p] = lo
                if not search:
                    lb[s, p] = lo
                    ub[s, p] = hi
                    if hi < -band:
                        hit = True
                    elif lo <= band:
                        amb = True
                    continue
                if lo >= thr:
                    continue
                if lo == hi and (lo > band or lo < -band):  # decided: python-fcl would not change it
                    if lo < best[s]:
                        best[s] = lo
                        arg[s] = p
                    if lo < run:
                        run = lo
                    continue
                if nc == cap:
                    cap *= 2
                    cs = _grown(cs, cap)
                    cp = _grown(cp, cap)
                    clo = _grown(clo, cap)
                    chi = _grown(chi, cap)
                cs[nc] = s
                cp[nc] = p
                clo[nc] = lo
                chi[nc] = hi
                nc += 1
            if not search:
                status[s] = 1 if hit else (2 if amb else 0)
    return lb, ub, status, best, arg, cs[:nc], cp[:nc], clo[:nc], chi[:nc]


@njit(cache=True)
def pair_bounds(F, mf, ma, mb, mr, mhalf, mbc, mbR, mbh,
                ek, em, ekind, emargin, wp0, wp1, wr, wc, wR, wh, wrad,
                sa, sb, skind, smargin, full, values, band):
    """Clearance bounds of every env pair (columns 0..Pe-1) and self pair (Pe..) for N states.

    Returns (lb, ub, status): (N, P) bounds and (N,) int8 status, 0 every pair clears the band
    (free), 1 some upper bound is inside the margin by more than the band (collision), 2 some pair
    is left to python-fcl. With ``full`` every pair gets its stage-2 value. Otherwise a pair whose
    stage-1 bound (bounding spheres; for a box, the body's centre to the box less the body's
    half-size) clears the band keeps that bound (``values``) or +inf, and its ub is +inf. Verdict
    only (not ``values``): a box pair whose enclosing sphere or separating-axis gap clears the band
    is culled, and a state's remaining pairs are +inf once it is known to collide.
    """
    mode = FULL if full else (VALUES if values else VERDICT)
    out = _pairs(F, mf, ma, mb, mr, mhalf, mbc, mbR, mbh, ek, em, ekind, emargin, wp0, wp1, wr, wc, wR, wh, wrad,
                 sa, sb, skind, smargin, mode, band, np.inf, np.zeros((0, 6)), np.zeros((0, 6)), np.zeros((0, 6)),
                 np.ones(0, np.bool_))
    return out[0], out[1], out[2]


@njit(cache=True)
def clearance_search(F, mf, ma, mb, mr, mhalf, mbc, mbR, mbh, ek, em, ekind, emargin, wp0, wp1, wr, wc, wR, wh, wrad,
                     sa, sb, skind, smargin, band, floor, per_state, Q, rho, pair_rho):
    """Branch and bound for exact clearances: each state's minimum (``per_state``) or the minimum over
    all states, below ``floor`` (the static bodies' clearance, part of every state's minimum).

    A pair is skipped when its stage-1 bound (or a box's separating-axis gap) cannot go below the
    current minimum (the state's, or the running one over all states). An exact value outside the
    band is decided here (python-fcl would not change it); every other pair that could still go
    below the minimum is returned for python-fcl.

    Over all states, ``Q`` (N, 6, the frames' joint states; empty: not given), ``rho`` and ``pair_rho``
    (the motion check's closing bounds) let a pair skip the states it cannot reach the minimum in.

    Returns (best, arg, cs, cp, clo, chi): per state the least decided value and its column (+inf,
    -1: none; over all states only the state holding the minimum is complete), and the undecided
    candidates: state, column, lower and upper bound of the clearance.
    """
    mode = SEARCH_STATES if per_state else SEARCH_ALL
    out = _pairs(F, mf, ma, mb, mr, mhalf, mbc, mbR, mbh, ek, em, ekind, emargin, wp0, wp1, wr, wc, wR, wh, wrad,
                 sa, sb, skind, smargin, mode, band, floor, Q, rho, pair_rho, np.ones(0, np.bool_))
    return out[3], out[4], out[5], out[6], out[7], out[8]


@njit(cache=True)
def _grown(x, cap):
    out = np.empty(cap, x.dtype)
    out[:x.shape[0]] = x
    return out


@njit(cache=True)
def region_distances(F, Q, fixed, tcp, mf, ma, mb, mr, mhalf, rho, tool_k, body_region, n_regions,
                     isbox, wp0, wp1, wr, wc, wR, wh, wrad, cutoff):
    """(R, N) per user region: a lower bound of the signed distance from the tool bodies (``tool_k``)
    to the region's bodies (``body_region[i]`` = region index of world body i, -1 for none); exact
    for capsule/sphere bodies, the separating-axis bound for boxes (as the reference).

    Frames: ``F`` (N, 8, 4, 4), or an empty F and the joint states ``Q`` (N, 6), whose frames are
    computed here state by state (the products of ``fk_frames``, so the same values) without storing
    them. A capsule/sphere body whose bounding sphere is ``cutoff`` or more from the tool body's gets
    that sphere bound instead of its exact distance (both at or above ``cutoff``): every value below
    ``cutoff`` is the same as without it, and every value at or above it stays at or above it
    (+inf: no cutoff). Boxes keep their gap (a sphere bound may exceed it). With a cutoff and the
    states ``Q``, each (tool body, region body) value is carried from state to state less how far the
    tool body can have moved (``rho`` (K, 6), m per rad; a segment distance and a box gap change
    by at most that): while the carried value stays at or above ``cutoff`` it is the value."""
    given = F.shape[0] > 0
    n = F.shape[0] if given else Q.shape[0]
    out = np.full((n_regions, n), np.inf)
    ts = np.empty(8)
    G = np.zeros((8, 4, 4))
    J = np.empty((4, 4))
    for i in range(4):
        G[0, i, i] = 1.0
    nt = tool_k.shape[0]
    A = np.empty((nt, 3))
    B = np.empty((nt, 3))
    W = body_region.shape[0]
    carry = cutoff < np.inf and Q.shape[0] == n
    slack = np.full((nt, W), -np.inf)
    moved = np.zeros(nt)
    for s in range(n):
        if carry and s > 0:
            for t in range(nt):
                k = tool_k[t]
                v = 0.0
                for j in range(6):
                    v += rho[k, j] * abs(Q[s, j] - Q[s - 1, j])
                moved[t] = v
        if given:
            Fs = F[s]
        else:
            for j in range(6):
                _joint_transform(fixed[j], Q[s, j], J)
                _matmul_into(G[j], J, G[j + 1])
            _matmul_into(G[6], tcp, G[7])
            Fs = G
        for t in range(nt):
            k = tool_k[t]
            T = Fs[mf[k]]
            for i in range(3):
                A[t, i] = T[i, 0] * ma[k, 0] + T[i, 1] * ma[k, 1] + T[i, 2] * ma[k, 2] + T[i, 3]
                B[t, i] = T[i, 0] * mb[k, 0] + T[i, 1] * mb[k, 1] + T[i, 2] * mb[k, 2] + T[i, 3]
        for t in range(nt):
            k = tool_k[t]
            r = mr[k]
            for i in range(body_region.shape[0]):
                g = body_region[i]
                if g < 0:
                    continue
                if carry:
                    slack[t, i] -= moved[t]
                    if slack[t, i] >= cutoff:
                        if slack[t, i] < out[g, s]:
                            out[g, s] = slack[t, i]
                        continue
                if cutoff < np.inf and not isbox[i]:  # (a box's value is its gap, which a sphere bound may exceed)
                    cx = 0.5 * (A[t, 0] + B[t, 0]) - wc[i, 0]
                    cy = 0.5 * (A[t, 1] + B[t, 1]) - wc[i, 1]
                    cz = 0.5 * (A[t, 2] + B[t, 2]) - wc[i, 2]
                    sphere = math.sqrt(cx * cx + cy * cy + cz * cz) - mhalf[k] - wrad[i]
                    if sphere >= cutoff:
                        if sphere < out[g, s]:
                            out[g, s] = sphere
                        slack[t, i] = sphere
                        continue
                if isbox[i]:
                    _, gap, _ = seg_box(A[t, 0], A[t, 1], A[t, 2], B[t, 0], B[t, 1], B[t, 2],
                                        wc, wR, wh, i, ts, -np.inf)  # the gap only (lazy below it)
                    d = gap - r
                else:
                    d = segseg(A[t, 0], A[t, 1], A[t, 2], B[t, 0], B[t, 1], B[t, 2],
                               wp0[i, 0], wp0[i, 1], wp0[i, 2], wp1[i, 0], wp1[i, 1], wp1[i, 2]) - r - wr[i]
                if d < out[g, s]:
                    out[g, s] = d
                slack[t, i] = d
    return out


def warm_scene():
    """A tiny scene's kernel inputs, of the planner's types (for this module's and ``kernels.motion``'s
    ``warm``): (fixed, F, bodies (mf, ma, mb, mr, mhalf, mbc, mbR, mbh), world (ek, em, ekind, w1, wp,
    wR, wh), self pairs (self_i, self_j, skind))."""
    fixed = np.tile(np.eye(4), (6, 1, 1))
    F = fk_frames(np.zeros((2, 6)), fixed, np.eye(4))  # the frames' own kernels: frames.warm()
    bodies = (np.array([1, 7], np.int64), np.zeros((2, 3)), np.array([[0.0, 0.0, 0.1], [0.0, 0.0, 0.1]]), np.full(2, 0.05),
              np.full(2, 0.1), np.zeros((2, 3)), np.tile(np.eye(3), (2, 1, 1)),
              np.array([[0.0, 0.0, 0.0], [0.05, 0.02, 0.1]]))  # body 1: an attached box
    world = (np.array([0, 1], np.int64), np.array([0, 1], np.int64), np.array([0, 2], np.int64), np.full(2, 0.1),
             np.array([[0.5, 0.0, 0.0], [0.0, 0.5, 0.0]]), np.tile(np.eye(3), (2, 1, 1)), np.full((2, 3), 0.1))
    selfs = (np.array([0], np.int64), np.array([1], np.int64), np.array([2], np.int64))  # body 1 (a box) against capsule 0
    return fixed, F, bodies, world, selfs


def warm() -> None:
    """Compile (or load from the disk cache) every kernel on small inputs of the planner's types."""
    fixed, F, (mf, ma, mb, mr, mhalf, mbc, mbR, mbh), (ek, em, ekind, w1, wp, wR, wh), (self_i, self_j, skind) = warm_scene()
    for full, values in ((True, True), (False, True), (False, False)):
        pair_bounds(F, mf, ma, mb, mr, mhalf, mbc, mbR, mbh, ek, em, ekind, w1, wp, wp, w1, wp, wR, wh, w1,
                    self_i, self_j, skind, w1[:1], full, values, 1e-3)
    for per_state in (True, False):
        clearance_search(F, mf, ma, mb, mr, mhalf, mbc, mbR, mbh, ek, em, ekind, w1, wp, wp, w1, wp, wR, wh, w1,
                         self_i, self_j, skind, w1[:1], 1e-3, np.inf, per_state,
                         np.zeros((2, 6)), np.ones((2, 6)), np.ones((3, 6)))
    for frames, cutoff in ((F, np.inf), (np.zeros((0, 8, 4, 4)), 0.3)):
        region_distances(frames, np.zeros((2, 6)), fixed, np.eye(4), mf, ma, mb, mr, mhalf, np.ones((2, 6)), np.array([1], np.int64),
                         np.array([0, -1], np.int64), 1, np.array([False, True]), wp, wp, w1, wp, wR, wh, w1, cutoff)


__all__ = ["fk_frames", "tcp_points", "segments", "segseg", "seg_box", "box_poses", "box_box", "pair_bounds", "clearance_search",
           "region_distances", "warm"]
