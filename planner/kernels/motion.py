"""Compiled motion check of a straight joint-space segment (``CollisionChecker.motion_valid``'s kernel),
built on the pair bounds of ``planner.kernels.geometry``.

The reference is ``CollisionChecker._motion_valid_resolved`` (every pair at every sample, python-fcl
for every close call); docs/SCENE.md gives the sampling rule and why the verdicts are the same.
Units: rad for joints, metres for clearances and displacement bounds.
"""

from __future__ import annotations

import planner.kernels  # noqa: F401  (chooses the numba cache directory before numba loads)

import math

import numpy as np
from numba import njit

from .frames import fk_frames
from .geometry import FULL, VALUES, _grown, _pairs, warm_scene

CLOSE_CALLS = 64  # a motion check leaves at most this many close calls to python-fcl (more: code 3)


@njit(cache=True)
def motion_check(q0, q1, rho, static, pair_rho, coarse_step, max_step, fixed, tcp,
                 mf, ma, mb, mr, mhalf, mbc, mbR, mbh, ek, em, ekind, emargin, wp0, wp1, wr, wc, wR, wh, wrad,
                 sa, sb, skind, smargin, band):
    """The checker's motion check of the straight joint segment q0 -> q1 (``CollisionChecker.motion_valid``;
    its Python path is the reference), without python-fcl. ``rho`` (K, 6) bounds how far each moving
    body travels per radian of each joint, ``pair_rho`` (P, 6) how far each pair closes.

    Returns (code, t, p, lo, hi): code 0 free, 1 in collision, 2 free unless python-fcl finds one of
    the close calls inside its margin: pair column ``p[i]`` at the state q0 + ``t[i]`` (q1 - q0), whose
    clearance bounds (``lo[i]`` <= band, ``hi[i]`` >= -band) leave it to python-fcl (the caller decides);
    3 more than ``CLOSE_CALLS`` close calls (the caller runs the reference).

    Both ends are checked on every pair. A pair whose two end bounds cover what it can close over
    the whole segment (L0 + L1 >= its closing bound) is free on all of it and is not looked at
    again; the others (the active pairs) get their stage-2 bounds at coarse samples every
    ``coarse_step`` of the largest body displacement bound, and an interval whose two ends' bounds
    do not cover what an active pair can close in between is halved (its midpoint checked) until it
    is covered or spans at most ``max_step`` of displacement."""
    D = 0.0  # how far any point of a moving body can travel
    for k in range(rho.shape[0]):
        if not static[k]:
            v = 0.0
            for j in range(6):
                v += rho[k, j] * abs(q1[j] - q0[j])
            D = max(D, v)
    m = max(1, math.ceil(D / coarse_step))
    P = pair_rho.shape[0]
    rate = np.zeros(P)  # how far pair p can close over the whole segment
    for p in range(P):
        for j in range(6):
            rate[p] += pair_rho[p, j] * abs(q1[j] - q0[j])
    # the close calls left to python-fcl: where (t), which pair, its bounds; more than CLOSE_CALLS: code 3
    rt = np.empty(CLOSE_CALLS)
    rp = np.empty(CLOSE_CALLS, np.int64)
    rlo = np.empty(CLOSE_CALLS)
    rhi = np.empty(CLOSE_CALLS)
    nr = np.int64(0)
    qm = np.empty((2, 6))
    for j in range(6):
        qm[0, j] = q0[j]
        qm[1, j] = q1[j]
    # _pairs' other arguments, of pair_bounds' types (a literal mode would compile _pairs once more)
    none = np.zeros((0, 6))  # no joint states to carry bounds over
    full_mode = np.int64(FULL)
    F = fk_frames(qm, fixed, tcp)
    lb, ub, status, _, _, _, _, _, _ = _pairs(F, mf, ma, mb, mr, mhalf, mbc, mbR, mbh, ek, em, ekind, emargin, wp0, wp1,
                                              wr, wc, wR, wh, wrad, sa, sb, skind, smargin, np.int64(VALUES), band,
                                              np.inf, none, none, none, np.ones(0, np.bool_))
    if status[0] == 1 or status[1] == 1:
        return 1, rt[:0], rp[:0], rlo[:0], rhi[:0]
    want = np.zeros(P, np.bool_)  # the active pairs
    na = 0
    for p in range(P):
        for e in range(2):
            if lb[e, p] <= band and ub[e, p] >= -band:
                nr = _noted(rt, rp, rlo, rhi, nr, float(e), p, lb[e, p], ub[e, p])
        if lb[0, p] + lb[1, p] < rate[p]:
            want[p] = True
            na += 1
    if na > 0:  # a bounding-sphere (or box-centre) bound may be loose: the stage-2 bounds at both ends
        full = _pairs(F, mf, ma, mb, mr, mhalf, mbc, mbR, mbh, ek, em, ekind, emargin, wp0, wp1, wr, wc, wR, wh, wrad,
                      sa, sb, skind, smargin, full_mode, band, np.inf, none, none, none, want)
        for p in range(P):
            if want[p]:
                lb[0, p] = max(lb[0, p], full[0][0, p])
                lb[1, p] = max(lb[1, p], full[0][1, p])
                if lb[0, p] + lb[1, p] >= rate[p]:
                    want[p] = False
                    na -= 1
    if na == 0:
        return _verdict(rt, rp, rlo, rhi, nr)
    active = np.nonzero(want)[0]  # their columns, in order: the columns of L
    ra = np.empty(na)  # an active pair's closing bound over the segment
    for i in range(na):
        ra[i] = rate[active[i]]
    cap = 4 * (m + 1)
    T = np.empty(cap)
    L = np.empty((cap, na))  # the active pairs' clearance lower bounds at the samples T
    for i in range(m + 1):
        T[i] = i * (1.0 / m) if i < m else 1.0  # as np.linspace
    for i in range(na):
        L[0, i] = lb[0, active[i]]
        L[m, i] = lb[1, active[i]]
    if m > 1:  # the coarse samples between the ends, in one pass
        Qc = np.empty((m - 1, 6))
        for i in range(1, m):
            for j in range(6):
                Qc[i - 1, j] = q0[j] + T[i] * (q1[j] - q0[j])
        lc, uc, sc, _, _, _, _, _, _ = _pairs(fk_frames(Qc, fixed, tcp), mf, ma, mb, mr, mhalf, mbc, mbR, mbh, ek, em, ekind,
                                              emargin, wp0, wp1, wr, wc, wR, wh, wrad, sa, sb, skind, smargin, full_mode, band,
                                              np.inf, none, none, none, want)
        for i in range(1, m):
            if sc[i - 1] == 1:
                return 1, rt[:0], rp[:0], rlo[:0], rhi[:0]
        for i in range(1, m):
            for c in range(na):
                p = active[c]
                L[i, c] = lc[i - 1, p]
                if lc[i - 1, p] <= band and uc[i - 1, p] >= -band:
                    nr = _noted(rt, rp, rlo, rhi, nr, T[i], p, lc[i - 1, p], uc[i - 1, p])
    n = m + 1
    qs = np.empty((1, 6))
    top = 0
    stack = np.empty((cap, 3), np.int64)  # intervals to prove: (start sample, end sample, halved?)
    for i in range(m - 1, -1, -1):
        stack[top, 0] = i
        stack[top, 1] = i + 1
        stack[top, 2] = 0
        top += 1
    while top > 0:
        top -= 1
        a = stack[top, 0]
        b = stack[top, 1]
        span = T[b] - T[a]
        covered = True
        for i in range(na):
            if L[a, i] + L[b, i] < ra[i] * span:
                covered = False
                break
        if covered or (stack[top, 2] == 1 and D * span <= max_step):
            continue
        if n == cap or top + 2 > cap:
            cap *= 2
            T2 = np.empty(cap)
            T2[:n] = T[:n]
            T = T2
            L2 = np.empty((cap, na))
            L2[:n] = L[:n]
            L = L2
            S2 = np.empty((cap, 3), np.int64)
            S2[:top] = stack[:top]
            stack = S2
        t = 0.5 * (T[a] + T[b])
        T[n] = t
        nr = _sample(q0, q1, t, L[n], want, active, rt, rp, rlo, rhi, nr, qs, none, fixed, tcp,
                     mf, ma, mb, mr, mhalf, mbc, mbR, mbh, ek, em, ekind, emargin,
                     wp0, wp1, wr, wc, wR, wh, wrad, sa, sb, skind, smargin, band)
        if nr < 0:
            return 1, rt[:0], rp[:0], rlo[:0], rhi[:0]
        for h in range(2):
            stack[top, 0] = a if h == 0 else n
            stack[top, 1] = n if h == 0 else b
            stack[top, 2] = 1
            top += 1
        n += 1
    return _verdict(rt, rp, rlo, rhi, nr)


