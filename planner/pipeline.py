"""The planning pipeline: the stages of planner/stages.py composed as lists, and the plan's result.

A task is a sequence of ``SegmentGoal``s (one for a pose or joint goal; several for an ADL). Each
segment starts at rest where the previous one ended and runs the segment stages (goal candidates,
path, parameterization, setpoints, verification) with its own payload and carried object, verified
on every setpoint with the checker that carries that object; a stream that fails verification is
repaired (``REPAIR_STEPS``) and a block of moves is retried over the free move's goal candidates.
The plan stages then chain the segments and compute the stop envelope. The chained stream is what
the result returns and what the service streams: nothing else reaches the arm.
"""

from __future__ import annotations

import hashlib
import json
import time
from dataclasses import dataclass, field, replace
from functools import lru_cache
from pathlib import Path
from typing import Any

import numpy as np

from core.arm import DT
from core.arrays import freeze_arrays
from core.errors import AdlMotionError, Failure, Infeasible, PlanStatus, Stage
from core.poses import Pose

from .collision import AttachedObject, CollisionChecker
from .dynamics import Dynamics
from .goals import GoalCandidates
from .ik import InverseKinematics
from .kinematics import Kinematics
from .parameterization import ParameterizationOptions
from .path_planning import PlannerSettings
from .robot_model import MAX_PAYLOAD_MODELS, RobotModel
from .setpoints import SetpointStream
from .speed_limits import RegionSpeedLimits
from .stages import (ChainStage, ConnectionStage, GoalStage, ParameterizeStage, PathStage, PlanWork, SegmentGoal,
                     SegmentResult, SegmentWork, SetpointStage, StopStage, VerifyStage, run_stages)
from .stopping import StopEnvelope
from .verification import VerificationReport

__all__ = ["PlanningPipeline", "PlanResult", "SegmentGoal", "SegmentResult", "plan_id_for"]  # the segment types: stages.py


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

    def __post_init__(self):
        freeze_arrays(self)  # read-only: a frozen result is not changed through its arrays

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
            return {"ok": False, "plan_id": self.plan_id, "status": str(self.status), "error": self.error,
                    "timing_ms": self.timing_ms, "warnings": list(self.warnings)}
        return {"ok": True, "plan_id": self.plan_id, "status": str(self.status), "scene": self.scene,
                "warnings": list(self.warnings), **self.summary()}

    def trajectory(self) -> dict[str, Any]:
        if not self.ok or self.stream is None:
            raise Infeasible("this plan failed; it has no trajectory", code=self.reason)
        # one segment: its payload on every setpoint; a chained stream carries its own per setpoint
        one = self.segments[0].goal.payload_kg if self.stream.payload_kg is None and self.segments else None
        seg_bounds, t0 = [], 0.0
        for seg in self.segments:
            seg_bounds.append({"label": seg.goal.label, "t_start": t0, "t_end": t0 + float(seg.stream.duration),
                               "payload_kg": seg.goal.payload_kg, "attached": seg.goal.attached.name if seg.goal.attached else None,
                               **_segment_extras(seg.goal)})
            t0 += float(seg.stream.duration)
        return self.stream.to_trajectory_doc(payload_kg=one, tau=self.tau if self.tau is not None else (), scene=self.scene,
                                             goal=self.request, plan_id=self.plan_id, segments=seg_bounds,
                                             **self.task_facts, summary=self.summary())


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


def plan_id_for(request: dict) -> str:
    """Content address of a request: the same request (with its seed) gives the same id."""
    blob = json.dumps(request, sort_keys=True, separators=(",", ":"), default=str)
    return hashlib.sha256(blob.encode()).hexdigest()[:16]


SEGMENT_TIMING = ("ik", "path", "parameterize", "setpoints", "verify")


