"""mplib 0.2.1 worker (runs in .venv-peers/mplib, numpy < 2). Our URDF (J1/J4/J6 at +-pi) and
SRDF, the scene's primitives (grown by their margins) as mplib FCL objects, our joint velocity and
acceleration limits passed to its TOPP. Timed: ``Planner.plan_qpos`` (OMPL RRTConnect + simplify
+ TOPP-RA), with ``time_step`` = 4 ms so its samples are the 4 ms setpoints we check.
"""

from __future__ import annotations

import json
import os
import sys
import time

import numpy as np

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
from protocol import inflate, serve  # noqa: E402

import mplib  # noqa: E402
from mplib import Pose  # noqa: E402
from mplib.collision_detection import fcl  # noqa: E402

DT = 0.004


def _geom(shape, size):
    if shape == "box":
        return fcl.Box(*size)
    if shape == "sphere":
        return fcl.Sphere(size[0])
    if shape == "capsule":
        return fcl.Capsule(size[0], size[1])
    if shape == "cylinder":
        return fcl.Cylinder(size[0], size[1])
    raise ValueError(shape)


def _pose(d):
    return Pose(np.asarray(d["position"], float), np.asarray(d["quaternion_wxyz"], float))


class MplibWorker:
    def __init__(self, meta):
        self.meta = meta
        self.planners = {}
        self.info = {"mplib": getattr(mplib, "__version__", "0.2.1"), "numpy": np.__version__,
                     "rrt_range": 0.1, "note": "plan_qpos defaults except limits and time_step"}

    def planner(self, scene: str, attached: dict | None, allow: list):
        key = (scene, json.dumps(attached, sort_keys=True), json.dumps(allow))
        if key in self.planners:
            return self.planners[key]
        m = self.meta
        p = mplib.Planner(urdf=m["urdf"], srdf=m["srdf"], move_group="link6",
                          joint_vel_limits=np.asarray(m["joint_velocity"]),
                          joint_acc_limits=np.asarray(m["joint_acceleration"]))
        with open(os.path.join(m["scene_dir"], f"{scene}.json")) as f:
            doc = json.load(f)
        names = []
        for b in doc["bodies"]:
            size = inflate(b["shape"], b["size"], b["margin_m"])
            obj = fcl.FCLObject(b["name"], _pose(b["pose"]), [fcl.CollisionObject(_geom(b["shape"], size))], [Pose()])
            p.planning_world.add_object(obj)
            names.append(b["name"])
        acm = p.planning_world.get_allowed_collision_matrix()
        for a, b in m["arm_world_acm"]:
            acm.set_entry(a, b, True)
        if attached is not None:
            T6 = np.asarray(m["tcp_offset"]) @ _matrix(attached["pose"])
            size = inflate(attached["shape"], attached["size"], attached["margin_m"])
            touch = ["link6", "gripper"] + [x for pair in allow for x in pair if x in m["links"]]
            p.planning_world.attach_object(attached["name"], _geom(attached["shape"], size), p.robot.get_name(),
                                           p.link_name_2_idx["link6"], Pose(T6), sorted(set(touch)))
        for a, b in allow:
            acm.set_entry(a, b, True)
        # time the TOPP stage inside plan_qpos and keep the path it was given
        orig = p.TOPP
        rec = {}

        def timed_topp(path, step=0.1, verbose=False):
            rec["path"] = np.array(path)
            t0 = time.perf_counter()
            try:
                return orig(path, step, verbose)
            finally:
                rec["topp_s"] = time.perf_counter() - t0

        p.TOPP = timed_topp
        self.planners[key] = (p, rec)
        return self.planners[key]

    def plan(self, prob, budget_s, seed):
        p, rec = self.planner(prob["scene"], prob.get("attached"), prob.get("allow") or [])
        rec.clear()
        start, goal = np.asarray(prob["start"], float), np.asarray(prob["goal"], float)
        np.random.seed(seed)  # mplib exposes no OMPL seed; its runs are not reproducible
        t0 = time.perf_counter()
        res = p.plan_qpos([goal], start, time_step=DT, planning_time=budget_s)
        dt = time.perf_counter() - t0
        out = {"plan_time_s": dt, "status": res["status"]}
        if res["status"] != "Success":
            out["ok"] = False
            out["error"] = res["status"]
            return out
        Q = np.asarray(res["position"])
        T = np.asarray(res["time"])
        # untimed: does mplib's own checker flag its own 4 ms samples?
        own = 0
        for q in Q:
            if p.check_for_collision(p.planning_world.check_collision, q):
                own += 1
        out.update(ok=True, t=T.tolist(), q=Q.tolist(), duration_s=float(res["duration"]),
                   path=rec.get("path", np.zeros((0, 6))).tolist(),
                   stage_s={"path": dt - rec.get("topp_s", 0.0), "parameterize": rec.get("topp_s", 0.0)},
                   own_checker_colliding_samples=own)
        return out


def _matrix(pose):
    from protocol import pose_matrix

    return np.asarray(pose_matrix(pose))


if __name__ == "__main__":
    serve(MplibWorker)
