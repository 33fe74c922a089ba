"""Path planning in joint space: OMPL for free-space moves, IK chains for Cartesian segments.

Collision checking is the checker's (planner/collision.py): OMPL gets its state validity from
``checker.is_valid`` and, through a custom MotionValidator, whole edges from
``checker.motion_valid`` (one batched call per edge, not one Python call per state); a Cartesian
segment checks a chunk of its IK steps' edges in one ``checker.edges_valid`` call.

Reproducibility: OMPL seeds every RNG it creates from one global generator. ``ou.RNG.setSeed``
resets that generator (OMPL logs that sampling "already started", but new RNG instances are
seeded from the reset generator), and every plan builds a fresh SpaceInformation, planner and
simplifier, so a given seed gives the same path in any process, whatever ran before.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, field
from enum import StrEnum
from typing import Protocol, Sequence

import numpy as np
import pinocchio as pin

from core.arrays import freeze_arrays
from core.errors import Infeasible, InvalidInput
from core.poses import pose_error

from .ik import InverseKinematics

PLANNERS = ("RRTConnect", "RRTstar", "BITstar", "PRM", "AORRTC", "InformedRRTstar", "PRMstar")
DEFAULT_PLANNER = "RRTConnect"


class ValidityChecker(Protocol):
    def is_valid(self, q) -> bool: ...

    def motion_valid(self, q0, q1) -> bool: ...


class EdgesChecker(ValidityChecker, Protocol):
    def edges_valid(self, Q0, Q1) -> np.ndarray: ...  # (M,) bool: motion_valid of each edge Q0[e] -> Q1[e]

    def check(self, q): ...  # the contact report (closest pair, clearance) of one state


@dataclass(frozen=True)
class PlannerSettings:
    planner: str = DEFAULT_PLANNER
    time_budget_s: float = 2.0
    seed: int = 1
    simplify: bool = True
    # OMPL's RRT step: joint-space distance (rad, Euclidean) of one tree extension
    range_rad: float = 1.5

    def __post_init__(self):
        if self.planner not in PLANNERS:
            raise InvalidInput(f"unknown planner {self.planner!r}; choose one of {', '.join(PLANNERS)}", field="planner")
        if not (0.0 < self.time_budget_s <= 60.0) or not math.isfinite(self.time_budget_s):
            raise InvalidInput(f"time_budget_s must be in (0, 60] s, got {self.time_budget_s}", field="time_budget_s")


class PathKind(StrEnum):
    """How a ``JointPath`` was made (a string enum: compares equal to its value)."""

    FREE = "free"  # OMPL
    DIRECT = "direct"  # the straight joint move, when it is free
    CARTESIAN = "cartesian"  # the IK chain of a TCP pose sequence
    CARRY = "carry"  # OMPL under the level carry's tilt constraint
    REST = "rest"  # a free move whose start already meets its goal: no motion


@dataclass(frozen=True)
class JointPath:
    """A piecewise-linear joint-space path whose every edge the checker validated."""

    waypoints: np.ndarray  # (K, 6)
    kind: PathKind
    planner: str
    planning_time_s: float
    goal_index: int = 0  # which goal candidate was reached
    notes: tuple[str, ...] = field(default=())

    def __post_init__(self):
        object.__setattr__(self, "kind", PathKind(self.kind))  # a bare string is checked and typed
        freeze_arrays(self)  # read-only: a frozen result is not changed through its arrays

    @property
    def length_rad(self) -> float:
        return float(np.sum(np.linalg.norm(np.diff(self.waypoints, axis=0), axis=1)))


def _ompl():
    from ompl import base as ob
    from ompl import geometric as og
    from ompl import util as ou

    ou.setLogLevel(ou.LOG_NONE)
    return ob, og, ou


def plan_free(
    checker: ValidityChecker,
    start: np.ndarray,
    goals: Sequence[np.ndarray],
    lower: np.ndarray,
    upper: np.ndarray,
    settings: PlannerSettings = PlannerSettings(),
) -> JointPath:
    """A collision-free joint path from ``start`` to any of ``goals`` (a goal region of IK solutions)."""
    t0 = time.perf_counter()
    start = np.asarray(start, dtype=float)
    goals = [np.asarray(g, dtype=float) for g in goals]
    if not goals:
        raise Infeasible("no goal configuration to plan to", code="no_path")
    if not checker.is_valid(start):
        raise Infeasible("the start configuration is in collision (or inside a safety margin)", code="start_in_collision")
    # The straight joint-space move is the shortest and the most predictable for the user: take it
    # whenever it is free.
    for i, g in enumerate(goals):
        if checker.motion_valid(start, g):
            return JointPath(np.vstack([start, g]), "direct", "direct", time.perf_counter() - t0, i)

    ob, og, ou = _ompl()
    ou.RNG.setSeed(int(settings.seed) % (2**31 - 2) + 1)
    space = ob.RealVectorStateSpace(6)
    bounds = ob.RealVectorBounds(6)
    # Sample only within a turn of where the motion happens: the +-360 deg ranges of J1/J4/J6
    # otherwise quadruple the sampled volume for nothing.
    pts = np.vstack([start] + goals)
    lo = np.maximum(lower, pts.min(axis=0) - math.pi)
    hi = np.minimum(upper, pts.max(axis=0) + math.pi)
    for j in range(6):
        bounds.setLow(j, float(lo[j]))
        bounds.setHigh(j, float(hi[j]))
    space.setBounds(bounds)
    si = ob.SpaceInformation(space)
    si.setStateValidityChecker(lambda s: checker.is_valid([s[0], s[1], s[2], s[3], s[4], s[5]]))

    class EdgeValidator(ob.MotionValidator):
        def checkMotion(self, s1, s2, *rest):  # noqa: N802 - OMPL API
            return checker.motion_valid([s1[k] for k in range(6)], [s2[k] for k in range(6)])

    mv = EdgeValidator(si)
    si.setMotionValidator(mv)
    si.setup()
    ss = og.SimpleSetup(si)
    s = space.allocState()
    for j in range(6):
        s[j] = float(start[j])
    ss.setStartState(s)
    goal_states = ob.GoalStates(si)
    for g in goals:
        gs = space.allocState()
        for j in range(6):
            gs[j] = float(g[j])
        if np.all(g >= lo - 1e-9) and np.all(g <= hi + 1e-9):
            goal_states.addState(gs)
    ss.setGoal(goal_states)
    planner = getattr(og, settings.planner)(si)
    if hasattr(planner, "setRange") and settings.planner in ("RRTConnect", "RRTstar", "InformedRRTstar"):
        planner.setRange(settings.range_rad)
    ss.setPlanner(planner)
    status = ss.solve(settings.time_budget_s)
    if not ss.haveExactSolutionPath():
        raise Infeasible(
            f"{settings.planner} found no collision-free path within {settings.time_budget_s:g} s "
            f"({str(status)}); the goal may be enclosed by obstacles, or allow more time",
            code="no_path",
        )
    path = ss.getSolutionPath()
    if settings.simplify:
        simplify_bounded(og.PathSimplifier(si), path)
    W = np.array([[path.getState(k)[j] for j in range(6)] for k in range(path.getStateCount())])
    W = shortcut(checker, W)
    end = W[-1]
    gi = int(np.argmin([np.max(np.abs(end - goals[i])) for i in range(len(goals))]))
    # keep ss/mv alive until here: OMPL holds raw pointers to the Python validator
    del ss, mv
    return JointPath(W, "free", settings.planner, time.perf_counter() - t0, gi)


# OMPL's simplifySolution(t) loops its simplifiers until none improves or t has passed, checking
# the clock only between passes: with a Python motion validator one pass over a long detour took
# 340-470 ms (about 200 edge checks), and a time-bounded result depends on the machine's speed.
# A fixed number of steps bounds the edge checks and keeps a seed's path the same everywhere.
SIMPLIFY_STEPS = 20


def simplify_bounded(ps, path) -> None:
    """Shorten an OMPL path in place with at most ~2 x SIMPLIFY_STEPS edge checks: random vertex
    shortcuts (reduceVertices), then per-joint partial shortcuts, each with a fixed step count."""
    ps.reduceVertices(path, SIMPLIFY_STEPS, SIMPLIFY_STEPS // 2, 0.33)
    ps.partialShortcutPath(path, SIMPLIFY_STEPS, SIMPLIFY_STEPS // 2, 0.33, 0.005)


def shortcut(checker: ValidityChecker, W: np.ndarray) -> np.ndarray:
    """Greedy line-of-sight shortcutting: from each kept waypoint jump to the farthest one the
    checker lets us reach in a straight line. Deterministic; every kept edge is validated."""
    if len(W) <= 2:
        return W
    out = [W[0]]
    i = 0
    while i < len(W) - 1:
        j = len(W) - 1
        while j > i + 1 and not checker.motion_valid(W[i], W[j]):
            j -= 1
        out.append(W[j])
        i = j
    return np.array(out)


def _closest(checker, q0, q1):
    """The contact report of the worst of a few samples along a failed edge (names the pair)."""
    worst = None
    for s in np.linspace(0.0, 1.0, 11):
        rep = checker.check(np.asarray(q0) + s * (np.asarray(q1) - np.asarray(q0)))
        if worst is None or rep.min_clearance_m < worst.min_clearance_m:
            worst = rep
    return worst


# -- Cartesian segments ---------------------------------------------------------------------------

CARTESIAN_STEP_M = 0.005  # TCP spacing of IK samples along a Cartesian segment
CARTESIAN_STEP_RAD = math.radians(2.0)
MAX_JOINT_STEP_RAD = 0.15  # per IK sample: larger means a configuration flip or a singularity


def _continue(ik: InverseKinematics, q: np.ndarray, T0: np.ndarray, T1: np.ndarray, k: int, n: int, what: str,
              depth: int = 0) -> list[np.ndarray]:
    """IK samples from q (at T0) to T1, bisecting the pose step where a joint moves fast.

    A joint step above MAX_JOINT_STEP_RAD is either a fast but continuous motion (near a
    singularity: halving the pose step halves the joint step) or a jump to another branch (it
    does not shrink). Up to five halvings tell them apart.
    """
    qn = ik.solve_local(ik.tcp_to_flange(T1), q)
    if qn is None:
        raise Infeasible(f"the {what} leaves the reachable workspace at sample {k} of {n} "
                         f"(TCP at {np.round(T1[:3, 3], 3).tolist()} m)", code="unreachable")
    step = float(np.max(np.abs(qn - q)))
    if step <= MAX_JOINT_STEP_RAD:
        return [qn]
    if depth >= 5:
        raise Infeasible(
            f"the {what} cannot be followed continuously: joint step of {math.degrees(step):.1f} deg at sample {k} "
            f"(a configuration flip or a singularity); move the goal or approach from another direction",
            code="cartesian_discontinuity",
        )
    mid = interpolate_poses(T0, T1)
    Tm = _midpose(T0, T1) if len(mid) <= 2 else mid[len(mid) // 2]
    first = _continue(ik, q, T0, Tm, k, n, what, depth + 1)
    return first + _continue(ik, first[-1], Tm, T1, k, n, what, depth + 1)


def _midpose(T0: np.ndarray, T1: np.ndarray) -> np.ndarray:
    from scipy.spatial.transform import Rotation, Slerp

    T = np.eye(4)
    T[:3, :3] = Slerp([0.0, 1.0], Rotation.from_matrix(np.stack([T0[:3, :3], T1[:3, :3]])))([0.5]).as_matrix()[0]
    T[:3, 3] = 0.5 * (T0[:3, 3] + T1[:3, 3])
    return T


def interpolate_poses(T0: np.ndarray, T1: np.ndarray) -> list[np.ndarray]:
    """Straight line in position, slerp in rotation, no sample farther apart than the steps."""
    dp, dr = pose_error(T0, T1)
    n = max(1, int(math.ceil(max(dp / CARTESIAN_STEP_M, dr / CARTESIAN_STEP_RAD))))
    s = np.linspace(0.0, 1.0, n + 1)
    T = np.tile(np.eye(4), (n + 1, 1, 1))
    T[:, :3, :3] = T0[:3, :3] @ _geodesic(pin.log3(T0[:3, :3].T @ T1[:3, :3]), s)  # every sample at once
    T[:, :3, 3] = (1 - s)[:, None] * T0[:3, 3] + s[:, None] * T1[:3, 3]
    return list(T)


def _geodesic(w: np.ndarray, s: np.ndarray) -> np.ndarray:
    """exp(s w) (M, 3, 3) for the rotation vector ``w`` (rad) at the fractions ``s`` (M,): the slerp from
    the identity to exp(w) (Rodrigues' formula, the whole batch in one pass; scipy's Slerp builds
    quaternion objects, a millisecond per call)."""
    theta = float(np.linalg.norm(w))
    if theta < 1e-12:
        return np.broadcast_to(np.eye(3), (len(s), 3, 3))
    kx, ky, kz = w / theta
    K = np.array([[0.0, -kz, ky], [kz, 0.0, -kx], [-ky, kx, 0.0]])
    a = s * theta
    return np.eye(3) + np.sin(a)[:, None, None] * K + (1.0 - np.cos(a))[:, None, None] * (K @ K)


# samples whose edges are checked in one batched call: large enough to amortise the call, small
# enough that IK past an early collision costs little
CARTESIAN_CHUNK = 32


def plan_cartesian(
    checker: EdgesChecker, ik: InverseKinematics, start: np.ndarray, tcp_poses: Sequence[np.ndarray], what: str = "segment"
) -> JointPath:
    """Follow TCP poses (densely sampled by the caller or by ``interpolate_poses``) with IK continuation.

    Fails with ``cartesian_discontinuity`` when a step would flip the configuration or cross a
    singularity (a joint jump above MAX_JOINT_STEP_RAD), ``unreachable`` when a pose has no IK
    solution near the previous one, ``collision`` when a sample or an edge is not free. The
    failure is the first one along the poses: IK runs a chunk of samples ahead, and the chunk's
    edges are checked in one ``edges_valid`` call before a later IK failure is reported.
    """
    t0 = time.perf_counter()
    path = [np.asarray(start, dtype=float)]
    n = len(tcp_poses) - 1
    k = 1
    while k <= n:
        base = len(path)
        sample = []  # the pose sample each new waypoint belongs to
        failure = None
        for kk in range(k, min(n, k + CARTESIAN_CHUNK - 1) + 1):
            try:
                steps = _continue(ik, path[-1], tcp_poses[kk - 1], tcp_poses[kk], kk, n, what)
            except Infeasible as e:
                failure = e
                break
            path += steps
            sample += [kk] * len(steps)
        if sample:
            ok = checker.edges_valid(np.array(path[base - 1:-1]), np.array(path[base:]))
            if not ok.all():
                e = int(np.argmin(ok))
                rep = _closest(checker, path[base - 1 + e], path[base + e])
                raise Infeasible(f"the {what} collides at sample {sample[e]} of {n}: "
                                 f"{' - '.join(rep.closest)} ({rep.min_clearance_m * 1000:.0f} mm clearance)",
                                 code="collision", bodies=list(rep.closest), clearance_mm=round(rep.min_clearance_m * 1000, 1))
        if failure is not None:
            raise failure
        k += CARTESIAN_CHUNK
    W = np.array(path)
    return JointPath(W, "cartesian", "ik_chain", time.perf_counter() - t0)
