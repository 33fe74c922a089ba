"""Compiled recursive Newton-Euler inverse dynamics of a serial chain of revolute-z joints.

The reference is ``pinocchio.rnea`` on the model ``RobotModel.pin_model_with_payload`` builds;
``chain_arrays`` reads that model's joint placements, lumped link inertias (tool and payload
included) and gravity, so the kernel computes the same tau = M(q) qdd + C(q, qd) qd + G(q) with
no second copy of the robot's numbers. Units: rad, rad/s, rad/s^2, N m; frames: each link's
joint frame (pinocchio's local frames).

``torque_rows`` gives TOPP-RA's torque constraint rows tau(s) = a(s) s'' + b(s) s'^2 + c(s) on
a whole grid in one call, the way ``toppra.constraint.JointTorqueConstraint`` forms them from
three inverse-dynamics calls per gridpoint: c = ID(q, 0, 0), a = ID(q, 0, q') - c,
b = ID(q, q', q'') - c.
"""
from __future__ import annotations

import planner.kernels  # noqa: F401  (chooses the numba cache directory before numba loads)

import numba as nb
import numpy as np

from core.arrays import read_only


def chain_arrays(model) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """(R0 (n,3,3), p0 (n,3), mass (n,), com (n,3), inertia at the CoM (n,3,3), gravity (3,)) of a
    pinocchio model whose joints are all revolute about their local z, each the child of the previous."""
    n = model.njoints - 1
    for i in range(1, n + 1):
        if model.parents[i] != i - 1 or model.joints[i].shortname() != "JointModelRZ":
            raise ValueError("the compiled RNEA handles a serial chain of revolute-z joints only")
    R0 = np.array([model.jointPlacements[i].rotation for i in range(1, n + 1)], dtype=float)
    p0 = np.array([model.jointPlacements[i].translation for i in range(1, n + 1)], dtype=float)
    mass = np.array([model.inertias[i].mass for i in range(1, n + 1)], dtype=float)
    com = np.array([model.inertias[i].lever for i in range(1, n + 1)], dtype=float)
    inertia = np.array([model.inertias[i].inertia for i in range(1, n + 1)], dtype=float)
    gravity = np.array(model.gravity.linear, dtype=float)
    return R0, p0, mass, com, inertia, gravity


@nb.njit(cache=True, inline="always")
def _cross(ax, ay, az, bx, by, bz):
    return ay * bz - az * by, az * bx - ax * bz, ax * by - ay * bx


@nb.njit(cache=True)
def _rnea_one(R0, p0, mass, com, inertia, gravity, q, qd, qdd, tau, R, F, N):
    """Classical Newton-Euler (outward velocities/accelerations, inward forces) for one state.

    R (n,3,3), F, N (n,3): scratch, overwritten (the links' rotations, forces and moments)."""
    n = q.shape[0]
    wx = wy = wz = 0.0
    ax = ay = az = 0.0  # angular acceleration
    lx, ly, lz = -gravity[0], -gravity[1], -gravity[2]  # linear acceleration: gravity as the base's upward one
    for i in range(n):
        c, s = np.cos(q[i]), np.sin(q[i])
        for r in range(3):  # R = R0 @ RotZ(q)
            R[i, r, 0] = R0[i, r, 0] * c + R0[i, r, 1] * s
            R[i, r, 1] = -R0[i, r, 0] * s + R0[i, r, 1] * c
            R[i, r, 2] = R0[i, r, 2]
        px, py, pz = p0[i, 0], p0[i, 1], p0[i, 2]
        # the parent's acceleration at this joint's origin: wd x p + w x (w x p) + a
        t1x, t1y, t1z = _cross(wx, wy, wz, px, py, pz)
        t2x, t2y, t2z = _cross(wx, wy, wz, t1x, t1y, t1z)
        t3x, t3y, t3z = _cross(ax, ay, az, px, py, pz)
        apx, apy, apz = t3x + t2x + lx, t3y + t2y + ly, t3z + t2z + lz
        # rotate into the child frame (R^T x)
        nwx = R[i, 0, 0] * wx + R[i, 1, 0] * wy + R[i, 2, 0] * wz
        nwy = R[i, 0, 1] * wx + R[i, 1, 1] * wy + R[i, 2, 1] * wz
        nwz = R[i, 0, 2] * wx + R[i, 1, 2] * wy + R[i, 2, 2] * wz
        nax = R[i, 0, 0] * ax + R[i, 1, 0] * ay + R[i, 2, 0] * az
        nay = R[i, 0, 1] * ax + R[i, 1, 1] * ay + R[i, 2, 1] * az
        naz = R[i, 0, 2] * ax + R[i, 1, 2] * ay + R[i, 2, 2] * az
        lx = R[i, 0, 0] * apx + R[i, 1, 0] * apy + R[i, 2, 0] * apz
        ly = R[i, 0, 1] * apx + R[i, 1, 1] * apy + R[i, 2, 1] * apz
        lz = R[i, 0, 2] * apx + R[i, 1, 2] * apy + R[i, 2, 2] * apz
        # wd += (R^T w) x (qd z) + qdd z ; w += qd z
        nax += nwy * qd[i]
        nay -= nwx * qd[i]
        naz += qdd[i]
        nwz += qd[i]
        wx, wy, wz, ax, ay, az = nwx, nwy, nwz, nax, nay, naz
        # Newton and Euler at the CoM, moment taken about the joint origin
        cx, cy, cz = com[i, 0], com[i, 1], com[i, 2]
        t1x, t1y, t1z = _cross(wx, wy, wz, cx, cy, cz)
        t2x, t2y, t2z = _cross(wx, wy, wz, t1x, t1y, t1z)
        t3x, t3y, t3z = _cross(ax, ay, az, cx, cy, cz)
        m = mass[i]
        fx, fy, fz = m * (t3x + t2x + lx), m * (t3y + t2y + ly), m * (t3z + t2z + lz)
        I = inertia[i]
        iwx = I[0, 0] * wx + I[0, 1] * wy + I[0, 2] * wz
        iwy = I[1, 0] * wx + I[1, 1] * wy + I[1, 2] * wz
        iwz = I[2, 0] * wx + I[2, 1] * wy + I[2, 2] * wz
        t1x, t1y, t1z = _cross(wx, wy, wz, iwx, iwy, iwz)
        t2x, t2y, t2z = _cross(cx, cy, cz, fx, fy, fz)
        N[i, 0] = I[0, 0] * ax + I[0, 1] * ay + I[0, 2] * az + t1x + t2x
        N[i, 1] = I[1, 0] * ax + I[1, 1] * ay + I[1, 2] * az + t1y + t2y
        N[i, 2] = I[2, 0] * ax + I[2, 1] * ay + I[2, 2] * az + t1z + t2z
        F[i, 0], F[i, 1], F[i, 2] = fx, fy, fz
    fox = foy = foz = 0.0
    nox = noy = noz = 0.0
    for i in range(n - 1, -1, -1):
        fix, fiy, fiz = F[i, 0] + fox, F[i, 1] + foy, F[i, 2] + foz
        nix, niy, niz = N[i, 0] + nox, N[i, 1] + noy, N[i, 2] + noz
        tau[i] = niz
        if i > 0:  # this link's wrench, seen in the parent frame at the parent's origin
            frx = R[i, 0, 0] * fix + R[i, 0, 1] * fiy + R[i, 0, 2] * fiz
            fry = R[i, 1, 0] * fix + R[i, 1, 1] * fiy + R[i, 1, 2] * fiz
            frz = R[i, 2, 0] * fix + R[i, 2, 1] * fiy + R[i, 2, 2] * fiz
            t1x, t1y, t1z = _cross(p0[i, 0], p0[i, 1], p0[i, 2], frx, fry, frz)
            nox = R[i, 0, 0] * nix + R[i, 0, 1] * niy + R[i, 0, 2] * niz + t1x
            noy = R[i, 1, 0] * nix + R[i, 1, 1] * niy + R[i, 1, 2] * niz + t1y
            noz = R[i, 2, 0] * nix + R[i, 2, 1] * niy + R[i, 2, 2] * niz + t1z
            fox, foy, foz = frx, fry, frz


