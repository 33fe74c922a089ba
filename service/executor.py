"""The executor: streams a stored plan's verified setpoints to the arm at 250 Hz.

Safety rules, in the order the stream thread applies them every cycle:

1. Setpoints go out only while the arm's liveliness token ``alive/arm`` is present and its 250 Hz
   state stream (the heartbeat) is fresh. No state for ``heartbeat_timeout_s`` (40 ms) -> status
   ``aborted`` at once and a jerk-limited stop is streamed to the end (the vendor's servo mode has
   no watchdog of its own, so this is the only one between a dead link and a moving arm).
2. ``stop`` is taken at the next cycle boundary (<= one 4 ms cycle): the path-keeping stop of
   ``planner/stopping.py`` from the last published setpoint (the rest of the stream re-timed to rest
   within the joint velocity, acceleration, jerk and torque limits, on the verified path), searched
   one candidate per cycle (the stream's own setpoints meanwhile) and streamed to rest. Never an
   instantaneous halt, never a clamp.
3. The schedule is drift-free: setpoint k is due at ``t0 + k * dt`` (absolute deadlines), so a late
   cycle is caught up by the following ones and the mean rate stays exactly 1/dt. A stall longer
   than ``max_catchup_cycles`` (100 ms) re-anchors the schedule (counted as an overrun) instead of
   bursting a long backlog; by then the arm's own 3-cycle watchdog has stopped it anyway.

Before streaming, the arm's reported joints must match the plan's start within
``start_tolerance_rad`` (0.01 rad per joint, MoveIt's ``allowed_start_tolerance``) with the arm at
rest. Up to ``connect_max_rad`` (0.1 rad) away, a slow ruckig connection (25 % of the velocity
limit, 50 % of acceleration and jerk) from the reported state to the start is prepended and checked
against the same limits; further away the request is refused with ``start_mismatch``.
"""

from __future__ import annotations

import dataclasses
import itertools
import json
import logging
import queue
import threading
import time
import uuid
from collections import deque
from dataclasses import dataclass, field
from typing import Any, Callable

import numpy as np
import zenoh

from planner.robot_model import JointLimits, RobotModel
from planner.setpoints import ArmState, connect, stop_from
from planner.stopping import PathStopPlanner, StopStepper

from .config import Keys, realtime_thread
from .plan_store import StoredPlan

log = logging.getLogger("adl_motion.executor")
DT = 0.004


@dataclass(frozen=True)
class ExecutorConfig:
    dt: float = DT
    heartbeat_timeout_s: float = 0.040
    start_tolerance_rad: float = 0.01
    start_velocity_tolerance: float = 0.05  # rad/s: "at rest" for the start check
    connect_max_rad: float = 0.10
    connect_scale: tuple[float, float, float] = (0.25, 0.5, 0.5)  # of velocity, acceleration, jerk limits
    progress_every: int = 25  # cycles (10 Hz)
    spin_s: float = 0.0002  # busy-wait the last 0.2 ms before a deadline (sleep overshoot)
    settle_cycles: int = 25  # wait for the arm to acknowledge the last setpoint before ``done``
    max_catchup_cycles: int = 25
    # An execution started with a client_id whose token never shows up within this long counts as
    # client lost (the token normally arrives before the execute query, on the same link).
    client_grace_s: float = 1.0


@dataclass
class ArmView:
    """What the service knows about the arm: the latest state sample and the liveliness token."""

    alive: bool = False
    recv: float = -1.0  # time.monotonic() of the last state sample
    q: np.ndarray | None = None
    qd: np.ndarray | None = None
    seq: int = -1
    mode: str | None = None

    def age(self, now: float | None = None) -> float:
        return float("inf") if self.recv < 0 else (now or time.monotonic()) - self.recv


@dataclass
class _Job:
    execution_id: str
    plan_id: str
    q: np.ndarray
    qd: np.ndarray
    qdd: np.ndarray
    connection_n: int
    stops: PathStopPlanner | None = None  # the path-keeping stops of q, qd, qdd (planner/stopping.py)
    client_id: str | None = None
    on_client_loss: str = "stop"
    meta: dict = field(default_factory=dict)
    started: float = 0.0  # time.monotonic() when streaming began


