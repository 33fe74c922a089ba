"""The preview of a planned motion: wheelchair, user and environment outlines plus the gripper's path,
as a top view and a side view (2-D polygons in metres, the page draws them as SVG).

Computed server side from the service's trajectory file (joint positions every 4 ms) with the
project's kinematics and the scene export, transformed into the wheelchair frame (x forward, y to the
user's left, z up, floor level).

Views (screen u to the right, v down, metres):
- top, seen from above with the driving direction up:   u = -y, v = -x
- side, seen from the user's right (the arm's side):     u =  x, v = -z
"""

from __future__ import annotations

import math
from functools import lru_cache

import numpy as np

from .words import clearance_lines, step_text, thing

VIEWS = ("top", "side")
MAX_PATH_POINTS = 400


def _quat_matrix(w, x, y, z) -> np.ndarray:
    n = math.sqrt(w * w + x * x + y * y + z * z) or 1.0
    w, x, y, z = w / n, x / n, y / n, z / n
    return np.array([[1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
                     [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
                     [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)]])


def project(P: np.ndarray, view: str) -> np.ndarray:
    P = np.atleast_2d(np.asarray(P, float))
    if view == "top":
        return np.stack([-P[:, 1], -P[:, 0]], axis=1)
    return np.stack([P[:, 0], -P[:, 2]], axis=1)


def _circle(center: np.ndarray, r: float, n: int = 20) -> np.ndarray:
    a = np.linspace(0, 2 * np.pi, n, endpoint=False)
    return center[None, :] + r * np.stack([np.cos(a), np.sin(a)], axis=1)


def _rim(R: np.ndarray, c: np.ndarray, r: float, n: int = 20) -> np.ndarray:
    a = np.linspace(0, 2 * np.pi, n, endpoint=False)
    local = np.stack([r * np.cos(a), r * np.sin(a), np.zeros_like(a)], axis=1)
    return c[None, :] + local @ R.T


def hull(P: np.ndarray) -> np.ndarray:
    """Convex hull (monotone chain) of 2-D points, counter-clockwise."""
    pts = sorted(set(map(tuple, np.round(P, 5))))
    if len(pts) <= 2:
        return np.array(pts)

    def cross(o, a, b):
        return (a[0] - o[0]) * (b[1] - o[1]) - (a[1] - o[1]) * (b[0] - o[0])

    lower, upper = [], []
    for p in pts:
        while len(lower) >= 2 and cross(lower[-2], lower[-1], p) <= 0:
            lower.pop()
        lower.append(p)
    for p in reversed(pts):
        while len(upper) >= 2 and cross(upper[-2], upper[-1], p) <= 0:
            upper.pop()
        upper.append(p)
    return np.array(lower[:-1] + upper[:-1])


def outline(body: dict, view: str) -> np.ndarray:
    """The body's silhouette in a view (convex: every primitive is convex)."""
    pos = np.asarray(body["pose"]["position"], float)
    R = _quat_matrix(*body["pose"]["quaternion_wxyz"])
    size = body["size"]
    shape = body["shape"]
    if shape == "sphere":
        return _circle(project(pos, view)[0], float(size[0]))
    if shape == "box":
        h = np.asarray(size, float) / 2
        corners = np.array([[sx * h[0], sy * h[1], sz * h[2]] for sx in (-1, 1) for sy in (-1, 1) for sz in (-1, 1)])
        return hull(project(pos + corners @ R.T, view))
    r, length = float(size[0]), float(size[1])
    axis = R[:, 2] * length / 2
    if shape == "capsule":
        pts = np.vstack([_circle(project(pos + s * axis, view)[0], r) for s in (-1, 1)])
    else:  # cylinder
        pts = np.vstack([project(_rim(R, pos + s * axis, r), view) for s in (-1, 1)])
    return hull(pts)


def _kind(body: dict) -> str:
    g = body.get("group") or ""
    if g in ("wheelchair", "user"):
        return g
    return "environment"


def _scene(name: str):
    from planner.scene import Scene

    return Scene.load(name)  # cached by the loader (and refreshed when the scene file changes)


@lru_cache(maxsize=1)
def _kin():
    from planner.kinematics import Kinematics

    return Kinematics()


def scene_shapes(scene_name: str) -> dict:
    """Outlines of every scene body in both views, back to front (the floor is drawn as a line)."""
    sc = _scene(scene_name)
    bodies = [b for b in sc.export("wheelchair")["bodies"] if b["name"] != "floor"]
    out = {}
    for view in VIEWS:
        items = []
        for b in bodies:
            poly = outline(b, view)
            pos = np.asarray(b["pose"]["position"], float)
            depth = pos[2] + float(np.max(b["size"])) / 2 if view == "top" else -pos[1]
            items.append((depth, {"name": b["name"], "kind": _kind(b), "label": thing(b["name"]),
                                  "points": np.round(poly, 4).tolist()}))
        items.sort(key=lambda t: t[0])
        out[view] = [d for _, d in items]
    return out


def to_wheelchair(scene_name: str, T_base: np.ndarray) -> np.ndarray:
    return _scene(scene_name).to_wheelchair(T_base)


def tcp_points(scene_name: str, Q) -> np.ndarray:
    """TCP positions (wheelchair frame) for joint rows Q (N, 6)."""
    T = _kin().tcp_batch(np.asarray(Q, float))
    return to_wheelchair(scene_name, T)[:, :3, 3]


def arm_points(scene_name: str, q) -> np.ndarray:
    """The arm as a polyline: base, each joint frame origin, TCP (wheelchair frame)."""
    F = _kin().link_frames_batch(np.asarray(q, float)[None])[0]
    F = to_wheelchair(scene_name, F)
    base = to_wheelchair(scene_name, np.eye(4))[:3, 3]
    return np.vstack([base, F[:, :3, 3]])


def _describe(scene_name: str, P: np.ndarray) -> str:
    """Where the gripper goes, in words relative to the user (wheelchair frame)."""

    def where(p):
        x, y, z = p
        fwd = f"{abs(x) * 100:.0f} cm {'in front of' if x >= 0 else 'behind'} the seat centre"
        side = f"{abs(y) * 100:.0f} cm to your {'left' if y >= 0 else 'right'}"
        return f"{fwd}, {side}, {z * 100:.0f} cm above the floor"

    return f"The gripper starts {where(P[0])} and ends {where(P[-1])}. Its highest point is {P[:, 2].max() * 100:.0f} cm " \
           f"and its lowest {P[:, 2].min() * 100:.0f} cm above the floor."


@lru_cache(maxsize=8)
def _user_checker(scene_name: str):
    """A checker of the arm against the seated user's bodies only."""
    from dataclasses import replace

    from planner.collision import CollisionChecker
    from planner.scene import Scene

    sc = _scene(scene_name)
    return CollisionChecker(Scene(replace(sc.spec, bodies=tuple(b for b in sc.spec.bodies if b.group == "user"))))


def _carried(scene_name: str, name: str, q_grasp):
    """The object a segment carries, from the trajectory file: a named object (objects.yaml), or a scene
    body picked up (``carried_<body>``), held where it was when the segment began. None if unknown."""
    from planner.collision import AttachedObject
    from core.errors import InvalidInput
    from core.poses import Pose

    sc = _scene(scene_name)
    body = name.removeprefix("carried_")
    if name.startswith("carried_") and body in sc.index:
        b = sc.body(body)
        T_tcp = _kin().tcp(np.asarray(q_grasp, float))
        return AttachedObject(name, b.shape, tuple(b.size), Pose.from_matrix(np.linalg.inv(T_tcp) @ b.T))
    try:
        return AttachedObject.named(name)
    except InvalidInput:
        return None


def user_clearance_m(scene_name: str, traj: dict, idx: np.ndarray) -> float | None:
    """The smallest clearance (distance less the safety margin, as the planner checks it) between the
    arm, with what it carries in each segment, and the user, over the setpoints ``idx``; None when a
    carried object cannot be known from the file (then the page states only the plan's clearance)."""
    Q, t = np.asarray(traj["q"], float), np.asarray(traj.get("t") or [], float)
    segs = [sg for sg in traj.get("segments") or [] if isinstance(sg, dict)]
    if len(t) != len(Q) or not segs:
        segs, t = [{"t_start": -1.0, "t_end": math.inf, "attached": None}], np.zeros(len(Q))
    best = math.inf
    for sg in segs:
        inside = (t >= sg["t_start"] - 1e-9) & (t <= sg["t_end"] + 1e-9)
        sel = idx[inside[idx]]
        if not len(sel):
            continue
        checker = _user_checker(scene_name)
        if sg.get("attached"):
            obj = _carried(scene_name, sg["attached"], Q[np.argmax(inside)])
            if obj is None:
                return None
            checker = checker.with_attached(obj)
        best = min(best, float(checker.clearances(Q[sel]).min()))
    return None if not math.isfinite(best) else best


def build_preview(traj: dict, summary: dict, title: str) -> dict:
    """Everything the page draws for one plan (small: a few tens of kB)."""
    scene_name = traj.get("scene") or summary.get("scene") or "default"
    if scene_name in ("none", ""):
        scene_name = "default"
    Q = np.asarray(traj["q"], float)
    step = max(1, int(math.ceil(len(Q) / MAX_PATH_POINTS)))
    idx = np.unique(np.r_[np.arange(0, len(Q), step), len(Q) - 1])
    P = tcp_points(scene_name, Q[idx])
    shapes = scene_shapes(scene_name)
    arm0, arm1 = arm_points(scene_name, Q[0]), arm_points(scene_name, Q[-1])
    views = {}
    for view in VIEWS:
        path = project(P, view)
        allpts = [path, project(arm0, view), project(arm1, view)] + [np.asarray(s["points"]) for s in shapes[view]]
        allpts = np.vstack([a for a in allpts if len(a)])
        lo, hi = allpts.min(axis=0), allpts.max(axis=0)
        if view == "side":
            hi[1] = max(hi[1], 0.0)  # keep the floor in sight
        pad = 0.06
        views[view] = {
            "bounds": np.round([lo[0] - pad, lo[1] - pad, hi[0] - lo[0] + 2 * pad, hi[1] - lo[1] + 2 * pad], 4).tolist(),
            "shapes": shapes[view],
            "path": np.round(path, 4).tolist(),
            "arm_start": np.round(project(arm0, view), 4).tolist(),
            "arm_end": np.round(project(arm1, view), 4).tolist(),
        }
    segs = summary.get("segments") or traj.get("segments") or []
    steps = [step_text(s["label"]) for s in segs if isinstance(s, dict) and s.get("label")]
    duration = float(summary.get("duration_s") or len(Q) * float(traj.get("dt", 0.004)))
    clearance = summary.get("min_clearance_m")
    to_user = user_clearance_m(scene_name, traj, np.arange(len(Q)))  # every setpoint, as the planner verifies
    return {
        "plan_id": summary.get("plan_id") or traj.get("plan_id"),
        "title": title,
        "scene": scene_name,
        "duration_s": round(duration, 2),
        "steps": steps,
        "min_clearance_cm": None if clearance is None else round(float(clearance) * 100, 1),
        # the user apart from everything else: "0.6 cm" is often the table the cup stands on, not the person
        "user_clearance_cm": None if to_user is None else round(to_user * 100, 1),
        "clearance_text": clearance_lines(None if to_user is None else to_user * 100,
                                          None if clearance is None else float(clearance) * 100),
        "description": _describe(scene_name, P),
        "views": views,
    }


def live_point(scene_name: str, q) -> dict:
    """The arm's reported TCP in both views (for the live marker while moving)."""
    p = tcp_points(scene_name, np.asarray(q, float)[None])
    return {v: np.round(project(p, v)[0], 4).tolist() for v in VIEWS}
