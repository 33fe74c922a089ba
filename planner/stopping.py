"""The path-keeping stop (IEC 60204-1 category 2, "stop on path") of a verified setpoint stream.

A stop requested at setpoint ``k`` keeps to the geometry that was verified: it re-times the rest
of the stream itself. With ``tau`` the stream's own time (s) as the path parameter and ``P(tau)``
the stream's joint positions (the quintic Hermite through every setpoint's q, qd, qdd: C2, exact
at the setpoints), the stop is a jerk-limited time scaling ``tau(t)`` that starts at the stream's pace
(``dtau/dt = 1``) and brakes to ``dtau/dt = 0``:

    q(t)   = P(tau)
    qd(t)  = P'(tau) v                      v = dtau/dt in [0, 1], a = d2tau/dt2 <= 0
    qdd(t) = P''(tau) v^2 + P'(tau) a
    torque = v^2 c(tau) + a m(tau) + g(tau)  c = M P'' + C(P') P', m = M P', g gravity (+ payload)

``tau(t)`` is ruckig's 1-D jerk-limited velocity-interface profile (braking ``a`` and its jerk
``j`` in 1/s and 1/s^2). Every candidate profile is checked before it is used: joint positions,
velocity, acceleration and jerk as sent and as finite differences of q (joined to the two
setpoints sent before it), and torque from the per-setpoint ``c``, ``m``, ``g`` (pinocchio RNEA with
the payload, computed once per stream). Candidates, strongest first: ``StopOptions.scales`` of the
nominal braking (the joint limits divided by the joints' path speed; its jerk from the streams'
jerk reserve). The search is incremental (``StopStepper``): one candidate evaluation per 4 ms
cycle; while none has passed the stream's own next setpoint is sent (verified motion) and the next
candidate starts from there. Where the stream itself brakes at its acceleration limit, braking
harder along the path is infeasible: the stream's own braking is then the stop, or the re-timing
starts after it.

Where no re-timing within ``max_delay_cycles`` passes (where the stream brakes at its acceleration
limit for longer, as a fast joint-space connection does; not seen on the seeded real plans, see
tests/planner/test_stopping.py), the stop is the verified stream itself up to its next point at
rest if that comes within ``max_stream_s``: on the path, and then the fastest stop on it. Only
beyond that, ``planner.setpoints.stop_from`` (ruckig from the state at ``k``, off the path) if it
stays within the joint position limits and the torque limits (RNEA per sample), else the stream. A setpoint at
rest (the stream's start, a segment boundary, its end) needs no stop. Nothing is ever clamped.

The per-stream preparation (``PathStopPlanner``: RNEA at every setpoint, the quintic pieces) runs
once before streaming starts; ``PathStopPlanner.stop(k)`` is exactly what ``stepper(k)`` streams.
"""

from __future__ import annotations

from dataclasses import dataclass
from enum import StrEnum
from typing import Any

import numpy as np
import ruckig

from core.arm import DT

from .dynamics import Dynamics
from .kinematics import Kinematics
from .robot_model import JointLimits, RobotModel
from .setpoints import STOP_JERK_RESERVE, ArmState, SetpointStream, _make_stream, stop_from

REL_TOL = 1e-9  # floating-point slack on the limits (relative)
FD_REL_TOL = 1e-6  # finite differences of q: rounding of q at 1e-16 rad / dt^3
ROW_CHUNK = 128  # setpoints whose torque rows are computed together when computed on demand


class StopMethod(StrEnum):
    ON_PATH = "on_path"  # re-timed along the remaining stream
    AT_REST = "at_rest"  # the setpoint is at rest: nothing to stop
    STREAM = "stream_to_rest"  # the verified stream itself to its next point at rest (its own braking)
    RUCKIG = "ruckig"  # planner.setpoints.stop_from: off the path (the fallback)


ON_PATH, AT_REST, STREAM, RUCKIG = StopMethod.ON_PATH, StopMethod.AT_REST, StopMethod.STREAM, StopMethod.RUCKIG


