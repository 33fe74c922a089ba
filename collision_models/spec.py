"""Typed scene specifications: what a scene file means once validated.

A ``SceneSpec`` is plain data in the ``wheelchair`` frame (bodies, mount transform, allowed pairs,
target points); planner/scene.py turns it into FCL objects once.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from core.errors import SceneError
from core.poses import Pose


GROUPS = ("wheelchair", "user", "environment", "arm", "attached")


@dataclass(frozen=True)
class BodySpec:
    """One primitive body. ``pose`` places the body's centre (shape axis = local z) in the spec's frame."""

    name: str
    shape: str
    size: tuple[float, ...]
    pose: Pose
    margin_m: float
    group: str
    region: str | None = None
    articulation: tuple[tuple[str, object], ...] = ()  # e.g. door hinge: (("type","revolute"),("axis",..)...)

    def matrix(self) -> np.ndarray:
        return self.pose.matrix()

    def bounding_radius(self) -> float:
        s = self.size
        if self.shape == "box":
            return 0.5 * math.sqrt(s[0] ** 2 + s[1] ** 2 + s[2] ** 2)
        if self.shape == "sphere":
            return s[0]
        if self.shape == "capsule":
            return s[0] + 0.5 * s[1]
        return math.hypot(s[0], 0.5 * s[1])


@dataclass(frozen=True)
class TargetSpec:
    """A TCP target used to check that an environment is reachable (wheelchair frame)."""

    name: str
    pose: Pose
    adl: int | None = None
    paper_feasible: bool = True
    allowed_bodies: tuple[str, ...] = ()  # bodies the gripper touches there (the object being grasped)
    note: str = ""


@dataclass(frozen=True)
class SceneSpec:
    name: str
    bodies: tuple[BodySpec, ...]
    mount: Pose  # wheelchair -> base
    allowed: tuple[tuple[str, str], ...] = ()  # extra allowed pairs (scene level); arm ACM is added by Scene
    targets: tuple[TargetSpec, ...] = ()
    landmarks: tuple[tuple[str, tuple[float, float, float]], ...] = ()
    description: str = ""
    adl: tuple[int, ...] = ()
    user_size: str | None = None
    source: str = ""
    frame: str = "wheelchair"  # frame of the body poses: wheelchair, or base (export files in base)

    def body(self, name: str) -> BodySpec:
        for b in self.bodies:
            if b.name == name:
                return b
        raise KeyError(name)

    @property
    def body_names(self) -> tuple[str, ...]:
        return tuple(b.name for b in self.bodies)

    def landmark(self, name: str) -> np.ndarray:
        return np.asarray(dict(self.landmarks)[name], dtype=float)


@dataclass(frozen=True)
class Where:
    """Where scene data came from: its source (a path, or a label such as ``request scene``), the
    frame of its poses (None until known) and the line of every field path (empty unless it was read
    from a file)."""

    source: str
    frame: str | None = None
    lines: dict = field(default_factory=dict, compare=False, hash=False)

    def line(self, path: tuple) -> int | None:
        while path:
            if path in self.lines:
                return self.lines[path]
            path = path[:-1]
        return self.lines.get(())

    def err(self, path: tuple | str, problem: str, fix: str, line: int | None = None) -> SceneError:
        """The one error shape for bad scene data: source, frame, field, line, what is wrong, the fix.
        Never the value found: a service may have been asked to read someone else's file."""
        fld = path if isinstance(path, str) else field_name(path)
        line = line or (None if isinstance(path, str) else self.line(path))
        detail = {"file": self.source, "field": fld}
        where = self.source
        if self.frame:
            detail["frame"] = self.frame
            where += f" ({self.frame} frame)"
        if line:
            detail["line"] = line
            fld += f" (line {line})"
        return SceneError(f"{where}: {fld}: {problem}; {fix}", **detail)

    def unknown_key(self, parent: tuple, key, fix: str) -> SceneError:
        """An unknown key, reported at its parent: the key's name is the file's content too."""
        line = self.lines.get(parent + (key,)) if isinstance(key, (str, int)) else None
        return self.err(parent, "an unknown field" + (f" on line {line}" if line else ""), fix, line=line)


def field_name(path: tuple) -> str:
    out = ""
    for p in path:
        out += f"[{p}]" if isinstance(p, int) else ("." if out else "") + str(p)
    return out or "(document)"


def as_where(source: "str | Where") -> Where:
    return source if isinstance(source, Where) else Where(str(source))


def _freeze(v):
    return tuple(_freeze(x) for x in v) if isinstance(v, list) else v


def box(name, size, center, margin, group, region=None, rpy=(0.0, 0.0, 0.0), **art) -> BodySpec:
    return _prim(name, "box", size, center, margin, group, region, rpy, art)


def capsule_between(name, a, b, radius, margin, group, region=None) -> BodySpec:
    """A capsule from point a to point b (the pose's z axis along b - a)."""
    return _between(name, "capsule", a, b, radius, margin, group, region)


def cylinder_between(name, a, b, radius, margin, group, region=None) -> BodySpec:
    return _between(name, "cylinder", a, b, radius, margin, group, region)


def sphere(name, center, radius, margin, group, region=None) -> BodySpec:
    return _prim(name, "sphere", (radius,), center, margin, group, region, (0.0, 0.0, 0.0), {})


def _between(name, shape, a, b, radius, margin, group, region) -> BodySpec:
    a, b = np.asarray(a, float), np.asarray(b, float)
    axis = b - a
    length = float(np.linalg.norm(axis))
    R = rotation_z_to(axis / length if length > 1e-12 else np.array([0.0, 0.0, 1.0]))
    T = np.eye(4)
    T[:3, :3] = R
    T[:3, 3] = (a + b) / 2
    return BodySpec(name, shape, (float(radius), length), Pose.from_matrix(T), float(margin), group, region)


def _prim(name, shape, size, center, margin, group, region, rpy, art) -> BodySpec:
    doc = {"position": [float(v) for v in center], "rpy": [float(v) for v in rpy]}
    return BodySpec(name, shape, tuple(float(v) for v in size), Pose.from_dict(doc), float(margin), group, region,
                    tuple(sorted((k, _freeze(v)) for k, v in art.items())))


def rotation_z_to(z: np.ndarray) -> np.ndarray:
    """A rotation whose third column is the unit vector z (any twist about it)."""
    z = z / np.linalg.norm(z)
    helper = np.array([1.0, 0.0, 0.0]) if abs(z[0]) < 0.9 else np.array([0.0, 1.0, 0.0])
    x = np.cross(helper, z)
    x /= np.linalg.norm(x)
    y = np.cross(z, x)
    return np.column_stack([x, y, z])
