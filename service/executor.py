"""The executor: streams a stored plan's verified setpoints to one arm at 250 Hz.

Arms: every arm controller has an id (token ``alive/arm/<id>``, states on ``state/<id>``). Each state
is validated like a request (``parse_state``: six finite joints and velocities, a known mode, an
increasing seq, its key's arm id); one that fails is dropped and counted, never a heartbeat nor a
start. An execution binds to one arm (named, or the only one present; several and none named:
``arm_ambiguous``); its setpoints carry that id and only that arm's states are its heartbeat.

Safety rules, in the order the stream thread applies them every cycle:

1. Setpoints go out only while the bound arm's liveliness token is present and its 250 Hz state
   stream (the heartbeat) is fresh. No valid state for ``heartbeat_timeout_s`` (40 ms) -> status
   ``aborted`` at once and a jerk-limited stop is streamed to the end (the vendor's servo mode has
   no watchdog of its own, so this is the only one between a dead link and a moving arm).
2. ``stop`` is taken at the next cycle boundary (<= one 4 ms cycle): the path-keeping stop of
   ``planner/stopping.py`` from the last published setpoint (the rest of the stream re-timed to rest
   within the joint velocity, acceleration, jerk and torque limits, on the verified path), searched
   one candidate per cycle (the stream's own setpoints meanwhile) and streamed to rest. Never an
   instantaneous halt, never a clamp. Every stop streamed stays on verified motion: re-timed along the
   verified stream (no faster than it at any path point), or the stream itself to its next point at
   rest. The planner's off-path ruckig fallback is refused (``ExecutorConfig.stop_options``: its
   clearance and near-user speed cannot be verified within a cycle); where it would be taken the stream
   itself goes to rest, and the stop reply and ``stopped`` event say so (``stop_replaced``). The one
   exception is the last resort after an internal error of the executor (``_emergency_stop``).
3. The schedule is drift-free: setpoint k is due at ``t0 + k * dt`` (absolute deadlines), so a late
   cycle is caught up by the following ones and the mean rate stays exactly 1/dt. A stall longer
   than ``max_catchup_cycles`` (100 ms) re-anchors the schedule (counted as an overrun) instead of
   bursting a long backlog; by then the arm's own 3-cycle watchdog has stopped it anyway.

Before streaming (``check_arm``): one execution at a time first, then the arm's state valid, fresh
and at rest. What joins the arm to the plan's start is a connection from the arm's measured state,
made with ``planner.setpoints.connect`` and verified with ``planner.verification.verify``
(``verified_connection``, run by the server process, outside the 250 Hz loop) for any offset up to
``connect_max_rad`` (0.1 rad); the first setpoint must then be within ``junction_tolerance_rad``
(1 mrad: measurement at rest) of the arm's joints. No unverified jump is streamed.
"""

from __future__ import annotations

import dataclasses
import itertools
import json
import logging
import queue
import re
import threading
import time
import uuid
from collections import deque
from dataclasses import dataclass, field
from typing import Any, Callable

import numpy as np
import zenoh

from core.arm import DT
from core.errors import AdlMotionError
from planner.collision import AttachedObject
from planner.robot_model import JointLimits, RobotModel
from planner.setpoints import ArmState, connect, stop_from
from planner.stages import ConnectionStage, ConnectionWork, scaled_limits
from planner.stopping import STREAM, PathStopPlanner, StopOptions, StopStepper
from planner.wire import jsonable

from .config import ARM_ID_RE, Keys, realtime_thread
from .plan_store import StoredPlan

log = logging.getLogger("adl_motion.executor")


