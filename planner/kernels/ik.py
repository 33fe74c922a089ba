"""Compiled IK of the xArm6: every solution of a pose (``enumerate_solutions``) and the local step.

The derivation is ``planner.ik``'s (module docstring, docs/MODEL.md): for a flange pose T and a
branch b (shoulder * 2 + elbow-down), f(theta6) = y3 . z5 vanishes exactly at the solutions, and
theta1..theta5 follow in closed form from a root. ``enumerate_solutions`` finds every root (all
solutions of a pose); the tests hold f against an independent FK's y3 . z5, every enumeration
against the configuration the pose came from, and the local step against the enumeration.

``local_solve`` is the Cartesian follower's inner step (thousands per ADL plan): branch of the
seed, Newton from the seed's theta6, closed form, the 2pi turn of each joint nearest the seed,
and the check that FK reproduces the pose, in one compiled call. Units: m, rad; T in the base frame.
"""
from __future__ import annotations

import planner.kernels  # noqa: F401  (chooses the numba cache directory before numba loads)

import math

import numpy as np
from numba import njit, types
from numba.typed import List

from planner.robot_model import L1, L2, L3, L4, L5, L6, THETA2_OFFSET, THETA3_OFFSET

D = math.hypot(L3, L4)  # elbow -> wrist distance
BETA = math.atan2(L4, L3)
_CB, _SB = math.cos(BETA), math.sin(BETA)
_TWO_PI = 2.0 * math.pi
NEWTON_STEP_H = 1e-7  # forward-difference step of f' (rad)
NEWTON_MAX_STEP = 0.2  # rad per Newton step


@njit(cache=True)
def f_and_cosine(r, th6, b):
    """(f(theta6), cosine of the elbow angle) on branch b for flange pose r (4, 4); the wrist point is
    reachable where |cosine| <= 1 (f is evaluated at the clipped cosine elsewhere).

    Unit complex numbers carry the planar angles: e^{i Phi} = e^{i atan2(py,px)}
    * conj(e^{i atan2(D s_gamma, L2 + D c)}) * e^{i gamma} * e^{-i beta}, so the only trigonometry
    is cos/sin theta6."""
    c6, s6 = math.cos(th6), math.sin(th6)
    W0 = r[0, 3] - L6 * r[0, 2] - L5 * (r[0, 0] * c6 - r[0, 1] * s6)
    W1 = r[1, 3] - L6 * r[1, 2] - L5 * (r[1, 0] * c6 - r[1, 1] * s6)
    W2 = r[2, 3] - L6 * r[2, 2] - L5 * (r[2, 0] * c6 - r[2, 1] * s6)
    rho = math.hypot(W0, W1)
    sgn = -1.0 if b >= 2 else 1.0
    el = 1.0 if b % 2 == 0 else -1.0
    px, py = sgn * rho, L1 - W2
    rr = px * px + py * py
    c = (rr - L2 * L2 - D * D) / (2.0 * L2 * D)
    cc = min(1.0, max(-1.0, c))
    sg = el * math.sqrt(1.0 - cc * cc)
    n1 = math.sqrt(rr)
    if n1 == 0.0:
        n1 = 1.0
    a1r, a1i = px / n1, py / n1
    qr, qi = L2 + D * cc, D * sg
    n2 = math.hypot(qr, qi)
    a2r, a2i = qr / n2, qi / n2
    pr, pi_ = a1r * a2r + a1i * a2i, a1i * a2r - a1r * a2i
    gr, gi = cc * _CB + sg * _SB, sg * _CB - cc * _SB
    cP, sP = pr * gr - pi_ * gi, pr * gi + pi_ * gr
    rn = rho if rho != 0.0 else 1.0
    ct1, st1 = sgn * W0 / rn, sgn * W1 / rn
    z50 = -s6 * r[0, 0] - c6 * r[0, 1]
    z51 = -s6 * r[1, 0] - c6 * r[1, 1]
    z52 = -s6 * r[2, 0] - c6 * r[2, 1]
    return -sP * (ct1 * z50 + st1 * z51) - cP * z52, c


@njit(cache=True)
def f_scalar(r, th6, b):
    """(f(theta6), wrist point reachable) on branch b for flange pose r (4, 4)."""
    f, c = f_and_cosine(r, th6, b)
    return f, abs(c) <= 1.0


