"""Cartesian paths with a grasp freedom: the hand follows a TCP pose path while it may turn about
the handle it holds, the turn chosen per IK sample.

A two-finger grasp of a bar handle fixes the TCP's position and the handle's direction (the TCP y
axis, between the fingers) but not the turn about the handle. Along a door's swing that turn
decides on which side of the handle the wrist hangs, and so whether it meets the mount column: a
turn held constant through the swing (the nominal poses) may be blocked where a turn that changes
on the way is not. As constraint-aware Cartesian planners do (Descartes' ladder graph, TrajOpt's
and MoveIt's tolerance-aware Cartesian paths), ``follow_with_turn`` treats each sample as a set of
poses (the nominal one turned about its own y axis by any turn within +-``turn_rad``), and searches
a ladder over turns on a grid of ``turn_step_rad``: each rung's configuration is the local IK
(``InverseKinematics.solve_local``, branch-continuous) from the best neighbouring rung of the
previous sample, the turn changes by at most one grid step per sample, and the cost is joint motion
plus a penalty for clearance under ``CLEARANCE_WANTED_M`` (the wrist keeps away from the mount
column and the user when it can). The chosen turns are then averaged along the path where that
stays clear (``_smoothed``) and the path keeps a waypoint per nominal pose only: the time law slows
down for every corner a staircase of grid steps would make. Units: m, rad; poses are 4x4 TCP poses
in the arm's base frame.

``check_on_handle`` is the verifier's side: on every setpoint the TCP stays within
``position_m`` of the nominal path, the turn within +-``turn_rad`` and the handle's direction
within ``tilt_rad`` of the nominal one.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, replace

import numpy as np
from scipy.spatial.transform import Rotation

from core.errors import ErrorCode, Infeasible

from .ik import InverseKinematics
from .kernels.path import nearest_pieces
from .kinematics import Kinematics
from .path_planning import MAX_JOINT_STEP_RAD, JointPath, interpolate_poses, plan_cartesian
from .verification import VerificationReport

# The cost of a sample, in rad of joint motion: the joint step (Euclidean), plus TURN_WEIGHT per rad
# of turn change and NOMINAL_WEIGHT per rad of turn away from the nominal grasp (the hand turns only
# where it pays), plus CLEARANCE_WEIGHT at zero clearance, falling to 0 at CLEARANCE_WANTED_M.
CLEARANCE_WANTED_M = 0.03
CLEARANCE_WEIGHT = 0.2
TURN_WEIGHT = 0.1
NOMINAL_WEIGHT = 0.2
SMOOTH_SAMPLES = 31  # the chosen turns are averaged over this many samples (``_smoothed``)
BEAM = 24  # rungs kept per sample (the best by cost): about the whole ladder at the default step
# The follower keeps the turn this far inside the tolerance: the smoothed stream leaves the planned
# polyline by a little, and the verifier checks the tolerance itself.
TURN_SLACK_RAD = math.radians(2.0)


@dataclass(frozen=True)
class GraspTolerance:
    """A handle grasp's freedom on a ``poses`` segment (the TCP y axis along the handle).

    ``turn_rad``: the hand may turn about the handle by up to this, either way, from the target's
    own grasp; the nominal poses carry ``grasp_turn_rad`` of it already (the grasp taken turned), so
    a turn t from them is allowed where |grasp_turn_rad + t| <= turn_rad; ``turn_step_rad``: by at most this between IK samples (at most 5 mm / 2 deg apart);
    ``end_turn_rad``: the turn the segment ends at (None: any; 0 where the hand lets go as it
    grasped); ``axis_point_tcp``: a point of the handle's axis in the TCP frame (m), about which
    the hand turns. Checked on every setpoint: that point within ``position_m`` of its nominal
    path, the handle's direction within ``tilt_rad`` of the nominal one."""

    turn_rad: float
    turn_step_rad: float = math.radians(2.0)
    end_turn_rad: float | None = None
    position_m: float = 0.01
    tilt_rad: float = math.radians(2.0)
    axis_point_tcp: tuple[float, float, float] = (0.0, 0.0, 0.0)
    grasp_turn_rad: float = 0.0


