"""The assistive page's state machine: one immutable ``UiState``, events, and ``transition``.

``transition(state, event) -> Transition(state, effects, refusal)`` is pure: no I/O, no clock (an
event that needs the time carries ``now``, ``time.monotonic()`` seconds, from its sender). What the
page shows (``view``) is a function of the state. The I/O (the zenoh client of the service, the
monitor timer, the thread pools) lives in ``clients/ui/backend.py``: it turns what happens into
events, and carries out the ``effects`` a transition asks for (plan a task, send STOP, check the
ADLs' feasibility).

Phases: ``choose`` -> (select) ``planning`` -> ``preview`` | ``plan_failed``; ``preview`` ->
(started) ``executing`` -> (STOP, a safety stop) ``stopping`` -> (the service's terminal event)
``finished``; ``back`` returns to ``choose`` from any phase but ``executing``, ``stopping`` and ``fault``.

Arm fault: the arm controller latches a fault (a setpoint it refused; its state's ``fault`` says why)
until a clear-fault request. Seen while the arm is not moving (``ArmReported``), or at the end of the
motion it stopped, -> ``fault``: the reason in plain words, nothing can be chosen; ``ClearFaultRequested``
-> ``ClearFault`` (the arm refuses while it still moves) -> ``ClearFaultDone`` -> ``choose`` (the arm
holds where it stands), or ``ClearFaultFailed`` -> ``fault`` with the refusal in plain words.

Safety (the watchdog, evaluated on every poll of the service while the arm moves): no page
connected or no page heartbeat for ``heartbeat_s`` (the user lost their STOP button), or the arm
lost, -> ``stopping`` and a ``SafetyStop``. The service lost for ``SERVICE_LOST_S`` while moving ->
``finished`` saying so (the arm's own watchdog stops it when setpoints stop coming).
"""

from __future__ import annotations

from dataclasses import dataclass, replace
from enum import StrEnum
from typing import Any

import numpy as np

from clients.client import TERMINAL_EVENTS
from core.arm import HOME
from service.config import DEFAULT_ARM_ID
from core.errors import error_dict

from .words import detail_rows, fault_text, outcome_text, reason_text

AT_REST_RAD = 0.01  # the arm within this of HOME on every joint is at rest
ARM_STALE_MS = 500.0  # an arm state older than this: the arm is not connected
SERVICE_LOST_S = 3.0  # the service unreachable this long while the arm moves: the screen ends the motion
IDLE_END_S = (3.0, 2.0)  # the service idle this long after a start, for this long: the motion ended unseen
CONNECTING = "Connecting to the arm service…"
CONNECTED = "Connected to the arm service."
NOT_CONNECTED = "No connection to the arm service."


class Phase(StrEnum):
    CHOOSE = "choose"
    PLANNING = "planning"
    PREVIEW = "preview"
    PLAN_FAILED = "plan_failed"
    EXECUTING = "executing"
    STOPPING = "stopping"
    FINISHED = "finished"
    FAULT = "fault"


MOVING = frozenset({Phase.EXECUTING, Phase.STOPPING})
CHECKED = frozenset({"feasible", "infeasible"})  # an ADL's feasibility status once known


@dataclass(frozen=True)
class Execution:
    """The motion in progress: its ids, its progress (``fraction`` of ``duration_s``), when it started."""

    execution_id: str
    plan_id: str
    duration_s: float
    started: float  # monotonic s
    fraction: float = 0.0
    t: float = 0.0  # s into the motion
    idle_since: float | None = None  # monotonic s: the service reported idle since then


@dataclass(frozen=True)
class UiState:
    """Everything the page shows, and what the watchdog needs. Dicts in it are never changed in
    place: a transition builds new ones."""

    adls: tuple[dict, ...]  # {"id", "title", "paper_title", "table1_no", "paper_verdict", "status", ...}
    heartbeat_s: float = 2.0
    phase: Phase = Phase.CHOOSE
    gen: int = 0  # the current plan request's number: the reply of an earlier one is dropped
    task: dict | None = None
    plan: dict | None = None  # {"plan_id", "duration_s", "note"}
    message: dict | None = None  # why planning or the start failed
    execution: Execution | None = None
    result: dict | None = None  # how the motion ended
    last_scene: str = "default"  # the scene of the last motion started (where a move to rest plans)
    service_ok: bool = False
    service_text: str = CONNECTING
    service_lost_at: float | None = None  # monotonic s
    arm_ok: bool = False
    arm_q: tuple[float, ...] | None = None
    arm_state: str = "unknown"
    pages: int = 0  # pages connected
    last_hb: float = 0.0  # monotonic s of the last page heartbeat
    arm_id: str | None = None  # the arm controller the service reports (whose fault is shown and cleared)
    arm_fault: dict | None = None  # the arm's latched fault (its state's ``fault``; {} if it gives no facts)
    clearing: dict | None = None  # the clear-fault request: {"status": "clearing"} or its refusal in words
    notice: dict | None = None  # {"heading", "text"} on the task list after a fault was cleared