@njit(cache=True)
def complete(r, th6, b, q):
    """q[0..5] = theta1..theta6 in closed form for a root theta6 on branch b."""
    c6, s6 = math.cos(th6), math.sin(th6)
    W0 = r[0, 3] - L6 * r[0, 2] - L5 * (r[0, 0] * c6 - r[0, 1] * s6)
    W1 = r[1, 3] - L6 * r[1, 2] - L5 * (r[1, 0] * c6 - r[1, 1] * s6)
    W2 = r[2, 3] - L6 * r[2, 2] - L5 * (r[2, 0] * c6 - r[2, 1] * s6)
    sgn = -1.0 if b >= 2 else 1.0
    el = 1.0 if b % 2 == 0 else -1.0
    th1 = math.atan2(W1, W0) + (math.pi if b >= 2 else 0.0)
    px, py = sgn * math.hypot(W0, W1), L1 - W2
    c = (px * px + py * py - L2 * L2 - D * D) / (2.0 * L2 * D)
    gamma = el * math.acos(min(1.0, max(-1.0, c)))
    phi2 = math.atan2(py, px) - math.atan2(D * math.sin(gamma), L2 + D * math.cos(gamma))
    Phi = phi2 + gamma - BETA
    c1, s1, cP, sP = math.cos(th1), math.sin(th1), math.cos(Phi), math.sin(Phi)
    # frame 4 at theta4 = 0: Rb = Rz(th1) RotX(-pi/2) Rz(Phi) RotX(-pi/2), by columns
    rb00, rb01, rb02 = c1 * cP, s1 * cP, -sP
    rb10, rb11, rb12 = s1, -c1, 0.0
    rb20, rb21, rb22 = -c1 * sP, -s1 * sP, -cP
    m0 = s6 * r[0, 0] + c6 * r[0, 1]  # -z5
    m1 = s6 * r[1, 0] + c6 * r[1, 1]
    m2 = s6 * r[2, 0] + c6 * r[2, 1]
    vx = rb00 * m0 + rb01 * m1 + rb02 * m2
    vy = rb10 * m0 + rb11 * m1 + rb12 * m2
    th4 = math.atan2(-vx, vy)
    c4, s4 = math.cos(th4), math.sin(th4)
    x0 = r[0, 0] * c6 - r[0, 1] * s6  # x axis of frame 5 required by the pose
    x1 = r[1, 0] * c6 - r[1, 1] * s6
    x2 = r[2, 0] * c6 - r[2, 1] * s6
    m00 = (c4 * rb00 + s4 * rb10) * x0 + (c4 * rb01 + s4 * rb11) * x1 + (c4 * rb02 + s4 * rb12) * x2
    m10 = rb20 * x0 + rb21 * x1 + rb22 * x2
    q[0] = th1
    q[1] = phi2 - THETA2_OFFSET
    q[2] = Phi - phi2 - THETA3_OFFSET
    q[3] = th4
    q[4] = math.atan2(m10, m00)
    q[5] = th6


@njit(cache=True)
def newton(r, th, b, iters):
    """(converged, theta6): Newton on f from th with a forward-difference slope, steps capped."""
    for _ in range(iters):
        f0, v0 = f_scalar(r, th, b)
        if not v0:
            return False, th
        if abs(f0) < 1e-14:
            return True, th
        d = (f_scalar(r, th + NEWTON_STEP_H, b)[0] - f0) / NEWTON_STEP_H
        if abs(d) < 1e-12:
            return False, th
        th -= max(-NEWTON_MAX_STEP, min(NEWTON_MAX_STEP, f0 / d))
    f0, v0 = f_scalar(r, th, b)
    return v0 and abs(f0) < 1e-10, th


@njit(cache=True)
def branch_of(q):
    """Branch index shoulder * 2 + (elbow < 0) of a configuration (which closed form produced it)."""
    phi2 = q[1] + THETA2_OFFSET
    Phi = phi2 + q[2] + THETA3_OFFSET
    x1 = L2 * math.cos(phi2) + L3 * math.cos(Phi) - L4 * math.sin(Phi)
    th1_direct = math.atan2(x1 * math.sin(q[0]), x1 * math.cos(q[0]))
    shoulder = 0 if abs(_remainder(q[0] - th1_direct)) < math.pi / 2 else 1
    gamma = _remainder(q[2] + THETA3_OFFSET + BETA)
    return shoulder * 2 + (0 if gamma >= 0 else 1)


