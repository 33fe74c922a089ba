"""The UI app without a browser or zenoh: plain words, preview geometry, the heartbeat watchdog,
STOP not queueing behind a plan, and the same-origin guard. A fake client stands in for the service."""

from __future__ import annotations

import json
import threading
import time

import numpy as np
import pytest

from clients.client import ServiceError
from clients.ui import preview as PV
from clients.ui.app import Backend, allowed_hosts, create_app
from clients.ui.words import fault_text, reason_text, step_text, thing
from core.arm import HOME
from service.config import Keys
from harness.procs import wait_for

FAULT = {"code": "setpoint_rejected", "check": "jump", "joint": 6, "reason": "joint6 jumps 0.3000 rad from the current "
         "reference (allowed 0.0189)", "seq": 10000170, "execution_id": "gap-test", "mode_before": "stopping"}
CATALOG = [{"id": "a", "title": "Task A", "table1_no": 1}, {"id": "b", "title": "Task B", "table1_no": 2}]


class FakeSession:
    """The client's zenoh session, as far as the backend uses it: subscribers, fed by ``put``."""

    def __init__(self):
        self.subs: dict[str, object] = {}

    def declare_subscriber(self, key, callback):
        self.subs[key] = callback

    def put(self, key: str, doc: dict) -> None:
        class Sample:
            class payload:
                @staticmethod
                def to_bytes():
                    return json.dumps(doc).encode()
        self.subs[key](Sample())


class FakeClient:
    def __init__(self, plan_gate: threading.Event | None = None):
        self.keys = Keys("xarm6")
        self.session = FakeSession()
        self.clears: list[str] = []
        self.clear_refusal: ServiceError | None = None
        self.stops: list[str] = []
        self.plan_gate = plan_gate
        self.plans_done = 0
        self.listeners = []
        self.q = list(HOME)

    def subscribe_status(self, cb):
        self.listeners.append(cb)

    def status(self, timeout=1.0):
        return {"state": "following" if self.stops == [] else "idle",
                "arm": {"alive": True, "state_age_ms": 4.0, "q": self.q}}

    def plan(self, req, timeout=None):
        if self.plan_gate is not None:
            self.plan_gate.wait(10)
        self.plans_done += 1
        if req.get("adl") == "b":
            raise ServiceError("collision", "lift: every IK solution collides: phone - head (-47 mm clearance)",
                               {"ok": False, "error": {"code": "collision", "message": "x",  # the facts goals.py sends
                                                       "detail": {"pairs": ["phone - head (-47 mm clearance)"], "bodies": ["phone", "head"],
                                                                  "clearance_mm": -47.0}}})
        return {"ok": True, "plan_id": "p1", "duration_s": 1.0, "segments": [{"label": "approach cup_on_table"}], "min_clearance_m": 0.02}

    def fetch(self, plan_id, timeout=None):
        q = np.linspace(HOME, np.array(HOME) + 0.3, 50)
        return {"plan_id": plan_id, "dt": 0.004, "q": q.tolist(), "scene": "table"}

    def execute(self, plan_id, connect=True, timeout=5):
        class Ex:
            execution_id, reply = "e1", {"duration_s": 1.0}
        return Ex()

    def events(self, eid):
        return []

    def stop(self, reason=None, timeout=2.0):
        self.stops.append(reason)
        return {"ok": True, "state": "stopping"}

    def clear_fault(self, arm_id="arm0", timeout=2.0):
        self.clears.append(arm_id)
        if self.clear_refusal is not None:
            raise self.clear_refusal
        return {"ok": True, "arm_id": arm_id, "mode": "idle", "q": self.q, "cleared": FAULT}

    def close(self):
        pass


def make(fake, **kw) -> Backend:
    return Backend(client_factory=lambda: fake, catalog=CATALOG, poll_s=0.05, **kw)


