"""``adl-motion sim-arm``: a simulated xArm6 controller, an independent check of execution.

Three layers:

* ``ArmBackend`` (protocol) – what moves: ``read()`` the joints, ``apply()`` one 4 ms cycle's
  reference. ``MujocoBackend`` integrates the arm on MuJoCo (model from ``export_urdf()``) under a
  joint torque controller updated every 4 ms, as the seed's controller (Fig. 3): computed torque
  from *our* pinocchio model (inverse-dynamics feed-forward) plus PID feedback, torques clipped to
  the URDF effort limits; MuJoCo's own dynamics are the plant.
* ``ArmController`` – backend-agnostic safety logic: setpoint checks (finite, joint position and
  velocity limits, continuity: no jump larger than the velocity limit allows), a watchdog (no
  setpoint for 3 cycles while moving -> ruckig jerk-limited stop of the reference), tracking error.
* ``SimArmNode`` – zenoh glue: subscribes ``adl/<arm>/setpoints`` (applies only those carrying its
  ``arm_id``), publishes ``adl/<arm>/state/<arm_id>`` at 250 Hz on absolute deadlines and
  ``adl/<arm>/arm/events``, holds the ``alive/arm/<arm_id>`` token and answers
  ``adl/<arm>/clear_fault/<arm_id>``.

A fault (a rejected setpoint) stops the arm and is latched, as on the xArm controller: the arm stays
in ``fault`` at rest, its reason in every state (``fault``), until a clear-fault request
(``ArmController.clear_fault``; the vendor's ``clean_error()``, ``motion_enable(True)``,
``set_state(0)``), which is refused while the arm still moves or is not in fault.

Where a real arm plugs in: an ``XArmBackend`` implementing ``ArmBackend`` with the vendor's
xArm-Python-SDK in servo mode -- ``XArmAPI(ip)``, ``motion_enable(True)``, ``set_mode(1)``,
``set_state(0)``; ``apply()`` calls ``set_servo_angle_j(q, is_radian=True)`` (only the latest
command is executed; its speed arguments are reserved), ``read()`` uses ``get_servo_angle`` /
``get_joint_states``. Servo mode has no stream watchdog of its own and ``set_servo_angle_j`` has
been seen to block ~190 ms (xArm-Python-SDK issue 154), so keep ``ArmController``'s watchdog and the
service's heartbeat in front of it, and call the SDK from a thread that cannot stall the state loop.
"""

from __future__ import annotations

import json
import logging
import queue
import sys
import threading
import time
from dataclasses import dataclass, field
from typing import Any, Protocol

import numpy as np

from collision_models.document import export_document
from collision_models.loader import load_scene_spec
from core.arm import DT
from core.errors import AdlMotionError
from planner.robot_model import JOINT_NAMES, JointLimits, RobotModel
from service.config import DEFAULT_ARM_ID, restored_scheduling
from service.protocol import StatusRequest, parse
from service.queries import guarded, payload, reply

from .sim_plant import ActuationDelay, PlantMismatch

log = logging.getLogger("adl_motion.sim_arm")


class ArmBackend(Protocol):
    """One arm: a 4 ms cycle is ``apply(reference)`` then ``read()``."""

    joint_names: tuple[str, ...]

    def read(self) -> tuple[np.ndarray, np.ndarray]:
        """Measured joint positions (rad) and velocities (rad/s)."""

    def apply(self, q_ref: np.ndarray, qd_ref: np.ndarray, qdd_ref: np.ndarray) -> None:
        """Track this reference for one control cycle (blocks for the cycle on a simulator)."""

    def clear_fault(self) -> None:
        """Make the arm ready to move again after a fault (an xArm: ``clean_error()``, ``motion_enable(True)``,
        ``set_mode(1)``, ``set_state(0)``); called at rest only."""

    def close(self) -> None: ...


CLEAR_WAIT_S = 1.0  # a clear-fault request waits this long for the control loop (it takes one within 4 ms)

# At rest for a clear-fault request: the speed below which the service starts a motion (docs/PROTOCOL.md).
AT_REST_RAD_S = 0.05


class ClearRefused(AdlMotionError):
    """A clear-fault request the arm refuses (``arm_moving``, ``arm_not_in_fault``); its wire form is the reply."""


