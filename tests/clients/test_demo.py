"""What `make demo` executes and what it only shows (issues 16 and 17), its report's words, and how
it says which way the planner went. The catalog and the plans are the real ones; the whole demo
run (about 110 s of real-time motion) is measured by hand, not here."""

import numpy as np

from clients.demo import (DEMO_ORDER, DEMO_REQUESTS, DEMO_STOPPED, PLANNED_ONLY, AdlOutcome, _plan_adl, _route, demo_doc,
                          run_tasks, write_report)
from planner.adl_catalog import ADL_TASKS, EXTRA_TASKS, PAPER_FEASIBLE, get_task
from tests.planner.test_constrained_path import ahead  # noqa: F401 - fixture: the oven whose swing needs a turn


def test_the_demo_executes_every_paper_adl_and_issue_16s_and_plans_the_rest_only():
    """door, feed, phone and hold_heavy (at 2 kg) execute, as does every ADL the paper achieved; only
    the kinematics-only ones (which carry their caveat) and the drawer beside Table 1 are planned
    without executing; every Table 1 ADL is in exactly one of the two."""
    ids = {t.id for t in ADL_TASKS}
    assert set(DEMO_ORDER) | set(PLANNED_ONLY) == ids | {"drawer_open"}
    assert not set(DEMO_ORDER) & set(PLANNED_ONLY) and len(DEMO_ORDER) == len(set(DEMO_ORDER))
    assert {"door_open", "feed", "phone_ear", "hold_heavy"} <= set(DEMO_ORDER)
    assert {t.id for t in ADL_TASKS if t.paper_verdict == PAPER_FEASIBLE} <= set(DEMO_ORDER)
    assert DEMO_REQUESTS["hold_heavy"] == {"payload_kg": 2.0}
    for adl in PLANNED_ONLY:
        task = get_task(adl)
        assert task.caveat or task in EXTRA_TASKS, adl


def test_the_report_says_plainly_what_was_not_executed_the_load_and_the_planners_choices(tmp_path):
    outs = [AdlOutcome("hold_medicine", 4, "Holding medicine", "not achieved", True, "ok", duration_s=5.1,
                       caveat="kinematics only: ...", not_executed=PLANNED_ONLY["hold_medicine"]),
            AdlOutcome("door_open", 6, "Opening/closing an oven/refrigerator", "achieved", True, "ok", duration_s=15.7,
                       executed="done", route="open the oven door 70 deg: grasp turn +0..+12 deg"),
            AdlOutcome("hold_heavy", 10, "Holding objects (up to 10 lbs)", "not achieved", True, "ok", duration_s=7.9,
                       executed="done", payload_kg=2.0)]
    text = write_report(tmp_path, outs).read_text()
    row = next(line for line in text.splitlines() if line.startswith("| 4 | hold_medicine"))
    assert "planned only" in row
    assert "Planned and verified from HOME, not executed" in text and PLANNED_ONLY["hold_medicine"] in text
    assert "2 kg load" in text and "payload_limit" in text
    assert "grasp turn +0..+12 deg" in text


def test_the_demo_line_names_the_turn_the_planner_let_the_grasp_take(ahead):
    """From a real plan whose swing needed the grasp to turn about the handle (the oven further ahead)."""
    *_, res = ahead
    route = _route(res.to_dict())
    assert "open the oven door 70 deg: grasp turn" in route and "close the oven door: grasp turn" in route


def test_a_free_move_that_ends_in_another_goal_candidate_is_named():
    doc = {"segments": [{"label": "move in front of the oven handle", "goal_candidate": 1, "n_goal_candidates": 6},
                        {"label": "grasp the oven handle"}]}
    assert _route(doc) == "move in front of the oven handle: goal candidate 2 of 6"
    assert _route({"segments": [{"label": "x", "goal_candidate": 0, "n_goal_candidates": 3}]}) == ""
    assert _route({}) == ""


def test_the_drawer_row_does_not_claim_the_papers_verdict(tmp_path):
    from clients.demo import NOT_IN_TABLE_1

    o = AdlOutcome("drawer_open", 6, "Opening/closing a drawer", NOT_IN_TABLE_1, True, "ok", duration_s=6.6,
                   not_executed=PLANNED_ONLY["drawer_open"])
    row = next(line for line in write_report(tmp_path, [o]).read_text().splitlines() if line.startswith("| 6 | drawer_open"))
    assert "| not in Table 1 |" in row and "achieved" not in row


# -- an arm fault during the demo (a faked abort at the execute step; no real stall needed) ----------------

class _Task:
    def __init__(self, adl):
        self.id = adl


class _Execution:
    def __init__(self, final):
        self.final = final

    def wait(self, timeout):
        return self.final


class _Client:
    """The demo's view of the service: plans (recorded, ``start`` or not), executions whose final event is
    scripted per ADL (the first execution of ``faults`` ADLs ends ``aborted`` by ``arm_fault``), clear-fault."""

    def __init__(self, faults=(), reason="arm_fault"):
        self.faults, self.reason, self.plans, self.executed, self.cleared = set(faults), reason, [], [], []
        self._adl_of = {}

    def plan(self, req, timeout=None):
        self.plans.append(req)
        pid = f"{req['adl']}-{len(self.plans)}"
        self._adl_of[pid] = req["adl"]
        return {"plan_id": pid, "duration_s": 1.0, "peak_torque_nm": [1.0] * 6, "energy_j": 1.0,
                "min_clearance_m": 0.05, "segments": []}

    def fetch(self, plan_id, timeout=None):
        return {"q": [[0.0] * 6, [0.1] * 6]}

    def execute(self, plan_id, connect=True, timeout=None):
        adl = self._adl_of[plan_id]
        self.executed.append(adl)
        if adl in self.faults:
            self.faults.discard(adl)
            return _Execution({"event": "aborted", "reason": self.reason, "message": "the execution was aborted"})
        return _Execution({"event": "done", "max_tracking_error_rad": 0.001})

    def clear_fault(self, arm_id):
        self.cleared.append(arm_id)
        return {"ok": True, "arm_id": arm_id, "mode": "idle"}


