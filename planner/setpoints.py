"""250 Hz jerk-limited setpoints with ruckig (online ``update()`` loop, community edition).

Three generators, each returning a ``SetpointStream`` (the exact sequence that is verified and
streamed):

- ``follow(traj, limits)``: tracks a TOPP-RA ``TimedTrajectory``. Each 4 ms cycle, ruckig plans
  from the current setpoint to the trajectory's state (q, qd, qdd) one lookahead ``L`` ahead (for a
  lookahead of whole cycles, at the time of setpoint k + L/dt: the trajectory's own 4 ms samples),
  with ``minimum_duration = L``, and we keep the first cycle of that plan. The lookahead lets the
  follower start smoothing an acceleration step of TOPP-RA (infinite jerk at gridpoints) before
  it happens, so the setpoints stay close to the path instead of lagging behind it. When the
  lookahead passes the end, the target becomes the goal at rest; the stream ends exactly there.
- ``connect(state, q_start, limits)``: from any current state (q, qd, qdd) to ``q_start`` at rest.
- ``stop_from(state, limits)``: velocity-control interface, target velocity 0 and acceleration
  0: the fallback of the path-keeping stop (``planner/stopping.py``), off the path.

``follow`` and ``connect`` run at ``1 - STOP_JERK_RESERVE`` of the jerk limit (the stop's reserve).
Every stream respects the velocity, acceleration and jerk limits given to ruckig, per cycle and
therefore also in its finite differences (a difference quotient is an average of the derivative).
Joint position limits are not known to community ruckig; verification checks them.
"""

from __future__ import annotations

import gc
import itertools
import math
from contextlib import contextmanager
from dataclasses import dataclass, field

import numpy as np
import ruckig
from scipy.spatial import cKDTree

from core.arrays import freeze_arrays
from core.arm import DT
from core.errors import Infeasible

from .dynamics import Dynamics
from .kernels.path import nearest_on_polyline
from .kinematics import Kinematics
from .robot_model import JOINT_NAMES, N_JOINTS, JointLimits, RobotModel

# Streams that move (follow, connect) keep this fraction of the jerk limit in reserve: the path-keeping
# stop (planner/stopping.py) brakes along the stream, which adds jerk to the stream's own; with no
# reserve it could only start braking where the follower is not at its jerk limit.
STOP_JERK_RESERVE = 0.1


@dataclass(frozen=True)
class ArmState:
    """A joint state (rad, rad/s, rad/s^2), joint order J1..J6."""

    q: tuple[float, ...]
    qd: tuple[float, ...] = (0.0,) * N_JOINTS
    qdd: tuple[float, ...] = (0.0,) * N_JOINTS

    @staticmethod
    def at_rest(q) -> "ArmState":
        return ArmState(tuple(map(float, q)))

    @staticmethod
    def of(q, qd=None, qdd=None) -> "ArmState":
        z = (0.0,) * N_JOINTS
        return ArmState(
            tuple(map(float, q)),
            z if qd is None else tuple(map(float, qd)),
            z if qdd is None else tuple(map(float, qdd)),
        )


@dataclass(frozen=True)
class FollowOptions:
    dt: float = DT
    lookahead_s: float = 0.02
    limit_factor: float = 1.0  # on the velocity, acceleration and jerk limits handed to ruckig
    max_duration_s: float = 600.0  # guard against a follower that never finishes