@dataclass
class _Run:
    """The execution in progress (read by ``status``)."""

    job: _Job
    phase: str = "starting"  # starting | following | stopping | settling
    k: int = 0
    stop_reason: str | None = None
    lateness: list[float] = field(default_factory=list)
    overruns: int = 0
    max_err: float = 0.0


class StartRefused(Exception):
    def __init__(self, code: str, message: str, **detail: Any):
        super().__init__(message)
        self.code, self.message, self.detail = code, message, detail

    def to_dict(self) -> dict[str, Any]:
        err = {"code": self.code, "message": self.message}
        if self.detail:
            err["detail"] = self.detail
        return {"ok": False, "error": err}


def check_limits(limits: JointLimits, q: np.ndarray, qd: np.ndarray, dt: float, tol: float = 1e-6) -> str | None:
    """Cheap invariants of a setpoint sequence (the planner verified it fully); None if fine."""
    if not (np.all(np.isfinite(q)) and np.all(np.isfinite(qd))):
        return "non-finite setpoint"
    lo, hi, vmax = (np.asarray(a) for a in (limits.lower, limits.upper, limits.velocity))
    if np.any(q < lo - tol) or np.any(q > hi + tol):
        return "position outside the joint limits"
    if np.any(np.abs(qd) > vmax * (1 + 1e-6) + tol):
        return "velocity over the joint limit"
    if len(q) > 1 and np.any(np.abs(np.diff(q, axis=0)) > vmax * dt * 1.05 + 1e-6):
        return "step between consecutive setpoints over velocity limit x dt"
    return None


def ruckig_connect(limits: JointLimits, q_from, q_to, scale=(0.25, 0.5, 0.5), dt: float = DT):
    """The slow connection samples (after ``q_from``) to ``q_to`` at rest: ``planner.setpoints.connect``
    at ``scale`` of the velocity, acceleration and jerk limits."""
    slow = dataclasses.replace(limits, velocity=tuple(v * scale[0] for v in limits.velocity),
                               acceleration=tuple(v * scale[1] for v in limits.acceleration),
                               jerk=tuple(v * scale[2] for v in limits.jerk))
    s = connect(ArmState.at_rest(q_from), q_to, slow, dt=dt)
    return s.q[1:], s.qd[1:], s.qdd[1:]


class _RuckigStepper:
    """Streams a precomputed stop (a ``SetpointStream``) after its first row, like ``StopStepper``."""

    def __init__(self, stream):
        self.stream, self._i = stream, 0

    def step(self):
        s = self.stream
        self._i = min(self._i + 1, len(s) - 1)
        return s.q[self._i], s.qd[self._i], s.qdd[self._i], self._i == len(s) - 1


