"""python-fcl geometry for body specs (shared by the loader's overlap check and planner/scene.py)."""

from __future__ import annotations

import fcl
import numpy as np

from .spec import BodySpec


def fcl_geometry(shape: str, size) -> fcl.CollisionGeometry:
    s = [float(v) for v in size]
    if shape == "box":
        return fcl.Box(*s)
    if shape == "sphere":
        return fcl.Sphere(s[0])
    if shape == "capsule":
        return fcl.Capsule(s[0], s[1])
    if shape == "cylinder":
        return fcl.Cylinder(s[0], s[1])
    raise ValueError(shape)


def fcl_transform(T: np.ndarray) -> fcl.Transform:
    return fcl.Transform(np.ascontiguousarray(T[:3, :3]), np.ascontiguousarray(T[:3, 3]))


def fcl_object(body: BodySpec, T: np.ndarray | None = None) -> fcl.CollisionObject:
    return fcl.CollisionObject(fcl_geometry(body.shape, body.size), fcl_transform(body.matrix() if T is None else T))


_DREQ = fcl.DistanceRequest(enable_signed_distance=True)


def signed_distance(a: fcl.CollisionObject, b: fcl.CollisionObject) -> float:
    """Signed distance (negative = penetration depth), as python-fcl computes it."""
    return float(fcl.distance(a, b, _DREQ, fcl.DistanceResult()))