@dataclass(frozen=True)
class Rejection:
    """Why a setpoint was refused: ``check`` (``non_finite``, ``position_limit``, ``velocity_limit``, ``jump``),
    the joint (1-based, None for non-finite values) and the words."""

    check: str
    reason: str
    joint: int | None = None


@dataclass(frozen=True)
class Gains:
    """PID on joint acceleration (computed torque): natural frequency wn, damping ratio zeta, ki."""

    wn: float = 25.0
    zeta: float = 1.0
    ki: float = 2000.0  # < kd * kp for stability
    i_clamp: float = 0.1  # rad s, anti wind-up; holds a 10 % gravity mismatch of the wrist (clients/sim_plant.py)


class MujocoBackend:
    """The xArm6 on MuJoCo; contacts only between the arm and optional scene bodies (no self-contact,
    the capsule envelopes of neighbouring links overlap by design)."""

    joint_names = JOINT_NAMES

    def __init__(self, robot: RobotModel | None = None, q0=None, gains: Gains = Gains(), scene: dict | None = None,
                 substeps: int = 4, dt: float = DT, plant: PlantMismatch | None = None):
        import mujoco

        from planner.dynamics import Dynamics
        from planner.urdf_export import export_urdf

        self._mj = mujoco
        self.robot = robot or RobotModel.default()
        spec = mujoco.MjSpec.from_string(export_urdf(self.robot))
        for g in spec.geoms:
            g.contype, g.conaffinity = 1, 0
        self.scene_geoms = _add_scene(spec, scene) if scene else []
        spec.option.timestep = dt / substeps
        self.model = spec.compile()
        # the plant differs from the controller's model (clients/sim_plant.py); None: identical
        self.plant = (plant or PlantMismatch.ideal()).apply(self.model)
        self._delay = ActuationDelay(self.plant["delay_cycles"])
        self.data = mujoco.MjData(self.model)
        self.substeps, self.dt = substeps, dt
        self.dyn = Dynamics(self.robot)
        self.tau_max = np.asarray(self.robot.limits.torque)
        self.kp, self.kd, self.ki = gains.wn**2, 2 * gains.zeta * gains.wn, gains.ki
        self.i_clamp = gains.i_clamp
        self._ei = np.zeros(6)
        self.tau = np.zeros(6)
        self.saturated = False
        self._scene_ids = {self.model.geom(n).id for n in self.scene_geoms}
        self.contacts: list[str] = []
        if q0 is not None:
            self.data.qpos[:] = q0
        mujoco.mj_forward(self.model, self.data)

    def read(self) -> tuple[np.ndarray, np.ndarray]:
        return self.data.qpos.copy(), self.data.qvel.copy()

    def apply(self, q_ref, qd_ref, qdd_ref) -> None:
        q, qd = self.read()
        e, ed = q_ref - q, qd_ref - qd
        self._ei = np.clip(self._ei + e * self.dt, -self.i_clamp, self.i_clamp)
        a = qdd_ref + self.kp * e + self.kd * ed + self.ki * self._ei
        tau = self.dyn.inverse_dynamics(q, qd, a)
        self.saturated = bool(np.any(np.abs(tau) > self.tau_max))
        self.tau = np.clip(tau, -self.tau_max, self.tau_max)
        self.data.qfrc_applied[:] = self._delay(self.tau)  # held for the whole 4 ms cycle, as the controller's output
        for _ in range(self.substeps):
            self._mj.mj_step(self.model, self.data)
        self.contacts = self._scene_contacts()

    def _scene_contacts(self) -> list[str]:
        if not self._scene_ids:
            return []
        out = []
        for c in self.data.contact[: self.data.ncon]:
            for a, b in ((c.geom1, c.geom2), (c.geom2, c.geom1)):
                if a in self._scene_ids and c.dist < 0:
                    body = self.model.body(self.model.geom_bodyid[b]).name
                    out.append(f"{self.model.geom(a).name}:{body}")
        return sorted(set(out))

    def clear_fault(self) -> None:
        self._ei = np.zeros(6)  # the integrator wound up against the fault's stop

    def close(self) -> None:
        pass


