"""Time parameterization (TOPP-RA) of a planned joint-space path.

Input: the planner's waypoints (K, 6), the arm's limits, the segment's payload and, near the
user, a TCP speed limit per body region. Output: a ``TimedTrajectory`` that the 250 Hz setpoint
stage follows.

Path shape: ``planner.path_geometry`` (corners blended within ``max_deviation_rad`` of the
validated polyline). Near-user limits per body region: ``planner.speed_limits``.

Constraints (composable toppra constraint objects):
- joint velocity and acceleration (``safety_factor`` x limits),
- joint torque from pinocchio RNEA with tool and payload (``safety_factor`` x limits),
- near-user Cartesian speed of the TCP and carried-object points: ``CartesianSpeedConstraint``.

What is guaranteed. TOPP-RA enforces the constraints at the gridpoints only (with the
interpolation discretization, at both ends of each interval using the interval's path
acceleration), and its time law has piecewise-constant path acceleration (infinite jerk at the
gridpoints). We box-filter the time law over ``smoothing_s`` (C2, bounded jerk, same path), sample
the result every 4 ms and re-solve TOPP-RA with lower caps wherever a sample exceeds a margin of
the limits (``reference_margin``). Nothing is proven between samples of this reference; what
makes the motion safe is ``planner.verification`` on every 4 ms setpoint actually streamed
(docs/SAFETY.md).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from functools import cached_property, lru_cache

import numpy as np
import toppra.algorithm as ta
import toppra.constraint as tc
from toppra.constraint.linear_constraint import canlinear_colloc_to_interpolate

from core.arrays import freeze_arrays
from core.errors import Infeasible

from .dynamics import Dynamics
from .kernels import topp
from .kinematics import Kinematics
from .path_geometry import GeometricPath, PathOptions, build_path, make_gridpoints
from .robot_model import N_JOINTS, JointLimits, RobotModel
from .speed_limits import RegionDistanceFn, RegionSpeedLimits, SpeedLimitFn, speed_limit_fn

# Upper bound on the squared path velocity where no Cartesian limit applies (toppra's MAXX).
_X_UNBOUNDED = 1e4


# ---------------------------------------------------------------------------------------------
# Constraints
# ---------------------------------------------------------------------------------------------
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
        xf = np.where(gain > 1e-12, (vmax / np.maximum(gain, 1e-12)) ** 2, _X_UNBOUNDED)
        xf = np.minimum(xf, _X_UNBOUNDED)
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
        xf = np.minimum(sd_cap**2, _X_UNBOUNDED)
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


# ---------------------------------------------------------------------------------------------
# Result
# ---------------------------------------------------------------------------------------------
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


@dataclass(frozen=True)
class ParameterizationOptions:
    safety_factor: float = 0.95  # on velocity, acceleration and torque limits given to TOPP-RA
    speed_safety_factor: float = 0.9  # on the near-user Cartesian speed limits given to TOPP-RA
    path: PathOptions = PathOptions()
    torque: bool = True
    jerk_aware: bool = True  # cap the speed in bends so the curvature's jerk stays in budget
    smoothing_s: float | None = None  # box filter of the time law; None: 2 max(a_i / j_i)
    # Re-solve TOPP-RA (slowing down where needed) until the smoothed reference, sampled every
    # ``check_dt``, is inside these fractions of the limits (jerk: so ruckig can track it exactly).
    max_refinements: int = 6
    check_dt: float = 0.004
    reference_margin: tuple[tuple[str, float], ...] = (
        ("velocity", 0.98), ("acceleration", 0.98), ("jerk", 0.9), ("torque", 0.98), ("speed", 0.95),
    )
    speed_points_tcp: tuple[tuple[float, float, float], ...] = ((0.0, 0.0, 0.0),)  # TCP, carried object
    # True: torque rows from the compiled Newton-Euler, constraint parameters built once per
    # segment, TOPP-RA's passes compiled (planner.kernels.topp). False: toppra's own solver with
    # its per-gridpoint pinocchio callbacks on every re-solve (the reference; same profile).
    compiled: bool = True


class ExtraSpeedCap(tc.LinearConstraint):
    """A plain bound x_i <= cap_i on s-dot^2 per gridpoint (the refinement loop's slow-downs)."""

    def __init__(self, cap: np.ndarray):
        super().__init__()
        self.cap = np.asarray(cap, dtype=float)
        self.dof = N_JOINTS
        self._format_string = "    refinement caps\n"

    def compute_constraint_params(self, path, gridpoints, *args, **kwargs):
        return None, None, None, None, None, None, np.stack([np.zeros_like(self.cap), self.cap], axis=1)


def parameterize(
    waypoints,
    limits: JointLimits | None = None,
    *,
    robot: RobotModel | None = None,
    payload_kg: float = 0.0,
    region_distances: RegionDistanceFn | None = None,
    speed_limits: RegionSpeedLimits | None = None,
    options: ParameterizationOptions = ParameterizationOptions(),
    gridpoints: np.ndarray | None = None,
    kinematics: Kinematics | None = None,
    dynamics: Dynamics | None = None,
) -> TimedTrajectory:
    """Rest-to-rest timing of the path through ``waypoints`` under the limits (module docstring).

    ``region_distances(Q (N,6)) -> {region: (N,) m}`` (the collision checker's) switches on the
    near-user speed limit; ``speed_limits`` defaults to ``RegionSpeedLimits()``. Without a
    distance function the TCP is still capped at ``speed_limits.elsewhere_mps``.
    Raises ``Infeasible``: ``torque_limit`` when the payload cannot be held statically somewhere
    on the path, ``parameterization_failed`` when TOPP-RA finds no profile. ``kinematics`` and
    ``dynamics`` (of this robot, with this payload): the caller's, built once per worker; otherwise
    built here.
    """
    robot = robot or RobotModel.default()
    limits = limits or robot.limits
    speed_limits = speed_limits or RegionSpeedLimits()
    k = options.safety_factor
    path = build_path(waypoints, options.path)
    grid = make_gridpoints(path, options.path) if gridpoints is None else np.asarray(gridpoints, dtype=float)
    lim = limits.arrays()
    kin = kinematics or Kinematics(robot)
    reusable = (dynamics is not None and dynamics.robot is robot and dynamics.payload_kg == float(payload_kg)
                and dynamics.compiled == options.compiled)
    dyn = dynamics if reusable else Dynamics(robot, payload_kg, compiled=options.compiled)
    w = options.smoothing_s if options.smoothing_s is not None else 2.0 * float(np.max(lim["acceleration"] / lim["jerk"]))

    if region_distances is not None:
        vfn = speed_limit_fn(region_distances, speed_limits)
        lowest = min([speed_limits.elsewhere_mps, speed_limits.body_mps] + [v for _, v in speed_limits.per_region_mps])
    else:
        vfn = lambda Q: np.full(len(np.atleast_2d(Q)), speed_limits.elsewhere_mps)
        lowest = speed_limits.elsewhere_mps
    v_range = (float(lowest), float(speed_limits.elsewhere_mps))  # every value vfn can take
    ks = options.speed_safety_factor
    cart = CartesianSpeedConstraint(lambda Q: ks * vfn(Q), kin, options.speed_points_tcp)
    # The Cartesian bound is evaluated once: the distance function is the expensive part.
    constraints: list = [
        *_joint_constraints(tuple(k * lim["velocity"]), tuple(k * lim["acceleration"])),
        ExtraSpeedCap(cart.compute_constraint_params(path, grid)[-1][:, 1]),
    ]
    if options.torque:
        _check_static_torque(dyn, path, grid, k * lim["torque"], payload_kg)
        constraints.append(BatchedTorqueConstraint(dyn, k * lim["torque"]) if options.compiled else torque_constraint(dyn, k * lim["torque"]))
    if options.jerk_aware:
        constraints.append(CurvatureJerkConstraint(k * lim["acceleration"], lim["jerk"]))
    solver = _CompiledSolver(constraints, path, grid) if options.compiled else _ToppraSolver(constraints, path, grid)
    caps = np.full(len(grid), _X_UNBOUNDED)
    margins = dict(options.reference_margin)

    ref = None
    for it in range(options.max_refinements + 1):
        law, data = solver.solve(caps)
        traj = TimedTrajectory(path, law, w, float(payload_kg), limits, k, data, it)
        ref = _Reference.sample(traj, dyn if options.torque else None, cart, options.check_dt, ref)
        ratios, factor_t, t_check = _reference_ratios(ref, lim, vfn, v_range, margins)
        if np.all(factor_t >= 1.0) or it == options.max_refinements:
            break
        caps = _tighten(caps, law, traj, t_check, factor_t, w)
    return TimedTrajectory(path, law, w, float(payload_kg), limits, k, data, it, ratios)


@lru_cache(maxsize=32)
def _joint_constraints(velocity: tuple, acceleration: tuple) -> tuple:
    """toppra's joint velocity and acceleration constraints (stateless; built once per limits:
    their constructors format the limits into a description, which costs more than a solve)."""
    return (
        tc.JointVelocityConstraint(np.asarray(velocity)),
        tc.JointAccelerationConstraint(np.asarray(acceleration), discretization_scheme=tc.DiscretizationType.Interpolation),
    )


def _parameterization_failed(code) -> Infeasible:
    return Infeasible(
        f"time parameterization failed ({code}); the path is not traversable under the limits",
        code="parameterization_failed",
    )


def _law(grid, sd_vec) -> TimeLaw:
    sd = np.asarray(sd_vec, dtype=float).copy()
    sd[0] = sd[-1] = 0.0
    return TimeLaw.from_velocities(grid, sd)


class _ToppraSolver:
    """toppra's TOPPRA with the seidel wrapper: every constraint re-evaluated on every solve."""

    def __init__(self, constraints: list, path: GeometricPath, grid: np.ndarray):
        self.constraints, self.path, self.grid = constraints, path, grid

    def solve(self, caps: np.ndarray) -> tuple[TimeLaw, object]:
        algo = ta.TOPPRA(self.constraints + [ExtraSpeedCap(caps)], self.path, gridpoints=self.grid, solver_wrapper="seidel")
        _sdd, sd_vec, _v, _K = algo.compute_parameterization(0.0, 0.0, return_data=True)
        data = algo.problem_data
        if sd_vec is None or data.return_code != ta.ParameterizationReturnCode.Ok:
            raise _parameterization_failed(data.return_code)
        return _law(self.grid, sd_vec), data


class _CompiledSolver:
    """The same problem: constraint parameters evaluated once (toppra's ``compute_constraint_params``),
    stacked into stage LPs once, and each solve (only the refinement caps change) one compiled pass."""

    def __init__(self, constraints: list, path: GeometricPath, grid: np.ndarray):
        self.grid = grid
        params = [c.compute_constraint_params(path, grid) for c in constraints]
        self.a, self.b, self.c, self.low, self.high = topp.stack_params(params, len(grid))
        self.deltas = np.diff(grid)

    def solve(self, caps: np.ndarray) -> tuple[TimeLaw, object]:
        low, high = self.low.copy(), self.high.copy()
        low[:, 1] = np.maximum(low[:, 1], 0.0)  # ExtraSpeedCap(caps): 0 <= x <= caps
        high[:, 1] = np.minimum(high[:, 1], caps)
        K, xs, us, code = topp.toppra_pass(self.a, self.b, self.c, low, high, self.deltas, 0.0, 0.0)
        data = ta.ParameterizationData()
        data.gridpoints, data.K = self.grid, K
        if code == topp.OK:
            data.return_code = ta.ParameterizationReturnCode.Ok
        elif code == topp.FAIL_UNCONTROLLABLE:
            data.return_code = ta.ParameterizationReturnCode.FailUncontrollable
        else:
            data.return_code = ta.ParameterizationReturnCode.ErrUnknown
        if code != topp.OK:
            raise _parameterization_failed(data.return_code)
        data.sd_vec, data.sdd_vec = np.sqrt(xs), us
        return _law(self.grid, data.sd_vec), data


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


def _speed_ratios(v: np.ndarray, q: np.ndarray, vfn: SpeedLimitFn, v_range: tuple[float, float], margin: float,
                  vq: np.ndarray) -> np.ndarray:
    """Per 4 ms step, its point speed over its limit (the strictest of its two ends' ``vfn``).

    The limit (a distance query per state: the expensive part) is evaluated only on the steps
    whose ratio could exceed ``margin`` or be the peak: with every limit in ``v_range`` = (lowest,
    highest), a step's ratio lies in [v / highest, v / lowest]. Elsewhere the lower end is
    returned, which changes neither the peak nor any ratio above the margin. ``vq`` (N,): the
    limit at the states where it is known (NaN elsewhere), filled in where evaluated here.
    """
    lo_ratio, hi_ratio = v / v_range[1], v / max(v_range[0], 1e-12)
    ratio = lo_ratio.copy()
    done = np.zeros(len(v), bool)
    last = len(v) - 1

    def evaluate(steps: np.ndarray) -> None:
        steps = steps[~done[steps]]
        if steps.size == 0:
            return
        wanted = np.zeros(len(v), bool)
        wanted[steps] = True
        wanted[np.minimum(steps + 1, last)] = True
        states = np.flatnonzero(wanted & np.isnan(vq))
        if states.size:
            vq[states] = vfn(q[states])
        ends = np.minimum(vq[steps], np.where(steps == last, np.inf, vq[np.minimum(steps + 1, last)]))
        ratio[steps] = v[steps] / ends
        done[steps] = True

    # the steps that could exceed the margin and the eight that could be fastest, in one query
    evaluate(np.union1d(np.nonzero(hi_ratio > margin)[0], np.argsort(hi_ratio)[-8:]))
    evaluate(np.nonzero(hi_ratio > ratio.max())[0])
    return ratio


def _reference_ratios(ref: _Reference, lim, vfn, v_range, margins):
    """Peak ratios value/limit of the sampled reference, and per sample the factor (<1: slow down) on s-dot^2."""
    dt, t, q, qd, qdd = ref.dt, ref.t, ref.q, ref.qd, ref.qdd
    jerk = np.zeros_like(qdd)
    jerk[:-1] = np.diff(qdd, axis=0) / dt
    r = {
        "velocity": np.max(np.abs(qd) / lim["velocity"], axis=1),
        "acceleration": np.max(np.abs(qdd) / lim["acceleration"], axis=1),
        "jerk": np.max(np.abs(jerk) / lim["jerk"], axis=1),
    }
    if ref.tau is not None:
        r["torque"] = np.max(np.abs(ref.tau) / lim["torque"], axis=1)
    v = np.zeros(len(t))
    v[:-1] = np.linalg.norm(np.diff(ref.P, axis=0), axis=2).max(axis=1) / dt
    r["speed"] = _speed_ratios(v, q, vfn, v_range, margins.get("speed", 1.0), ref.vq)
    # s-dot^2 scales velocity^2, acceleration^1 (roughly), jerk^(3/2), torque's dynamic part ^1.
    power = {"velocity": 2.0, "acceleration": 1.0, "jerk": 2.0 / 3.0, "torque": 1.0, "speed": 2.0}
    factor = np.ones(len(t))
    for key, ratio in r.items():
        m = margins.get(key, 1.0)
        over = ratio > m
        factor[over] = np.minimum(factor[over], 0.9 * (m / ratio[over]) ** power[key])
    return {key: float(val.max()) for key, val in r.items()}, factor, t


def _tighten(caps, law: TimeLaw, traj: TimedTrajectory, t, factor, w) -> np.ndarray:
    """Lower the s-dot^2 caps on the gridpoints that shaped each over-limit sample (its window [t-w, t])."""
    caps = caps.copy()
    x_now = np.maximum(law.sd**2, 1e-8)
    over = factor < 1.0
    s_hi, s_lo = law.state(t[over])[0], law.state(t[over] - w)[0]
    g = law.gridpoints
    lo = np.clip(np.searchsorted(g, s_lo, side="left") - 1, 0, len(g) - 1)
    hi = np.clip(np.searchsorted(g, s_hi, side="right"), 0, len(g) - 1)
    for a, b, f in zip(lo, hi, factor[over]):
        caps[a : b + 1] = np.minimum(caps[a : b + 1], f * x_now[a : b + 1])
    caps[0] = caps[-1] = _X_UNBOUNDED  # rest at both ends is set by toppra itself
    return caps


def _check_static_torque(dyn: Dynamics, path: GeometricPath, grid: np.ndarray, tau_lim: np.ndarray, payload_kg: float) -> None:
    G = dyn.gravity_batch(path(grid))
    over = np.abs(G) > tau_lim
    if over.any():
        k, j = np.argwhere(over)[0]
        raise Infeasible(
            f"holding {payload_kg:g} kg needs {abs(G[k, j]):.1f} N m at joint{j + 1} (allowed {tau_lim[j]:.1f} N m incl. "
            "safety factor) somewhere on the path; lower the payload or choose another path",
            code="torque_limit",
            joint=int(j + 1),
            needed_nm=round(float(abs(G[k, j])), 3),
            limit_nm=round(float(tau_lim[j]), 3),
            excess_nm=round(float(abs(G[k, j]) - tau_lim[j]), 3),
        )
