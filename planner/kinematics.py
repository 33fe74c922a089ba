"""Forward kinematics, Jacobians and manipulability of the xArm6.

Two implementations on purpose: pinocchio (the reference, with Jacobians) and a chain that
computes every link frame for a batch of states in one call (the collision checker's hot loop
checks whole edges at once), compiled (``frames_batch``, planner.kernels.geometry) and in numpy
(``link_frames_batch``). Tests hold them against pinocchio and a third, independent DH
implementation.
"""

from __future__ import annotations

import numpy as np
import pinocchio as pin

from .kernels.geometry import fk_frames, tcp_points
from .robot_model import N_JOINTS, RobotModel

# Link frames reported by link_frames_batch(): the six MDH link frames, then the TCP.
FRAME_NAMES: tuple[str, ...] = ("link1", "link2", "link3", "link4", "link5", "link6", "tcp")


class Kinematics:
    """Per-worker kinematics over a shared RobotModel (owns its own pinocchio Data)."""

    def __init__(self, robot: RobotModel | None = None):
        self.robot = robot or RobotModel.default()
        self.model = self.robot.pin_model
        self.data = self.model.createData()
        self._fixed = np.ascontiguousarray(np.stack([row.transform(0.0) for row in self.robot.dh]))  # (6,4,4) placements
        self._tcp = np.ascontiguousarray(self.robot.tcp_offset, dtype=float)
        self._flange_id = self.robot.flange_frame_id
        self._tcp_id = self.robot.tcp_frame_id

    @property
    def fixed_placements(self) -> np.ndarray:
        """(6, 4, 4) each joint's placement in its parent frame (link i's frame = placement @ RotZ(q_i))."""
        return self._fixed

    # -- single state (pinocchio) ---------------------------------------------------------------
    def flange(self, q) -> np.ndarray:
        return self._frame(q, self._flange_id)

    def tcp(self, q) -> np.ndarray:
        return self._frame(q, self._tcp_id)

    def _frame(self, q, fid: int) -> np.ndarray:
        q = np.asarray(q, dtype=float)
        pin.forwardKinematics(self.model, self.data, q)
        return pin.updateFramePlacement(self.model, self.data, fid).homogeneous

    def jacobian(self, q, frame: str = "tcp") -> np.ndarray:
        """Geometric Jacobian (6x6: linear rows then angular) of the frame origin, in the base frame."""
        fid = self._tcp_id if frame == "tcp" else self.model.getFrameId(frame)
        q = np.asarray(q, dtype=float)
        return pin.computeFrameJacobian(self.model, self.data, q, fid, pin.LOCAL_WORLD_ALIGNED).copy()

    def manipulability(self, q, frame: str = "tcp") -> float:
        """Yoshikawa's measure sqrt(det(J J^T)); zero at a singularity."""
        J = self.jacobian(q, frame)
        return float(np.sqrt(max(0.0, np.linalg.det(J @ J.T))))

    # -- batches (numpy) ----------------------------------------------------------------------
    def link_frames_batch(self, Q) -> np.ndarray:
        """(N, 7, 4, 4): link1..link6 and TCP frames in the base frame for N states."""
        Q = np.atleast_2d(np.asarray(Q, dtype=float))
        n = Q.shape[0]
        c, s = np.cos(Q), np.sin(Q)
        out = np.empty((n, N_JOINTS + 1, 4, 4))
        T = np.broadcast_to(np.eye(4), (n, 4, 4))
        for i in range(N_JOINTS):
            # placement @ RotZ(q_i): only the first two columns of the placement's rotation mix.
            F = self._fixed[i]
            A = np.empty((n, 4, 4))
            A[:, :, 0] = F[None, :, 0] * c[:, i, None] + F[None, :, 1] * s[:, i, None]
            A[:, :, 1] = -F[None, :, 0] * s[:, i, None] + F[None, :, 1] * c[:, i, None]
            A[:, :, 2] = F[None, :, 2]
            A[:, :, 3] = F[None, :, 3]
            T = T @ A
            out[:, i] = T
        out[:, N_JOINTS] = T @ self._tcp
        return out

    def frames_batch(self, Q) -> np.ndarray:
        """(N, 8, 4, 4) compiled: the base (identity), link1..link6 and TCP frames in the base frame."""
        return fk_frames(np.ascontiguousarray(np.atleast_2d(np.asarray(Q, dtype=float))), self._fixed, self._tcp)

    def tcp_points_batch(self, Q, points=((0.0, 0.0, 0.0),)) -> np.ndarray:
        """(N, P, 3) compiled: base-frame positions of ``points`` (P, 3, m, TCP frame) for N states."""
        Q = np.ascontiguousarray(np.atleast_2d(np.asarray(Q, dtype=float)))
        return tcp_points(Q, self._fixed, self._tcp, np.ascontiguousarray(np.atleast_2d(np.asarray(points, dtype=float))))

    def tcp_batch(self, Q) -> np.ndarray:
        return self.link_frames_batch(Q)[:, N_JOINTS]
