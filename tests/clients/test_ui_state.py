"""The assistive page's state machine (clients/ui/state.py) as a table: state, event -> phase, effects,
refusal. No I/O, no clock: each event that needs the time carries it. Every event is also applied in
every phase (nothing raises, the input state is left as it was, a motion is never left without a
way to stop)."""

from __future__ import annotations

import copy
from dataclasses import replace

import pytest

from clients.ui import state as S
from clients.ui.state import Phase
from clients.ui.words import fault_text, reason_text

ADLS = ({"id": "a", "title": "Task A", "paper_title": "A", "table1_no": 1, "paper_verdict": None, "status": "feasible"},
        {"id": "b", "title": "Task B", "paper_title": "B", "table1_no": 2, "paper_verdict": None, "status": "infeasible",
         "reason_code": "collision", "reason_text": "The arm would hit itself."})
T0 = 100.0  # monotonic s of the start of the motion
EX = S.Execution("e1", "p1", duration_s=4.0, started=T0)
ARM = {"alive": True, "state_age_ms": 4.0, "q": [0.0] * 6}
BASE = S.UiState(ADLS, heartbeat_s=2.0, service_ok=True, arm_ok=True, pages=1, last_hb=T0)
PREVIEW = replace(BASE, phase=Phase.PREVIEW, gen=3, task={"id": "a"}, plan={"plan_id": "p1", "duration_s": 4.0})
MOVING = replace(BASE, phase=Phase.EXECUTING, execution=EX)
STOPPING = replace(MOVING, phase=Phase.STOPPING)
FAULT = {"code": "setpoint_rejected", "check": "jump", "joint": 6, "reason": "joint6 jumps 0.3 rad", "mode_before": "stopping"}
FAULTED = replace(BASE, phase=Phase.FAULT, arm_id="arm0", arm_fault=FAULT)
CLEARING = replace(FAULTED, clearing={"status": "clearing"})


def st(state="following", arm=ARM):
    return {"state": state, "arm": arm}