@dataclass(frozen=True)
class _Rung:
    turn: float
    q: np.ndarray
    cost: float
    parent: int  # index in the previous sample's rungs (-1: the start)


def _turned(T: np.ndarray, turn: float, point) -> np.ndarray:
    """``T`` turned by ``turn`` about the line along its own y axis through ``point`` (TCP frame): the handle."""
    c, s = math.cos(turn), math.sin(turn)
    R = np.array([[c, 0.0, s], [0.0, 1.0, 0.0], [-s, 0.0, c]])
    p = np.asarray(point, float)
    out = T.copy()
    out[:3, :3] = T[:3, :3] @ R
    out[:3, 3] = T[:3, :3] @ (p - R @ p) + T[:3, 3]
    return out


def turn_and_tilt(T_nominal: np.ndarray, T: np.ndarray) -> tuple[float, float]:
    """(turn about the nominal y axis, angle between the two y axes) of ``T`` against ``T_nominal`` (rad)."""
    R = T_nominal[:3, :3].T @ T[:3, :3]
    return math.atan2(R[0, 2] - R[2, 0], R[0, 0] + R[2, 2]), math.acos(max(-1.0, min(1.0, float(R[1, 1]))))


def _dense(tcp_poses) -> tuple[list[np.ndarray], list[int]]:
    """The nominal poses with IK samples no farther apart than ``interpolate_poses``'s steps, and the
    indices of the nominal poses among them."""
    out, at = [np.asarray(tcp_poses[0], float)], [0]
    for A, B in zip(tcp_poses[:-1], tcp_poses[1:]):
        out.extend(interpolate_poses(np.asarray(A, float), np.asarray(B, float))[1:])
        at.append(len(out) - 1)
    return out, at


