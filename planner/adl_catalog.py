"""The eleven essential ADLs of the seed's Table 1, as tasks: sequences of segments.

Each task names its scene (collision_models/scenes/<scene>.yaml), whose ``targets`` give the grasp
or contact poses (TCP, wheelchair frame); the task adds the approach and retreat offsets, the
object grasped (the scene body itself, re-expressed in the TCP frame at the grasp, so the carried
object is exactly the one that stood there) and its mass, the door arc, the pen stroke, and the
level carries. ``compile_task`` turns a task into ``SegmentGoal``s in the arm's base frame.

Paper verdicts and reach extents: seed section 4 (six ADLs achieved with the xArm6; the X/Y/Z
ranges in cm of the end-effector motion for each).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from core.errors import Infeasible, InvalidInput
from core.poses import Pose

from .collision import AttachedObject, CollisionChecker
from .goals import resolve_pose
from .ik import InverseKinematics
from .pipeline import SegmentGoal
from .robot_model import RobotModel

# Hand-over pose in front of the user's right hand, tool pointing down (wheelchair frame): where
# the user takes a fetched object; 30 cm above the hand (a 22 cm bottle hangs below the TCP),
# inside the 0.3 m near-user speed zone.
HANDOVER = ((0.50, -0.30, 1.08), (math.pi, 0.0, 0.0))
PAPER_FEASIBLE = "achieved"
KINEMATICS_ONLY = "kinematics only: the paper found this ADL unsuitable for a two-finger gripper; "
PAPER_INFEASIBLE = "not achieved"


@dataclass(frozen=True)
class Step:
    """One step of a task (wheelchair frame); ``kind``:

    - ``free``: OMPL to ``target`` (a scene target name, or ``handover``) + ``offset_m``
    - ``linear``: straight TCP line to ``target`` + ``offset_m`` (approach / insert)
    - ``relative``: straight TCP line by ``offset_m`` from where the last step ended (lift / retreat)
    - ``grasp`` / ``release``: the named scene body becomes / stops being the carried object
    - ``arc``: rotate the TCP by ``angle_rad`` about the axis (``axis``, through ``point``)
    - ``stroke``: follow the polyline of ``points`` (TCP positions) at the current orientation
    - ``twist``: rotate the TCP about its own z by ``angle_rad``
    """

    kind: str
    target: str | None = None
    offset_m: tuple[float, float, float] = (0.0, 0.0, 0.0)
    body: str | None = None
    mass_kg: float = 0.0
    point: tuple[float, float, float] | None = None
    axis: tuple[float, float, float] | None = None
    angle_rad: float = 0.0
    points: tuple[tuple[float, float, float], ...] = ()
    level_tolerance_deg: float | None = None
    roll_rad: float = 0.0  # extra rotation of the TCP about its own z at the target (grasp choice)
    label: str = ""


@dataclass(frozen=True)
class Variant:
    """One way of doing a task (``name`` goes to the reply: ``variant``). ``steps`` replace the task's."""

    name: str
    steps: tuple[Step, ...]


@dataclass(frozen=True)
class AdlTask:
    id: str
    table1_no: int
    title: str
    scene: str
    steps: tuple[Step, ...]
    paper_verdict: str
    paper_reason: str = ""
    paper_reach_cm: tuple[float, float, float] | None = None
    held_from_start: tuple[str, float] | None = None  # an object already in the gripper (name in objects.yaml, kg)
    notes: str = ""
    # Tried in order: a variant is used when its first move's goal pose has an IK solution clear of
    # the user's margins; the last is used otherwise (its own failure is then the task's).
    variants: tuple[Variant, ...] = ()
    caveat: str = ""  # what is planned is not the whole task (shown in the reply and in feasibility)

    def to_dict(self) -> dict:
        return {
            "id": self.id, "table1_no": self.table1_no, "title": self.title, "scene": self.scene,
            "paper_verdict": self.paper_verdict, "paper_reason": self.paper_reason,
            "paper_reach_cm": list(self.paper_reach_cm) if self.paper_reach_cm else None,
            "segments": [s.label or s.kind for s in self.steps if s.kind not in ("grasp", "release")],
            "held_from_start": list(self.held_from_start) if self.held_from_start else None,
            "notes": self.notes, "variants": [v.name for v in self.variants], "caveat": self.caveat or None,
        }