@dataclass(frozen=True)
class ExecutorConfig:
    dt: float = DT
    heartbeat_timeout_s: float = 0.040  # also the freshness an arm state needs for a start check or a plan start
    start_velocity_tolerance: float = 0.05  # rad/s: "at rest" for the start check
    # The measured arm joints may differ from the verified connection's first setpoint by this much
    # when streaming begins (the arm at rest between the check and the start: measurement noise).
    junction_tolerance_rad: float = 1e-3
    connect_max_rad: float = 0.10
    connect_scale: tuple[float, float, float] = (0.25, 0.5, 0.5)  # of velocity, acceleration, jerk limits
    connect_slowdowns: int = 3  # a connection over the near-user speed limit is re-made at half speed, this often
    invalid_hold_s: float = 1.0  # an arm that sent an invalid state is not started for this long
    progress_every: int = 25  # cycles (10 Hz)
    spin_s: float = 0.0002  # busy-wait the last 0.2 ms before a deadline (sleep overshoot)
    settle_cycles: int = 25  # wait for the arm to acknowledge the last setpoint before ``done``
    max_catchup_cycles: int = 25
    # An execution started with a client_id whose token never shows up within this long counts as
    # client lost (the token normally arrives before the execute query, on the same link).
    client_grace_s: float = 1.0
    # The stops streamed: path-keeping, never the off-path ruckig fallback (its clearance and near-user speed
    # cannot be verified within a 4 ms cycle, and this process holds no scene): where the fallback would be
    # taken, the verified stream itself to its next point at rest (reported as ``replaced``).
    stop_options: StopOptions = StopOptions(off_path=False)


ARM_MODES = ("idle", "tracking", "stopping", "fault")
MAX_ARMS = 64  # arm views kept (ids of arms gone are forgotten first)


class StateInvalid(ValueError):
    def __init__(self, field: str, problem: str):
        super().__init__(f"{field}: {problem}")
        self.field, self.problem = field, problem


def _joints(doc: dict, name: str) -> np.ndarray:
    v = doc.get(name)
    if not isinstance(v, list) or len(v) != 6:
        raise StateInvalid(name, f"must be a list of 6 numbers (got {type(v).__name__}"
                                 f"{' of ' + str(len(v)) if isinstance(v, list) else ''})")
    if not all(isinstance(x, (int, float)) and not isinstance(x, bool) for x in v):
        raise StateInvalid(name, "must hold numbers only")
    a = np.asarray(v, dtype=float)
    if not np.all(np.isfinite(a)):
        raise StateInvalid(name, "holds NaN or infinity")
    return a


def parse_state(doc: Any, key_arm_id: str) -> dict[str, Any]:
    """An arm state document (docs/PROTOCOL.md), validated like a request; raises ``StateInvalid`` naming the field."""
    if not isinstance(doc, dict):
        raise StateInvalid("(document)", "must be a JSON object")
    arm_id = doc.get("arm_id")
    if arm_id != key_arm_id:
        raise StateInvalid("arm_id", f"must equal the key's arm id {key_arm_id!r}")
    q, qd = _joints(doc, "q"), _joints(doc, "qd")
    mode = doc.get("mode")
    if mode not in ARM_MODES:
        raise StateInvalid("mode", f"must be one of {list(ARM_MODES)}")
    seq = doc.get("seq")
    if not isinstance(seq, int) or isinstance(seq, bool):
        raise StateInvalid("seq", "must be an integer (the state's own sequence number)")
    sp_seq = doc.get("setpoint_seq", -1)
    if not isinstance(sp_seq, int) or isinstance(sp_seq, bool):
        raise StateInvalid("setpoint_seq", "must be an integer (the last setpoint applied)")
    return {"q": q, "qd": qd, "mode": mode, "seq": seq, "setpoint_seq": sp_seq}


@dataclass
class ArmView:
    """What the service knows about one arm controller: its liveliness token and latest valid state."""

    arm_id: str = ""
    alive: bool = False
    recv: float = -1.0  # time.monotonic() of the last valid state sample
    q: np.ndarray | None = None
    qd: np.ndarray | None = None
    seq: int = -1  # the state's own sequence number (increasing)
    setpoint_seq: int = -1  # the last setpoint the arm applied
    mode: str | None = None
    invalid_recv: float = -1.0  # time.monotonic() of the last invalid state
    invalid: dict | None = None  # {"field", "problem"} of the last invalid state

    def age(self, now: float | None = None) -> float:
        return float("inf") if self.recv < 0 else (now or time.monotonic()) - self.recv

    def to_dict(self) -> dict[str, Any]:
        age = self.age()
        return {"arm_id": self.arm_id, "alive": self.alive,
                "state_age_ms": None if age == float("inf") else round(age * 1e3, 2),
                "q": None if self.q is None else self.q.round(6).tolist(), "seq": self.seq,
                "setpoint_seq": self.setpoint_seq, "mode": self.mode, "last_invalid": self.invalid}


@dataclass
class _Job:
    execution_id: str
    plan_id: str
    arm_id: str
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


