"""The result of the time parameterization: the time law s(t) of TOPP-RA's profile, the timed
trajectory (the path under its box-filtered time law), and the refinement loop's sampled reference.

Units: time in s, joint angles in rad (their derivatives per s, per s^2), the path parameter s
unitless; torques in N m.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from functools import cached_property

import numpy as np

from core.arrays import freeze_arrays
from core.errors import Infeasible

from .dynamics import Dynamics
from .path_geometry import GeometricPath
from .robot_model import N_JOINTS, JointLimits
from .topp_constraints import CartesianSpeedConstraint


@dataclass(frozen=True, eq=False)
class TimeLaw:
    """TOPP-RA's s(t): constant path acceleration ``sdd[i]`` on each interval [t_grid[i], t_grid[i+1]]."""

    gridpoints: np.ndarray  # (G,)
    sd: np.ndarray  # (G,)
    sdd: np.ndarray  # (G-1,)
    t_grid: np.ndarray  # (G,)

    def __post_init__(self):
        freeze_arrays(self)  # read-only: a frozen result is not changed through its arrays

    @staticmethod
    def from_velocities(gridpoints: np.ndarray, sd: np.ndarray) -> "TimeLaw":
        ds = np.diff(gridpoints)
        avg = sd[1:] + sd[:-1]
        if np.any(avg <= 0):
            raise Infeasible("time parameterization stalls (zero path velocity inside the path)", code="parameterization_failed")
        t = np.r_[0.0, np.cumsum(2.0 * ds / avg)]
        return TimeLaw(gridpoints, sd, 0.5 * np.diff(sd**2) / ds, t)

    @property
    def duration(self) -> float:
        return float(self.t_grid[-1])

    def state(self, t) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(s, s-dot, s-ddot) at times t; at rest at s=0 before 0 and at the end after the duration."""
        return self._state_at(*self._locate(t))

    def integral(self, t) -> np.ndarray:
        """The integral of s from 0 to t (s held at its end values outside [0, duration])."""
        return self._integral_at(*self._locate(t))

    def _locate(self, t) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(t, interval index, time into that interval) for times t (shared by ``state`` and ``integral``)."""
        t = np.atleast_1d(np.asarray(t, dtype=float))
        i = np.clip(np.searchsorted(self.t_grid, t, side="right") - 1, 0, len(self.sdd) - 1)
        return t, i, np.clip(t, 0.0, self.duration) - self.t_grid[i]

    def _state_at(self, t, i, tau):
        u = self.sdd[i]
        s = self.gridpoints[i] + self.sd[i] * tau + 0.5 * u * tau**2
        sd = np.maximum(self.sd[i] + u * tau, 0.0)
        before, after = t <= 0.0, t >= self.duration
        s = np.where(before, self.gridpoints[0], np.where(after, self.gridpoints[-1], s))
        sd = np.where(before | after, 0.0, sd)
        u = np.where(before | after, 0.0, u)
        return s, sd, u

    @cached_property
    def _cumulative(self) -> np.ndarray:
        """The integral of s up to each gridpoint time (G,)."""
        dt = np.diff(self.t_grid)
        g, v, u = self.gridpoints[:-1], self.sd[:-1], self.sdd
        return np.r_[0.0, np.cumsum(g * dt + v * dt**2 / 2 + u * dt**3 / 6)]

    def _integral_at(self, t, i, tau):
        g, v, u = self.gridpoints[:-1], self.sd[:-1], self.sdd
        cum = self._cumulative
        mid = cum[i] + g[i] * tau + v[i] * tau**2 / 2 + u[i] * tau**3 / 6
        T = self.duration
        return np.where(
            t <= 0.0, self.gridpoints[0] * t, np.where(t >= T, cum[-1] + self.gridpoints[-1] * (t - T), mid)
        )


