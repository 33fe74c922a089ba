"""Verification of the exact 250 Hz setpoint sequence that will be streamed: every setpoint, nothing sampled.

Every check runs on every setpoint, and the derivative limits also on finite differences of q
alone (the arm's servo mode executes q; a difference quotient is an average of the derivative,
so a stream inside the limits passes these too):

- ``inconsistent_stream``: non-finite values, wrong shapes, a clock that is not k*dt, a stream
  that does not end at rest, or qd/qdd that are not the derivatives of q. For a C2 stream with
  |jerk| <= J the trapezoid rule bounds |dq/dt - mean(qd)| <= J dt^2/12 and
  |dqd/dt - mean(qdd)| <= J dt/4; larger gaps mean the feed-forward lies about the motion;
- ``joint_limits``, ``velocity_limit``, ``acceleration_limit``, ``jerk_limit``;
- ``torque_limit``: RNEA with the tool and the payload (per setpoint for chained segments);
- ``collision``: ``checker.states_valid(Q)`` (margins are the checker's); minimum clearance
  from ``checker.clearances(Q)``. Between setpoints a joint moves at most v_max * dt
  (12.6 mm at 0.7 m for 180 deg/s), which the checker's margins must cover;
- ``speed_limit``: TCP and carried-object point speeds from finite differences of FK, against
  the strictest limit of a step's two ends (``RegionSpeedLimits`` with the checker's
  ``region_distances``; without it the ``elsewhere_mps`` cap);
- ``goal_not_reached``: the final setpoint's TCP within 1 mm and 0.5 deg of the goal.

FK runs once per verification: a checker with ``frames(Q)`` gives every setpoint's frames, which
the clearance, validity, region-distance, speed and goal checks all read.

A report with ``ok`` False is never a success: the caller rejects the plan with ``reason``.
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass, field, replace
from typing import Any

import numpy as np
import pinocchio as pin

from core.arrays import freeze_arrays
from core.errors import Failure
from core.poses import Pose

from .collision import FCL_BAND_M
from .dynamics import mechanical_energy
from .kinematics import Kinematics
from .speed_limits import RegionSpeedLimits, near_cutoff
from .robot_model import N_JOINTS, JointLimits, RobotModel
from .setpoints import SetpointStream, stream_torques

GOAL_TOL_M = 1e-3
GOAL_TOL_RAD = math.radians(0.5)
REL_TOL = 1e-6  # numerical slack on limits (relative), plus ABS_TOL
ABS_TOL = 1e-9

REASONS = (
    "ok",
    "inconsistent_stream",
    "joint_limits",
    "velocity_limit",
    "acceleration_limit",
    "jerk_limit",
    "torque_limit",
    "collision",
    "speed_limit",
    "goal_not_reached",
)


@dataclass(frozen=True)
class VerificationReport:
    ok: bool
    reason: str  # first failed check (REASONS order), "ok" if none
    detail: str
    failures: tuple[str, ...]  # every failed check
    n_setpoints: int
    duration_s: float
    peak_torque_nm: tuple[float, ...]
    energy_j: float
    max_velocity_ratio: float  # peak |value| / limit over joints and setpoints
    max_acceleration_ratio: float
    max_jerk_ratio: float
    max_torque_ratio: float
    max_jerk: tuple[float, ...]  # rad/s^3 per joint, finite differences
    max_tcp_speed_mps: float
    max_speed_by_region_mps: dict[str, float] = field(default_factory=dict)  # while near that region
    min_clearance_m: float | None = None
    facts: dict = field(default_factory=dict)  # structured cause of the first failure (joint, bodies, ...)
    goal_error_m: float | None = None
    goal_error_rad: float | None = None
    tau: np.ndarray | None = field(default=None, repr=False, compare=False)  # (N, 6), for the trajectory file

    def __post_init__(self):
        freeze_arrays(self)  # read-only: a frozen result is not changed through its arrays

    def to_dict(self) -> dict[str, Any]:
        d = asdict(self)
        d.pop("tau")
        d["failures"] = list(self.failures)
        return d


def verify(
    stream: SetpointStream,
    robot: RobotModel | None = None,
    limits: JointLimits | None = None,
    payload_kg=None,
    checker=None,
    goal=None,
    speed_limits: RegionSpeedLimits | None = None,
    speed_points_tcp=((0.0, 0.0, 0.0),),
    *,
    kinematics: Kinematics | None = None,
    dynamics_for=None,
) -> VerificationReport:
    """Check every setpoint of ``stream`` (module docstring). ``goal``: 6 joints, a 4x4 TCP pose, a ``Pose`` or a pose dict.

    ``payload_kg``: a float, a (N,) array per setpoint, or None (the stream's own, else 0).
    ``kinematics`` and ``dynamics_for(payload_kg) -> Dynamics`` (of ``robot``): the caller's, built once
    per worker; otherwise built here.
    """
    robot = robot or RobotModel.default()
    limits = limits or robot.limits
    speed_limits = speed_limits or RegionSpeedLimits()
    lim = limits.arrays()
    fails: list[Failure] = []  # every failed check, with its structured facts

    Q, QD, QDD, dt = stream.q, stream.qd, stream.qdd, float(stream.dt)
    n = len(Q)
    problem = _consistency(stream, lim["jerk"])
    if problem:
        return _broken(problem, n)

    # Positions.
    lo_bad = Q < lim["lower"] - ABS_TOL
    hi_bad = Q > lim["upper"] + ABS_TOL
    if lo_bad.any() or hi_bad.any():
        k, j = np.argwhere(lo_bad | hi_bad)[0]
        fails.append(Failure("joint_limits", f"setpoint {k}: joint{j + 1} at {Q[k, j]:.4f} rad outside [{lim['lower'][j]:.4f}, {lim['upper'][j]:.4f}]",
                      facts={"joint": j + 1, "value_rad": float(Q[k, j]), "setpoint": k}))

    # Derivatives: the stream's own and finite differences of q (and of qd, qdd).
    d1 = np.diff(Q, axis=0) / dt
    d2 = np.diff(Q, n=2, axis=0) / dt**2
    d3 = np.diff(Q, n=3, axis=0) / dt**3
    vel = _peak(np.abs(QD), np.abs(d1))
    acc = _peak(np.abs(QDD), np.abs(np.diff(QD, axis=0) / dt), np.abs(d2))
    jerk = _peak(np.abs(np.diff(QDD, axis=0) / dt), np.abs(d3))
    ratios = {}
    for code, name, peak in (("velocity_limit", "velocity", vel), ("acceleration_limit", "acceleration", acc), ("jerk_limit", "jerk", jerk)):
        ratio = peak / lim[name]
        ratios[name] = float(ratio.max()) if len(ratio) else 0.0
        over = peak > lim[name] * (1 + REL_TOL) + ABS_TOL
        if over.any():
            j = int(np.argmax(ratio))
            fails.append(Failure(code, f"joint{j + 1} {name} {peak[j]:.4g} exceeds its limit {lim[name][j]:.4g}"))

    # Torque.
    if payload_kg is not None and np.ndim(payload_kg) == 1:
        tau = _torques_per_setpoint(stream, robot, np.asarray(payload_kg, dtype=float), dynamics_for)
    else:
        tau = stream_torques(stream, robot, None if payload_kg is None else float(payload_kg), dynamics_for)
    peak_tau = np.abs(tau).max(axis=0)
    t_ratio = peak_tau / lim["torque"]
    if np.any(peak_tau > lim["torque"] * (1 + REL_TOL)):
        j = int(np.argmax(t_ratio))
        k = int(np.argmax(np.abs(tau[:, j])))
        fails.append(Failure("torque_limit", f"setpoint {k}: joint{j + 1} needs {peak_tau[j]:.2f} N m, limit {lim['torque'][j]:.2f} N m",
                      facts={"joint": j + 1, "needed_nm": float(peak_tau[j]), "limit_nm": float(lim["torque"][j]),
                       "excess_nm": float(peak_tau[j] - lim["torque"][j]), "setpoint": k}))

    # Frames of every setpoint, once (module docstring).
    kin = kinematics or Kinematics(robot)
    shared = checker is not None and hasattr(checker, "frames")
    frames = checker.frames(Q) if shared else None
    on_frames = {"frames": frames} if shared else {}

    # Collision. min_clearance is the exact minimum over all states from genuine bounds, so a
    # minimum above the FCL band proves every state valid and states_valid can be skipped.
    min_clear = None
    exact_min = checker is not None and hasattr(checker, "min_clearance")
    if exact_min:
        min_clear = checker.min_clearance(Q, **on_frames)[0]
    elif checker is not None and hasattr(checker, "clearances"):
        min_clear = float(np.min(np.asarray(checker.clearances(Q, **on_frames), dtype=float)))
    if checker is not None and hasattr(checker, "states_valid") and (not exact_min or min_clear is None or min_clear <= FCL_BAND_M):
        valid = np.asarray(checker.states_valid(Q, **on_frames), dtype=bool)
        if not valid.all():
            k = int(np.argmin(valid))
            who, facts = "", {"setpoint": k}
            if hasattr(checker, "check"):
                rep = checker.check_many(Q[k:k + 1], frames=frames[k:k + 1])[0] if shared else checker.check(Q[k])
                who = f": {' - '.join(rep.closest)} ({rep.min_clearance_m * 1000:.0f} mm clearance)"
                facts.update(bodies=list(rep.closest), clearance_mm=round(rep.min_clearance_m * 1000, 1))
            fails.append(Failure("collision", f"setpoint {k} (t = {k * dt:.3f} s) is in collision or inside a safety margin{who}", facts=facts))

    # Near-user speed.
    pts = np.atleast_2d(np.asarray(speed_points_tcp, dtype=float))
    T = frames[:, 7] if shared else kin.tcp_batch(Q)
    # the TCP itself needs no rotation (R @ 0 adds only zeros: the same values)
    P = T[:, None, :3, 3] if not pts.any() else np.matmul(T[:, :3, :3], pts.T).transpose(0, 2, 1) + T[:, None, :3, 3]
    step = np.diff(P, axis=0)
    v_step = np.sqrt(np.add.reduce(step * step, axis=2)).max(axis=1) / dt  # (N-1,), np.linalg.norm's sum
    if checker is not None and hasattr(checker, "region_distances"):
        near = near_cutoff(checker.region_distances, speed_limits)  # only "nearer than near_m" is read below
        dist = {r: np.asarray(d, dtype=float) for r, d in checker.region_distances(Q, **on_frames, **near).items()}
    else:
        dist = {}
    vlim = speed_limits.speed_limit(dist) if dist else np.full(n, speed_limits.elsewhere_mps)
    step_lim = np.minimum(vlim[1:], vlim[:-1])
    by_region = {}
    for region, near in speed_limits.near_regions(dist).items():
        step_near = near[1:] | near[:-1]
        by_region[region] = float(v_step[step_near].max()) if step_near.any() else 0.0
    over = v_step > step_lim * (1 + REL_TOL)
    if over.any():
        k = int(np.argmax(v_step - step_lim))
        fails.append(Failure("speed_limit", f"step {k}: TCP/object speed {v_step[k]:.3f} m/s over the {step_lim[k]:.3f} m/s allowed there"))

    # Goal.
    gerr_m = gerr_rad = None
    if goal is not None:
        T_goal = _goal_pose(goal, kin)
        T_end = T[-1]
        gerr_m = float(np.linalg.norm(T_end[:3, 3] - T_goal[:3, 3]))
        gerr_rad = float(np.linalg.norm(pin.log3(T_goal[:3, :3].T @ T_end[:3, :3])))
        if gerr_m > GOAL_TOL_M or gerr_rad > GOAL_TOL_RAD:
            fails.append(Failure("goal_not_reached", f"final TCP {gerr_m * 1e3:.2f} mm and {math.degrees(gerr_rad):.3f} deg from the goal (allowed 1 mm, 0.5 deg)"))

    fails.sort(key=lambda f: REASONS.index(f.code))
    return VerificationReport(
        ok=not fails,
        reason=fails[0].code if fails else "ok",
        detail="; ".join(f.message for f in fails) if fails else "every setpoint within limits",
        failures=tuple(f.code for f in fails),
        facts=fails[0].facts if fails else {},
        n_setpoints=n,
        duration_s=float(stream.t[-1] - stream.t[0]),
        peak_torque_nm=tuple(map(float, peak_tau)),
        energy_j=mechanical_energy(stream.t, tau, QD),
        max_velocity_ratio=ratios["velocity"],
        max_acceleration_ratio=ratios["acceleration"],
        max_jerk_ratio=ratios["jerk"],
        max_torque_ratio=float(t_ratio.max()),
        max_jerk=tuple(map(float, jerk)),
        max_tcp_speed_mps=float(v_step.max()) if len(v_step) else 0.0,
        max_speed_by_region_mps=by_region,
        min_clearance_m=min_clear,
        goal_error_m=gerr_m,
        goal_error_rad=gerr_rad,
        tau=tau,
    )


def _peak(*arrays: np.ndarray) -> np.ndarray:
    """Per-joint max over several (M_i, 6) arrays (some may be empty)."""
    out = np.zeros(N_JOINTS)
    for a in arrays:
        if len(a):
            out = np.maximum(out, a.max(axis=0))
    return out


def _torques_per_setpoint(stream: SetpointStream, robot: RobotModel, payload: np.ndarray, dynamics_for=None) -> np.ndarray:
    if payload.shape != (len(stream),):
        raise ValueError(f"payload_kg per setpoint must have shape ({len(stream)},), got {payload.shape}")
    return stream_torques(replace(stream, payload_kg=payload), robot, dynamics_for=dynamics_for)


def _consistency(stream: SetpointStream, jmax: np.ndarray) -> str | None:
    Q, QD, QDD, t, dt = stream.q, stream.qd, stream.qdd, stream.t, float(stream.dt)
    n = len(t)
    if not (dt > 0 and math.isfinite(dt)):
        return f"dt must be a positive number of seconds, got {dt}"
    if n < 1 or any(a.shape != (n, N_JOINTS) for a in (Q, QD, QDD)):
        return f"q, qd, qdd must be ({n}, 6) arrays"
    if not all(np.all(np.isfinite(a)) for a in (t, Q, QD, QDD)):
        return "the stream contains NaN or infinite values"
    if np.max(np.abs(t - t[0] - np.arange(n) * dt)) > 1e-9:
        return "the clock t is not t0 + k*dt"
    if np.max(np.abs(QD[-1])) > ABS_TOL or np.max(np.abs(QDD[-1])) > 1e-6:
        return "the stream does not end at rest (the arm would hold the last q with a velocity jump)"
    if n >= 2:
        # The bounds hold for the stream's own jerk; take the larger of it and the limit so that a
        # jerk violation is reported as such, not as an inconsistency.
        jmax = np.maximum(jmax, np.abs(np.diff(QDD, axis=0) / dt).max(axis=0))
        gap_v = np.abs(np.diff(Q, axis=0) / dt - 0.5 * (QD[1:] + QD[:-1]))
        gap_a = np.abs(np.diff(QD, axis=0) / dt - 0.5 * (QDD[1:] + QDD[:-1]))
        tol_v = jmax * dt**2 / 12 * (1 + 1e-3) + 1e-9
        tol_a = jmax * dt / 4 * (1 + 1e-3) + 1e-9
        if np.any(gap_v > tol_v):
            k, j = np.argwhere(gap_v > tol_v)[0]
            return f"step {k}: joint{j + 1} qd disagrees with the motion of q by {gap_v[k, j]:.3g} rad/s"
        if np.any(gap_a > tol_a):
            k, j = np.argwhere(gap_a > tol_a)[0]
            return f"step {k}: joint{j + 1} qdd disagrees with the change of qd by {gap_a[k, j]:.3g} rad/s^2"
    return None


def _broken(detail: str, n: int) -> VerificationReport:
    nan6 = tuple([float("nan")] * N_JOINTS)
    return VerificationReport(
        ok=False, reason="inconsistent_stream", detail=detail, failures=("inconsistent_stream",), n_setpoints=n,
        duration_s=float("nan"), peak_torque_nm=nan6, energy_j=float("nan"), max_velocity_ratio=float("nan"),
        max_acceleration_ratio=float("nan"), max_jerk_ratio=float("nan"), max_torque_ratio=float("nan"),
        max_jerk=nan6, max_tcp_speed_mps=float("nan"),
    )


def _goal_pose(goal, kin: Kinematics) -> np.ndarray:
    if isinstance(goal, Pose):
        return goal.matrix()
    if isinstance(goal, dict):
        return Pose.from_dict(goal).matrix()
    g = np.asarray(goal, dtype=float)
    if g.shape == (4, 4):
        return g
    if g.shape == (N_JOINTS,):
        return kin.tcp(g)
    raise ValueError(f"goal must be 6 joints, a 4x4 TCP pose or a pose; got shape {g.shape}")