@njit(cache=True)
def _sample(q0, q1, t, L, want, active, rt, rp, rlo, rhi, nr, qs, none, fixed, tcp, mf, ma, mb, mr, mhalf, mbc, mbR, mbh,
            ek, em, ekind, emargin, wp0, wp1, wr, wc, wR, wh, wrad, sa, sb, skind, smargin, band):
    """One sample of the motion check, the state q0 + t (q1 - q0): the stage-2 clearance lower bounds
    of the pairs ``active`` (the columns where ``want``) into ``L``, and its close calls added to the
    records (``nr`` of them so far). Returns their count, or -1 when the state is in collision.
    ``qs``: scratch (1, 6); ``none``: (0, 6)."""
    for j in range(6):
        qs[0, j] = q0[j] + t * (q1[j] - q0[j])
    full_mode = np.int64(FULL)
    lb, ub, status, _, _, _, _, _, _ = _pairs(fk_frames(qs, fixed, tcp), mf, ma, mb, mr, mhalf, mbc, mbR, mbh,
                                              ek, em, ekind, emargin, wp0, wp1, wr, wc, wR, wh, wrad, sa, sb, skind,
                                              smargin, full_mode, band, np.inf, none, none, none, want)
    if status[0] == 1:
        return -1
    for i in range(active.shape[0]):
        p = active[i]
        L[i] = lb[0, p]
        if lb[0, p] <= band and ub[0, p] >= -band:
            nr = _noted(rt, rp, rlo, rhi, nr, t, p, lb[0, p], ub[0, p])
    return nr