@dataclass(frozen=True)
class StopOptions:
    scales: tuple[float, ...] = (1.0, 0.7, 0.5, 0.35, 0.25, 0.15, 0.1, 0.05)
    # the search may let the stream run on this long before it gives up re-timing (0.6 s)
    max_delay_cycles: int = 150
    jerk_share: float = 2 * STOP_JERK_RESERVE  # nominal braking jerk, of the joints' jerk limit
    window_cycles: int = 250  # the path speed that sets the nominal braking: over the next 1 s of the stream
    max_stream_s: float = 1.5  # no re-timing passes: the stream itself to rest if it gets there this soon
    max_rate_decel: float = 50.0  # 1/s: cap on the braking of dtau/dt (a stream barely moving)
    max_rate_jerk: float = 1000.0  # 1/s^2
    # False: never the off-path fallback (ruckig's stop leaves the verified geometry and is not checked for
    # clearance or near-user speed here); the verified stream to its next point at rest instead, with
    # ``StopStepper.replaced`` saying so. The executor streams stops with it off.
    off_path: bool = True


@dataclass(frozen=True, eq=False)
class Stop:
    """One stop: ``stream`` starts with the setpoint it was requested at and ends at rest."""

    stream: SetpointStream
    from_setpoint: int
    method: StopMethod
    delay_s: float = 0.0  # time the stream ran on at its own pace before braking
    scale: float = 0.0  # braking strength used, of the nominal one

    @property
    def duration_s(self) -> float:
        return self.stream.duration


@dataclass(frozen=True)
class StopEnvelope:
    """A plan's stopping envelope: the stop from its fastest setpoint (TCP speed) and the longest stop
    over every ``stride``-th setpoint. Times in s, distances in m (TCP path length, base frame) and rad."""

    fastest_setpoint: int
    fastest_tcp_speed_mps: float
    stop_duration_s: float
    stop_tcp_distance_m: float
    stop_joint_distance_rad: float  # largest joint travel during that stop
    method: str  # StopMethod's value
    worst_stop_duration_s: float
    worst_setpoint: int
    worst_tcp_distance_m: float
    off_path_stops: int  # sampled setpoints whose stop leaves the path (RUCKIG, the fallback)
    sampled: int

    def to_dict(self) -> dict[str, Any]:
        return {k: (round(v, 6) if isinstance(v, float) else v) for k, v in self.__dict__.items()}


class StopStepper:
    """The stop from setpoint ``k`` (already sent), one sample per 4 ms cycle, searched incrementally.

    Each ``step()`` does at most one full candidate evaluation (a few tenths of a ms): while no
    re-timing has passed, it sends the stream's own next setpoint (verified motion) and tries the
    next candidate from there; once one passes, its samples follow. So the braking may start a few
    cycles after ``k`` (``delay_s``), and no cycle carries the whole search.
    """

    def __init__(self, planner: "PathStopPlanner", k: int):
        n = len(planner)
        if not 0 <= k < n:
            raise IndexError(f"setpoint {k} outside the stream's 0..{n - 1}")
        self.p, self.k, self.cur = planner, k, k
        self.rest = planner.next_rest(k)
        self.method: StopMethod | None = AT_REST if planner.at_rest(k) else None
        self.scale = 0.0
        self.decided_at = k
        self._j = 0  # next braking strength to evaluate
        self._tail: SetpointStream | None = None
        self._pos = 0
        self.finished = self.method == AT_REST
        # why the off-path fallback was not taken (the stream to rest instead): "off_path_unverified"
        # (StopOptions.off_path is off) or "off_path_over_limits" (ruckig's stop failed the checks)
        self.replaced: str | None = None

    @property
    def duration_s(self) -> float | None:
        """The whole stop's duration once decided (None while still searching)."""
        if self.method is None:
            return None
        head = (self.decided_at - self.k) * self.p.dt
        tail = self._tail.duration if self._tail is not None else (self.rest - self.decided_at) * self.p.dt
        return head + (0.0 if self.method == AT_REST else tail)

    @property
    def delay_s(self) -> float:
        return (self.decided_at - self.k) * self.p.dt

    def step(self) -> tuple[np.ndarray, np.ndarray, np.ndarray, bool]:
        p = self.p
        if self.finished:
            return p.q[self.cur], np.zeros_like(p.qd[self.cur]), np.zeros_like(p.qdd[self.cur]), True
        if self.method is None:
            self._search()
        if self._tail is not None:  # the decided re-timing (or ruckig's stop)
            self._pos += 1
            t = self._tail
            i = self._pos
            self.finished = i == len(t) - 1
            return t.q[i], t.qd[i], t.qdd[i], self.finished
        self.cur += 1  # the stream's own next setpoint: searching, or STREAM to its point at rest
        self.finished = self.cur >= self.rest
        if self.finished and self.method is None:  # reached rest on the stream while searching
            self._decide(STREAM, None)
        return p.q[self.cur], p.qd[self.cur], p.qdd[self.cur], self.finished

    def _search(self) -> None:
        p, o, cur = self.p, self.p.options, self.cur
        left_s = (self.rest - cur) * p.dt  # the stream's own way to rest from here
        if cur - self.k > o.max_delay_cycles:
            fb = None
            if left_s > o.max_stream_s:
                fb = p._ruckig(cur) if o.off_path else None
                if fb is None:
                    self.replaced = "off_path_over_limits" if o.off_path else "off_path_unverified"
            self._decide(RUCKIG if fb is not None else STREAM, fb)
            return
        for j in range(self._j, len(o.scales)):
            if p._onset(cur, self.rest, o.scales[j]) is None:
                continue  # cheap: its first braking cycle already exceeds the jerk limit
            self._j = j + 1
            rows = p._retimed(cur, self.rest, o.scales[j])
            if rows is not None:
                self.scale = o.scales[j]
                # the stream's own braking, when it is at rest sooner
                self._decide(ON_PATH, rows) if rows.duration < left_s else self._decide(STREAM, None)
            return
        self._j = min(self._j, len(o.scales) - 1)  # all strengths tried: keep trying the weakest, later on

    def _decide(self, method: StopMethod, tail: SetpointStream | None) -> None:
        self.method, self._tail, self.decided_at = method, tail, self.cur


