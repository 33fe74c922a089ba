"""The planning pipeline: segment goals -> joint paths -> TOPPRA -> ruckig setpoints -> verification.

A task is a sequence of ``SegmentGoal``s (one for a pose or joint goal; several for an ADL). Each
segment starts at rest where the previous one ended, is planned, timed and turned into 4 ms
setpoints with its own payload and carried object, and is verified on every setpoint with the
checker that carries that object. The chained stream is what the result returns and what the
service streams: nothing else reaches the arm.
"""

from __future__ import annotations

import functools
import hashlib
import json
import math
import time
from dataclasses import dataclass, field, replace
from typing import Any

import numpy as np

from core.arm import DT
from core.errors import AdlMotionError, Failure, Infeasible, InvalidInput, PlanStatus, Stage
from core.poses import Pose, pose_error

from .collision import AttachedObject, CollisionChecker
from .constrained_path import GraspTolerance, check_on_handle, plan_poses
from .dynamics import Dynamics
from .goals import GoalCandidates, rank_configurations, resolve_pose
from .ik import InverseKinematics
from .kinematics import Kinematics
from .parameterization import ParameterizationOptions, parameterize
from .path_planning import JointPath, PlannerSettings, interpolate_poses, plan_cartesian, plan_free
from .robot_model import JOINT_NAMES, RobotModel
from .setpoints import SetpointStream, chain, follow
from .speed_limits import RegionSpeedLimits
from .stopping import StopEnvelope, stop_envelope
from .verification import VerificationReport, verify


@dataclass(frozen=True)
class SegmentGoal:
    """One move of a task, in the arm's base frame.

    kind: ``free`` (OMPL to a TCP pose or joint goal), ``linear`` (straight TCP line to a pose),
    ``poses`` (follow a dense TCP pose sequence: door arcs, pen strokes).
    """

    kind: str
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


@dataclass(frozen=True)
class SegmentResult:
    goal: SegmentGoal
    path: JointPath
    stream: SetpointStream
    report: VerificationReport
    n_goal_candidates: int
    timing_ms: dict[str, float] = field(default_factory=dict)  # this segment's stage times
    repairs: tuple[str, ...] = ()  # what was redone after a verification failure (see _segment_stages)
    goal_candidate: int | None = None  # a free move: which of its goal candidates (best cost first) it ends in


