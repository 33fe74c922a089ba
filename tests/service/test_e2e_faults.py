"""Fault handling with real processes: arm SIGKILL mid-stream, busy queue, killed worker."""

import os
import signal
import threading
import time

import pytest

from clients.client import ServiceError
from harness.e2e_helpers import Recorder, following_after, wait_at_rest
from harness.procs import free_port, ready_client, service, sim_arm, wait_for

pytestmark = pytest.mark.e2e


@pytest.fixture(scope="module")
def svc(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("faults")
    port = free_port()
    with service(tmp, port, workers=1, queue=1):
        yield tmp, port


def test_sigkill_of_the_arm_mid_stream_aborts_within_100ms(svc):
    """Default 40 ms heartbeat. One retry, only when this VM's measured stall aborted the run before the kill."""
    tmp, port = svc
    early = []
    for attempt in range(2):
        with sim_arm(tmp, port, name=f"victim{attempt}") as arm:
            c = ready_client(port)
            rec = Recorder(c)
            try:
                wait_at_rest(rec)
                plan = c.plan({"joints": [1.0, -0.3, -0.5, 0.6, 0.5, 0.8]})
                assert plan["start_source"] == "arm"
                t_from = time.monotonic()
                ex = c.execute(plan["plan_id"])
                if not following_after(c, rec, ex, t_from, early):
                    continue
                t_kill = time.monotonic()
                os.kill(arm.pid, signal.SIGKILL)
                ev = ex.wait(5)
                assert ev["event"] == "aborted" and ev["reason"] in ("arm_heartbeat_lost", "arm_absent")
                latency = ev["_recv"] - t_kill
                print(f"\naborted ({ev['reason']}) {latency * 1e3:.1f} ms after the kill; early aborts {len(early)}")
                assert latency < 0.100
                last = rec.last_doc["arm0"]
                assert last["monitored"] > 0 and last["invariant_violations"] == 0, last
                # streaming ends with the stop profile: the last setpoint is at rest
                wait_for(lambda: c.status()["state"] == "idle", 5, "executor idle")
                assert max(abs(v) for v in rec.setpoints(ex.execution_id)[-1][3]) < 1e-6
                return
            finally:
                rec.close()
                c.close()
    pytest.fail(f"every attempt aborted before the kill (measured stalls): {early}")


def test_plan_without_start_and_without_an_arm_begins_at_home(svc):
    _, port = svc
    c = ready_client(port, arm=False)
    try:
        wait_for(lambda: c.status()["arms"] == [], 10, "no arm present")
        plan = c.plan({"joints": [0.3, 0, 0, 0, 0, 0]})
        assert plan["start_source"] == "home"
        assert c.fetch(plan["plan_id"])["q"][0] == [0.0] * 6  # the fake planner's HOME
        with pytest.raises(ServiceError) as e:
            c.execute(plan["plan_id"])
        assert e.value.code == "arm_absent"
    finally:
        c.close()


def test_busy_when_the_queue_is_full(svc):
    _, port = svc
    c = ready_client(port, arm=False)
    out = {}

    def ask(i):
        try:
            out[i] = c.plan({"joints": [0.1 * (i + 1), 0, 0, 0, 0, 0], "planner": "sleep:1.2"}, timeout=10)
        except ServiceError as e:
            out[i] = e
    th = []
    for i in range(3):
        th.append(threading.Thread(target=ask, args=(i,)))
        th[-1].start()
        time.sleep(0.25)
    for t in th:
        t.join(15)
    busy = [v for v in out.values() if isinstance(v, ServiceError)]
    assert len(busy) == 1 and busy[0].code == "busy" and "retry" in busy[0].message
    assert busy[0].doc["error"]["detail"]["retry_after_s"] > 0
    assert sum(isinstance(v, dict) and v["ok"] for v in out.values()) == 2
    c.close()


def test_killed_worker_fails_its_request_and_is_replaced(svc):
    _, port = svc
    c = ready_client(port, arm=False)
    pid = c.status()["workers"]["worker_pids"][0]
    res = {}
    t = threading.Thread(target=lambda: res.setdefault("r", _try(c.plan, {"joints": [0.3, 0, 0, 0, 0, 0], "planner": "sleep:5"})))
    t.start()
    time.sleep(0.5)
    os.kill(pid, signal.SIGKILL)
    t.join(10)
    assert isinstance(res["r"], ServiceError) and res["r"].code == "worker_crashed"
    assert c.status()["ok"]  # the service itself keeps answering
    wait_for(lambda: c.status()["workers"]["ready"] == 1, 30, "replacement worker")
    assert c.status()["workers"]["worker_pids"][0] != pid
    assert c.plan({"joints": [0.31, 0, 0, 0, 0, 0]})["ok"]
    c.close()


def _try(fn, *a):
    try:
        return fn(*a)
    except ServiceError as e:
        return e