def follow_with_turn(checker, ik: InverseKinematics, start: np.ndarray, tcp_poses, tol: GraspTolerance,
                     what: str = "segment") -> JointPath:
    """Follow ``tcp_poses`` from ``start`` (whose TCP is the first pose turned within the tolerance),
    the turn about the handle chosen per sample (module docstring). Fails with ``collision``,
    ``unreachable`` or ``cartesian_discontinuity`` (at the sample where every turn fails, with the
    facts of the best failure) as ``plan_cartesian`` does."""
    t0 = time.perf_counter()
    poses, at = _dense(tcp_poses)
    n = len(poses) - 1
    q0 = np.asarray(start, float)
    turn0, _ = turn_and_tilt(poses[0], ik.kin.tcp(q0))
    step = tol.turn_step_rad
    bound = max(0.0, tol.turn_rad - TURN_SLACK_RAD)
    lo, hi = -bound - tol.grasp_turn_rad, bound - tol.grasp_turn_rad  # from the nominal poses
    end = tol.end_turn_rad
    layers: list[list[_Rung]] = [[_Rung(turn0, q0, 0.0, -1)]]
    for k in range(1, n + 1):
        prev = layers[-1]
        left = n - k
        wanted: dict[int, tuple[float, int]] = {}  # grid index -> (turn, best parent)
        for pi, r in enumerate(prev):
            j0 = round(r.turn / step)
            for j in (j0 - 1, j0, j0 + 1):
                turn = j * step
                if not lo - 1e-12 <= turn <= hi + 1e-12 or abs(turn - r.turn) > 1.5 * step + 1e-12:
                    continue
                if end is not None and abs(turn - end) > left * step + 1e-9:
                    continue  # could not come back to the end turn in the samples left
                if j not in wanted or r.cost < prev[wanted[j][1]].cost:
                    wanted[j] = (turn, pi)
        if end is not None and k == n:
            near = [pi for pi, r in enumerate(prev) if abs(r.turn - end) <= 1.5 * step + 1e-12]
            wanted = {0: (end, min(near, key=lambda i: prev[i].cost))} if near else {}
        cand, reasons = [], []
        for turn, pi in wanted.values():
            seed = prev[pi].q
            q = ik.solve_local(ik.tcp_to_flange(_turned(poses[k], turn, tol.axis_point_tcp)), seed)
            if q is None:
                reasons.append(("unreachable", turn))
                continue
            jump = float(np.max(np.abs(q - seed)))
            if jump > MAX_JOINT_STEP_RAD:
                reasons.append(("cartesian_discontinuity", turn))
                continue
            cand.append((turn, q, pi, jump))
        if cand:
            clear = checker.clearances(np.array([c[1] for c in cand]))
        rungs = []
        for (turn, q, pi, jump), c in zip(cand, clear if cand else ()):
            if c < 0:
                reasons.append(("collision", turn))
                continue
            cost = (prev[pi].cost + float(np.linalg.norm(q - prev[pi].q)) + TURN_WEIGHT * abs(turn - prev[pi].turn)
                    + NOMINAL_WEIGHT * abs(turn) + CLEARANCE_WEIGHT * max(0.0, CLEARANCE_WANTED_M - float(c)) / CLEARANCE_WANTED_M)
            rungs.append(_Rung(turn, q, cost, pi))
        if not rungs:
            _fail(checker, what, k, n, poses[k], reasons, prev, bound)
        layers.append(sorted(rungs, key=lambda r: r.cost)[:BEAM])
    chosen = _chosen(layers)
    turns = np.array([r.turn for r in chosen])
    W = _smoothed(checker, ik, poses, turns, chosen[0].q, tol)
    if W is None:
        W = np.array([r.q for r in chosen])
    # the path's waypoints at the nominal poses only: the samples between were for the IK's continuity,
    # and every extra corner is one the time law slows down for (the edges are checked below)
    W = W[at]
    for k in range(1, len(W)):
        if not checker.motion_valid(W[k - 1], W[k]):
            rep = _closest_of(checker, W[k - 1], W[k])
            raise Infeasible(f"the {what} collides between samples {k - 1} and {k} of {n}: {' - '.join(rep.closest)} "
                             f"({rep.min_clearance_m * 1000:.0f} mm clearance)", code=ErrorCode.COLLISION,
                             bodies=list(rep.closest), clearance_mm=round(rep.min_clearance_m * 1000, 1), sample=k)
    return JointPath(W, "cartesian", "ik_ladder", time.perf_counter() - t0,
                     notes=(f"grasp turn {math.degrees(min(r.turn for r in chosen)):+.0f}.."
                            f"{math.degrees(max(r.turn for r in chosen)):+.0f} deg",))


