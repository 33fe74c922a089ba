"""Rigid-body dynamics of the arm with tool and payload (seed eq. 6), via pinocchio.

tau = M(q) qdd + C(q, qd) qd + G(q). One ``Dynamics`` per worker and payload: the pinocchio
model (shared, cached per payload by RobotModel) plus this worker's Data. The batched calls
(``inverse_dynamics_batch``, ``gravity_batch``, ``torque_rows``) run the compiled Newton-Euler of
``planner.kernels.dynamics`` on the same model's numbers; ``compiled=False`` selects pinocchio,
one call per state (the reference the tests compare against).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import pinocchio as pin

from .kernels import dynamics as kd
from .robot_model import RobotModel


class Dynamics:
    def __init__(self, robot: RobotModel | None = None, payload_kg: float = 0.0, compiled: bool = True):
        self.robot = robot or RobotModel.default()
        self.payload_kg = float(payload_kg)
        self.model = self.robot.pin_model_with_payload(self.payload_kg)
        self.data = self.model.createData()
        self.compiled = bool(compiled)
        self._chain = kd.chain_arrays(self.model) if self.compiled else None

    def inverse_dynamics(self, q, qd, qdd) -> np.ndarray:
        return pin.rnea(self.model, self.data, _v(q), _v(qd), _v(qdd)).copy()

    def inverse_dynamics_batch(self, Q, QD, QDD) -> np.ndarray:
        Q, QD, QDD = (np.ascontiguousarray(a, dtype=float) for a in (Q, QD, QDD))
        if self._chain is not None:
            return kd.rnea_batch(*self._chain, Q, QD, QDD)
        out = np.empty_like(Q)
        for k in range(Q.shape[0]):
            out[k] = pin.rnea(self.model, self.data, Q[k], QD[k], QDD[k])
        return out

    def mass_matrix(self, q) -> np.ndarray:
        M = pin.crba(self.model, self.data, _v(q)).copy()
        return np.triu(M) + np.triu(M, 1).T  # crba fills the upper triangle only

    def gravity(self, q) -> np.ndarray:
        return pin.computeGeneralizedGravity(self.model, self.data, _v(q)).copy()

    def gravity_batch(self, Q) -> np.ndarray:
        """G(q) for N states (N, 6)."""
        Q = np.ascontiguousarray(Q, dtype=float)
        if self._chain is not None:
            return kd.gravity_batch(*self._chain, Q)
        return np.array([self.gravity(q) for q in Q]).reshape(Q.shape)

    def torque_rows(self, P, Ps, Pss) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """TOPP-RA's torque rows (a, b, c), each (G, 6): tau = a s'' + b s'^2 + c at the path points
        q = P, dq/ds = Ps, d2q/ds2 = Pss (formed as toppra's JointTorqueConstraint forms them)."""
        P, Ps, Pss = (np.ascontiguousarray(a, dtype=float) for a in (P, Ps, Pss))
        if self._chain is not None:
            return kd.torque_rows(*self._chain, P, Ps, Pss)
        z = np.zeros(P.shape[1])
        c = np.array([self.inverse_dynamics(p, z, z) for p in P]).reshape(P.shape)
        a = np.array([self.inverse_dynamics(p, z, ps) for p, ps in zip(P, Ps)]).reshape(P.shape) - c
        b = np.array([self.inverse_dynamics(p, ps, pss) for p, ps, pss in zip(P, Ps, Pss)]).reshape(P.shape) - c
        return a, b, c

    def coriolis_times_qd(self, q, qd) -> np.ndarray:
        """C(q, qd) qd: the velocity-product terms (V in the seed's eq. 6)."""
        return self.inverse_dynamics(q, qd, np.zeros(6)) - self.gravity(q)


@dataclass(frozen=True)
class TorqueProfile:
    """Joint torques along a sampled trajectory and the seed's energy objective."""

    tau: np.ndarray  # (N, 6) N m
    peak_abs: np.ndarray  # (6,)
    energy_j: float  # integral of sum_i |tau_i qd_i| dt (trapezoid)


def torque_profile(dyn: Dynamics, t, Q, QD, QDD) -> TorqueProfile:
    tau = dyn.inverse_dynamics_batch(Q, QD, QDD)
    return TorqueProfile(tau=tau, peak_abs=np.abs(tau).max(axis=0), energy_j=mechanical_energy(t, tau, QD))


def mechanical_energy(t, tau, qd) -> float:
    power = np.abs(np.asarray(tau) * np.asarray(qd)).sum(axis=1)
    t = np.asarray(t, dtype=float)
    if len(t) < 2:
        return 0.0
    return float(np.sum(0.5 * (power[1:] + power[:-1]) * np.diff(t)))


def _v(x) -> np.ndarray:
    return np.asarray(x, dtype=float)
