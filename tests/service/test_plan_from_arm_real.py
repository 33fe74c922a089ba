"""The real planner through the service, by an outside client speaking raw zenoh (docs/PROTOCOL.md only):
an ADL planned without ``start`` begins where the simulated arm rests (not HOME) and executes to ``done``,
the connection verified, the arm's independent monitor counting zero violations."""

from __future__ import annotations

import json
import threading
import time

import numpy as np
import pytest

from harness.e2e_helpers import Recorder, monitor_clean, stall_evidence, wait_at_rest
from harness.procs import free_port, ready_client, service, sim_arm

pytestmark = pytest.mark.e2e
REST = [0.3, -0.4, -1.1, 0.0, 1.5, 0.2]  # collision-free in the default scene, not planner.api.HOME


def _get(session, key: str, doc: dict | None, timeout: float = 120.0) -> dict:
    payload = None if doc is None else json.dumps(doc)
    replies = [r for r in session.get(key, payload=payload, timeout=timeout) if r.ok is not None]
    assert len(replies) == 1
    return json.loads(replies[0].ok.payload.to_bytes())


def test_an_adl_without_start_begins_at_the_arm_and_executes(tmp_path):
    port = free_port()
    with service(tmp_path, port, factory="planner.api:Planner", heartbeat_ms=250), \
            sim_arm(tmp_path, port, watchdog_cycles=60, q0=REST):
        c = ready_client(port, timeout=90)
        rec = Recorder(c)
        s = c.session  # raw zenoh from here on: keys and documents of docs/PROTOCOL.md
        events, done = [], threading.Event()

        def on_status(sample):
            ev = json.loads(sample.payload.to_bytes())
            events.append(ev)
            if ev["event"] in ("done", "stopped", "aborted"):
                done.set()
        sub = s.declare_subscriber("adl/xarm6/status", on_status)
        try:
            for attempt in range(2):  # one retry, only after a measured stall
                wait_at_rest(rec)
                q = np.array(rec.last_doc["arm0"]["q"])
                assert np.abs(q - REST).max() < 0.02
                plan = _get(s, "adl/xarm6/plan", {"adl": "table_pick", "seed": 1})
                assert plan["ok"] and plan["start_source"] == "arm", plan
                traj = _get(s, f"adl/xarm6/plans/{plan['plan_id']}", None)
                assert np.abs(np.array(traj["q"][0]) - q).max() < 2e-3
                events.clear()
                done.clear()
                t_from = time.monotonic()
                ex = _get(s, "adl/xarm6/execute", {"plan_id": plan["plan_id"]}, timeout=30)
                assert ex["ok"] and ex["arm_id"] == "arm0" and ex["connection_s"] > 0, ex
                assert done.wait(plan["duration_s"] + 60)
                term = next(e for e in events if e["execution_id"] == ex["execution_id"]
                            and e["event"] in ("done", "stopped", "aborted"))
                term["_recv"] = time.monotonic()
                monitor_clean(rec, term["_recv"])
                if term["event"] == "done":
                    break
                stall = stall_evidence(rec, t_from, term["_recv"], term)
                assert attempt == 0 and stall and term.get("reason") == "arm_heartbeat_lost", term
            assert term["event"] == "done" and term["final_error_rad"] < 2e-3, term
        finally:
            sub.undeclare()
            rec.close()
            c.close()