def _add_scene(spec, scene: dict) -> list[str]:
    """Static bodies of an ``export-scene`` document (frame ``base``) as MuJoCo geoms."""
    import mujoco

    if scene.get("frame", "base") != "base":
        raise ValueError("sim-arm needs the scene in the base frame: `adl-motion export-scene --frame base`")
    types = {"box": mujoco.mjtGeom.mjGEOM_BOX, "sphere": mujoco.mjtGeom.mjGEOM_SPHERE,
             "capsule": mujoco.mjtGeom.mjGEOM_CAPSULE, "cylinder": mujoco.mjtGeom.mjGEOM_CYLINDER}
    names = []
    for i, b in enumerate(scene.get("bodies", [])):
        shape, size = b["shape"], list(map(float, b["size"]))
        half = {"box": [s / 2 for s in size], "sphere": size[:1],
                "capsule": [size[0], size[1] / 2], "cylinder": [size[0], size[1] / 2]}[shape]
        pose = b.get("pose", {"position": [0, 0, 0], "quaternion_wxyz": [1, 0, 0, 0]})
        name = f"scene_{i}_{b.get('name', shape)}"
        spec.worldbody.add_geom(type=types[shape], size=half + [0] * (3 - len(half)), pos=pose["position"],
                                quat=pose.get("quaternion_wxyz", [1, 0, 0, 0]), name=name, contype=0, conaffinity=1)
        names.append(name)
    return names


@dataclass(frozen=True)
class Setpoint:
    execution_id: str
    seq: int
    q: np.ndarray
    qd: np.ndarray
    qdd: np.ndarray

    @staticmethod
    def parse(doc: dict) -> "Setpoint":
        arrs = [np.asarray(doc[k], dtype=float) for k in ("q", "qd", "qdd")]
        if any(a.shape != (6,) for a in arrs):
            raise ValueError("q, qd, qdd must have 6 values")
        return Setpoint(str(doc["execution_id"]), int(doc["seq"]), *arrs)


@dataclass
class ControllerStats:
    accepted: int = 0
    rejected: int = 0
    watchdog_stops: int = 0
    max_tracking_error: float = 0.0
    invariant_violations: int = 0
    monitored: int = 0
    events: list[dict] = field(default_factory=list)


class WatchdogStop:
    """The arm's own jerk-limited stop of its reference (ruckig's velocity interface to rest), one ``step()``
    per cycle. It is the arm's, independent of the service's path-keeping stop: it knows no path, only the
    last accepted reference. Nothing is clamped: a reference that cannot stop within the joint limits
    was never accepted (``ArmController.check``), and a real arm's own limit switches stay in force."""

    def __init__(self, limits: JointLimits, q, qd, qdd, dt: float):
        from ruckig import ControlInterface, InputParameter, OutputParameter, Ruckig

        self.otg, self.inp, self.out = Ruckig(6, dt), InputParameter(6), OutputParameter(6)
        self.inp.control_interface = ControlInterface.Velocity
        self.inp.current_position, self.inp.current_velocity = list(map(float, q)), list(map(float, qd))
        self.inp.current_acceleration = list(map(float, qdd))
        self.inp.target_velocity, self.inp.target_acceleration = [0.0] * 6, [0.0] * 6
        self.inp.max_velocity, self.inp.max_acceleration = list(limits.velocity), list(limits.acceleration)
        self.inp.max_jerk = list(limits.jerk)
        self.dt, self._amax_dt = dt, np.asarray(limits.acceleration, float) * dt
        self._q, self._qd, self.failed = np.asarray(q, float), np.asarray(qd, float), False

    def step(self) -> tuple[np.ndarray, np.ndarray, np.ndarray, bool]:
        from ruckig import Result

        if not self.failed:
            res = self.otg.update(self.inp, self.out)
            if res in (Result.Working, Result.Finished):
                q, qd, qdd = (np.asarray(v) for v in (self.out.new_position, self.out.new_velocity,
                                                      self.out.new_acceleration))
                self.out.pass_to_input(self.inp)
                self._q, self._qd = q, qd
                return q, qd, qdd, res == Result.Finished
            self.failed = True  # an inconsistent reference: still brake, at the acceleration limit
            log.error("watchdog stop: ruckig failed (%s); braking at the acceleration limit", res)
        qd = np.sign(self._qd) * np.maximum(np.abs(self._qd) - self._amax_dt, 0.0)
        qdd = (qd - self._qd) / self.dt
        self._q, self._qd = self._q + 0.5 * (qd + self._qd) * self.dt, qd
        return self._q, qd, qdd, bool(np.all(qd == 0.0))