def _pick_and_hand_over(target: str, body: str, mass: float, approach: tuple, lift: tuple, retreat: tuple | None = None):
    """Approach along the tool axis, grasp, lift, optionally back out, then free-space to the hand-over."""
    steps = [
        Step("free", target, approach, label=f"move above {body}"),
        Step("linear", target, label=f"approach {body}"),
        Step("grasp", body=body, mass_kg=mass),
        Step("relative", offset_m=lift, label=f"lift {body}"),
    ]
    if retreat:
        steps.append(Step("relative", offset_m=retreat, label=f"back out with {body}"))
    steps.append(Step("free", "handover", label="bring to the user's hand"))
    return tuple(steps)


# Table 1 no. 9's first variant (the second, speaker mode, is in the task).
_PHONE_AT_EAR = (Step("free", "phone_at_ear", label="hold the phone at the ear"),)


ADL_TASKS: tuple[AdlTask, ...] = (
    AdlTask("ground_pick", 1, "Picking/placing objects from the ground", "ground",
            _pick_and_hand_over("bottle_top", "bottle_on_floor", 0.5, (0, 0, 0.10), (0, 0, 0.15)),
            PAPER_FEASIBLE, paper_reach_cm=(55.85, 0.04, 51.28)),
    AdlTask("table_pick", 2, "Picking/placing objects from a table", "table",
            (Step("free", "cup_side", (-0.10, 0, 0), label="move in front of the cup"),
             Step("linear", "cup_side", label="approach the cup"),
             Step("grasp", body="cup_on_table", mass_kg=0.3),
             Step("relative", offset_m=(0, 0, 0.05), label="lift the cup"),
             Step("free", "place_left", (0, 0, 0.05), level_tolerance_deg=10.0, label="carry the cup level"),
             Step("relative", offset_m=(0, 0, -0.05), label="set the cup down"),
             Step("release", body="cup_on_table"),
             Step("relative", offset_m=(-0.10, 0, 0), label="back away")),
            PAPER_FEASIBLE, paper_reach_cm=(46.68, 40.92, 62.05)),
    AdlTask("shelf_pick", 3, "Picking/placing objects from an upper shelf", "shelf",
            _pick_and_hand_over("item_side", "item_on_shelf", 0.3, (0, 0.10, 0), (0, 0, 0.03), (0, 0.12, 0)),
            PAPER_FEASIBLE, paper_reach_cm=(39.72, 27.64, 70.25)),
    AdlTask("hold_medicine", 4, "Holding medicine", "medicine",
            _pick_and_hand_over("pill_bottle_top", "pill_bottle_on_table", 0.1, (0, 0, 0.08), (0, 0, 0.08)),
            PAPER_INFEASIBLE, "kinematic constraints and the two-finger gripper (opening a pill bottle, dispensing)",
            notes="we plan the fetch-and-hold motion; dispensing needs a dexterous gripper, which we do not model",
            caveat=KINEMATICS_ONLY + "opening the bottle and dispensing a pill are not planned"),
    AdlTask("pen_draw", 5, "Holding pen, maneuvering on paper or surfaces", "board",
            (Step("free", "draw_low_right", (-0.05, 0, 0), label="move in front of the board"),
             Step("linear", "draw_low_right", label="pen to the board"),
             Step("stroke", points=((0.70, -0.20, 0.90), (0.70, -0.20, 1.15), (0.70, -0.45, 1.15), (0.70, -0.45, 0.90)),
                  label="draw a rectangle"),
             Step("relative", offset_m=(-0.05, 0, 0), label="lift the pen")),
            PAPER_FEASIBLE, paper_reach_cm=(47.88, 28.21, 83.93), held_from_start=("pen", 0.02)),
    AdlTask("door_open", 6, "Opening/closing a drawer/oven", "kitchen",
            (Step("free", "drawer_handle", (-0.08, 0, 0), label="move in front of the drawer handle"),
             Step("linear", "drawer_handle", label="grasp the handle"),
             # The drawer slides out along -x; 0.25 m of its 0.35 m travel, against about 1 kg of
             # friction and contents taken as load on the gripper.
             Step("relative", offset_m=(-0.25, 0, 0), mass_kg=1.0, label="pull the drawer open 25 cm"),
             Step("relative", offset_m=(0, 0, 0.08), label="let go and lift away")),
            PAPER_FEASIBLE, paper_reach_cm=(45.75, 36.39, 87.63),
            notes="Table 1 names a drawer or an oven; the paper opened an oven/refrigerator. In our kitchen the "
                  "oven handle (0.70 m, door hinged at the bottom) is reached on one IK branch only, on which the "
                  "door arc runs the wrist into the mount column; the refrigerator handle approach passes within "
                  "the margin of the user's right hand. The drawer is planned; the other two are reported as findings."),
    AdlTask("feed", 7, "Take food from a plate on a table to mouth", "feeding",
            (Step("free", "plate_scoop", (0, 0, 0.06), label="move above the plate"),
             Step("linear", "plate_scoop", label="scoop"),
             Step("relative", offset_m=(0, 0, 0.06), label="lift the spoon"),
             Step("free", "mouth", level_tolerance_deg=10.0, label="carry the spoon level to the mouth")),
            PAPER_INFEASIBLE, "kinematic constraints (link lengths, joint configuration) and the two-finger gripper",
            held_from_start=("spoon", 0.05)),
    AdlTask("closet_hanger", 8, "Removing hanger from the closet", "closet",
            _pick_and_hand_over("hanger_neck", "hanger_on_rail", 0.2, (0, 0.10, 0), (0, 0, 0.08), (0, 0.15, 0)),
            PAPER_FEASIBLE, paper_reach_cm=(60.10, 43.97, 71.75)),
    AdlTask("phone_ear", 9, "Holding the phone near the ear or put in speaker mode", "phone",
            _PHONE_AT_EAR,
            PAPER_INFEASIBLE, "kinematic constraints near the head", held_from_start=("phone", 0.2),
            notes="the ear pose puts the phone inside the default user's 10 cm head margin, so speaker mode is planned: "
                  "the phone 28 cm in front of the face, screen toward it, microphone toward the mouth (scene phone)",
            variants=(Variant("ear", _PHONE_AT_EAR),
                      Variant("speaker", (Step("free", "phone_speaker", label="hold the phone in front of the face (speaker mode)"),)))),
    AdlTask("hold_heavy", 10, "Holding objects (up to 10 lbs)", "holding",
            _pick_and_hand_over("block_side", "block_on_table", 4.54, (-0.10, 0, 0), (0, 0, 0.05)),
            PAPER_INFEASIBLE, "payload: 10 lb (4.54 kg) with the gripper exceeds what the arm holds at reach",
            notes="10 lb plus the 0.82 kg gripper is over the xArm6's 5 kg rating (payload_limit). Lighter loads "
                  "(payload_kg) are planned up to about 2.5 kg (2.9 kg is refused); above that, and up to the rating's "
                  "4.18 kg, joint3 needs more than the 95 % of its 32 N m allowed (torque_limit): at 4.17 kg already "
                  "in the home pose. Geometry does not limit it: the block stands 11 cm right of the user's right hand "
                  "(scene holding)."),
    AdlTask("jar_lid", 11, "Opening/closing lid of a jar", "jar",
            (Step("free", "jar_lid", (0, 0, 0.08), label="move above the jar"),
             Step("linear", "jar_lid", label="grasp the lid"),
             Step("twist", angle_rad=math.radians(-120), mass_kg=0.1, label="unscrew the lid (120 deg)"),
             Step("relative", offset_m=(0, 0, 0.06), label="lift the lid")),
            PAPER_INFEASIBLE, "the two-finger gripper (twisting a lid needs the jar held)",
            notes="kinematics only: the jar must be held by the user or a fixture",
            caveat=KINEMATICS_ONLY + "the jar must be held by the user or a fixture while the lid turns"),
)

