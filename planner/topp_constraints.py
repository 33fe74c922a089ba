"""The toppra constraint objects of the time parameterization (``planner.parameterization``).

Each bounds the squared path velocity x = s-dot^2 (or the path acceleration) at the gridpoints
of the joint-space path (joint angles in rad, path parameter s unitless): joint velocity and
acceleration (toppra's own), joint torque (toppra's callbacks, or the batched rows of the
compiled Newton-Euler), the near-user Cartesian speed of TCP-frame points (m/s), the curvature's
jerk budget, and the refinement loop's plain per-gridpoint caps.
"""

from __future__ import annotations

from functools import lru_cache

import numpy as np
import toppra.constraint as tc
from toppra.constraint.linear_constraint import canlinear_colloc_to_interpolate

from .dynamics import Dynamics
from .kinematics import Kinematics
from .robot_model import N_JOINTS
from .speed_limits import SpeedLimitFn

# Upper bound on the squared path velocity where no Cartesian limit applies (toppra's MAXX).
X_UNBOUNDED = 1e4


class CartesianSpeedConstraint(tc.LinearConstraint):
    """|v_p| <= v_max(q) for points p fixed in the TCP frame, as a bound on x = s-dot^2.

    v_p = (dp/ds) s-dot, so x <= (v_max / |dp/ds|)^2. The limit and |dp/ds| are evaluated at the
    gridpoints and at the interval midpoints; each gridpoint takes the strictest value of its two
    half-intervals, so a region boundary crossed between gridpoints still slows the motion.
    """

    def __init__(self, speed_limit: SpeedLimitFn, kinematics: Kinematics, points_tcp=((0.0, 0.0, 0.0),)):
        super().__init__()
        self.speed_limit = speed_limit
        self.kin = kinematics
        self.points = np.atleast_2d(np.asarray(points_tcp, dtype=float))
        self.dof = N_JOINTS
        self._format_string = f"    Cartesian speed limit at {len(self.points)} TCP-frame points\n"

    def point_speed_gain(self, path, s: np.ndarray) -> np.ndarray:
        """max over points of |dp/ds| (m per unit s) at path positions s."""
        q, qs = path(s), path(s, 1)
        h = 1e-5 / max(float(np.abs(qs).max()), 1e-9)
        Pp, Pm = self.points_at(q + h * qs), self.points_at(q - h * qs)
        return (np.linalg.norm(Pp - Pm, axis=2) / (2 * h)).max(axis=1)

    def points_at(self, Q: np.ndarray) -> np.ndarray:
        """(N, P, 3) base-frame positions of the points at N states (compiled FK)."""
        return self.kin.tcp_points_batch(Q, self.points)

    def compute_constraint_params(self, path, gridpoints, *args, **kwargs):
        g = np.asarray(gridpoints, dtype=float)
        fine = np.empty(2 * len(g) - 1)
        fine[0::2], fine[1::2] = g, 0.5 * (g[1:] + g[:-1])
        vmax = np.asarray(self.speed_limit(path(fine)), dtype=float)
        gain = self.point_speed_gain(path, fine)
        xf = np.where(gain > 1e-12, (vmax / np.maximum(gain, 1e-12)) ** 2, X_UNBOUNDED)
        xf = np.minimum(xf, X_UNBOUNDED)
        return None, None, None, None, None, None, _strictest_per_gridpoint(xf)


class CurvatureJerkConstraint(tc.LinearConstraint):
    """A velocity cap where the path bends, so that the joint jerk the curvature causes stays in budget.

    Joint jerk along a path: q' s''' + 3 q'' s' s'' + q''' s'^3. TOPP-RA cannot bound jerk, but the
    last two terms are geometric: with |s''| <= u_max(s) = min_i a_i / |q'_i| they are bounded by
    capping s': |q'''_i| s'^3 <= f3 j_i and 3 |q''_i| s' u_max <= f2 j_i. The first term is the
    time law's own jerk, left to the follower's smoothing. Evaluated on a 2x refined grid like
    ``CartesianSpeedConstraint``.
    """

    def __init__(self, accel: np.ndarray, jerk: np.ndarray, f2: float | None = None, f3: float = 0.3):
        super().__init__()
        self.a, self.j = np.asarray(accel, float), np.asarray(jerk, float)
        self.f2, self.f3 = f2, f3
        self.dof = N_JOINTS
        self._format_string = "    curvature jerk cap\n"

    def compute_constraint_params(self, path, gridpoints, *args, **kwargs):
        g = np.asarray(gridpoints, dtype=float)
        fine = np.empty(2 * len(g) - 1)
        fine[0::2], fine[1::2] = g, 0.5 * (g[1:] + g[:-1])
        q1, q2, q3 = np.abs(path(fine, 1)), np.abs(path(fine, 2)), np.abs(path(fine, 3))
        u_max = np.min(self.a[None] / np.maximum(q1, 1e-9), axis=1)
        with np.errstate(divide="ignore"):
            sd3 = np.min(np.cbrt(self.f3 * self.j[None] / np.maximum(q3, 1e-12)), axis=1)
            sd_cap = sd3
            if self.f2:
                sd_cap = np.minimum(sd_cap, np.min(self.f2 * self.j[None] / (3.0 * np.maximum(q2, 1e-12) * u_max[:, None]), axis=1))
        xf = np.minimum(sd_cap**2, X_UNBOUNDED)
        return None, None, None, None, None, None, _strictest_per_gridpoint(xf)


