"""The planning stages: one interface, ``run(work) -> work``, over immutable work values.

Each stage reads the work of the stages before it and returns a new value with its own typed
result filled in (as MoveIt's planning adapters pass a request on): ``GoalStage`` (IK goal
candidates), ``PathStage`` (OMPL or the Cartesian IK chain), ``ParameterizeStage`` (TOPP-RA),
``SetpointStage`` (ruckig's 250 Hz following and a segment's hold), ``VerifyStage`` (every setpoint)
per segment; ``ChainStage`` (the segments as one stream) and ``StopStage`` (the stop envelope) per
plan; ``ConnectionStage`` (an arm's state to a plan's start, verified) before a plan is streamed.
A stage's ``name`` is its key in ``timing_ms``; its ``stage`` is where its errors are placed
(``Failure.stage``, hence ``PlanResult.status``). ``PlanningPipeline`` (planner/pipeline.py)
composes them as lists and runs them with ``run_stages``.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, field, replace
from enum import StrEnum

import numpy as np

from core.arm import DT
from core.arrays import freeze_arrays
from core.errors import AdlMotionError, Infeasible, InvalidInput, Stage
from core.poses import pose_error

from .collision import AttachedObject, CollisionChecker
from .constrained_path import GraspTolerance, check_on_handle, plan_poses
from .goals import GoalCandidates, rank_configurations, resolve_pose
from .kinematics import Kinematics
from .parameterization import TimedTrajectory, parameterize
from .path_planning import JointPath, PathKind, PlannerSettings, interpolate_poses, plan_cartesian, plan_free
from .robot_model import JointLimits, RobotModel
from .setpoints import ArmState, SetpointStream, chain, connect, follow
from .speed_limits import RegionSpeedLimits
from .stopping import StopEnvelope, stop_envelope
from .verification import GOAL_TOL_M, GOAL_TOL_RAD, VerificationReport, verify


class SegmentKind(StrEnum):
    """What a segment asks of the path stage (a string enum: compares equal to its value)."""

    FREE = "free"  # OMPL to a TCP pose or joint goal
    LINEAR = "linear"  # a straight TCP line to a pose
    POSES = "poses"  # follow a dense TCP pose sequence (door arcs, pen strokes)


@dataclass(frozen=True)
class SegmentGoal:
    """One move of a task, in the arm's base frame.

    kind: ``free`` (OMPL to a TCP pose or joint goal), ``linear`` (straight TCP line to a pose),
    ``poses`` (follow a dense TCP pose sequence: door arcs, pen strokes).
    """

    kind: SegmentKind
    label: str
    tcp_pose: np.ndarray | None = None  # 4x4, base frame (free / linear)
    joints: np.ndarray | None = None  # joint goal (free)
    poses: tuple[np.ndarray, ...] = ()  # dense TCP poses (poses)
    payload_kg: float = 0.0
    attached: AttachedObject | None = None  # object carried during this segment
    allow: tuple[tuple[str, str], ...] = ()  # contacts allowed in this segment (gripper with the grasped body)
    level_tolerance_rad: float | None = None  # keep the TCP z axis within this of its start direction
    also_attached: tuple[AttachedObject, ...] = ()  # carried rigidly with ``attached`` (a spoon's bowl beside its handle)
    # (carried body, scene body, margin_m) replacing that pair's margin in this segment only (the
    # bite presentation: the spoon's bowl may come to the stand-off from the face; docs/SAFETY.md)
    margin_exceptions: tuple[tuple[str, str, float], ...] = ()
    max_speed_mps: float | None = None  # cap on the TCP and carried-object speed through the segment
    hold_s: float = 0.0  # rest at the segment's end this long (the user takes the bite), inside its stream
    grasp_tolerance: GraspTolerance | None = None  # poses: the hand may turn about the handle it holds (constrained_path)

    def __post_init__(self):
        object.__setattr__(self, "kind", SegmentKind(self.kind))  # a bare string is checked and typed
        freeze_arrays(self)  # read-only: a frozen value is not changed through its arrays


@dataclass(frozen=True)
class SegmentResult:
    goal: SegmentGoal
    path: JointPath
    stream: SetpointStream
    report: VerificationReport
    n_goal_candidates: int
    timing_ms: dict[str, float] = field(default_factory=dict)  # this segment's stage times
    repairs: tuple[str, ...] = ()  # what was redone after a verification failure (pipeline's REPAIR_STEPS)
    # every goal candidate of a free move (resolved once; the block retry plans to the next one)
    goal_candidates: GoalCandidates | None = field(default=None, repr=False, compare=False)
    goal_candidate: int | None = None  # a free move: which of its goal candidates (best cost first) it ends in


@dataclass(frozen=True)
class SegmentWork:
    """One segment on its way through the segment stages: the inputs, then each stage's result."""

    goal: SegmentGoal
    checker: CollisionChecker
    q0: np.ndarray  # the segment's start, at rest
    settings: PlannerSettings
    candidate: int | None = None  # the one goal candidate to plan to (a block retry's); None: all of them
    resolved: GoalCandidates | None = None  # every goal candidate, resolved by an earlier attempt
    tight: bool = False  # retime along a tighter path, slower (a repair step)
    candidates: GoalCandidates | None = None  # GoalStage: those planned to
    n_candidates: int = 0
    path: JointPath | None = None  # PathStage
    speed_limits: RegionSpeedLimits | None = None  # ParameterizeStage
    speed_points: tuple = ()
    trajectory: TimedTrajectory | None = None
    stream: SetpointStream | None = None  # SetpointStage
    report: VerificationReport | None = None  # VerifyStage

    def __post_init__(self):
        freeze_arrays(self)  # read-only: a frozen value is not changed through its arrays


