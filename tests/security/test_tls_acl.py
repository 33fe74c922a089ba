"""Mutual TLS + deny-by-default access control (issue 8 §5, docs/SECURITY.md), on loopback.

Certificates are generated on the fly (openssl CLI, service/deploy/certs.py); the configs are the
deployment templates of service/deploy rendered for a free port. Subjects are certificate CNs.
"""

from __future__ import annotations

import json
import shutil
import threading
import time
from pathlib import Path

import pytest
import zenoh

from clients.client import Client, ServiceError
from harness.e2e_helpers import execute_until_done
from harness.procs import FAKE, free_port, spawn, terminate, wait_for
from service.deploy.certs import make_ca, make_cert
from service.deploy.render import render

pytestmark = [pytest.mark.e2e, pytest.mark.skipif(shutil.which("openssl") is None, reason="needs openssl")]
GOAL_A, GOAL_B = [0.6, -0.2, -0.4, 0.3, 0.3, 0.4], [0.0, 0.0, -0.2, 0.0, 0.3, 0.0]


@pytest.fixture(scope="module")
def secure(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("security")
    certs = tmp / "certs"
    ca = make_ca(certs)
    for name, cn in (("service", "adl-service"), ("arm", "adl-arm"), ("ui", "adl-ui"), ("intruder", "intruder")):
        make_cert(certs, name, cn, ca)
    rogue_dir = tmp / "rogue"
    rogue_ca = make_ca(rogue_dir, cn="someone-else")
    make_cert(rogue_dir, "ui", "adl-ui", rogue_ca)  # the right CN, the wrong CA
    port = free_port()
    cfg = render(certs, tmp / "cfg", listen=f"tls/127.0.0.1:{port}", connect=f"tls/localhost:{port}",
                 roles=("intruder",))
    rogue = tmp / "cfg" / "rogue.json5"
    rogue.write_text(cfg["ui"].read_text().replace(f"{certs.resolve()}/ui", f"{rogue_dir.resolve()}/ui"))
    svc = spawn(["serve", "--config", str(cfg["service"]), "--planner-factory", FAKE, "--heartbeat-ms", "250"], tmp / "serve.log")
    arm = spawn(["sim-arm", "--config", str(cfg["arm"]), "--wait", "30", "--watchdog-cycles", "60"], tmp / "arm.log")
    try:
        ui = wait_for(lambda: Client(config_file=str(cfg["ui"]), timeout_s=20), 30, "authorized UI session")
        wait_for(lambda: ui.status()["arm"]["alive"] and (ui.status()["arm"]["state_age_ms"] or 1e9) < 200, 30, "arm over TLS")
        arm_state = {}
        sub = ui.session.declare_subscriber(ui.keys.state, lambda s: arm_state.update(json.loads(s.payload.to_bytes())))
        wait_for(lambda: arm_state, 10, "arm state visible to the UI")
        yield {"ui": ui, "cfg": cfg, "rogue": rogue, "arm_state": arm_state, "tmp": tmp, "port": port, "svc": svc}
        sub.undeclare()
        ui.close()
    finally:
        terminate(arm)
        terminate(svc)


def _execute_done(ui: Client, goal) -> dict:
    """Plan from the arm and execute to ``done``; one retry only on a measured stall (harness/e2e_helpers)."""
    return execute_until_done(ui, goal, timeout=30)[2]


def _goal(ui):
    q = ui.status()["arm"]["q"]
    return GOAL_B if max(abs(a - b) for a, b in zip(q, GOAL_B)) > 0.3 else GOAL_A


def test_authorized_ui_plans_fetches_executes_and_stops(secure):
    ui = secure["ui"]
    plan = ui.plan({"joints": GOAL_A, "start": ui.status()["arm"]["q"]})
    assert plan["ok"] and ui.fetch(plan["plan_id"])["dt"] == 0.004
    ev = _execute_done(ui, _goal(ui))
    assert ev["event"] == "done"
    assert ui.stop()["ok"]
    # routed fan-out: the UI discovers the instance by its token and reaches its own queryables
    toks = [str(r.ok.key_expr) for r in ui.session.liveliness().get("adl/xarm6/alive/service/*", timeout=3) if r.ok]
    iid = ui.status()["instance_id"]
    assert toks == [f"adl/xarm6/alive/service/{iid}"]
    replies = [json.loads(r.ok.payload.to_bytes()) for r in
               ui.session.get(f"adl/xarm6/instances/{iid}/service/status", timeout=5) if r.ok is not None]
    assert len(replies) == 1 and replies[0]["instance_id"] == iid
    st = secure["arm_state"]
    assert st["accepted"] > 0 and st["monitored"] > 0 and st["invariant_violations"] == 0
    # the clear-fault request reaches the arm and its answer comes back (refused: the arm is not in fault)
    with pytest.raises(ServiceError) as e:
        ui.clear_fault("arm0")
    assert e.value.code == "arm_not_in_fault", e.value.doc


def _requests(svc_log: Path) -> list[dict]:
    out = []
    for line in svc_log.read_text().splitlines():
        try:
            d = json.loads(line)
        except ValueError:
            continue
        if "request_id" in d:
            out.append(d)
    return out


def test_intruder_with_a_valid_certificate_can_do_nothing(secure):
    """CN 'intruder', signed by the deployment's own CA: authenticated, but no policy grants it anything."""
    ui, st = secure["ui"], secure["arm_state"]
    s = zenoh.open(zenoh.Config.from_file(str(secure["cfg"]["intruder"])))
    try:
        pid = ui.plan({"joints": GOAL_A, "start": [0.0] * 6})["plan_id"]
        iid = ui.status()["instance_id"]
        assert [r for r in s.liveliness().get("adl/xarm6/alive/service/*", timeout=1.5) if r.ok is not None] == []
        log = secure["tmp"] / "serve.log"
        n_logged = len(_requests(log))
        # 1. no query reaches the service: plan, read a plan, execute, stop, status
        for key, payload in (("adl/xarm6/plan", json.dumps({"joints": GOAL_A})), (f"adl/xarm6/plans/{pid}", None),
                             ("adl/xarm6/plans/**", None), ("adl/xarm6/execute", json.dumps({"plan_id": pid})),
                             ("adl/xarm6/stop", "{}"), ("adl/xarm6/service/status", None),
                             ("adl/xarm6/feasibility", json.dumps({"goals": [{"id": "a", "joints": GOAL_A}]})),
                             ("adl/xarm6/instances/*/service/status", None), ("adl/xarm6/clear_fault/arm0", "{}"),
                             (f"adl/xarm6/instances/{iid}/plan", json.dumps({"joints": GOAL_A}))):
            replies = [r for r in s.get(key, payload=payload, timeout=1.5) if r.ok is not None]
            assert replies == [], (key, replies)
        assert len(_requests(log)) == n_logged  # the service never saw them
        assert ui.status()["state"] == "idle"
        # 2. setpoints it publishes are never applied by the arm
        got = {"sp": 0, "status": 0}
        def on_sp(sample):  # its own puts loop back inside its session: count only the service's
            if json.loads(sample.payload.to_bytes()).get("execution_id") != "evil":
                got["sp"] += 1
        spy = [s.declare_subscriber("adl/xarm6/setpoints", on_sp),
               s.declare_subscriber("adl/xarm6/status", lambda _: got.__setitem__("status", got["status"] + 1))]
        before = dict(st)
        q = before["q"]
        for k in range(100):
            s.put("adl/xarm6/setpoints", json.dumps({"execution_id": "evil", "arm_id": "arm0", "seq": 10**9 + k, "t": k * 0.004,
                                                     "q": [v + 0.0001 * k for v in q], "qd": [0.025] * 6, "qdd": [0.0] * 6}))
            s.put("adl/xarm6/state/arm0", json.dumps({"arm_id": "arm0", "t": 0, "q": [0.0] * 6, "qd": [0.0] * 6,
                                                      "seq": 10**9 + k, "mode": "fault"}))
            time.sleep(0.004)
        time.sleep(0.3)
        after = dict(st)
        # addressed to arm0, so the arm would apply, reject or ignore each one that reached it: no counter moves
        assert [after[k] for k in ("accepted", "rejected", "ignored", "setpoint_seq")] == \
            [before[k] for k in ("accepted", "rejected", "ignored", "setpoint_seq")]
        # its states (valid, seq 1e9 and up, mode fault) never reached the service: not invalid, not arm0's either
        status = ui.status()
        assert status["arm_states_invalid"]["count"] == 0
        assert status["arm"]["seq"] < 10**9 and status["arm"]["mode"] != "fault", status["arm"]
        # 3. while an authorized execution streams, the intruder reads nothing and its fake 'fault' states do not count
        stop_fake = threading.Event()

        def fake_arm():
            while not stop_fake.is_set():
                s.put("adl/xarm6/state/arm0", json.dumps({"arm_id": "arm0", "t": 0, "q": [3.0] * 6, "qd": [0.0] * 6,
                                                          "seq": 2 * 10**9, "mode": "fault"}))
                time.sleep(0.004)
        t = threading.Thread(target=fake_arm)
        t.start()
        try:
            ev = _execute_done(ui, _goal(ui))
        finally:
            stop_fake.set()
            t.join()
        assert ev["event"] == "done"
        assert got == {"sp": 0, "status": 0}
        for x in spy:
            x.undeclare()
    finally:
        s.close()


def test_an_arm_certificate_may_only_be_its_own_arm(secure):
    """The arm certificate (CN adl-arm) is bound to arm id arm0: as another id it can neither hold the token
    nor publish a state, so the service never sees a second arm (and no ambiguity)."""
    ui = secure["ui"]
    before = ui.status()["arm_states_invalid"]["count"]
    s = zenoh.open(zenoh.Config.from_file(str(secure["cfg"]["arm"])))
    try:
        tok = s.liveliness().declare_token("adl/xarm6/alive/arm/evil")
        for k in range(50):
            s.put("adl/xarm6/state/evil", json.dumps({"arm_id": "evil", "seq": k, "t": 0, "q": [0.0] * 6,
                                                      "qd": [0.0] * 6, "mode": "idle"}))
            s.put("adl/xarm6/state", json.dumps({"arm_id": "arm0", "seq": k}))  # nor on a key outside its own
            time.sleep(0.004)
        time.sleep(0.5)
        st = ui.status()
        assert [a["arm_id"] for a in st["arms"]] == ["arm0"]
        assert st["arm_states_invalid"]["count"] == before
        assert _execute_done(ui, _goal(ui))["event"] == "done"  # not ambiguous
        tok.undeclare()
    finally:
        s.close()


def test_authorized_ui_may_not_publish_setpoints(secure):
    ui, st = secure["ui"], secure["arm_state"]
    before = dict(st)
    for k in range(50):
        ui.session.put("adl/xarm6/setpoints", json.dumps({"execution_id": "ui", "arm_id": "arm0", "seq": 2 * 10**9 + k, "t": 0.0,
                                                          "q": before["q"], "qd": [0.0] * 6, "qdd": [0.0] * 6}))
        time.sleep(0.004)
    time.sleep(0.3)
    # addressed to arm0: each one that reached the arm would move one of these counters
    assert [st[k] for k in ("accepted", "rejected", "ignored", "setpoint_seq")] == \
        [before[k] for k in ("accepted", "rejected", "ignored", "setpoint_seq")]


def test_certificate_from_another_ca_and_plain_tcp_are_refused(secure):
    port = secure["port"]
    for cfg in (zenoh.Config.from_file(str(secure["rogue"])), _plain_tcp(port)):
        try:
            s = zenoh.open(cfg)
        except zenoh.ZError:
            continue  # refused at the handshake: nothing to check
        try:
            replies = [r for r in s.get("adl/xarm6/service/status", timeout=1.5) if r.ok is not None]
            assert replies == []
        finally:
            s.close()
    with pytest.raises(ServiceError):
        Client(config_file=str(secure["rogue"]), timeout_s=2).status()


def _plain_tcp(port: int) -> zenoh.Config:
    c = zenoh.Config()
    c.insert_json5("mode", '"client"')
    c.insert_json5("connect/endpoints", json.dumps([f"tcp/127.0.0.1:{port}"]))
    c.insert_json5("scouting/multicast/enabled", "false")
    return c


def test_default_embedded_mode_stays_on_loopback():
    from service.config import DEFAULT_ENDPOINT, client_config, service_config

    assert DEFAULT_ENDPOINT.startswith("tcp/127.0.0.1:")
    svc = json.loads(service_config().get_json("listen/endpoints"))
    assert all("127.0.0.1" in e for e in svc)
    # a client opens no listener: zenoh's per-mode listen defaults name router and peer, never client
    cc = client_config()
    assert json.loads(cc.get_json("mode")) == "client"
    eps = json.loads(cc.get_json("listen/endpoints"))
    assert (eps.get("client") or []) == [] if isinstance(eps, dict) else eps == []
    assert service_config().get_json("scouting/multicast/enabled") == "false"
