"""Poses on the wire: ``{"position": [x,y,z], "quaternion_wxyz": [w,x,y,z]}`` or ``"rpy"`` (fixed XYZ, rad)."""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from .errors import InvalidInput
from .rotations import matrix_quaternion, matrix_rpy, quaternion_matrix, rpy_matrix

QUAT_UNIT_TOL = 1e-3


def _floats(value, n: int, field: str) -> np.ndarray:
    if not isinstance(value, (list, tuple, np.ndarray)) or len(value) != n:
        raise InvalidInput(f"'{field}' must be a list of {n} numbers, got {value!r}", field=field)
    out = []
    for v in value:
        if isinstance(v, bool) or not isinstance(v, (int, float, np.floating, np.integer)):
            raise InvalidInput(f"'{field}' must contain numbers only, got {v!r}", field=field)
        if not math.isfinite(float(v)):
            raise InvalidInput(f"'{field}' must be finite (no NaN or inf), got {v!r}", field=field)
        out.append(float(v))
    return np.array(out)


def parse_joints(value, field: str = "joints") -> np.ndarray:
    """Six finite joint angles (rad); the message says what to send instead."""
    if isinstance(value, (list, tuple, np.ndarray)) and len(value) != 6:
        raise InvalidInput(f"'{field}' needs 6 joint values (J1..J6), got {len(value)}", field=field)
    return _floats(value, 6, field)


@dataclass(frozen=True)
class Pose:
    position: tuple[float, float, float]
    quaternion_wxyz: tuple[float, float, float, float]

    @staticmethod
    def from_matrix(T: np.ndarray) -> "Pose":
        wxyz = matrix_quaternion(T[:3, :3])
        if wxyz[0] < 0:  # canonical hemisphere so equal rotations print equally
            wxyz = tuple(-c for c in wxyz)
        return Pose(tuple(float(v) for v in T[:3, 3]), tuple(float(v) for v in wxyz))

    @staticmethod
    def from_dict(doc, field: str = "pose") -> "Pose":
        if not isinstance(doc, dict):
            raise InvalidInput(f"'{field}' must be an object with 'position' and 'quaternion_wxyz' or 'rpy'", field=field)
        unknown = set(doc) - {"position", "quaternion_wxyz", "rpy"}
        if unknown:
            raise InvalidInput(f"'{field}' has unknown keys {sorted(unknown)}; use 'position' and 'quaternion_wxyz' or 'rpy'", field=field)
        if "position" not in doc:
            raise InvalidInput(f"'{field}.position' is missing: give [x, y, z] in metres", field=f"{field}.position")
        p = _floats(doc["position"], 3, f"{field}.position")
        has_q, has_rpy = "quaternion_wxyz" in doc, "rpy" in doc
        if not (has_q or has_rpy):
            raise InvalidInput(f"'{field}' needs an orientation: 'quaternion_wxyz' [w, x, y, z] or 'rpy' [r, p, y] (rad)", field=field)
        if has_q and has_rpy:
            # our own outputs carry both; accept them when they describe the same rotation
            a = Pose.from_dict({"position": doc["position"], "quaternion_wxyz": doc["quaternion_wxyz"]}, field).matrix()
            b = Pose.from_dict({"position": doc["position"], "rpy": doc["rpy"]}, field).matrix()
            if pose_error(a, b)[1] > 1e-6:
                raise InvalidInput(f"'{field}' gives both 'quaternion_wxyz' and 'rpy' and they disagree; give one", field=field)
            return Pose.from_matrix(a)
        if has_q:
            q = _floats(doc["quaternion_wxyz"], 4, f"{field}.quaternion_wxyz")
            n = float(np.linalg.norm(q))
            if abs(n - 1.0) > QUAT_UNIT_TOL:
                raise InvalidInput(
                    f"'{field}.quaternion_wxyz' must be a unit quaternion (norm {n:.6g}); normalize it", field=f"{field}.quaternion_wxyz"
                )
            q = q / n
            return Pose(tuple(p), tuple(q))
        rpy = _floats(doc["rpy"], 3, f"{field}.rpy")
        return Pose.from_matrix(_compose(p, rpy_matrix(*rpy)))

    def matrix(self) -> np.ndarray:
        w, x, y, z = self.quaternion_wxyz
        return _compose(np.asarray(self.position), quaternion_matrix(w, x, y, z))

    def rpy(self) -> tuple[float, float, float]:
        return matrix_rpy(self.matrix()[:3, :3])

    def to_dict(self) -> dict:
        return {"position": list(self.position), "quaternion_wxyz": list(self.quaternion_wxyz), "rpy": list(self.rpy())}


def _compose(p, R) -> np.ndarray:
    T = np.eye(4)
    T[:3, :3] = R
    T[:3, 3] = p
    return T


def pose_error(A: np.ndarray, B: np.ndarray) -> tuple[float, float]:
    """(position error m, rotation error rad) between two 4x4 poses."""
    dp = float(np.linalg.norm(A[:3, 3] - B[:3, 3]))
    R = A[:3, :3].T @ B[:3, :3]
    c = max(-1.0, min(1.0, (np.trace(R) - 1.0) / 2.0))
    # acos loses precision near 0: use the skew part for small angles
    s = np.linalg.norm([R[2, 1] - R[1, 2], R[0, 2] - R[2, 0], R[1, 0] - R[0, 1]]) / 2.0
    return dp, float(math.atan2(s, c))