@njit(cache=True)
def _remainder(x):
    """x - 2pi n with n the nearest integer (math.remainder for the period 2pi)."""
    return x - _TWO_PI * np.round(x / _TWO_PI)


@njit(cache=True)
def nearest_turns(q, seed, lower, upper):
    """In place: each joint shifted by 2pi to lie nearest the seed within limits; False if impossible."""
    for j in range(6):
        v = seed[j] + _remainder(q[j] - seed[j])
        if v > upper[j]:
            v -= _TWO_PI
        if v < lower[j]:
            v += _TWO_PI
        if not (lower[j] - 1e-9 <= v <= upper[j] + 1e-9):
            return False
        q[j] = v
    return True


@njit(cache=True)
def flange_pose_error(q, fixed, T):
    """(position error m, rotation error rad) between FK's flange (link6 frame) at q and T."""
    F = np.eye(4)
    A = np.empty((4, 4))
    G = np.empty((4, 4))
    for j in range(6):
        c, s = math.cos(q[j]), math.sin(q[j])
        P = fixed[j]
        for rr in range(4):
            A[rr, 0] = P[rr, 0] * c + P[rr, 1] * s
            A[rr, 1] = -P[rr, 0] * s + P[rr, 1] * c
            A[rr, 2] = P[rr, 2]
            A[rr, 3] = P[rr, 3]
        for rr in range(4):
            for cc in range(4):
                G[rr, cc] = F[rr, 0] * A[0, cc] + F[rr, 1] * A[1, cc] + F[rr, 2] * A[2, cc] + F[rr, 3] * A[3, cc]
        F[:, :] = G
    dx, dy, dz = F[0, 3] - T[0, 3], F[1, 3] - T[1, 3], F[2, 3] - T[2, 3]
    R = np.empty((3, 3))  # F_R^T T_R
    for rr in range(3):
        for cc in range(3):
            R[rr, cc] = F[0, rr] * T[0, cc] + F[1, rr] * T[1, cc] + F[2, rr] * T[2, cc]
    c = max(-1.0, min(1.0, (R[0, 0] + R[1, 1] + R[2, 2] - 1.0) / 2.0))
    # acos loses precision near 0: the skew part for small angles (core.poses.pose_error)
    sx, sy, sz = R[2, 1] - R[1, 2], R[0, 2] - R[2, 0], R[1, 0] - R[0, 1]
    return math.sqrt(dx * dx + dy * dy + dz * dz), math.atan2(math.sqrt(sx * sx + sy * sy + sz * sz) / 2.0, c)


@njit(cache=True)
def local_solve(T, seed, lower, upper, fixed, max_jump, pos_tol, rot_tol, iters):
    """(found, q): the solution the seed's own branch leads to, the turn of each joint nearest the
    seed; not found when Newton fails, a joint lands ``max_jump`` (rad) or more from the seed, or
    FK misses T by ``pos_tol`` (m) / ``rot_tol`` (rad)."""
    q = np.empty(6)
    b = branch_of(seed)
    ok, th6 = newton(T, seed[5], b, iters)
    if not ok:
        return False, q
    complete(T, th6, b, q)
    if not nearest_turns(q, seed, lower, upper):
        return False, q
    for j in range(6):
        if abs(q[j] - seed[j]) >= max_jump:
            return False, q
    dp, dr = flange_pose_error(q, fixed, T)
    return dp < pos_tol and dr < rot_tol, q


# -- every solution -------------------------------------------------------------------------------
ENUM_OK, ENUM_UNREACHABLE, ENUM_NO_BRACKET, ENUM_NO_EXACT = 0, 1, 2, 3  # enumerate_solutions' status
DOUBLE_ROOT_F = 0.02  # a local minimum of |f| below this may hide two roots in one grid cell
DOUBLE_ROOT_POINTS = 24  # points of the sub-grid searched around such a minimum
EDGE_POINTS = 16  # points of the sub-grid on each side of a reach edge (squared spacing)
ILLINOIS_ITERS = 60
DISTINCT_RAD = 1e-6  # two roots closer than this (max-norm, up to turns) are one solution


