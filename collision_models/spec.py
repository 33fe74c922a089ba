"""Typed scene specifications: what a scene file means once validated.

A ``SceneSpec`` is plain data in the ``wheelchair`` frame (bodies, mount transform, allowed pairs,
target points); planner/scene.py turns it into FCL objects once.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from planner.errors import SceneError
from planner.poses import Pose

SHAPES: dict[str, tuple[int, str]] = {
    # shape -> (number of size values, their meaning)
    "box": (3, "[x, y, z] full extents"),
    "sphere": (1, "[radius]"),
    "capsule": (2, "[radius, length] along local z (length of the segment between the end caps)"),
    "cylinder": (2, "[radius, length] along local z"),
}
GROUPS = ("wheelchair", "user", "environment", "arm", "attached")
USER_REGIONS = ("head", "face", "neck", "chest", "arms", "hands", "lap", "legs", "feet")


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


def err(source: str, fld: str, problem: str, fix: str) -> SceneError:
    """The one error shape for bad scene data: file, field, what is wrong, how to fix it."""
    return SceneError(f"{source}: {fld}: {problem}; {fix}", file=source, field=fld)


def make_body(source: str, fld: str, doc: dict, group_default: str | None = None) -> BodySpec:
    """Validate one body document (a YAML/JSON mapping) into a BodySpec."""
    if not isinstance(doc, dict):
        raise err(source, fld, f"expected a mapping, got {type(doc).__name__}",
                  "write the body as {name, shape, size, pose, margin_m}")
    allowed_keys = {"name", "shape", "size", "pose", "margin_m", "group", "region", "articulation"}
    unknown = sorted(set(doc) - allowed_keys)
    if unknown:
        raise err(source, f"{fld}.{unknown[0]}", f"unknown field {unknown[0]!r}", f"use only {sorted(allowed_keys)}")
    for key in ("name", "shape", "size", "pose"):
        if key not in doc:
            raise err(source, f"{fld}.{key}", "missing field", f"add '{key}' (a body needs name, shape, size, pose)")
    name = doc["name"]
    if not isinstance(name, str) or not name or not name.replace("_", "").replace("-", "").isalnum():
        raise err(source, f"{fld}.name", f"bad name {name!r}", "use a non-empty name of letters, digits, '_' or '-'")
    fld = f"{fld}({name})"
    shape = doc["shape"]
    if shape not in SHAPES:
        raise err(source, f"{fld}.shape", f"unknown shape {shape!r}", f"use one of {sorted(SHAPES)}")
    n, meaning = SHAPES[shape]
    size = doc["size"]
    if not isinstance(size, (list, tuple)) or len(size) != n or not all(_is_num(v) for v in size):
        raise err(source, f"{fld}.size", f"{shape} needs {n} numbers, got {size!r}", f"give size as {meaning}")
    size = tuple(float(v) for v in size)
    if shape == "capsule":
        bad = size[0] <= 0 or size[1] < 0
    else:
        bad = any(v <= 0 for v in size)
    if bad or not all(math.isfinite(v) for v in size):
        raise err(source, f"{fld}.size", f"sizes must be positive and finite, got {list(size)}",
                  f"give size as {meaning} in metres, each > 0")
    try:
        pose = Pose.from_dict(doc["pose"], field=f"{fld}.pose")
    except SceneError:
        raise
    except Exception as e:  # InvalidInput from poses: re-say it with the file
        raise err(source, f"{fld}.pose", getattr(e, "message", str(e)),
                  "give {position: [x, y, z], rpy: [r, p, y]} or quaternion_wxyz") from None
    margin = doc.get("margin_m", 0.0)
    if not _is_num(margin) or not (0.0 <= float(margin) < 1.0):
        raise err(source, f"{fld}.margin_m", f"margin must be a number in [0, 1) m, got {margin!r}",
                  "give the safety clearance in metres, e.g. 0.02")
    group = doc.get("group", group_default)
    if group not in ("wheelchair", "user", "environment"):
        raise err(source, f"{fld}.group", f"unknown group {group!r}", "use wheelchair, user or environment")
    region = doc.get("region")
    if group == "user" and region not in USER_REGIONS:
        raise err(source, f"{fld}.region", f"user body needs a region, got {region!r}", f"use one of {list(USER_REGIONS)}")
    art = doc.get("articulation") or {}
    if not isinstance(art, dict):
        raise err(source, f"{fld}.articulation", "expected a mapping", "give {type: revolute|prismatic, axis, point, range}")
    return BodySpec(name, shape, size, pose, float(margin), group, region, tuple(sorted((k, _freeze(v)) for k, v in art.items())))


def _freeze(v):
    return tuple(_freeze(x) for x in v) if isinstance(v, list) else v


def _is_num(v) -> bool:
    return isinstance(v, (int, float)) and not isinstance(v, bool)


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
