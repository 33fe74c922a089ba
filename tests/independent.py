"""Independent reference implementations used only by tests.

Written from the seed's Table 2-3 numbers (with the documented alpha correction) and textbook
formulas (Craig, Introduction to Robotics, 3rd ed., ch. 3 and 6), without importing the product's
kinematics or dynamics code.
"""

import math

import numpy as np

# Seed Table 3 (mm -> m), with L2 and the theta offsets from the vendor's 53.5 / 284.5 mm.
L1, L3, L4, L5, L6 = 0.267, 0.0775, 0.3425, 0.076, 0.097
L2 = math.sqrt(0.0535**2 + 0.2845**2)
T2_0 = -math.atan2(0.2845, 0.0535)
# (a_{i-1}, alpha_{i-1}, d_i, theta offset); row 4 alpha corrected from -pi to -pi/2
ROWS = [
    (0.0, 0.0, L1, 0.0),
    (0.0, -math.pi / 2, 0.0, T2_0),
    (L2, 0.0, 0.0, -T2_0),
    (L3, -math.pi / 2, L4, 0.0),
    (0.0, math.pi / 2, 0.0, 0.0),
    (L5, -math.pi / 2, L6, 0.0),
]
G = 9.81


def mdh(a, alpha, d, theta):
    """Craig eq. 3.6."""
    ct, st, ca, sa = math.cos(theta), math.sin(theta), math.cos(alpha), math.sin(alpha)
    return np.array([
        [ct, -st, 0, a],
        [st * ca, ct * ca, -sa, -sa * d],
        [st * sa, ct * sa, ca, ca * d],
        [0, 0, 0, 1],
    ])


def link_transforms(q):
    """[T_01, T_12, ..., T_56] (each frame in its parent)."""
    return [mdh(a, al, d, q[i] + off) for i, (a, al, d, off) in enumerate(ROWS)]


def fk_frames(q):
    out, T = [], np.eye(4)
    for A in link_transforms(q):
        T = T @ A
        out.append(T.copy())
    return out  # frames 1..6 in the base frame


def rnea(q, qd, qdd, bodies, gravity=G):
    """Newton-Euler (Craig 6.5): bodies[i] = list of (mass, com (3,), inertia about com (3x3)) in frame i+1."""
    A = link_transforms(q)
    z = np.array([0.0, 0.0, 1.0])
    w = np.zeros(3)
    wd = np.zeros(3)
    vd = np.array([0.0, 0.0, gravity])  # gravity as an upward base acceleration
    F, N, Rs, Ps = [], [], [], []
    for i in range(6):
        R, P = A[i][:3, :3], A[i][:3, 3]
        Rt = R.T
        w_new = Rt @ w + qd[i] * z
        wd_new = Rt @ wd + np.cross(Rt @ w, qd[i] * z) + qdd[i] * z
        vd_new = Rt @ (np.cross(wd, P) + np.cross(w, np.cross(w, P)) + vd)
        Fi, Ni = np.zeros(3), np.zeros(3)
        for m, c, I in bodies[i]:
            vdc = np.cross(wd_new, c) + np.cross(w_new, np.cross(w_new, c)) + vd_new
            f = m * vdc
            Fi += f
            Ni += I @ wd_new + np.cross(w_new, I @ w_new) + np.cross(c, f)  # moment about the frame origin
        w, wd, vd = w_new, wd_new, vd_new
        F.append(Fi)
        N.append(Ni)
        Rs.append(R)
        Ps.append(P)
    tau = np.zeros(6)
    f_next, n_next = np.zeros(3), np.zeros(3)
    for i in range(5, -1, -1):
        if i < 5:
            R, P = Rs[i + 1], Ps[i + 1]
            f_out, n_out = R @ f_next, R @ n_next + np.cross(P, R @ f_next)
        else:
            f_out, n_out = np.zeros(3), np.zeros(3)
        f_i = F[i] + f_out
        n_i = N[i] + n_out
        tau[i] = n_i @ z
        f_next, n_next = f_i, n_i
    return tau