@dataclass(frozen=True, eq=False)
class SetpointStream:
    """Setpoints every ``dt`` seconds: t (N,), q, qd, qdd, jerk (N, 6). ``jerk[k]`` = (qdd[k+1] - qdd[k]) / dt, last row 0.

    For a followed trajectory, ``max_path_deviation_rad`` is the largest joint-space distance of
    a setpoint from the planned path, ``max_tcp_deviation_m`` the TCP displacement between a
    setpoint and its nearest path point, and ``max_lag_rad`` the largest time-aligned error
    |q(t) - q_planned(t)| (the follower's lag, not a geometric error).
    """

    dt: float
    t: np.ndarray
    q: np.ndarray
    qd: np.ndarray
    qdd: np.ndarray
    jerk: np.ndarray
    kind: str  # "follow", "connect", "stop", "chain"
    max_path_deviation_rad: float = 0.0
    max_tcp_deviation_m: float = 0.0
    max_lag_rad: float = 0.0
    payload_kg: np.ndarray | None = field(default=None, repr=False)  # (N,) per setpoint, for chained segments

    def __post_init__(self):
        freeze_arrays(self)  # read-only: a frozen result is not changed through its arrays

    def __len__(self) -> int:
        return len(self.t)

    @property
    def duration(self) -> float:
        return float(self.t[-1] - self.t[0])

    @property
    def final(self) -> ArmState:
        return ArmState.of(self.q[-1], self.qd[-1], self.qdd[-1])

    def to_trajectory_doc(
        self,
        *,
        robot: RobotModel | None = None,
        payload_kg: float | None = None,
        tau: np.ndarray | None = None,
        scene: str | None = None,
        goal: dict | None = None,
        plan_id: str | None = None,
        **extra,
    ) -> dict:
        """The trajectory file (docs/API.md, "Trajectory file"): the one builder, also of
        ``PlanResult.trajectory``. ``tau`` defaults to RNEA with the tool and payload; ``payload_kg``
        None: the stream's own per setpoint; ``extra`` keys (segments, summary...) are added as given."""
        if tau is None:
            tau = stream_torques(self, robot, payload_kg)
        pl = self._payload(payload_kg)
        doc = {} if plan_id is None else {"plan_id": plan_id}
        doc.update({
            "joint_names": list(JOINT_NAMES),
            "dt": float(self.dt),
            "t": self.t.tolist(),
            "q": self.q.tolist(),
            "qd": self.qd.tolist(),
            "qdd": self.qdd.tolist(),
            "tau": np.asarray(tau).tolist(),
        })
        if scene is not None:
            doc["scene"] = scene
        doc["payload_kg"] = float(pl.max()) if len(pl) else 0.0
        doc["payload_kg_per_setpoint"] = pl.tolist()
        if goal is not None:
            doc["goal"] = goal
        doc.update(extra)
        return doc

    def _payload(self, payload_kg: float | None) -> np.ndarray:
        if payload_kg is not None:
            return np.full(len(self), float(payload_kg))
        if self.payload_kg is not None:
            return self.payload_kg
        return np.zeros(len(self))


def stream_torques(stream: SetpointStream, robot: RobotModel | None = None, payload_kg: float | None = None,
                   dynamics_for=None) -> np.ndarray:
    """RNEA (tool + payload) at every setpoint; per-setpoint payloads of a chained stream respected.

    ``dynamics_for(payload_kg) -> Dynamics`` (of ``robot``): the caller's models, built once per worker
    (``PlanningPipeline.dynamics_for``); otherwise built here."""
    robot = robot or RobotModel.default()
    model = dynamics_for or (lambda m: Dynamics(robot, m))
    pl = stream._payload(payload_kg)
    tau = np.empty_like(stream.q)
    for m in np.unique(pl):
        idx = np.flatnonzero(pl == m)
        tau[idx] = model(float(m)).inverse_dynamics_batch(stream.q[idx], stream.qd[idx], stream.qdd[idx])
    return tau


def chain(streams: list[SetpointStream], payloads_kg: list[float] | None = None) -> SetpointStream:
    """One stream from consecutive ones (each ending at rest where the next starts); shared joints dropped."""
    if not streams:
        raise ValueError("nothing to chain")
    dt = streams[0].dt
    parts, pls = [], []
    for i, s in enumerate(streams):
        if abs(s.dt - dt) > 1e-12:
            raise ValueError("streams with different dt cannot be chained")
        lo = 0
        if parts:
            prev_q = parts[-1][1][-1]
            if np.max(np.abs(s.q[0] - prev_q)) > 1e-9 or np.any(s.qd[0] != 0) or np.any(parts[-1][2][-1] != 0):
                raise ValueError(f"stream {i} does not start where the previous one ends at rest")
            lo = 1
        parts.append((None, s.q[lo:], s.qd[lo:], s.qdd[lo:]))
        pl = payloads_kg[i] if payloads_kg is not None else None
        pls.append(s._payload(pl)[lo:])
    q = np.concatenate([p[1] for p in parts])
    qd = np.concatenate([p[2] for p in parts])
    qdd = np.concatenate([p[3] for p in parts])
    return _make_stream(
        dt,
        q,
        qd,
        qdd,
        "chain",
        max_path_deviation_rad=max(s.max_path_deviation_rad for s in streams),
        max_tcp_deviation_m=max(s.max_tcp_deviation_m for s in streams),
        max_lag_rad=max(s.max_lag_rad for s in streams),
        payload_kg=np.concatenate(pls),
    )