class ArmController:
    """Checks setpoints, runs the watchdog and the stop, drives a backend one cycle at a time."""

    def __init__(self, backend: ArmBackend, limits: JointLimits | None = None, dt: float = DT,
                 watchdog_cycles: int = 3, first_jump_rad: float = 0.012):
        self.backend, self.dt = backend, dt
        self.limits = limits or RobotModel.default().limits
        self.lo, self.hi = np.asarray(self.limits.lower), np.asarray(self.limits.upper)
        self.vmax = np.asarray(self.limits.velocity)
        self.watchdog_cycles, self.first_jump_rad = watchdog_cycles, first_jump_rad
        q, _ = backend.read()
        self.ref = [q.copy(), np.zeros(6), np.zeros(6)]
        self.mode = "idle"  # idle | tracking | stopping | fault
        self.missed = 0
        self.last_seq = -1
        self.last_execution_id: str | None = None  # ``last_seq`` orders this execution's setpoints
        self.applied_seq = -1
        self._stopper = None
        self.tracking_error = 0.0
        self.stats = ControllerStats()
        self.fault: dict | None = None  # why the arm is in fault (latched until ``clear_fault``)

    def _event(self, event: str, **kw) -> dict:
        ev = {"event": event, **kw}
        self.stats.events.append(ev)
        del self.stats.events[:-100]
        return ev

    def check(self, sp: Setpoint) -> Rejection | None:
        if not all(np.all(np.isfinite(a)) for a in (sp.q, sp.qd, sp.qdd)):
            return Rejection("non_finite", "non-finite values")
        if np.any(sp.q < self.lo - 1e-6) or np.any(sp.q > self.hi + 1e-6):
            j = int(np.argmax((sp.q < self.lo - 1e-6) | (sp.q > self.hi + 1e-6)))
            return Rejection("position_limit", f"joint{j + 1} position {sp.q[j]:.4f} outside [{self.lo[j]:.4f}, {self.hi[j]:.4f}]", j + 1)
        if np.any(np.abs(sp.qd) > self.vmax * (1 + 1e-6)):
            j = int(np.argmax(np.abs(sp.qd) - self.vmax))
            return Rejection("velocity_limit", f"joint{j + 1} velocity {sp.qd[j]:.4f} over the limit {self.vmax[j]:.4f} rad/s", j + 1)
        step = np.abs(sp.q - self.ref[0])
        if self.mode in ("idle", "fault"):
            allowed = np.full(6, self.first_jump_rad)
        else:
            gap = min(self.missed, self.watchdog_cycles) + 1 if self.mode == "tracking" else 1
            # setpoints skipped in transit (a stall delivers a burst; the arm applies the newest):
            # the stream itself may move vmax*dt per sequence number
            if self.mode == "tracking" and self.applied_seq is not None and sp.seq > self.applied_seq:
                gap = max(gap, min(sp.seq - self.applied_seq, self.watchdog_cycles + 1))
            allowed = self.vmax * self.dt * gap * 1.5 + 1e-4
        if np.any(step > allowed):
            j = int(np.argmax(step - allowed))
            return Rejection("jump", f"joint{j + 1} jumps {step[j]:.4f} rad from the current reference (allowed {allowed[j]:.4f})", j + 1)
        return None

    def _start_stop(self) -> None:
        self._stopper = WatchdogStop(self.limits, *self.ref, self.dt)
        self._stop_t0, self._stop_jerk, self._stop_acc = time.monotonic(), 0.0, 0.0
        self._stop_prev_qdd = np.asarray(self.ref[2], float)

    def cycle(self, sp: Setpoint | None) -> list[dict]:
        """One 4 ms cycle with the newest setpoint received since the last cycle (or None)."""
        events = []
        # stale or repeated: within one execution only (a restarted streamer numbers its setpoints anew)
        if sp is not None and sp.execution_id == self.last_execution_id and sp.seq <= self.last_seq:
            sp = None
        if sp is not None:
            self.last_seq, self.last_execution_id = sp.seq, sp.execution_id
            bad = self.check(sp)
            if bad is None and self.mode != "fault":
                self.ref = [sp.q, sp.qd, sp.qdd]
                self.mode, self.missed, self._stopper = "tracking", 0, None
                self.applied_seq = sp.seq
                self.stats.accepted += 1
            else:
                self.stats.rejected += 1
                if bad:
                    events.append(self._event("setpoint_rejected", seq=sp.seq, execution_id=sp.execution_id,
                                              reason=bad.reason, check=bad.check))
                if self.mode != "fault":
                    # kept until cleared: what the state says and the clear-fault reply names
                    self.fault = {"code": "setpoint_rejected", "check": bad.check, "joint": bad.joint, "reason": bad.reason,
                                  "seq": sp.seq, "execution_id": sp.execution_id, "mode_before": self.mode}
                    events.append(self._event("fault", **self.fault))
                    self.mode = "fault"
                    self._start_stop()
        if sp is None or self.mode == "fault":
            self.missed += 1 if sp is None else 0
            if self.mode == "tracking":
                moving = float(np.max(np.abs(self.ref[1]))) > 1e-6 or float(np.max(np.abs(self.ref[2]))) > 1e-6
                if self.missed >= self.watchdog_cycles and moving:
                    self.mode = "stopping"
                    self._start_stop()
                    self.stats.watchdog_stops += 1
                    events.append(self._event("watchdog_stop", missed_cycles=self.missed, last_seq=self.applied_seq))
                elif moving:  # a late setpoint: keep the reference's velocity for a cycle or two
                    self.ref = [self.ref[0] + self.ref[1] * self.dt, self.ref[1], self.ref[2]]
                else:
                    self.mode = "idle"
            if self._stopper is not None:
                q, qd, qdd, finished = self._stopper.step()
                self._stop_jerk = max(self._stop_jerk, float(np.max(np.abs(qdd - self._stop_prev_qdd))) / self.dt)
                self._stop_acc = max(self._stop_acc, float(np.max(np.abs(qdd))))
                self._stop_prev_qdd = np.asarray(qdd, float)
                self.ref = [q, qd, qdd]
                if finished:
                    self._stopper = None
                    self.ref = [self.ref[0], np.zeros(6), np.zeros(6)]
                    # the stop profile's own peak jerk / acceleration (finite differences): jerk-limited, not a halt
                    events.append(self._event("at_rest", after=self.mode, stop_s=round(time.monotonic() - self._stop_t0, 4),
                                              max_jerk=round(self._stop_jerk, 4), max_acceleration=round(self._stop_acc, 4),
                                              jerk_limit=float(np.max(self.limits.jerk)),
                                              acceleration_limit=float(np.max(self.limits.acceleration))))
                    if self.mode != "fault":  # a fault stays until cleared (``clear_fault``)
                        self.mode = "idle"
        self.backend.apply(*self.ref)
        q, _ = self.backend.read()
        self.tracking_error = float(np.max(np.abs(q - self.ref[0])))
        if self.mode == "tracking":
            self.stats.max_tracking_error = max(self.stats.max_tracking_error, self.tracking_error)
        return events

    def clear_fault(self) -> dict:
        """Clear a fault at rest (called between cycles): the reference becomes the measured joints at rest, the
        mode ``idle``; the reply names the fault cleared. ``ClearRefused`` when not in fault, or still moving."""
        q, qd = self.backend.read()
        if self.mode != "fault":
            raise ClearRefused(f"the arm is not in fault (mode {self.mode!r}): nothing to clear", code="arm_not_in_fault",
                               mode=self.mode, fix="nothing to do: the arm takes setpoints")
        speed = float(np.max(np.abs(qd)))
        if self._stopper is not None or speed > AT_REST_RAD_S:
            raise ClearRefused(f"the arm is still stopping after its fault ({speed:.3f} rad/s); wait until it is at rest "
                               f"(|qd| <= {AT_REST_RAD_S} rad/s) and retry", code="arm_moving",
                               max_qd_rad_s=round(speed, 6), tolerance_rad_s=AT_REST_RAD_S,
                               fix="wait for the arm's at_rest event (adl/<arm>/arm/events) and send the request again")
        self.backend.clear_fault()
        cleared, self.fault = self.fault, None
        self.ref = [q.copy(), np.zeros(6), np.zeros(6)]
        self.mode, self.missed = "idle", 0
        self._event("fault_cleared", fault=cleared)
        return {"ok": True, "mode": self.mode, "cleared": cleared, "q": q.tolist()}