ADL_CATALOG: dict[str, AdlTask] = {t.id: t for t in ADL_TASKS}
FEASIBLE_IN_PAPER: tuple[str, ...] = tuple(t.id for t in ADL_TASKS if t.paper_verdict == PAPER_FEASIBLE)


def catalog_document() -> dict:
    return {"ok": True, "adls": [t.to_dict() for t in ADL_TASKS]}


def get_task(adl_id: str) -> AdlTask:
    if adl_id not in ADL_CATALOG:
        raise InvalidInput(f"unknown ADL {adl_id!r}; choose one of {', '.join(ADL_CATALOG)} (`adl-motion adls`)",
                           code="unknown_adl", field="adl")
    return ADL_CATALOG[adl_id]


# -- compilation to segment goals ------------------------------------------------------------------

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


def choose_variant(task: AdlTask, scene, start_tcp_base: np.ndarray, robot: RobotModel | None = None) -> Variant | None:
    """The first of the task's variants whose first move's goal pose has a configuration clear of
    every margin (the planner's own goal rule, ``resolve_pose``); the last one if none has."""
    if not task.variants:
        return None
    robot = robot or RobotModel.default()
    for v in task.variants[:-1]:
        goals = _compile(task, v.steps, scene, start_tcp_base, None)
        g = next(g for g in goals if g.tcp_pose is not None)  # every catalog task starts with a free move to a pose
        checker = CollisionChecker(scene, robot, attached=(g.attached,) if g.attached else (), allow=g.allow)
        try:
            resolve_pose(InverseKinematics(robot), checker, g.tcp_pose, np.zeros(6), g.label)
        except Infeasible:
            continue
        return v
    return task.variants[-1]


