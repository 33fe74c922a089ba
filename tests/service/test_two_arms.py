"""Two simulated arms on the same keys: one execution binds to one arm by its id.

Default 40 ms heartbeat and 3-cycle arm watchdog. Without ``arm_id`` the service refuses
(``arm_ambiguous``); bound to one, only that arm applies the setpoints and only its states keep the
execution alive: SIGKILL of the bound arm aborts it within 100 ms (from the kill to the abort event)
while the other arm keeps publishing.
"""

from __future__ import annotations

import os
import signal
import time

import numpy as np
import pytest

from clients.client import ServiceError
from harness.e2e_helpers import Recorder, following_after, wait_at_rest
from harness.procs import free_port, ready_client, service, sim_arm, wait_for

pytestmark = pytest.mark.e2e
GOAL = [1.0, -0.3, -0.5, 0.6, 0.5, 0.8]  # about 3 s from zero


@pytest.fixture(scope="module")
def two(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("two_arms")
    port = free_port()
    with service(tmp, port), sim_arm(tmp, port, name="right", arm_id="right"):
        c = ready_client(port)
        rec = Recorder(c)
        yield tmp, port, c, rec
        rec.close()
        c.close()


def _present(c, ids):
    def ready():
        arms = c.status()["arms"]
        return sorted(a["arm_id"] for a in arms) == sorted(ids) and all(
            a["state_age_ms"] is not None and a["state_age_ms"] < 200 for a in arms)
    wait_for(ready, 30, f"arms {ids} streaming state")


def test_without_an_arm_id_two_arms_are_ambiguous(two):
    tmp, port, c, rec = two
    with sim_arm(tmp, port, name="left", arm_id="left"):
        _present(c, ["left", "right"])
        plan = c.plan({"joints": GOAL, "start": [0.0] * 6})
        with pytest.raises(ServiceError) as e:
            c.execute(plan["plan_id"])
        assert e.value.code == "arm_ambiguous" and e.value.doc["error"]["detail"]["arm_ids"] == ["left", "right"]
        with pytest.raises(ServiceError) as e:  # a plan from "the arm" needs to know which one
            c.plan({"joints": GOAL})
        assert e.value.code == "arm_ambiguous"
        with pytest.raises(ServiceError) as e:
            c.execute(plan["plan_id"], arm_id="nobody")
        assert e.value.code == "arm_absent" and e.value.doc["error"]["detail"]["arm_ids"] == ["left", "right"]


def test_bound_execution_only_moves_its_arm_and_dies_with_it(two):
    tmp, port, c, rec = two
    attempts = []
    for attempt in range(2):  # a retry only after a measured stall of this machine
        with sim_arm(tmp, port, name=f"left{attempt}", arm_id="left") as left:
            _present(c, ["left", "right"])
            wait_at_rest(rec, "left")
            wait_at_rest(rec, "right")
            plan = c.plan({"joints": GOAL, "arm_id": "left"})
            assert plan["start_source"] == "arm"
            right_before = dict(rec.last_doc["right"])
            t_from = time.monotonic()
            ex = c.execute(plan["plan_id"], arm_id="left")
            assert ex.reply["arm_id"] == "left"
            if not following_after(c, rec, ex, t_from, attempts):
                continue
            sp = rec.setpoints(ex.execution_id)
            t_kill = time.monotonic()
            os.kill(left.pid, signal.SIGKILL)
            ev = ex.wait(5)
            latency = ev["_recv"] - t_kill
            assert ev["event"] == "aborted" and ev["reason"] in ("arm_heartbeat_lost", "arm_absent"), ev
            time.sleep(0.3)
            right_after = dict(rec.last_doc["right"])
            print(f"\naborted ({ev['reason']}) {latency * 1e3:.1f} ms after SIGKILL of the bound arm; "
                  f"the other arm published {right_after['seq'] - right_before['seq']} states meanwhile")
            assert latency < 0.100, (latency, attempts)
            # the setpoints named the bound arm; the other arm applied none and kept publishing
            assert len(sp) > 50 and {s[5] for s in sp} == {"left"}
            left_last = rec.last_doc["left"]
            assert left_last["monitored"] > 0 and left_last["invariant_violations"] == 0, left_last
            assert right_after["accepted"] == right_before["accepted"] and right_after["ignored"] > right_before["ignored"]
            assert right_after["_recv"] > ev["_recv"] and right_after["seq"] > right_before["seq"]
            assert right_after["monitored"] == 0 and right_after["invariant_violations"] == 0
            wait_for(lambda: c.status()["state"] == "idle", 5, "executor idle")
            assert max(abs(v) for v in rec.setpoints(ex.execution_id)[-1][3]) < 1e-6  # the stop streamed to rest
            assert np.abs(np.array(right_after["q"]) - right_before["q"]).max() < 1e-3  # the other arm never moved
            return
    pytest.fail(f"no attempt reached the kill: {attempts}")