def _make_stream(dt, q, qd, qdd, kind, **extra) -> SetpointStream:
    q, qd, qdd = (np.ascontiguousarray(a, dtype=float) for a in (q, qd, qdd))
    jerk = np.zeros_like(qdd)
    jerk[:-1] = np.diff(qdd, axis=0) / dt
    t = np.arange(len(q)) * dt
    return SetpointStream(dt=dt, t=t, q=q, qd=qd, qdd=qdd, jerk=jerk, kind=kind, **extra)


# ---------------------------------------------------------------------------------------------
# ruckig plumbing
# ---------------------------------------------------------------------------------------------
class _Ruckig:
    """One ruckig instance, its input and output parameters; records every new state."""

    def __init__(self, limits: JointLimits, dt: float, factor: float = 1.0, start: ArmState | None = None,
                 jerk_reserve: float = 0.0):
        self.otg = ruckig.Ruckig(N_JOINTS, dt)
        self.inp = ruckig.InputParameter(N_JOINTS)
        self.out = ruckig.OutputParameter(N_JOINTS)
        lim = limits.arrays()
        self.vmax, self.amax, self.jmax = (factor * lim[k] for k in ("velocity", "acceleration", "jerk"))
        self.jmax = self.jmax * (1.0 - jerk_reserve)
        self.inp.max_velocity = self.vmax.tolist()
        self.inp.max_acceleration = self.amax.tolist()
        self.inp.max_jerk = self.jmax.tolist()
        # Durations in whole cycles: a plan then ends exactly on a setpoint.
        self.inp.duration_discretization = ruckig.DurationDiscretization.Discrete
        if start is not None:
            self.inp.current_position = list(start.q)
            self.inp.current_velocity = list(start.qd)
            self.inp.current_acceleration = list(start.qdd)
        self.Q = [list(self.inp.current_position)]
        self.QD = [list(self.inp.current_velocity)]
        self.QDD = [list(self.inp.current_acceleration)]

    def step(self):
        res = self.otg.update(self.inp, self.out)
        if res not in (ruckig.Result.Working, ruckig.Result.Finished):
            raise _ruckig_failed(res)
        self.out.pass_to_input(self.inp)
        self.Q.append(self.out.new_position)
        self.QD.append(self.out.new_velocity)
        self.QDD.append(self.out.new_acceleration)
        return res

    def track(self, positions: list, velocities: list, accelerations: list) -> None:
        """``step()`` towards each target in turn (the follower's loop: one ruckig update per 4 ms
        cycle, its Python overhead kept out of the loop body)."""
        otg, inp, out = self.otg, self.inp, self.out
        Q, QD, QDD = self.Q, self.QD, self.QDD
        update, pass_to_input = otg.update, out.pass_to_input
        working, finished = ruckig.Result.Working, ruckig.Result.Finished
        for p, v, a in zip(positions, velocities, accelerations):
            inp.target_position, inp.target_velocity, inp.target_acceleration = p, v, a
            res = update(inp, out)
            if res != working and res != finished:
                raise _ruckig_failed(res)
            pass_to_input(inp)
            Q.append(out.new_position)
            QD.append(out.new_velocity)
            QDD.append(out.new_acceleration)

    def run_to_finish(self, max_steps: int):
        for _ in range(max_steps):
            if self.step() == ruckig.Result.Finished:
                return
        raise Infeasible("ruckig did not reach its target in the allowed time", code="setpoint_generation_failed")

    def arrays(self):
        """The recorded states as (N, 6) arrays; the per-cycle lists are released (the generator is done)."""
        out = tuple(_rows(x) for x in (self.Q, self.QD, self.QDD))
        self.Q = self.QD = self.QDD = None
        return out


