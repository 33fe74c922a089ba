"""The geometric path the time parameterization times: q(s) through the planner's waypoints.

Path shape. The planner validated the polyline through its waypoints. We replace each interior
corner by a quintic blend (C2: position, tangent and zero curvature match the straight segments)
whose size is chosen so that its distance from the polyline is at most
``PathOptions.max_deviation_rad`` (joint-space 2-norm). The deviation of a blend scales linearly
with its size for a given corner angle, so the bound is met by construction (and re-measured).
Start and goal are reached exactly.

A Cartesian segment's waypoints are a smooth curve sampled densely by IK (every few mm): their
corners (0.3-3.5 degrees) are sampling artefacts. Blended one by one, each of them puts a burst of
curvature into the path (zero on the lines, a peak in every blend), and the jerk of those bursts,
not any limit of the arm, sets the speed. For them ``shape="spline"`` interpolates the waypoints with
a C2 cubic spline whose curvature varies smoothly from one waypoint to the next (a real corner
would be passed with a small swing beyond it, where a blend cuts inside it; the task compiler
makes each line of a drawn polyline a segment of its own, so the pen stops at its corners). The
same bound is kept, by measurement: the
distance from the polyline is measured on every piece (``SPLINE_SAMPLES_PER_PIECE`` points, each
against its own leg, which bounds the distance from the whole polyline), and a spline farther than
0.98 ``max_deviation_rad`` from it is replaced by the blended path.

Gridpoints (``make_gridpoints``): uniform along s, refined inside every blend, where the curvature
is, in proportion to how far the blend turns (one per ``blend_turn_per_gridpoint_rad`` of corner
angle, at most ``blend_gridpoints``): a dense Cartesian path's joint-space corners turn by 0.3-3.5 degrees and get
one, a free-space corner of tens of degrees gets up to eight.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import toppra
from scipy.interpolate import CubicSpline, PPoly

from core.errors import InvalidInput

from .kernels.path import leg_distances, polyline_blend_deviations
from .robot_model import N_JOINTS


@dataclass(frozen=True)
class PathOptions:
    shape: str = "blend"  # "blend" (bounded corner deviation) or "spline" (interpolating cubic, same bound)
    cartesian_shape: str = "spline"  # the shape of a Cartesian segment's dense IK chain (ParameterizeStage)
    max_deviation_rad: float = 0.01  # blends: bound on the distance from the polyline
    grid_spacing_rad: float = 0.03  # uniform gridpoint spacing along the path
    min_gridpoints: int = 30
    blend_gridpoints: int = 8  # most extra gridpoints inside a blend (curvature lives there)
    # one extra gridpoint per this much corner angle (rad); 0: every blend gets blend_gridpoints
    blend_turn_per_gridpoint_rad: float = 0.1


class GeometricPath(toppra.interpolator.AbstractGeometricPath):
    """A C2 joint-space path q(s), as a piecewise polynomial: s is the path length (rad, 2-norm) for
    blends, the polyline's chord length for a spline (a spline's |q'(s)| is then close to, not exactly, 1).

    ``deviation_rad`` is the measured max distance from the input polyline (for blends: from the
    two legs of their corner; for a spline: of each piece from its leg; both bound it);
    ``blend_intervals`` holds the ends of every blend (where the gridpoints are refined);
    ``shape`` is "blend" or "spline", the shape built.
    """

    def __init__(self, ppoly: PPoly, waypoints: np.ndarray, blend_intervals: np.ndarray, deviation_rad: float,
                 blend_angles: np.ndarray | None = None, shape: str = "blend"):
        self._pp = (ppoly, ppoly.derivative(1), ppoly.derivative(2), ppoly.derivative(3))
        self.waypoints_in = waypoints
        self.blend_intervals = blend_intervals  # (B, 2) s ranges of blends
        self.blend_angles = np.zeros(len(blend_intervals)) if blend_angles is None else blend_angles  # (B,) corner angles, rad
        self.deviation_rad = float(deviation_rad)
        self.shape = shape

    def __call__(self, s, order: int = 0) -> np.ndarray:
        if order > 3:
            raise ValueError(f"order {order} not supported")
        return self._pp[order](s)

    @property
    def dof(self) -> int:
        return N_JOINTS

    @property
    def path_interval(self) -> np.ndarray:
        x = self._pp[0].x
        return np.array([x[0], x[-1]])

    @property
    def length(self) -> float:
        a, b = self.path_interval
        return float(b - a)


def build_path(waypoints, options: PathOptions = PathOptions()) -> GeometricPath:
    """The C2 path the trajectory follows (module docstring: shapes and their deviation)."""
    W = np.asarray(waypoints, dtype=float)
    if W.ndim != 2 or W.shape[1] != N_JOINTS or len(W) < 2 or not np.all(np.isfinite(W)):
        raise InvalidInput(f"waypoints must be a finite (K>=2, 6) array, got shape {W.shape}")
    # Repeated waypoints carry no geometry (and would make a zero-length segment).
    keep = np.r_[True, np.linalg.norm(np.diff(W, axis=0), axis=1) > 1e-9]
    W = W[keep]
    if len(W) < 2:
        raise InvalidInput("the path has zero length: start and goal coincide", code="zero_length_path")
    if options.shape not in ("blend", "spline"):
        raise InvalidInput(f"unknown path shape {options.shape!r}; use 'blend' or 'spline'")
    if options.shape == "spline":
        path = _spline_path(W)
        if path.deviation_rad <= SPLINE_DEVIATION_SHARE * options.max_deviation_rad:
            return path
    return _blended_path(W, options.max_deviation_rad)


# Each spline piece is measured at this many points (ends included) against its own leg. This is a
# measurement, not a proof (a blend's bound holds by construction): the 2 % that
# SPLINE_DEVIATION_SHARE leaves is for a peak between samples; the check of every setpoint decides.
SPLINE_SAMPLES_PER_PIECE = 21
SPLINE_DEVIATION_SHARE = 0.98


def _spline_path(W: np.ndarray) -> GeometricPath:
    """The natural cubic spline through ``W`` on chord length (zero curvature at both ends, like a
    blend's ends), with its measured distance from the polyline (module docstring)."""
    s = np.r_[0.0, np.cumsum(np.linalg.norm(np.diff(W, axis=0), axis=1))]
    cs = CubicSpline(s, W, bc_type="natural")
    pp = PPoly(cs.c, cs.x)
    u = np.linspace(0.0, 1.0, SPLINE_SAMPLES_PER_PIECE)
    S = s[:-1, None] + np.diff(s)[:, None] * u[None]  # (K-1, M): the samples of each piece
    P = pp(S.ravel()).reshape(len(W) - 1, len(u), -1)
    dev = float(_leg_distances(P, W[:-1], W[1:], W[1:]).max())  # each piece against its own leg (the second is a point)
    return GeometricPath(pp, W, np.zeros((0, 2)), dev, shape="spline")


def _quintic_blend(A, u1, B, u2, length):
    """Coefficients (..., 6, dof), descending powers, of q(x), x in [0, length]: q=A, q'=u1, q''=0 at 0;
    B, u2, 0 at length. A, u1, B, u2 (..., dof) with ``length`` (...): many blends in one solve."""
    lengths = np.asarray(length, dtype=float)
    # scalar powers (libm's pow, as one blend at a time computes them; numpy's vectorized power
    # rounds differently in the last bit)
    M = np.array([[[x**3, x**4, x**5], [3 * x**2, 4 * x**3, 5 * x**4], [6 * x, 12 * x**2, 20 * x**3]]
                  for x in np.atleast_1d(lengths).tolist()]).reshape(lengths.shape + (3, 3))
    rhs = np.stack([B - A - u1 * lengths[..., None], u2 - u1, np.zeros_like(A)], axis=-2)
    c345 = np.linalg.solve(M, rhs)
    return np.stack([c345[..., 2, :], c345[..., 1, :], c345[..., 0, :], np.zeros_like(A), u1, A], axis=-2)


def _unit_blend_deviations(theta: np.ndarray) -> np.ndarray:
    """Max distance from the corner's two legs of the blend with leg length d = 1 (it scales with
    d), for each corner angle in ``theta`` (all corners in one pass)."""
    n = len(theta)
    u1 = np.tile([1.0, 0.0], (n, 1))
    u2 = np.stack([np.cos(theta), np.sin(theta)], axis=1)
    c = _quintic_blend((-u1).ravel(), u1.ravel(), u2.ravel(), u2.ravel(), 2.0)  # (6, 2n)
    # the blend at 201 points, compiled (polyval's Horner sums and leg_distances, same values)
    return polyline_blend_deviations(c, np.linspace(0.0, 2.0, 201), -u1, np.zeros((n, 2)), u2)


def _leg_distances(P: np.ndarray, A: np.ndarray, C: np.ndarray, B: np.ndarray) -> np.ndarray:
    """Distances (n, M) of points P (n, M, k) from the corners' legs A-C and C-B (the nearer leg), compiled."""
    return leg_distances(*(np.ascontiguousarray(x, dtype=float) for x in (P, A, C, B)))


def _blended_path(W: np.ndarray, max_dev: float) -> GeometricPath:
    seg = np.diff(W, axis=0)
    seg_len = np.linalg.norm(seg, axis=1)
    U = seg / seg_len[:, None]
    n_corner = len(W) - 2
    d = np.zeros(max(n_corner, 0))
    theta = np.arccos(np.clip(np.sum(U[:-1] * U[1:], axis=1), -1.0, 1.0))
    f_all = _unit_blend_deviations(theta) if n_corner > 0 else np.zeros(0)
    if n_corner > 0:
        room = 0.5 * np.minimum(seg_len[:-1], seg_len[1:])  # blends of adjacent corners never overlap
        f = np.where(theta > 1e-9, f_all, 0.0)
        with np.errstate(divide="ignore"):
            d = np.where(f * room <= 0.98 * max_dev, room, 0.98 * max_dev / f)
    # every blend's coefficients in one batched solve
    bl = np.flatnonzero(d > 0)
    blend_coefs = dict(zip(bl.tolist(), _quintic_blend(W[bl + 1] - d[bl, None] * U[bl], U[bl], W[bl + 1] + d[bl, None] * U[bl + 1],
                                                       U[bl + 1], 2.0 * d[bl])))
    # Pieces along s: line, blend, line, blend, ..., line. Lines are degree-5 polynomials with
    # zero high coefficients so that one PPoly holds the whole path.
    breaks, coefs, blends, corners = [0.0], [], [], []
    s = 0.0
    start = W[0]
    for i in range(len(seg)):
        d_in = d[i - 1] if i >= 1 else 0.0
        d_out = d[i] if i < n_corner else 0.0
        line_len = seg_len[i] - d_in - d_out
        if line_len > 1e-12:
            c = np.zeros((6, N_JOINTS))
            c[4], c[5] = U[i], start
            coefs.append(c)
            s += line_len
            breaks.append(s)
        if i < n_corner and d_out > 0:
            L = 2.0 * d_out
            coefs.append(blend_coefs[i])
            blends.append((s, s + L))
            corners.append(i + 1)
            s += L
            breaks.append(s)
            start = W[i + 1] + d_out * U[i + 1]
        else:
            start = W[i + 1]
    pp = PPoly(np.stack(coefs, axis=1), np.asarray(breaks))
    # The lines lie on the polyline; each blend is measured against the two legs of its corner
    # (the distance from the whole polyline is at most that).
    dev = 0.0
    if blends:
        b = np.asarray(blends)
        k = np.asarray(corners)
        S = b[:, :1] + (b[:, 1:] - b[:, :1]) * np.linspace(0.0, 1.0, 41)[None]
        dev = float(_leg_distances(pp(S.ravel()).reshape(len(b), 41, -1), W[k - 1], W[k], W[k + 1]).max())
    if dev > max_dev * (1 + 1e-6):  # by construction this cannot happen; keep the promise checked
        raise AssertionError(f"blend deviation {dev:.3g} rad exceeds the bound {max_dev:.3g} rad")
    return GeometricPath(pp, W, np.asarray(blends).reshape(-1, 2), dev, theta[np.asarray(corners, dtype=int) - 1])


def make_gridpoints(path: GeometricPath, options: PathOptions = PathOptions()) -> np.ndarray:
    """Uniform gridpoints plus, inside every blend, one per ``blend_turn_per_gridpoint_rad`` of its
    corner angle (at most ``blend_gridpoints``; all of them when that option is 0)."""
    a, b = path.path_interval
    n = max(options.min_gridpoints, int(math.ceil((b - a) / options.grid_spacing_rad)) + 1)
    parts = [np.linspace(a, b, n)]
    turn = options.blend_turn_per_gridpoint_rad
    extra = np.full(len(path.blend_intervals), options.blend_gridpoints)
    if turn > 0:
        extra = np.minimum(extra, np.ceil(path.blend_angles / turn)).astype(int)
    for k in np.unique(extra):  # the blends with k extra gridpoints, in one call (same values as one at a time)
        sel = path.blend_intervals[extra == k]
        parts.append(np.linspace(sel[:, 0], sel[:, 1], int(k) + 2, axis=1).ravel())
    g = np.unique(np.concatenate(parts))
    # Drop near-duplicates (toppra needs strictly increasing gridpoints with sane spacing).
    keep = np.r_[True, np.diff(g) > 1e-6 * max(b - a, 1e-9)]
    g = g[keep]
    g[-1] = b
    return g
