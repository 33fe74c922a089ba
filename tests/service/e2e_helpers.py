"""Observers for the e2e tests: what the arm receives, measured on the receiving side."""

from __future__ import annotations

import json
import threading
import time
from collections import defaultdict

import numpy as np


class Recorder:
    """Setpoints (by execution) and arm states as received by a subscriber, with receive times."""

    def __init__(self, client):
        self.sp = defaultdict(list)  # execution_id -> [(recv, seq, q, qd, qdd)]
        self.states = []  # (recv, q, qd, seq, mode)
        self.state_times = []  # (recv, arm send time t_mono or None), the last 100k
        self.lock = threading.Lock()
        s = client.session
        self._subs = [s.declare_subscriber(client.keys.setpoints, self._on_sp),
                      s.declare_subscriber(client.keys.state, self._on_state)]

    def _on_sp(self, sample):
        now = time.monotonic()
        d = json.loads(sample.payload.to_bytes())
        with self.lock:
            self.sp[d["execution_id"]].append((now, d["seq"], d["q"], d["qd"], d["qdd"]))

    def _on_state(self, sample):
        now = time.monotonic()
        d = json.loads(sample.payload.to_bytes())
        with self.lock:
            # (recv, q, qd, the setpoint seq the arm had applied, mode, the arm's own state seq)
            self.states.append((now, d["q"], d["qd"], d.get("setpoint_seq", -1), d.get("mode"), d.get("seq")))
            del self.states[:-5000]
            self.state_times.append((now, d.get("t_mono")))
            if len(self.state_times) > 200_000:
                del self.state_times[:-100_000]

    def setpoints(self, eid):
        with self.lock:
            return list(self.sp[eid])

    def last_state(self):
        with self.lock:
            return self.states[-1] if self.states else None

    def close(self):
        for s in self._subs:
            s.undeclare()


def rate_hz(sp, window: int = 250) -> float:
    """The stream's long-run rate from (receive time, seq) pairs: the median over ~1 s windows of
    sequence numbers per second. Robust to what this shared VM does to a 250 Hz stream (a late
    burst after a stall, express samples dropped in transit), which a count / elapsed estimate is
    not; a schedule that drifts or runs at another rate still moves the median."""
    ts = np.array([(x[1], x[0]) for x in sp], dtype=float)
    if len(ts) <= window:
        return (ts[-1, 0] - ts[0, 0]) / (ts[-1, 1] - ts[0, 1])
    per = [(ts[k + window, 1] - ts[k, 1]) / (ts[k + window, 0] - ts[k, 0]) for k in range(0, len(ts) - window, 25)]
    return 1.0 / float(np.median(per))


def execute_until_done(c, goal, attempts: int = 3, timeout: float = 20.0):
    """Plan from the arm's joints and execute; a run aborted by a scheduling stall of this shared
    VM (heartbeat/watchdog), or refused because a stall left the arm's state stale or the arm still
    settling from a stop, is retried; every attempt is returned for the report."""
    from clients.client import ServiceError
    from tests.service.procs import plan_from_arm

    tries = []
    for _ in range(attempts):
        plan = plan_from_arm(c, goal)
        try:
            ex = c.execute(plan["plan_id"])
        except ServiceError as e:
            assert e.code in ("arm_moving", "arm_state_stale", "start_mismatch"), e.doc
            tries.append(e.doc)
            time.sleep(0.5)
            continue
        ev = ex.wait(timeout)
        tries.append(ev)
        if ev["event"] == "done":
            return plan, ex, ev, tries
        assert ev["event"] == "aborted" and ev["reason"] in ("arm_heartbeat_lost", "arm_fault"), ev
        time.sleep(1.0)
    raise AssertionError(f"no attempt finished: {tries}")