def test_plain_words():
    assert thing("hand_right") == "your right hand"
    assert thing("face") == "your face"
    assert thing("link5") == "the arm"
    assert thing("armrest_left") == "the left armrest"
    assert thing("bottle_on_floor") == "the bottle on the floor"
    assert reason_text("collision", {"bodies": ["spoon", "face"]}) == "The spoon would come too close to your face."
    assert reason_text("collision", {"bodies": ["link5", "hand_right"]}) == "The arm would come too close to your right hand."
    assert reason_text("collision", {"bodies": ["hand_right", "link3"]}) == "The arm would come too close to your right hand."
    assert reason_text("collision", {"bodies": ["link2", "link5"]}) == "The arm would hit itself."
    # the words come from the facts, never from the message: no pair, the general sentence
    general = "The arm would come too close to you, the wheelchair or something nearby."
    assert reason_text("collision", {}) == reason_text("collision", {"pairs": ["phone - head (-47 mm)"]}) == general
    for code in ("unreachable", "torque_limit", "no_path", "payload_limit", "joint_limits", "something_new"):
        t = reason_text(code)
        assert t and "_" not in t and t.endswith(".")
    assert step_text("bring to the user's hand") == "Bring it to your hand"


def test_a_real_collision_is_worded_from_the_planners_closest_pair():
    """A joint goal with the gripper in the user's torso: the refusal's facts name the pair that
    checking that configuration alone names, and the words name that body."""
    from planner.api import Planner

    planner = Planner()
    q = [2.0, -0.5, -1.0, 0.0, 1.5, 0.0]
    rep = planner.check(q)
    assert rep["collision"] and rep["closest"] == ["gripper", "torso"]
    res = planner.plan(goal_joints=q)
    assert not res.ok and res.error["code"] == "collision" and res.error["detail"]["bodies"] == rep["closest"]
    assert reason_text("collision", res.error["detail"]) == "The arm would come too close to your body."


def test_preview_geometry_in_the_wheelchair_frame():
    q = np.linspace(HOME, np.array(HOME) + [0.5, 0.2, 0.1, 0, 0, 0], 200)
    pv = PV.build_preview({"q": q.tolist(), "dt": 0.004, "scene": "table"}, {"plan_id": "x", "duration_s": 0.8}, "T")
    assert pv["scene"] == "table" and pv["duration_s"] == 0.8
    for view in ("top", "side"):
        v = pv["views"][view]
        x, y, w, h = v["bounds"]
        pts = np.array(v["path"])
        assert len(pts) >= 100 and w > 0 and h > 0
        assert np.all(pts[:, 0] >= x) and np.all(pts[:, 0] <= x + w) and np.all(pts[:, 1] >= y) and np.all(pts[:, 1] <= y + h)
        kinds = {s["kind"] for s in v["shapes"]}
        assert {"wheelchair", "user", "environment"} <= kinds
    # the TCP path matches the kinematics, mapped by the scene's mount
    P = PV.tcp_points("table", q[[0]])[0]
    assert pv["views"]["top"]["path"][0] == pytest.approx([-P[1], -P[0]], abs=1e-3)
    assert pv["views"]["side"]["path"][0] == pytest.approx([P[0], -P[2]], abs=1e-3)
    # the user's seat is at the wheelchair origin and the arm is mounted on the right (y < 0 -> u > 0 in the top view)
    assert pv["views"]["top"]["arm_start"][0][0] > 0


def test_hull_and_outline_of_a_rotated_box():
    body = {"shape": "box", "size": [2, 1, 1], "pose": {"position": [0, 0, 0], "quaternion_wxyz": [np.cos(np.pi / 8), 0, 0, np.sin(np.pi / 8)]}}
    poly = PV.outline(body, "top")
    assert len(poly) == 4  # a rotated rectangle seen from above
    cyl = {"shape": "cylinder", "size": [0.1, 0.4], "pose": {"position": [0, 0, 0.5], "quaternion_wxyz": [1, 0, 0, 0]}}
    side = PV.outline(cyl, "side")
    assert np.ptp(side[:, 1]) == pytest.approx(0.4, abs=1e-6) and np.ptp(side[:, 0]) == pytest.approx(0.2, abs=1e-2)


def test_feasibility_ordering_and_reasons():
    b = make(FakeClient())
    b.start()
    try:
        wait_for(lambda: b.snapshot()["checking"] == 0, 10, "feasibility")
        adls = b.snapshot()["adls"]
        assert [a["status"] for a in adls] == ["feasible", "infeasible"]
        assert adls[1]["reason_text"] == "The phone would come too close to your head."
    finally:
        b.close()


def _to_executing(b: Backend):
    wait_for(lambda: b.snapshot()["checking"] == 0, 10, "feasibility")
    b.page_opened()
    assert b.select("a")["ok"]
    wait_for(lambda: b.snapshot()["phase"] == "preview", 10, "preview")
    assert b.execute("p1")["ok"]
    assert b.snapshot()["phase"] == "executing"


