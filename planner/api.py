"""``Planner``: the Python API. The same documents as the CLI's JSON and the zenoh service.

The robot model is built once per process and shared; the scene and checker are built once per
Planner on first use (a worker keeps one Planner).
"""

from __future__ import annotations

import hashlib
import json
import math
from collections import OrderedDict
from dataclasses import dataclass, replace
from typing import Any

import numpy as np

from core.arm import HOME
from core.errors import ErrorCode, Failure, InvalidInput
from core.poses import Pose, parse_joints
from core.requests import PlanRequest, planner_document, validate

from .ik import InverseKinematics
from .kinematics import Kinematics
from .payload import payload_excess
from .robot_model import JOINT_NAMES, RobotModel

# Inline scene documents whose pipelines a Planner keeps (a service worker sees any number of them).
MAX_DOCUMENT_PIPELINES = 4
# Compiled ADL tasks a Planner keeps (task, scene, start, payload, presentation): a worker plans the
# eleven ADLs from a handful of starts; a client that sends many starts only evicts the oldest.
MAX_COMPILED_TASKS = 64


def scene_label(scene: "str | dict") -> str:
    """How a plan names its scene: the name or path given, or ``document:<name>@<digest>`` for an
    inline scene document (docs/API.md)."""
    if isinstance(scene, str):
        return scene
    digest = hashlib.sha256(json.dumps(scene, sort_keys=True, separators=(",", ":")).encode()).hexdigest()[:12]
    return f"document:{scene.get('name') or 'unnamed'}@{digest}"


@dataclass(frozen=True)
class RequestGoals:
    """What a plan request asks for (``Planner.request_goals``): the validated ``request`` and its
    ``document``, the ``scene`` it runs in (as given: a name, a path or a scene document) and that
    scene's ``pipeline``, the ``start`` joints (rad), the ``segments`` (base frame) and, for an ADL,
    its ``task_facts``."""

    request: PlanRequest
    document: dict
    scene: "str | dict"
    pipeline: Any
    start: np.ndarray
    segments: tuple
    task_facts: dict


@dataclass(frozen=True)
class _CompiledTask:
    """An ADL compiled in one scene's ``world``: its segment ``goals`` (read-only arrays) and ``facts``."""

    world: Any
    goals: tuple
    facts: dict


def _read_only(goal):
    """The segment goal with its arrays made read-only: a cached goal is shared by every plan."""
    for a in (goal.tcp_pose, goal.joints, *goal.poses):
        if isinstance(a, np.ndarray):
            a.flags.writeable = False
    return goal