# -- events -----------------------------------------------------------------------------------------
@dataclass(frozen=True)
class Select:
    adl_id: str  # an ADL id, or "rest"


@dataclass(frozen=True)
class PlanReady:
    gen: int
    plan: dict


@dataclass(frozen=True)
class PlanFailed:
    gen: int
    message: dict


@dataclass(frozen=True)
class ExecuteRequested:
    plan_id: str


@dataclass(frozen=True)
class ExecuteFailed:
    message: dict


@dataclass(frozen=True)
class Started:
    execution_id: str
    plan_id: str
    duration_s: float
    scene: str
    now: float


@dataclass(frozen=True)
class ServiceEvent:
    """An event of an execution from the service (started, progress, done, stopped, aborted...)."""

    event: dict


@dataclass(frozen=True)
class Back:
    pass


@dataclass(frozen=True)
class StopPressed:
    pass


@dataclass(frozen=True)
class Polled:
    """One poll of the service: its status reply (None: none), whether a client session exists, how
    many polls in a row failed, and the execution's terminal event if the client saw one."""

    now: float
    status: dict | None
    connected: bool
    failures: int = 0
    terminal: dict | None = None


@dataclass(frozen=True)
class ServiceUnreachable:
    pass


@dataclass(frozen=True)
class Heartbeat:
    now: float


@dataclass(frozen=True)
class PageOpened:
    now: float


@dataclass(frozen=True)
class PageClosed:
    pass


@dataclass(frozen=True)
class ArmReported:
    """The arm controller's fault changed in its state stream: ``fault`` is its state's ``fault`` while
    its mode is ``fault`` ({} when it gives no facts), None when it is not in fault."""

    arm_id: str
    fault: dict | None


@dataclass(frozen=True)
class ClearFaultRequested:
    pass


@dataclass(frozen=True)
class ClearFaultDone:
    reply: dict  # the arm's reply: {"ok", "arm_id", "mode", "q", "cleared"}


@dataclass(frozen=True)
class ClearFaultFailed:
    code: str
    message: str
    detail: dict


@dataclass(frozen=True)
class Checked:
    """An ADL's feasibility, found by planning it through the service."""

    adl_id: str
    update: dict


# -- effects: what the I/O is asked to do ----------------------------------------------------------
@dataclass(frozen=True)
class PlanTask:
    gen: int
    task: dict


@dataclass(frozen=True)
class SafetyStop:
    reason: str


@dataclass(frozen=True)
class CheckFeasibility:
    pass


@dataclass(frozen=True)
class ClearFault:
    arm_id: str


@dataclass(frozen=True)
class Transition:
    state: UiState
    effects: tuple = ()
    refusal: dict | None = None  # the structured error of an action the state does not allow

    @property
    def reply(self) -> dict:
        return self.refusal if self.refusal is not None else {"ok": True, "phase": str(self.state.phase)}


def initial(catalog: list[dict], titles, heartbeat_s: float = 2.0) -> UiState:
    """The start state: every ADL of ``catalog`` being checked; ``titles(id, paper_title)`` the plain title."""
    return UiState(tuple({"id": a["id"], "title": titles(a["id"], a["title"]), "paper_title": a["title"],
                          "table1_no": a["table1_no"], "paper_verdict": a.get("paper_verdict"), "status": "checking"}
                         for a in catalog), heartbeat_s=heartbeat_s)


def at_rest(s: UiState) -> bool | None:
    if s.arm_q is None:
        return None
    return bool(np.max(np.abs(np.asarray(s.arm_q) - np.asarray(HOME))) <= AT_REST_RAD)


def _cleared(s: UiState, phase: Phase, **kw) -> UiState:
    kw = {"notice": None, **kw}
    return replace(s, phase=phase, task=None, plan=None, message=None, result=None, execution=None, **kw)


