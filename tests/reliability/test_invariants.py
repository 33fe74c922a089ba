"""Safety invariants checked independently of the planner's verification (issue 8 §1).

``make test`` runs a seeded subset; the >= 10,000 stop and connection cases and >= 1,000 plans are
``bench/bench_reliability.py --invariants`` and the ``slow`` tests (``make test-long``).
"""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from clients.invariants import InvariantMonitor, check_joint_stream, scene_document
from planner.api import Planner
from harness.invariant_cases import (LIM, SCENES, STOP_METHODS, connect_case, monitor_for, plan_case, random_goal,
                                              stop_case)
from harness.fake_planner import quintic

_PLANNERS: dict[str, Planner] = {}
STATS: dict[str, int] = {}


def planner_for(scene: str) -> Planner:
    if scene not in _PLANNERS:
        _PLANNERS[scene] = Planner(scene=scene)
    return _PLANNERS[scene]


def _run_cases(n: int, seed: int, case) -> dict[str, int]:
    rng = np.random.default_rng(seed)
    total: dict[str, int] = {}
    for _ in range(n):
        for k, v in case(rng).items():
            total[k] = total.get(k, 0) + v
    return total


def test_path_stops_from_states_everywhere_seeded_subset():
    """Stops from setpoints anywhere in the joint range, at and next to the limits included: no limit
    violated (as sent and in finite differences, joined to the setpoints before), on the path, at rest."""
    STOP_METHODS.clear()
    total = _run_cases(300, 8, stop_case)
    print(f"\nstop methods: {STOP_METHODS}")
    assert sum(total.values()) == 0, total
    # the path-keeping stop (re-timed, or the stream's own braking to rest), not the off-path fallback
    assert STOP_METHODS.get("on_path", 0) + STOP_METHODS.get("stream_to_rest", 0) > 170, STOP_METHODS
    assert STOP_METHODS.get("ruckig", 0) <= 3, STOP_METHODS


def test_connection_streams_seeded_subset():
    total = _run_cases(500, 9, connect_case)
    assert sum(total.values()) == 0, total


@pytest.mark.slow
def test_path_stops_and_connection_streams_10k():
    total = _run_cases(5000, 80, stop_case)
    for k, v in _run_cases(5000, 81, connect_case).items():
        total[k] = total.get(k, 0) + v
    assert sum(total.values()) == 0, total


@settings(derandomize=True, deadline=None, database=None, max_examples=20,
          suppress_health_check=list(HealthCheck))
@given(seed=st.integers(0, 2**31 - 1))
def test_random_plans_satisfy_every_invariant_seeded_subset(seed):
    """Random reachable joint goals, payloads and scenes: each planned stream re-checked by MuJoCo."""
    r = plan_case(planner_for, np.random.default_rng(seed), seed % 1000)
    STATS["planned" if r["ok"] else "refused"] = STATS.get("planned" if r["ok"] else "refused", 0) + 1
    if not r["ok"]:  # an infeasible random goal (collision, no path, torque): the planner said so, structured
        assert r["code"], r
        return
    assert r["violations"] == [], (r["doc"], r["violations"][:5])


@pytest.mark.slow
def test_random_plans_satisfy_every_invariant_200():
    rng = np.random.default_rng(2026)
    planned = violations = 0
    for i in range(200):
        r = plan_case(planner_for, rng, i)
        if r["ok"]:
            planned += 1
            violations += len(r["violations"])
    assert planned > 50 and violations == 0


def test_seeded_subset_planned_enough():
    print(f"\nseeded plans: {STATS}")
    assert STATS.get("planned", 0) >= 3


@pytest.mark.parametrize("adl", ["table_pick", "ground_pick"])
def test_adl_plans_keep_clear_of_user_and_wheelchair(adl):
    res = Planner().plan({"adl": adl, "seed": 1})
    assert res.ok, res.to_dict()
    tr = res.trajectory()
    mon = monitor_for(tr["scene"], float(tr.get("payload_kg") or 0.0), "adl")
    v = mon.check_stream(np.asarray(tr["q"]), np.asarray(tr["qd"]), np.asarray(tr["qdd"]))
    assert v == [], v[:5]