@dataclass(frozen=True)
class PlanWork:
    """The verified segments on their way through the plan stages."""

    goals: tuple[SegmentGoal, ...]
    segments: tuple[SegmentResult, ...]
    stream: SetpointStream | None = None  # ChainStage: the segments' streams as one
    tau: np.ndarray | None = None
    goal_error: tuple[float, float] = (0.0, 0.0)  # m, rad at the last setpoint
    stop: StopEnvelope | None = None  # StopStage

    def __post_init__(self):
        freeze_arrays(self)  # read-only: a frozen value is not changed through its arrays


class PlanningStage:
    """A stage: ``run(work) -> work`` (a new immutable value with this stage's result), over the
    ``pipe``'s robot model, scene checkers and options; ``name`` is its key in ``timing_ms``,
    ``stage`` where its errors are placed."""

    name: str
    stage: Stage

    def __init__(self, pipe: "PlanningPipeline"):
        self.pipe = pipe

    def run(self, work):
        raise NotImplementedError


class GoalStage(PlanningStage):
    """Goal candidates: every collision-free IK solution of a free move's goal, ranked (planner/goals.py)."""

    name, stage = "ik", Stage.IK

    def run(self, w: SegmentWork) -> SegmentWork:
        g = w.goal
        if g.kind != "free":
            return w
        cands = w.resolved
        if cands is None:
            if g.joints is not None:
                cands = rank_configurations(w.checker, [np.asarray(g.joints, float)], w.q0, g.label)
            else:
                cands = resolve_pose(self.pipe.ik, w.checker, g.tcp_pose, w.q0, g.label)
        n_cand, k = len(cands.configurations), w.candidate
        chosen = cands
        if k is not None:  # that one alone (a block's retry)
            if k >= n_cand:
                raise Infeasible(f"{g.label}: no further goal candidate", code="no_path")
            chosen = GoalCandidates(cands.configurations[k:k + 1], cands.costs[k:k + 1], cands.rejected, cands.n_ik_solutions)
        return replace(w, resolved=cands, candidates=chosen, n_candidates=n_cand)