def _rows(rows: list) -> np.ndarray:
    """(N, 6) float array of N lists of 6 floats (the same values as ``np.array``, in about half its time)."""
    return np.fromiter(itertools.chain.from_iterable(rows), float, count=N_JOINTS * len(rows)).reshape(len(rows), N_JOINTS)


def _ruckig_failed(res) -> Infeasible:
    return Infeasible(f"ruckig failed ({res}); the target state is outside the limits", code="setpoint_generation_failed")


def _target_in_limits(qd: np.ndarray, qdd: np.ndarray, vmax: np.ndarray, amax: np.ndarray, jmax: np.ndarray):
    """Clip a target so that ruckig accepts it: |v| <= vmax, |a| <= amax, and a ramp-down of a within vmax."""
    qdd = np.clip(qdd, -amax, amax)
    qd = np.clip(qd, -vmax, vmax)
    # The velocity reached while the acceleration ramps to zero at max jerk must stay in limits.
    room = np.maximum(vmax - np.abs(qd), 0.0)
    a_cap = np.sqrt(2.0 * jmax * room)
    same = np.sign(qdd) == np.sign(qd)
    qdd = np.where(same, np.clip(qdd, -a_cap, a_cap), qdd)
    return qd, qdd


# ---------------------------------------------------------------------------------------------
# Generators
# ---------------------------------------------------------------------------------------------
def follow(traj, limits: JointLimits | None = None, *, robot: RobotModel | None = None, options: FollowOptions = FollowOptions(),
           kinematics: Kinematics | None = None) -> SetpointStream:
    """Jerk-limited following of a ``TimedTrajectory``; ends exactly at its goal, at rest.

    ``kinematics``: the caller's (built once per worker; only its compiled batch FK is used)."""
    robot = robot or RobotModel.default()
    limits = limits or traj.limits
    dt, L, T = options.dt, options.lookahead_s, traj.duration
    rk = _Ruckig(limits, dt, options.limit_factor, ArmState.at_rest(traj.start), jerk_reserve=STOP_JERK_RESERVE)
    goal = traj.goal
    if T > options.max_duration_s:
        raise Infeasible(f"trajectory of {T:.1f} s exceeds the {options.max_duration_s:.0f} s guard", code="setpoint_generation_failed")
    # All lookahead targets at once (the sampler is vectorized; the loop is ruckig only).
    n_track = max(int(math.ceil((T - L) / dt)), 0)
    shift = _whole_cycles(L, dt)  # a lookahead of whole cycles: the targets are the trajectory's own 4 ms samples
    if not n_track:
        tq, tqd, tqdd = (np.zeros((0, 6)),) * 3
    elif shift is None:
        tq, tqd, tqdd = traj.sample(np.arange(n_track) * dt + L)
    else:
        tq, tqd, tqdd = traj.sampled(np.arange(shift, shift + n_track), dt)
    inp = rk.inp
    inp.minimum_duration = L
    tqd, tqdd = _target_in_limits(tqd, tqdd, rk.vmax, rk.amax, rk.jmax)
    with _collector_paused():
        rk.track(tq.tolist(), tqd.tolist(), tqdd.tolist())
        inp.target_position = goal.tolist()
        inp.target_velocity = [0.0] * N_JOINTS
        inp.target_acceleration = [0.0] * N_JOINTS
        inp.minimum_duration = max(T - n_track * dt, dt)
        rk.run_to_finish(int(math.ceil(options.max_duration_s / dt)))
        Q, QD, QDD = rk.arrays()
    _snap_final(Q, QD, QDD, goal)
    dev, tcp_dev = path_deviation(traj.path, Q, kinematics or Kinematics(robot))
    # the follower's lag: each setpoint against the trajectory at its own time (the trajectory's 4 ms samples)
    lag = float(np.linalg.norm(Q - traj.sampled(np.arange(len(Q)), dt)[0], axis=1).max())
    return _make_stream(dt, Q, QD, QDD, "follow", max_path_deviation_rad=dev, max_tcp_deviation_m=tcp_dev, max_lag_rad=lag)