# -- the monitor is not vacuous: it catches what it must ---------------------------------------------
def test_monitor_detects_injected_violations():
    mon = InvariantMonitor(scene_doc=scene_document("default"))
    t, q, qd, qdd = quintic([0.0] * 6, [0.5, -0.3, -0.5, 0.4, 0.3, 0.6], 2.0)
    # the service tests' stand-in planner ignores the near-user speed limit: the monitor says so
    assert {v["check"] for v in mon.check_stream(q, qd, qdd)} == {"near_user_speed"}
    t, q, qd, qdd = quintic([0.0] * 6, [0.5, -0.3, -0.5, 0.4, 0.3, 0.6], 8.0)
    assert mon.check_stream(q, qd, qdd) == []
    bad = q.copy()
    bad[100:, 0] += 0.05  # a 50 mrad jump: 12.5 rad/s for one cycle
    kinds = {v["check"] for v in mon.check_stream(bad, qd, qdd)}
    assert "velocity_fd" in kinds
    fast = qd.copy()
    fast[50, 2] = 4.0
    assert "velocity" in {v["check"] for v in mon.check_stream(q, fast, qdd)}
    jerky = qdd.copy()
    jerky[60, 1] += 1.0  # 250 rad/s^3 for a cycle
    assert "jerk" in {v["check"] for v in mon.check_stream(q, qd, jerky)}
    heavy = InvariantMonitor(scene_doc=None, payload_kg=12.0)  # far beyond the rated 5 kg, arm stretched out
    stretched = np.tile([0.0, 1.4, -0.2, 0.0, 0.0, 0.0], (3, 1))
    assert "torque" in {v["check"] for v in heavy.check_stream(stretched, np.zeros((3, 6)), np.zeros((3, 6)))}


def test_monitor_detects_clearance_and_near_user_speed():
    from planner.collision import CollisionChecker
    from planner.scene import Scene

    scene = Scene.load("default")
    checker = CollisionChecker(scene)
    mon = InvariantMonitor(scene_doc=scene.export("base"))
    rng = np.random.default_rng(3)
    lo, hi = np.asarray(LIM.lower), np.asarray(LIM.upper)
    hits = 0
    for _ in range(400):  # random states the product's checker calls in collision: the monitor must agree
        qs = rng.uniform(np.maximum(lo, -np.pi), np.minimum(hi, np.pi))
        if checker.states_valid(qs[None])[0]:
            continue
        mon.reset()
        found = mon.feed(qs, np.zeros(6), np.zeros(6))
        hits += any(v["check"] == "clearance" for v in found)
        if hits >= 5:
            break
    assert hits >= 5
    # a fast TCP sweep past the face: find a configuration near the head, then move fast through it
    dist = checker.region_distances
    for _ in range(4000):
        qs = rng.uniform(np.maximum(lo, -np.pi), np.minimum(hi, np.pi))
        d = dist(qs[None])
        near = min(float(d[r][0]) for r in d if r in ("head", "face")) if any(r in d for r in ("head", "face")) else 1.0
        if 0.05 < near < 0.2:
            break
    else:  # the seed is fixed: not finding one is a change in the scene or the distances, not luck
        raise AssertionError("no random configuration 5-20 cm from the face in 4,000 draws")
    mon.reset()
    mon.feed(qs, np.zeros(6), np.zeros(6))
    step = qs + np.array([0.0, 0.0, 0.0, 0.0, 0.0, 0.0]) + 0.01 * np.sign(rng.uniform(-1, 1, 6))  # ~0.5 m/s TCP
    found = mon.feed(step, np.zeros(6), np.zeros(6))
    assert "near_user_speed" in {v["check"] for v in found} or "velocity_fd" in {v["check"] for v in found}


def test_joint_stream_checker_counts():
    t, q, qd, qdd = quintic([0.0] * 6, [0.1] * 6, 1.0)
    assert sum(check_joint_stream(LIM, q, qd, qdd).values()) == 0
    q2 = q.copy()
    q2[10, 1] = 5.0
    assert check_joint_stream(LIM, q2, qd, qdd)["position"] == 1
    assert random_goal(np.random.default_rng(0)) and SCENES