@nb.njit(cache=True)
def rnea_batch(R0, p0, mass, com, inertia, gravity, Q, QD, QDD):
    """tau (N, n) for N states (Q, QD, QDD each (N, n))."""
    n = Q.shape[1]
    out = np.empty_like(Q)
    R, F, N = np.empty((n, 3, 3)), np.empty((n, 3)), np.empty((n, 3))
    for k in range(Q.shape[0]):
        _rnea_one(R0, p0, mass, com, inertia, gravity, Q[k], QD[k], QDD[k], out[k], R, F, N)
    return out


@nb.njit(cache=True)
def gravity_batch(R0, p0, mass, com, inertia, gravity, Q):
    """G(q) (N, n): the torques that hold each state at rest."""
    n = Q.shape[1]
    out = np.empty_like(Q)
    z = np.zeros(n)
    R, F, N = np.empty((n, 3, 3)), np.empty((n, 3)), np.empty((n, 3))
    for k in range(Q.shape[0]):
        _rnea_one(R0, p0, mass, com, inertia, gravity, Q[k], z, z, out[k], R, F, N)
    return out


@nb.njit(cache=True)
def torque_rows(R0, p0, mass, com, inertia, gravity, P, Ps, Pss):
    """TOPP-RA's (a, b, c) rows, each (G, n), at G gridpoints with q = P, q' = Ps, q'' = Pss."""
    G, n = P.shape
    a = np.empty((G, n))
    b = np.empty((G, n))
    c = np.empty((G, n))
    z = np.zeros(n)
    R, F, N = np.empty((n, 3, 3)), np.empty((n, 3)), np.empty((n, 3))
    for k in range(G):
        _rnea_one(R0, p0, mass, com, inertia, gravity, P[k], z, z, c[k], R, F, N)
        _rnea_one(R0, p0, mass, com, inertia, gravity, P[k], z, Ps[k], a[k], R, F, N)
        _rnea_one(R0, p0, mass, com, inertia, gravity, P[k], Ps[k], Pss[k], b[k], R, F, N)
        for j in range(n):
            a[k, j] -= c[k, j]
            b[k, j] -= c[k, j]
    return a, b, c


def warm() -> None:
    n = 6
    R0 = np.tile(np.eye(3), (n, 1, 1))
    p0, com = np.zeros((n, 3)), np.zeros((n, 3))
    mass, inertia = np.ones(n), np.tile(np.eye(3), (n, 1, 1))
    g = np.array([0.0, 0.0, -9.81])
    Q = np.zeros((2, n))
    rnea_batch(R0, p0, mass, com, inertia, g, Q, Q, Q)
    gravity_batch(R0, p0, mass, com, inertia, g, Q)
    for Qs in (Q, read_only(Q.copy())):  # the planner's streams are read-only
        torque_rows(R0, p0, mass, com, inertia, g, Qs, Qs, Qs)