class PathStage(PlanningStage):
    """The joint path: OMPL for a free move (the level carry's own), the IK chain of a Cartesian one."""

    name, stage = "path", Stage.PATH

    def run(self, w: SegmentWork) -> SegmentWork:
        g, pipe, lim = w.goal, self.pipe, self.pipe.robot.limits
        # a block's retry (``w.candidate``) asks for that other candidate: a real move
        if g.kind == "free" and w.candidate is None and (note := self._start_at_goal(w.q0, g)) is not None:
            return replace(w, path=JointPath(np.array([w.q0, w.q0]), REST_PATH, "none", 0.0, notes=(note,)))
        if g.kind == "free":
            if g.level_tolerance_rad is not None:
                path = self._plan_level(w.checker, w.q0, w.candidates, g, w.settings)
            else:
                path = plan_free(w.checker, w.q0, w.candidates.configurations, np.asarray(lim.lower), np.asarray(lim.upper),
                                 w.settings)
        else:
            poses = g.poses if g.kind == "poses" else tuple(interpolate_poses(pipe.kin.tcp(w.q0), g.tcp_pose))
            path = plan_poses(w.checker, pipe.ik, w.q0, poses, g.grasp_tolerance, g.label)
        return replace(w, path=path)

    def _start_at_goal(self, q0: np.ndarray, g: SegmentGoal) -> str | None:
        """The ``path_notes`` entry of a free move whose start already satisfies its goal within the
        verifier's goal tolerance (1 mm, 0.5 deg; a joint goal also every joint within 0.5 deg); None otherwise."""
        kin = self.pipe.kin
        target = g.tcp_pose if g.tcp_pose is not None else kin.tcp(g.joints)
        err_m, err_rad = pose_error(kin.tcp(q0), target)
        if err_m > GOAL_TOL_M or err_rad > GOAL_TOL_RAD:
            return None
        if g.joints is not None and float(np.max(np.abs(np.asarray(g.joints, float) - q0))) > GOAL_TOL_RAD:
            return None  # the same pose on another joint branch (or a turn of J6): a real move
        return (f"start already at the goal ({err_m * 1e3:.2f} mm, {math.degrees(err_rad):.3f} deg): "
                "no motion, a segment at rest of zero duration")

    def _plan_level(self, checker, q0, cands: GoalCandidates, g: SegmentGoal, settings: PlannerSettings) -> JointPath:
        """A carry that keeps the TCP z axis within the tolerance of its start direction.

        First the straight TCP line (orientation held exactly, yaw interpolated); if it is blocked,
        OMPL plans with a validity checker that also requires the tilt, on edges subdivided so the
        tilt is checked every 2 degrees of joint motion. The tolerance is then verified on every
        setpoint (``_check_level``).
        """
        try:
            return plan_cartesian(checker, self.pipe.ik, q0, interpolate_poses(self.pipe.kin.tcp(q0), g.tcp_pose), g.label)
        except Infeasible:
            pass
        z0 = self.pipe.kin.tcp(q0)[:3, 2]
        tol = 0.7 * g.level_tolerance_rad  # leave room for the smoothing between waypoints
        kin = self.pipe.kin

        class Level:
            def is_valid(self, q):
                return _tilts(kin.tcp(q)[:3, 2], z0) <= tol and checker.is_valid(q)

            def motion_valid(self, a, b):
                a, b = np.asarray(a), np.asarray(b)
                n = max(2, int(np.ceil(np.max(np.abs(b - a)) / math.radians(2.0))) + 1)
                s = np.linspace(0, 1, n)[:, None]
                if np.any(_tilts(kin.tcp_batch(a + s * (b - a))[:, :3, 2], z0) > tol):  # every 2 degrees, one batched FK
                    return False
                return checker.motion_valid(a, b)

        lim = self.pipe.robot.limits
        goals = [c for c in cands.configurations if _tilts(kin.tcp(c)[:3, 2], z0) <= tol]
        if not goals:
            raise Infeasible(f"{g.label}: no goal configuration keeps the carried object level", code="orientation_constraint")
        path = plan_free(Level(), q0, goals, np.asarray(lim.lower), np.asarray(lim.upper), settings)
        return JointPath(_densify(path.waypoints, math.radians(2.0)), "carry", path.planner, path.planning_time_s, path.goal_index)


