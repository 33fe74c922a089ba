"""The ADL tasks of ``planner.adl_catalog`` compiled to ``SegmentGoal``s in the arm's base frame.

A task's steps name scene targets (TCP poses in the wheelchair frame); compiling places them in a
scene (its targets, hinges and supports), adds the approach and retreat offsets, the carried object
and its mass, and chooses among the task's variants where the scene decides (the door's grasp turn,
searched by IK and collision: ``grasp_turns``; the bite presentation's poses: ``bite_poses``).
``task_facts`` reports the variant and caveat a plan's summary carries.
"""

from __future__ import annotations

import math
from functools import lru_cache

import numpy as np

from core.errors import ErrorCode, Infeasible, InvalidInput
from core.poses import Pose

from .adl_catalog import (
    GRASP_TURN_STEP_DEG,
    HANDOVER,
    MOVED_BODY_SPEED_MPS,
    PRESENTATION_APPROACH_M,
    PRESENTATION_SLACK_M,
    PRESENTATION_SPEED_MPS,
    SPOON_BOWL,
    AdlTask,
    Presentation,
    Step,
    Variant,
)
from .collision import AttachedObject, CollisionChecker
from .constrained_path import GraspTolerance, plan_poses
from .goals import resolve_pose
from .ik import InverseKinematics
from .path_planning import interpolate_poses
from .stages import SegmentGoal
from .robot_model import RobotModel


def _pose_w(position, rpy) -> np.ndarray:
    return Pose.from_dict({"position": list(position), "rpy": list(rpy)}).matrix()


def _rot_about(axis, angle) -> np.ndarray:
    import pinocchio as pin

    return pin.exp3(np.asarray(axis, float) / np.linalg.norm(axis) * angle)


def _supports(scene, body: str, tol_m: float = 0.02) -> tuple[str, ...]:
    """Scene bodies within ``tol_m`` of ``body`` (what it stands on or hangs from)."""
    import fcl

    i = scene.index[body]
    out = []
    for j, other in enumerate(scene.fcl_objects):
        if j == i:
            continue
        res = fcl.DistanceResult()
        d = fcl.distance(scene.fcl_objects[i], other, fcl.DistanceRequest(), res)
        if d < tol_m:
            out.append(scene.bodies[j].name)
    return tuple(out)


def spoon_tip_tcp() -> tuple[np.ndarray, np.ndarray]:
    """(tip, end-cap centre) of the spoon's bowl in the TCP frame (objects.yaml): the tip is the
    point of the bowl's capsule farthest out along its axis, away from the TCP."""
    bowl = AttachedObject.named(SPOON_BOWL)
    T = bowl.pose.matrix()
    out = T[:3, 2] * (1.0 if float(T[:3, 2] @ T[:3, 3]) >= 0 else -1.0)  # the axis, pointing away from the TCP
    cap = T[:3, 3] + out * bowl.size[1] / 2
    return cap + out * bowl.size[0], cap


def bite_poses(scene, standoff_m: float) -> tuple[np.ndarray, np.ndarray]:
    """(start, presentation) TCP poses of the bite (wheelchair frame).

    The mouth's outward normal is the face's forward direction (the chair's +x: the seated user
    faces ahead, head upright); the spoon points back along it at the mouth's height, the TCP x
    axis up. At the presentation the bowl (a capsule, objects.yaml) is
    ``standoff_m`` from the face sphere's surface; at the start it is PRESENTATION_APPROACH_M
    farther, and never inside the bowl's full face and head margins (the free carry ends there)."""
    face = scene.spec.body("face")
    if face.shape != "sphere":
        raise InvalidInput(f"scene {scene.name!r}: the face must be a sphere for a bite presentation", code="invalid_task")
    c, r = np.asarray(face.pose.position, float), float(face.size[0])
    mouth = next((t.pose.position for t in scene.spec.targets if t.name == "mouth"), None)  # kept by scene export
    if mouth is None:
        raise InvalidInput(f"scene {scene.name!r} has no target 'mouth' (the lips) for a bite presentation", code="invalid_task")
    bowl = AttachedObject.named(SPOON_BOWL)
    rho = float(bowl.size[0])
    _, cap_tcp = spoon_tip_tcp()
    R = np.column_stack([(0.0, 0.0, 1.0), (0.0, 1.0, 0.0), (-1.0, 0.0, 0.0)])  # the spoon (TCP z) back along the normal, x up
    dz = float(mouth[2] - c[2])
    head_m = max(b.margin_m for b in scene.spec.bodies if b.region in ("face", "head"))

    def pose(d: float) -> np.ndarray:
        # the cap centre r + d + rho from the sphere's centre, at the mouth's height: the bowl's surface is d from the face
        x = c[0] + math.sqrt((r + d + rho) ** 2 - dz ** 2)
        T = np.eye(4)
        T[:3, :3] = R
        T[:3, 3] = np.array([x, c[1], mouth[2]]) - R @ cap_tcp
        return T

    return pose(max(standoff_m + PRESENTATION_APPROACH_M, head_m + 0.005)), pose(standoff_m)