# (name, state, event, phase after, effect types, refusal code)
TABLE = [
    ("choose a feasible ADL", BASE, S.Select("a"), Phase.PLANNING, (S.PlanTask,), None),
    ("choose the move to rest", BASE, S.Select("rest"), Phase.PLANNING, (S.PlanTask,), None),
    ("an unknown ADL", BASE, S.Select("zz"), Phase.CHOOSE, (), "unknown_adl"),
    ("an infeasible ADL, with its reason", BASE, S.Select("b"), Phase.CHOOSE, (), "collision"),
    ("no new task while moving", MOVING, S.Select("a"), Phase.EXECUTING, (), "executing"),
    ("no new task while stopping", STOPPING, S.Select("a"), Phase.STOPPING, (), "executing"),
    ("the plan of the current request", replace(BASE, phase=Phase.PLANNING, gen=3), S.PlanReady(3, {"plan_id": "p1"}),
     Phase.PREVIEW, (), None),
    ("the late plan of an earlier request is dropped", replace(BASE, phase=Phase.PLANNING, gen=4),
     S.PlanReady(3, {"plan_id": "p1"}), Phase.PLANNING, (), None),
    ("planning failed", replace(BASE, phase=Phase.PLANNING, gen=3), S.PlanFailed(3, {"code": "no_path"}),
     Phase.PLAN_FAILED, (), None),
    ("the previewed plan may start", PREVIEW, S.ExecuteRequested("p1"), Phase.PREVIEW, (), None),
    ("another plan may not", PREVIEW, S.ExecuteRequested("p2"), Phase.PREVIEW, (), "not_ready"),
    ("nothing to start outside the preview", BASE, S.ExecuteRequested("p1"), Phase.CHOOSE, (), "not_ready"),
    ("the service refused the start", PREVIEW, S.ExecuteFailed({"code": "arm_moving"}), Phase.PLAN_FAILED, (), None),
    ("a second page's failed start does not hide the motion", MOVING, S.ExecuteFailed({"code": "executing"}),
     Phase.EXECUTING, (), None),
    ("started", PREVIEW, S.Started("e1", "p1", 4.0, "table", T0), Phase.EXECUTING, (), None),
    ("STOP pressed", MOVING, S.StopPressed(), Phase.STOPPING, (), None),
    ("STOP pressed at rest changes nothing", BASE, S.StopPressed(), Phase.CHOOSE, (), None),
    ("done", MOVING, S.ServiceEvent({"execution_id": "e1", "event": "done"}), Phase.FINISHED, (), None),
    ("stopped", STOPPING, S.ServiceEvent({"execution_id": "e1", "event": "stopped", "reason": "x"}), Phase.FINISHED, (), None),
    ("aborted", MOVING, S.ServiceEvent({"execution_id": "e1", "event": "aborted", "reason": "arm_absent"}),
     Phase.FINISHED, (), None),
    ("another execution's event is ignored", MOVING, S.ServiceEvent({"execution_id": "e9", "event": "done"}),
     Phase.EXECUTING, (), None),
    ("back to the choice", PREVIEW, S.Back(), Phase.CHOOSE, (), None),
    ("no way back while moving", MOVING, S.Back(), Phase.EXECUTING, (), "executing"),
    # the watchdog, on each poll of the service
    ("heartbeats on time: the motion goes on", MOVING, S.Polled(T0 + 1.9, st(), True), Phase.EXECUTING, (), None),
    ("heartbeat lost: safety stop", MOVING, S.Polled(T0 + 2.1, st(), True), Phase.STOPPING, (S.SafetyStop,), None),
    ("no page: safety stop", replace(MOVING, pages=0), S.Polled(T0 + 0.1, st(), True), Phase.STOPPING, (S.SafetyStop,), None),
    ("the arm lost: safety stop", MOVING, S.Polled(T0 + 0.1, st(arm={"alive": False}), True), Phase.STOPPING,
     (S.SafetyStop,), None),
    ("a stale arm state: safety stop", MOVING, S.Polled(T0 + 0.1, st(arm=dict(ARM, state_age_ms=600.0)), True),
     Phase.STOPPING, (S.SafetyStop,), None),
    ("already stopping: no second stop", replace(STOPPING, pages=0), S.Polled(T0 + 5, st(), True), Phase.STOPPING, (), None),
    ("a missed terminal event ends the motion", MOVING, S.Polled(T0 + 0.1, st(), True, terminal={"event": "done"}),
     Phase.FINISHED, (), None),
    ("the service back: check the ADLs", replace(BASE, service_ok=False), S.Polled(T0, st("idle"), True), Phase.CHOOSE,
     (S.CheckFeasibility,), None),
    ("a page closed while moving: safety stop", MOVING, S.PageClosed(), Phase.STOPPING, (S.SafetyStop,), None),
    ("one of two pages closed: the motion goes on", replace(MOVING, pages=2), S.PageClosed(), Phase.EXECUTING, (), None),
    # the arm's latched fault and its clear
    ("a fault at rest: the fault screen", BASE, S.ArmReported("arm0", FAULT), Phase.FAULT, (), None),
    ("a fault while planning: the plan is dropped", replace(BASE, phase=Phase.PLANNING, gen=3), S.ArmReported("arm0", FAULT),
     Phase.FAULT, (), None),
    ("a fault without facts is a fault", BASE, S.ArmReported("arm0", {}), Phase.FAULT, (), None),
    ("another arm's fault is not this page's", replace(BASE, arm_id="arm1"), S.ArmReported("arm0", FAULT), Phase.CHOOSE,
     (), None),
    ("a fault while moving: the motion ends first", MOVING, S.ArmReported("arm0", FAULT), Phase.EXECUTING, (), None),
    ("the motion aborted by the fault: the fault screen", replace(MOVING, arm_fault=FAULT),
     S.ServiceEvent({"execution_id": "e1", "event": "aborted", "reason": "arm_fault"}), Phase.FAULT, (), None),
    ("after the motion's end, the fault", replace(BASE, phase=Phase.FINISHED, result={"event": "aborted"}),
     S.ArmReported("arm0", FAULT), Phase.FAULT, (), None),
    ("no task while in fault", FAULTED, S.Select("a"), Phase.FAULT, (), "arm_fault"),
    ("no move to rest while in fault", FAULTED, S.Select("rest"), Phase.FAULT, (), "arm_fault"),
    ("no way back from the fault", FAULTED, S.Back(), Phase.FAULT, (), "arm_fault"),
    ("clear requested", FAULTED, S.ClearFaultRequested(), Phase.FAULT, (S.ClearFault,), None),
    ("a second clear while the first runs", CLEARING, S.ClearFaultRequested(), Phase.FAULT, (), "busy"),
    ("no clear without a fault", BASE, S.ClearFaultRequested(), Phase.CHOOSE, (), "arm_not_in_fault"),
    ("no clear while moving", replace(MOVING, arm_fault=FAULT), S.ClearFaultRequested(), Phase.EXECUTING, (), "executing"),
    ("cleared: back to the tasks", CLEARING, S.ClearFaultDone({"ok": True, "cleared": FAULT}), Phase.CHOOSE, (), None),
    ("refused: the fault stays", CLEARING, S.ClearFaultFailed("arm_moving", "still stopping", {"max_qd_rad_s": 0.2}),
     Phase.FAULT, (), None),
    ("the arm says it has no fault: back to the tasks", CLEARING, S.ClearFaultFailed("arm_not_in_fault", "m", {"mode": "idle"}),
     Phase.CHOOSE, (), None),
    ("the state without the fault before this page's reply: wait for it", CLEARING, S.ArmReported("arm0", None),
     Phase.FAULT, (), None),
    ("cleared elsewhere (the CLI): back to the tasks", FAULTED, S.ArmReported("arm0", None), Phase.CHOOSE, (), None),
    ("a late clear reply outside the fault changes nothing", BASE, S.ClearFaultDone({"ok": True}), Phase.CHOOSE, (), None),
]


