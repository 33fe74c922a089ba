"""Compiled batch forward kinematics of the collision checker: link frames, TCP points, the moving
bodies' segments and attached boxes in the base frame.

The reference is ``planner.kinematics.Kinematics`` (pinocchio) for the frames and
``planner.collision_reference.segments`` for the bodies (the tests hold them against both).

Conventions (all metres, base frame):

- frames ``F`` (N, 8, 4, 4): 0 the base (identity), 1..6 the MDH link frames, 7 the TCP;
- a moving body k is the segment ``ma[k] -> mb[k]`` in frame ``mf[k]``; an attached box also has
  its box in that frame: centre ``mbc``, axes ``mbR`` (columns), half extents ``mbh`` (all zero for
  other bodies).
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

from core.arrays import read_only


@njit(cache=True)
def fk_frames(Q, fixed, tcp):
    """(N, 8, 4, 4) frames of N joint states: base, link1..link6 (placement @ RotZ(q_i)), TCP."""
    n = Q.shape[0]
    F = np.zeros((n, 8, 4, 4))
    A = np.empty((4, 4))
    for s in range(n):
        for i in range(4):
            F[s, 0, i, i] = 1.0
        for j in range(6):
            _joint_transform(fixed[j], Q[s, j], A)
            _matmul_into(F[s, j], A, F[s, j + 1])
        _matmul_into(F[s, 6], tcp, F[s, 7])
    return F


@njit(cache=True)
def _joint_transform(P, q, A):
    """A = P @ RotZ(q): a link's placement and its joint's rotation (only the first two columns mix)."""
    c = math.cos(q)
    sn = math.sin(q)
    for r in range(4):
        A[r, 0] = P[r, 0] * c + P[r, 1] * sn
        A[r, 1] = -P[r, 0] * sn + P[r, 1] * c
        A[r, 2] = P[r, 2]
        A[r, 3] = P[r, 3]


@njit(cache=True)
def _matmul_into(X, Y, out):
    for r in range(4):
        for c in range(4):
            out[r, c] = X[r, 0] * Y[0, c] + X[r, 1] * Y[1, c] + X[r, 2] * Y[2, c] + X[r, 3] * Y[3, c]


@njit(cache=True)
def tcp_points(Q, fixed, tcp, points):
    """(N, P, 3) base-frame positions of ``points`` (P, 3), fixed in the TCP frame, for N joint states:
    the TCP frame of ``fk_frames`` (same products, same values) without storing the other frames,
    for the speed and deviation checks that need only the tool's points."""
    n = Q.shape[0]
    m = points.shape[0]
    out = np.empty((n, m, 3))
    T = np.empty((4, 4))
    A = np.empty((4, 4))
    R = np.empty((4, 4))
    for s in range(n):
        for r in range(4):
            for c in range(4):
                T[r, c] = 1.0 if r == c else 0.0
        for j in range(6):
            _joint_transform(fixed[j], Q[s, j], A)
            _matmul_into(T, A, R)
            T[:, :] = R
        _matmul_into(T, tcp, R)
        for k in range(m):
            for i in range(3):
                out[s, k, i] = R[i, 0] * points[k, 0] + R[i, 1] * points[k, 1] + R[i, 2] * points[k, 2] + R[i, 3]
    return out


@njit(cache=True)
def segments(F, mf, ma, mb):
    """(N, K, 3) ends A, B of every moving body's segment in the base frame."""
    n = F.shape[0]
    K = mf.shape[0]
    A = np.empty((n, K, 3))
    B = np.empty((n, K, 3))
    for s in range(n):
        for k in range(K):
            T = F[s, mf[k]]
            for i in range(3):
                A[s, k, i] = T[i, 0] * ma[k, 0] + T[i, 1] * ma[k, 1] + T[i, 2] * ma[k, 2] + T[i, 3]
                B[s, k, i] = T[i, 0] * mb[k, 0] + T[i, 1] * mb[k, 1] + T[i, 2] * mb[k, 2] + T[i, 3]
    return A, B


@njit(cache=True)
def box_poses(F, mf, mbc, mbR, mbh):
    """(N, K, 3) centres and (N, K, 3, 3) axes (columns) in the base frame of the moving boxes (the
    bodies with ``mbh[k, 0] > 0``; the others are left unset)."""
    n = F.shape[0]
    K = mf.shape[0]
    C = np.empty((n, K, 3))
    R = np.empty((n, K, 3, 3))
    for s in range(n):
        for k in range(K):
            if mbh[k, 0] <= 0.0:
                continue
            T = F[s, mf[k]]
            for i in range(3):
                C[s, k, i] = T[i, 0] * mbc[k, 0] + T[i, 1] * mbc[k, 1] + T[i, 2] * mbc[k, 2] + T[i, 3]
                for j in range(3):
                    R[s, k, i, j] = T[i, 0] * mbR[k, 0, j] + T[i, 1] * mbR[k, 1, j] + T[i, 2] * mbR[k, 2, j]
    return C, R


def warm() -> None:
    """Compile (or load from the disk cache) every kernel on small inputs of the planner's types."""
    fixed = np.tile(np.eye(4), (6, 1, 1))
    mf = np.array([1, 7], np.int64)
    for Q in (np.zeros((2, 6)), read_only(np.zeros((2, 6)))):  # the planner's result arrays are read-only
        F = fk_frames(Q, fixed, np.eye(4))
        tcp_points(Q, fixed, np.eye(4), np.zeros((1, 3)))
    segments(F, mf, np.zeros((2, 3)), np.zeros((2, 3)))
    box_poses(F, mf, np.zeros((2, 3)), np.tile(np.eye(3), (2, 1, 1)), np.zeros((2, 3)))


__all__ = ["fk_frames", "tcp_points", "segments", "box_poses", "warm"]