def _smoothed(checker, ik: InverseKinematics, poses, turns: np.ndarray, q0: np.ndarray, tol: GraspTolerance) -> np.ndarray | None:
    """The ladder's turns averaged over SMOOTH_SAMPLES (a staircase of grid steps makes joint-space
    corners the time law must slow down for), its ends kept, followed again by the local IK from
    ``q0``; None where the smoothed turns meet a body, a flip or the end of reach (the ladder's own
    path then stands)."""
    k = SMOOTH_SAMPLES
    pad = np.r_[np.full(k // 2, turns[0]), turns, np.full(k // 2, turns[-1])]
    smooth = np.convolve(pad, np.ones(k) / k, mode="valid")
    smooth[0], smooth[-1] = turns[0], turns[-1]
    out = [np.asarray(q0, float)]
    for T, t in zip(poses[1:], smooth[1:]):
        q = ik.solve_local(ik.tcp_to_flange(_turned(T, t, tol.axis_point_tcp)), out[-1])
        if q is None or float(np.max(np.abs(q - out[-1]))) > MAX_JOINT_STEP_RAD:
            return None
        out.append(q)
    W = np.array(out)
    return W if bool(np.all(checker.clearances(W) >= 0.0)) else None


def _chosen(layers: list[list[_Rung]]) -> list[_Rung]:
    """The rungs of the cheapest last one, back to the start."""
    out, i = [], 0
    for layer in reversed(layers):
        out.append(layer[i])
        i = layer[i].parent
    return out[::-1]


def _closest_of(checker, q0, q1):
    return min((checker.check(q0 + s * (q1 - q0)) for s in np.linspace(0.0, 1.0, 11)), key=lambda r: r.min_clearance_m)


def _fail(checker, what: str, k: int, n: int, T: np.ndarray, reasons: list, prev: list[_Rung], bound: float):
    """The error of a sample no turn could reach: a collision if some turn met one (naming the pair
    of the closest state from the best previous rung), else a flip, else out of reach."""
    turns = [math.degrees(t) for _, t in reasons] or [math.degrees(r.turn) for r in prev]
    facts = dict(sample=k, samples=n, turns_tried_deg=[round(min(turns), 1), round(max(turns), 1)],
                 grasp_freedom_deg=round(math.degrees(bound + TURN_SLACK_RAD), 1))
    codes = {c for c, _ in reasons}
    span = f"every grasp turn tried ({facts['turns_tried_deg'][0]:+.0f}..{facts['turns_tried_deg'][1]:+.0f} deg about the handle)"
    if "collision" in codes:
        rep = checker.check(prev[0].q)
        raise Infeasible(f"the {what} collides at sample {k} of {n} for {span}; closest: {' - '.join(rep.closest)}",
                         code=ErrorCode.COLLISION, bodies=list(rep.closest), **facts)
    if "cartesian_discontinuity" in codes:
        raise Infeasible(f"the {what} cannot be followed continuously at sample {k} of {n} for {span} (a configuration "
                         "flip or a singularity); move the goal or approach from another direction",
                         code=ErrorCode.CARTESIAN_DISCONTINUITY, **facts)
    raise Infeasible(f"the {what} leaves the reachable workspace at sample {k} of {n} for {span} "
                     f"(TCP at {np.round(T[:3, 3], 3).tolist()} m)", code=ErrorCode.UNREACHABLE, **facts)


def plan_poses(checker, ik: InverseKinematics, start: np.ndarray, tcp_poses, tol: GraspTolerance | None,
               what: str = "segment") -> JointPath:
    """A pose path held exactly (``plan_cartesian``); with a grasp freedom, where that is blocked (or
    the start is not at the nominal grasp), the turn chosen per sample (``follow_with_turn``).

    The nominal grasp first: it is the grasp the task asked for, and where it can be followed it is
    the least wrist motion near the user (a turn that saves joint travel swings the wrist toward the
    user's hand on the kitchen's oven, and the near-user speed limit then makes the swing slower)."""
    if tol is None:
        return plan_cartesian(checker, ik, start, tcp_poses, what)
    turn, _ = turn_and_tilt(np.asarray(tcp_poses[0], float), ik.kin.tcp(np.asarray(start, float)))
    if abs(turn) < 1e-6 and (tol.end_turn_rad is None or abs(tol.end_turn_rad) < 1e-6):
        try:
            return plan_cartesian(checker, ik, start, tcp_poses, what)
        except Infeasible:
            pass
    return follow_with_turn(checker, ik, start, tcp_poses, tol, what)


@dataclass(frozen=True)
class HandleDeviation:
    """The worst of a stream against its nominal pose path: TCP distance from the path (m), |turn|
    about the handle and the handle's tilt (rad), each at its setpoint index."""

    position_m: float
    position_at: int
    turn_rad: float
    turn_at: int
    tilt_rad: float
    tilt_at: int


def handle_deviation(kin: Kinematics, Q: np.ndarray, tcp_poses, point_tcp=(0.0, 0.0, 0.0),
                     grasp_turn_rad: float = 0.0) -> HandleDeviation:
    """Each setpoint against the nearest point of the nominal path: ``point_tcp`` (the handle's axis
    point) against the polyline of its nominal positions, the orientation against the nominal one
    interpolated (geodesically) along the nearest piece; the turn counted from the target's own
    grasp (the nominal poses carry ``grasp_turn_rad``)."""
    N = np.asarray([np.asarray(T, float) for T in tcp_poses])
    P = kin.tcp_batch(np.asarray(Q, float))
    p = np.asarray(point_tcp, float)
    nominal = N[:, :3, :3] @ p + N[:, :3, 3]
    actual = P[:, :3, :3] @ p + P[:, :3, 3]
    A, d = nominal[:-1], np.diff(nominal, axis=0)
    L2 = np.maximum(np.einsum("ij,ij->i", d, d), 1e-18)
    m, sm, pos = nearest_pieces(np.ascontiguousarray(actual), np.ascontiguousarray(A), np.ascontiguousarray(d), L2)
    # the rotation of each piece as an axis-angle vector, scaled by where the setpoint falls on it
    rel = np.einsum("mji,mjk->mik", N[:-1, :3, :3], N[1:, :3, :3])
    w = Rotation.from_matrix(rel).as_rotvec()
    Rn = N[m, :3, :3] @ Rotation.from_rotvec(w[m] * sm[:, None]).as_matrix()
    R = np.einsum("sji,sjk->sik", Rn, P[:, :3, :3])  # actual in the nominal frame
    turns = np.abs(np.arctan2(R[:, 0, 2] - R[:, 2, 0], R[:, 0, 0] + R[:, 2, 2]) + grasp_turn_rad)
    tilts = np.arccos(np.clip(R[:, 1, 1], -1.0, 1.0))
    a, b, c = int(pos.argmax()), int(turns.argmax()), int(tilts.argmax())
    return HandleDeviation(float(pos[a]), a, float(turns[b]), b, float(tilts[c]), c)


def check_on_handle(report: VerificationReport, stream, kin: Kinematics, tcp_poses, tol: GraspTolerance) -> VerificationReport:
    """``report`` failed with ``grasp_constraint`` where some setpoint leaves the handle: the TCP
    farther than ``tol.position_m`` from the nominal path, the turn beyond +-``tol.turn_rad`` of the
    target's own grasp, or
    the handle's direction tilted more than ``tol.tilt_rad``."""
    dev = handle_deviation(kin, stream.q, tcp_poses, tol.axis_point_tcp, tol.grasp_turn_rad)
    facts = dict(off_path_mm=round(dev.position_m * 1000, 2), turn_deg=round(math.degrees(dev.turn_rad), 2),
                 tilt_deg=round(math.degrees(dev.tilt_rad), 2), position_tolerance_mm=round(tol.position_m * 1000, 2),
                 grasp_freedom_deg=round(math.degrees(tol.turn_rad), 2), tilt_tolerance_deg=round(math.degrees(tol.tilt_rad), 2))
    if dev.position_m > tol.position_m:
        what, k = f"the hand is {dev.position_m * 1000:.1f} mm off the handle's path (tolerance {tol.position_m * 1000:.0f} mm)", dev.position_at
    elif dev.turn_rad > tol.turn_rad:
        what, k = (f"the grasp turns {math.degrees(dev.turn_rad):.1f} deg about the handle "
                   f"(freedom {math.degrees(tol.turn_rad):.0f} deg)"), dev.turn_at
    elif dev.tilt_rad > tol.tilt_rad:
        what, k = (f"the handle's direction tilts {math.degrees(dev.tilt_rad):.1f} deg in the hand "
                   f"(tolerance {math.degrees(tol.tilt_rad):.1f} deg)"), dev.tilt_at
    else:
        return report
    return replace(report, ok=False, reason=ErrorCode.GRASP_CONSTRAINT.value, detail=f"{what} at t = {stream.t[k]:.3f} s",
                   failures=report.failures + (ErrorCode.GRASP_CONSTRAINT.value,), facts={**facts, "t_s": float(stream.t[k])})


__all__ = ["GraspTolerance", "HandleDeviation", "check_on_handle", "follow_with_turn", "handle_deviation", "plan_poses",
           "turn_and_tilt"]