@dataclass(frozen=True)
class PlanResult:
    """The outcome of one plan request. ``to_dict()`` is the wire reply; ``trajectory()`` the file."""

    ok: bool
    plan_id: str
    request: dict
    scene: str
    stream: SetpointStream | None = None
    segments: tuple[SegmentResult, ...] = ()
    timing_ms: dict[str, float] = field(default_factory=dict)
    error: dict | None = None  # {"code", "message", ...} when not ok
    tau: np.ndarray | None = None
    goal_error_m: float | None = None
    goal_error_rad: float | None = None
    warnings: tuple[str, ...] = ()  # conditions the caller must know (e.g. NO_USER_REGIONS)
    task_facts: dict = field(default_factory=dict)  # an ADL's "variant" / "caveat" (adl_catalog.task_facts), in summary()
    stop: StopEnvelope | None = None  # the path-keeping stop from the plan's fastest setpoint (planner/stopping.py)
    failure: Failure | None = None  # the typed error when not ok (``error`` is its wire form)

    @property
    def status(self) -> PlanStatus:
        """SUCCESS, or the stage that failed (beside the per-stage ``timing_ms``)."""
        if self.ok:
            return PlanStatus.SUCCESS
        return PlanStatus.of(self.failure) if self.failure is not None else PlanStatus.FAILED

    @property
    def reason(self) -> str:
        return "ok" if self.ok else self.error["code"]

    def __repr__(self) -> str:  # one line at the prompt, not the 4 ms stream
        if not self.ok:
            return f"<PlanResult {self.plan_id} failed: {self.error['code']}: {self.error['message'][:80]}>"
        s = self.summary()
        clear = "-" if s["min_clearance_m"] is None else f"{s['min_clearance_m'] * 1000:.0f} mm"
        return (f"<PlanResult {self.plan_id} ok: {s['duration_s']:.2f} s, {s['n_setpoints']} setpoints, "
                f"{len(self.segments)} segment{'' if len(self.segments) == 1 else 's'}, min clearance {clear}, scene {self.scene!r}>")

    def save(self, path) -> "Path":
        """Write the trajectory file (docs/PROTOCOL.md; what `plan --out` writes) to ``path``; returns the path."""
        from pathlib import Path

        out = Path(path)
        out.write_text(json.dumps(self.trajectory(), allow_nan=False))
        return out

    def summary(self) -> dict[str, Any]:
        reps = [s.report for s in self.segments]
        peak = np.max([r.peak_torque_nm for r in reps], axis=0) if reps else np.zeros(6)
        clear = [r.min_clearance_m for r in reps if r.min_clearance_m is not None]
        return {
            "duration_s": float(self.stream.duration) if self.stream is not None else 0.0,
            "dt": DT,
            "n_setpoints": len(self.stream) if self.stream is not None else 0,
            "timing_ms": {k: round(v, 3) for k, v in self.timing_ms.items()},
            "peak_torque_nm": [float(v) for v in peak],
            "energy_j": float(sum(r.energy_j for r in reps)),
            "min_clearance_m": float(min(clear)) if clear else None,
            "goal_error_m": self.goal_error_m,
            "goal_error_rad": self.goal_error_rad,
            "segments": [
                {"label": s.goal.label, "kind": s.path.kind, "planner": s.path.planner, "duration_s": float(s.stream.duration),
                 "n_waypoints": int(len(s.path.waypoints)), "payload_kg": s.goal.payload_kg, "attached": s.goal.attached.name if s.goal.attached else None,
                 "peak_torque_nm": [float(v) for v in s.report.peak_torque_nm],
                 "timing_ms": {k: round(v, 3) for k, v in s.timing_ms.items()},
                 "min_clearance_m": s.report.min_clearance_m, "max_tcp_speed_mps": s.report.max_tcp_speed_mps,
                 "repairs": list(s.repairs), **_segment_extras(s.goal),
                 **({} if s.goal_candidate is None else {"goal_candidate": s.goal_candidate, "n_goal_candidates": s.n_goal_candidates}),
                 **({"path_notes": list(s.path.notes)} if s.path.notes else {})}
                for s in self.segments
            ],
            "stop": None if self.stop is None else {
                "fastest_setpoint": self.stop.fastest_setpoint, "fastest_tcp_speed_mps": self.stop.fastest_tcp_speed_mps,
                "stop_duration_s": self.stop.stop_duration_s, "stop_tcp_distance_m": self.stop.stop_tcp_distance_m,
                "stop_joint_distance_rad": self.stop.stop_joint_distance_rad, "method": self.stop.method},
            **self.task_facts,
        }

    def to_dict(self) -> dict[str, Any]:
        if not self.ok:
            return {"ok": False, "plan_id": self.plan_id, "error": self.error, "timing_ms": self.timing_ms,
                    "warnings": list(self.warnings)}
        return {"ok": True, "plan_id": self.plan_id, "scene": self.scene, "warnings": list(self.warnings), **self.summary()}

    def trajectory(self) -> dict[str, Any]:
        if not self.ok or self.stream is None:
            raise Infeasible("this plan failed; it has no trajectory", code=self.reason)
        s = self.stream
        if s.payload_kg is not None:
            pl = s.payload_kg
        else:  # one segment: its payload on every setpoint
            pl = np.full(len(s), self.segments[0].goal.payload_kg if self.segments else 0.0)
        seg_bounds, t0 = [], 0.0
        for seg in self.segments:
            seg_bounds.append({"label": seg.goal.label, "t_start": t0, "t_end": t0 + float(seg.stream.duration),
                               "payload_kg": seg.goal.payload_kg, "attached": seg.goal.attached.name if seg.goal.attached else None,
                               **_segment_extras(seg.goal)})
            t0 += float(seg.stream.duration)
        return {
            "plan_id": self.plan_id,
            "joint_names": list(JOINT_NAMES),
            "dt": s.dt,
            "t": s.t.tolist(),
            "q": s.q.tolist(),
            "qd": s.qd.tolist(),
            "qdd": s.qdd.tolist(),
            "tau": self.tau.tolist() if self.tau is not None else [],
            "scene": self.scene,
            "payload_kg": float(np.max(pl)) if len(pl) else 0.0,
            "payload_kg_per_setpoint": pl.tolist(),
            "segments": seg_bounds,
            "goal": self.request,
            **self.task_facts,
            "summary": self.summary(),
        }


