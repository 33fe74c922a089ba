"""The eleven essential ADLs of the seed's Table 1, as tasks: sequences of segments.

Each task names its scene (collision_models/scenes/<scene>.yaml), whose ``targets`` give the grasp
or contact poses (TCP, wheelchair frame); the task adds the approach and retreat offsets, the
object grasped (the scene body itself, re-expressed in the TCP frame at the grasp, so the carried
object is exactly the one that stood there) and its mass, the door arc, the pen stroke, and the
level carries. The tables only: ``planner.task_compiler.compile_task`` turns a task into
``SegmentGoal``s in the arm's base frame.

Paper verdicts and reach extents: seed section 4 (six ADLs achieved with the xArm6; the X/Y/Z
ranges in cm of the end-effector motion for each).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from core.errors import ErrorCode, InvalidInput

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
    - ``stroke``: follow the polyline of ``points`` (TCP positions) at the current orientation, one
      segment per line ("<label> (line i of n)"), at rest at every corner
    - ``twist``: rotate the TCP about its own z by ``angle_rad``
    - ``present``: the bite presentation (``bite_poses``): a straight approach along the mouth's
      outward normal to the stand-off, a rest, and the retreat the same way, slow, with the
      spoon's bowl (only it, only there) allowed inside the face and head margins down to the
      stand-off (docs/SAFETY.md, "Bite presentation")

    ``back_m`` (free, linear, relative) adds a move of that length back along the TCP's z (the
    approach axis), after any grasp turn. ``grasp_turn`` marks a handle grasp whose rotation about
    the handle (the TCP y axis) is free within the variant's ``grasp_freedom_deg``: on ``free`` and
    ``linear`` steps the turn the grasp is taken at (searched: ``task_compiler``), on ``arc`` steps
    a turn that may change along the swing (``planner.constrained_path``; the swing that lets go
    of the handle ends at the grasp's own turn). ``carries`` (grasp) names scene bodies fixed to
    the grasped one (a door's handle): carried with it, and gone from their place in the world
    while it is held.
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
    back_m: float = 0.0
    grasp_turn: bool = False
    carries: tuple[str, ...] = ()


@dataclass(frozen=True)
class Variant:
    """One way of doing a task (``name`` goes to the reply: ``variant``). ``steps`` replace the task's."""

    name: str
    steps: tuple[Step, ...]
    # A handle grasp may turn about the handle by up to this (both ways); 0: the target's grasp only.
    grasp_freedom_deg: float = 0.0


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
    held_also: tuple[str, ...] = ()  # further parts of the held object (objects.yaml), checked each on its own
    notes: str = ""
    # Tried in order: a variant is used when its whole task can be followed (every goal clear of the
    # margins, every approach, swing and lift followable from one of them: task_compiler.choose_variant);
    # the last is used otherwise (its own failure is then the task's).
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


# A door's resistance at its handle, taken as a payload on the gripper while the hand holds it:
# about 15 N, the order of a spring-balanced oven door or a refrigerator door's seal (assumed, not
# measured; the trajectory's segments carry it as payload_kg).
DOOR_RESISTANCE_KG = 1.5
DOOR_BACK_M = 0.08  # pre-grasp stand-off along the tool axis, and the retreat after letting go
GRASP_FREEDOM_DEG = 45.0  # a two-finger grasp of a bar handle may turn about it this far, either way
GRASP_TURN_STEP_DEG = 15.0
OVEN_DROP_DEG = 70.0
FRIDGE_SWING_DEG = 60.0


def _door(what: str, target: str, door: str, handle: str, angle_deg: float) -> tuple[Step, ...]:
    """Grasp the handle, swing the door about its hinge (the scene's articulation) holding the
    handle and carrying the door with its handle, the grasp free to turn about the handle on the way
    (``GRASP_FREEDOM_DEG``), swing it back closed, let go and back away."""
    a = math.radians(angle_deg)
    return (Step("free", target, back_m=DOOR_BACK_M, grasp_turn=True, label=f"move in front of the {what} handle"),
            Step("linear", target, grasp_turn=True, label=f"grasp the {what} handle"),
            Step("grasp", body=door, mass_kg=DOOR_RESISTANCE_KG, carries=(handle,)),
            Step("arc", body=door, angle_rad=a, grasp_turn=True, label=f"open the {what} door {angle_deg:g} deg"),
            Step("arc", body=door, angle_rad=-a, grasp_turn=True, label=f"close the {what} door"),
            Step("release", body=door),
            Step("relative", back_m=DOOR_BACK_M, label=f"let go of the {what} handle and back away"))