@pytest.mark.parametrize("name,state,event,phase,effects,refusal", TABLE, ids=[r[0] for r in TABLE])
def test_transition_table(name, state, event, phase, effects, refusal):
    before = copy.deepcopy(state)
    tr = S.transition(state, event)
    assert tr.state.phase is phase
    assert tuple(type(e) for e in tr.effects) == effects
    assert (tr.refusal["error"]["code"] if tr.refusal else None) == refusal
    if refusal:
        assert tr.refusal["ok"] is False and tr.refusal["error"]["message"] and tr.state == state
    assert state == before  # pure: the old state is left as it was


def test_a_new_request_drops_the_old_plan_and_the_safety_stop_names_why():
    tr = S.transition(PREVIEW, S.Select("a"))
    assert tr.state.gen == PREVIEW.gen + 1 and tr.state.plan is None and tr.effects == (S.PlanTask(tr.state.gen, tr.state.task),)
    lost = S.transition(MOVING, S.Polled(T0 + 2.5, st(), True)).effects[0]
    assert lost.reason == "ui safety stop: screen heartbeat lost (2.5 s)"
    assert S.transition(replace(MOVING, pages=0), S.Polled(T0, st(), True)).effects[0].reason == "ui safety stop: no screen connected"


def test_progress_and_the_end_of_the_motion_on_the_screen():
    s = S.transition(MOVING, S.ServiceEvent({"execution_id": "e1", "event": "progress", "fraction": 0.25, "t": 1.0})).state
    v = S.view(s)
    assert v["phase"] == "executing" and v["execution"]["fraction"] == 0.25 and v["execution"]["remaining_s"] == 3.0
    done = S.transition(s, S.ServiceEvent({"execution_id": "e1", "event": "done"})).state
    assert done.execution.fraction == 1.0 and done.result["event"] == "done" and done.result["heading"]


def test_the_service_idle_after_the_start_ends_the_motion_and_a_lost_service_says_so():
    s = S.transition(replace(MOVING, last_hb=T0 + 3), S.Polled(T0 + 3.5, st("idle"), True)).state  # idle 3.5 s after the start
    assert s.phase is Phase.EXECUTING and s.execution.idle_since == T0 + 3.5
    s = S.transition(replace(s, last_hb=T0 + 5), S.Polled(T0 + 5.6, st("idle"), True)).state
    assert s.phase is Phase.FINISHED and s.result["event"] == "ended"
    gone = S.transition(MOVING, S.Polled(T0 + 1, None, False)).state
    assert not gone.service_ok and gone.service_lost_at == T0 + 1 and gone.phase is Phase.EXECUTING
    ended = S.transition(replace(gone, last_hb=T0 + 4), S.Polled(T0 + 4.5, None, False)).state
    assert ended.phase is Phase.FINISHED and ended.result["event"] == "connection_lost"
    # one failed poll with a session is not yet a lost service; two are
    assert S.transition(BASE, S.Polled(T0, None, True, failures=1)).state.service_ok
    assert not S.transition(BASE, S.Polled(T0, None, True, failures=2)).state.service_ok