class PathStopPlanner:
    """The stops of one verified stream (arrays q, qd, qdd (N, 6) every ``dt``), prepared once."""

    def __init__(self, q, qd, qdd, dt: float = DT, limits: JointLimits | None = None, *,
                 robot: RobotModel | None = None, payload_kg: float = 0.0, options: StopOptions = StopOptions(),
                 dynamics: Dynamics | None = None, precompute: bool = True):
        """``precompute`` False: the torque rows of a stretch of the stream are computed when a stop first
        needs them (a plan's stop envelope reads a few per cent of them); True (the executor's): all of them
        now, so that no stop computes them inside the 250 Hz loop."""
        self.robot = robot or RobotModel.default()
        self.limits = limits or self.robot.limits
        self.options, self.dt, self.payload_kg = options, float(dt), float(payload_kg)
        self.q, self.qd, self.qdd = (np.ascontiguousarray(a, dtype=float) for a in (q, qd, qdd))
        n = len(self.q)
        lim = self.limits.arrays()
        self.lo, self.hi = lim["lower"], lim["upper"]
        self.vmax, self.amax, self.jmax, self.tmax = (lim[k] for k in ("velocity", "acceleration", "jerk", "torque"))
        self.t = np.arange(n) * self.dt
        self._C = quintic_hermite(self.q, self.qd, self.qdd, self.dt)
        # torque = v^2 c + a m + g along the re-timed path, per setpoint (RNEA with tool and payload):
        # TOPP-RA's torque rows with the stream's time as the path parameter (P' = qd, P'' = qdd)
        ours = dynamics is not None and dynamics.robot is self.robot and dynamics.payload_kg == self.payload_kg and dynamics.compiled
        dyn = dynamics if ours else Dynamics(self.robot, self.payload_kg)
        self.m, self.c, self.g = (np.empty_like(self.q) for _ in range(3))
        self._rows_done = np.zeros(-(-n // ROW_CHUNK), bool)
        self._dyn = dyn
        if precompute:
            self._torque_rows(0, n - 1)
        rest = np.flatnonzero(~np.any(self.qd != 0.0, axis=1) & ~np.any(self.qdd != 0.0, axis=1))
        self._rest = rest if len(rest) and rest[-1] == n - 1 else np.append(rest, n - 1)

    def _torque_rows(self, lo: int, hi: int) -> None:
        """The torque rows of setpoints lo..hi (inclusive) computed, in chunks of ``ROW_CHUNK`` (each row
        depends on its own setpoint only: the same values as computing all of them at once)."""
        for c in range(max(lo, 0) // ROW_CHUNK, min(hi, len(self) - 1) // ROW_CHUNK + 1):
            if not self._rows_done[c]:
                a, b = c * ROW_CHUNK, min((c + 1) * ROW_CHUNK, len(self))
                self.m[a:b], self.c[a:b], self.g[a:b] = self._dyn.torque_rows(self.q[a:b], self.qd[a:b], self.qdd[a:b])
                self._rows_done[c] = True

    @classmethod
    def for_stream(cls, stream: SetpointStream, limits: JointLimits | None = None, *, robot: RobotModel | None = None,
                   payload_kg: float | None = None, options: StopOptions = StopOptions(),
                   dynamics: Dynamics | None = None, precompute: bool = True) -> "PathStopPlanner":
        pl = float(np.max(stream._payload(payload_kg))) if len(stream) else 0.0
        return cls(stream.q, stream.qd, stream.qdd, stream.dt, limits, robot=robot, payload_kg=pl, options=options, dynamics=dynamics,
                   precompute=precompute)

    def __len__(self) -> int:
        return len(self.q)

    def next_rest(self, k: int) -> int:
        """The first setpoint at rest after ``k`` (the stream's end at the latest)."""
        return int(self._rest[np.searchsorted(self._rest, k, side="right")]) if k < len(self) - 1 else len(self) - 1

    def at_rest(self, k: int) -> bool:
        return not (np.any(self.qd[k] != 0.0) or np.any(self.qdd[k] != 0.0))

    def jerk_at(self, k: int) -> np.ndarray:
        return (self.qdd[k + 1] - self.qdd[k]) / self.dt if k + 1 < len(self) else np.zeros(len(self.qdd[k]))

    def path(self, tau: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """P, P', P'' (M, 6) at stream times ``tau`` (s), from the quintic pieces between setpoints."""
        n = len(self)
        if n < 2:
            z = np.zeros((len(tau), self.q.shape[1]))
            return z + self.q[0], z, z
        i = np.clip((tau / self.dt).astype(int), 0, n - 2)
        x = (tau - self.t[i])[:, None]
        c = self._C[i]  # (M, 6 coefficients, 6 joints)
        p = c[:, 5]
        for m in range(4, -1, -1):
            p = p * x + c[:, m]
        d1 = c[:, 5] * 5
        for m in range(4, 0, -1):
            d1 = d1 * x + c[:, m] * m
        d2 = c[:, 5] * 20
        for m in range(4, 1, -1):
            d2 = d2 * x + c[:, m] * (m * (m - 1))
        return p, d1, d2

    def stepper(self, k: int) -> StopStepper:
        return StopStepper(self, k)

    def stream_stepper(self, k: int) -> StopStepper:
        """The stream itself from ``k`` to its next point at rest (``STREAM``), decided at once: no search."""
        st = StopStepper(self, k)
        if st.method is None:
            st._decide(STREAM, None)
        return st

    # -- the stop ------------------------------------------------------------------------------
    def stop(self, k: int) -> Stop:
        """The whole stop from setpoint ``k``: exactly what ``stepper(k)`` streams, after ``q[k]``."""
        st = self.stepper(k)
        Q, QD, QDD = [self.q[k]], [self.qd[k]], [self.qdd[k]]
        while not st.finished:
            q, qd, qdd, _ = st.step()
            Q.append(q)
            QD.append(qd)
            QDD.append(qdd)
        return Stop(_make_stream(self.dt, np.array(Q), np.array(QD), np.array(QDD), "stop"), k, st.method,
                    delay_s=st.delay_s, scale=st.scale)

    def _onset(self, s: int, r: int, scale: float) -> tuple[float, float] | None:
        """The braking (path-rate deceleration 1/s, its jerk 1/s^2) at ``scale`` from setpoint ``s``, or None
        where its first cycle (-P' jerk added to the stream's own) cannot pass."""
        o = self.options
        path_speed = np.max(np.abs(self.qd[s:min(r, s + o.window_cycles) + 1]), axis=0)  # rad/s at dtau/dt = 1
        with np.errstate(divide="ignore"):
            # the braking's jerk comes out of the streams' jerk reserve (setpoints.STOP_JERK_RESERVE) at first
            decel = min(o.max_rate_decel, float(np.min(self.amax / path_speed))) * scale
            jerk = min(o.max_rate_jerk, float(np.min(o.jerk_share * self.jmax / path_speed))) * scale
        onset = self.jerk_at(s) - self.qd[s] * jerk
        return None if np.any(np.abs(onset) > self.jmax) else (decel, jerk)

    def _retimed(self, s: int, r: int, scale: float) -> SetpointStream | None:
        """Braking from setpoint ``s`` (row 0) along the stream at ``scale``; None if a check fails."""
        dt = self.dt
        braking = self._onset(s, r, scale)
        if braking is None:
            return None
        decel, jerk = braking
        tau, v, a = _rate_profile(self.t[s], decel, jerk, dt)
        t_rest = self.t[r]
        over = np.flatnonzero(tau >= t_rest)
        if len(over):  # the path reaches a point at rest first: the stop ends there, at rest
            cut = int(over[0])
            tau, v, a = tau[:cut + 1], v[:cut + 1], a[:cut + 1]
            tau[-1], v[-1], a[-1] = t_rest, 0.0, 0.0
        Q, P1, P2 = self.path(tau)
        QD = P1 * v[:, None]
        QDD = P2 * (v * v)[:, None] + P1 * a[:, None]
        QD[-1], QDD[-1] = 0.0, 0.0
        if len(over):
            Q[-1] = self.q[r]
        Q = np.vstack([self.q[s], Q])
        QD = np.vstack([self.qd[s], QD])
        QDD = np.vstack([self.qdd[s], QDD])
        tq = self._path_torque(tau, v, a)
        if not self._within_limits(s, Q, QD, QDD, tq):
            return None
        return _make_stream(dt, Q, QD, QDD, "stop")

    def _path_torque(self, tau: np.ndarray, v: np.ndarray, a: np.ndarray) -> np.ndarray:
        x = tau / self.dt
        i = np.clip(np.floor(x).astype(int), 0, len(self) - 2) if len(self) > 1 else np.zeros(len(x), int)
        w = (x - i)[:, None]
        j = np.minimum(i + 1, len(self) - 1)
        if len(i):
            self._torque_rows(int(i.min()), int(j.max()))

        def lerp(arr):
            return arr[i] * (1 - w) + arr[j] * w

        return (v * v)[:, None] * lerp(self.c) + a[:, None] * lerp(self.m) + lerp(self.g)

    def _within_limits(self, k: int, Q, QD, QDD, tau) -> bool:
        """Positions, velocity/acceleration as sent and jerk (qdd differences), finite differences of q
        joined to the setpoints before ``k``, and torque."""
        dt, tol = self.dt, 1 + REL_TOL
        if np.any(Q < self.lo - 1e-12) or np.any(Q > self.hi + 1e-12):
            return False
        if np.any(np.abs(QD) > self.vmax * tol) or np.any(np.abs(QDD) > self.amax * tol):
            return False
        if np.any(np.abs(tau) > self.tmax * tol):
            return False
        b = max(k - 2, 0)
        Qf = np.vstack([self.q[b:k], Q])
        QDDf = np.vstack([self.qdd[b:k], QDD])
        if len(QDDf) > 1 and np.any(np.abs(np.diff(QDDf, axis=0)) / dt > self.jmax * tol):
            return False
        for order, lim in ((1, self.vmax), (2, self.amax), (3, self.jmax)):
            if len(Qf) > order and np.any(np.abs(np.diff(Qf, n=order, axis=0)) / dt**order > lim * (1 + FD_REL_TOL)):
                return False
        return bool(np.all(np.isfinite(Q)))

    def _ruckig(self, k: int) -> SetpointStream | None:
        s = stop_from(ArmState.of(self.q[k], self.qd[k], self.qdd[k]), self.limits, dt=self.dt)
        tau = self._dyn.inverse_dynamics_batch(s.q, s.qd, s.qdd)
        return s if self._within_limits(k, s.q, s.qd, s.qdd, tau) else None


def quintic_hermite(q: np.ndarray, qd: np.ndarray, qdd: np.ndarray, dt: float) -> np.ndarray:
    """Coefficients (N-1, 6, joints) of the C2 quintic through each pair of consecutive setpoints' q, qd, qdd
    (the piece of interval i is sum_m c[i, m] x^m, x in [0, dt])."""
    if len(q) < 2:
        return np.zeros((0, 6, q.shape[1]))
    h = dt
    y0, v0, a0, y1, v1, a1 = q[:-1], qd[:-1], qdd[:-1], q[1:], qd[1:], qdd[1:]
    dy = y1 - y0
    c3 = (20 * dy - (8 * v1 + 12 * v0) * h - (3 * a0 - a1) * h**2) / (2 * h**3)
    c4 = (-30 * dy + (14 * v1 + 16 * v0) * h + (3 * a0 - 2 * a1) * h**2) / (2 * h**4)
    c5 = (12 * dy - 6 * (v1 + v0) * h - (a0 - a1) * h**2) / (2 * h**5)
    return np.stack([y0, v0, a0 / 2, c3, c4, c5], axis=1)


def _rate_profile(tau0: float, decel: float, jerk: float, dt: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """ruckig's jerk-limited braking of dtau/dt from 1 to 0 (1-D velocity interface), sampled every ``dt``
    after its start: (tau, v, a), the last sample at rest."""
    otg, inp, traj = ruckig.Ruckig(1, dt), ruckig.InputParameter(1), ruckig.Trajectory(1)
    inp.control_interface = ruckig.ControlInterface.Velocity
    inp.duration_discretization = ruckig.DurationDiscretization.Discrete
    inp.current_position, inp.current_velocity, inp.current_acceleration = [tau0], [1.0], [0.0]
    inp.target_velocity, inp.target_acceleration = [0.0], [0.0]
    inp.max_velocity, inp.max_acceleration, inp.max_jerk = [1.0], [decel], [jerk]
    res = otg.calculate(inp, traj)
    if res not in (ruckig.Result.Working, ruckig.Result.Finished):
        raise RuntimeError(f"ruckig could not brake the path rate ({res})")
    n = max(int(round(traj.duration / dt)), 1)
    ts = np.arange(1, n + 1) * dt
    prof = traj.profiles[0][0]
    if prof.brake.duration > 0.0:  # not for this start (v = 1 = max, a = 0); sampled point by point then
        out = np.array([[x[0] for x in traj.at_time(t)] for t in ts])
        tau, v, a = out[:, 0], out[:, 1], out[:, 2]
    else:  # ruckig's seven constant-jerk phases, sampled at once
        dur = np.asarray(prof.t)
        start = np.concatenate([[0.0], np.cumsum(dur)[:-1]])
        i = np.clip(np.searchsorted(start, ts, side="right") - 1, 0, len(dur) - 1)
        x = ts - start[i]
        j, a0, v0, p0 = (np.asarray(arr)[i] for arr in (prof.j, prof.a[:-1], prof.v[:-1], prof.p[:-1]))
        tau = p0 + x * (v0 + x * (a0 / 2 + x * j / 6))
        v = v0 + x * (a0 + x * j / 2)
        a = a0 + x * j
    v, a = np.clip(v, 0.0, 1.0), np.minimum(a, 0.0)
    return tau, v, a


def stop_envelope(stream: SetpointStream, limits: JointLimits | None = None, *, robot: RobotModel | None = None,
                  payload_kg: float | None = None, stride: int | None = 10,
                  planner: PathStopPlanner | None = None, kinematics: Kinematics | None = None,
                  dynamics: Dynamics | None = None) -> StopEnvelope:
    """The plan's ``StopEnvelope``: the stop from its fastest setpoint and the longest over every
    ``stride``-th setpoint (``stride=None``: the fastest setpoint's stop only, ``sampled`` 0).

    ``kinematics`` and ``dynamics`` (for the stream's heaviest payload): the caller's, built once per
    worker; otherwise built here."""
    robot = robot or RobotModel.default()
    # the envelope's stops read the torque rows of a few per cent of the stream: computed on demand
    sp = planner or PathStopPlanner.for_stream(stream, limits, robot=robot, payload_kg=payload_kg, dynamics=dynamics,
                                               precompute=False)
    kin = kinematics or Kinematics(robot)
    tcp = kin.tcp_points_batch(stream.q)[:, 0]
    speed = np.zeros(len(stream))
    if len(stream) > 1:
        speed[1:] = np.linalg.norm(np.diff(tcp, axis=0), axis=1) / stream.dt
    fast = int(np.argmax(speed))

    def tcp_length(st: Stop) -> float:
        p = kin.tcp_points_batch(st.stream.q)[:, 0]
        return float(np.linalg.norm(np.diff(p, axis=0), axis=1).sum()) if len(p) > 1 else 0.0

    f = sp.stop(fast)
    worst, worst_k, off = f, fast, 0
    ks = [] if stride is None else list(range(0, len(stream), max(int(stride), 1)))
    for k in ks:
        st = sp.stop(k)
        off += st.method == RUCKIG
        if st.duration_s > worst.duration_s:
            worst, worst_k = st, k
    f_len = tcp_length(f)
    return StopEnvelope(
        fastest_setpoint=fast, fastest_tcp_speed_mps=float(speed[fast]), stop_duration_s=f.duration_s,
        stop_tcp_distance_m=f_len,
        stop_joint_distance_rad=float(np.max(np.abs(f.stream.q[-1] - f.stream.q[0]))) if len(f.stream) else 0.0,
        method=f.method.value, worst_stop_duration_s=worst.duration_s, worst_setpoint=worst_k,
        worst_tcp_distance_m=f_len if worst is f else tcp_length(worst), off_path_stops=off, sampled=len(ks))
