"""Generate bench/peers/problems.json: the fixed, seeded problem set of the peer comparison.

    .venv/bin/python -m bench.peers.make_problems [--seed 9]

Per ADL region (scene): floor (ground), table, shelf, closet and in front of the user (default),
11 start/goal pairs: 4 from HOME, 4 from a configuration in front of the user, 3 within the region.
Every configuration is drawn uniformly within the joint limits with J1/J4/J6 in [-pi, pi] (the
range the peers are given), kept only when our CollisionChecker finds it valid (all margins) and
its TCP lies in the region. Then the free-space segments of the paper-feasible ADLs, taken from
our own plans (seed 1): start = first waypoint, goal = last, with the carried object and the
allowed contacts of that segment. Orientation-constrained (level) carries are left out: the peers
have no such constraint. ADLs that do not plan today are listed in the file with their reason.
"""

from __future__ import annotations

import argparse
import json
import math
from pathlib import Path

import numpy as np

from core.arm import HOME
from planner.api import Planner
from planner.collision import CollisionChecker
from planner.kinematics import Kinematics
from planner.robot_model import RobotModel
from planner.scene import Scene

HERE = Path(__file__).resolve().parent
OUT = HERE / "problems.json"
HANDOVER_WHEELCHAIR = (0.50, -0.30, 1.08)  # planner.adl_catalog.HANDOVER position

# region -> (scene, how the TCP region is defined)
REGIONS = {
    "floor": ("ground", "floor"),
    "table": ("table", "targets"),
    "shelf": ("shelf", "targets"),
    "closet": ("closet", "targets"),
    "user_front": ("default", "user_front"),
}
PER_REGION = {"home": 4, "front": 4, "within": 3}  # 11 per region
MIN_SEPARATION_RAD = 0.8


def wide_limits(robot: RobotModel) -> tuple[np.ndarray, np.ndarray]:
    lo, hi = np.array(robot.limits.lower), np.array(robot.limits.upper)
    for j in (0, 3, 5):
        lo[j], hi[j] = max(lo[j], -math.pi), min(hi[j], math.pi)
    return lo, hi


def wrap_pi(q: np.ndarray) -> np.ndarray:
    q = np.array(q, float)
    for j in (0, 3, 5):
        q[j] = (q[j] + math.pi) % (2 * math.pi) - math.pi
    return q


class RegionSampler:
    def __init__(self, scene_name: str, robot: RobotModel, rng: np.random.Generator):
        self.scene = Scene.load(scene_name)
        self.checker = CollisionChecker(self.scene, robot)
        self.kin = Kinematics(robot)
        self.rng = rng
        self.lo, self.hi = wide_limits(robot)
        floor_z = self.scene.to_base(np.eye(4))[2, 3]  # wheelchair frame origin is at floor level
        self.floor_z = float(floor_z)
        self.handover = self.scene.to_base(_translation(HANDOVER_WHEELCHAIR))[:3, 3]
        self.targets = [T[:3, 3] for T in self.scene.targets_base().values()]

    def in_region(self, P: np.ndarray, kind: str) -> np.ndarray:
        if kind == "floor":
            return (P[:, 2] < self.floor_z + 0.35) & (P[:, 0] > 0.05)
        if kind == "user_front":
            return np.linalg.norm(P - self.handover, axis=1) < 0.22
        d = np.min([np.linalg.norm(P - t, axis=1) for t in self.targets], axis=0)
        return d < 0.25

    def draw(self, kind: str, n: int) -> list[np.ndarray]:
        out: list[np.ndarray] = []
        for _ in range(400):
            Q = self.lo + self.rng.random((4000, 6)) * (self.hi - self.lo)
            P = self.kin.tcp_batch(Q)[:, :3, 3]
            Q = Q[self.in_region(P, kind)]
            if len(Q):
                Q = Q[self.checker.states_valid(Q)]
            out.extend(Q)
            if len(out) >= n:
                return out[:n]
        raise RuntimeError(f"{self.scene.name}: could not draw {n} valid configurations in region {kind!r}")