def _carried_copy(scene, body: str, T_tcp_base: np.ndarray, margin_m: float | None = None) -> AttachedObject:
    """Scene body ``body`` as an object carried by the TCP at ``T_tcp_base`` (named ``carried_<body>``,
    distinct from the scene body it was); its margin the body's own unless given."""
    b = scene.body(body)
    T = np.linalg.inv(T_tcp_base) @ b.T  # the body in the TCP frame at the grasp
    m = scene.spec.body(body).margin_m if margin_m is None else margin_m
    return AttachedObject(f"carried_{body}", b.shape, tuple(b.size), Pose.from_matrix(T), float(m))


def _hinge(scene, st: Step) -> tuple:
    """The arc's axis point and direction (wheelchair frame): the step's own, or the hinge of the
    door it turns (``body``: the scene body's ``articulation``)."""
    if st.point is not None and st.axis is not None:
        return st.point, st.axis
    art = dict(scene.spec.body(st.body).articulation) if st.body else {}
    if art.get("type") != "revolute":
        raise InvalidInput(f"arc step {st.label!r}: give point and axis, or the body of a revolute door", code="invalid_task")
    return tuple(art["point"]), tuple(art["axis"])


def grasp_turns(freedom_deg: float) -> tuple[float, ...]:
    """The grasp turns tried (rad), nearest the target's grasp first: 0, +15, -15, +30, ... deg."""
    k = int(math.floor(freedom_deg / GRASP_TURN_STEP_DEG + 1e-9))
    return (0.0,) + tuple(math.radians(s * i * GRASP_TURN_STEP_DEG) for i in range(1, k + 1) for s in (1, -1))


@lru_cache(maxsize=32)
def _grasp_search(task: AdlTask, variant: Variant, scene, start_key: tuple, robot: RobotModel) -> float | None:
    """The first grasp turn (``grasp_turns``) the handle is taken at from which the whole task can be
    followed (``_task_follows``); None if from none.

    The turn at the grasp decides where the free move ends (which side of the handle the wrist
    hangs at the start of the swing). First every turn held through the swing (the least wrist
    motion: on the oven moved 16 cm ahead and 3 cm lower, a 15 deg turn held swings in 14.6 s, the
    target's grasp turning on the way in 15.6 s), then, where no held turn can be followed, the
    target's own grasp with the turn free to change along the swing within the whole freedom
    (``planner.constrained_path``). Only from the target's grasp: its +-45 deg already span the held
    turns', and each further start costs a failed search 1-2 s (the blocked oven of the tests:
    held turns 2.2 s, the ladder 1.3 s from the target's grasp, 10.3 s from all seven)."""
    ik = InverseKinematics(robot)
    start = np.array(start_key).reshape(4, 4)
    tries = [(turn, 0.0) for turn in grasp_turns(variant.grasp_freedom_deg)]
    if variant.grasp_freedom_deg:
        tries.append((0.0, variant.grasp_freedom_deg))
    for turn, freedom in tries:
        if _task_follows(_compile(task, variant.steps, scene, start, None, turn, grasp_freedom_deg=freedom), scene, robot, ik):
            return turn
    return None


