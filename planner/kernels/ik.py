"""Compiled local IK step of the xArm6: Newton on the scalar equation f(theta6), then closed form.

The derivation is ``planner.ik``'s (module docstring, docs/MODEL.md): for a flange pose T and a
branch b (shoulder * 2 + elbow-down), f(theta6) = y3 . z5 vanishes exactly at the solutions, and
theta1..theta5 follow in closed form from a root. ``planner.ik.InverseKinematics._f`` is the
vectorized twin of ``f_scalar`` (enumeration of all solutions); the tests hold this kernel against
it, against the exact enumeration ``solve_nearest`` and against pinocchio's FK.

``local_solve`` is the Cartesian follower's inner step (thousands per ADL plan): branch of the
seed, Newton from the seed's theta6, closed form, the 2pi turn of each joint nearest the seed,
and the check that FK reproduces the pose, in one compiled call. Units: m, rad; T in the base frame.
"""
from __future__ import annotations

import planner.kernels  # noqa: F401  (chooses the numba cache directory before numba loads)

import math

import numpy as np
from numba import njit

from planner.robot_model import L1, L2, L3, L4, L5, L6, THETA2_OFFSET, THETA3_OFFSET

D = math.hypot(L3, L4)  # elbow -> wrist distance
BETA = math.atan2(L4, L3)
_CB, _SB = math.cos(BETA), math.sin(BETA)
_TWO_PI = 2.0 * math.pi
NEWTON_STEP_H = 1e-7  # forward-difference step of f' (rad)
NEWTON_MAX_STEP = 0.2  # rad per Newton step


@njit(cache=True)
def f_scalar(r, th6, b):
    """(f(theta6), wrist point reachable) on branch b for flange pose r (4, 4)."""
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
    valid = abs(c) <= 1.0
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
    return -sP * (ct1 * z50 + st1 * z51) - cP * z52, valid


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
def complete_many(r, th6, b):
    """(K, 6) closed-form solutions for roots th6 (K,) on branches b (K,)."""
    out = np.empty((th6.shape[0], 6))
    for k in range(th6.shape[0]):
        complete(r, th6[k], b[k], out[k])
    return out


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


def warm() -> None:
    T = np.eye(4)
    T[:3, 3] = (0.3, 0.0, 0.3)
    fixed = np.tile(np.eye(4), (6, 1, 1))
    lim = np.full(6, 6.0)
    local_solve(T, np.zeros(6), -lim, lim, fixed, 0.5, 1e-5, 1e-4, 12)
    complete_many(T, np.zeros(2), np.zeros(2, np.int64))
