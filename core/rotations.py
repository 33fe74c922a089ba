"""Rotation conversions of the wire poses, in plain floating point (no pinocchio in the leaf package).

Each is Eigen's algorithm as pinocchio runs it, operation for operation, so a pose prints the same
digits as before (tests/test_rotations.py compares them with pinocchio bit for bit): unit
quaternion (w, x, y, z) <-> rotation matrix (Shoemake / Shepperd), and roll-pitch-yaw (fixed
x-y-z axes, rad) <-> matrix (R = Rz(yaw) Ry(pitch) Rx(roll)).
"""

from __future__ import annotations

import math

import numpy as np


def quaternion_matrix(w: float, x: float, y: float, z: float) -> np.ndarray:
    """The rotation matrix of a unit quaternion (Eigen's ``toRotationMatrix``)."""
    tx, ty, tz = 2.0 * x, 2.0 * y, 2.0 * z
    twx, twy, twz = tx * w, ty * w, tz * w
    txx, txy, txz = tx * x, ty * x, tz * x
    tyy, tyz, tzz = ty * y, tz * y, tz * z
    return np.array([[1.0 - (tyy + tzz), txy - twz, txz + twy],
                     [txy + twz, 1.0 - (txx + tzz), tyz - twx],
                     [txz - twy, tyz + twx, 1.0 - (txx + tyy)]])


def matrix_quaternion(m: np.ndarray) -> tuple[float, float, float, float]:
    """The unit quaternion (w, x, y, z) of a rotation matrix (Eigen's from-matrix, then ``normalize``)."""
    m = np.asarray(m, dtype=float)
    t = m[0, 0] + (m[1, 1] + m[2, 2])
    if t > 0.0:
        t = math.sqrt(t + 1.0)
        w = 0.5 * t
        t = 0.5 / t
        v = [(m[2, 1] - m[1, 2]) * t, (m[0, 2] - m[2, 0]) * t, (m[1, 0] - m[0, 1]) * t]
    else:
        i = 0
        if m[1, 1] > m[0, 0]:
            i = 1
        if m[2, 2] > m[i, i]:
            i = 2
        j, k = (i + 1) % 3, (i + 2) % 3
        t = math.sqrt(m[i, i] - m[j, j] - m[k, k] + 1.0)
        v = [0.0, 0.0, 0.0]
        v[i] = 0.5 * t
        t = 0.5 / t
        w = (m[k, j] - m[j, k]) * t
        v[j] = (m[j, i] + m[i, j]) * t
        v[k] = (m[k, i] + m[i, k]) * t
    x, y, z = (float(c) for c in v)
    w = float(w)
    n = math.sqrt((x * x + z * z) + (y * y + w * w))  # the order of Eigen's two-lane sum
    return w / n, x / n, y / n, z / n


def _axis_quaternion(angle: float, axis: int) -> tuple[float, float, float, float]:
    h = 0.5 * angle
    s = math.sin(h)
    v = [s * 0.0, s * 0.0, s * 0.0]  # s * 0.0 keeps the sign of zero Eigen gets
    v[axis] = s * 1.0
    return math.cos(h), v[0], v[1], v[2]


def _product(a, b) -> tuple[float, float, float, float]:
    """Hamilton product a * b, grouped as Eigen's two-lane (SSE) kernel groups it."""
    aw, ax, ay, az = a
    bw, bx, by, bz = b
    return ((aw * bw - ay * by) - (az * bz + ax * bx),
            (aw * bx + ay * bz) - (az * by - ax * bw),
            (aw * by + ay * bw) + (az * bx - ax * bz),
            (aw * bz - ay * bx) + (az * bw + ax * by))


def rpy_matrix(roll: float, pitch: float, yaw: float) -> np.ndarray:
    """R = Rz(yaw) Ry(pitch) Rx(roll) (pinocchio's ``rpyToMatrix``: the product of three axis rotations)."""
    q = _product(_product(_axis_quaternion(yaw, 2), _axis_quaternion(pitch, 1)), _axis_quaternion(roll, 0))
    return quaternion_matrix(*q)


def matrix_rpy(R: np.ndarray) -> tuple[float, float, float]:
    """(roll, pitch, yaw) of a rotation matrix, pitch in [-pi/2, pi/2] (pinocchio's ``matrixToRpy``
    over Eigen's ``eulerAngles(2, 1, 0)``)."""
    R = np.asarray(R, dtype=float)
    yaw = math.atan2(R[1, 0], R[0, 0])
    c2 = math.sqrt(R[2, 2] * R[2, 2] + R[2, 1] * R[2, 1])
    if yaw < 0.0:
        yaw += math.pi
        pitch = math.atan2(-R[2, 0], -c2)
    else:
        pitch = math.atan2(-R[2, 0], c2)
    s1, c1 = math.sin(yaw), math.cos(yaw)
    roll = math.atan2(s1 * R[0, 2] - c1 * R[1, 2], c1 * R[1, 1] - s1 * R[0, 1])
    if pitch < -math.pi / 2:
        pitch += 2 * math.pi
    if pitch > math.pi / 2:
        pitch = math.pi - pitch
        roll = roll + math.pi if roll < 0.0 else roll - math.pi
        yaw -= math.pi
    return float(roll), float(pitch), float(yaw)
