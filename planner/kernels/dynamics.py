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


@nb.njit(cache=True, fastmath=False)
def _cross(a, b, out):
    out[0] = a[1] * b[2] - a[2] * b[1]
    out[1] = a[2] * b[0] - a[0] * b[2]
    out[2] = a[0] * b[1] - a[1] * b[0]


@nb.njit(cache=True, fastmath=False)
def _rnea_one(R0, p0, mass, com, inertia, gravity, q, qd, qdd, tau):
    """Classical Newton-Euler (outward velocities/accelerations, inward forces) for one state."""
    n = q.shape[0]
    R = np.empty((n, 3, 3))
    w = np.zeros(3)
    wd = np.zeros(3)
    vd = -gravity.copy()  # gravity as an upward acceleration of the base
    F = np.empty((n, 3))
    N = np.empty((n, 3))
    t1 = np.empty(3)
    t2 = np.empty(3)
    t3 = np.empty(3)
    Iw = np.empty(3)
    for i in range(n):
        c, s = np.cos(q[i]), np.sin(q[i])
        for r in range(3):  # R = R0 @ RotZ(q)
            R[i, r, 0] = R0[i, r, 0] * c + R0[i, r, 1] * s
            R[i, r, 1] = -R0[i, r, 0] * s + R0[i, r, 1] * c
            R[i, r, 2] = R0[i, r, 2]
        # parent-frame quantities at this joint's origin
        _cross(w, p0[i], t1)
        _cross(w, t1, t2)
        _cross(wd, p0[i], t3)
        a_par = t3 + t2 + vd
        w_new = np.empty(3)
        wd_new = np.empty(3)
        vd_new = np.empty(3)
        for r in range(3):  # rotate into the child frame: R^T x
            w_new[r] = R[i, 0, r] * w[0] + R[i, 1, r] * w[1] + R[i, 2, r] * w[2]
            wd_new[r] = R[i, 0, r] * wd[0] + R[i, 1, r] * wd[1] + R[i, 2, r] * wd[2]
            vd_new[r] = R[i, 0, r] * a_par[0] + R[i, 1, r] * a_par[1] + R[i, 2, r] * a_par[2]
        # wd += (R^T w) x (qd z) + qdd z ; w += qd z
        wd_new[0] += w_new[1] * qd[i]
        wd_new[1] -= w_new[0] * qd[i]
        wd_new[2] += qdd[i]
        w_new[2] += qd[i]
        # Newton and Euler at the CoM, moment taken about the joint origin
        _cross(w_new, com[i], t1)
        _cross(w_new, t1, t2)
        _cross(wd_new, com[i], t3)
        f = mass[i] * (t3 + t2 + vd_new)
        for r in range(3):
            Iw[r] = inertia[i, r, 0] * w_new[0] + inertia[i, r, 1] * w_new[1] + inertia[i, r, 2] * w_new[2]
        _cross(w_new, Iw, t1)
        _cross(com[i], f, t2)
        for r in range(3):
            N[i, r] = inertia[i, r, 0] * wd_new[0] + inertia[i, r, 1] * wd_new[1] + inertia[i, r, 2] * wd_new[2] + t1[r] + t2[r]
            F[i, r] = f[r]
        w, wd, vd = w_new, wd_new, vd_new
    fo = np.zeros(3)
    no = np.zeros(3)
    fr = np.empty(3)
    for i in range(n - 1, -1, -1):
        fi = F[i] + fo
        ni = N[i] + no
        tau[i] = ni[2]
        if i > 0:  # this link's wrench, seen in the parent frame at the parent's origin
            for r in range(3):
                fr[r] = R[i, r, 0] * fi[0] + R[i, r, 1] * fi[1] + R[i, r, 2] * fi[2]
            _cross(p0[i], fr, t1)
            for r in range(3):
                no[r] = R[i, r, 0] * ni[0] + R[i, r, 1] * ni[1] + R[i, r, 2] * ni[2] + t1[r]
                fo[r] = fr[r]


@nb.njit(cache=True)
def rnea_batch(R0, p0, mass, com, inertia, gravity, Q, QD, QDD):
    """tau (N, n) for N states (Q, QD, QDD each (N, n))."""
    out = np.empty_like(Q)
    for k in range(Q.shape[0]):
        _rnea_one(R0, p0, mass, com, inertia, gravity, Q[k], QD[k], QDD[k], out[k])
    return out


@nb.njit(cache=True)
def gravity_batch(R0, p0, mass, com, inertia, gravity, Q):
    """G(q) (N, n): the torques that hold each state at rest."""
    out = np.empty_like(Q)
    z = np.zeros(Q.shape[1])
    for k in range(Q.shape[0]):
        _rnea_one(R0, p0, mass, com, inertia, gravity, Q[k], z, z, out[k])
    return out


@nb.njit(cache=True)
def torque_rows(R0, p0, mass, com, inertia, gravity, P, Ps, Pss):
    """TOPP-RA's (a, b, c) rows, each (G, n), at G gridpoints with q = P, q' = Ps, q'' = Pss."""
    G, n = P.shape
    a = np.empty((G, n))
    b = np.empty((G, n))
    c = np.empty((G, n))
    z = np.zeros(n)
    for k in range(G):
        _rnea_one(R0, p0, mass, com, inertia, gravity, P[k], z, z, c[k])
        _rnea_one(R0, p0, mass, com, inertia, gravity, P[k], z, Ps[k], a[k])
        _rnea_one(R0, p0, mass, com, inertia, gravity, P[k], Ps[k], Pss[k], b[k])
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
    torque_rows(R0, p0, mass, com, inertia, g, Q, Q, Q)
