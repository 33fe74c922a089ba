"""An arm controller's state is input: a fake arm (a raw zenoh publisher) sends bad states.

Each bad state is dropped and counted (``service/status`` -> ``arm_states_invalid``), never used as a
heartbeat or a start; ``execute`` and a plan without ``start`` answer ``arm_state_invalid`` naming the
field; every reply stays valid JSON. A stale arm state: ``arm_state_stale`` for a plan without ``start``
unless the request allows HOME (``allow_home_start``).
"""

from __future__ import annotations

import json
import threading
import time

import pytest
import zenoh

from clients.client import ServiceError
from harness.procs import free_port, ready_client, service
from service.config import Keys, client_config

pytestmark = pytest.mark.e2e
KEYS = Keys()
Q = [0.1, -0.2, -0.3, 0.0, 0.4, 0.0]


class FakeArm:
    """Holds ``alive/arm/<id>`` and publishes ``make(k)`` (a dict, or raw bytes) every 4 ms on its state key."""

    def __init__(self, port: int, make, arm_id: str = "fake", key: str | None = None):
        self.session = zenoh.open(client_config(connect=f"tcp/127.0.0.1:{port}"))
        self.token = self.session.liveliness().declare_token(KEYS.alive_arm(arm_id))
        self.pub = self.session.declare_publisher(key or KEYS.arm_state(arm_id))
        self.make, self.sent, self.running = make, 0, threading.Event()
        self.running.set()
        self.thread = threading.Thread(target=self._run, daemon=True)
        self.thread.start()

    def _run(self):
        k = 0
        while self.running.is_set():
            doc = self.make(k)
            if doc is not None:
                self.pub.put(doc if isinstance(doc, bytes) else json.dumps(doc))  # NaN/Infinity literals on purpose
                self.sent += 1
            k += 1
            time.sleep(0.004)

    def close(self):
        self.running.clear()
        self.thread.join(2)
        self.token.undeclare()
        self.pub.undeclare()
        self.session.close()


def state(k: int, arm_id: str = "fake", **over) -> dict:
    return {"arm_id": arm_id, "seq": k, "t": k * 0.004, "q": list(Q), "qd": [0.0] * 6, "setpoint_seq": -1,
            "mode": "idle", **over}


