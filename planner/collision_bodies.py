"""The collision checker's bodies: carried objects, the moving bodies (arm capsules and what the
gripper carries), the tables every checker of one scene shares (arm bodies, world bodies, the
scene's ACM, the static clearance memo), and the motion bounds of the moving bodies.

Frames and units are the checker's (``planner.collision``): metres, base frame, moving bodies in
their link frame (0 base, 1..6 link1..6, 7 TCP); motion bounds in m per rad.
"""

from __future__ import annotations

import math
import weakref
from dataclasses import dataclass, field

import fcl
import numpy as np

from collision_models.geometry import bounding_segment, fcl_geometry
from collision_models.loader import objects_table
from collision_models.spec import rotation_z_to
from core.errors import InvalidInput
from core.poses import Pose

from .robot_model import RobotModel
from .scene import Scene

_FRAME_INDEX = {"link_base": 0, **{f"link{i}": i for i in range(1, 7)}, "tcp": 7}


@dataclass(frozen=True)
class AttachedObject:
    """An object carried by the gripper; ``pose`` = object centre in the TCP frame (shape axis = local z)."""

    name: str
    shape: str
    size: tuple[float, ...]
    pose: Pose = field(default_factory=lambda: Pose((0.0, 0.0, 0.0), (1.0, 0.0, 0.0, 0.0)))
    margin_m: float = 0.01

    @staticmethod
    def named(name: str) -> "AttachedObject":
        objs = objects_table()
        if name not in objs:
            raise InvalidInput(f"unknown object {name!r}; use one of {sorted(objs)} (collision_models/bodies/objects.yaml)",
                               field="object")
        o = objs[name]
        return AttachedObject(name, o["shape"], tuple(float(v) for v in o["size"]), Pose.from_dict(o["pose"]), float(o.get("margin_m", 0.01)))



@dataclass(frozen=True)
class _Moving:
    name: str  # body name for the ACM and reports (arm link, gripper, or the attached object's name)
    frame: int  # 0 base, 1..6 link1..6, 7 tcp
    a: np.ndarray  # bounding segment in the frame
    b: np.ndarray
    radius: float
    exact: bool  # the segment + radius is the shape itself (capsule/sphere)
    local: np.ndarray  # 4x4 pose of the FCL geometry in the frame
    geometry: object
    margin: float
    attached: bool
    box: np.ndarray | None = None  # half extents (3,) when the body is a box (an attached box); its pose is ``local``


def attached_body(o: AttachedObject) -> _Moving:
    """The moving body of a carried object: its bounding segment and FCL shape in the TCP frame."""
    T = o.pose.matrix()
    a, b, r, exact = bounding_segment(o.shape, o.size, T)
    box = np.asarray(o.size, float) / 2 if o.shape == "box" else None
    return _Moving(o.name, 7, a, b, r, exact, T, fcl_geometry(o.shape, o.size), o.margin_m, True, box)


@dataclass
class _SceneTables:
    """What every checker of one scene shares: the arm's moving bodies, the world bodies' tables, which
    world bodies each arm body may touch (the scene's ACM), and the static bodies' clearance per
    static pair set (memo: a variant carrying an object or allowing a contact has the same)."""

    arm: tuple[_Moving, ...]
    world: dict[str, np.ndarray]  # read only by the checkers (kept writable: numba compiles read-only arrays anew)
    allowed: np.ndarray  # (arm bodies, world bodies) bool
    static: dict = field(default_factory=dict)


_SHARED: "weakref.WeakKeyDictionary[Scene, _SceneTables]" = weakref.WeakKeyDictionary()


def _shared(sc: Scene) -> _SceneTables:
    tables = _SHARED.get(sc)
    if tables is None:
        tables = _SHARED[sc] = _scene_tables(sc)
    return tables