def _to_fault(s: UiState) -> UiState:
    """The fault screen; a motion's outcome (``result``) stays to say what was stopped, a plan in
    progress is dropped (it no longer starts where the arm is)."""
    return replace(s, phase=Phase.FAULT, gen=s.gen + 1, task=None, plan=None, message=None, clearing=None, notice=None)


def _fault_gone(s: UiState, heading: str) -> UiState:
    return _cleared(s, Phase.CHOOSE, gen=s.gen + 1, arm_fault=None, clearing=None, notice={
        "heading": heading, "text": "The arm is holding where it stands and can move again. Choose a task: it is "
                                    "planned from where the arm is now."})


def _arm_reported(s: UiState, e: ArmReported) -> Transition:
    if s.arm_id is not None and e.arm_id != s.arm_id:
        return Transition(s)  # another arm's state: not the one this page drives
    if e.fault is not None:
        s = replace(s, arm_id=e.arm_id, arm_fault=e.fault)
        # while the arm moves, the service aborts the motion; its end shows the fault (``_finish``)
        return Transition(s if s.phase in MOVING or s.phase == Phase.FAULT else _to_fault(s))
    if s.phase != Phase.FAULT:
        return Transition(replace(s, arm_id=e.arm_id, arm_fault=None))
    if (s.clearing or {}).get("status") == "clearing":
        return Transition(s)  # this page's request: its reply ends the fault screen
    return Transition(_fault_gone(replace(s, arm_id=e.arm_id), "The fault was cleared"))  # by another page, or the CLI


def _clear_requested(s: UiState) -> Transition:
    if s.phase in MOVING:
        return Transition(s, refusal=error_dict("executing", reason_text("executing")))
    if s.phase != Phase.FAULT:
        return Transition(s, refusal=error_dict("arm_not_in_fault", reason_text("arm_not_in_fault")))
    if (s.clearing or {}).get("status") == "clearing":
        return Transition(s, refusal=error_dict("busy", "The fault is being cleared. Wait a moment."))
    return Transition(replace(s, clearing={"status": "clearing"}), (ClearFault(s.arm_id or DEFAULT_ARM_ID),))


def _clear_failed(s: UiState, e: ClearFaultFailed) -> Transition:
    if s.phase != Phase.FAULT:
        return Transition(s)
    if e.code == "arm_not_in_fault":  # the arm itself says so: nothing is latched any more
        return Transition(_fault_gone(s, "The arm has no fault any more"))
    return Transition(replace(s, clearing={"status": "refused", "code": e.code, "text": reason_text(e.code, e.detail),
                                           "details": e.message, "facts": detail_rows(e.code, e.detail)}))


def _finish(s: UiState, ev: dict) -> UiState:
    if s.phase not in MOVING:
        return s
    heading, text = outcome_text(ev)
    ex = s.execution
    if ex is not None and ev.get("event") == "done":
        ex = replace(ex, fraction=1.0)
    return replace(s, phase=Phase.FAULT if s.arm_fault is not None else Phase.FINISHED, execution=ex, clearing=None,
                   result={"event": ev.get("event"), "heading": heading, "text": text, "reason": ev.get("reason")})


def _safety_stop(s: UiState, reason: str) -> Transition:
    if s.phase != Phase.EXECUTING:
        return Transition(s)
    return Transition(replace(s, phase=Phase.STOPPING), (SafetyStop(reason),))


def _select(s: UiState, e: Select) -> Transition:
    if s.phase in MOVING:
        return Transition(s, refusal=error_dict("executing", reason_text("executing")))
    if s.phase == Phase.FAULT:
        return Transition(s, refusal=error_dict("arm_fault", reason_text("arm_fault")))
    if e.adl_id == "rest":
        task = {"id": "rest", "title": "Move the arm back to rest", "kind": "rest"}
    else:
        a = next((x for x in s.adls if x["id"] == e.adl_id), None)
        if a is None:
            return Transition(s, refusal=error_dict("unknown_adl", reason_text("unknown_adl")))
        if a["status"] == "infeasible":
            return Transition(s, refusal=error_dict(a.get("reason_code", "infeasible"), a.get("reason_text", "")))
        task = {"id": a["id"], "title": a["title"], "kind": "adl"}
    gen = s.gen + 1
    return Transition(replace(_cleared(s, Phase.PLANNING, gen=gen), task=task), (PlanTask(gen, task),))