@contextmanager
def _collector_paused():
    """Python's cyclic garbage collector off for the ruckig loop. The loop keeps six small lists per
    cycle alive until the arrays are built; every 700 of them start a collection that walks the
    young ones again, and the older passes walk every tracked object of the process (a planner
    holds about 200k): a third of the follower's CPU time (measured). The loop creates no reference
    cycles, so pausing loses nothing; the lists are released before it resumes (``_Ruckig.arrays``)."""
    was_enabled = gc.isenabled()
    gc.disable()
    try:
        yield
    finally:
        if was_enabled:
            gc.enable()


def _whole_cycles(L: float, dt: float) -> int | None:
    """L / dt when the lookahead ``L`` is a whole number of cycles (else None)."""
    shift = int(round(L / dt))
    return shift if shift >= 0 and abs(shift * dt - L) <= 1e-12 else None


def connect(state: ArmState, q_target, limits: JointLimits | None = None, *, dt: float = DT, max_duration_s: float = 120.0) -> SetpointStream:
    """Jerk-limited motion from the arm's current state to ``q_target`` at rest (straight in joint space when starting at rest)."""
    limits = limits or RobotModel.default().limits
    rk = _Ruckig(limits, dt, 1.0, state, jerk_reserve=STOP_JERK_RESERVE)
    rk.inp.target_position = [float(v) for v in q_target]
    rk.inp.target_velocity = [0.0] * N_JOINTS
    rk.inp.target_acceleration = [0.0] * N_JOINTS
    rk.run_to_finish(int(math.ceil(max_duration_s / dt)))
    Q, QD, QDD = rk.arrays()
    _snap_final(Q, QD, QDD, np.asarray(q_target, dtype=float))
    return _make_stream(dt, Q, QD, QDD, "connect")


def stop_from(state: ArmState, limits: JointLimits | None = None, *, dt: float = DT, synchronize: bool = True) -> SetpointStream:
    """Jerk-limited stop (IEC 60204-1 category 2) from any state: velocity and acceleration to zero.

    ``synchronize`` stops all joints together (the arm keeps roughly to its current direction
    instead of each joint braking on its own); off, each joint stops in its own minimum time.
    """
    limits = limits or RobotModel.default().limits
    rk = _Ruckig(limits, dt, 1.0, state)
    rk.inp.control_interface = ruckig.ControlInterface.Velocity
    rk.inp.synchronization = ruckig.Synchronization.Time if synchronize else ruckig.Synchronization.No
    rk.inp.target_velocity = [0.0] * N_JOINTS
    rk.inp.target_acceleration = [0.0] * N_JOINTS
    rk.run_to_finish(int(math.ceil(60.0 / dt)))
    Q, QD, QDD = rk.arrays()
    QD[-1] = 0.0
    QDD[-1] = 0.0
    return _make_stream(dt, Q, QD, QDD, "stop")


def _snap_final(Q, QD, QDD, goal: np.ndarray, tol: float = 1e-8) -> None:
    """Replace ruckig's last state (within ``tol`` of the goal) by the exact goal at rest."""
    err = float(np.max(np.abs(Q[-1] - goal)))
    if err > tol or np.max(np.abs(QD[-1])) > 1e-8 or np.max(np.abs(QDD[-1])) > 1e-6:
        raise Infeasible(f"setpoints end {err:.3g} rad from the goal, not at rest", code="setpoint_generation_failed")
    Q[-1], QD[-1], QDD[-1] = goal, 0.0, 0.0


def path_deviation(path, Q: np.ndarray, kin: Kinematics, spacing_rad: float = 2e-3) -> tuple[float, float]:
    """(max joint-space distance of Q from the path, max TCP displacement to that nearest path point)."""
    a, b = path.path_interval
    n = max(2, int(math.ceil((b - a) / spacing_rad)) + 1)
    S = np.linspace(a, b, n)
    P = path(S)
    _, j = cKDTree(P).query(Q)
    # Refine: project onto the polyline segments on both sides of the nearest sample (compiled).
    best, proj = nearest_on_polyline(np.ascontiguousarray(Q, dtype=float), np.ascontiguousarray(P), j.astype(np.int64))
    tcp = np.linalg.norm(kin.tcp_points_batch(Q)[:, 0] - kin.tcp_points_batch(proj)[:, 0], axis=1)
    return float(best.max()), float(tcp.max())