_OVEN = _door("oven", "oven_handle", "oven_door", "oven_handle", OVEN_DROP_DEG)
_FRIDGE = _door("refrigerator", "fridge_handle", "fridge_door", "fridge_handle", FRIDGE_SWING_DEG)

# Bite presentation (Table 1 no. 7; docs/SAFETY.md, "Bite presentation"). The spoon tip stops at a
# stand-off in front of the lips and the user leans in to take the bite: the arm never pushes into
# the face (ISO/TS 15066 allows no contact with it). The assistive feeding system most used on
# wheelchairs presents 2.5 cm (5 cm in its simple mode) in front of the mouth, at 0.06-0.08 m/s near it.
STANDOFF_DEFAULT_M = 0.04
STANDOFF_RANGE_M = (0.02, 0.08)
HOLD_DEFAULT_S = 3.0
HOLD_RANGE_S = (0.0, 30.0)
PRESENTATION_SPEED_MPS = 0.06  # over the last PRESENTATION_APPROACH_M, in and out
PRESENTATION_APPROACH_M = 0.10
# The bowl's face/head margin in the presentation is the stand-off less this: the goal is reached to
# 1 mm and python-fcl's distances carry about 0.3 mm, so the stand-off itself is kept within 2 mm.
PRESENTATION_SLACK_M = 0.002
SPOON_BOWL = "spoon_bowl"

# A door the arm swings (an arc step), a drawer or a lid it moves (a step with mass_kg): the hand and
# the held body no faster than the arm may move near the user (0.25 m/s, RegionSpeedLimits.body_mps),
# wherever it is. The arm pulls on something fixed to the world whose hinge or runners, friction and
# inertia are modelled only as a mass at the handle (docs/SAFETY.md).
MOVED_BODY_SPEED_MPS = 0.25


@dataclass(frozen=True)
class Presentation:
    """The bite presentation's settings: ``standoff_m`` from the spoon tip (its bowl) to the face
    surface, and how long the spoon rests there, ``hold_s``."""

    standoff_m: float = STANDOFF_DEFAULT_M
    hold_s: float = HOLD_DEFAULT_S

    @staticmethod
    def of(doc) -> "Presentation":
        """From a request's ``presentation`` ({"standoff_m", "hold_s"}, either may be left out)."""
        if doc is None:
            return Presentation()
        if isinstance(doc, Presentation):
            return doc
        d = doc if isinstance(doc, dict) else doc.model_dump(exclude_none=True)
        out = Presentation(float(d.get("standoff_m", STANDOFF_DEFAULT_M)), float(d.get("hold_s", HOLD_DEFAULT_S)))
        for name, v, (lo, hi), unit, code in (("standoff_m", out.standoff_m, STANDOFF_RANGE_M, "m", ErrorCode.STANDOFF_OUT_OF_RANGE),
                                              ("hold_s", out.hold_s, HOLD_RANGE_S, "s", ErrorCode.HOLD_OUT_OF_RANGE)):
            if not (math.isfinite(v) and lo <= v <= hi):  # NaN fails both comparisons
                raise InvalidInput(f"presentation.{name} = {v} {unit} is outside [{lo:g}, {hi:g}] {unit}; give a value "
                                   f"inside it (the stand-off is from the spoon tip to the face surface)",
                                   code=code, field=f"presentation.{name}", value=v,
                                   allowed=[lo, hi], unit=unit)
        return out


