"""Time parameterization (TOPP-RA) of a planned joint-space path.

Input: the planner's waypoints (K, 6), the arm's limits, the segment's payload and, near the
user, a TCP speed limit per body region. Output: a ``TimedTrajectory`` that the 250 Hz setpoint
stage follows.

Path shape: ``planner.path_geometry`` (corners blended within ``max_deviation_rad`` of the
validated polyline). Near-user limits per body region: ``planner.speed_limits``.
The constraint objects: ``planner.topp_constraints``; the result (``TimeLaw``, ``TimedTrajectory``)
and the sampled reference the refinement loop checks: ``planner.time_law``.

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

from dataclasses import dataclass

import numpy as np
import toppra.algorithm as ta

from core.errors import Infeasible

from .dynamics import Dynamics
from .kernels import topp
from .kinematics import Kinematics
from .path_geometry import GeometricPath, PathOptions, build_path, make_gridpoints
from .robot_model import JointLimits, RobotModel
from .speed_limits import RegionDistanceFn, RegionSpeedLimits, SpeedLimitFn, speed_limit_fn
from .time_law import TimeLaw, TimedTrajectory, _Reference, _unchanged_samples  # noqa: F401  (tests read the reference here)
from .topp_constraints import (X_UNBOUNDED, BatchedTorqueConstraint, CartesianSpeedConstraint, CurvatureJerkConstraint,
                               ExtraSpeedCap, joint_constraints, torque_constraint)


@dataclass(frozen=True)
class ParameterizationOptions:
    safety_factor: float = 0.95  # on velocity, acceleration and torque limits given to TOPP-RA
    speed_safety_factor: float = 0.9  # on the near-user Cartesian speed limits given to TOPP-RA
    path: PathOptions = PathOptions()
    torque: bool = True
    jerk_aware: bool = True  # cap the speed in bends so the curvature's jerk stays in budget
    smoothing_s: float | None = None  # box filter of the time law; None: from ``smoothing_jerk_fraction``
    # The box filter turns an acceleration step into a ramp of jerk step / w. w is chosen so that a full
    # reversal of the acceleration limit (2 a_i) makes this fraction of the jerk limit: w = 2 max(a_i / j_i)
    # / fraction. TOPP-RA accelerates at safety_factor x a_i, so its bang-bang switches make 0.95 x 0.84 = 0.8
    # of it, below the reference's jerk margin (0.9): they need no refinement re-solve (1.0, w = 2 max(a_i /
    # j_i), needed one on about half the segments; docs/BENCHMARKS.md, "Planning choices"). A tight retime
    # (lower safety_factor) keeps w, so its jerk demand drops with its acceleration.
    smoothing_jerk_fraction: float = 0.84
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
    w = options.smoothing_s if options.smoothing_s is not None else smoothing_window(lim, options)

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
        *joint_constraints(tuple(k * lim["velocity"]), tuple(k * lim["acceleration"])),
        ExtraSpeedCap(cart.compute_constraint_params(path, grid)[-1][:, 1]),
    ]
    if options.torque:
        _check_static_torque(dyn, path, grid, k * lim["torque"], payload_kg)
        constraints.append(BatchedTorqueConstraint(dyn, k * lim["torque"]) if options.compiled else torque_constraint(dyn, k * lim["torque"]))
    if options.jerk_aware:
        constraints.append(CurvatureJerkConstraint(k * lim["acceleration"], lim["jerk"]))
    solver = _CompiledSolver(constraints, path, grid) if options.compiled else _ToppraSolver(constraints, path, grid)
    caps = np.full(len(grid), X_UNBOUNDED)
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
    return TimedTrajectory(path, law, w, float(payload_kg), limits, k, data, it, ratios, (ref.dt, ref.q, ref.qd, ref.qdd))


def smoothing_window(lim: dict, options: ParameterizationOptions = ParameterizationOptions()) -> float:
    """The box filter's width w (s) for these limits (``ParameterizationOptions.smoothing_jerk_fraction``)."""
    return 2.0 * float(np.max(lim["acceleration"] / lim["jerk"])) / options.smoothing_jerk_fraction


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
    caps[0] = caps[-1] = X_UNBOUNDED  # rest at both ends is set by toppra itself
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