class StartRefused(AdlMotionError):
    """An execution that cannot start (the arm's state, the plan, another execution)."""

    def __init__(self, code: str, message: str, **detail: Any):
        super().__init__(message, code, **detail)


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
    """Samples (after ``q_from``) of ``planner.setpoints.connect`` from rest at ``q_from`` to rest at ``q_to``."""
    s = connect(ArmState.at_rest(q_from), q_to, scaled_limits(limits, scale), dt=dt)
    return s.q[1:], s.qd[1:], s.qdd[1:]


def verified_connection(arm_q, arm_qd, start, pipeline, payload_kg: float, cfg: ExecutorConfig,
                        attached: str | None = None):
    """The jerk-limited connection from the arm's measured state to the plan's ``start`` (at rest), verified by
    ``planner.verification.verify`` against the full limits, the payload's torques, the scene's clearances and the
    near-user speed limits (``pipeline``: the plan's ``PlanningPipeline``; None for a plan without a scene), of the
    TCP and, with ``attached`` (the object the plan's first segment carries), of that object: its clearance
    with its margin and the speed of its bounding box's corners.

    Made with ``cfg.connect_scale`` of the limits; over the near-user speed limit, again twice as slow in time
    (velocity, acceleration and jerk limits / 2, 4, 8; up to ``cfg.connect_slowdowns`` times): the pipeline's
    ``ConnectionStage`` (planner/stages.py). Returns ``(stream, report)``; raises ``StartRefused``
    (``connection_unverified``, the verifier's reason and facts) when no connection passes.
    """
    stage = pipeline.connection if pipeline is not None else ConnectionStage(None)
    done = stage.run(ConnectionWork(ArmState.of(arm_q, arm_qd), np.asarray(start, dtype=float), payload_kg,
                                    AttachedObject.named(attached) if attached else None, tuple(cfg.connect_scale),
                                    cfg.connect_slowdowns, cfg.dt))
    stream, report = done.stream, done.report
    if not report.ok:
        raise StartRefused("connection_unverified",
                           f"the connection from the arm's joints to the plan's start fails verification "
                           f"({report.reason}: {report.detail}); move the arm closer to the start or re-plan "
                           "from the arm's joints", check=report.reason, failures=list(report.failures),
                           facts=jsonable(report.facts), n_setpoints=report.n_setpoints)
    return stream, report


def stop_facts(stopper) -> dict[str, Any]:
    """What a stop reply and the ``stopped`` event say of the stop streamed (docs/PROTOCOL.md)."""
    return {  # None while the stop's search still runs on the stream (a few cycles at most)
        "stop_duration_s": None if stopper.duration_s is None else round(stopper.duration_s, 4),
        "stop_method": None if stopper.method is None else stopper.method.value,
        "stop_delay_s": round(stopper.delay_s, 4),
        # the off-path fallback refused: why (the verified stream to rest was streamed instead)
        "stop_replaced": stopper.replaced}


