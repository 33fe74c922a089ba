"""The arm controller's clear-fault request over zenoh (adl/<arm>/clear_fault/<arm_id>), with the real
sim-arm process and the service on loopback: refused while the arm is not in fault (idle, or tracking
an execution), a watchdog fault made by stopping a setpoint stream and resuming it is kept with its
reason in the arm's state, cleared at rest, and the next execution runs."""

import json
import time

import numpy as np
import pytest

from clients.cli import main
from clients.client import ServiceError
from harness.e2e_helpers import Recorder, execute_until_done, wait_at_rest
from harness.fake_planner import quintic
from harness.procs import free_port, ready_client, service, sim_arm, wait_for

pytestmark = pytest.mark.e2e

GOAL = [1.0, -0.3, -0.5, 0.6, 0.5, 0.8]


def _state(rec: Recorder) -> dict:
    with rec.lock:
        return dict(rec.last_doc["arm0"])


def _stream_with_a_gap(c, q0, gap_s: float = 0.15) -> None:
    """A J6 turn streamed as a service would (4 ms, this arm's id), paused mid-motion for ``gap_s`` (the
    arm's 3-cycle watchdog stops it), then resumed where it was: too far from the stopped arm."""
    _, Q, QD, QDD = quintic(q0, np.asarray(q0) + np.array([0, 0, 0, 0, 0, 0.6]), 1.0)
    pub = c.session.declare_publisher(c.keys.setpoints)
    try:
        for k in list(range(120)) + [None] + list(range(120, 170)):
            if k is None:
                time.sleep(gap_s)
                continue
            pub.put(json.dumps({"execution_id": "gap-test", "arm_id": "arm0", "seq": 10**7 + k, "t": k * 0.004,
                                "q": Q[k].tolist(), "qd": QD[k].tolist(), "qdd": QDD[k].tolist()}))
            time.sleep(0.004)
    finally:
        pub.undeclare()


def test_clear_fault_refused_unless_faulted_at_rest_then_the_next_execution_runs(tmp_path, capsys):
    port = free_port()
    with service(tmp_path, port, heartbeat_ms=40), sim_arm(tmp_path, port):
        c = ready_client(port)
        rec = Recorder(c)
        try:
            wait_at_rest(rec)
            with pytest.raises(ServiceError) as idle:
                c.clear_fault("arm0")
            assert idle.value.code == "arm_not_in_fault" and idle.value.doc["error"]["detail"]["mode"] == "idle"
            # the CLI: the same refusal, exit 2, the structured error as the one JSON object
            capsys.readouterr()
            assert main(["arm", "clear-fault", "--connect", f"tcp/127.0.0.1:{port}", "--json"]) == 2
            out = json.loads(capsys.readouterr().out)
            assert out["ok"] is False and out["error"]["code"] == "arm_not_in_fault"
            with pytest.raises(ServiceError) as bad:
                c.request(c.keys.clear_fault("arm0"), {"now": True})
            assert bad.value.code == "invalid_request"

            # moving under an execution: not in fault, refused; the execution goes on
            plan = c.plan({"joints": GOAL})
            ex = c.execute(plan["plan_id"])
            wait_for(lambda: _state(rec)["mode"] == "tracking", 5, "the arm tracking")
            with pytest.raises(ServiceError) as moving:
                c.clear_fault("arm0")
            assert moving.value.code == "arm_not_in_fault"
            assert moving.value.doc["error"]["detail"]["mode"] == "tracking"
            ex.wait(plan["duration_s"] + 30)
            wait_at_rest(rec)

            # the watchdog fault: the stream stops, the arm stops itself, the stream resumes -> rejected
            _stream_with_a_gap(c, _state(rec)["q"])
            wait_for(lambda: _state(rec)["mode"] == "fault" and max(map(abs, _state(rec)["qd"])) < 0.01, 10,
                     "the arm at rest in fault")
            fault = _state(rec)["fault"]
            assert fault["code"] == "setpoint_rejected" and fault["check"] == "jump" and fault["joint"] == 6
            assert fault["execution_id"] == "gap-test" and fault["mode_before"] in ("stopping", "idle")
            time.sleep(0.3)  # latched: still in fault, its reason still in the state
            assert _state(rec)["mode"] == "fault" and _state(rec)["fault"] == fault
            with pytest.raises(ServiceError) as refused:  # a plan from a faulted arm is refused
                c.execute(c.plan({"joints": [0.0] * 6})["plan_id"])
            assert refused.value.code == "arm_fault"

            reply = c.clear_fault("arm0")
            assert reply["ok"] and reply["arm_id"] == "arm0" and reply["mode"] == "idle" and reply["cleared"] == fault
            wait_for(lambda: _state(rec)["mode"] == "idle" and "fault" not in _state(rec), 2, "the fault cleared")

            _, _, done, _ = execute_until_done(c, [0.0] * 6, rec=rec)
            assert done["event"] == "done"
        finally:
            rec.close()
            c.close()
