"""Randomized safety-invariant cases (issue 8 §1), shared by tests/reliability and bench/bench_reliability.py.

* path-keeping stops (planner/stopping.py) from random setpoints of streams between random
  configurations anywhere in the joint range, joints at their limits included, and the executor's
  slow connection streams, checked by ``clients.invariants.check_joint_stream`` (limits and finite
  differences);
* full plans to random reachable goals with random payloads and scenes, each stream checked by the
  independent ``InvariantMonitor`` (MuJoCo dynamics and distances).
"""

from __future__ import annotations

import numpy as np
import pinocchio as pin

from clients.invariants import InvariantMonitor, check_joint_stream, scene_document
from planner.robot_model import RobotModel
from planner.setpoints import ArmState, connect
from planner.stopping import ON_PATH, STREAM, PathStopPlanner
from service.executor import ruckig_connect

LIM = RobotModel.default().limits
LO, HI = np.asarray(LIM.lower), np.asarray(LIM.upper)
V, A, J = (np.asarray(x) for x in (LIM.velocity, LIM.acceleration, LIM.jerk))
SCENES = ("default", "table", "shelf", "ground", "closet", "board")


def random_configuration(rng: np.random.Generator, at_limit: float = 0.3) -> np.ndarray:
    """Anywhere within the joint limits; each joint exactly at one of its limits with probability ``at_limit``."""
    q = rng.uniform(LO, HI)
    pick = rng.random(6) < at_limit
    return np.where(pick, np.where(rng.random(6) < 0.5, LO, HI), q)


def stop_case(rng: np.random.Generator) -> dict[str, int]:
    """The path-keeping stop from a random setpoint of a jerk-limited stream between random configurations
    (anywhere, joints at their limits included, the stream running into a limit too); the stop is joined
    to the two setpoints before it, so a clamp or a jump shows as a finite-difference violation."""
    a = random_configuration(rng)
    span = rng.choice([0.05, 0.5, 2.0, 12.6])
    b = np.clip(a + rng.uniform(-span, span, 6), LO, HI)
    b = np.where(rng.random(6) < 0.3, np.where(b - a >= 0, HI, LO), b)  # run into a limit
    s = connect(ArmState.at_rest(a), b, LIM)
    stops = PathStopPlanner(s.q, s.qd, s.qdd, s.dt, LIM)
    speed = np.abs(s.qd).max(axis=1)
    k = int(rng.choice([0, len(s) - 1, len(s) - 2, int(np.argmax(speed)), int(rng.integers(0, len(s)))]))
    k = min(max(k, 0), len(s) - 1)
    st = stops.stop(k)
    head = s.q[max(k - 2, 0):k], s.qd[max(k - 2, 0):k], s.qdd[max(k - 2, 0):k]
    Q, QD, QDD = (np.vstack([h, x]) for h, x in zip(head, (st.stream.q, st.stream.qd, st.stream.qdd)))
    out = check_joint_stream(LIM, Q, QD, QDD)
    out["not_at_rest"] = int(np.abs(QD[-1]).max() > 1e-9 or np.abs(QDD[-1]).max() > 1e-9)
    out["not_from_setpoint"] = int(np.abs(st.stream.q[0] - s.q[k]).max() > 0)
    if st.method in (ON_PATH, STREAM):  # on the path: brute-force distance to the stream's polyline (chord error ~1e-7 rad)
        out["off_path"] = int(polyline_distance(s.q, st.stream.q).max() > 1e-5)
    STOP_METHODS[st.method.value] = STOP_METHODS.get(st.method.value, 0) + 1
    return out


STOP_METHODS: dict[str, int] = {}


def flange_xyz(Q) -> np.ndarray:
    """Flange positions (N, 3), base frame, by pinocchio's FK directly (not the planner's kinematics)."""
    model = RobotModel.default().pin_model
    data = model.createData()
    fid = model.getFrameId("flange")
    out = []
    for q in Q:
        pin.framesForwardKinematics(model, data, np.asarray(q, float))
        out.append(data.oMf[fid].translation.copy())
    return np.asarray(out)


def polyline_distance(P: np.ndarray, X: np.ndarray) -> np.ndarray:
    """Joint-space distance of each row of X to the polyline through the rows of P (every segment)."""
    A, B = P[:-1], P[1:]
    AB = B - A
    out = np.empty(len(X))
    for i, x in enumerate(X):
        u = np.clip(((x - A) * AB).sum(1) / np.maximum((AB * AB).sum(1), 1e-300), 0.0, 1.0)
        out[i] = np.linalg.norm(A + u[:, None] * AB - x, axis=1).min() if len(A) else np.linalg.norm(P[0] - x)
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