class _StreamStepper:
    """Streams a stop that is not on the plan's stream (ruckig's, from the last setpoint sent: its first row)
    after its first row, with ``StopStepper``'s ``step()``; the stops on the stream are ``StopStepper``'s."""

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
        self.arms: dict[str, ArmView] = {}  # arm id -> view
        self.states_invalid = 0  # arm states dropped by validation
        self.last_invalid: dict | None = None  # {"arm_id", "field", "problem"} of the last one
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
        self._plan_k: int | None = None  # index of the last plan setpoint sent (stream thread only)
        self._stopper: StopStepper | None = None  # the stop being streamed (stream thread only)
        rt = dict(priority=zenoh.Priority.REAL_TIME, express=True, congestion_control=zenoh.CongestionControl.DROP)
        self._pub_sp = session.declare_publisher(keys.setpoints, **rt)
        self._pub_status = session.declare_publisher(keys.status, express=True)
        self._sub_state = session.declare_subscriber(keys.state, self._on_state)
        self._sub_alive = session.liveliness().declare_subscriber(keys.alive_arm("*"), self._on_alive, history=True)
        self._clients: set[str] = set()  # client ids whose liveliness token is present
        self._clients_seen: set[str] = set()
        self._sub_clients = session.liveliness().declare_subscriber(keys.alive_client("*"), self._on_client,
                                                                    history=True)
        self._thread = threading.Thread(target=self._loop, name="executor", daemon=True)
        self._thread.start()

    # -- arm views (zenoh threads) -----------------------------------------------------------
    def _view(self, arm_id: str) -> ArmView:
        """The view of ``arm_id`` (caller holds ``_arm_lock``); the registry is bounded, absent arms go first."""
        v = self.arms.get(arm_id)
        if v is None:
            if len(self.arms) >= MAX_ARMS:
                gone = sorted(self.arms.values(), key=lambda a: (a.alive, max(a.recv, a.invalid_recv)))[0]
                del self.arms[gone.arm_id]
            v = self.arms[arm_id] = ArmView(arm_id)
        return v

    def _on_state(self, sample: zenoh.Sample) -> None:
        # An arm state is input: validated like a request, dropped and counted when it fails (never a
        # heartbeat, never a start state). Nothing of its content is echoed but the field's name.
        now = time.monotonic()
        key_id = str(sample.key_expr).rsplit("/", 1)[-1][:64]
        try:
            if not re.fullmatch(ARM_ID_RE, key_id) or str(sample.key_expr) != self.keys.arm_state(key_id):
                raise StateInvalid("key", f"publish on {self.keys.arm_state('<arm_id>')}")
            try:
                doc = json.loads(sample.payload.to_bytes())
            except (ValueError, UnicodeDecodeError, RecursionError):
                raise StateInvalid("(document)", "is not UTF-8 JSON") from None
            st = parse_state(doc, key_id)
        except StateInvalid as e:
            with self._arm_lock:
                self.states_invalid += 1
                self.last_invalid = {"arm_id": key_id, "field": e.field, "problem": e.problem}
                if e.field != "key":
                    a = self._view(key_id)
                    a.invalid_recv, a.invalid = now, {"field": e.field, "problem": e.problem}
            return
        with self._arm_lock:
            a = self._view(key_id)
            if st["seq"] <= a.seq:  # a replay or a second controller under the same id
                self.states_invalid += 1
                problem = f"must increase (last {a.seq})"
                self.last_invalid = {"arm_id": key_id, "field": "seq", "problem": problem}
                a.invalid_recv, a.invalid = now, {"field": "seq", "problem": problem}
                return
            a.recv, a.q, a.qd, a.seq, a.setpoint_seq, a.mode = (now, st["q"], st["qd"], st["seq"],
                                                                st["setpoint_seq"], st["mode"])

    def _on_alive(self, sample: zenoh.Sample) -> None:
        arm_id = str(sample.key_expr).rsplit("/", 1)[-1]
        with self._arm_lock:
            a = self._view(arm_id)
            alive = sample.kind == zenoh.SampleKind.PUT
            if alive and not a.alive:  # a (re)started controller: its states count from the start again
                self.arms[arm_id] = a = ArmView(arm_id)
            a.alive = alive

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

    def arm_snapshot(self, arm_id: str) -> ArmView:
        with self._arm_lock:
            a = self.arms.get(arm_id)
            # _on_state assigns fresh arrays and nobody mutates them: a shallow copy is a consistent snapshot
            return dataclasses.replace(a) if a is not None else ArmView(arm_id)

    def arms_present(self) -> list[str]:
        with self._arm_lock:
            return sorted(a.arm_id for a in self.arms.values() if a.alive)

    def check_arm(self, arm_id: str | None = None, for_execute: bool = True) -> ArmView:
        """The arm an execution (or a plan's start) binds to, at rest with a fresh valid state; else
        ``StartRefused``. With ``for_execute`` the one-execution-at-a-time check comes first."""
        if for_execute:
            with self._lock:
                r = self._run
            if r is not None:
                raise StartRefused("executing", f"execution {r.job.execution_id} is {r.phase}; send stop or wait "
                                   "for its done/stopped/aborted status", execution_id=r.job.execution_id)
        cfg = self.cfg
        present = self.arms_present()
        if arm_id is None:
            if not present:
                raise StartRefused("arm_absent", f"no arm liveliness token on {self.keys.alive_arm('<arm_id>')}; "
                                   "start the arm controller (`adl-motion sim-arm` or the xArm driver) and retry",
                                   arm_ids=[])
            if len(present) > 1:
                raise StartRefused("arm_ambiguous", f"{len(present)} arm controllers are present ({', '.join(present)}); "
                                   "name one with \"arm_id\" in the request", arm_ids=present)
            arm_id = present[0]
        elif arm_id not in present:
            raise StartRefused("arm_absent", f"arm {arm_id!r} holds no liveliness token "
                               f"({self.keys.alive_arm(arm_id)}); present: {present or 'none'}", arm_ids=present)
        arm = self.arm_snapshot(arm_id)
        now = time.monotonic()
        if arm.invalid is not None and (arm.invalid_recv > arm.recv or now - arm.invalid_recv < cfg.invalid_hold_s):
            raise StartRefused("arm_state_invalid", f"arm {arm_id!r} sent an invalid state ({arm.invalid['field']}: "
                               f"{arm.invalid['problem']}); fix the arm controller's state documents "
                               "(docs/PROTOCOL.md) and retry", arm_id=arm_id, **arm.invalid)
        age = arm.age(now)
        if age > cfg.heartbeat_timeout_s or arm.q is None:
            raise StartRefused("arm_state_stale", f"arm {arm_id!r}'s last state on {self.keys.arm_state(arm_id)} is "
                               f"{'never received' if arm.q is None else f'{age * 1e3:.0f} ms old'} (limit "
                               f"{cfg.heartbeat_timeout_s * 1e3:.0f} ms); check the arm's link and retry",
                               arm_id=arm_id, state_age_ms=None if arm.q is None else round(age * 1e3, 2),
                               limit_ms=round(cfg.heartbeat_timeout_s * 1e3, 3))
        if arm.mode == "fault":
            raise StartRefused("arm_fault", f"arm {arm_id!r} reports a fault (its state's `fault` says why); clear it once "
                               f"the arm is at rest (`adl-motion arm clear-fault --arm-id {arm_id}`, query "
                               f"{self.keys.clear_fault(arm_id)}) and retry", arm_id=arm_id)
        if float(np.max(np.abs(arm.qd))) > cfg.start_velocity_tolerance:
            raise StartRefused("arm_moving", "the arm is moving; wait until it is at rest and retry", arm_id=arm_id,
                               arm_qd=arm.qd.round(6).tolist(), tolerance_rad_s=cfg.start_velocity_tolerance)
        return arm

    def arm_start(self, arm_id: str | None = None, for_execute: bool = True) -> dict[str, Any]:
        """``check_arm`` as a document: ``{"ok": true, "arm_id", "q", "qd"}`` or the refusal."""
        try:
            arm = self.check_arm(arm_id, for_execute)
        except StartRefused as e:
            return e.to_dict()
        return {"ok": True, "arm_id": arm.arm_id, "q": arm.q.tolist(), "qd": arm.qd.tolist()}

    # -- requests ----------------------------------------------------------------------------
    def execute(self, plan: StoredPlan, connection=None, arm_id: str | None = None, client_id: str | None = None,
                on_client_loss: str = "stop") -> dict[str, Any]:
        """Start ``plan`` on the arm, prefixed by ``connection`` ((q, qd, qdd) arrays ending at the plan's start,
        verified by the caller from this arm's state; None: the arm must be at the start)."""
        try:
            job = self._prepare(plan, connection, arm_id)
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
        return {"ok": True, "execution_id": job.execution_id, "plan_id": plan.plan_id, "arm_id": job.arm_id,
                "n_setpoints": n, "duration_s": round(n * self.cfg.dt, 6),
                "connection_s": round(job.connection_n * self.cfg.dt, 6)}

    def _prepare(self, plan: StoredPlan, connection, arm_id: str | None) -> _Job:
        cfg = self.cfg
        if abs(plan.dt - cfg.dt) > 1e-9:
            raise StartRefused("invalid_plan", f"plan dt is {plan.dt} s; the arm runs at {cfg.dt} s")
        bad = check_limits(self.limits, plan.q, plan.qd, cfg.dt)
        if bad:
            raise StartRefused("invalid_plan", f"plan {plan.plan_id} fails the stream checks: {bad}; re-plan it")
        arm = self.check_arm(arm_id)
        q, qd, qdd = plan.q, plan.qd, plan.qdd
        if connection is not None:
            cq, cqd, cqdd = (np.asarray(a, float) for a in connection)
            if np.max(np.abs(cq[-1] - plan.q[0])) > 1e-9:
                raise StartRefused("invalid_plan", "the connection does not end at the plan's start")
            q, qd, qdd = np.vstack([cq, plan.q[1:]]), np.vstack([cqd, plan.qd[1:]]), np.vstack([cqdd, plan.qdd[1:]])
        # The first setpoint is where the arm is: the connection was verified from the arm's state, so
        # what remains is the arm's measurement at rest since then (junction_tolerance_rad).
        dev = float(np.max(np.abs(arm.q - q[0])))
        if dev > cfg.junction_tolerance_rad:
            code = "arm_moving" if connection is not None else "start_mismatch"
            raise StartRefused(code, f"the arm is {dev:.4f} rad from the first setpoint (tolerance "
                               f"{cfg.junction_tolerance_rad} rad); " + (
                                   "it moved since the connection was verified; retry" if connection is not None else
                                   "execute with \"connect\": true or re-plan with \"start\" set to the arm's joints "
                                   "(detail.arm_q)"), arm_id=arm.arm_id, arm_q=arm.q.round(6).tolist(),
                               plan_start=plan.q[0].round(6).tolist(), max_deviation_rad=round(dev, 6),
                               tolerance_rad=cfg.junction_tolerance_rad)
        n_conn = 0 if connection is None else len(connection[0])
        # the path-keeping stops cover the verified connection too: a stop never leaves verified geometry
        stops = PathStopPlanner(q, qd, qdd, cfg.dt, self.limits, payload_kg=float(plan.meta.get("payload_kg") or 0.0),
                                options=cfg.stop_options)
        return _Job(uuid.uuid4().hex[:12], plan.plan_id, arm.arm_id, q, qd, qdd, n_conn, stops)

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
        with self._lock:
            run = self._run
            ex = None
            if run is not None:
                ex = {"execution_id": run.job.execution_id, "plan_id": run.job.plan_id, "arm_id": run.job.arm_id,
                      "phase": run.phase, "k": run.k, "n_setpoints": len(run.job.q), "stop_reason": run.stop_reason}
        with self._arm_lock:
            views = {i: dataclasses.replace(a) for i, a in self.arms.items()}
            invalid = {"count": self.states_invalid, "last": self.last_invalid}
        present = sorted(i for i, a in views.items() if a.alive)
        # "arm": the bound arm while executing, else the one present (the first of several, see "arms")
        main = run.job.arm_id if run is not None else (present[0] if present else None)
        arm = views.get(main, ArmView(main or "")).to_dict() if main else {**ArmView().to_dict(), "arm_id": None}
        return {"state": "idle" if run is None else run.phase, "execution": ex, "arm": arm,
                "arms": [views[i].to_dict() for i in present], "arm_states_invalid": invalid,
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
        self._pub_sp.put(json.dumps({"execution_id": run.job.execution_id, "arm_id": run.job.arm_id, "seq": seq, "t": round(run.k * self.cfg.dt, 6),
                                     "q": q.tolist(), "qd": qd.tolist(), "qdd": qdd.tolist()}))
        self._sent.append((seq, q))
        self._last_sent = (q, qd, qdd)
        return seq

    def _tracking_error(self, arm: ArmView) -> float | None:
        if arm.q is None:
            return None
        for seq, q in reversed(self._sent):
            if seq == arm.setpoint_seq:
                return float(np.max(np.abs(arm.q - q)))
        return None

    def _sleep_until(self, deadline: float) -> None:
        while True:
            rem = deadline - time.monotonic()
            if rem <= 0:
                return
            if rem > self.cfg.spin_s:
                time.sleep(rem - self.cfg.spin_s)

    def _heartbeat_fault(self, now: float, job: _Job) -> tuple[str, str, dict] | None:
        if job.client_id and job.on_client_loss == "stop":
            present, seen = self.client_alive(job.client_id)
            if not present and (seen or now - job.started > self.cfg.client_grace_s):
                return "client_lost", (f"the client {job.client_id}'s liveliness token "
                                       f"({self.keys.alive_client(job.client_id)}) "
                                       f"{'disappeared' if seen else 'never appeared'}: the user may have lost "
                                       "their STOP button, so the arm stops"), {"client_id": job.client_id}
        arm = self.arm_snapshot(job.arm_id)  # only the bound arm's valid states are its heartbeat
        age = arm.age(now)
        if not arm.alive:
            return "arm_absent", "the arm's liveliness token disappeared", {"last_state_age_ms": round(age * 1e3, 2)}
        if age > self.cfg.heartbeat_timeout_s and arm.invalid is not None and arm.invalid_recv > arm.recv:
            return "arm_state_invalid", (f"the arm's states are invalid ({arm.invalid['field']}: "
                                         f"{arm.invalid['problem']}); none valid for {age * 1e3:.1f} ms"), {
                "last_state_age_ms": round(age * 1e3, 2), **arm.invalid}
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
        self._plan_k, self._stopper = None, None
        stopper: StopStepper | None = None
        terminal: tuple[str, dict] | None = None
        t0 = time.monotonic() + cfg.dt
        i = 0  # index into the schedule since the last anchor
        run.phase = "following"
        job.started = time.monotonic()
        self._emit(run, "started", n_setpoints=n, duration_s=round(n * cfg.dt, 6),
                   connection_s=round(job.connection_n * cfg.dt, 6), arm_id=job.arm_id, client_id=job.client_id,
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
            # the plan setpoint just sent (None for a re-timed stop sample): where an emergency stop can join
            self._plan_k = run.k if stopper is None else (stopper.cur if stopper.method in (None, STREAM) else None)
            self._stopper = stopper
            cur = (q, qd, qdd)
            run.k += 1
            if stopper is not None and self._stop_info is None and terminal and terminal[0] == "stopped":
                with self._lock:
                    self._stop_info = {"execution_id": job.execution_id, "reason": run.stop_reason,
                                       **stop_facts(stopper)}
                    self._stop_ack.notify_all()
            if run.k % cfg.progress_every == 0 and stopper is None:
                err = self._tracking_error(self.arm_snapshot(job.arm_id))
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
            self._emit(run, "stopped", **terminal[1], q=np.round(cur[0], 6).tolist(), timing=timing,
                       **stop_facts(stopper))
        else:
            log.info("execution %s: stop after abort streamed (%d setpoints): %s", job.execution_id, run.k,
                     json.dumps(stop_facts(stopper)))

    def _settle(self, run: _Run) -> float | None:
        """Wait briefly for the arm to acknowledge the last setpoint; the final joint error."""
        last_seq, last_q = self._sent[-1]
        for _ in range(self.cfg.settle_cycles):
            arm = self.arm_snapshot(run.job.arm_id)
            if arm.setpoint_seq >= last_seq and arm.q is not None:
                return round(float(np.max(np.abs(arm.q - last_q))), 6)
            time.sleep(self.cfg.dt)
        return None

    def _timing(self, run: _Run) -> dict[str, Any]:
        lat = np.asarray(run.lateness[1:] or [0.0]) * 1e3
        return {"cycles": len(run.lateness), "lateness_p50_ms": round(float(np.percentile(lat, 50)), 4),
                "lateness_p99_ms": round(float(np.percentile(lat, 99)), 4),
                "lateness_max_ms": round(float(lat.max()), 4), "overruns": run.overruns}

    def _emergency_stop(self, job: _Job) -> None:
        """Last resort after an internal error: stream a stop from the last published setpoint. A verified stop
        where one joins it: the path-keeping stop while following, the stream itself to rest while stopping on
        the stream's own setpoints, the rest of a decided stop; only if that fails too (or nothing verified joins
        it), ruckig's stop from the last sample, off the path and not verified for clearance or near-user speed
        (docs/SAFETY.md)."""
        run = self._run or _Run(job)
        if not self._sent or run.k == 0:  # nothing of this job was sent: the arm did not move
            return
        k, stopper = self._plan_k, self._stopper
        try:
            if k is not None and run.phase == "following":
                first = "path_stop", job.stops.stepper(k)
            elif k is not None:
                first = STREAM.value, job.stops.stream_stepper(k)
            elif stopper is not None and stopper.method is not None:  # a decided stop: its rows are computed
                first = stopper.method.value, stopper
            else:
                first = None
        except Exception:  # noqa: BLE001
            log.exception("no verified emergency stop")
            first = None
        for attempt in ([first] if first else []) + [None]:
            try:
                if attempt is None:
                    s = stop_from(ArmState.of(*self._last_sent), self.limits, dt=self.cfg.dt)
                    attempt = "ruckig_unverified", _StreamStepper(s)
                method, st = attempt
                deadline = time.monotonic()
                for _ in range(15000):
                    deadline += self.cfg.dt
                    self._sleep_until(deadline)
                    q, qd, qdd, done = st.step()
                    self._publish(run, q, qd, qdd)
                    if done:
                        break
                self._emit(run, "aborted", reason="internal_error", message="the executor failed; the arm was stopped",
                           stop_method=method)
                return
            except Exception:  # noqa: BLE001
                log.exception("emergency stop failed")
