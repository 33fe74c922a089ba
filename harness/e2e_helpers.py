"""Observers for the e2e tests: what the arm receives, measured on the receiving side."""

from __future__ import annotations

import json
import threading
import time
from collections import defaultdict

import numpy as np

from core.arm import DT


class Recorder:
    """Setpoints (by execution) and arm states as received by a subscriber, with receive times."""

    def __init__(self, client, links=()):
        self.links = tuple(links)  # links between arm and service that measure their own stalls (longest_stall_s)
        self.sp = defaultdict(list)  # execution_id -> [(recv, seq, q, qd, qdd, arm_id)]
        self.states = []  # (recv, q, qd, setpoint seq applied, mode, state seq)
        self.last_doc = {}  # arm id -> its latest state document
        self.state_times = []  # (recv, arm send time t_mono or None), the last 100k
        self.lock = threading.Lock()
        s = client.session
        self._subs = [s.declare_subscriber(client.keys.setpoints, self._on_sp),
                      s.declare_subscriber(client.keys.state, self._on_state)]

    def _on_sp(self, sample):
        now = time.monotonic()
        d = json.loads(sample.payload.to_bytes())
        with self.lock:
            self.sp[d["execution_id"]].append((now, d["seq"], d["q"], d["qd"], d["qdd"], d.get("arm_id")))

    def _on_state(self, sample):
        now = time.monotonic()
        d = json.loads(sample.payload.to_bytes())
        with self.lock:
            # (recv, q, qd, the setpoint seq the arm had applied, mode, the arm's own state seq)
            self.states.append((now, d["q"], d["qd"], d.get("setpoint_seq", -1), d.get("mode"), d.get("seq")))
            del self.states[:-5000]
            self.last_doc[d.get("arm_id")] = {**d, "_recv": now}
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


STALL_S = 0.040  # a gap this long in a 4 ms stream is a stall of this machine, not of the code under test


def stall_evidence(rec: Recorder, t_from: float, t_to: float, ev: dict | None = None) -> str | None:
    """Measured evidence that this machine stalled in [t_from, t_to] (receive clock): the streamer's recorded
    cycle lateness (``max_lateness_ms`` of an aborted event, ``timing.lateness_max_ms``), a stall of a link
    the arm's states cross (``rec.links``, measured by the link itself), or a gap in the arm's state stream
    by the arm's own clock (``t_mono``) or by its arrival here. None when there is none.

    A gap is a stall when it is STALL_S long, or, for a heartbeat abort, when it explains the state age the
    service measured: the service sees a gap plus up to a cycle of phase and a cycle of its own check, so
    a gap two cycles shorter than that age explains it (a 41 ms age and a 39 ms gap seen here are one
    stall, measured at two places)."""
    ev = ev or {}
    late = ev.get("max_lateness_ms", (ev.get("timing") or {}).get("lateness_max_ms"))
    if late is not None and late > STALL_S * 1e3:
        return f"streamer cycle {late} ms late"
    age_ms = ev.get("last_state_age_ms") if ev.get("reason") == "arm_heartbeat_lost" else None
    need_s = min(STALL_S, age_ms * 1e-3 - 2 * DT) if age_ms else STALL_S
    for link in rec.links:
        g = link.longest_stall_s(t_from, t_to)
        if g >= need_s:
            return f"link stalled {g * 1e3:.0f} ms"
    with rec.lock:
        times = [(r, m) for r, m in rec.state_times if t_from <= r <= t_to]
    if len(times) < 2:
        return None
    recv = np.diff([r for r, _ in times])
    mono = np.diff([m for _, m in times if m is not None]) if all(m is not None for _, m in times) else np.zeros(1)
    gap = max(float(recv.max()), float(mono.max()) if len(mono) else 0.0)
    return f"arm state gap {gap * 1e3:.0f} ms" if gap >= need_s else None


STALL_ABORTS = ("arm_heartbeat_lost",)  # the only abort a stall of this machine causes; arm_fault is the product's


def retry_on_stall(attempts: list, rec: Recorder, t_from: float, ev: dict | None = None, what: str = "",
                   t_to: float | None = None) -> str:
    """An attempt did not reach what its test checks (``what``; ``ev`` its terminal event, if any): recorded in
    ``attempts``, and allowed one retry only, on measured evidence of a machine stall in [t_from, t_to]
    (``stall_evidence``; t_to: ``ev``'s receive time, else now) and only when it ended by an abort a stall
    causes (``STALL_ABORTS``) or by none. Anything else fails the test, naming every attempt. The one
    implementation of the tests' retries: a test or a helper calls it once per step, never nested."""
    t_to = t_to if t_to is not None else (ev or {}).get("_recv", time.monotonic())
    stall = stall_evidence(rec, t_from, t_to, ev)
    attempts.append({"what": what, "event": ev, "stall": stall})
    cause_ok = ev is None or (ev.get("event") == "aborted" and ev.get("reason") in STALL_ABORTS)
    assert stall is not None and cause_ok and len(attempts) < 2, (
        f"no retry without a measured stall (and one at most, never after {', '.join(STALL_ABORTS)}-free aborts "
        f"such as arm_fault): {attempts}")
    return stall