def _task_follows(goals: list[SegmentGoal], scene, robot: RobotModel, ik: InverseKinematics) -> bool:
    """Whether every block of ``goals`` (a free move and the Cartesian moves after it: approach,
    swing, lift) can be followed, collision-free, from one of its free move's collision-free goal
    configurations, in the planner's own terms (``resolve_pose``, ``plan_poses``, each segment's
    carried objects, allowed contacts and margin exceptions). The free moves themselves are left
    to the planner (OMPL between clear configurations)."""
    from .kinematics import Kinematics

    kin = Kinematics(robot)
    heads = [i for i, g in enumerate(goals) if g.kind == "free"]
    for n, head in enumerate(heads):
        block = goals[head:heads[n + 1] if n + 1 < len(heads) else len(goals)]
        checkers = [CollisionChecker(scene, robot, attached=((g.attached,) if g.attached else ()) + tuple(g.also_attached),
                                     allow=g.allow, pair_margins=g.margin_exceptions) for g in block]
        try:
            if block[0].tcp_pose is None:
                continue  # a joint goal: the planner's own goal check
            cands = resolve_pose(ik, checkers[0], block[0].tcp_pose, np.zeros(6), block[0].label)
        except Infeasible:
            return False
        if len(block) == 1:
            continue
        for q in cands.configurations:
            try:
                for g, c in zip(block[1:], checkers[1:]):
                    poses = g.poses if g.kind == "poses" else tuple(interpolate_poses(kin.tcp(q), g.tcp_pose))
                    q = plan_poses(c, ik, q, poses, g.grasp_tolerance, g.label).waypoints[-1]
            except Infeasible:
                continue
            break
        else:
            return False
    return True


def choose_variant(task: AdlTask, scene, start_tcp_base: np.ndarray, robot: RobotModel | None = None) -> Variant | None:
    """The first of the task's variants the whole task can be followed in (``_task_follows``: every
    goal has a configuration clear of every margin, and every approach, swing and lift can be
    followed from one of them; a handle grasp at any turn within its freedom); the last one if
    none can (its own failure is then the task's)."""
    if not task.variants:
        return None
    robot = robot or RobotModel.default()
    for v in task.variants[:-1]:
        if _turn(task, v, scene, start_tcp_base, robot) is not None:
            return v
    return task.variants[-1]


def task_facts(task: AdlTask, scene, start_tcp_base: np.ndarray, robot: RobotModel | None = None) -> dict:
    """What a plan of this task says beside its figures: the ``variant`` planned, the ``caveat``."""
    out: dict = {}
    v = choose_variant(task, scene, start_tcp_base, robot)
    if v is not None:
        out["variant"] = v.name
        if v.grasp_freedom_deg:
            out["grasp_turn_deg"] = round(math.degrees(_turn(task, v, scene, start_tcp_base, robot) or 0.0), 1)
    if task.caveat:
        out["caveat"] = task.caveat
    return out


def compile_task(task: AdlTask, scene, start_tcp_base: np.ndarray, payload_override: float | None = None,
                 robot: RobotModel | None = None, presentation=None) -> list[SegmentGoal]:
    """SegmentGoals (base frame) for a task in ``scene``; ``start_tcp_base`` is the TCP at the start.
    A task with variants is compiled in the one ``choose_variant`` picks. ``presentation``: the bite
    presentation's settings (``Presentation.of``: a request's document, checked here)."""
    pres = Presentation.of(presentation)
    v = choose_variant(task, scene, start_tcp_base, robot)
    if presentation is not None and not any(st.kind == "present" for st in (v.steps if v else task.steps)):
        raise InvalidInput(f"'presentation' applies to a bite presentation (ADL feed), not to {task.id}; remove it",
                           code=ErrorCode.PRESENTATION_UNUSED, field="presentation", adl=task.id)
    if v is None:
        return _compile(task, task.steps, scene, start_tcp_base, payload_override, presentation=pres)
    return _compile(task, v.steps, scene, start_tcp_base, payload_override, _turn(task, v, scene, start_tcp_base, robot) or 0.0,
                    pres, v.grasp_freedom_deg)


def _turn(task: AdlTask, v: Variant, scene, start_tcp_base: np.ndarray, robot: RobotModel | None) -> float | None:
    """The grasp turn of variant ``v`` from which the whole task follows (0 without a freedom), None if none."""
    return _grasp_search(task, v, scene, tuple(np.asarray(start_tcp_base, float).ravel()), robot or RobotModel.default())