class SimArmNode:
    """The zenoh side of the simulated arm. ``run()`` until ``stop_event`` (or ``duration_s``)."""

    def __init__(self, session, keys, controller: ArmController, t_start: float | None = None,
                 monitor: bool = True, monitor_scene: str | None = "default", arm_id: str = DEFAULT_ARM_ID):
        self.session, self.keys, self.ctl = session, keys, controller
        self.arm_id = arm_id
        self.ignored = 0  # setpoints for another arm id (or none): not this arm's
        self._latest: Setpoint | None = None
        # Independent invariant monitor (clients/invariants.py) of every setpoint this arm applies; one per
        # execution, configured from the service's ``started`` event (scene, payload), built off the 250 Hz loop.
        self._monitor_on = monitor
        self._monitor_scene = monitor_scene
        self._monitors: dict[str, Any] = {}  # execution id -> monitor
        self._monitor_cache: dict[tuple, Any] = {}  # (scene, payload, adl?) -> monitor: built once, reset per stream
        self._monitor_default = self._monitor_for(monitor_scene, 0.0, None) if monitor else None
        self._monitor_eid: str | None = None
        self.last_setpoint_recv = -1.0
        self._lock = threading.Lock()
        import zenoh

        self._pub_state = session.declare_publisher(keys.arm_state(arm_id), express=True, priority=zenoh.Priority.REAL_TIME)
        self._pub_events = session.declare_publisher(keys.arm_events)
        self._sub = session.declare_subscriber(keys.setpoints, self._on_setpoint)
        self._sub_status = session.declare_subscriber(keys.status, self._on_status) if monitor else None
        self._token = session.liveliness().declare_token(keys.alive_arm(arm_id))
        # clear-fault requests wait here for the 250 Hz loop, which alone touches the controller
        self._clears: queue.SimpleQueue = queue.SimpleQueue()
        self._clear_q = session.declare_queryable(keys.clear_fault(arm_id), guarded(keys.clear_fault(arm_id), self._on_clear_fault))
        self.cycles = 0

    def _monitor_for(self, scene: str | None, payload_kg: float, goal: str | None):
        """A monitor for this configuration; rebuilding one (URDF export, MuJoCo compile) costs ms right as
        streaming starts, so each configuration is built once (``_monitor`` resets it per execution)."""
        key = (scene, round(float(payload_kg or 0.0), 6), goal == "adl")
        mon = self._monitor_cache.get(key)
        if mon is None:
            mon = self._monitor_cache[key] = self._build_monitor(*key)
            while len(self._monitor_cache) > 8:
                self._monitor_cache.pop(next(iter(self._monitor_cache)))
        return mon

    @staticmethod
    def _build_monitor(scene: str | None, payload_kg: float, adl: bool):
        from clients.invariants import InvariantMonitor, scene_document

        try:
            doc = scene_document(scene) if scene and scene != "none" else None
        except Exception:  # noqa: BLE001 - an unknown scene: limits and torque only
            doc = None
        # ADL plans grasp and touch their environment (the planner's per-segment allowances): the
        # monitor then checks the bodies nothing may touch, the user and the wheelchair.
        groups = ("user", "wheelchair") if adl else None
        return InvariantMonitor(scene_doc=doc, payload_kg=float(payload_kg or 0.0), check_groups=groups)

    def _on_status(self, sample) -> None:
        try:
            ev = json.loads(sample.payload.to_bytes())
            if ev.get("event") != "started":
                return
            eid = str(ev["execution_id"])
            mon = self._monitor_for(ev.get("scene", self._monitor_scene), ev.get("payload_kg", 0.0), ev.get("goal"))
        except Exception:  # noqa: BLE001
            return
        with self._lock:
            self._monitors[eid] = mon
            while len(self._monitors) > 8:
                self._monitors.pop(next(iter(self._monitors)))

    def _monitor(self, sp: Setpoint) -> list[dict]:
        with self._lock:
            mon = self._monitors.get(sp.execution_id, self._monitor_default)
        if mon.stream_id != sp.execution_id:
            mon.reset(sp.execution_id)
        self.ctl.stats.monitored += 1
        found = mon.feed(sp.q, sp.qd, sp.qdd, sp.seq)
        self.ctl.stats.invariant_violations += len(found)
        return [{"event": "invariant_violation", **v} for v in found[:3]]

    def _on_setpoint(self, sample) -> None:
        try:
            doc = json.loads(sample.payload.to_bytes())
            if not isinstance(doc, dict) or doc.get("arm_id") != self.arm_id:
                self.ignored += 1  # bound to another arm (docs/PROTOCOL.md): never applied here
                return
            sp = Setpoint.parse(doc)
        except Exception as e:  # noqa: BLE001 - malformed: reported, never applied
            self._pub_events.put(json.dumps({"event": "setpoint_rejected", "reason": f"malformed setpoint: {e}"}))
            return
        with self._lock:
            self.last_setpoint_recv = time.monotonic()
            if self._latest is None or sp.execution_id != self._latest.execution_id or sp.seq > self._latest.seq:
                self._latest = sp

    def _on_clear_fault(self, query, rid: str) -> None:
        t0 = time.perf_counter()
        parse(StatusRequest, payload(query))  # the empty request document: ``{}`` or no payload
        box: dict[str, Any] = {"done": threading.Event()}
        self._clears.put(box)
        if not box["done"].wait(CLEAR_WAIT_S):
            raise AdlMotionError(f"the arm's control loop did not take the request within {CLEAR_WAIT_S} s; retry",
                                 code="timeout")
        reply(query, rid, self.keys.clear_fault(self.arm_id), {**box["reply"], "arm_id": self.arm_id}, t0)

    def _serve_clears(self) -> list[dict]:
        """The clear-fault requests received since the last cycle, answered between two cycles."""
        events = []
        while True:
            try:
                box = self._clears.get_nowait()
            except queue.Empty:
                return events
            try:
                box["reply"] = self.ctl.clear_fault()
                events.append({"event": "fault_cleared", "fault": box["reply"]["cleared"]})
            except ClearRefused as e:
                box["reply"] = e.to_dict()
            box["done"].set()

    def run(self, stop_event: threading.Event, duration_s: float | None = None) -> None:
        dt = self.ctl.dt
        t0 = time.monotonic()
        k = 0
        end = None if duration_s is None else t0 + duration_s
        while not stop_event.is_set() and (end is None or time.monotonic() < end):
            k += 1
            deadline = t0 + k * dt
            rem = deadline - time.monotonic()
            if rem > 0:
                time.sleep(rem)
            elif rem < -2 * dt:  # overrun: re-anchor, never burst
                t0, k = time.monotonic(), 0
            cleared = self._serve_clears()
            with self._lock:
                sp, self._latest = self._latest, None
            events = cleared + self.ctl.cycle(sp)
            if self._monitor_on and sp is not None and self.ctl.applied_seq == sp.seq:
                events += self._monitor(sp)
            for ev in events:
                if ev["event"] in ("watchdog_stop", "at_rest", "invariant_violation", "fault", "fault_cleared"):
                    since = (time.monotonic() - self.last_setpoint_recv) * 1e3 if self.last_setpoint_recv > 0 else None
                    log.info(json.dumps({**ev, "t_mono": round(time.monotonic(), 4), "cycle": self.cycles,
                                         "since_last_setpoint_ms": None if since is None else round(since, 2)}))
                self._pub_events.put(json.dumps(ev))
            q, qd = self.ctl.backend.read()
            self.cycles += 1
            # t_mono: the arm's CLOCK_MONOTONIC at send (same-host diagnostics: arm stall vs transport delay)
            st = {"arm_id": self.arm_id, "seq": self.cycles, "t": round(self.cycles * dt, 6),
                  "t_mono": round(time.monotonic(), 6), "q": q.tolist(), "qd": qd.tolist(),
                  "setpoint_seq": self.ctl.applied_seq, "mode": self.ctl.mode, "ignored": self.ignored, "tracking_error_rad": round(self.ctl.tracking_error, 7),
                  "accepted": self.ctl.stats.accepted, "rejected": self.ctl.stats.rejected,
                  "monitored": self.ctl.stats.monitored, "invariant_violations": self.ctl.stats.invariant_violations}
            if self.ctl.fault is not None:
                st["fault"] = self.ctl.fault
            contacts = getattr(self.ctl.backend, "contacts", None)
            if contacts:
                st["collision"] = contacts
            self._pub_state.put(json.dumps(st))

    def close(self) -> None:
        for ent in (self._clear_q, self._token, self._sub, self._sub_status, self._pub_state, self._pub_events):
            if ent is None:
                continue
            try:
                ent.undeclare()
            except Exception:  # noqa: BLE001
                pass