@njit(cache=True)
def shoulder_distance_range(r):
    """|W(theta6) - O1|^2 = K + A cos(theta6) + B sin(theta6): (K, A, B, M = hypot(A, B))."""
    a0 = r[0, 3] - L6 * r[0, 2]
    a1 = r[1, 3] - L6 * r[1, 2]
    a2 = r[2, 3] - L6 * r[2, 2] - L1
    K = a0 * a0 + a1 * a1 + a2 * a2 + L5 * L5
    A = -2.0 * L5 * (a0 * r[0, 0] + a1 * r[1, 0] + a2 * r[2, 0])
    B = 2.0 * L5 * (a0 * r[0, 1] + a1 * r[1, 1] + a2 * r[2, 1])
    return K, A, B, math.hypot(A, B)


@njit(cache=True)
def _sign(x):
    return 1.0 if x > 0.0 else (-1.0 if x < 0.0 else 0.0)


@njit(cache=True)
def _subgrid_brackets(r, b, a, z, k, quadratic, bb, lo, hi, exact_b, exact_x):
    """Sign changes of f on k points from a to z (squared spacing towards a if quadratic) appended to
    (bb, lo, hi); points where f is exactly 0 to (exact_b, exact_x). The end points count as
    reachable up to 1e-9 on the cosine (a reach edge itself)."""
    xs, fs, vs = np.empty(k), np.empty(k), np.empty(k, np.bool_)
    for j in range(k):
        u = j / (k - 1)
        if quadratic:
            u = u * u
        xs[j] = a + (z - a) * u
        f, c = f_and_cosine(r, xs[j], b)
        fs[j] = f
        vs[j] = abs(c) <= 1.0 + 1e-9
    for j in range(k - 1):
        if vs[j] and vs[j + 1] and _sign(fs[j]) != _sign(fs[j + 1]):
            bb.append(b)
            lo.append(xs[j])
            hi.append(xs[j + 1])
    for j in range(k):
        if vs[j] and fs[j] == 0.0:
            exact_b.append(b)
            exact_x.append(xs[j])


@njit(cache=True)
def _illinois(r, b, x0, x1):
    """A root of f in the sign-change bracket [x0, x1] on branch b: Illinois (regula falsi that halves a
    stale end), to ~1e-15 rad."""
    f0 = f_and_cosine(r, x0, b)[0]
    f1 = f_and_cosine(r, x1, b)[0]
    side = 0.0
    for _ in range(ILLINOIS_ITERS):
        denom = f1 - f0
        x = x1 - f1 * (x1 - x0) / denom if denom != 0.0 else 0.5 * (x0 + x1)
        fx = f_and_cosine(r, x, b)[0]
        if _sign(fx) == _sign(f1):
            if side > 0.0:
                f0 = 0.5 * f0
            side = 1.0
        else:
            x0, f0 = x1, f1
            side = 0.0
        x1, f1 = x, fx
        if abs(fx) < 1e-14 or abs(x1 - x0) < 1e-13:
            break
    return x1