# Table 1 no. 7: scoop, bring the spoon in front of the mouth, present the bite (its only variant,
# named so that replies and feasibility say the bite is presented, not delivered).
_FEED = (Step("free", "plate_scoop", (0, 0, 0.06), label="move above the plate"),
         Step("linear", "plate_scoop", label="scoop"),
         Step("relative", offset_m=(0, 0, 0.06), label="lift the spoon"),
         Step("free", "bite_start", label="bring the spoon in front of the mouth"),
         Step("present", label="present the bite"))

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
    AdlTask("door_open", 6, "Opening/closing an oven/refrigerator", "kitchen",
            _OVEN,
            PAPER_FEASIBLE, paper_reach_cm=(45.75, 36.39, 87.63),
            notes="the oven (door hinged at its bottom edge, dropped 70 deg): the paper's 87.63 cm Z extent points to "
                  "a handle that moves up and down, which a vertical refrigerator hinge does not. The chair is "
                  "parked parallel to the oven, beside the door (scene kitchen). The hand holds the handle through "
                  "the swing and carries the door with its handle (attached, its hinge resistance as a 1.5 kg "
                  "payload). The grasp may turn about the handle by up to 45 deg, because the turn decides on which "
                  "side of the handle the wrist hangs, and so whether it meets the mount column: the planner holds "
                  "a turn through the swing where one can be followed (the first of 0, +-15, +-30, +-45 deg) and "
                  "otherwise lets the turn change along the swing (planner/constrained_path.py). The variant is "
                  "the first whose whole task can be followed: "
                  "the refrigerator (vertical hinge, 60 deg; variant fridge) when the oven's swing cannot. The "
                  "drawer is its own entry (drawer_open).",
            variants=(Variant("oven", _OVEN, GRASP_FREEDOM_DEG), Variant("fridge", _FRIDGE, GRASP_FREEDOM_DEG))),
    AdlTask("feed", 7, "Take food from a plate on a table to mouth", "feeding",
            _FEED,
            PAPER_INFEASIBLE, "kinematic constraints (link lengths, joint configuration) and the two-finger gripper",
            held_from_start=("spoon_handle", 0.05), held_also=(SPOON_BOWL,),
            notes="bite presentation: the spoon tip stops at a stand-off in front of the lips (presentation.standoff_m, "
                  "default 40 mm, 20-80 mm) after a straight approach along the mouth's outward normal at 0.06 m/s over "
                  "the last 10 cm, rests (presentation.hold_s, default 3 s) and retreats the same way; only the spoon's "
                  "bowl, only then, may enter the face and head margins, down to the stand-off (docs/SAFETY.md). "
                  "Kinematics of the spoon only: the scoop points the spoon down into the plate and the carry turns "
                  "it toward the mouth; keeping the food on the spoon (a level bowl) is not planned.",
            variants=(Variant("presentation", _FEED),)),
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

# Beside Table 1: the drawer Table 1 no. 6 also names (the paper opened an oven/refrigerator).
EXTRA_TASKS: tuple[AdlTask, ...] = (
    AdlTask("drawer_open", 6, "Opening/closing a drawer", "drawer",
            (Step("free", "drawer_handle", (-0.08, 0, 0), label="move in front of the drawer handle"),
             Step("linear", "drawer_handle", label="grasp the handle"),
             # The drawer slides out along -x; 0.25 m of its 0.35 m travel, against about 1 kg of
             # friction and contents taken as load on the gripper.
             Step("relative", offset_m=(-0.25, 0, 0), mass_kg=1.0, label="pull the drawer open 25 cm"),
             Step("relative", offset_m=(0, 0, 0.08), label="let go and lift away")),
            PAPER_FEASIBLE,
            notes="Table 1 no. 6 names a drawer or an oven; door_open is the paper's oven/refrigerator"),
)

ADL_CATALOG: dict[str, AdlTask] = {t.id: t for t in ADL_TASKS + EXTRA_TASKS}
FEASIBLE_IN_PAPER: tuple[str, ...] = tuple(t.id for t in ADL_TASKS if t.paper_verdict == PAPER_FEASIBLE)


def catalog_document() -> dict:
    return {"ok": True, "adls": [t.to_dict() for t in ADL_TASKS], "more": [t.to_dict() for t in EXTRA_TASKS]}


def get_task(adl_id: str) -> AdlTask:
    if adl_id not in ADL_CATALOG:
        raise InvalidInput(f"unknown ADL {adl_id!r}; choose one of {', '.join(ADL_CATALOG)} (`adl-motion adls`)",
                           code="unknown_adl", field="adl")
    return ADL_CATALOG[adl_id]


__all__ = ["ADL_CATALOG", "ADL_TASKS", "EXTRA_TASKS", "FEASIBLE_IN_PAPER", "Presentation", "AdlTask", "Step", "Variant",
           "catalog_document", "get_task", "HANDOVER"]