def _scene_tables(sc: Scene) -> _SceneTables:
    arm = []
    for s in sc.arm_shapes:
        a, b = np.asarray(s.a, float), np.asarray(s.b, float)
        local = np.eye(4)
        ax = b - a
        L = float(np.linalg.norm(ax))
        local[:3, :3] = rotation_z_to(ax if L > 1e-12 else np.array([0.0, 0.0, 1.0]))
        local[:3, 3] = (a + b) / 2
        geom = fcl.Capsule(s.radius, L) if L > 1e-12 else fcl.Sphere(s.radius)
        arm.append(_Moving(s.link, _FRAME_INDEX[s.parent], a, b, s.radius, True, local, geom, 0.0, False))
    W = len(sc.bodies)
    wp0 = np.zeros((W, 3)); wp1 = np.zeros((W, 3)); wr = np.zeros(W); wexact = np.zeros(W, bool)
    wbox = np.zeros(W, bool); wc = np.zeros((W, 3)); wR = np.tile(np.eye(3), (W, 1, 1)); wh = np.zeros((W, 3))
    wrad = np.zeros(W); wmargin = np.zeros(W)
    for i, bd in enumerate(sc.bodies):
        wmargin[i] = bd.margin_m
        wc[i] = bd.T[:3, 3]
        if bd.shape == "box":
            wbox[i] = True
            wR[i] = bd.T[:3, :3]
            wh[i] = np.asarray(bd.size) / 2
            wrad[i] = float(np.linalg.norm(wh[i]))
        else:
            a, b, r, exact = bounding_segment(bd.shape, bd.size, bd.T)
            wp0[i], wp1[i], wr[i], wexact[i] = a, b, r, exact
            wrad[i] = float(np.linalg.norm(b - a)) / 2 + r
    world = dict(p0=wp0, p1=wp1, r=wr, exact=wexact, box=wbox, c=wc, R=wR, h=wh, rad=wrad, margin=wmargin)
    allowed = np.array([[sc.allowed(m.name, bd.name, attached=False) for bd in sc.bodies] for m in arm], bool).reshape(len(arm), W)
    return _SceneTables(tuple(arm), world, allowed)



def rho_bounds(robot: RobotModel, mov: list[_Moving]) -> np.ndarray:
    """rho[k, j]: an upper bound on the distance of any point of moving body k from joint j's axis."""
    dh = robot.dh
    hop = [math.hypot(r.a, r.d) for r in dh]  # |origin of frame i in frame i-1|, i = 1..6
    tcp = float(np.linalg.norm(robot.tcp_offset[:3, 3]))
    rho = np.zeros((len(mov), 6))
    for k, m in enumerate(mov):
        ext = max(np.linalg.norm(m.a), np.linalg.norm(m.b)) + m.radius
        last = 6 if m.frame == 7 else m.frame  # joints 1..last move this body
        for j in range(1, last + 1):
            # from joint j's frame origin to body k's frame origin: the hops j+1..frame
            chain = sum(hop[i] for i in range(j, min(m.frame, 6)))
            if m.frame == 7:
                chain += tcp
            rho[k, j - 1] = chain + ext
    return rho


def closing_bounds(rho: np.ndarray, mf: np.ndarray, ek: np.ndarray, sa: np.ndarray, sb: np.ndarray) -> np.ndarray:
    """(P, 6): pair p's distance changes by at most ``row_p . |dq|`` on a joint step dq.

    A world pair closes at most as fast as its moving body moves (rho). A self pair's distance
    depends only on the joints between the two bodies' frames: the joints up to the nearer
    body's frame move both bodies as one rigid piece, so the pair closes at most as fast as the
    farther body moves relative to the nearer one's frame (its rho over those joints)."""
    n_e = ek.size
    rows = np.zeros((n_e + sa.size, 6))
    rows[:n_e] = rho[ek]
    for p, (i, j) in enumerate(zip(sa, sb), start=n_e):
        fi, fj = min(int(mf[i]), 6), min(int(mf[j]), 6)  # the TCP rides on link 6
        far, near = (j, fi) if fj >= fi else (i, fj)
        rows[p, near:] = rho[far, near:]
    return rows


def reach(robot: RobotModel, mov: list[_Moving]) -> tuple[np.ndarray, np.ndarray]:
    """(centre, radius) of a sphere holding each moving body in every configuration (pair pruning).

    Bodies beyond link 1 hang from the shoulder (frame-2 origin, on the joint-1 axis, fixed in the base)."""
    dh = robot.dh
    hop = [math.hypot(r.a, r.d) for r in dh]
    tcp = float(np.linalg.norm(robot.tcp_offset[:3, 3]))
    shoulder = np.array([0.0, 0.0, dh[0].d + dh[1].d])
    centres, radii = [], []
    for m in mov:
        ext = max(np.linalg.norm(m.a), np.linalg.norm(m.b)) + m.radius
        if m.frame >= 2:
            centres.append(shoulder)
            radii.append(sum(hop[2: min(m.frame, 6)]) + (tcp if m.frame == 7 else 0.0) + ext)
        else:
            centres.append(np.zeros(3))
            radii.append(sum(hop[: m.frame]) + ext)
    return np.array(centres), np.array(radii)


__all__ = ["AttachedObject", "attached_body", "rho_bounds", "closing_bounds", "reach"]