def monitor_clean(rec: Recorder, after: float, arm_id: str = "arm0", timeout: float = 2.0) -> dict:
    """The arm's independent invariant monitor (clients/invariants.py, counters in its state) after ``after``:
    asserts it checked setpoints and counted zero violations over every setpoint the arm applied."""
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        with rec.lock:
            d = rec.last_doc.get(arm_id)
        if d is not None and d["_recv"] > after + 0.05:
            assert d["invariant_violations"] == 0, d
            assert d["monitored"] > 0, d
            return d
        time.sleep(0.02)
    raise AssertionError(f"no state of arm {arm_id} after the execution")


def wait_at_rest(rec: Recorder, arm_id: str = "arm0", timeout: float = 8.0, settle_s: float = 0.25,
                 creep_rad: float = 5e-4) -> None:
    """Until the arm is at rest and settled: velocity under 0.01 rad/s and, over ``settle_s``, its joints
    moved less than ``creep_rad``. The simulated plant differs from the model (clients/sim_plant.py), so
    after a motion its controller's integrator still creeps a few mrad towards the setpoint; an execute in
    that time is refused ``arm_moving`` (the connection was verified from where the arm was)."""
    end = time.monotonic() + timeout
    prev = None
    while time.monotonic() < end:
        with rec.lock:
            d = rec.last_doc.get(arm_id)
        if d is not None and max(abs(v) for v in d["qd"]) < 0.01 and d["mode"] != "stopping":
            q = np.asarray(d["q"], float)
            if prev is not None and time.monotonic() - prev[0] >= settle_s:
                if float(np.max(np.abs(q - prev[1]))) < creep_rad:
                    return
                prev = None
            if prev is None:
                prev = (time.monotonic(), q)
        else:
            prev = None
        time.sleep(0.02)
    raise AssertionError(f"arm {arm_id} not at rest and settled within {timeout} s")


def following_after(c, rec: Recorder, ex, t_from: float, attempts: list, after_s: float = 0.6) -> bool:
    """True if the execution still follows its plan ``after_s`` after the start. Otherwise it ended early,
    which only a measured machine stall may explain (asserted, recorded in ``attempts``; the caller may retry)."""
    time.sleep(after_s)
    if c.status()["state"] == "following":
        return True
    retry_on_stall(attempts, rec, t_from, ex.wait(5), f"following {after_s} s after the start")
    end = time.monotonic() + 5
    while c.status()["state"] != "idle" and time.monotonic() < end:
        time.sleep(0.05)
    return False


def execute_until_done(c, goal, attempts: int = 2, timeout: float | None = 20.0, rec: Recorder | None = None,
                       arm_id: str = "arm0", before_retry=None, plan_timeout: float | None = None, **extra):
    """Plan from the arm (no ``start``: the service begins at the arm's state) and execute to ``done``.

    ``goal``: joints, or a whole plan request (an ``adl``). ``timeout``: for the execution (None: the plan's
    duration + 30 s). One retry at most (``attempts`` above 2 is not honoured), only on measured evidence of
    a machine stall (``retry_on_stall``) after an execution aborted by ``arm_heartbeat_lost`` or a start
    refused as ``arm_state_stale``; ``before_retry()`` runs first (e.g. back to the task's start).
    ``arm_fault`` is never retried. Every execution's monitor count is asserted zero.
    Returns (plan, execution, done event, attempts)."""
    if rec is None:
        own = Recorder(c)
        try:
            time.sleep(0.1)
            return execute_until_done(c, goal, attempts, timeout, own, arm_id, before_retry, plan_timeout, **extra)
        finally:
            own.close()
    from clients.client import ServiceError

    request = {**goal, **extra} if isinstance(goal, dict) else {"joints": list(goal), **extra}
    tries: list = []
    for attempt in range(min(attempts, 2)):
        if attempt and before_retry is not None:
            before_retry()
        wait_at_rest(rec, arm_id)
        t_from = time.monotonic()
        plan = c.plan(request, **({} if plan_timeout is None else {"timeout": plan_timeout}))
        assert plan["start_source"] == "arm", plan
        try:
            ex = c.execute(plan["plan_id"])
        except ServiceError as e:
            if e.code != "arm_state_stale":
                raise
            retry_on_stall(tries, rec, t_from - 0.5, None, f"execute refused: {e.doc}")
            continue
        ev = ex.wait(plan["duration_s"] + 30 if timeout is None else timeout)
        monitor_clean(rec, ev["_recv"], arm_id)
        if ev["event"] == "done":
            return plan, ex, ev, [*tries, ev]
        if attempts < 2:
            break
        retry_on_stall(tries, rec, t_from, ev, "execution to done")
        time.sleep(0.5)
    raise AssertionError(f"the execution did not finish (a retry needs a measured stall): {tries}")