def _translation(p) -> np.ndarray:
    T = np.eye(4)
    T[:3, 3] = p
    return T


def region_problems(rng: np.random.Generator, robot: RobotModel) -> list[dict]:
    probs = []
    home = np.array(HOME)
    for region, (scene, kind) in REGIONS.items():
        s = RegionSampler(scene, robot, rng)
        goals = list(s.draw(kind, 150))
        fronts = s.draw("user_front", 10)
        count = [0]

        def next_goal(start):
            # about two problems in three need a detour (the straight joint move is blocked) when the
            # region has such goals: those are the problems where planners differ
            want_blocked = count[0] % 3 != 2
            count[0] += 1
            far = [i for i, g in enumerate(goals) if np.linalg.norm(g - start) >= MIN_SEPARATION_RAD]
            if not far:
                raise RuntimeError("ran out of goals")
            pick = far[0]
            if want_blocked:
                for i in far[:60]:
                    if not s.checker.motion_valid(start, goals[i]):
                        pick = i
                        break
            return goals.pop(pick)

        pairs = []
        for _ in range(PER_REGION["home"]):
            pairs.append(("home", home, next_goal(home)))
        for k in range(PER_REGION["front"]):
            pairs.append(("front", fronts[k], next_goal(fronts[k])))
        for _ in range(PER_REGION["within"]):
            a = next_goal(home)
            pairs.append(("within", a, next_goal(a)))
        for k, (src, a, b) in enumerate(pairs):
            probs.append({
                "id": f"{region}_{k:02d}", "group": region, "scene": scene, "source": src,
                "start": [float(v) for v in a], "goal": [float(v) for v in b],
                "straight_line_free": bool(s.checker.motion_valid(a, b)),
            })
    return probs


def adl_problems() -> tuple[list[dict], list[dict]]:
    from planner.adl_catalog import FEASIBLE_IN_PAPER

    p = Planner()
    probs, failed = [], []
    for adl in FEASIBLE_IN_PAPER:
        res = p.plan({"adl": adl, "seed": 1})
        if not res.ok:
            failed.append({"adl": adl, "reason": res.reason, "message": res.error.get("message", "")[:300]})
            continue
        k = 0
        for seg in res.segments:
            g = seg.goal
            if g.kind != "free" or g.level_tolerance_rad is not None:
                continue
            a, b = wrap_pi(seg.path.waypoints[0]), wrap_pi(seg.path.waypoints[-1])
            att = None
            if g.attached is not None:
                o = g.attached
                att = {"name": o.name, "shape": o.shape, "size": [float(v) for v in o.size], "pose": o.pose.to_dict(),
                       "margin_m": float(o.margin_m)}
            ck = p.pipeline(res.scene).checker_for(g.attached, g.allow)
            probs.append({
                "id": f"adl_{adl}_{k}", "group": "adl", "scene": res.scene, "source": "adl", "adl": adl, "label": g.label,
                "start": [float(v) for v in a], "goal": [float(v) for v in b], "payload_kg": float(g.payload_kg),
                "attached": att, "allow": [list(x) for x in g.allow],
                "straight_line_free": bool(ck.motion_valid(a, b)),
            })
            k += 1
    return probs, failed


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seed", type=int, default=9)
    ap.add_argument("--out", type=Path, default=OUT)
    args = ap.parse_args(argv)
    rng = np.random.default_rng(args.seed)
    robot = RobotModel.default()
    probs = region_problems(rng, robot)
    adl, failed = adl_problems()
    doc = {"seed": args.seed, "generator": "bench/peers/make_problems.py", "count": len(probs) + len(adl),
           "joint_range_note": "J1/J4/J6 in [-pi, pi] (the peers' URDF)", "adl_not_planned": failed,
           "problems": probs + adl}
    args.out.write_text(json.dumps(doc, indent=1))
    print(f"wrote {args.out}: {doc['count']} problems ({len(adl)} ADL segments; not planned: "
          f"{', '.join(f['adl'] for f in failed) or 'none'})")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