class ParameterizeStage(PlanningStage):
    """TOPP-RA timing under the joint, torque and near-user speed limits (planner/parameterization.py)."""

    name, stage = "parameterize", Stage.TIMING

    def run(self, w: SegmentWork) -> SegmentWork:
        g, pipe = w.goal, self.pipe
        points = tuple(dict.fromkeys(p for a in (g.attached, *g.also_attached) for p in speed_points(a)))
        speed_limits = pipe.speed_limits.for_segment(pipe.robot, g.payload_kg, g.max_speed_mps)
        if w.path.kind == REST_PATH:  # nothing to time (a path of zero length); SetpointStage holds the start
            return replace(w, speed_limits=speed_limits, speed_points=points)
        options = replace(pipe.options, speed_points_tcp=points)
        if w.path.kind == "cartesian" and not w.tight:  # a dense IK chain: a spline (path_geometry's docstring)
            options = replace(options, path=replace(options.path, shape=options.path.cartesian_shape))
        if w.tight:  # the repair's retime: blends (the shape the bound holds for by construction), tighter
            options = replace(options, safety_factor=REPAIR_LIMIT_FACTOR * options.safety_factor,
                              path=replace(options.path, max_deviation_rad=options.path.max_deviation_rad / REPAIR_DEVIATION_DIVISOR))
        # Without user regions there is no near-user limit (the plan's warnings say so).
        regions = w.checker.region_distances if w.checker.scene.regions else None
        traj = parameterize(w.path.waypoints, pipe.robot.limits, robot=pipe.robot, payload_kg=g.payload_kg,
                            region_distances=regions, speed_limits=speed_limits, options=options,
                            kinematics=pipe.kin, dynamics=pipe.dynamics_for(g.payload_kg))
        return replace(w, speed_limits=speed_limits, speed_points=points, trajectory=traj)


class SetpointStage(PlanningStage):
    """ruckig's 250 Hz following of the timed path, and the segment's hold at its end (planner/setpoints.py)."""

    name, stage = "setpoints", Stage.TIMING

    def run(self, w: SegmentWork) -> SegmentWork:
        if w.path.kind == REST_PATH:
            stream = at_rest(w.q0)
        else:
            stream = follow(w.trajectory, self.pipe.robot.limits, robot=self.pipe.robot, kinematics=self.pipe.kin)
        if w.goal.hold_s > 0:
            stream = hold_at_end(stream, w.goal.hold_s)
        return replace(w, stream=stream)


class VerifyStage(PlanningStage):
    """The check of every setpoint (planner/verification.py), the level carry's tilt and a swing's hold on the handle."""

    name, stage = "verify", Stage.VERIFY

    def run(self, w: SegmentWork) -> SegmentWork:
        g, pipe = w.goal, self.pipe
        goal = g.tcp_pose if g.tcp_pose is not None else (g.joints if g.joints is not None else pipe.kin.tcp(w.path.waypoints[-1]))
        if g.kind == "poses":  # with a grasp freedom the turn it ends at is the path's (checked on every setpoint below)
            goal = g.poses[-1] if g.grasp_tolerance is None else pipe.kin.tcp(w.path.waypoints[-1])
        report = verify(w.stream, pipe.robot, pipe.robot.limits, g.payload_kg, w.checker, goal, w.speed_limits,
                        speed_points_tcp=w.speed_points, kinematics=pipe.kin, dynamics_for=pipe.dynamics_for)
        if report.ok and g.level_tolerance_rad is not None:
            report = self._check_level(w.stream, g, report)
        if report.ok and g.grasp_tolerance is not None:
            report = check_on_handle(report, w.stream, pipe.kin, g.poses, g.grasp_tolerance)
        return replace(w, report=report)

    def _check_level(self, stream: SetpointStream, g: SegmentGoal, report: VerificationReport) -> VerificationReport:
        z0 = self.pipe.kin.tcp(stream.q[0])[:3, 2]
        tilts = _tilts(self.pipe.kin.tcp_batch(stream.q)[:, :3, 2], z0)  # every setpoint, one batched FK
        worst = float(tilts.max())
        if worst > g.level_tolerance_rad:
            k = int(tilts.argmax())
            return replace(report, ok=False, reason="orientation_constraint",
                           detail=f"the carried object tilts {math.degrees(worst):.1f} deg at t = {stream.t[k]:.3f} s "
                                  f"(tolerance {math.degrees(g.level_tolerance_rad):.1f} deg)",
                           failures=report.failures + ("orientation_constraint",))
        return report