@njit(cache=True)
def enumerate_solutions(r, samples, fixed, pos_tol, rot_tol):
    """(status, Q (K, 6), branches (K,)): every distinct solution of flange pose r, angles in [-pi, pi).

    Roots of f on each branch: sign changes on a uniform theta6 grid of ``samples`` cells, sub-grids
    around near-double roots (minima of |f| under DOUBLE_ROOT_F, two roots in one cell) and on both
    sides of each reach edge (where the elbow branches meet and f varies like a square root), each
    bracket polished by Illinois. Then theta1..theta5 in closed form, kept only where FK reproduces
    the pose within (pos_tol m, rot_tol rad) and when new. status: ENUM_OK, ENUM_UNREACHABLE (no
    theta6 puts the wrist point in reach), ENUM_NO_BRACKET (f has no root), ENUM_NO_EXACT (no root
    reproduces the pose)."""
    n = samples
    step = _TWO_PI / n
    F = np.empty((4, n))
    V = np.empty(n, np.bool_)
    for i in range(n):
        th = -math.pi + i * step
        c = 0.0
        for b in range(4):
            f, c = f_and_cosine(r, th, b)
            F[b, i] = f
        V[i] = abs(c) <= 1.0  # reach does not depend on the branch
    empty_q, empty_b = np.empty((0, 6)), np.empty(0, np.int64)
    if not V.any():
        return ENUM_UNREACHABLE, empty_q, empty_b
    bb, lo, hi = List.empty_list(types.int64), List.empty_list(types.float64), List.empty_list(types.float64)
    # 1. sign changes between reachable neighbours (the grid wraps around)
    for b in range(4):
        for i in range(n):
            j = (i + 1) % n
            if V[i] and V[j] and _sign(F[b, i]) != _sign(F[b, j]):
                bb.append(b)
                lo.append(-math.pi + i * step)
                hi.append(-math.pi + i * step + step)
    # 2. near-double roots, then 3. both sides of each reach edge; each group's exact zeros after its brackets
    K, A, B, M = shoulder_distance_range(r)
    edges = List.empty_list(types.float64)
    if M >= 1e-12:
        phi = math.atan2(B, A)
        for rad in (L2 + D, D - L2):
            x = (rad * rad - K) / M
            if -1.0 <= x <= 1.0:
                d = math.acos(x)
                edges.append(phi + d)
                edges.append(phi - d)
    for group in range(2):
        exact_b, exact_x = List.empty_list(types.int64), List.empty_list(types.float64)
        if group == 0:
            for b in range(4):
                for i in range(n):
                    ip, jn = (i - 1) % n, (i + 1) % n
                    a_i = abs(F[b, i])
                    if (V[ip] and V[i] and V[jn] and a_i <= abs(F[b, ip]) and a_i <= abs(F[b, jn])
                            and a_i < DOUBLE_ROOT_F):
                        g = -math.pi + i * step
                        _subgrid_brackets(r, b, g - step, g + step, DOUBLE_ROOT_POINTS, False, bb, lo, hi,
                                          exact_b, exact_x)
        else:
            for b in range(4):
                for side in (-1.0, 1.0):
                    for e in edges:
                        _subgrid_brackets(r, b, e, e + side * step, EDGE_POINTS, True, bb, lo, hi, exact_b, exact_x)
        for k in range(len(exact_b)):
            bb.append(exact_b[k])
            lo.append(exact_x[k])
            hi.append(exact_x[k])
    if len(bb) == 0:
        return ENUM_NO_BRACKET, empty_q, empty_b
    Q = np.empty((len(bb), 6))
    out_b = np.empty(len(bb), np.int64)
    q = np.empty(6)
    kept = 0
    for k in range(len(bb)):
        root = _illinois(r, bb[k], lo[k], hi[k]) if lo[k] != hi[k] else lo[k]
        complete(r, _remainder(root), bb[k], q)
        for j in range(6):
            q[j] = _remainder(q[j])
            if q[j] >= math.pi:  # [-pi, pi), as np.mod(x + pi, 2 pi) - pi
                q[j] -= _TWO_PI
        dp, dr = flange_pose_error(q, fixed, r)
        if not (dp < pos_tol and dr < rot_tol):
            continue
        new = True
        for m in range(kept):
            far = False
            for j in range(6):
                if abs(_remainder(q[j] - Q[m, j])) > DISTINCT_RAD:
                    far = True
                    break
            if not far:
                new = False
                break
        if new:
            Q[kept] = q
            out_b[kept] = bb[k]
            kept += 1
    if kept == 0:
        return ENUM_NO_EXACT, empty_q, empty_b
    return ENUM_OK, Q[:kept].copy(), out_b[:kept].copy()


@njit(cache=True)
def nearest_solution(Q, seed, lower, upper):
    """(found, q): of solutions Q (K, 6), the one nearest the seed in max-norm, each joint at its turn
    nearest the seed within limits (``nearest_turns``); the first of equals."""
    best = np.empty(6)
    best_d = np.inf
    q = np.empty(6)
    for k in range(Q.shape[0]):
        q[:] = Q[k]
        if not nearest_turns(q, seed, lower, upper):
            continue
        d = 0.0
        for j in range(6):
            d = max(d, abs(q[j] - seed[j]))
        if d < best_d:
            best[:] = q
            best_d = d
    return best_d < np.inf, best


def warm() -> None:
    T = np.eye(4)
    T[:3, 3] = (0.3, 0.0, 0.3)
    fixed = np.tile(np.eye(4), (6, 1, 1))
    lim = np.full(6, 6.0)
    local_solve(T, np.zeros(6), -lim, lim, fixed, 0.5, 1e-5, 1e-4, 12)
    st, Q, _ = enumerate_solutions(T, 360, fixed, 1e-5, 1e-4)
    nearest_solution(Q, np.zeros(6), -lim, lim)