class PlanningPipeline:
    """The stages over one robot model and one scene, built once per worker.

    ``segment_stages`` run per segment (goal candidates, path, parameterization, setpoints,
    verification), ``plan_stages`` once over the verified segments (chain, stop envelope);
    ``connection`` joins an arm's state to a plan's start before it is streamed.
    """

    def __init__(self, robot: RobotModel, checker: CollisionChecker,
                 speed_limits: RegionSpeedLimits | None = None, options: ParameterizationOptions | None = None):
        self.robot = robot
        self.checker = checker
        self.ik = InverseKinematics(robot)
        self.kin = Kinematics(robot)
        self.speed_limits = speed_limits or RegionSpeedLimits()
        self.options = options or ParameterizationOptions()
        self._variants: dict[tuple, CollisionChecker] = {((), ()): checker}
        self._dynamics = lru_cache(maxsize=MAX_PAYLOAD_MODELS)(lambda payload_kg: Dynamics(robot, payload_kg))
        self.segment_stages = (GoalStage(self), PathStage(self), ParameterizeStage(self), SetpointStage(self), VerifyStage(self))
        self.plan_stages = (ChainStage(self), StopStage(self))
        self.connection = ConnectionStage(self)

    @property
    def stages(self) -> tuple:
        """Every planning stage, in the order a plan runs them."""
        return self.segment_stages + self.plan_stages

    def dynamics_for(self, payload_kg: float) -> Dynamics:
        """This worker's dynamics with ``payload_kg``: one per payload, the ``MAX_PAYLOAD_MODELS`` most
        recently used kept (as RobotModel's pinocchio models)."""
        return self._dynamics(float(payload_kg))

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

    def run(self, request: dict, start: np.ndarray, goals: list[SegmentGoal], settings: PlannerSettings,
            scene_name: str, plan_id: str | None = None) -> PlanResult:
        timing = dict.fromkeys(SEGMENT_TIMING, 0.0)
        t_all = time.perf_counter()
        pid = plan_id or plan_id_for(request)
        results: list[SegmentResult] = []
        q = np.asarray(start, dtype=float)
        warnings = () if self.checker.scene.regions else (NO_USER_REGIONS,)
        try:
            for block in _blocks(goals):
                results.extend(self._block(goals, block, q, settings, timing))
                q = results[-1].stream.q[-1]
            plan = run_stages(self.plan_stages, PlanWork(tuple(goals), tuple(results)), timing)
        except AdlMotionError as e:
            timing["total"] = (time.perf_counter() - t_all) * 1000
            failure = e.failure.at(segment=goals[min(len(results), len(goals) - 1)].label)
            return PlanResult(False, pid, request, scene_name, timing_ms=timing, error=failure.to_dict()["error"],
                              warnings=warnings, failure=failure)
        timing["total"] = (time.perf_counter() - t_all) * 1000
        return PlanResult(True, pid, request, scene_name, plan.stream, plan.segments, timing, None, plan.tau, *plan.goal_error,
                          warnings=warnings, stop=plan.stop)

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
        resolved: GoalCandidates | None = None  # the free move's goal candidates, resolved once for every attempt
        order: list[int | None] = [None]  # every candidate (OMPL's goal region), then each other alone
        for attempt in range(n_try):
            out: list[SegmentResult] = []
            q = q0
            try:
                for i in block:
                    g = goals[i]
                    s = replace(settings, seed=settings.seed + i)
                    res = self._segment(g, q, s, timing, candidate=order[attempt] if i == block.start else None,
                                        resolved=resolved if i == block.start else None)
                    out.append(res)
                    q = res.stream.q[-1]
                return out
            except AdlMotionError as e:
                if first_err is None:
                    first_err = type(e).of(e.failure.at(segment=goals[block.start + len(out)].label))
                if not out:
                    break  # the free move itself failed: other candidates were already its goal region
                resolved = out[0].goal_candidates
                if attempt == 0:
                    order += [k for k in range(out[0].n_goal_candidates) if k != out[0].goal_candidate]
                if attempt + 1 >= len(order):
                    break
        raise first_err

    # -- one segment -------------------------------------------------------------------------------
    def _segment(self, g: SegmentGoal, q0: np.ndarray, settings: PlannerSettings, timing: dict,
                 candidate: int | None = None, resolved: GoalCandidates | None = None) -> SegmentResult:
        own = dict.fromkeys(SEGMENT_TIMING, 0.0)
        try:
            res = self._segment_stages(SegmentWork(g, self.segment_checker(g), q0, settings, candidate, resolved), own)
        finally:
            for k, v in own.items():
                timing[k] += v
        return replace(res, timing_ms=own)

    def _segment_stages(self, work: SegmentWork, timing: dict) -> SegmentResult:
        """The segment stages, repairing a stream that fails verification.

        The path was validated as a polyline; what the arm gets is the blended, timed and smoothed
        stream, which can leave the polyline by the blend deviation and the follower's lag. When
        the stream fails verification (a repairable reason), the segment is redone, each step once,
        in this order, until a stream verifies or the repair budget (``settings.time_budget_s``
        from the first failure) is spent: (1) retime along a tighter path (blend deviation
        / 4, limits x 0.85: the follower lags less), (2) for a move OMPL planned, re-plan with
        the next seed, (3) both. What was redone is reported in ``SegmentResult.repairs``; the error of the
        first failure is raised if none verifies.
        """
        goal_stage, path_stage, *timed = self.segment_stages
        g, settings = work.goal, work.settings
        work = run_stages((goal_stage, path_stage), work, timing)
        repairs: list[str] = []
        first: VerificationReport | None = None
        for step in REPAIR_STEPS:
            if step.replan:
                if work.path.kind in ("cartesian", "direct"):
                    continue  # an IK chain of poses or the free straight move: another seed gives the same
                try:
                    work = run_stages((path_stage,), replace(work, settings=replace(settings, seed=settings.seed + step.seed_offset)),
                                      timing)
                except Infeasible as e:  # the verification failure stays the segment's error
                    repairs.append(f"re-plan failed: {e.code}")
                    continue
            done = run_stages(timed, replace(work, tight=step.tight), timing)
            report = done.report
            if report.ok:
                reached = None if done.candidates is None else (work.candidate if work.candidate is not None
                                                                else done.path.goal_index)
                return SegmentResult(g, done.path, done.stream, report, done.n_candidates, repairs=tuple(repairs),
                                     goal_candidates=done.resolved, goal_candidate=reached)
            if first is None:
                first, t_fail = report, time.perf_counter()
            if report.reason not in REPAIRABLE or time.perf_counter() - t_fail > settings.time_budget_s:
                break
            repairs.append(f"{report.reason}: {report.detail}")
        raise Infeasible.of(Failure(first.reason, f"{g.label}: verification failed: {first.detail}", Stage.VERIFY,
                                    facts=dict(first.facts)))