# -- end to end: the simulated arm's monitor on what it actually receives ------------------------------
@pytest.mark.e2e
def test_streamed_real_plans_and_stops_pass_the_arms_monitor(tmp_path):
    import json
    import time

    from harness.invariant_cases import flange_xyz, polyline_distance
    from harness.e2e_helpers import Recorder, execute_until_done, retry_on_stall
    from harness.procs import free_port, plan_from_arm, ready_client, service, sim_arm, wait_for

    port = free_port()
    with service(tmp_path, port, factory="planner.api:Planner", heartbeat_ms=250), sim_arm(tmp_path, port, watchdog_cycles=60):
        c = ready_client(port, timeout=90)
        last = {}
        sent: list[dict] = []  # every setpoint on the wire, as an outside client sees them
        sub = c.session.declare_subscriber(c.keys.state, lambda s: last.update(json.loads(s.payload.to_bytes())))
        sub_sp = c.session.declare_subscriber(c.keys.setpoints, lambda s: sent.append(json.loads(s.payload.to_bytes())))
        rec = Recorder(c)
        try:
            before = wait_for(lambda: dict(last) if last else None, 10, "arm state")
            plan, ex, done, tries = execute_until_done(c, [0.5, -0.3, -0.5, 0.4, 0.3, 0.6], timeout=60, rec=rec)
            started = next(e for e in ex.events() if e["event"] == "started")
            assert started["scene"] == "default" and started["goal"] == "joints"
            # a stop mid-motion: the stop profile is monitored too (one retry, on a measured stall only)
            early: list = []
            for attempt in range(2):
                t_from = time.monotonic()
                home, far = np.array([0.0, 0.0, -0.2, 0.0, 0.3, 0.0]), np.array([0.5, -0.3, -0.5, 0.4, 0.3, 0.6])
                goal = home if np.abs(np.array(c.status()["arm"]["q"]) - home).max() > 0.5 else far
                plan2 = plan_from_arm(c, goal.tolist())
                ex2 = c.execute(plan2["plan_id"])
                time.sleep(0.6)
                c.stop("test")
                ev2 = ex2.wait(20)
                if ev2["event"] == "stopped":
                    break
                retry_on_stall(early, rec, t_from, ev2, "the execution stopped by the test")
                wait_for(lambda: c.status()["state"] == "idle" and max(abs(v) for v in last["qd"]) < 0.01, 10, "idle")
            time.sleep(0.3)
            after = dict(last)
            n = after["monitored"] - before["monitored"]
            print(f"\narm monitor: {n} setpoints checked, violations {after['invariant_violations']}; "
                  f"runs {done['event']}/{ev2['event']}")
            assert n >= 0.99 * plan["n_setpoints"]
            assert after["invariant_violations"] == 0
            # the stop as received: every setpoint after the stop within 1 mm of the planned path at
            # the flange (pinocchio FK, the plan's own setpoints as the polyline), then the arm at rest
            assert ev2["event"] == "stopped", ev2
            mine = [d for d in sent if d["execution_id"] == ex2.execution_id]
            traj = np.asarray(c.fetch(plan2["plan_id"], timeout=30)["q"])
            Q = np.asarray([d["q"] for d in mine])
            dist = polyline_distance(flange_xyz(traj), flange_xyz(Q))
            print(f"stop on the wire: {len(mine)} of the plan's {len(traj)} setpoints sent, max flange distance "
                  f"from the plan {dist.max() * 1e3:.4f} mm")
            assert len(mine) < len(traj)  # it really stopped before the end
            assert dist.max() <= 1e-3
            assert np.all(np.asarray(mine[-1]["qd"]) == 0) and np.all(np.asarray(mine[-1]["qdd"]) == 0)
            assert max(abs(v) for v in last["qd"]) < 0.05  # the arm at rest
        finally:
            rec.close()
            sub_sp.undeclare()
            sub.undeclare()
            c.close()