class ChainStage(PlanningStage):
    """The verified segments' streams as one (each starts at rest where the previous ends), their torques
    and the goal error at the last setpoint. Timed as part of the verification."""

    name, stage = "verify", Stage.VERIFY

    def run(self, w: PlanWork) -> PlanWork:
        segs = w.segments
        stream = chain([r.stream for r in segs], [r.goal.payload_kg for r in segs]) if len(segs) > 1 else segs[0].stream
        tau = np.concatenate([r.report.tau[(1 if k else 0):] for k, r in enumerate(segs)])
        return replace(w, stream=stream, tau=tau, goal_error=self._goal_error(w.goals[-1], stream.q[-1]))

    def _goal_error(self, g: SegmentGoal, q: np.ndarray) -> tuple[float, float]:
        kin = self.pipe.kin
        if g.joints is not None and g.tcp_pose is None:
            return pose_error(kin.tcp(q), kin.tcp(g.joints))
        target = g.poses[-1] if g.kind == "poses" else g.tcp_pose
        return pose_error(kin.tcp(q), target)



class StopStage(PlanningStage):
    """The path-keeping stop from the plan's fastest setpoint, as the executor would stream it, with the
    heaviest payload of the plan (its torques are the hardest to keep while braking): planner/stopping.py."""

    name, stage = "stop", Stage.VERIFY

    def run(self, w: PlanWork) -> PlanWork:
        pipe = self.pipe
        heaviest = max(r.goal.payload_kg for r in w.segments)
        stop = stop_envelope(w.stream, pipe.robot.limits, robot=pipe.robot, payload_kg=heaviest, stride=None,
                             kinematics=pipe.kin, dynamics=pipe.dynamics_for(heaviest))
        return replace(w, stop=stop)


@dataclass(frozen=True)
class ConnectionWork:
    """From the arm's measured state to a plan's start at rest (the executor's connection)."""

    state: ArmState
    start: np.ndarray
    payload_kg: float
    attached: AttachedObject | None = None  # the object the plan's first segment carries
    scale: tuple[float, float, float] = (0.25, 0.5, 0.5)  # of the velocity, acceleration, jerk limits
    slowdowns: int = 3  # re-made twice as slow in time over the near-user speed limit, this often
    dt: float = DT
    stream: SetpointStream | None = None  # the result: the last connection made
    report: VerificationReport | None = None  # and its verification (``report.ok``: it may be streamed)

    def __post_init__(self):
        freeze_arrays(self)  # read-only: a frozen value is not changed through its arrays


class ConnectionStage(PlanningStage):
    """The jerk-limited connection (``planner.setpoints.connect``) verified by ``verify`` against the full
    limits, the payload's torques, the scene's clearances and the near-user speed limits of the TCP and of
    the carried object. Over the near-user speed limit it is made again twice as slow in time (velocity,
    acceleration and jerk scales / 2, 4, 8), up to ``slowdowns`` times. The executor runs it before a plan
    starts (service/executor.py); ``pipe`` None: no scene (limits and torques only)."""

    name, stage = "setpoints", Stage.VERIFY

    def __init__(self, pipe: "PlanningPipeline | None", robot: RobotModel | None = None):
        super().__init__(pipe)
        self.robot = pipe.robot if pipe is not None else (robot or RobotModel.default())

    def run(self, w: ConnectionWork) -> ConnectionWork:
        pipe, robot = self.pipe, self.robot
        checker = None if pipe is None else pipe.checker_for(w.attached)
        speed = None if pipe is None else pipe.speed_limits.for_segment(robot, w.payload_kg)
        points, scale = speed_points(w.attached), tuple(w.scale)
        for _ in range(w.slowdowns + 1):
            stream = connect(w.state, w.start, scaled_limits(robot.limits, scale), dt=w.dt)
            report = verify(stream, robot, robot.limits, w.payload_kg, checker, None, speed, speed_points_tcp=points,
                            **({} if pipe is None else {"kinematics": pipe.kin, "dynamics_for": pipe.dynamics_for}))
            if report.ok or report.reason != "speed_limit":
                break
            scale = (scale[0] / 2, scale[1] / 4, scale[2] / 8)  # the same profile shape, every speed halved
        return replace(w, stream=stream, report=report)