def _segment_extras(g: SegmentGoal) -> dict:
    """A segment's own cap, hold and margin exceptions, only where it has them."""
    out: dict = {}
    if g.max_speed_mps is not None:
        out["max_speed_mps"] = g.max_speed_mps
    if g.hold_s:
        out["hold_s"] = g.hold_s
    if g.margin_exceptions:
        out["margin_exceptions"] = [{"body": a, "scene_body": b, "margin_m": m} for a, b, m in g.margin_exceptions]
    if g.grasp_tolerance is not None:  # the hand may turn about the handle by this, either way (rad)
        out["grasp_freedom_rad"] = g.grasp_tolerance.turn_rad
    return out


def _stage(stage: Stage):
    """A stage method whose errors carry ``stage`` (``Failure.stage``, hence ``PlanResult.status``)."""
    def wrap(method):
        @functools.wraps(method)
        def run(*args, **kwargs):
            try:
                return method(*args, **kwargs)
            except AdlMotionError as e:
                raise type(e).of(e.failure.at(stage=stage)) from e
        return run
    return wrap


def plan_id_for(request: dict) -> str:
    """Content address of a request: the same request (with its seed) gives the same id."""
    blob = json.dumps(request, sort_keys=True, separators=(",", ":"), default=str)
    return hashlib.sha256(blob.encode()).hexdigest()[:16]


