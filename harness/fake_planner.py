"""A stand-in planner for service tests: quintic joint motions sampled at 4 ms, within limits.

Same API as ``planner.api.Planner`` (``plan`` -> result with ``ok``, ``to_dict``, ``trajectory``).
Test hooks in the request's ``"planner"`` field: ``"sleep:S"`` plans slowly (busy-queue tests).
"""

from __future__ import annotations

import hashlib
import math
import json
import time
from dataclasses import dataclass

import numpy as np

from core.arm import DT
from core.errors import InvalidInput
from planner.robot_model import JOINT_NAMES, RobotModel


def quintic(q0, q1, duration: float, dt: float = DT):
    """Rest-to-rest minimum-jerk motion sampled every dt, both ends included."""
    q0, q1 = np.asarray(q0, float), np.asarray(q1, float)
    n = int(round(duration / dt))
    t = np.arange(n + 1) * dt
    s = t / (n * dt)
    T = n * dt
    p = 10 * s**3 - 15 * s**4 + 6 * s**5
    v = (30 * s**2 - 60 * s**3 + 30 * s**4) / T
    a = (60 * s - 180 * s**2 + 120 * s**3) / T**2
    d = q1 - q0
    return t, q0 + np.outer(p, d), np.outer(v, d), np.outer(a, d)


def trajectory_doc(q0, q1, duration: float, goal: dict | None = None, scene: str = "none",
                   payload_kg: float = 0.0) -> dict:
    t, q, qd, qdd = quintic(q0, q1, duration)
    return {"joint_names": list(JOINT_NAMES), "dt": DT, "t": t.tolist(), "q": q.tolist(), "qd": qd.tolist(),
            "qdd": qdd.tolist(), "tau": np.zeros_like(q).tolist(), "scene": scene, "payload_kg": payload_kg,
            "goal": goal or {"joints": list(map(float, q1))}}


@dataclass(frozen=True)
class FakeResult:
    ok: bool
    summary: dict
    traj: dict | None

    def to_dict(self) -> dict:
        return self.summary

    def trajectory(self) -> dict:
        return self.traj


class FakePlanner:
    def __init__(self):
        self.limits = RobotModel.default().limits

    def plan(self, doc: dict) -> FakeResult:
        hook = doc.get("planner", "")
        if hook.startswith("sleep:"):
            time.sleep(float(hook.split(":")[1]))
        if "joints" not in doc:
            return FakeResult(False, {"ok": False, "error": {"code": "unreachable", "message": "fake planner: joints goals only"}}, None)
        q1 = np.asarray(doc["joints"], float)
        if not self.limits.within_position(q1):
            raise InvalidInput("joints outside the joint limits", code="joint_limits")
        q0 = np.asarray(doc.get("start", [0.0] * 6), float)
        # 0.6 rad/s peak joint speed: quintic peak velocity is 1.875 d / T
        # quintic peaks: jerk 60 d / T^3, acceleration 5.78 d / T^2 (kept at 90 % of the limits)
        d = float(np.max(np.abs(q1 - q0)))
        jmax, amax = min(self.limits.jerk), min(self.limits.acceleration)
        duration = max(0.4, d * 1.875 / 0.6, (60 * d / (0.9 * jmax)) ** (1 / 3), (5.78 * d / (0.9 * amax)) ** 0.5)
        duration = math.ceil(duration / DT) * DT
        # the request's scene and payload are carried (the service verifies connections against them), not checked
        traj = trajectory_doc(q0, q1, duration, {k: doc[k] for k in ("joints",)}, doc.get("scene", "none"),
                              float(doc.get("payload_kg", 0.0)))
        pid = hashlib.sha1(json.dumps(doc, sort_keys=True).encode()).hexdigest()[:12]
        n = len(traj["t"])
        summary = {"ok": True, "plan_id": pid, "duration_s": traj["t"][-1], "dt": DT, "n_setpoints": n,
                   "timing_ms": {"ik": 0, "path": 0, "parameterize": 0, "setpoints": 0, "verify": 0, "total": 0},
                   "peak_torque_nm": [0.0] * 6, "energy_j": 0.0, "min_clearance_m": 1.0, "goal_error_m": 0.0}
        return FakeResult(True, summary, traj)

    def feasibility(self, doc: dict) -> dict:
        """Joint goals are feasible, others not; echoes the goal-set options (mode, seed, variant) it was given.

        A goal's ``"planner": "sleep:S"`` takes S seconds (fan-out tests: goals in flight when an instance dies).
        """
        results = []
        for i, g in enumerate(doc["goals"]):
            hook = g.get("planner", "")
            if hook.startswith("sleep:"):
                time.sleep(float(hook.split(":")[1]))
            r = {"id": g.get("id", str(i)), "feasible": "joints" in g, "reason": "ok" if "joints" in g else "unreachable",
                 "detail": "", "mode": g.get("mode", doc.get("mode", "plan")), "seed": g.get("seed", doc.get("seed", 1))}
            r.update({k: g[k] for k in ("user_size", "mount") if k in g})
            results.append(r)
        return {"ok": True, "results": results, "summary": {"n": len(doc["goals"])}}
