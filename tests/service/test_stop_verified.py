"""Every stop the executor streams is verified motion: the off-path ruckig fallback is refused and replaced.

Where the path-keeping stop cannot brake along the path (planner/stopping.py), the planner falls back to
ruckig's stop from the state (off the path; checked there for joint and torque limits only). The executor
streams with ``ExecutorConfig.stop_options`` (``off_path=False``): the verified stream itself to its next
point at rest instead, and the ``stopped`` event says ``stop_replaced``. The fallback is forced twice: by a
stream that brakes at its acceleration limit for 3 s (the planner's own test case of the fallback), and by
stop options under which no re-timing passes, on a real plan streamed by a real executor to an arm on
loopback. Oracles: the planner's default options take the ruckig fallback at the same setpoints (so the
case is real); ``planner.verification.verify`` with the scene's python-fcl checker and near-user speed
limits passes on what the arm received.
"""

from __future__ import annotations

import contextlib
import dataclasses
import json
import threading
import time

import numpy as np
import pytest
import zenoh

from planner.api import Planner
from planner.robot_model import RobotModel
from planner.setpoints import ArmState, _make_stream, connect
from planner.stopping import RUCKIG, STREAM, PathStopPlanner, StopOptions
from planner.verification import verify
from service.config import Keys, client_config, service_config
from service.executor import Executor, ExecutorConfig
from service.plan_store import StoredPlan
from harness.invariant_cases import flange_xyz, polyline_distance
from harness.procs import free_port

ROBOT = RobotModel.default()
# Forces the fallback from any moving setpoint: no re-timing's first braking cycle passes the jerk limit.
NO_RETIMING = dict(scales=(1.0,), max_delay_cycles=2, max_stream_s=0.0, jerk_share=1e9, max_rate_jerk=1e9)


def test_the_executor_s_stops_replace_the_off_path_fallback_by_the_verified_stream_to_rest():
    slow = dataclasses.replace(ROBOT.limits, acceleration=(1.0,) * 6, jerk=(10.0,) * 6)
    s = connect(ArmState.at_rest(np.zeros(6)), np.array([6.0, 0.0, 0.0, 6.0, 0.0, 6.0]), slow)
    planner_stops = PathStopPlanner(s.q, s.qd, s.qdd, s.dt, slow)
    executor_stops = PathStopPlanner(s.q, s.qd, s.qdd, s.dt, slow, options=ExecutorConfig().stop_options)
    fallback = [k for k in range(1, len(s) - 1, 23) if planner_stops.stop(k).method == RUCKIG]
    assert len(fallback) >= 3, "the planner's fallback case is not reached"
    for k in fallback:
        st = executor_stops.stepper(k)
        rows = [st.step() for _ in range(len(s))]
        stop = executor_stops.stop(k)
        assert stop.method == STREAM and st.replaced == "off_path_unverified", (k, stop.method)
        r = executor_stops.next_rest(k)
        # exactly the stream's own (verified) setpoints to its next point at rest, nothing else
        np.testing.assert_array_equal(stop.stream.q, s.q[k:r + 1])
        np.testing.assert_array_equal(stop.stream.qd, s.qd[k:r + 1])
        assert rows[r - k - 1][3] and not stop.stream.qd[-1].any()


class EchoArm:
    """An arm controller on loopback that applies each setpoint exactly (states at 250 Hz, its own clock)."""

    def __init__(self, endpoint: str, keys: Keys, q0, arm_id: str = "arm0"):
        self.s = zenoh.open(client_config(connect=endpoint))
        self.keys, self.arm_id = keys, arm_id
        self.q, self.qd, self.sp_seq, self.mode = list(q0), [0.0] * 6, -1, "idle"
        self.lock, self.run = threading.Lock(), threading.Event()
        self.pub = self.s.declare_publisher(keys.arm_state(arm_id))
        self.sub = self.s.declare_subscriber(keys.setpoints, self._on_sp)
        self.token = self.s.liveliness().declare_token(keys.alive_arm(arm_id))
        self.run.set()
        self.thread = threading.Thread(target=self._loop, daemon=True)
        self.thread.start()

    def _on_sp(self, sample):
        d = json.loads(sample.payload.to_bytes())
        with self.lock:
            if d["seq"] > self.sp_seq:
                self.q, self.qd, self.sp_seq = d["q"], d["qd"], d["seq"]
                self.mode = "tracking" if any(d["qd"]) else "idle"

    def _loop(self):
        k = 0
        while self.run.is_set():
            with self.lock:
                doc = {"arm_id": self.arm_id, "seq": k, "t": k * 0.004, "q": self.q, "qd": self.qd,
                       "setpoint_seq": self.sp_seq, "mode": self.mode, "t_mono": time.monotonic()}
            self.pub.put(json.dumps(doc))
            k += 1
            time.sleep(0.004)

    def close(self):
        self.run.clear()
        self.thread.join(2)
        for e in (self.token, self.sub, self.pub):
            e.undeclare()
        self.s.close()


@pytest.fixture(scope="module")
def real_plan():
    p = Planner()
    res = p.plan({"adl": "table_pick", "seed": 1})
    assert res.ok, res.to_dict()
    return res.stream, float(res.trajectory().get("payload_kg") or 0.0), p.pipeline("default")