class PlanningPipeline:
    """Stages over one robot model and one scene, built once per worker."""

    def __init__(self, robot: RobotModel, checker: CollisionChecker,
                 speed_limits: RegionSpeedLimits | None = None, options: ParameterizationOptions | None = None):
        self.robot = robot
        self.checker = checker
        self.ik = InverseKinematics(robot)
        self.kin = Kinematics(robot)
        self.speed_limits = speed_limits or RegionSpeedLimits()
        self.options = options or ParameterizationOptions()
        self._variants: dict[tuple, CollisionChecker] = {((), ()): checker}
        self._dynamics: dict[float, Dynamics] = {}

    def dynamics_for(self, payload_kg: float) -> Dynamics:
        """This worker's dynamics with ``payload_kg`` (the model is cached by RobotModel; built once each)."""
        key = float(payload_kg)
        if key not in self._dynamics:
            self._dynamics[key] = Dynamics(self.robot, key)
        return self._dynamics[key]

    def checker_for(self, attached: AttachedObject | None, allow: tuple = (), also: tuple = (),
                    margins: tuple = ()) -> CollisionChecker:
        """The scene's checker carrying ``attached`` (and ``also``), allowing ``allow`` contacts, with
        the ``margins`` exceptions (built once each)."""
        key = (((attached,) if attached is not None else ()) + tuple(also), tuple(sorted(tuple(sorted(p)) for p in allow)),
               tuple(margins))
        if key not in self._variants:
            self._variants[key] = CollisionChecker(self.checker.scene, self.robot, attached=key[0], allow=key[1],
                                                   max_step_m=self.checker.max_step_m, pair_margins=key[2])
        return self._variants[key]

    def segment_checker(self, g: "SegmentGoal") -> CollisionChecker:
        """The checker of segment ``g``: its carried objects, allowed contacts and margin exceptions."""
        return self.checker_for(g.attached, g.allow, g.also_attached, g.margin_exceptions)

    def speed_limits_for(self, payload_kg: float, cap_mps: float | None = None) -> RegionSpeedLimits:
        """The configured limits for this robot, payload and segment cap (``RegionSpeedLimits.for_segment``)."""
        return self.speed_limits.for_segment(self.robot, payload_kg, cap_mps)

    def run(self, request: dict, start: np.ndarray, goals: list[SegmentGoal], settings: PlannerSettings,
            scene_name: str, plan_id: str | None = None) -> PlanResult:
        timing = {"ik": 0.0, "path": 0.0, "parameterize": 0.0, "setpoints": 0.0, "verify": 0.0}
        t_all = time.perf_counter()
        pid = plan_id or plan_id_for(request)
        results: list[SegmentResult] = []
        q = np.asarray(start, dtype=float)
        warnings = () if self.checker.scene.regions else (NO_USER_REGIONS,)
        try:
            for block in _blocks(goals):
                block_results = self._block(goals, block, q, settings, timing)
                results.extend(block_results)
                q = results[-1].stream.q[-1]
        except AdlMotionError as e:
            timing["total"] = (time.perf_counter() - t_all) * 1000
            failure = e.failure.at(segment=goals[min(len(results), len(goals) - 1)].label)
            return PlanResult(False, pid, request, scene_name, timing_ms=timing, error=failure.to_dict()["error"],
                              warnings=warnings, failure=failure)
        t0 = time.perf_counter()
        stream = chain([r.stream for r in results], [r.goal.payload_kg for r in results]) if len(results) > 1 else results[0].stream
        tau = np.concatenate([r.report.tau[(1 if k else 0):] for k, r in enumerate(results)]) if results else None
        last = goals[-1]
        gerr = self._goal_error(last, stream.q[-1])
        timing["verify"] += (time.perf_counter() - t0) * 1000
        # the stop from the fastest setpoint, as the executor would stream it (with the heaviest payload
        # of the plan: its torques are the hardest to keep while braking)
        t0 = time.perf_counter()
        heaviest = max(r.goal.payload_kg for r in results)
        stop = stop_envelope(stream, self.robot.limits, robot=self.robot, payload_kg=heaviest, stride=None,
                             kinematics=self.kin, dynamics=self.dynamics_for(heaviest))
        timing["stop"] = (time.perf_counter() - t0) * 1000
        timing["total"] = (time.perf_counter() - t_all) * 1000
        return PlanResult(True, pid, request, scene_name, stream, tuple(results), timing, None, tau, *gerr,
                          warnings=warnings, stop=stop)

    def _block(self, goals, block: range, q0: np.ndarray, settings: PlannerSettings, timing: dict) -> list[SegmentResult]:
        """A free move and the Cartesian moves that follow it (approach, lift, arc...).

        Which IK solution the free move ends in decides whether the Cartesian moves can be followed
        (an arc may run the wrist into the mount on one branch and not on another), so on a
        Cartesian failure the block is retried with each other goal candidate alone (the best
        by cost one included if OMPL reached another), best cost first, as task-level planners do.
        The first error is reported if every candidate fails.
        """
        first_err: AdlMotionError | None = None
        head = goals[block.start]
        n_try = MAX_BLOCK_RETRIES if head.kind == "free" and len(block) > 1 else 1
        head_candidates: dict = {}  # the free move's goal candidates, resolved once for every attempt
        order: list[int | None] = [None]  # every candidate (OMPL's goal region), then each other alone
        for attempt in range(n_try):
            out: list[SegmentResult] = []
            q = q0
            try:
                for i in block:
                    g = goals[i]
                    s = replace(settings, seed=settings.seed + i)
                    res = self._segment(g, q, s, timing, candidate=order[attempt] if i == block.start else None,
                                        cache=head_candidates if i == block.start else None)
                    out.append(res)
                    q = res.stream.q[-1]
                return out
            except AdlMotionError as e:
                if first_err is None:
                    first_err = type(e).of(e.failure.at(segment=goals[block.start + len(out)].label))
                if not out:
                    break  # the free move itself failed: other candidates were already its goal region
                if attempt == 0:
                    order += [k for k in range(out[0].n_goal_candidates) if k != out[0].goal_candidate]
                if attempt + 1 >= len(order):
                    break
        raise first_err

    # -- one segment -------------------------------------------------------------------------------
    def _segment(self, g: SegmentGoal, q0: np.ndarray, settings: PlannerSettings, timing: dict,
                 candidate: int | None = None, cache: dict | None = None) -> SegmentResult:
        own = {k: 0.0 for k in ("ik", "path", "parameterize", "setpoints", "verify")}
        try:
            res = self._segment_stages(g, q0, settings, own, candidate, cache)
        finally:
            for k, v in own.items():
                timing[k] += v
        return replace(res, timing_ms=own)

    def _segment_stages(self, g: SegmentGoal, q0: np.ndarray, settings: PlannerSettings, timing: dict,
                        candidate: int | None, cache: dict | None = None) -> SegmentResult:
        """Plan, time, follow and verify one segment, repairing a stream that fails verification.

        The path was validated as a polyline; what the arm gets is the blended, timed and smoothed
        stream, which can leave the polyline by the blend deviation and the follower's lag. When
        the stream fails verification (a repairable reason), the segment is redone, each step once,
        in this order, until a stream verifies or the repair budget (``settings.time_budget_s``
        from the first failure) is spent: (1) retime along a tighter path (blend deviation
        / 4, limits x 0.85: the follower lags less), (2) for a move OMPL planned, re-plan with
        the next seed, (3) both. What was redone is reported in ``SegmentResult.repairs``; the error of the
        first failure is raised if none verifies.
        """
        checker = self.segment_checker(g)
        cands, n_cand = self._goal_candidates(g, checker, q0, candidate, cache, timing)
        path = self._path(g, checker, q0, cands, settings, timing)
        repairs: list[str] = []
        first: VerificationReport | None = None
        for step in REPAIR_STEPS:
            if step.replan:
                if path.kind in ("cartesian", "direct"):
                    continue  # an IK chain of poses or the free straight move: another seed gives the same
                try:
                    path = self._path(g, checker, q0, cands, replace(settings, seed=settings.seed + step.seed_offset), timing)
                except Infeasible as e:  # the verification failure stays the segment's error
                    repairs.append(f"re-plan failed: {e.code}")
                    continue
            stream, report = self._time_follow_verify(g, checker, path, step.tight, timing)
            if report.ok:
                reached = None if cands is None else (candidate if candidate is not None else path.goal_index)
                return SegmentResult(g, path, stream, report, n_cand, repairs=tuple(repairs), goal_candidate=reached)
            if first is None:
                first, t_fail = report, time.perf_counter()
            if report.reason not in REPAIRABLE or time.perf_counter() - t_fail > settings.time_budget_s:
                break
            repairs.append(f"{report.reason}: {report.detail}")
        raise Infeasible.of(Failure(first.reason, f"{g.label}: verification failed: {first.detail}", Stage.VERIFY,
                                    facts=dict(first.facts)))

    @_stage(Stage.IK)
    def _goal_candidates(self, g: SegmentGoal, checker, q0, candidate: int | None, cache: dict | None,
                         timing: dict) -> tuple[GoalCandidates | None, int]:
        if g.kind != "free":
            return None, 0
        t0 = time.perf_counter()
        if cache is not None and "all" in cache:
            cands = cache["all"]
        else:
            if g.joints is not None:
                cands = rank_configurations(checker, [np.asarray(g.joints, float)], q0, g.label)
            else:
                cands = resolve_pose(self.ik, checker, g.tcp_pose, q0, g.label)
            if cache is not None:
                cache["all"] = cands
        n_cand = len(cands.configurations)
        if candidate is not None:  # that one alone (a block's retry)
            if candidate >= n_cand:
                raise Infeasible(f"{g.label}: no further goal candidate", code="no_path")
            cands = GoalCandidates(cands.configurations[candidate:candidate + 1], cands.costs[candidate:candidate + 1],
                                   cands.rejected, cands.n_ik_solutions)
        timing["ik"] += (time.perf_counter() - t0) * 1000
        return cands, n_cand

    @_stage(Stage.PATH)
    def _path(self, g: SegmentGoal, checker, q0, cands: GoalCandidates | None, settings: PlannerSettings,
              timing: dict) -> JointPath:
        lim = self.robot.limits
        t0 = time.perf_counter()
        if g.kind == "free":
            if g.level_tolerance_rad is not None:
                path = self._plan_level(checker, q0, cands, g, settings)
            else:
                path = plan_free(checker, q0, cands.configurations, np.asarray(lim.lower), np.asarray(lim.upper), settings)
        else:
            poses = g.poses if g.kind == "poses" else tuple(interpolate_poses(self.kin.tcp(q0), g.tcp_pose))
            path = plan_poses(checker, self.ik, q0, poses, g.grasp_tolerance, g.label)
        timing["path"] += (time.perf_counter() - t0) * 1000
        return path

    @_stage(Stage.TIMING)
    def _time_follow_verify(self, g: SegmentGoal, checker, path: JointPath, tight: bool,
                            timing: dict) -> tuple[SetpointStream, VerificationReport]:
        lim = self.robot.limits
        points = tuple(dict.fromkeys(p for a in (g.attached, *g.also_attached) for p in speed_points(a)))
        options = replace(self.options, speed_points_tcp=points)
        if tight:
            options = replace(options, safety_factor=REPAIR_LIMIT_FACTOR * options.safety_factor,
                              path=replace(options.path, max_deviation_rad=options.path.max_deviation_rad / REPAIR_DEVIATION_DIVISOR))
        t0 = time.perf_counter()
        speed_limits = self.speed_limits_for(g.payload_kg, g.max_speed_mps)
        # Without user regions there is no near-user limit (the plan's warnings say so).
        regions = checker.region_distances if checker.scene.regions else None
        traj = parameterize(path.waypoints, lim, robot=self.robot, payload_kg=g.payload_kg,
                            region_distances=regions, speed_limits=speed_limits, options=options,
                            kinematics=self.kin, dynamics=self.dynamics_for(g.payload_kg))
        timing["parameterize"] += (time.perf_counter() - t0) * 1000
        t0 = time.perf_counter()
        stream = follow(traj, lim, robot=self.robot, kinematics=self.kin)
        if g.hold_s > 0:
            stream = hold_at_end(stream, g.hold_s)
        timing["setpoints"] += (time.perf_counter() - t0) * 1000
        t0 = time.perf_counter()
        goal = g.tcp_pose if g.tcp_pose is not None else (g.joints if g.joints is not None else self.kin.tcp(path.waypoints[-1]))
        if g.kind == "poses":  # with a grasp freedom the turn it ends at is the path's (checked on every setpoint below)
            goal = g.poses[-1] if g.grasp_tolerance is None else self.kin.tcp(path.waypoints[-1])
        report = verify(stream, self.robot, lim, g.payload_kg, checker, goal, speed_limits, speed_points_tcp=points)
        if report.ok and g.level_tolerance_rad is not None:
            report = self._check_level(stream, g, report)
        if report.ok and g.grasp_tolerance is not None:
            report = check_on_handle(report, stream, self.kin, g.poses, g.grasp_tolerance)
        timing["verify"] += (time.perf_counter() - t0) * 1000
        return stream, report

    def _goal_error(self, g: SegmentGoal, q: np.ndarray) -> tuple[float, float]:
        if g.joints is not None and g.tcp_pose is None:
            return pose_error(self.kin.tcp(q), self.kin.tcp(g.joints))
        target = g.poses[-1] if g.kind == "poses" else g.tcp_pose
        return pose_error(self.kin.tcp(q), target)

    # -- orientation-constrained carry -----------------------------------------------------------
    def _plan_level(self, checker, q0, cands: GoalCandidates, g: SegmentGoal, settings: PlannerSettings) -> JointPath:
        """A carry that keeps the TCP z axis within the tolerance of its start direction.

        First the straight TCP line (orientation held exactly, yaw interpolated); if it is blocked,
        OMPL plans with a validity checker that also requires the tilt, on edges subdivided so the
        tilt is checked every 2 degrees of joint motion. The tolerance is then verified on every
        setpoint (``_check_level``).
        """
        try:
            return plan_cartesian(checker, self.ik, q0, interpolate_poses(self.kin.tcp(q0), g.tcp_pose), g.label)
        except Infeasible:
            pass
        z0 = self.kin.tcp(q0)[:3, 2]
        tol = 0.7 * g.level_tolerance_rad  # leave room for the smoothing between waypoints
        kin = self.kin

        class Level:
            def is_valid(self, q):
                return _tilt(kin, q, z0) <= tol and checker.is_valid(q)

            def motion_valid(self, a, b):
                a, b = np.asarray(a), np.asarray(b)
                n = max(2, int(np.ceil(np.max(np.abs(b - a)) / math.radians(2.0))) + 1)
                for s in np.linspace(0, 1, n):
                    if _tilt(kin, a + s * (b - a), z0) > tol:
                        return False
                return checker.motion_valid(a, b)

        lim = self.robot.limits
        goals = [c for c in cands.configurations if _tilt(kin, c, z0) <= tol]
        if not goals:
            raise Infeasible(f"{g.label}: no goal configuration keeps the carried object level", code="orientation_constraint")
        path = plan_free(Level(), q0, goals, np.asarray(lim.lower), np.asarray(lim.upper), settings)
        return JointPath(_densify(path.waypoints, math.radians(2.0)), "carry", path.planner, path.planning_time_s, path.goal_index)

    def _check_level(self, stream: SetpointStream, g: SegmentGoal, report: VerificationReport) -> VerificationReport:
        z0 = self.kin.tcp(stream.q[0])[:3, 2]
        tilts = np.array([_tilt(self.kin, q, z0) for q in stream.q])
        worst = float(tilts.max())
        if worst > g.level_tolerance_rad:
            k = int(tilts.argmax())
            return replace(report, ok=False, reason="orientation_constraint",
                           detail=f"the carried object tilts {math.degrees(worst):.1f} deg at t = {stream.t[k]:.3f} s "
                                  f"(tolerance {math.degrees(g.level_tolerance_rad):.1f} deg)",
                           failures=report.failures + ("orientation_constraint",))
        return report


