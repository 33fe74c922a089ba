"""Randomized safety-invariant cases (issue 8 §1), shared by tests/reliability and bench/bench_reliability.py.

* ruckig stop and connection streams from random (consistent) states, checked by
  ``clients.invariants.check_joint_stream`` (limits and finite differences);
* full plans to random reachable goals with random payloads and scenes, each stream checked by the
  independent ``InvariantMonitor`` (MuJoCo dynamics and distances).
"""

from __future__ import annotations

import numpy as np

from clients.invariants import InvariantMonitor, check_joint_stream, scene_document
from planner.robot_model import RobotModel
from service.executor import ruckig_connect, ruckig_stop

LIM = RobotModel.default().limits
LO, HI = np.asarray(LIM.lower), np.asarray(LIM.upper)
V, A, J = (np.asarray(x) for x in (LIM.velocity, LIM.acceleration, LIM.jerk))
SCENES = ("default", "table", "shelf", "ground", "closet", "board")


def random_moving_state(rng: np.random.Generator):
    """A state a jerk-limited stream can be in: within limits, and able to stop its acceleration
    without passing the velocity limit (|qd + qdd|qdd|/2j| <= v), far enough from position limits."""
    # > the longest stop: v^2/2a + v a/2j = 1.14 rad from full speed, more when still accelerating
    # and when time-synchronized with a slower joint (measured max 1.4 rad)
    margin = 1.6
    q = rng.uniform(LO + margin, HI - margin)
    qdd = rng.uniform(-A, A)
    room = V - qdd**2 / (2 * J)
    qd = rng.uniform(-1, 1, 6) * room * 0.999
    qd = np.where(np.sign(qd) == np.sign(qdd), qd, qd)  # either direction is consistent within `room`
    return q, qd, qdd


def stop_case(rng: np.random.Generator) -> dict[str, int]:
    q, qd, qdd = random_moving_state(rng)
    Q, QD, QDD = ruckig_stop(LIM, q, qd, qdd)
    Q, QD, QDD = np.vstack([q, Q]), np.vstack([qd, QD]), np.vstack([qdd, QDD])
    out = check_joint_stream(LIM, Q, QD, QDD)
    out["not_at_rest"] = int(np.abs(QD[-1]).max() > 1e-9 or np.abs(QDD[-1]).max() > 1e-9)
    return out


def connect_case(rng: np.random.Generator) -> dict[str, int]:
    a = rng.uniform(LO, HI)
    span = rng.choice([0.01, 0.1, 1.0, 5.0])
    b = np.clip(a + rng.uniform(-span, span, 6), LO, HI)
    Q, QD, QDD = ruckig_connect(LIM, a, b)
    Q, QD, QDD = np.vstack([a, Q]), np.vstack([np.zeros(6), QD]), np.vstack([np.zeros(6), QDD])
    out = check_joint_stream(LIM, Q, QD, QDD)
    out["goal_missed"] = int(np.abs(Q[-1] - b).max() > 1e-8 or np.abs(QD[-1]).max() > 1e-9)
    return out


def random_goal(rng: np.random.Generator) -> list[float]:
    lo = np.maximum(LO, -np.pi)
    hi = np.minimum(HI, np.pi)
    return rng.uniform(lo, hi).round(4).tolist()


_MONITORS: dict = {}


def monitor_for(scene: str, payload: float, goal_kind: str) -> InvariantMonitor:
    key = (scene, round(payload, 6), goal_kind)
    if key not in _MONITORS:
        if len(_MONITORS) > 32:
            _MONITORS.clear()
        _MONITORS[key] = InvariantMonitor(scene_doc=scene_document(scene), payload_kg=payload,
                                          check_groups=("user", "wheelchair") if goal_kind == "adl" else None)
    return _MONITORS[key]


def plan_case(planner_for, rng: np.random.Generator, seed: int) -> dict:
    """One random plan; its stream checked independently. planner_for(scene) -> Planner."""
    scene = str(rng.choice(SCENES))
    payload = float(rng.choice([0.0, 0.0, 0.2, 0.5, 1.0, 1.5]))
    planner = planner_for(scene)

    def free() -> list[float]:  # a reachable goal: within limits and collision-free (the planner's own check)
        for _ in range(50):
            q = random_goal(rng)
            if not planner.check(q)["collision"]:
                return q
        return q

    start = free() if rng.random() < 0.3 else [0.0] * 6
    doc = {"joints": free(), "start": start, "payload_kg": payload, "scene": scene, "seed": seed}
    res = planner.plan(doc)
    if not res.ok:
        return {"ok": False, "code": res.to_dict().get("error", {}).get("code"), "doc": doc}
    tr = res.trajectory()
    mon = monitor_for(scene, payload, "joints")
    v = mon.check_stream(np.asarray(tr["q"]), np.asarray(tr["qd"]), np.asarray(tr["qdd"]), stream_id=str(seed))
    return {"ok": True, "doc": doc, "samples": len(tr["q"]), "violations": v,
            "max_torque_ratio": mon.stats.max_torque_ratio, "max_speed_ratio": mon.stats.max_speed_ratio}