def _strictest_per_gridpoint(xf: np.ndarray) -> np.ndarray:
    """(G, 2) xbound from values on the refined grid: each gridpoint takes its two half-intervals' min."""
    padded = np.r_[xf[0], xf, xf[-1]]
    x_hi = np.minimum(np.minimum(padded[1:-1:2], padded[0:-2:2]), padded[2::2])
    return np.stack([np.zeros_like(x_hi), x_hi], axis=1)


def torque_constraint(dynamics: Dynamics, torque_limit) -> tc.JointTorqueConstraint:
    """toppra's own torque constraint: three inverse-dynamics callbacks per gridpoint (the reference)."""
    tau = np.asarray(torque_limit, dtype=float)
    return tc.JointTorqueConstraint(
        dynamics.inverse_dynamics,
        np.stack([-tau, tau], axis=1),
        np.zeros(N_JOINTS),
        discretization_scheme=tc.DiscretizationType.Interpolation,
    )


class BatchedTorqueConstraint(tc.LinearConstraint):
    """toppra's ``JointTorqueConstraint`` (no dry friction, interpolation discretization) with its
    rows a, b, c from one batched inverse-dynamics call (``Dynamics.torque_rows``)."""

    def __init__(self, dynamics: Dynamics, torque_limit):
        super().__init__()
        tau = np.asarray(torque_limit, dtype=float)
        self.dyn = dynamics
        self.tau_lim = np.stack([-tau, tau], axis=1)
        self.dof = N_JOINTS
        self.identical = True
        self.set_discretization_type(tc.DiscretizationType.Interpolation)
        self._format_string = "    Torque limit (batched rows)\n"

    def compute_constraint_params(self, path, gridpoints, *args, **kwargs):
        g = np.asarray(gridpoints, dtype=float)
        a, b, c = self.dyn.torque_rows(path(g), path(g, 1), path(g, 2))
        eye = np.eye(self.dof)
        F = np.vstack([eye, -eye])
        h = np.r_[self.tau_lim[:, 1], -self.tau_lim[:, 0]]
        return canlinear_colloc_to_interpolate(a, b, c, F, h, None, None, g, identical=True)


class ExtraSpeedCap(tc.LinearConstraint):
    """A plain bound x_i <= cap_i on s-dot^2 per gridpoint (the refinement loop's slow-downs)."""

    def __init__(self, cap: np.ndarray):
        super().__init__()
        self.cap = np.asarray(cap, dtype=float)
        self.dof = N_JOINTS
        self._format_string = "    refinement caps\n"

    def compute_constraint_params(self, path, gridpoints, *args, **kwargs):
        return None, None, None, None, None, None, np.stack([np.zeros_like(self.cap), self.cap], axis=1)



@lru_cache(maxsize=32)
@lru_cache(maxsize=32)
def joint_constraints(velocity: tuple, acceleration: tuple) -> tuple:
    """toppra's joint velocity and acceleration constraints (stateless; built once per limits:
    their constructors format the limits into a description, which costs more than a solve)."""
    return (
        tc.JointVelocityConstraint(np.asarray(velocity)),
        tc.JointAccelerationConstraint(np.asarray(acceleration), discretization_scheme=tc.DiscretizationType.Interpolation),
    )


__all__ = ["CartesianSpeedConstraint", "CurvatureJerkConstraint", "BatchedTorqueConstraint", "ExtraSpeedCap",
           "torque_constraint", "joint_constraints", "X_UNBOUNDED"]