def test_heartbeat_lost_during_motion_stops_the_arm():
    fake = FakeClient()
    b = make(fake, heartbeat_s=0.3)
    b.start()
    try:
        _to_executing(b)
        # no heartbeats from the page from now on
        wait_for(lambda: fake.stops, 5, "stop after the heartbeat timeout")
        assert "heartbeat" in fake.stops[0] and fake.stops[0].startswith("ui safety stop")
        assert b.snapshot()["phase"] in ("stopping", "finished")
    finally:
        b.close()


def test_heartbeats_keep_the_motion_going_and_closing_the_page_stops_it():
    fake = FakeClient()
    b = make(fake, heartbeat_s=0.3)
    b.start()
    try:
        _to_executing(b)
        for _ in range(15):
            b.heartbeat()
            time.sleep(0.05)
        assert fake.stops == []
        b.page_closed()
        wait_for(lambda: fake.stops, 5, "stop when the page closes")
        assert "closed" in fake.stops[0]
    finally:
        b.close()


@pytest.mark.filterwarnings("ignore::DeprecationWarning")
def test_stop_does_not_queue_behind_a_plan_and_other_origins_are_refused():
    from starlette.testclient import TestClient

    gate = threading.Event()
    fake = FakeClient(plan_gate=gate)
    b = make(fake)
    app = create_app(b, token="secret-t0ken", hosts=allowed_hosts(extra=["testserver"]))
    try:
        with TestClient(app, headers={"X-ADL-UI-Token": "secret-t0ken"}) as http:
            # a plan request is blocked inside the "service" (the feasibility pass and the select below)
            r = http.post("/api/select", json={"adl": "a"})
            assert r.status_code in (200, 409)
            reply = http.post("/api/stop", json={})
            assert reply.status_code == 200 and reply.json()["state"] == "stopping"
            assert fake.stops and fake.plans_done == 0, "STOP answered while the plan was still blocked"
            bad = http.post("/api/stop", json={}, headers={"Origin": "http://evil.example"})
            assert bad.status_code == 403
            assert http.post("/api/execute", json={"plan_id": "p1"}, headers={"Origin": "http://evil.example"}).status_code == 403
            gate.set()
            assert http.get("/").status_code == 200 and "STOP" in http.get("/").text
            assert http.get("/static/app.js").status_code == 200
    finally:
        gate.set()
        b.close()


@pytest.mark.filterwarnings("ignore::DeprecationWarning")
def test_foreign_host_and_missing_token_are_refused_stop_needs_no_token():
    from starlette.testclient import TestClient
    from starlette.websockets import WebSocketDisconnect

    fake = FakeClient()
    b = make(fake)
    app = create_app(b, token="secret-t0ken", hosts=allowed_hosts(extra=["testserver"]))
    try:
        with TestClient(app) as http:
            tok = {"X-ADL-UI-Token": "secret-t0ken"}
            # DNS rebinding: evil.example resolving to 127.0.0.1 sends its own name as Host
            for path in ("/", "/api/state", "/static/app.js"):
                assert http.get(path, headers={**tok, "Host": "evil.example"}).status_code == 403
            assert http.post("/api/stop", json={}, headers={"Host": "evil.example:8765"}).status_code == 403
            assert http.post("/api/select", json={"adl": "a"}, headers={**tok, "Host": "evil.example"}).status_code == 403
            assert http.post("/api/clear_fault", json={}, headers={**tok, "Host": "evil.example"}).status_code == 403
            # no token, or a wrong one: every state-changing call and the websocket are refused
            for path, doc in (("/api/select", {"adl": "a"}), ("/api/execute", {"plan_id": "p"}), ("/api/back", {}),
                              ("/api/clear_fault", {})):
                assert http.post(path, json=doc).status_code == 403
                assert http.post(path, json=doc, headers={"X-ADL-UI-Token": "guess"}).status_code == 403
            assert http.get("/").status_code == 403
            with pytest.raises(WebSocketDisconnect):
                with http.websocket_connect("/ws") as ws:
                    ws.receive_text()
            # the loopback names work; opening the page with the token sets the cookie the page then uses
            for host in ("127.0.0.1:8765", "localhost:8765", "[::1]:8765"):
                assert http.get("/?token=secret-t0ken", headers={"Host": host}).status_code == 200
            r = http.get("/?token=secret-t0ken")
            assert r.status_code == 200 and "adl_ui_token" in r.headers["set-cookie"].lower()
            assert "samesite=strict" in r.headers["set-cookie"].lower()
            assert http.post("/api/back", json={}).status_code == 200  # the cookie
            with http.websocket_connect("/ws") as ws:
                assert json.loads(ws.receive_text())["type"] == "state"
            # a stale cookie of an earlier launch does not hide the new URL's token
            http.cookies.clear()
            http.cookies.set("adl_ui_token_80", "an-earlier-launch")
            assert http.get("/").status_code == 403
            assert http.get("/?token=secret-t0ken").status_code == 200
            # STOP: one press, no token needed, never refused to a page of this host
            http.cookies.clear()
            assert http.post("/api/stop", json={}).status_code == 200 and fake.stops
    finally:
        b.close()