def _compile(task: AdlTask, steps: tuple[Step, ...], scene, start_tcp_base: np.ndarray,
             payload_override: float | None, grasp_turn_rad: float = 0.0,
             presentation: Presentation = Presentation(), grasp_freedom_deg: float = 0.0) -> list[SegmentGoal]:
    """``grasp_turn_rad``: the turn about the handle (TCP y) of every ``grasp_turn`` free or linear
    step's target; ``grasp_freedom_deg``: how far a ``grasp_turn`` arc may turn about the handle."""
    targets_w = {t.name: t.pose.matrix() for t in scene.spec.targets}
    allowed_at = {t.name: t.allowed_bodies for t in scene.spec.targets}
    targets_w["handover"] = _pose_w(*HANDOVER)
    if any(st.kind == "present" for st in steps):
        targets_w["bite_start"], targets_w["bite"] = bite_poses(scene, presentation.standoff_m)
    to_base = scene.to_base
    out: list[SegmentGoal] = []
    T = scene.to_wheelchair(start_tcp_base)  # current TCP, wheelchair frame
    carried: AttachedObject | None = None
    payload = 0.0
    allow: tuple = ()
    holding: tuple = ()
    touched: tuple = ()
    also: tuple[AttachedObject, ...] = ()  # the held object's further parts
    parts: tuple = ()  # the parts of one object may touch each other
    gone: tuple = ()  # pairs (every moving body, a scene body carried away from its place: a door's handle)
    axis_point = (0.0, 0.0, 0.0)  # a point of the held handle's axis (the TCP y axis through it), TCP frame
    if task.held_from_start:
        carried = AttachedObject.named(task.held_from_start[0])
        payload = task.held_from_start[1]
        also = tuple(AttachedObject.named(n) for n in task.held_also)
        parts = tuple((carried.name, o.name) for o in also)
    if payload_override is not None:
        payload = payload_override

    def segment(kind: str, label: str, allow_: tuple, **kw) -> SegmentGoal:
        return SegmentGoal(kind, label, payload_kg=pl, attached=carried, allow=allow_ + parts + gone, also_attached=also, **kw)

    moving = tuple(dict.fromkeys(s.link for s in scene.arm_shapes))
    for n_step, st in enumerate(steps):
        if st.kind == "grasp":
            body = scene.body(st.body)
            carried = _carried_copy(scene, st.body, to_base(T), 0.005)  # the scene body stays as a ghost
            name = carried.name
            payload = st.mass_kg if payload_override is None else payload_override
            # The body stays in the world where it stood (a conservative ghost); the gripper and the
            # carried copy may touch it, and, until the next transport move, what it rested on.
            holding = tuple((n, st.body) for n in ("gripper", "link6", name)) + ((name, "gripper"), (name, "link6"))
            allow = holding + tuple((name, b) for b in _supports(scene, st.body)) + touched
            # what is fixed to it (a door's handle) goes with it: carried, each part checked on its own
            # against the arm's links and the world, and no longer at its place in the world
            fixed = tuple(_carried_copy(scene, b, to_base(T)) for b in st.carries)
            also = also + fixed
            names = (name,) + tuple(o.name for o in also)
            parts = tuple((a, b) for i, a in enumerate(names) for b in names[i + 1:])
            parts += tuple((o.name, b) for o in fixed for b in _supports(scene, o.name[len("carried_"):]))
            gone = tuple((m, b) for b in st.carries for m in moving + names)
            if fixed:  # the hand turns about the handle's axis: through its centre, along the TCP y axis
                c = fixed[0].pose.matrix()[:3, 3]
                axis_point = (float(c[0]), 0.0, float(c[2]))
            continue
        if st.kind == "release":
            carried, payload, also, parts, gone = None, 0.0 if payload_override is None else payload_override, (), (), ()
            continue
        label = st.label or st.kind
        pl = payload + (st.mass_kg if st.kind in ("arc", "twist", "relative") else 0.0)
        moves_body = st.kind == "arc" or (st.kind in ("twist", "relative") and st.mass_kg > 0)  # a door, a drawer, a lid
        moved = {"max_speed_mps": MOVED_BODY_SPEED_MPS} if moves_body else {}
        if st.kind in ("free", "linear"):
            if st.target not in targets_w:
                raise InvalidInput(f"task {task.id}: scene {scene.name!r} has no target {st.target!r}", code="invalid_task")
            goal = targets_w[st.target].copy()
            if st.grasp_turn and grasp_turn_rad:
                goal[:3, :3] = goal[:3, :3] @ _rot_about((0, 1, 0), grasp_turn_rad)
            if st.roll_rad:
                goal[:3, :3] = goal[:3, :3] @ _rot_about((0, 0, 1), st.roll_rad)
            goal[:3, 3] += np.asarray(st.offset_m) - st.back_m * goal[:3, 2]
            touch = tuple(("gripper", b) for b in allowed_at.get(st.target, ())) + tuple(("link6", b) for b in allowed_at.get(st.target, ()))
            at_target = st.kind == "linear" or not (any(st.offset_m) or st.back_m)
            seg_allow = allow + (touch if at_target else ())
            if carried is not None and carried.name == "pen":
                seg_allow += (("pen", "board"),)
            lvl = math.radians(st.level_tolerance_deg) if st.level_tolerance_deg else None
            out.append(segment(st.kind, label, seg_allow, tcp_pose=to_base(goal), level_tolerance_rad=lvl))
            T = goal
            if st.kind == "free" and carried is not None:
                allow = holding  # transported away from its support: only the ghost stays allowed
            # keep contact allowed while leaving a grasped/touched target
            if st.kind == "linear":
                allow = allow + touch
                touched = touch
            continue
        if st.kind == "relative":
            goal = T.copy()
            goal[:3, 3] += np.asarray(st.offset_m) - st.back_m * T[:3, 2]
            out.append(segment("linear", label, allow, tcp_pose=to_base(goal), **moved))
            T = goal
            continue
        if st.kind == "present":
            # in along the normal, rest, out the same way: slow, the bowl's margins at the stand-off
            face = scene.spec.body("face")
            head = [b.name for b in scene.spec.bodies if b.region == "head"]
            m = presentation.standoff_m - PRESENTATION_SLACK_M
            exc = tuple((SPOON_BOWL, b, m) for b in [face.name, *head])
            near = dict(margin_exceptions=exc, max_speed_mps=PRESENTATION_SPEED_MPS)
            out.append(segment("linear", label, allow, tcp_pose=to_base(targets_w["bite"]), hold_s=presentation.hold_s, **near))
            out.append(segment("linear", "retreat from the mouth", allow, tcp_pose=to_base(targets_w["bite_start"]), **near))
            T = targets_w["bite_start"]
            continue
        seg_allow = allow + ((("pen", "board"),) if carried is not None and carried.name == "pen" else ())
        if st.kind == "stroke":
            # One segment per line of the polyline, each from rest to rest: at a real corner the pen stops
            # (any path through it at speed would round the corner off or swing beyond it).
            lines = [pt for prev, pt in zip((T[:3, 3], *st.points), st.points) if np.linalg.norm(np.subtract(pt, prev)) > 1e-9]
            for i, pt in enumerate(lines, 1):
                nxt = T.copy()
                nxt[:3, 3] = pt
                poses = tuple(to_base(G) for G in interpolate_poses(T, nxt))
                out.append(segment("poses", f"{label} (line {i} of {len(lines)})", seg_allow, poses=poses))
                T = nxt
            continue
        poses_w: list[np.ndarray] = []
        if st.kind == "arc":
            n = max(2, int(math.ceil(abs(st.angle_rad) / math.radians(1.0))))
            point, axis = _hinge(scene, st)
            p = np.asarray(point, float)
            for a in np.linspace(0.0, st.angle_rad, n + 1):
                R = _rot_about(axis, a)
                G = np.eye(4)
                G[:3, :3] = R @ T[:3, :3]
                G[:3, 3] = p + R @ (T[:3, 3] - p)
                poses_w.append(G)
        elif st.kind == "twist":
            n = max(2, int(math.ceil(abs(st.angle_rad) / math.radians(1.0))))
            for a in np.linspace(0.0, st.angle_rad, n + 1):
                G = T.copy()
                G[:3, :3] = T[:3, :3] @ _rot_about((0, 0, 1), a)
                poses_w.append(G)
        else:
            raise InvalidInput(f"task {task.id}: unknown step kind {st.kind!r}", code="invalid_task")
        tol = None
        if st.grasp_turn and grasp_freedom_deg:
            lets_go = n_step + 1 < len(steps) and steps[n_step + 1].kind == "release"
            tol = GraspTolerance(math.radians(grasp_freedom_deg), end_turn_rad=0.0 if lets_go else None, axis_point_tcp=axis_point,
                                 grasp_turn_rad=grasp_turn_rad)
        out.append(segment("poses", label, seg_allow, poses=tuple(to_base(G) for G in poses_w), grasp_tolerance=tol, **moved))
        T = poses_w[-1]
    return out


__all__ = ["bite_poses", "choose_variant", "compile_task", "grasp_turns", "spoon_tip_tcp", "task_facts"]