def _service_event(s: UiState, e: ServiceEvent) -> Transition:
    ev, ex = e.event, s.execution
    if ex is None or ev.get("execution_id") != ex.execution_id:
        return Transition(s)
    kind = ev.get("event")
    if kind in TERMINAL_EVENTS:
        return Transition(_finish(s, ev))
    if kind == "progress":
        return Transition(replace(s, execution=replace(ex, fraction=float(ev.get("fraction", ex.fraction)),
                                                       t=float(ev.get("t", 0.0)))))
    if kind == "started":
        return Transition(replace(s, execution=replace(ex, duration_s=float(ev.get("duration_s", ex.duration_s)))))
    return Transition(s)


def _polled(s: UiState, e: Polled) -> Transition:
    st, now, effects = e.status, e.now, []
    if st is not None:
        a = st.get("arm") or {}
        age = a.get("state_age_ms")
        arm_ok = bool(a.get("alive")) and age is not None and age < ARM_STALE_MS
        if not s.service_ok:
            effects.append(CheckFeasibility())  # the service (back): check what is not known yet
        s = replace(s, service_ok=True, service_text=CONNECTED, service_lost_at=None, arm_ok=arm_ok,
                    arm_id=a.get("arm_id") or s.arm_id,
                    arm_q=tuple(a["q"]) if arm_ok and a.get("q") is not None else None, arm_state=st.get("state", "unknown"))
    elif not e.connected or e.failures >= 2:
        s = replace(s, service_ok=False, service_text=NOT_CONNECTED, arm_ok=False,
                    service_lost_at=s.service_lost_at or now)
    if s.phase not in MOVING or s.execution is None:
        return Transition(s, tuple(effects))
    # 1. the page: none, or no heartbeat -> stop (the user has lost their STOP button)
    hb_age = now - s.last_hb
    if s.phase == Phase.EXECUTING and (s.pages == 0 or hb_age > s.heartbeat_s):
        why = "no screen connected" if s.pages == 0 else f"screen heartbeat lost ({hb_age:.1f} s)"
        tr = _safety_stop(s, f"ui safety stop: {why}")
        s, effects = tr.state, effects + list(tr.effects)
    # 2. the arm lost while moving -> stop (the service aborts too; this is belt and braces)
    if st is not None and not s.arm_ok and s.phase == Phase.EXECUTING:
        tr = _safety_stop(s, "ui safety stop: arm connection lost")
        s, effects = tr.state, effects + list(tr.effects)
    # 3. the terminal event, if its publication was missed; or the service idle for a while after the start
    ex = s.execution
    if e.terminal is not None:
        s = _finish(s, e.terminal)
    elif e.connected and st is not None and st.get("state") == "idle" and now - ex.started > IDLE_END_S[0]:
        ex = replace(ex, idle_since=ex.idle_since if ex.idle_since is not None else now)
        s = replace(s, execution=ex)
        if now - ex.idle_since > IDLE_END_S[1]:
            s = _finish(s, {"event": "ended"})
    # 4. the service lost while moving: say so, and end the screen after a while
    if not s.service_ok and s.service_lost_at and now - s.service_lost_at > SERVICE_LOST_S and s.phase in MOVING:
        s = replace(s, phase=Phase.FINISHED, result={
            "event": "connection_lost", "heading": "Connection lost",
            "text": "The connection to the arm service was lost during the motion. The arm stops by itself when it "
                    "receives no more commands. Check the arm before you continue."})
    return Transition(s, tuple(effects))