@pytest.fixture(scope="module")
def svc(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("arm_states")
    port = free_port()
    with service(tmp, port):
        c = ready_client(port, arm=False)
        yield c, port
        c.close()


def _wait_arm(c, arm_id: str, present: bool = True, timeout: float = 5.0):
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        if (arm_id in [a["arm_id"] for a in c.status()["arms"]]) == present:
            return
        time.sleep(0.05)
    raise AssertionError(f"arm {arm_id} {'never appeared' if present else 'still present'}: {c.status()['arms']}")


BAD = {
    "q_nan": (lambda k: state(k, q=[float("nan")] + Q[1:]), "q"),
    "q_inf": (lambda k: state(k, q=Q[:5] + [float("inf")]), "q"),
    "q_3_joints": (lambda k: state(k, q=Q[:3]), "q"),
    "qd_nan": (lambda k: state(k, qd=[0.0] * 5 + [float("nan")]), "qd"),
    "qd_missing": (lambda k: {key: v for key, v in state(k).items() if key != "qd"}, "qd"),
    "mode_unknown": (lambda k: state(k, mode="dancing"), "mode"),
    "seq_not_increasing": (lambda k: state(0), "seq"),
    "seq_not_an_integer": (lambda k: state(k, seq=float(k) + 0.5), "seq"),
    "arm_id_of_another_arm": (lambda k: state(k, arm_id="other"), "arm_id"),
    "not_json": (lambda k: b"\xff{", "(document)"),
}


@pytest.mark.parametrize("case", sorted(BAD))
def test_a_bad_arm_state_is_dropped_counted_and_refused_by_name(svc, case):
    c, port = svc
    make, fld = BAD[case]
    before = c.status()["arm_states_invalid"]["count"]
    arm = FakeArm(port, make)
    try:
        _wait_arm(c, "fake")
        time.sleep(0.2)
        plan = c.plan({"joints": [0.2, -0.2, -0.3, 0.0, 0.4, 0.0], "start": Q})
        with pytest.raises(ServiceError) as e:
            c.execute(plan["plan_id"])
        err = e.value.doc["error"]
        assert err["code"] == "arm_state_invalid" and err["detail"]["field"] == fld, err
        assert err["detail"]["arm_id"] == "fake"
        with pytest.raises(ServiceError) as e:  # nor is it a start for a plan
            c.plan({"joints": [0.2, -0.2, -0.3, 0.0, 0.4, 0.0]})
        assert e.value.code == "arm_state_invalid"
        st = c.status()  # still answers, valid JSON (the client parses it), and counts
        inv = st["arm_states_invalid"]
        assert inv["count"] - before >= (arm.sent - 1 if case == "seq_not_increasing" else arm.sent) * 0.5
        assert inv["last"]["field"] == fld and inv["last"]["arm_id"] == "fake"
        view = next(a for a in st["arms"] if a["arm_id"] == "fake")
        assert view["last_invalid"]["field"] == fld
        if case != "seq_not_increasing":
            assert view["q"] is None and view["state_age_ms"] is None  # never taken as a state
    finally:
        arm.close()
    _wait_arm(c, "fake", present=False)


def test_invalid_states_during_an_execution_abort_it_and_never_keep_it_alive(svc):
    c, port = svc
    mode = {"bad": False}
    arm = FakeArm(port, lambda k: state(k, q=[float("nan")] * 6) if mode["bad"] else state(k))
    try:
        _wait_arm(c, "fake")
        time.sleep(0.1)
        plan = c.plan({"joints": [1.0, -0.2, -0.3, 0.0, 0.4, 0.0]})  # from the fake arm's joints, ~3 s
        ex = c.execute(plan["plan_id"])
        time.sleep(0.3)
        mode["bad"] = True
        t_bad = time.monotonic()
        ev = ex.wait(5)
        assert ev["event"] == "aborted" and ev["reason"] == "arm_state_invalid" and ev["field"] == "q", ev
        print(f"\naborted {(ev['_recv'] - t_bad) * 1e3:.0f} ms after the arm's states turned invalid")
        assert ev["t"] < plan["duration_s"]  # cut short by the heartbeat, not run to the plan's end
    finally:
        arm.close()
    _wait_arm(c, "fake", present=False)


def test_a_state_on_the_legacy_key_or_under_a_wrong_key_counts_as_invalid(svc):
    c, port = svc
    before = c.status()["arm_states_invalid"]["count"]
    s = zenoh.open(client_config(connect=f"tcp/127.0.0.1:{port}"))
    try:
        for k in range(20):
            s.put("adl/xarm6/state", json.dumps(state(k)))  # no arm id in the key
            s.put("adl/xarm6/state/a/b", json.dumps(state(k)))
            time.sleep(0.004)
        time.sleep(0.2)
        inv = c.status()["arm_states_invalid"]
        assert inv["count"] - before >= 20 and inv["last"]["field"] == "key"
    finally:
        s.close()


def test_valid_fake_arm_is_a_plan_start_and_a_stale_one_needs_permission_for_home(svc):
    c, port = svc
    live = {"on": True}
    arm = FakeArm(port, lambda k: state(k) if live["on"] else None)
    try:
        _wait_arm(c, "fake")
        time.sleep(0.1)
        plan = c.plan({"joints": [0.2, -0.2, -0.3, 0.0, 0.4, 0.0]})
        assert plan["start_source"] == "arm"
        assert c.fetch(plan["plan_id"])["q"][0] == pytest.approx(Q, abs=1e-9)
        live["on"] = False  # the token stays, the states stop: stale
        time.sleep(0.2)
        with pytest.raises(ServiceError) as e:
            c.plan({"joints": [0.25, -0.2, -0.3, 0.0, 0.4, 0.0]})
        assert e.value.code == "arm_state_stale" and "allow_home_start" in e.value.message
        assert e.value.doc["error"]["detail"]["state_age_ms"] > 40
        home = c.plan({"joints": [0.25, -0.2, -0.3, 0.0, 0.4, 0.0], "allow_home_start": True})
        assert home["start_source"] == "home"
        given = c.plan({"joints": [0.25, -0.2, -0.3, 0.0, 0.4, 0.0], "start": Q})
        assert given["start_source"] == "request"
        with pytest.raises(ServiceError) as e:
            c.execute(given["plan_id"])
        assert e.value.code == "arm_state_stale"
    finally:
        arm.close()
    _wait_arm(c, "fake", present=False)
    assert c.plan({"joints": [0.3, -0.2, -0.3, 0.0, 0.4, 0.0]})["start_source"] == "home"  # no arm connected
    with pytest.raises(ServiceError) as e:  # a named arm that is not there is not HOME
        c.plan({"joints": [0.3, -0.2, -0.3, 0.0, 0.4, 0.0], "arm_id": "fake"})
    assert e.value.code == "arm_absent"