@contextlib.contextmanager
def executing(stream, payload, cfg: ExecutorConfig):
    """A real ``Executor`` on a loopback zenoh session streaming ``stream`` to an ``EchoArm``; yields
    (executor, status events, setpoints received by an outside subscriber as (receive time, doc))."""
    port = free_port()
    keys = Keys()
    endpoint = f"tcp/127.0.0.1:{port}"
    session = zenoh.open(service_config(listen=endpoint))
    events, received = [], []
    sub_ev = session.declare_subscriber(keys.status, lambda s: events.append(json.loads(s.payload.to_bytes())))
    ex = Executor(session, keys, ROBOT.limits, cfg)
    arm = EchoArm(endpoint, keys, stream.q[0])
    obs = zenoh.open(client_config(connect=endpoint))
    sub_sp = obs.declare_subscriber(keys.setpoints, lambda s: received.append((time.monotonic(),
                                                                              json.loads(s.payload.to_bytes()))))
    try:
        end = time.monotonic() + 10
        while ex.arm_start()["ok"] is not True and time.monotonic() < end:
            time.sleep(0.05)
        plan = StoredPlan(plan_id="p1", summary={}, trajectory_json=b"", t=stream.t, q=stream.q, qd=stream.qd,
                          qdd=stream.qdd, dt=stream.dt, meta={"payload_kg": payload})
        out = ex.execute(plan)
        assert out["ok"], out
        yield ex, events, received
    finally:
        ex.close()
        sub_sp.undeclare()
        obs.close()
        arm.close()
        sub_ev.undeclare()
        session.close()


def _when_fast(stream, received, share: float = 0.5) -> None:
    """Until the arm receives a setpoint faster than ``share`` of the plan's fastest joint speed."""
    fast = float(np.abs(stream.qd).max(axis=1).max())
    end = time.monotonic() + 30
    while time.monotonic() < end:
        if received and max(abs(v) for v in received[-1][1]["qd"]) > share * fast:
            return
        time.sleep(0.002)
    raise AssertionError("the execution never got fast")


def _final(events, timeout: float = 30.0) -> dict:
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        final = [e for e in events if e["event"] in ("stopped", "aborted", "done")]
        if final:
            return final[0]
        time.sleep(0.02)
    raise AssertionError(f"no terminal event: {events}")


def test_a_stop_forced_onto_the_fallback_streams_only_verified_setpoints_and_says_so(real_plan):
    stream, payload, pipe = real_plan
    # heartbeat 1 s: this test is about the stop, a stall of this shared machine must not turn it into an abort
    cfg = ExecutorConfig(heartbeat_timeout_s=1.0, stop_options=StopOptions(off_path=False, **NO_RETIMING))
    with executing(stream, payload, cfg) as (ex, events, received):
        _when_fast(stream, received)  # stop where the arm moves fast (a moving setpoint, far from rest)
        t_stop = time.monotonic()
        reply = ex.stop("test")
        assert reply["state"] == "stopping", reply
        final = _final(events)
    assert final["event"] == "stopped", events
    assert final["stop_method"] == "stream_to_rest" and final["stop_replaced"] == "off_path_unverified", final
    # every setpoint the arm received is one of the plan's own (verified) setpoints, exactly
    index = {tuple(q): i for i, q in enumerate(stream.q.tolist())}
    got = sorted(received, key=lambda x: x[1]["seq"])
    ks = [index.get(tuple(d["q"])) for _, d in got]
    assert None not in ks, "a setpoint off the plan was streamed"
    for (_, d), k in zip(got, ks):
        assert d["qd"] == stream.qd[k].tolist() and d["qdd"] == stream.qdd[k].tolist()
    k_req = max(k for (t, _), k in zip(got, ks) if t <= t_stop)
    stops = PathStopPlanner(stream.q, stream.qd, stream.qdd, stream.dt, ROBOT.limits, payload_kg=payload)
    r = stops.next_rest(k_req)
    assert ks[-1] == r < len(stream) - 1 and not stream.qd[r].any(), (k_req, ks[-1], r)  # stopped early, at rest
    # the planner's default options would have gone off the path from there: the fallback case was forced
    forced = PathStopPlanner(stream.q, stream.qd, stream.qdd, stream.dt, ROBOT.limits, payload_kg=payload,
                             options=StopOptions(**NO_RETIMING))
    assert forced.stop(k_req).method == RUCKIG
    # what the arm received from the stop request on, verified against the scene (python-fcl) and the
    # near-user speed limits, as the plan was
    tail = _make_stream(stream.dt, stream.q[k_req:r + 1], stream.qd[k_req:r + 1], stream.qdd[k_req:r + 1], "stop")
    rep = verify(tail, ROBOT, ROBOT.limits, payload, pipe.checker, None, pipe.speed_limits.for_segment(pipe.robot, payload))
    assert rep.ok, (rep.reason, rep.detail)


def test_an_internal_error_while_following_stops_the_arm_on_the_verified_path(real_plan, monkeypatch):
    """The executor's own fault mid-motion (here: its heartbeat check raises): the emergency stop is the
    path-keeping stop from the last setpoint sent, reported as such; every setpoint the arm received, the
    stop's included, lies within 1 mm (at the flange, pinocchio FK) of the plan's flange polyline, and the
    last one is at rest."""
    stream, payload, _ = real_plan
    cfg = ExecutorConfig(heartbeat_timeout_s=1.0)
    with executing(stream, payload, cfg) as (ex, events, received):
        _when_fast(stream, received)

        def broken(*_):
            raise RuntimeError("injected executor fault")

        monkeypatch.setattr(ex, "_heartbeat_fault", broken)
        final = _final(events)
    assert final["event"] == "aborted" and final["reason"] == "internal_error", final
    assert final["stop_method"] == "path_stop", final
    got = [d for _, d in sorted(received, key=lambda x: x[1]["seq"])]
    assert len(got) < len(stream) and not any(got[-1]["qd"]) and not any(got[-1]["qdd"])
    dist = polyline_distance(flange_xyz(stream.q), flange_xyz([d["q"] for d in got]))
    assert dist.max() <= 1e-3, float(dist.max())