class _Listener:
    """The arm's state as the demo reads it: in fault (``FAULT``) from the first scripted abort until cleared."""

    FAULT = {"code": "setpoint_rejected", "check": "jump", "joint": 2,
             "reason": "joint2 jumps 0.0300 rad from the current reference (allowed 0.0120)"}

    def __init__(self, client):
        self.client = client

    def q(self):
        return np.full(6, 0.1)

    def wait_at_rest(self, timeout=5.0, tol=1e-3):
        return True

    def fault(self):
        aborted = [a for a in self.client.executed if a in self.client.scripted]
        return self.FAULT if len(aborted) > len(self.client.cleared) else None

    def arm_id(self):
        return "arm0"


class _Ahead:
    """What PlanAhead gives: each ADL planned (from where the previous one ends)."""

    def __init__(self, client, adls):
        self.items = []
        for adl in adls:
            o = AdlOutcome(adl, 1, adl, PAPER_FEASIBLE, False, "")
            plan = _plan_adl(client, adl, 1, o, start=[0.0] * 6)
            self.items.append((_Task(adl), o, plan, client.fetch(o.plan_id), None))

    def next(self):
        return self.items.pop(0)


def _run(faults, adls=("ground_pick", "door_open", "feed", "phone_ear"), reason="arm_fault"):
    from planner.kinematics import Kinematics

    client, said = _Client(faults, reason), []
    client.scripted = set(faults)
    ahead = _Ahead(client, adls)
    outcomes, trajectories = [], {}
    stopped = run_tasks(client, _Listener(client), ahead, len(adls), 1, said.append, Kinematics(), outcomes, trajectories)
    return client, said, {o.id: o for o in outcomes}, stopped


def test_an_arm_fault_is_said_cleared_once_and_the_demo_goes_on_from_where_the_arm_is():
    client, said, out, stopped = _run(faults={"door_open"})
    assert stopped is None and client.cleared == ["arm0"]
    line = next(s for s in said if s.startswith("door_open:"))
    assert "aborted by an arm fault" in line and _Listener.FAULT["reason"] in line
    assert out["door_open"].executed == "aborted" and out["door_open"].arm_fault
    assert _Listener.FAULT["reason"] in out["door_open"].detail and "cleared" in out["door_open"].detail
    # the faulted ADL is not retried; the next one is planned again from the arm (no ``start``), then executed
    assert client.executed == ["ground_pick", "door_open", "feed", "phone_ear"]
    feed_plans = [p for p in client.plans if p["adl"] == "feed"]
    assert len(feed_plans) == 2 and "start" in feed_plans[0] and "start" not in feed_plans[1]
    assert all("start" in p for p in client.plans if p["adl"] == "phone_ear")
    assert [out[a].executed for a in ("ground_pick", "feed", "phone_ear")] == ["done"] * 3


def test_a_second_arm_fault_stops_the_demo_with_a_clear_error_and_exit_2(tmp_path, monkeypatch, capsys):
    client, said, out, stopped = _run(faults={"ground_pick", "feed"})
    assert client.cleared == ["arm0"]  # the first one only
    assert stopped is not None and stopped.code == "arm_fault"
    assert "second arm fault, during feed" in stopped.message and "during ground_pick" in stopped.message
    assert stopped.detail["adl"] == "feed" and stopped.detail["fix"]
    assert client.executed == ["ground_pick", "door_open", "feed"]  # phone_ear never started
    assert out["phone_ear"].executed == DEMO_STOPPED and "second arm fault" in out["phone_ear"].detail
    assert any(s.startswith("feed: the arm faulted again") for s in said)

    report = write_report(tmp_path, list(out.values()))
    text = report.read_text()
    assert "Arm faults" in text and _Listener.FAULT["reason"] in text
    doc = demo_doc("tcp/127.0.0.1:7447", list(out.values()), ["ground_pick", "feed"], report, stopped)
    assert doc["ok"] is False and doc["error"]["code"] == "arm_fault" and str(report) in doc["error"]["message"]

    import clients.demo as demo
    from clients.cli import main

    monkeypatch.setattr(demo, "run_demo", lambda *a, **k: doc)
    assert main(["demo", "--out", str(tmp_path)]) == 2
    err = capsys.readouterr().err
    assert "error: arm_fault: a second arm fault, during feed" in err and "fix: read sim-arm.log" in err


def test_a_stall_abort_that_leaves_the_arm_in_fault_is_an_arm_fault_not_a_retry():
    """The service's heartbeat abort (a long stall), then the arm refused the stop streamed to it: in fault."""
    client, said, out, stopped = _run(faults={"door_open"}, reason="arm_heartbeat_lost")
    assert stopped is None and client.cleared == ["arm0"] and out["door_open"].arm_fault
    assert client.executed == ["ground_pick", "door_open", "feed", "phone_ear"]
    assert out["door_open"].ok  # planned fine: not reported infeasible