EVENTS = [S.Select("a"), S.Select("rest"), S.PlanReady(3, {"plan_id": "p1"}), S.PlanFailed(3, {}), S.ExecuteRequested("p1"),
          S.ExecuteFailed({}), S.Started("e1", "p1", 4.0, "table", T0), S.ServiceEvent({"execution_id": "e1", "event": "done"}),
          S.Back(), S.StopPressed(), S.Polled(T0 + 9, st(), True), S.Polled(T0 + 9, None, False), S.ServiceUnreachable(),
          S.Heartbeat(T0 + 1), S.PageOpened(T0 + 1), S.PageClosed(), S.Checked("a", {"status": "infeasible"}),
          S.ArmReported("arm0", FAULT), S.ArmReported("arm0", None), S.ClearFaultRequested(), S.ClearFaultDone({"ok": True}),
          S.ClearFaultFailed("arm_moving", "m", {})]


@pytest.mark.parametrize("phase", list(Phase))
def test_every_event_in_every_phase(phase):
    s0 = replace(MOVING if phase in S.MOVING else BASE, phase=phase)
    for e in EVENTS:
        before = copy.deepcopy(s0)
        tr = S.transition(s0, e)
        assert s0 == before and isinstance(tr.state.phase, Phase)
        if phase is Phase.EXECUTING and tr.state.phase is Phase.STOPPING:
            # into stopping from executing: the user's STOP (the stop call is the caller's) or a safety stop
            assert isinstance(e, S.StopPressed) or any(isinstance(x, S.SafetyStop) for x in tr.effects)
        if phase in S.MOVING:  # the motion is left only by its end, or by the service lost
            assert tr.state.phase in S.MOVING or tr.state.phase is Phase.FINISHED
    with pytest.raises(TypeError):
        S.transition(s0, "stop")


def test_the_fault_in_words_its_clear_and_the_notice():
    s = S.transition(replace(BASE, phase=Phase.PREVIEW, gen=3, plan={"plan_id": "p1"}), S.ArmReported("arm0", FAULT)).state
    assert s.plan is None and s.gen == 4  # the preview's plan starts where the arm no longer is
    v = S.view(s)["fault"]
    assert v["arm_id"] == "arm0" and v["text"] == fault_text(FAULT) and v["details"] == FAULT["reason"]
    assert v["facts"][0] == ["reason", "setpoint_rejected"] and ["joint", "6"] in v["facts"] and v["clearing"] is None
    assert "holding where it stands" in v["text"] and "paused" in v["text"]
    tr = S.transition(s, S.ClearFaultRequested())
    assert tr.effects == (S.ClearFault("arm0"),) and S.view(tr.state)["fault"]["clearing"] == {"status": "clearing"}
    refused = S.transition(tr.state, S.ClearFaultFailed("arm_moving", "still stopping", {"max_qd_rad_s": 0.2})).state
    c = S.view(refused)["fault"]["clearing"]
    assert c["status"] == "refused" and c["code"] == "arm_moving" and c["text"] == reason_text("arm_moving")
    assert c["details"] == "still stopping" and c["facts"][1] == ["max qd", "11.5°/s"] and c["facts"][0] == ["reason", "arm_moving"]
    again = S.transition(refused, S.ClearFaultRequested())
    assert again.effects == (S.ClearFault("arm0"),)  # a refused clear may be asked again
    done = S.transition(again.state, S.ClearFaultDone({"ok": True, "cleared": FAULT})).state
    assert done.arm_fault is None and done.clearing is None and S.view(done)["fault"] is None
    assert S.view(done)["notice"]["heading"] == "The fault is cleared" and "where it stands" in done.notice["text"]
    assert S.transition(done, S.Select("a")).state.notice is None  # the notice goes with the next task
    # the abort's outcome stays on the fault screen: it says what was stopped
    ended = S.transition(replace(MOVING, arm_fault=FAULT),
                         S.ServiceEvent({"execution_id": "e1", "event": "aborted", "reason": "arm_fault"})).state
    assert S.view(ended)["result"]["heading"] == "Stopped for safety" and S.view(ended)["fault"]["text"]
    # a controller that gives no facts
    assert S.view(S.transition(BASE, S.ArmReported("arm0", {})).state)["fault"]["text"].startswith("The arm reported a fault")