def task_facts(task: AdlTask, scene, start_tcp_base: np.ndarray, robot: RobotModel | None = None) -> dict:
    """What a plan of this task says beside its figures: the ``variant`` planned, the ``caveat``."""
    out: dict = {}
    v = choose_variant(task, scene, start_tcp_base, robot)
    if v is not None:
        out["variant"] = v.name
    if task.caveat:
        out["caveat"] = task.caveat
    return out


def compile_task(task: AdlTask, scene, start_tcp_base: np.ndarray, payload_override: float | None = None,
                 robot: RobotModel | None = None) -> list[SegmentGoal]:
    """SegmentGoals (base frame) for a task in ``scene``; ``start_tcp_base`` is the TCP at the start.
    A task with variants is compiled in the one ``choose_variant`` picks."""
    v = choose_variant(task, scene, start_tcp_base, robot)
    return _compile(task, v.steps if v is not None else task.steps, scene, start_tcp_base, payload_override)


def _compile(task: AdlTask, steps: tuple[Step, ...], scene, start_tcp_base: np.ndarray,
             payload_override: float | None) -> list[SegmentGoal]:
    targets_w = {t.name: t.pose.matrix() for t in scene.spec.targets}
    allowed_at = {t.name: t.allowed_bodies for t in scene.spec.targets}
    targets_w["handover"] = _pose_w(*HANDOVER)
    to_base = scene.to_base
    out: list[SegmentGoal] = []
    T = scene.to_wheelchair(start_tcp_base)  # current TCP, wheelchair frame
    carried: AttachedObject | None = None
    payload = 0.0
    allow: tuple = ()
    holding: tuple = ()
    touched: tuple = ()
    if task.held_from_start:
        carried = AttachedObject.named(task.held_from_start[0])
        payload = task.held_from_start[1]
    if payload_override is not None:
        payload = payload_override
    for st in steps:
        if st.kind == "grasp":
            body = scene.body(st.body)
            T_obj_tcp = np.linalg.inv(to_base(T)) @ body.T  # the body in the TCP frame at the grasp
            name = f"carried_{st.body}"  # distinct from the scene body it was (which stays as a ghost)
            carried = AttachedObject(name, body.shape, tuple(body.size), Pose.from_matrix(T_obj_tcp), 0.005)
            payload = st.mass_kg if payload_override is None else payload_override
            # The body stays in the world where it stood (a conservative ghost); the gripper and the
            # carried copy may touch it, and, until the next transport move, what it rested on.
            holding = tuple((n, st.body) for n in ("gripper", "link6", name)) + ((name, "gripper"), (name, "link6"))
            allow = holding + tuple((name, b) for b in _supports(scene, st.body)) + touched
            continue
        if st.kind == "release":
            carried, payload = None, 0.0 if payload_override is None else payload_override
            continue
        label = st.label or st.kind
        pl = payload + (st.mass_kg if st.kind in ("arc", "twist", "relative") else 0.0)
        if st.kind in ("free", "linear"):
            if st.target not in targets_w:
                raise InvalidInput(f"task {task.id}: scene {scene.name!r} has no target {st.target!r}", code="invalid_task")
            goal = targets_w[st.target].copy()
            if st.roll_rad:
                goal[:3, :3] = goal[:3, :3] @ _rot_about((0, 0, 1), st.roll_rad)
            goal[:3, 3] += np.asarray(st.offset_m)
            touch = tuple(("gripper", b) for b in allowed_at.get(st.target, ())) + tuple(("link6", b) for b in allowed_at.get(st.target, ()))
            seg_allow = allow + (touch if st.kind == "linear" or not any(st.offset_m) else ())
            if carried is not None and carried.name == "pen":
                seg_allow += (("pen", "board"),)
            lvl = math.radians(st.level_tolerance_deg) if st.level_tolerance_deg else None
            out.append(SegmentGoal(st.kind, label, tcp_pose=to_base(goal), payload_kg=pl, attached=carried, allow=seg_allow,
                                   level_tolerance_rad=lvl))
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
            goal[:3, 3] += np.asarray(st.offset_m)
            out.append(SegmentGoal("linear", label, tcp_pose=to_base(goal), payload_kg=pl, attached=carried, allow=allow))
            T = goal
            continue
        poses_w: list[np.ndarray] = []
        if st.kind == "arc":
            n = max(2, int(math.ceil(abs(st.angle_rad) / math.radians(1.0))))
            p = np.asarray(st.point, float)
            for a in np.linspace(0.0, st.angle_rad, n + 1):
                R = _rot_about(st.axis, a)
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
        elif st.kind == "stroke":
            from .path_planning import interpolate_poses

            cur = T
            poses_w.append(cur)
            for pt in st.points:
                nxt = cur.copy()
                nxt[:3, 3] = pt
                poses_w.extend(interpolate_poses(cur, nxt)[1:])
                cur = nxt
        else:
            raise InvalidInput(f"task {task.id}: unknown step kind {st.kind!r}", code="invalid_task")
        seg_allow = allow + ((("pen", "board"),) if carried is not None and carried.name == "pen" else ())
        out.append(SegmentGoal("poses", label, poses=tuple(to_base(G) for G in poses_w), payload_kg=pl, attached=carried,
                               allow=seg_allow))
        T = poses_w[-1]
    return out


__all__ = ["ADL_CATALOG", "ADL_TASKS", "FEASIBLE_IN_PAPER", "AdlTask", "Step", "Variant", "catalog_document", "choose_variant",
           "compile_task", "get_task", "task_facts", "HANDOVER"]
