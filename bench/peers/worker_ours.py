"""Our planner as a harness worker (main .venv). Timed: ``Planner.plan`` (goal ranking, OMPL
RRTConnect + shortcutting, TOPP-RA with torque and near-user limits, ruckig 250 Hz setpoints and
the verification of every setpoint); its per-stage ``timing_ms`` is returned for the profile.
ADL segments that carry an object go through the same pipeline with that segment's carried object
and allowed contacts (``PlanningPipeline.run``, what ``Planner.plan`` calls)."""

from __future__ import annotations

import os
import sys
import time

import numpy as np

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
from protocol import serve  # noqa: E402

from core.poses import Pose  # noqa: E402
from planner.api import Planner  # noqa: E402
from planner.collision import AttachedObject  # noqa: E402
from planner.path_planning import PlannerSettings  # noqa: E402
from planner.pipeline import SegmentGoal  # noqa: E402


class OursWorker:
    def __init__(self, meta):
        self.p = Planner()
        self.info = {"planner": "RRTConnect", "pipeline": "plan_free + TOPP-RA + ruckig + verify"}

    def plan(self, prob, budget_s, seed):
        att = prob.get("attached")
        t0 = time.perf_counter()
        if att is None:
            res = self.p.plan({"joints": prob["goal"], "start": prob["start"], "seed": seed, "time_budget_s": budget_s,
                               "scene": prob["scene"], "payload_kg": prob.get("payload_kg", 0.0)})
        else:
            pipe = self.p.pipeline(prob["scene"])
            obj = AttachedObject(att["name"], att["shape"], tuple(att["size"]), Pose.from_dict(att["pose"]), att["margin_m"])
            g = SegmentGoal("free", prob.get("label", "segment"), joints=np.asarray(prob["goal"]), payload_kg=prob.get("payload_kg", 0.0),
                            attached=obj, allow=tuple(tuple(x) for x in prob.get("allow", [])))
            res = pipe.run({"id": prob["id"]}, np.asarray(prob["start"]), [g], PlannerSettings("RRTConnect", budget_s, seed), prob["scene"])
        dt = time.perf_counter() - t0
        out = {"plan_time_s": dt, "timing_ms": res.timing_ms, "reason": res.reason}
        if not res.ok:
            out.update(ok=False, error=res.reason, message=(res.error or {}).get("message", ""))
            return out
        s = res.stream
        rep = res.segments[0].report
        out.update(ok=True, t=s.t.tolist(), q=s.q.tolist(), duration_s=float(s.duration),
                   path=res.segments[0].path.waypoints.tolist(), path_kind=res.segments[0].path.kind,
                   verification={"ok": bool(rep.ok), "reason": rep.reason, "max_torque_ratio": float(rep.max_torque_ratio),
                                 "max_velocity_ratio": float(rep.max_velocity_ratio),
                                 "max_acceleration_ratio": float(rep.max_acceleration_ratio),
                                 "peak_torque_nm": [float(v) for v in rep.peak_torque_nm],
                                 "min_clearance_m": rep.min_clearance_m, "max_tcp_speed_mps": float(rep.max_tcp_speed_mps)})
        return out


if __name__ == "__main__":
    serve(OursWorker)