class Planner:
    """Plans for one robot; ``scene`` (the default of every request): a shipped scene's name, a scene
    file's path or a scene document (docs/API.md)."""

    def __init__(self, scene: "str | dict" = "default", robot: RobotModel | None = None):
        self.robot = robot or RobotModel.default()
        self.scene_name = scene
        self.kin = Kinematics(self.robot)
        self.iksolver = InverseKinematics(self.robot)
        self._pipelines: dict[str, object] = {}
        self._document_pipelines: OrderedDict[str, object] = OrderedDict()  # the most recent inline scenes
        self._tasks: OrderedDict[tuple, _CompiledTask] = OrderedDict()  # compile_task's results, most recent last

    # -- scene and checking ------------------------------------------------------------------------
    def pipeline(self, scene: "str | dict | None" = None):
        """The PlanningPipeline of a scene (built once per scene name, file or document)."""
        # imported on first use, not to dodge a cycle: `fk`, `ik` and `model` load no FCL, OMPL or TOPP-RA
        from .collision import CollisionChecker
        from .pipeline import PlanningPipeline
        from .scene import Scene

        ref = scene or self.scene_name
        if hasattr(ref, "model_dump"):  # a validated request's scene document
            ref = ref.model_dump(exclude_none=True)
        if isinstance(ref, dict):
            key = scene_label(ref)
            if key not in self._document_pipelines:
                self._document_pipelines[key] = PlanningPipeline(self.robot, CollisionChecker(ref, self.robot))
                while len(self._document_pipelines) > MAX_DOCUMENT_PIPELINES:
                    self._document_pipelines.popitem(last=False)
            self._document_pipelines.move_to_end(key)
            return self._document_pipelines[key]
        world = Scene.load(ref)  # cached per file version: an edited scene file is a new world
        pipe = self._pipelines.get(ref)
        if pipe is None or pipe.checker.scene is not world:
            pipe = self._pipelines[ref] = PlanningPipeline(self.robot, CollisionChecker(world, self.robot))
        return pipe

    def check(self, joints, scene: "str | dict | None" = None) -> dict[str, Any]:
        q = self.joints_within_limits(joints)
        return self.pipeline(scene).checker.check(q).to_dict()

    # -- planning ------------------------------------------------------------------------------------
    def plan(self, request: dict | None = None, **flags):
        """A plan request (docs/API.md, "Plan request") -> PlanResult. Raises InvalidInput for a
        malformed request; an infeasible one returns a PlanResult with ok False and a reason. Instead
        of the document, keyword arguments named as the CLI's flags: ``plan(adl="table_pick")``,
        ``plan(goal_joints=[...], start_joints=[...])``,
        ``plan(goal_position=[x, y, z], goal_rpy=[r, p, y], frame="wheelchair")`` (SI units), plus
        ``payload_kg``, ``scene``, ``seed``, ``planner``, ``time_budget_s``."""
        from .path_planning import PlannerSettings

        if flags:
            if request is not None:
                raise InvalidInput("give either a request document or keyword arguments, not both")
            request = request_from_flags(**flags)
        if not isinstance(request, dict):
            raise InvalidInput("a plan request must be a JSON object (a goal document plus options)")
        goals = self.request_goals(request)
        req, doc, scene = goals.request, goals.document, goals.scene
        settings = PlannerSettings(planner=req.planner or "RRTConnect", time_budget_s=req.time_budget_s or 2.0,
                                   seed=int(req.seed if req.seed is not None else 1))
        refusal = self._payload_refusal(goals.segments)
        if refusal is not None:
            from .pipeline import PlanResult, plan_id_for

            return PlanResult(False, plan_id_for(doc), doc, scene_label(scene), error=refusal.to_dict()["error"], failure=refusal)
        res = goals.pipeline.run(doc, goals.start, list(goals.segments), settings, scene_label(scene))
        return replace(res, task_facts=goals.task_facts) if goals.task_facts else res

    def request_goals(self, request: dict) -> "RequestGoals":
        """A plan request document (validated here, ``InvalidInput`` if malformed) as the segments
        to plan, in the arm's base frame, from its start in its scene (the ADL's own scene unless the
        request names one). The one reading of a request's goal, for planning and for feasibility."""
        from .pipeline import SegmentGoal, pose_goal_base

        req = validate(PlanRequest, request)
        doc = planner_document(req)
        task = None
        if req.adl is not None:
            from .adl_catalog import get_task

            task = get_task(req.adl)
        # the validated document's scene, else the ADL's own, else the Planner's (built only if used)
        scene = doc.get("scene") or (task.scene if task is not None else self.scene_name)
        pipe = self.pipeline(scene)
        start = self.joints_within_limits(req.start, "start") if req.start is not None else np.array(HOME)
        payload = float(req.payload_kg or 0.0)
        facts: dict = {}
        if task is not None:
            compiled = self._compiled_task(task, scene, pipe, start, req)
            goals, facts = compiled.goals, dict(compiled.facts)
        elif req.joints is not None:
            q = self.joints_within_limits(req.joints, "joints")
            goals = [SegmentGoal("free", "joint goal", joints=q, payload_kg=payload)]
        else:
            pose = Pose.from_dict(req.pose.model_dump(exclude_none=True), "pose")
            T = pose_goal_base(pipe.checker.scene, pose, req.frame or "base")
            goals = [SegmentGoal("free", "pose goal", tcp_pose=T, payload_kg=payload)]
        return RequestGoals(req, doc, scene, pipe, start, tuple(goals), facts)

    def _compiled_task(self, task, scene, pipe, start: np.ndarray, req: PlanRequest) -> "_CompiledTask":
        """``compile_task`` and ``task_facts`` of an ADL, computed once per (task, scene, start, payload,
        presentation) and kept (the door's grasp search alone costs over 100 ms). Valid while the
        scene's world is the one they were compiled in (an edited scene file is a new world)."""
        from .task_compiler import compile_task, task_facts

        world = pipe.checker.scene
        pres = req.presentation.model_dump_json() if req.presentation is not None else None
        key = (task.id, scene_label(scene), start.tobytes(), req.payload_kg, pres)
        hit = self._tasks.get(key)
        if hit is not None and hit.world is world:
            self._tasks.move_to_end(key)
            return hit
        tcp = self.kin.tcp(start)
        goals = compile_task(task, world, tcp, payload_override=req.payload_kg, robot=self.robot, presentation=req.presentation)
        hit = self._tasks[key] = _CompiledTask(world, tuple(_read_only(g) for g in goals),
                                               task_facts(task, world, tcp, self.robot))
        while len(self._tasks) > MAX_COMPILED_TASKS:
            self._tasks.popitem(last=False)
        return hit

    def prepare(self, adls=None) -> "Planner":
        """Build, before the first request, what planning each ADL from HOME needs once per Planner:
        its scene's pipeline, its compiled task and its segments' collision checkers (``adls``: ids,
        default all of Table 1). A worker that calls it plans the first request of each ADL as fast as
        the next ones. An ADL that cannot be prepared is left to its first request, which says why."""
        from .adl_catalog import ADL_TASKS

        for adl in adls if adls is not None else [t.id for t in ADL_TASKS]:
            try:
                goals = self.request_goals({"adl": adl})
                for g in goals.segments:
                    goals.pipeline.segment_checker(g)
            except Exception:  # noqa: BLE001 - a worker must start whatever one ADL does; its request reports it
                continue
        return self

    def _payload_refusal(self, goals) -> Failure | None:
        """The heaviest segment's object over the rating with the tool (planner/payload.py)."""
        seg = max(goals, key=lambda g: g.payload_kg)
        over = payload_excess(self.robot, seg.payload_kg)
        if over is None:
            return None
        return Failure(ErrorCode.PAYLOAD_LIMIT,
                       f"{seg.label}: the object's {over.payload_kg:g} kg plus the {self.robot.tool.name}'s "
                       f"{over.tool_kg:g} kg is {over.total_kg:g} kg at the flange, over the xArm6's rated {over.rated_kg:g} kg; "
                       "lighten the object, use a lighter tool or a stronger arm",
                       facts={"payload_kg": over.payload_kg, "tool_kg": over.tool_kg, "rated_kg": over.rated_kg,
                              "excess_kg": round(over.excess_kg, 3), "segment": seg.label})

    # -- kinematics ---------------------------------------------------------------------------
    def fk(self, joints, link: str = "flange") -> dict[str, Any]:
        q = self.joints_within_limits(joints)
        T = self.kin.tcp(q) if link == "tcp" else self.kin.flange(q)
        return {"ok": True, "pose": Pose.from_matrix(T).to_dict(), "frame": "base", "link": link}

    def ik(self, request: dict) -> dict[str, Any]:
        """``{"position", "quaternion_wxyz"|"rpy", "all": bool, "seed": [6], "link": "flange"|"tcp"}``."""
        if not isinstance(request, dict):
            raise InvalidInput("an IK request must be an object with 'position' and 'quaternion_wxyz' or 'rpy'")
        req = dict(request)
        want_all = bool(req.pop("all", False))
        link = req.pop("link", "flange")
        if link not in ("flange", "tcp"):
            raise InvalidInput(f"'link' must be 'flange' or 'tcp', got {link!r}", field="link")
        seed = req.pop("seed", None)
        seed = np.zeros(6) if seed is None else parse_joints(seed, "seed")
        pose = Pose.from_dict(req, "pose")
        T = pose.matrix()
        if link == "tcp":
            T = self.iksolver.tcp_to_flange(T)
        res = self.iksolver.solve_all(T)
        if not res.ok:
            return {"ok": False, "error": {"code": res.reason, "message": res.detail + _IK_FIX[res.reason]}}
        if want_all:
            sols = [s.to_list() for s in res.solutions]
            turns = [[[float(v) for v in e] for e in s.equivalents[1:]] for s in res.solutions]
            return {"ok": True, "solutions": sols, "equivalent_turns": turns, "link": link}
        q = self.iksolver.nearest_of(res.solutions, seed)  # = solve_nearest(T, seed), without re-solving
        return {"ok": True, "solutions": [[float(v) for v in q]], "link": link}

    def joints_within_limits(self, joints, field: str = "joints") -> np.ndarray:
        q = parse_joints(joints, field)
        bad = self.robot.limits.position_violations(q)
        if bad:
            i, v, lo, hi = bad[0]
            raise InvalidInput(
                f"'{field}': {JOINT_NAMES[i]} = {v:.4f} rad ({math.degrees(v):.1f} deg) is outside its limits "
                f"[{math.degrees(lo):.0f}, {math.degrees(hi):.0f}] deg; give a value inside them",
                code="joint_limits", field=field, joint=JOINT_NAMES[i],
            )
        return q