def transition(s: UiState, e: Any) -> Transition:
    """The new state after event ``e``, the effects it asks for, and a refusal if ``e`` is not allowed now."""
    if isinstance(e, Select):
        return _select(s, e)
    if isinstance(e, (PlanReady, PlanFailed)):
        if e.gen != s.gen or s.phase != Phase.PLANNING:  # the reply of an earlier request
            return Transition(s)
        if isinstance(e, PlanFailed):
            return Transition(replace(s, phase=Phase.PLAN_FAILED, message=e.message))
        return Transition(replace(s, phase=Phase.PREVIEW, plan=e.plan))
    if isinstance(e, ExecuteRequested):
        if s.phase != Phase.PREVIEW or s.plan is None or s.plan["plan_id"] != e.plan_id:
            return Transition(s, refusal=error_dict("not_ready", "This motion is not ready to start. Choose the task again."))
        return Transition(s)
    if isinstance(e, ExecuteFailed):
        # only from the preview: another page's start that failed must not hide a motion in progress
        return Transition(replace(s, phase=Phase.PLAN_FAILED, message=e.message) if s.phase == Phase.PREVIEW else s)
    if isinstance(e, Started):
        ex = Execution(e.execution_id, e.plan_id, e.duration_s, e.now)
        return Transition(replace(s, phase=Phase.EXECUTING, execution=ex, result=None, last_hb=max(s.last_hb, e.now),
                                  last_scene=e.scene))
    if isinstance(e, ServiceEvent):
        return _service_event(s, e)
    if isinstance(e, Back):
        if s.phase in MOVING:
            return Transition(s, refusal=error_dict("executing", reason_text("executing")))
        if s.phase == Phase.FAULT:
            return Transition(s, refusal=error_dict("arm_fault", reason_text("arm_fault")))
        return Transition(_cleared(s, Phase.CHOOSE, gen=s.gen + 1))
    if isinstance(e, StopPressed):
        return Transition(replace(s, phase=Phase.STOPPING) if s.phase == Phase.EXECUTING else s)
    if isinstance(e, Polled):
        return _polled(s, e)
    if isinstance(e, ServiceUnreachable):
        return Transition(replace(s, service_text=NOT_CONNECTED))
    if isinstance(e, Heartbeat):
        return Transition(replace(s, last_hb=e.now))
    if isinstance(e, PageOpened):
        return Transition(replace(s, pages=s.pages + 1, last_hb=e.now))
    if isinstance(e, PageClosed):
        s = replace(s, pages=max(0, s.pages - 1))
        return _safety_stop(s, "ui safety stop: screen closed") if s.pages == 0 else Transition(s)
    if isinstance(e, ArmReported):
        return _arm_reported(s, e)
    if isinstance(e, ClearFaultRequested):
        return _clear_requested(s)
    if isinstance(e, ClearFaultDone):
        return Transition(_fault_gone(s, "The fault is cleared") if s.phase == Phase.FAULT else s)
    if isinstance(e, ClearFaultFailed):
        return _clear_failed(s, e)
    if isinstance(e, Checked):
        return Transition(replace(s, adls=tuple({**a, **e.update} if a["id"] == e.adl_id else a for a in s.adls)))
    raise TypeError(f"not a UI event: {e!r}")


def unchecked(s: UiState) -> list[str]:
    """The ADLs whose feasibility is not known yet, in catalog order."""
    return [a["id"] for a in s.adls if a["status"] not in CHECKED]


def view(s: UiState, live: dict | None = None) -> dict:
    """What every open page shows (pushed on every change; ``GET /api/state``)."""
    order = {"feasible": 0, "checking": 1, "unknown": 2, "infeasible": 3}
    adls = sorted((dict(a) for a in s.adls), key=lambda a: (order.get(a["status"], 9), a["table1_no"]))
    ex = None
    if s.execution is not None:
        e = s.execution
        ex = {"execution_id": e.execution_id, "plan_id": e.plan_id, "fraction": e.fraction, "duration_s": e.duration_s,
              "remaining_s": round(max(0.0, e.duration_s * (1 - e.fraction)), 1)}
    return {
        "phase": str(s.phase),
        "service": {"connected": s.service_ok, "text": s.service_text},
        "arm": {"connected": s.arm_ok, "at_rest": at_rest(s), "state": s.arm_state,
                "text": "The arm is connected." if s.arm_ok else
                ("The arm is not connected." if s.service_ok else "Arm status unknown.")},
        "adls": adls,
        "checking": sum(a["status"] == "checking" for a in adls),
        "task": s.task,
        "plan": s.plan,
        "message": s.message,
        "execution": ex,
        "result": s.result,
        "live": live,
        "heartbeat_s": s.heartbeat_s,
        "fault": _fault_view(s),
        "notice": s.notice,
    }


def _fault_view(s: UiState) -> dict | None:
    """The arm's fault as the page shows it: the reason in words; for a helper the controller's facts
    (the engineer's sentence apart) and the clear request's progress or refusal."""
    if s.phase != Phase.FAULT:
        return None
    f = s.arm_fault or {}
    facts = {k: v for k, v in f.items() if k not in ("code", "reason")}
    return {"arm_id": s.arm_id, "text": fault_text(f), "code": f.get("code", "arm_fault"),
            "facts": detail_rows(str(f.get("code", "arm_fault")), facts), "details": str(f.get("reason", "")),
            "clearing": s.clearing}

