"""The collision world, built once from a scene spec (collision_models/): python-fcl objects in the
arm's base frame, the mount transform, the allowed-collision matrix and the user's regions.

A ``Scene`` is immutable and shared; each worker's ``CollisionChecker`` owns the FCL objects it
moves (the arm links and attached objects).
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import lru_cache
from pathlib import Path

import fcl
import numpy as np

from collision_models.arm import LINK_ORDER, load_arm_acm, load_arm_shapes
from collision_models.geometry import fcl_geometry, fcl_transform
from collision_models.document import export_document
from collision_models.loader import load_scene_spec, objects_table
from collision_models.spec import SceneSpec
from core.poses import Pose


FRAMES = ("base", "wheelchair")


@dataclass(frozen=True, eq=False)
class SceneBody:
    """A static body in the base frame (``T`` is its centre pose; shape axis = local z)."""

    name: str
    shape: str
    size: tuple[float, ...]
    T: np.ndarray
    margin_m: float
    group: str
    region: str | None


class Scene:
    """Static world + mount + ACM. Build with ``Scene.load(name_or_path)`` (cached) or ``Scene(spec)``."""

    def __init__(self, spec: SceneSpec):
        self.spec = spec
        self.name = spec.name
        self.mount = spec.mount.matrix()  # wheelchair -> base
        self.mount_inv = np.linalg.inv(self.mount)  # base <- wheelchair: maps wheelchair-frame poses to base
        bodies = []
        for b in spec.bodies:
            T = b.matrix() if spec.frame == "base" else self.mount_inv @ b.matrix()
            T.setflags(write=False)
            bodies.append(SceneBody(b.name, b.shape, b.size, T, b.margin_m, b.group, b.region))
        self.bodies: tuple[SceneBody, ...] = tuple(bodies)
        self.index = {b.name: i for i, b in enumerate(self.bodies)}
        self.fcl_objects: tuple[fcl.CollisionObject, ...] = tuple(
            fcl.CollisionObject(fcl_geometry(b.shape, b.size), fcl_transform(b.T)) for b in self.bodies
        )
        pairs = set(load_arm_acm()) | set(spec.allowed)
        self.acm: frozenset[frozenset[str]] = frozenset(frozenset(p) for p in pairs)
        regions: dict[str, list[str]] = {}
        for b in self.bodies:
            if b.group == "user" and b.region:
                regions.setdefault(b.region, []).append(b.name)
        self.regions: dict[str, tuple[str, ...]] = {k: tuple(v) for k, v in regions.items()}
        self.arm_shapes = load_arm_shapes()

    # -- construction ------------------------------------------------------------------------
    @staticmethod
    def load(scene: "str | Path | dict | Scene | None" = "default", user_size: str | None = None, mount: Pose | None = None) -> "Scene":
        if isinstance(scene, Scene):
            return scene
        spec = load_scene_spec(scene or "default", user_size=user_size, mount=mount)
        return _cached_scene(spec)

    # -- queries -----------------------------------------------------------------------------
    def allowed(self, a: str, b: str, attached: bool = False) -> bool:
        """True when the pair is never checked. ``attached`` marks ``a`` as an attached object."""
        if frozenset((a, b)) in self.acm:
            return True
        return attached and frozenset(("attached", b)) in self.acm

    def body(self, name: str) -> SceneBody:
        return self.bodies[self.index[name]]

    def to_base(self, T_wheelchair: np.ndarray) -> np.ndarray:
        return self.mount_inv @ np.asarray(T_wheelchair, float)

    def to_wheelchair(self, T_base: np.ndarray) -> np.ndarray:
        return self.mount @ np.asarray(T_base, float)

    def targets_base(self) -> dict[str, np.ndarray]:
        """TCP targets of the spec (wheelchair frame in the file) as base-frame poses."""
        return {t.name: self.to_base(t.pose.matrix()) for t in self.spec.targets}

    def export(self, frame: str = "base") -> dict:
        """The export document (docs/API.md, "Scene document"): bodies, mount, allowed pairs, ADL
        targets and carried objects; loadable again as a scene, from a file or inline."""
        return export_document(self.spec, frame, objects_table())

    def __repr__(self) -> str:
        return f"Scene({self.name!r}, {len(self.bodies)} bodies, user={self.spec.user_size})"


@lru_cache(maxsize=32)
def _cached_scene(spec: SceneSpec) -> Scene:
    return Scene(spec)


__all__ = ["Scene", "SceneBody", "LINK_ORDER"]