def open_session_with_retry(config, wait_s: float, stop_event: threading.Event | None = None):
    """A client session, retried until ``wait_s`` (the service may start after the arm); None when
    ``stop_event`` is set first (SIGTERM or SIGINT while it waits)."""
    import zenoh

    end = time.monotonic() + wait_s
    stop_event = stop_event or threading.Event()
    while not stop_event.is_set():
        try:
            return zenoh.open(config)
        except zenoh.ZError:
            if time.monotonic() >= end:
                raise
            stop_event.wait(0.2)
    return None


@restored_scheduling()  # run in-process, the arm leaves its caller's thread as it found it
def run_sim_arm(connect: str | None = None, config_file: str | None = None, arm: str = "xarm6", q0=None,
                scene_file: str | None = None, wait_s: float = 30.0, duration_s: float | None = None,
                stop_event: threading.Event | None = None, watchdog_cycles: int = 3, monitor: bool = True,
                monitor_scene: str | None = "default", arm_id: str = DEFAULT_ARM_ID,
                plant: PlantMismatch | None = None) -> dict[str, Any]:
    import signal

    from service.config import Keys, boost_priority, client_config, realtime_thread

    boost_priority()
    sys.setswitchinterval(0.0005)

    logging.basicConfig(stream=sys.stderr, level=logging.INFO, format="%(message)s")
    stop_event = stop_event or threading.Event()
    if threading.current_thread() is threading.main_thread():
        for sig in (signal.SIGINT, signal.SIGTERM):
            signal.signal(sig, lambda *_: stop_event.set())
    from core.errors import InvalidInput

    try:
        # any scene file, read by the one loader (errors name field and line, never the content), as base-frame primitives
        scene = export_document(load_scene_spec(scene_file), "base") if scene_file else None
        backend = MujocoBackend(q0=None if q0 is None else np.asarray(q0, float), scene=scene, plant=plant)
    except (OSError, ValueError, KeyError, TypeError, IndexError, AttributeError) as e:
        raise InvalidInput(f"--scene {scene_file}: not a usable export-scene document ({type(e).__name__}: {e}); "
                           "write one with `adl-motion export-scene --frame base --out FILE`", code="invalid_scene") from None
    ctl = ArmController(backend, watchdog_cycles=watchdog_cycles)
    # Real time for the whole process, set before zenoh starts its threads so they inherit it: a zenoh
    # thread holding the GIL at normal priority, preempted by a busy CPU, would stall the 250 Hz loop.
    realtime_thread(5)
    try:
        session = open_session_with_retry(client_config(config_file, connect), wait_s, stop_event)
    except Exception as e:  # noqa: BLE001 - zenoh.ZError: nobody listens there, or a bad config
        from core.errors import AdlMotionError

        raise AdlMotionError(f"cannot reach the service at {connect or 'the configured endpoint'} within {wait_s} s "
                             f"({str(e).splitlines()[0][:200]}); start `adl-motion serve` first or fix --connect/--config",
                             code="service_unavailable") from None
    if session is None:  # told to stop before the service was there: nothing ran
        log.info(json.dumps({"event": "sim_arm_stopped", "before": "the service was reached"}))
        return {"ok": True, "cycles": 0, "stopped_before_connecting": True}
    node = SimArmNode(session, Keys(arm), ctl, monitor=monitor, monitor_scene=monitor_scene, arm_id=arm_id)
    realtime_thread()  # the main thread runs the 250 Hz loop: above the zenoh threads
    pm = backend.plant
    log.info(json.dumps({"event": "sim_arm_ready", "arm": arm, "arm_id": arm_id, "q0": backend.read()[0].tolist(),
                         "plant": {"seed": pm["seed"], "mass_factor": (pm["plant_mass_kg"] / pm["model_mass_kg"]).round(4).tolist(),
                                   "friction_nm": pm["friction_nm"].tolist(), "damping_nms": pm["damping_nms"].tolist(),
                                   "delay_cycles": pm["delay_cycles"]}}))
    try:
        node.run(stop_event, duration_s)
    finally:
        node.close()
        session.close()
    s = ctl.stats
    return {"ok": True, "cycles": node.cycles, "accepted": s.accepted, "rejected": s.rejected,
            "watchdog_stops": s.watchdog_stops, "max_tracking_error_rad": s.max_tracking_error,
            "monitored": s.monitored, "invariant_violations": s.invariant_violations}
