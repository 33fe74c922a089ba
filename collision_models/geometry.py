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


def outline(shape: str, size, T: np.ndarray, n: int = 16) -> np.ndarray:
    """Surface points of a primitive (box full extents; capsule/cylinder [radius, length] along z)."""
    s = [float(v) for v in size]
    if shape == "box":
        h = np.asarray(s) / 2
        local = np.array([[x, y, z] for x in (-1, 1) for y in (-1, 1) for z in (-1, 1)]) * h
    else:
        r = s[0]
        half = 0.0 if shape == "sphere" else s[1] / 2
        u = np.linspace(0, 2 * np.pi, n, endpoint=False)
        v = np.linspace(-np.pi / 2, np.pi / 2, 7)
        U, V = np.meshgrid(u, v)
        sph = np.stack([np.cos(V) * np.cos(U), np.cos(V) * np.sin(U), np.sin(V)], -1).reshape(-1, 3) * r
        if shape == "cylinder":
            ring = np.stack([np.cos(u) * r, np.sin(u) * r, np.zeros_like(u)], -1)
            local = np.concatenate([ring + [0, 0, half], ring - [0, 0, half]])
        else:
            local = np.concatenate([sph + [0, 0, half], sph - [0, 0, half]])
    return local @ T[:3, :3].T + T[:3, 3]