def _arm_state(fake: FakeClient, mode: str, fault: dict | None = None) -> None:
    doc = {"arm_id": "arm0", "seq": 1, "q": fake.q, "qd": [0.0] * 6, "mode": mode, **({"fault": fault} if fault else {})}
    fake.session.put(fake.keys.state, doc)


@pytest.mark.filterwarnings("ignore::DeprecationWarning")
def test_an_arm_fault_is_shown_in_words_and_cleared_through_the_route():
    """The arm state's latched fault -> the fault screen (plain words, the facts for a helper); the
    route clears it with the token only, a refusal comes back in words and leaves the fault shown,
    and the cleared arm's reply returns the page to the task list."""
    from starlette.testclient import TestClient

    fake = FakeClient()
    b = make(fake)
    app = create_app(b, token="secret-t0ken", hosts=allowed_hosts(extra=["testserver"]))
    try:
        with TestClient(app, headers={"X-ADL-UI-Token": "secret-t0ken"}) as http:
            wait_for(lambda: fake.session.subs, 5, "the arm state subscription")
            r = http.post("/api/clear_fault", json={})
            assert r.status_code == 409 and r.json()["error"]["code"] == "arm_not_in_fault" and fake.clears == []
            _arm_state(fake, "fault", FAULT)
            _arm_state(fake, "fault", FAULT)  # the same fault in the next state: no new event
            v = b.snapshot()
            assert v["phase"] == "fault" and v["fault"]["arm_id"] == "arm0"
            assert v["fault"]["text"] == fault_text(FAULT) and "_" not in v["fault"]["text"]
            assert ["check", "jump"] in v["fault"]["facts"] and ["joint", "6"] in v["fault"]["facts"]
            assert v["fault"]["details"] == FAULT["reason"]
            assert http.post("/api/select", json={"adl": "a"}).json()["error"]["code"] == "arm_fault"
            # no token: refused, nothing sent to the arm
            assert http.post("/api/clear_fault", json={}, headers={"X-ADL-UI-Token": "guess"}).status_code == 403
            assert fake.clears == []
            # the arm refuses (still braking): the refusal in words, the fault still shown
            fake.clear_refusal = ServiceError("arm_moving", "the arm is still stopping after its fault (0.200 rad/s)", {
                "ok": False, "error": {"code": "arm_moving", "message": "m", "detail": {"max_qd_rad_s": 0.2, "tolerance_rad_s": 0.05}}})
            r = http.post("/api/clear_fault", json={})
            assert r.status_code == 409 and r.json()["error"]["code"] == "arm_moving"
            assert r.json()["error"]["message"] == reason_text("arm_moving")
            v = b.snapshot()
            assert v["phase"] == "fault" and v["fault"]["clearing"]["status"] == "refused"
            assert v["fault"]["clearing"]["text"] == reason_text("arm_moving") and fake.clears == ["arm0"]
            # at rest: cleared
            fake.clear_refusal = None
            r = http.post("/api/clear_fault", json={})
            assert r.status_code == 200 and r.json()["cleared"] == FAULT and fake.clears == ["arm0", "arm0"]
            v = b.snapshot()
            assert v["phase"] == "choose" and v["fault"] is None and v["notice"]["heading"] == "The fault is cleared"
            _arm_state(fake, "idle")
            assert b.snapshot()["phase"] == "choose"
            # a fault cleared elsewhere (the CLI) ends the fault screen too
            _arm_state(fake, "fault", FAULT)
            assert b.snapshot()["phase"] == "fault"
            _arm_state(fake, "idle")
            assert b.snapshot()["phase"] == "choose" and fake.clears == ["arm0", "arm0"]
    finally:
        b.close()