MAX_BLOCK_RETRIES = 6

NO_USER_REGIONS = "no user regions: near-user speed limits off"


@dataclass(frozen=True)
class RepairStep:
    tight: bool  # retime along a tighter path, slower
    replan: bool  # plan the free move again with another seed
    seed_offset: int = 0


# The first entry is the plan itself; the rest are the repairs, in order (_segment_stages).
REPAIR_STEPS = (RepairStep(False, False), RepairStep(True, False), RepairStep(False, True, 1000), RepairStep(True, True, 2000))
# A stream that breaks these can come from the blend, the time law or the follower; the others
# (an inconsistent stream, a goal not reached) are not the smoothing's doing.
REPAIRABLE = frozenset({"collision", "speed_limit", "torque_limit", "velocity_limit", "acceleration_limit", "jerk_limit",
                        "joint_limits", "orientation_constraint", "grasp_constraint"})


def _blocks(goals: list[SegmentGoal]) -> list[range]:
    """Indices grouped as [free, cartesian, cartesian, ...] blocks."""
    out, start = [], 0
    for i in range(1, len(goals) + 1):
        if i == len(goals) or goals[i].kind == "free":
            out.append(range(start, i))
            start = i
    return out


def pose_goal_base(scene, pose: Pose, frame: str) -> np.ndarray:
    T = pose.matrix()
    return scene.to_base(T) if frame == "wheelchair" else T

