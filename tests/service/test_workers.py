import os
import signal
import threading
import time

import pytest

from harness.procs import FAKE
from service.workers import Busy, WorkerPool


class Replies:
    def __init__(self):
        self.items, self.cv = [], threading.Condition()

    def __call__(self, out):
        with self.cv:
            self.items.append(out)
            self.cv.notify_all()

    def wait(self, n, timeout=20.0):
        with self.cv:
            assert self.cv.wait_for(lambda: len(self.items) >= n, timeout), f"only {len(self.items)} replies"
            return list(self.items)


@pytest.fixture
def pool():
    p = WorkerPool(n_workers=1, queue_max=1, factory=FAKE)
    assert p.wait_ready(30)
    yield p
    p.close()


GOAL = {"joints": [0.2, 0, 0, 0, 0, 0]}


def test_plan_and_structured_errors(pool):
    r = Replies()
    pool.submit("plan", GOAL, r)
    r.wait(1)
    pool.submit("plan", {"joints": [0, 0, 5.0, 0, 0, 0]}, r)  # outside J3's range: InvalidInput in the worker
    ok, bad = r.wait(2)
    assert ok["summary"]["ok"] and ok["q"].shape[1] == 6 and ok["trajectory_json"].startswith(b"{")
    assert bad["summary"] == {"ok": False, "error": {"code": "joint_limits", "message": "joints outside the joint limits"}}


def test_busy_when_queue_full(pool):
    r = Replies()
    pool.submit("plan", {**GOAL, "planner": "sleep:1.0"}, r)  # running
    time.sleep(0.2)
    pool.submit("plan", GOAL, r)  # queued (queue_max 1)
    with pytest.raises(Busy) as e:
        pool.submit("plan", GOAL, r)
    d = e.value.to_dict()["error"]
    assert d["code"] == "busy" and "retry" in d["message"] and d["detail"]["retry_after_s"] > 0
    assert all(o["summary"]["ok"] for o in r.wait(2))


def test_killed_worker_fails_its_request_and_is_replaced(pool):
    r = Replies()
    pid = pool.stats()["worker_pids"][0]
    pool.submit("plan", {**GOAL, "planner": "sleep:5"}, r)
    time.sleep(0.3)
    os.kill(pid, signal.SIGKILL)
    (out,) = r.wait(1, timeout=5)
    assert out["summary"]["error"]["code"] == "worker_crashed"
    end = time.monotonic() + 30
    while not (pool.stats()["replaced"] == 1 and pool.stats()["ready"] == 1) and time.monotonic() < end:
        time.sleep(0.05)
    st = pool.stats()
    assert st["replaced"] == 1 and st["worker_pids"][0] != pid
    pool.submit("plan", GOAL, r)
    assert r.wait(2)[1]["summary"]["ok"]


def test_planner_that_cannot_start_is_reported():
    p = WorkerPool(n_workers=1, queue_max=2, factory="tests.service.no_such_module:Planner", restart_backoff_s=5)
    try:
        r = Replies()
        time.sleep(0.1)
        p.submit("plan", GOAL, r)
        (out,) = r.wait(1, timeout=30)
        assert out["summary"]["error"]["code"] == "planner_unavailable"
        assert "No module named" in p.stats()["start_error"]
    finally:
        p.close()


def test_cancel_drops_only_waiting_tasks():
    p = WorkerPool(n_workers=1, queue_max=4, factory=FAKE)
    try:
        assert p.wait_ready(30)
        r = Replies()
        p.submit("plan", {**GOAL, "planner": "sleep:0.5"}, r)  # running
        time.sleep(0.2)
        waiting = p.submit("plan", GOAL, r)
        p.submit("plan", GOAL, r)
        assert p.cancel([waiting]) == 1 and p.cancel([waiting]) == 0
        assert len(r.wait(2)) == 2 and all(o["summary"]["ok"] for o in r.items)
        time.sleep(0.3)
        assert len(r.items) == 2 and p.stats()["queued"] == 0
    finally:
        p.close()
