"""pyroboplan 1.3.1 worker (runs in .venv-peers/pyroboplan: pin 4.0.0 needs numpy >= 2, so it cannot
share mplib's numpy < 2 environment). Our URDF (J1/J4/J6 at +-pi) through pinocchio's URDF parser,
the scene's primitives (grown by their margins) as coal geometry in its collision model, collision
pairs = every arm geometry vs every scene body plus the arm self pairs our ACM checks.

Timed: RRT-Connect (bidirectional) + ``shortcut_path`` + its trapezoidal-velocity trajectory with
our joint velocity and acceleration limits, sampled at 4 ms (the whole "give me a trajectory" call).
"""

from __future__ import annotations

import json
import os
import sys
import time

import numpy as np

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
from protocol import inflate, pose_matrix, serve  # noqa: E402

import coal  # noqa: E402
import pinocchio as pin  # noqa: E402
from pyroboplan.core.utils import check_collisions_at_state  # noqa: E402
from pyroboplan.planning.path_shortcutting import shortcut_path  # noqa: E402
from pyroboplan.planning.rrt import RRTPlanner, RRTPlannerOptions  # noqa: E402
from pyroboplan.trajectory.trapezoidal_velocity import TrapezoidalVelocityTrajectory  # noqa: E402

DT = 0.004
OPTIONS = dict(max_step_size=0.05, max_connection_dist=0.5, rrt_connect=True, bidirectional_rrt=True,
               goal_biasing_probability=0.1, fast_return=True)


def _geom(shape, size):
    if shape == "box":
        return coal.Box(*size)
    if shape == "sphere":
        return coal.Sphere(size[0])
    if shape == "capsule":
        return coal.Capsule(size[0], size[1])
    if shape == "cylinder":
        return coal.Cylinder(size[0], size[1])
    raise ValueError(shape)


def _se3(M):
    M = np.asarray(M, float)
    return pin.SE3(M[:3, :3], M[:3, 3])


def _disabled_self_pairs(srdf_path):
    import re

    txt = open(srdf_path).read()
    return {frozenset(p) for p in re.findall(r'link1="([^"]+)" link2="([^"]+)"', txt)}


class PyroboplanWorker:
    def __init__(self, meta):
        self.meta = meta
        self.model, self.base_cm, _ = pin.buildModelsFromUrdf(meta["urdf"])
        self.disabled = _disabled_self_pairs(meta["srdf"])
        self.models = {}
        import pyroboplan

        self.info = {"pyroboplan": getattr(pyroboplan, "__version__", "1.3.1"), "pin": pin.__version__,
                     "numpy": np.__version__, "options": OPTIONS, "shortcut": "shortcut_path(max_iters=100, max_step_size=0.05)",
                     "trajectory": "TrapezoidalVelocityTrajectory"}

    def _link(self, g):
        return self.model.frames[g.parentFrame].name

    def collision_model(self, scene: str, attached: dict | None, allow: list):
        key = (scene, json.dumps(attached, sort_keys=True), json.dumps(allow))
        if key in self.models:
            return self.models[key]
        m = self.meta
        cm = self.base_cm.copy()
        arm = list(range(cm.ngeoms))
        link_of = {i: self._link(cm.geometryObjects[i]) for i in arm}
        allowed = {frozenset(p) for p in allow} | {frozenset(p) for p in m["arm_world_acm"]}
        if attached is not None:
            T6 = np.asarray(m["tcp_offset"]) @ np.asarray(pose_matrix(attached["pose"]))
            size = inflate(attached["shape"], attached["size"], attached["margin_m"])
            j6 = self.model.getJointId("joint6")
            fid = self.model.getFrameId("link6")
            gid = cm.addGeometryObject(pin.GeometryObject(attached["name"], j6, fid, _se3(T6), _geom(attached["shape"], size)))
            arm.append(gid)
            link_of[gid] = attached["name"]
            allowed |= {frozenset((attached["name"], "link6")), frozenset((attached["name"], "gripper"))}
        with open(os.path.join(m["scene_dir"], f"{scene}.json")) as f:
            doc = json.load(f)
        world = []
        for b in doc["bodies"]:
            size = inflate(b["shape"], b["size"], b["margin_m"])
            gid = cm.addGeometryObject(pin.GeometryObject(b["name"], 0, 0, _se3(pose_matrix(b["pose"])), _geom(b["shape"], size)))
            world.append((gid, b["name"]))
        for i in arm:
            for gid, name in world:
                if frozenset((link_of[i], name)) not in allowed:
                    cm.addCollisionPair(pin.CollisionPair(i, gid))
        for a in arm:
            for b in arm:
                la, lb = link_of[a], link_of[b]
                if a < b and la != lb and frozenset((la, lb)) not in self.disabled and frozenset((la, lb)) not in allowed:
                    cm.addCollisionPair(pin.CollisionPair(a, b))
        self.models[key] = cm
        return cm

    def plan(self, prob, budget_s, seed):
        cm = self.collision_model(prob["scene"], prob.get("attached"), prob.get("allow") or [])
        start, goal = np.asarray(prob["start"], float), np.asarray(prob["goal"], float)
        lim_v = np.asarray(self.meta["joint_velocity"], float)
        lim_a = np.asarray(self.meta["joint_acceleration"], float)
        np.random.seed(seed)  # shortcut_path draws from numpy's global generator
        t0 = time.perf_counter()
        planner = RRTPlanner(self.model, cm, RRTPlannerOptions(max_planning_time=budget_s, rng_seed=seed, **OPTIONS))
        path = planner.plan(start, goal)
        t_rrt = time.perf_counter() - t0
        if not path:
            return {"ok": False, "plan_time_s": t_rrt, "error": "no path"}
        raw = [np.array(q) for q in path]
        t1 = time.perf_counter()
        short = shortcut_path(self.model, cm, [np.array(q) for q in path], max_iters=100, max_step_size=0.05)
        t2 = time.perf_counter()
        traj = TrapezoidalVelocityTrajectory(np.array(short).T, lim_v, lim_a)
        T, Q, _, _ = traj.generate(DT)
        t3 = time.perf_counter()
        Q = np.asarray(Q).T
        # untimed: does pyroboplan's own checker flag its own 4 ms samples?
        data, cdata = self.model.createData(), cm.createData()
        own = sum(bool(check_collisions_at_state(self.model, cm, q, data, cdata)) for q in Q)
        return {"ok": True, "plan_time_s": t3 - t0, "t": np.asarray(T).tolist(), "q": Q.tolist(),
                "duration_s": float(T[-1]), "path": np.array(short).tolist(), "raw_path": np.array(raw).tolist(),
                "stage_s": {"path": t_rrt, "shortcut": t2 - t1, "parameterize": t3 - t2},
                "own_checker_colliding_samples": int(own)}


if __name__ == "__main__":
    serve(PyroboplanWorker)