MAX_BLOCK_RETRIES = 6

NO_USER_REGIONS = "no user regions: near-user speed limits off"


@dataclass(frozen=True)
class RepairStep:
    tight: bool  # retime along a tighter path, slower
    replan: bool  # plan the free move again with another seed
    seed_offset: int = 0


# The first entry is the plan itself; the rest are the repairs, in order (_segment_stages).
REPAIR_STEPS = (RepairStep(False, False), RepairStep(True, False), RepairStep(False, True, 1000), RepairStep(True, True, 2000))
REPAIR_DEVIATION_DIVISOR = 4.0
REPAIR_LIMIT_FACTOR = 0.85
# A stream that breaks these can come from the blend, the time law or the follower; the others
# (an inconsistent stream, a goal not reached) are not the smoothing's doing.
REPAIRABLE = frozenset({"collision", "speed_limit", "torque_limit", "velocity_limit", "acceleration_limit", "jerk_limit",
                        "joint_limits", "orientation_constraint", "grasp_constraint"})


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


def hold_at_end(stream: SetpointStream, seconds: float) -> SetpointStream:
    """``stream`` followed by its last state at rest for ``seconds`` (whole 4 ms steps, rounded up)."""
    n = int(math.ceil(seconds / stream.dt - 1e-9))
    q = np.repeat(stream.q[-1:], n + 1, axis=0)
    z = np.zeros_like(q)
    rest = SetpointStream(stream.dt, np.arange(n + 1) * stream.dt, q, z, z, z.copy(), "hold")
    return replace(chain([stream, rest]), kind=stream.kind)


def _blocks(goals: list[SegmentGoal]) -> list[range]:
    """Indices grouped as [free, cartesian, cartesian, ...] blocks."""
    out, start = [], 0
    for i in range(1, len(goals) + 1):
        if i == len(goals) or goals[i].kind == "free":
            out.append(range(start, i))
            start = i
    return out


def _tilt(kin: Kinematics, q, z0) -> float:
    z = kin.tcp(q)[:3, 2]
    return float(math.acos(max(-1.0, min(1.0, float(z @ z0)))))


def _densify(W: np.ndarray, step: float) -> np.ndarray:
    out = [W[0]]
    for a, b in zip(W[:-1], W[1:]):
        n = max(1, int(np.ceil(np.max(np.abs(b - a)) / step)))
        out.extend(a + (b - a) * s for s in np.linspace(0, 1, n + 1)[1:])
    return np.array(out)


def pose_goal_base(scene, pose: Pose, frame: str) -> np.ndarray:
    T = pose.matrix()
    return scene.to_base(T) if frame == "wheelchair" else T
