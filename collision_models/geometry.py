"""python-fcl geometry for body specs (shared by the loader's overlap check and planner/scene.py)."""

from __future__ import annotations

import math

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
_UREQ = fcl.DistanceRequest()
_CREQ = fcl.CollisionRequest(enable_contact=True, num_max_contacts=8)
_CYLINDER = 14  # fcl NODE_TYPE GEOM_CYLINDER

# A sphere or capsule as its axis segment and radius, at its current pose: (p0, p1, radius), metres.
Axis = tuple[np.ndarray, np.ndarray, float]


def signed_distance(a: fcl.CollisionObject, b: fcl.CollisionObject, axis_a: Axis | None = None,
                    axis_b: Axis | None = None) -> float:
    """Signed distance (m; negative = penetration depth) of two placed fcl objects.

    python-fcl's signed distance (GJK + EPA) never returns for some deep penetrations whose axes
    (nearly) coincide: a sphere centred within ~1 mm of a capsule's end point, concentric spheres,
    a capsule or cylinder coaxial with a cylinder. So:
      * two spheres/capsules (both ``axis_*`` given): the closed form, exact (segment distance minus
        the radii), also deep inside;
      * a cylinder in contact: the deepest contact of ``fcl.collide`` (its sign is exact; its depth is
        an estimate, within ~7 mm of EPA's for shallow contacts: a body in contact is refused whatever
        its depth);
      * otherwise python-fcl's signed distance (boxes: no hang found in degenerate or random poses).
    """
    if axis_a is not None and axis_b is not None:
        (p0, p1, ra), (q0, q1, rb) = axis_a, axis_b
        return float(segment_distance(p0[None], p1[None], q0[None], q1[None])[0]) - ra - rb
    if _CYLINDER in (a.getNodeType(), b.getNodeType()):
        d = float(fcl.distance(a, b, _UREQ, fcl.DistanceResult()))
        if d > 0.0:
            return d
        res = fcl.CollisionResult()
        fcl.collide(a, b, _CREQ, res)
        return -max((c.penetration_depth for c in res.contacts), default=0.0)
    return float(fcl.distance(a, b, _DREQ, fcl.DistanceResult()))


def bounding_segment(shape: str, size, T: np.ndarray) -> tuple[np.ndarray, np.ndarray, float, bool]:
    """(a, b, radius, exact) of a capsule enclosing the shape at pose T (in the frame T is given in);
    exact when the capsule is the shape itself (sphere, capsule)."""
    s = [float(v) for v in size]
    R, t = T[:3, :3], T[:3, 3]
    if shape == "sphere":
        return t.copy(), t.copy(), s[0], True
    if shape in ("capsule", "cylinder"):
        h = s[1] / 2
        return t - R[:, 2] * h, t + R[:, 2] * h, s[0], shape == "capsule"
    # box: segment along the longest axis, radius = the half-diagonal of the other two
    h = np.asarray(s) / 2
    ax = int(np.argmax(h))
    others = [i for i in range(3) if i != ax]
    r = float(math.hypot(h[others[0]], h[others[1]]))
    return t - R[:, ax] * h[ax], t + R[:, ax] * h[ax], r, False


def body_axis(shape: str, size, T: np.ndarray) -> Axis | None:
    """The Axis of a sphere or capsule at pose T; None for other shapes."""
    a, b, r, exact = bounding_segment(shape, size, T)
    return (a, b, r) if exact else None


def segment_distance(P1, Q1, P2, Q2) -> np.ndarray:
    """Distance between segments P1Q1 and P2Q2 (arrays (M, 3)); exact, handles degenerate segments."""
    d1 = Q1 - P1
    d2 = Q2 - P2
    r = P1 - P2
    a = np.einsum("ij,ij->i", d1, d1)
    e = np.einsum("ij,ij->i", d2, d2)
    f = np.einsum("ij,ij->i", d2, r)
    c = np.einsum("ij,ij->i", d1, r)
    b = np.einsum("ij,ij->i", d1, d2)
    eps = 1e-14
    a_ok = a > eps
    e_ok = e > eps
    denom = a * e - b * b
    safe_a = np.where(a_ok, a, 1.0)
    safe_e = np.where(e_ok, e, 1.0)
    s = np.where(denom > eps * np.maximum(a * e, eps), np.clip((b * f - c * e) / np.where(denom > 0, denom, 1.0), 0.0, 1.0), 0.0)
    t = (b * s + f) / safe_e
    lo = t < 0.0
    hi = t > 1.0
    s = np.where(lo, np.clip(-c / safe_a, 0.0, 1.0), np.where(hi, np.clip((b - c) / safe_a, 0.0, 1.0), s))
    t = np.clip(t, 0.0, 1.0)
    # degenerate cases
    s = np.where(a_ok, s, 0.0)
    t = np.where(a_ok, t, np.clip(f / safe_e, 0.0, 1.0))
    t = np.where(e_ok, t, 0.0)
    s = np.where(e_ok | ~a_ok, s, np.clip(-c / safe_a, 0.0, 1.0))
    diff = r + d1 * s[:, None] - d2 * t[:, None]
    return np.sqrt(np.einsum("ij,ij->i", diff, diff))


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