class Executor:
    """One execution at a time, inside the streamer process: ``execute``/``status`` come from the server
    over the streamer's pipe, ``stop`` from there and from the ``adl/<arm>/stop`` queryable."""

    def __init__(self, session: zenoh.Session, keys: Keys, limits: JointLimits | None = None,
                 config: ExecutorConfig | None = None, on_event: Callable[[dict], None] | None = None):
        self.session, self.keys = session, keys
        self.limits = limits or RobotModel.default().limits
        self.cfg = config or ExecutorConfig()
        self.on_event = on_event
        self.arm = ArmView()
        self._arm_lock = threading.Lock()
        self._seq = itertools.count(1)  # setpoint seq: monotonic over the service's lifetime
        # (seq, q) for tracking error; only the stream thread touches it (no lock)
        self._sent: deque[tuple[int, np.ndarray]] = deque(maxlen=512)
        self._lock = threading.Lock()
        self._run: _Run | None = None
        self._jobs: queue.Queue[_Job] = queue.Queue(maxsize=1)
        self._stop_req: str | None = None
        self._stop_ack = threading.Condition(self._lock)
        self._stop_info: dict | None = None
        self._closed = threading.Event()
        self.last_timing: dict[str, Any] = {}
        rt = dict(priority=zenoh.Priority.REAL_TIME, express=True, congestion_control=zenoh.CongestionControl.DROP)
        self._pub_sp = session.declare_publisher(keys.setpoints, **rt)
        self._pub_status = session.declare_publisher(keys.status, express=True)
        self._sub_state = session.declare_subscriber(keys.state, self._on_state)
        self._sub_alive = session.liveliness().declare_subscriber(keys.alive_arm, self._on_alive, history=True)
        self._clients: set[str] = set()  # client ids whose liveliness token is present
        self._clients_seen: set[str] = set()
        self._sub_clients = session.liveliness().declare_subscriber(keys.alive_client("*"), self._on_client,
                                                                    history=True)
        self._thread = threading.Thread(target=self._loop, name="executor", daemon=True)
        self._thread.start()

    # -- arm view (zenoh threads) ------------------------------------------------------------
    def _on_state(self, sample: zenoh.Sample) -> None:
        try:
            doc = json.loads(sample.payload.to_bytes())
            q = np.asarray(doc["q"], dtype=float)
            qd = np.asarray(doc.get("qd", [0.0] * 6), dtype=float)
            if q.shape != (6,) or qd.shape != (6,):
                return
            seq = int(doc.get("seq", -1))
        except Exception:  # noqa: BLE001 - a malformed state is ignored (and so ages out)
            return
        with self._arm_lock:
            a = self.arm
            a.recv, a.q, a.qd, a.seq, a.mode = time.monotonic(), q, qd, seq, doc.get("mode")

    def _on_alive(self, sample: zenoh.Sample) -> None:
        with self._arm_lock:
            self.arm.alive = sample.kind == zenoh.SampleKind.PUT

    def _on_client(self, sample: zenoh.Sample) -> None:
        cid = str(sample.key_expr).rsplit("/", 1)[-1]
        with self._arm_lock:
            if sample.kind == zenoh.SampleKind.PUT:
                self._clients.add(cid)
                self._clients_seen.add(cid)
                if len(self._clients_seen) > 4096:
                    self._clients_seen = set(self._clients)
            else:
                self._clients.discard(cid)

    def client_alive(self, client_id: str) -> tuple[bool, bool]:
        """(present now, ever seen) of a client's liveliness token."""
        with self._arm_lock:
            return client_id in self._clients, client_id in self._clients_seen

    def arm_snapshot(self) -> ArmView:
        with self._arm_lock:
            a = self.arm
            # _on_state assigns fresh arrays and nobody mutates them: a shallow copy is a consistent snapshot
            return dataclasses.replace(a)

    # -- requests ----------------------------------------------------------------------------
    def execute(self, plan: StoredPlan, connect: bool = True, client_id: str | None = None,
                on_client_loss: str = "stop") -> dict[str, Any]:
        try:
            job = self._prepare(plan, connect)
        except StartRefused as e:
            return e.to_dict()
        job.client_id, job.on_client_loss, job.meta = client_id, on_client_loss, dict(plan.meta)
        with self._lock:
            if self._run is not None:
                r = self._run
                return StartRefused("executing", f"execution {r.job.execution_id} is {r.phase}; send stop or wait "
                                    "for its done/stopped/aborted status", execution_id=r.job.execution_id).to_dict()
            self._run = _Run(job)
            self._stop_req = None
        self._jobs.put(job)
        n = len(job.q)
        return {"ok": True, "execution_id": job.execution_id, "plan_id": plan.plan_id, "n_setpoints": n,
                "duration_s": round(n * self.cfg.dt, 6), "connection_s": round(job.connection_n * self.cfg.dt, 6)}

    def _prepare(self, plan: StoredPlan, connect: bool) -> _Job:
        cfg = self.cfg
        if abs(plan.dt - cfg.dt) > 1e-9:
            raise StartRefused("invalid_plan", f"plan dt is {plan.dt} s; the arm runs at {cfg.dt} s")
        bad = check_limits(self.limits, plan.q, plan.qd, cfg.dt)
        if bad:
            raise StartRefused("invalid_plan", f"plan {plan.plan_id} fails the stream checks: {bad}; re-plan it")
        arm = self.arm_snapshot()
        if not arm.alive:
            raise StartRefused("arm_absent", f"no arm liveliness token on {self.keys.alive_arm}; start the arm "
                               "controller (`adl-motion sim-arm` or the xArm driver) and retry")
        age = arm.age()
        if age > cfg.heartbeat_timeout_s or arm.q is None:
            raise StartRefused("arm_state_stale", f"the arm's last state on {self.keys.state} is "
                               f"{age * 1e3:.0f} ms old (limit {cfg.heartbeat_timeout_s * 1e3:.0f} ms); "
                               "check the arm's link and retry")
        if arm.mode == "fault":
            raise StartRefused("arm_fault", "the arm reports a fault; clear it on the arm and retry")
        start = plan.q[0]
        dev = np.abs(arm.q - start)
        at_rest = float(np.max(np.abs(arm.qd))) <= cfg.start_velocity_tolerance
        detail = {"arm_q": arm.q.round(6).tolist(), "plan_start": start.round(6).tolist(),
                  "max_deviation_rad": round(float(dev.max()), 6), "tolerance_rad": cfg.start_tolerance_rad}
        if not at_rest:
            raise StartRefused("arm_moving", "the arm is moving; wait until it is at rest and retry", **detail)
        q, qd, qdd, n_conn = plan.q, plan.qd, plan.qdd, 0
        if float(dev.max()) > cfg.start_tolerance_rad:
            if not connect or float(dev.max()) > cfg.connect_max_rad:
                raise StartRefused(
                    "start_mismatch",
                    f"the arm is {float(dev.max()):.4f} rad from the plan's start (tolerance "
                    f"{cfg.start_tolerance_rad} rad{', connection up to ' + str(cfg.connect_max_rad) + ' rad' if connect else ''}); "
                    "re-plan with \"start\" set to the arm's joints (detail.arm_q)", **detail)
            cq, cqd, cqdd = ruckig_connect(self.limits, arm.q, start, cfg.connect_scale, cfg.dt)
            bad = check_limits(self.limits, np.vstack([arm.q, cq]), cqd, cfg.dt)
            if bad:
                raise StartRefused("start_mismatch", f"no safe connection to the plan's start ({bad}); re-plan from "
                                   "the arm's joints", **detail)
            n_conn = len(cq)
            q, qd, qdd = np.vstack([cq, plan.q[1:]]), np.vstack([cqd, plan.qd[1:]]), np.vstack([cqdd, plan.qdd[1:]])
        stops = PathStopPlanner(q, qd, qdd, cfg.dt, self.limits, payload_kg=float(plan.meta.get("payload_kg") or 0.0))
        return _Job(uuid.uuid4().hex[:12], plan.plan_id, q, qd, qdd, n_conn, stops)

    def stop(self, reason: str | None = None, timeout: float = 0.1) -> dict[str, Any]:
        """Returns once the stream thread has switched to the jerk-limited stop (<= one cycle)."""
        t0 = time.monotonic()
        with self._lock:
            run = self._run
            if run is None:
                return {"ok": True, "state": "idle", "execution_id": None, "message": "no motion to stop"}
            if run.phase in ("stopping", "settling"):
                return {"ok": True, "state": run.phase, "execution_id": run.job.execution_id,
                        "reason": run.stop_reason}
            self._stop_req = reason or "stop requested"
            self._stop_info = None
            self._stop_ack.wait_for(lambda: self._stop_info is not None or self._run is None, timeout)
            info = self._stop_info
        if info is None:  # finished meanwhile (or the thread is late): report what happened
            return {"ok": True, "state": "idle" if self._run is None else "stopping",
                    "execution_id": run.job.execution_id}
        return {"ok": True, "state": "stopping", **info, "honoured_after_ms": round((time.monotonic() - t0) * 1e3, 3)}

    def status(self) -> dict[str, Any]:
        arm = self.arm_snapshot()
        with self._lock:
            run = self._run
            ex = None
            if run is not None:
                ex = {"execution_id": run.job.execution_id, "plan_id": run.job.plan_id, "phase": run.phase,
                      "k": run.k, "n_setpoints": len(run.job.q), "stop_reason": run.stop_reason}
        age = arm.age()
        return {"state": "idle" if run is None else run.phase, "execution": ex,
                "arm": {"alive": arm.alive, "state_age_ms": None if age == float("inf") else round(age * 1e3, 2),
                        "q": None if arm.q is None else arm.q.round(6).tolist(), "seq": arm.seq, "mode": arm.mode},
                "last_timing": self.last_timing}

    def close(self) -> None:
        self.stop("service shutting down")
        deadline = time.monotonic() + 3.0
        while self._run is not None and time.monotonic() < deadline:
            time.sleep(0.01)
        self._closed.set()
        self._thread.join(1.0)
        for ent in (self._sub_state, self._sub_alive, self._sub_clients, self._pub_sp, self._pub_status):
            try:
                ent.undeclare()
            except Exception:  # noqa: BLE001 - the session may already be closed
                pass

    # -- stream thread -----------------------------------------------------------------------
    def _loop(self) -> None:
        realtime_thread()
        while not self._closed.is_set():
            try:
                job = self._jobs.get(timeout=0.2)
            except queue.Empty:
                continue
            try:
                self._stream(job)
            except Exception:  # noqa: BLE001 - never leave the arm without a stop
                log.exception("executor stream failed")
                self._emergency_stop(job)
            finally:
                with self._lock:
                    self._run = None
                    self._stop_ack.notify_all()

    def _emit(self, run: _Run, event: str, **extra: Any) -> None:
        doc = {"execution_id": run.job.execution_id, "plan_id": run.job.plan_id, "event": event,
               "t": round(run.k * self.cfg.dt, 6), **extra}
        self._pub_status.put(json.dumps(doc, allow_nan=False))
        if self.on_event:
            self.on_event(doc)

    def _publish(self, run: _Run, q, qd, qdd) -> int:
        seq = next(self._seq)
        self._pub_sp.put(json.dumps({"execution_id": run.job.execution_id, "seq": seq, "t": round(run.k * self.cfg.dt, 6),
                                     "q": q.tolist(), "qd": qd.tolist(), "qdd": qdd.tolist()}))
        self._sent.append((seq, q))
        self._last_sent = (q, qd, qdd)
        return seq

    def _tracking_error(self, arm: ArmView) -> float | None:
        if arm.q is None:
            return None
        for seq, q in reversed(self._sent):
            if seq == arm.seq:
                return float(np.max(np.abs(arm.q - q)))
        return None

    def _sleep_until(self, deadline: float) -> None:
        while True:
            rem = deadline - time.monotonic()
            if rem <= 0:
                return
            if rem > self.cfg.spin_s:
                time.sleep(rem - self.cfg.spin_s)

    def _heartbeat_fault(self, now: float, job: _Job | None = None) -> tuple[str, str, dict] | None:
        if job is not None and job.client_id and job.on_client_loss == "stop":
            present, seen = self.client_alive(job.client_id)
            if not present and (seen or now - job.started > self.cfg.client_grace_s):
                return "client_lost", (f"the client {job.client_id}'s liveliness token "
                                       f"({self.keys.alive_client(job.client_id)}) "
                                       f"{'disappeared' if seen else 'never appeared'}: the user may have lost "
                                       "their STOP button, so the arm stops"), {"client_id": job.client_id}
        arm = self.arm_snapshot()
        age = arm.age(now)
        if not arm.alive:
            return "arm_absent", "the arm's liveliness token disappeared", {"last_state_age_ms": round(age * 1e3, 2)}
        if age > self.cfg.heartbeat_timeout_s:
            return "arm_heartbeat_lost", (f"no arm state for {age * 1e3:.1f} ms (limit "
                                          f"{self.cfg.heartbeat_timeout_s * 1e3:.0f} ms)"), {"last_state_age_ms": round(age * 1e3, 2)}
        if arm.mode == "fault":
            return "arm_fault", "the arm reported a fault (see adl/<arm>/arm/events)", {}
        return None

    def _stream(self, job: _Job) -> None:
        cfg = self.cfg
        run = self._run
        assert run is not None and run.job is job
        n = len(job.q)
        cur = (job.q[0], job.qd[0], job.qdd[0])
        stopper: StopStepper | None = None
        terminal: tuple[str, dict] | None = None
        t0 = time.monotonic() + cfg.dt
        i = 0  # index into the schedule since the last anchor
        run.phase = "following"
        job.started = time.monotonic()
        self._emit(run, "started", n_setpoints=n, duration_s=round(n * cfg.dt, 6),
                   connection_s=round(job.connection_n * cfg.dt, 6), client_id=job.client_id,
                   on_client_loss=job.on_client_loss, **{k: job.meta[k] for k in ("scene", "payload_kg", "goal")
                                                         if k in job.meta})
        while True:
            deadline = t0 + i * cfg.dt
            self._sleep_until(deadline)
            now = time.monotonic()
            late = now - deadline
            if late > cfg.max_catchup_cycles * cfg.dt:  # a long stall: re-anchor, no long burst
                run.overruns += 1
                t0, i = now, 0
            run.lateness.append(late)
            i += 1
            if stopper is None:
                with self._lock:
                    req = self._stop_req
                fault = self._heartbeat_fault(now, job)
                if fault is not None:
                    code, msg, det = fault
                    stopper = job.stops.stepper(max(run.k - 1, 0))  # from the last setpoint sent (cur)
                    run.phase, run.stop_reason = "stopping", code
                    log.warning("execution %s aborted: %s", job.execution_id, msg)
                    self._emit(run, "aborted", reason=code, message=msg, overruns=run.overruns,
                               max_lateness_ms=round(max(run.lateness) * 1e3, 3), **det)
                    terminal = ("aborted", {"reason": code})
                elif req is not None:
                    stopper = job.stops.stepper(max(run.k - 1, 0))
                    run.phase, run.stop_reason = "stopping", req
                    terminal = ("stopped", {"reason": req})
            if stopper is None:
                if run.k >= n:
                    break
                q, qd, qdd = job.q[run.k], job.qd[run.k], job.qdd[run.k]
                finished = False
            else:
                q, qd, qdd, finished = stopper.step()
            self._publish(run, q, qd, qdd)
            cur = (q, qd, qdd)
            run.k += 1
            if stopper is not None and self._stop_info is None and terminal and terminal[0] == "stopped":
                with self._lock:
                    self._stop_info = {"execution_id": job.execution_id, "reason": run.stop_reason,
                                       # None while the stop's search still runs on the stream (a few cycles at most)
                                       "stop_duration_s": None if stopper.duration_s is None else round(stopper.duration_s, 4),
                                       "stop_method": None if stopper.method is None else stopper.method.value, "stop_delay_s": round(stopper.delay_s, 4)}
                    self._stop_ack.notify_all()
            if run.k % cfg.progress_every == 0 and stopper is None:
                err = self._tracking_error(self.arm_snapshot())
                if err is not None:
                    run.max_err = max(run.max_err, err)
                self._emit(run, "progress", fraction=round(run.k / n, 4),
                           tracking_error_rad=None if err is None else round(err, 6))
            if stopper is not None and finished:
                break
        timing = self._timing(run)
        self.last_timing = timing
        if terminal is None:
            run.phase = "settling"
            final = self._settle(run)
            self._emit(run, "done", final_error_rad=final, max_tracking_error_rad=round(run.max_err, 6), timing=timing)
        elif terminal[0] == "stopped":
            self._emit(run, "stopped", **terminal[1], q=np.round(cur[0], 6).tolist(), timing=timing)
        else:
            log.info("execution %s: stop after abort streamed (%d setpoints)", job.execution_id, run.k)

    def _settle(self, run: _Run) -> float | None:
        """Wait briefly for the arm to acknowledge the last setpoint; the final joint error."""
        last_seq, last_q = self._sent[-1]
        for _ in range(self.cfg.settle_cycles):
            arm = self.arm_snapshot()
            if arm.seq >= last_seq and arm.q is not None:
                return round(float(np.max(np.abs(arm.q - last_q))), 6)
            time.sleep(self.cfg.dt)
        return None

    def _timing(self, run: _Run) -> dict[str, Any]:
        lat = np.asarray(run.lateness[1:] or [0.0]) * 1e3
        return {"cycles": len(run.lateness), "lateness_p50_ms": round(float(np.percentile(lat, 50)), 4),
                "lateness_p99_ms": round(float(np.percentile(lat, 99)), 4),
                "lateness_max_ms": round(float(lat.max()), 4), "overruns": run.overruns}

    def _emergency_stop(self, job: _Job) -> None:
        """Last resort after an internal error: stream a stop from the last published setpoint."""
        if not self._sent:
            return
        try:
            run = self._run or _Run(job)
            if run.phase == "following" and 0 < run.k <= len(job.q):  # run.k counts plan setpoints only
                stopper = job.stops.stepper(run.k - 1)
            else:  # failed while stopping: ruckig from the last state sent (off the path, the last resort)
                stopper = _RuckigStepper(stop_from(ArmState.of(*self._last_sent), self.limits, dt=self.cfg.dt))
            deadline = time.monotonic()
            for _ in range(5000):
                deadline += self.cfg.dt
                self._sleep_until(deadline)
                q, qd, qdd, done = stopper.step()
                self._publish(run, q, qd, qdd)
                if done:
                    break
            self._emit(run, "aborted", reason="internal_error", message="the executor failed; the arm was stopped")
        except Exception:  # noqa: BLE001
            log.exception("emergency stop failed")