@njit(cache=True)
def _noted(rt, rp, rlo, rhi, nr, t, p, lo, hi):
    """Close call number ``nr`` (t, p, lo, hi) recorded where there is room; the count of them."""
    if nr < rt.shape[0]:
        rt[nr] = t
        rp[nr] = p
        rlo[nr] = lo
        rhi[nr] = hi
    return nr + 1


@njit(cache=True)
def _verdict(rt, rp, rlo, rhi, nr):
    """A motion check's result once every sample is free but for ``nr`` close calls (see ``motion_check``)."""
    if nr > rt.shape[0]:
        return 3, rt[:0], rp[:0], rlo[:0], rhi[:0]
    return (2 if nr else 0), rt[:nr], rp[:nr], rlo[:nr], rhi[:nr]


@njit(cache=True)
def motion_checks(Q0, Q1, rho, static, pair_rho, coarse_step, max_step, fixed, tcp,
                  mf, ma, mb, mr, mhalf, mbc, mbR, mbh, ek, em, ekind, emargin, wp0, wp1, wr, wc, wR, wh, wrad,
                  sa, sb, skind, smargin, band):
    """``motion_check`` of every edge Q0[e] -> Q1[e] (M, 6) in one call: (M,) int8 codes, 0 free, 1 in
    collision, 2 or 3 close calls for python-fcl (the caller runs ``motion_check`` of that edge for them)."""
    M = Q0.shape[0]
    out = np.empty(M, np.int8)
    for e in range(M):
        out[e] = motion_check(Q0[e], Q1[e], rho, static, pair_rho, coarse_step, max_step, fixed, tcp,
                              mf, ma, mb, mr, mhalf, mbc, mbR, mbh, ek, em, ekind, emargin, wp0, wp1, wr, wc, wR, wh,
                              wrad, sa, sb, skind, smargin, band)[0]
    return out



def warm() -> None:
    """Compile (or load from the disk cache) the motion checks on small inputs of the planner's types."""
    fixed, F, (mf, ma, mb, mr, mhalf, mbc, mbR, mbh), (ek, em, ekind, w1, wp, wR, wh), (self_i, self_j, skind) = warm_scene()
    motion_check(np.zeros(6), np.full(6, 0.1), np.ones((2, 6)), np.array([False, False]), np.ones((3, 6)), 0.05, 0.008,
                 fixed, np.eye(4), mf, ma, mb, mr, mhalf, mbc, mbR, mbh, ek, em, ekind, w1,
                 wp, wp, w1, wp, wR, wh, w1, self_i, self_j, skind, w1[:1], 1e-3)
    motion_checks(np.zeros((2, 6)), np.full((2, 6), 0.1), np.ones((2, 6)), np.array([False, False]), np.ones((3, 6)), 0.05,
                  0.008, fixed, np.eye(4), mf, ma, mb, mr, mhalf, mbc, mbR, mbh, ek, em, ekind, w1,
                  wp, wp, w1, wp, wR, wh, w1, self_i, self_j, skind, w1[:1], 1e-3)


__all__ = ["CLOSE_CALLS", "motion_check", "motion_checks", "warm"]