def scaled_limits(limits: JointLimits, scale: tuple[float, float, float]) -> JointLimits:
    """``limits`` with velocity, acceleration and jerk scaled (positions and torques unchanged)."""
    return replace(limits, velocity=tuple(v * scale[0] for v in limits.velocity),
                   acceleration=tuple(v * scale[1] for v in limits.acceleration),
                   jerk=tuple(v * scale[2] for v in limits.jerk))


def run_stages(stages, work, timing: dict):
    """``work`` through ``stages`` in order; each stage's time is added to ``timing[stage.name]`` (ms),
    and its error is placed at its ``stage``."""
    for st in stages:
        t0 = time.perf_counter()
        try:
            work = st.run(work)
        except AdlMotionError as e:
            raise type(e).of(e.failure.at(stage=st.stage)) from e
        finally:
            timing[st.name] = timing.get(st.name, 0.0) + (time.perf_counter() - t0) * 1000
    return work



# A tight retime (a repair step, planner/pipeline.py REPAIR_STEPS): the blend deviation / 4 and the
# limits x 0.85, so that the follower lags less.
REPAIR_DEVIATION_DIVISOR = 4.0
REPAIR_LIMIT_FACTOR = 0.85


def speed_points(attached: AttachedObject | None) -> tuple[tuple[float, float, float], ...]:
    """TCP-frame points whose speed the near-user limit bounds: the tool's tip (the TCP) and, for a
    carried object, the corners of its bounding box (the object's points are inside it, and the
    speed of a point of a rigid body is convex in the point, so no point of the object is faster)."""
    points = [(0.0, 0.0, 0.0)]
    if attached is not None:
        s = [float(v) for v in attached.size]
        if attached.shape == "box":
            half = (s[0] / 2, s[1] / 2, s[2] / 2)
        elif attached.shape == "sphere":
            half = (s[0],) * 3
        elif attached.shape == "capsule":
            half = (s[0], s[0], s[1] / 2 + s[0])
        elif attached.shape == "cylinder":
            half = (s[0], s[0], s[1] / 2)
        else:
            raise InvalidInput(f"carried object {attached.name!r} has shape {attached.shape!r}; use box, sphere, capsule or cylinder",
                               field="object")
        T = attached.pose.matrix()
        corners = np.array([[sx * half[0], sy * half[1], sz * half[2]] for sx in (-1, 1) for sy in (-1, 1) for sz in (-1, 1)])
        points += [tuple(float(v) for v in T[:3, :3] @ c + T[:3, 3]) for c in corners]
    return tuple(points)


# ``JointPath.kind`` of a free move whose start already satisfies its goal (``PathStage``): no motion,
# its stream the one setpoint at rest where it starts (``at_rest``), verified like any other.
REST_PATH = PathKind.REST


def at_rest(q) -> SetpointStream:
    """One setpoint at rest at ``q``: a segment of zero duration."""
    q = np.asarray(q, float).reshape(1, 6)
    z = np.zeros_like(q)
    return SetpointStream(DT, np.zeros(1), q, z, z.copy(), z.copy(), "rest")


def hold_at_end(stream: SetpointStream, seconds: float) -> SetpointStream:
    """``stream`` followed by its last state at rest for ``seconds`` (whole 4 ms steps, rounded up)."""
    n = int(math.ceil(seconds / stream.dt - 1e-9))
    q = np.repeat(stream.q[-1:], n + 1, axis=0)
    z = np.zeros_like(q)
    rest = SetpointStream(stream.dt, np.arange(n + 1) * stream.dt, q, z, z, z.copy(), "hold")
    return replace(chain([stream, rest]), kind=stream.kind)



def _tilts(Z: np.ndarray, z0: np.ndarray):
    """The level carry's tilt (rad): the angle between the tool axis Z ((3,) or (N, 3)) and its start
    direction z0."""
    return np.arccos(np.clip(Z @ z0, -1.0, 1.0))


def _densify(W: np.ndarray, step: float) -> np.ndarray:
    out = [W[0]]
    for a, b in zip(W[:-1], W[1:]):
        n = max(1, int(np.ceil(np.max(np.abs(b - a)) / step)))
        out.extend(a + (b - a) * s for s in np.linspace(0, 1, n + 1)[1:])
    return np.array(out)