_FLAG_KEYS = {"adl": "adl", "goal_joints": "joints", "start_joints": "start", "payload_kg": "payload_kg", "scene": "scene",
              "seed": "seed", "planner": "planner", "time_budget_s": "time_budget_s", "frame": "frame"}
_POSE_FLAGS = {"goal_position": "position", "goal_rpy": "rpy", "goal_quaternion": "quaternion_wxyz"}


def request_from_flags(**flags) -> dict:
    """The plan request document that the CLI's flag names describe (SI units; the tool pointing
    down when a position has no orientation, as `adl-motion plan`)."""
    unknown = sorted(set(flags) - set(_FLAG_KEYS) - set(_POSE_FLAGS))
    if unknown:
        raise InvalidInput(f"unknown plan arguments {unknown}; use {sorted([*_FLAG_KEYS, *_POSE_FLAGS])}",
                           code="invalid_arguments")
    req = {_FLAG_KEYS[k]: v for k, v in flags.items() if k in _FLAG_KEYS and v is not None}
    pose = {_POSE_FLAGS[k]: v for k, v in flags.items() if k in _POSE_FLAGS and v is not None}
    if pose:
        if "quaternion_wxyz" not in pose and "rpy" not in pose:
            pose["rpy"] = [math.pi, 0.0, 0.0]
        req["pose"] = pose
    return req


_IK_FIX = {
    "unreachable": "",
    "orientation_unreachable": "",
    "joint_limits": "; choose another orientation or position",
}
