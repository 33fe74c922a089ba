"""Service + simulated arm as real processes over zenoh on loopback (fake planner: quintic motions).

Retries: at most one, and only on a measured machine stall (harness/e2e_helpers.py); no blanket
reruns (tests/conftest.py). Every execution asserts the arm's independent monitor counted nothing.
"""

import time

import numpy as np
import pytest

from clients.client import ServiceError
from harness.e2e_helpers import (Recorder, execute_until_done, monitor_clean, rate_hz, retry_on_stall, stall_evidence,
                                 wait_at_rest)
from harness.procs import free_port, ready_client, service, sim_arm
from planner.api import Planner
from planner.robot_model import RobotModel
from tests.independent import fk_frames

pytestmark = pytest.mark.e2e
ROBOT = RobotModel.default()
LIM = ROBOT.limits
LONG = [1.0, -0.3, -0.5, 0.6, 0.5, 0.8]  # about 3.1 s from zero
HOME = [0.0, 0.0, -0.2, 0.0, 0.3, 0.0]
REST = [0.3, -0.4, -1.1, 0.0, 1.5, 0.2]  # the arm's start: not the planner's HOME, collision-free in "default"


@pytest.fixture(scope="module")
def rig(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("e2e")
    port = free_port()
    # This shared VM loses its vCPUs to the host for 40-150 ms at a time (measured: ~30 % steal),
    # so the streaming tests widen the heartbeat and the arm's watchdog; the 40 ms / 3-cycle
    # defaults are tested in test_e2e_faults.py, test_two_arms.py and by the unit tests.
    with service(tmp, port, workers=1, queue=8, heartbeat_ms=250), sim_arm(tmp, port, watchdog_cycles=60, q0=REST):
        c = ready_client(port)
        rec = Recorder(c)
        yield c, rec
        rec.close()
        c.close()


def _arm_q(c) -> np.ndarray:
    return np.array(c.status()["arm"]["q"])


def _other(c, a, b):
    return a if np.abs(_arm_q(c) - a).max() > 0.5 else b


def test_plan_without_start_begins_at_the_arm_and_executes(rig):
    c, rec = rig
    wait_at_rest(rec)
    q = _arm_q(c)
    assert np.abs(q - REST).max() < 0.01  # the arm rests where it was started, not at HOME
    plan, ex, done, tries = execute_until_done(c, (np.array(REST) + [0.2, 0, 0, 0, 0, 0]).tolist(), rec=rec)
    assert plan["start_source"] == "arm" and done["event"] == "done"
    traj = c.fetch(plan["plan_id"])
    assert np.abs(np.array(traj["q"][0]) - q).max() < 2e-3  # the plan begins at the arm's joints
    assert np.abs(np.array(rec.setpoints(ex.execution_id)[0][2]) - q).max() < 2e-3


def test_stream_rate_tracking_and_done(rig):
    c, rec = rig
    tries: list = []
    while True:  # one retry in all (never nested): after a measured stall (an overrun is a stall over 100 ms)
        plan, ex, done, more = execute_until_done(c, _other(c, LONG, HOME), attempts=2 - len(tries), rec=rec)
        tries += more
        sp = rec.setpoints(ex.execution_id)
        n = ex.reply["n_setpoints"]
        stall = stall_evidence(rec, sp[0][0], sp[-1][0], done) if done["timing"]["overruns"] or len(sp) < n else None
        if stall is None or len(tries) >= 2:
            break
    seqs = [s[1] for s in sp]
    assert seqs == sorted(seqs) and seqs[-1] - seqs[0] + 1 == n
    assert len(sp) >= 0.95 * n and len(sp) * 0.004 > 2.0  # express samples may drop in a (measured) stall
    rate = rate_hz(sp)
    print(f"\nreceive rate {rate:.3f} Hz over {len(sp)} setpoints; timing {done['timing']}; attempts {len(tries)}")
    assert abs(rate - 250.0) / 250.0 < 0.01
    assert done["final_error_rad"] is not None and done["final_error_rad"] < 2e-3
    # a few mrad in steady tracking; a stall of the arm process adds a short transient (this VM)
    assert done["max_tracking_error_rad"] < 0.05
    events = [e["event"] for e in ex.events()]
    assert events[0] == "started" and "progress" in events and events[-1] == "done"


def test_repeated_plan_is_served_from_the_store(rig):
    c, _ = rig
    req = {"joints": HOME, "start": [0.1] * 3 + [0.0] * 3}
    first = c.plan(req)
    again = c.plan(req)
    assert again["plan_id"] == first["plan_id"] and again.get("cached") is True
    assert first["start_source"] == again["start_source"] == "request"
    traj = c.fetch(first["plan_id"])
    assert traj["dt"] == 0.004 and len(traj["q"]) == first["n_setpoints"]


def test_invalid_requests_answered_while_execution_runs_undisturbed(rig):
    c, rec = rig
    stalls: list = []
    for _ in range(2):  # one retry at most, only on a measured machine stall (retry_on_stall)
        wait_at_rest(rec)
        t_from = time.monotonic()
        plan = c.plan({"joints": _other(c, HOME, LONG)})
        ex = c.execute(plan["plan_id"])
        bad = [
            (c.keys.plan, {"joints": [0, 0, 0, 0, 0]}, "invalid_request"),
            (c.keys.plan, {"joints": [0, 0, 0, 0, 0, 0], "bogus": True}, "invalid_request"),
            (c.keys.execute, {"plan_id": "nope"}, "unknown_plan"),
            (c.keys.execute, {"plan_id": plan["plan_id"]}, "executing"),  # one at a time, before any start check
            (c.keys.execute, {"plan_id": plan["plan_id"], "arm_id": "a/b"}, "invalid_request"),
            (c.keys.plan_key("missing"), None, "unknown_plan"),
            (c.keys.feasibility, {"goals": []}, "invalid_request"),
            (c.keys.service_status, {"x": 1}, "invalid_request"),
        ]
        codes = []
        for key, doc, code in bad:
            with pytest.raises(ServiceError) as e:
                c.request(key, doc, timeout=5)
            codes.append((e.value.code, code))
        raw = list(c.session.get(c.keys.plan, payload=b"\xff{not json", timeout=5))
        assert b'"invalid_json"' in raw[0].ok.payload.to_bytes()
        assert c.status()["state"] == "following"
        ev = ex.wait(20)
        assert [a for a, _ in codes] == [b for _, b in codes]
        monitor_clean(rec, ev["_recv"])
        if ev["event"] == "done":
            break
        retry_on_stall(stalls, rec, t_from, ev, "an undisturbed execution")  # fails unless the machine stalled
    sp = rec.setpoints(ex.execution_id)
    n = ex.reply["n_setpoints"]
    assert len(sp) >= 0.95 * n and ev["event"] == "done"  # a stall may drop a few in transit
    seqs = [s[1] for s in sp]
    assert seqs == sorted(seqs) and seqs[-1] - seqs[0] + 1 == n


def test_stop_mid_motion_brings_the_arm_to_rest_within_limits(rig):
    c, rec = rig
    early: list = []
    for attempt in range(2):
        wait_at_rest(rec)
        t_from = time.monotonic()
        plan = c.plan({"joints": _other(c, HOME, LONG)})
        ex = c.execute(plan["plan_id"])
        time.sleep(0.8)
        t0 = time.monotonic()
        reply = c.stop("test")
        took = time.monotonic() - t0
        if reply["state"] != "idle":
            break
        # it ended before the stop: only a stall of this machine explains that (one retry)
        retry_on_stall(early, rec, t_from, ex.wait(5), "stopping mid-motion")
    assert reply["state"] == "stopping" and reply["honoured_after_ms"] <= 8.0 + 25.0, reply
    ev = ex.wait(10)
    assert ev["event"] == "stopped", ev
    monitor_clean(rec, ev["_recv"])
    sp = rec.setpoints(ex.execution_id)
    qd = np.array([s[3] for s in sp])
    q = np.array([s[2] for s in sp])
    qdd = np.array([s[4] for s in sp])
    assert len(sp) < ex.reply["n_setpoints"]
    assert np.all(q >= np.array(LIM.lower) - 1e-9) and np.all(q <= np.array(LIM.upper) + 1e-9)
    assert np.all(np.abs(qd) <= np.array(LIM.velocity) + 1e-9)
    assert np.abs(qd[-1]).max() < 1e-3  # the stop ends at rest (the very last sample may drop in transit)
    tail = qdd[-int(len(sp) * 0.3):]
    assert np.all(np.abs(tail) <= np.array(LIM.acceleration) * 1.01)  # jerk-limited stop, no spike
    wait_at_rest(rec, timeout=3)
    st = rec.last_state()
    assert np.all(np.array(st[1]) >= np.array(LIM.lower)) and np.all(np.array(st[1]) <= np.array(LIM.upper))
    print(f"\nstop reply after {took * 1e3:.1f} ms (honoured after {reply['honoured_after_ms']} ms), "
          f"stop {reply['stop_duration_s']} s")


def test_start_mismatch_refused_with_reason(rig):
    c, rec = rig
    wait_at_rest(rec)
    q = _arm_q(c)
    start = (q + np.array([0.3, 0, 0, 0, 0, 0])).tolist()
    plan = c.plan({"joints": (q + [0.4, 0, 0, 0, 0, 0]).tolist(), "start": start})
    with pytest.raises(ServiceError) as e:
        c.execute(plan["plan_id"])
    assert e.value.code == "start_mismatch" and "re-plan" in e.value.message
    assert e.value.doc["error"]["detail"]["max_deviation_rad"] == pytest.approx(0.3, abs=1e-3)
    with pytest.raises(ServiceError) as e:  # without a connection, no offset at all is streamed
        c.execute(c.plan({"joints": (q + [0.1, 0, 0, 0, 0, 0]).tolist(), "start": (q + 0.005).tolist()})["plan_id"],
                  connect=False)
    assert e.value.code == "start_mismatch" and e.value.doc["error"]["detail"]["tolerance_rad"] <= 1e-3


def _tcp_speeds(Q: np.ndarray, dt: float = 0.004) -> np.ndarray:
    """TCP speed between consecutive setpoints by the independent FK (tests/independent.py) and the tool offset."""
    off = np.append(np.asarray(ROBOT.tool.tcp_xyz, float), 1.0)
    P = np.array([(fk_frames(q)[5] @ off)[:3] for q in Q])
    return np.linalg.norm(np.diff(P, axis=0), axis=1) / dt


@pytest.mark.parametrize("offset", [0.09, 0.004])
def test_offset_start_gets_a_verified_connection_within_the_near_user_speed(rig, offset):
    """The arm ``offset`` rad from the plan's start on every joint: a connection is prepended (none is streamed
    unverified, however small), and its tool speed stays within the near-user limit of every state it passes."""
    c, rec = rig
    stalls: list = []
    for _ in range(2):  # one retry at most, only on a measured machine stall (retry_on_stall)
        execute_until_done(c, REST, rec=rec)  # a pose known collision-free in "default"
        q = _arm_q(c)
        start = (q + offset).tolist()
        plan = c.plan({"joints": (np.array(start) + [0.1, 0, 0, 0, 0, 0]).tolist(), "start": start, "scene": "default"})
        t_from = time.monotonic()
        ex = c.execute(plan["plan_id"])
        assert ex.reply["connection_s"] > 0
        ev = ex.wait(20)
        monitor_clean(rec, ev["_recv"])
        if ev["event"] == "done":
            break
        retry_on_stall(stalls, rec, t_from, ev, "a connected execution")  # fails unless the machine stalled
    sp = rec.setpoints(ex.execution_id)
    assert np.abs(np.array(sp[0][2]) - q).max() < 1e-3  # starts where the arm is
    n_conn = int(round(ex.reply["connection_s"] / 0.004))
    Q = np.array([s[2] for s in sp if s[1] - sp[0][1] < n_conn])
    assert len(Q) >= 0.95 * n_conn and np.abs(Q[-1] - start).max() < 0.01
    pipe = Planner().pipeline("default")
    limit = pipe.speed_limits.for_segment(pipe.robot, 0.0).speed_limit(pipe.checker.region_distances(Q))
    v = _tcp_speeds(Q)
    print(f"\nconnection {n_conn} setpoints, peak TCP {v.max():.3f} m/s (limit there {limit[np.argmax(v)]:.2f})")
    assert np.all(v <= np.minimum(limit[1:], limit[:-1]) * (1 + 1e-3)), (v.max(), limit.min())


def test_connection_failing_verification_is_refused_with_the_cause(rig):
    c, rec = rig
    wait_at_rest(rec)
    q = _arm_q(c)
    start = (q + [0.05, 0, 0, 0, 0, 0]).tolist()
    # the fake planner carries the payload unchecked; the service verifies the connection with it
    plan = c.plan({"joints": (np.array(start) + [0.1, 0, 0, 0, 0, 0]).tolist(), "start": start, "payload_kg": 20.0})
    n_before = len(rec.sp)
    with pytest.raises(ServiceError) as e:
        c.execute(plan["plan_id"])
    err = e.value.doc["error"]
    assert err["code"] == "connection_unverified" and err["detail"]["check"] == "torque_limit", err
    facts = err["detail"]["facts"]
    assert facts["needed_nm"] > facts["limit_nm"] and 1 <= facts["joint"] <= 6
    time.sleep(0.1)
    assert len(rec.sp) == n_before and c.status()["state"] == "idle"  # nothing was streamed