@dataclass(frozen=True, eq=False)
class TimedTrajectory:
    """A timed path: TOPP-RA's time law, box-filtered over ``smoothing_s`` so that it is C2.

    ``sample(t)`` evaluates q(s_w(t)) with s_w(t) = (1/w) * integral of s over [t - w, t]: the path
    is unchanged, s_w's acceleration is continuous and its jerk bounded by 2 max|s''| / w. The
    duration is TOPP-RA's plus w. ``toppra_data`` keeps toppra's ParameterizationData.
    """

    path: GeometricPath
    law: TimeLaw
    smoothing_s: float
    payload_kg: float
    limits: JointLimits  # the limits it was made for (before safety factors)
    safety_factor: float
    toppra_data: object = field(repr=False)
    refinements: int = 0  # TOPP-RA re-solves needed to bring the sampled reference inside the limits
    reference_ratios: dict = field(default_factory=dict)  # peak |value| / limit of the sampled reference
    # (dt, q, qd, qdd): this trajectory sampled at t_k = k dt, k = 0, 1, ... (the refinement's last
    # reference, the same values as ``sample(k * dt)``), which the follower reads instead of sampling again
    samples: tuple | None = field(default=None, repr=False)

    def sampled(self, k: np.ndarray, dt: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(q, qd, qdd) at t = k dt for the integers ``k`` (N,): ``sample(k * dt)``, read from ``samples``
        where they hold them."""
        k = np.asarray(k, dtype=np.int64)
        if self.samples is None or self.samples[0] != dt or not len(k) or k[0] < 0 or np.any(np.diff(k) != 1):
            return self.sample(k * dt)
        held = max(min(int(k[-1]) + 1, len(self.samples[1])) - int(k[0]), 0)  # how many of k the samples hold
        if held == len(k):
            return tuple(a[k[0]:k[-1] + 1] for a in self.samples[1:])
        rest = self.sample(k[held:] * dt)
        return tuple(np.concatenate([a[k[0]:k[0] + held], b]) for a, b in zip(self.samples[1:], rest))

    @property
    def duration(self) -> float:
        return self.law.duration + self.smoothing_s

    @property
    def gridpoints(self) -> np.ndarray:
        return self.law.gridpoints

    @property
    def n_gridpoints(self) -> int:
        return len(self.law.gridpoints)

    def path_state(self, t) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(s, s-dot, s-ddot) of the smoothed time law at times t."""
        t = np.atleast_1d(np.asarray(t, dtype=float))
        w = self.smoothing_s
        if w <= 0:
            return self.law.state(t)
        now, then = self.law._locate(t), self.law._locate(t - w)
        s = (self.law._integral_at(*now) - self.law._integral_at(*then)) / w
        s1, sd1, _ = self.law._state_at(*now)
        s0, sd0, _ = self.law._state_at(*then)
        s = np.clip(s, self.gridpoints[0], self.gridpoints[-1])
        return s, (s1 - s0) / w, (sd1 - sd0) / w

    def sample(self, t) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(q, qd, qdd) at times t; shapes (6,) for a scalar t, else (N, 6)."""
        scalar = np.ndim(t) == 0
        s, sd, sdd = self.path_state(t)
        qs = self.path(s, 1)
        q = self.path(s)
        qd = qs * sd[:, None]
        qdd = self.path(s, 2) * (sd**2)[:, None] + qs * sdd[:, None]
        if scalar:
            return q[0], qd[0], qdd[0]
        return q, qd, qdd

    @property
    def start(self) -> np.ndarray:
        return self.path(self.gridpoints[0])

    @property
    def goal(self) -> np.ndarray:
        return self.path(self.gridpoints[-1])


@dataclass(eq=False)
class _Reference:
    """The smoothed reference of one TOPP-RA solve sampled every ``check_dt``: times t (N,), q, qd,
    qdd (N, 6), torques (N, 6) or None, the Cartesian constraint's points P (N, P, 3), and the speed
    limit at each state where it was evaluated (``vq``, NaN elsewhere)."""

    law: TimeLaw
    dt: float
    t: np.ndarray
    q: np.ndarray
    qd: np.ndarray
    qdd: np.ndarray
    tau: np.ndarray | None
    P: np.ndarray
    vq: np.ndarray

    @staticmethod
    def sample(traj: "TimedTrajectory", dyn: Dynamics | None, cart: CartesianSpeedConstraint, dt: float,
               prev: "_Reference | None") -> "_Reference":
        """Sample ``traj``; the samples a refinement did not change are taken from ``prev`` (same values)."""
        t = np.arange(0.0, traj.duration + dt, dt)
        keep = _unchanged_samples(prev, traj.law, t)
        tn = t[keep:]
        q, qd, qdd = traj.sample(tn) if tn.size else (np.zeros((0, N_JOINTS)),) * 3
        tau = dyn.inverse_dynamics_batch(q, qd, qdd) if dyn is not None and tn.size else np.zeros((len(tn), N_JOINTS))
        P = cart.points_at(q) if tn.size else np.zeros((0, len(cart.points), 3))
        vq = np.full(len(tn), np.nan)
        if keep:
            q, qd, qdd, P = (np.concatenate([old[:keep], new]) for old, new in ((prev.q, q), (prev.qd, qd), (prev.qdd, qdd), (prev.P, P)))
            vq = np.r_[prev.vq[:keep], vq]
            if dyn is not None:
                tau = np.concatenate([prev.tau[:keep], tau])
        return _Reference(traj.law, dt, t, q, qd, qdd, tau if dyn is not None else None, P, vq)


def _unchanged_samples(prev: _Reference | None, law: TimeLaw, t: np.ndarray) -> int:
    """How many leading samples at times t of the re-solved ``law`` equal ``prev``'s bit for bit.

    The smoothed sample at t reads the time law on [t - w, t] only, through the gridpoint times,
    velocities and accelerations of the intervals before t (and prefix sums of them). If the first
    velocity that changed is sd[m], the gridpoint times t_grid[..m-1] and the accelerations of the
    intervals before m-1 are the previous ones: every sample before t_grid[m-1] is computed from the
    same numbers in the same order."""
    if prev is None or len(prev.law.sd) != len(law.sd) or not np.array_equal(prev.law.gridpoints, law.gridpoints):
        return 0
    changed = np.flatnonzero(prev.law.sd != law.sd)
    if changed.size == 0:
        keep = min(len(t), len(prev.t))
    elif changed[0] < 2:
        return 0
    else:
        keep = min(int(np.searchsorted(t, law.t_grid[changed[0] - 1], side="left")), len(prev.t))
    return keep if np.array_equal(t[:keep], prev.t[:keep]) else 0


__all__ = ["TimeLaw", "TimedTrajectory"]
