"""The request documents (docs/API.md "Plan request", docs/FEASIBILITY.md) and their one validation.

Strict on purpose: unknown keys, wrong types, NaN/inf and wrong lengths are refused with a
structured error naming the field and the fix, before anything reaches a worker or the arm. The
CLI, the Python API (``planner.api``), feasibility goal sets and the service validate with these
same schemas. Value checks that need the robot or the scene (joint limits, reachability, scene
names) stay in the planner, which raises ``InvalidInput`` itself. Units: m, rad, kg, s.
"""

from __future__ import annotations

import json
import math
from typing import Annotated, Any, Literal, TypeVar, Union

from pydantic import AfterValidator, BaseModel, Discriminator, Field, PrivateAttr, Tag, ValidationError, model_validator

from .errors import InvalidInput
from .scene_document import Finite, Quat, SceneDocument, StrictDoc, Vec3

MAX_PAYLOAD_BYTES = 1 << 20  # a request is a small document; trajectories only flow out
MAX_GOALS = 256
Seed = Annotated[int, Field(ge=0, le=2**32 - 1)]

Joints = Annotated[list[Finite], Field(min_length=6, max_length=6)]
Name = Annotated[str, Field(min_length=1, max_length=200)]
# A scene is a shipped scene's name, or the scene document itself (docs/API.md, "Scene document"); a
# path only where the operator allows it (``serve --scenes-dir``, see service.protocol.check_scene_refs) or in the CLI.
SceneRef = Annotated[Union[Annotated[Annotated[str, Field(min_length=1, max_length=4096)], Tag("scene-name")],
                           Annotated[SceneDocument, Tag("scene-document")]],
                     Discriminator(lambda v: "scene-name" if isinstance(v, str) else "scene-document")]


class PoseDoc(StrictDoc):
    position: Vec3
    quaternion_wxyz: Quat | None = None
    rpy: Vec3 | None = None

    @model_validator(mode="after")
    def _one_orientation(self) -> "PoseDoc":
        if (self.quaternion_wxyz is None) == (self.rpy is None):
            raise ValueError("give exactly one of 'quaternion_wxyz' [w, x, y, z] or 'rpy' [r, p, y] (radians)")
        if self.quaternion_wxyz is not None and math.fsum(v * v for v in self.quaternion_wxyz) < 1e-12:
            raise ValueError("quaternion_wxyz must not be the zero quaternion; give a unit quaternion")
        return self


class PresentationDoc(StrictDoc):
    """A bite presentation's settings (ADL feed): the stand-off from the spoon tip to the face
    surface (m) and the rest there (s); the planner checks their ranges (docs/SAFETY.md)."""

    standoff_m: Finite | None = None
    hold_s: Finite | None = None


class GoalDoc(StrictDoc):
    """A goal document (docs/API.md, "Plan request"): exactly one of ``adl``, ``pose``, ``joints``."""

    id: Name | None = None
    adl: Name | None = None
    pose: PoseDoc | None = None
    frame: Literal["base", "wheelchair"] | None = None
    joints: Joints | None = None
    payload_kg: Annotated[Finite, Field(ge=0.0, le=20.0)] | None = None
    scene: SceneRef | None = None
    start: Joints | None = None
    presentation: PresentationDoc | None = None

    @model_validator(mode="after")
    def _one_goal(self) -> "GoalDoc":
        given = [k for k in ("adl", "pose", "joints") if getattr(self, k) is not None]
        if len(given) != 1:
            raise ValueError(
                f"give exactly one goal: 'adl' (an ADL id), 'pose' or 'joints' (got {given or 'none'})"
            )
        if self.frame is not None and self.pose is None:
            raise ValueError("'frame' applies to a 'pose' goal only; remove it")
        return self


class PlanRequest(GoalDoc):
    seed: Seed | None = None
    planner: Name | None = None
    time_budget_s: Annotated[Finite, Field(gt=0.0, le=120.0)] | None = None


Mode = Literal["plan", "reach"]
# Body sizes of collision_models/bodies/anthropometry.yaml, aliases first (tests check the two agree).
USER_SIZES = ("p05", "p50", "p95", "p05_female", "p50_female", "p50_male", "p95_male")
UserSize = Literal[USER_SIZES]


class MountDoc(StrictDoc):
    """The xArm base in the wheelchair frame (m, rad), as in a goal-set file's ``mount``."""

    id: Name | None = None
    position: Vec3
    rpy: Vec3 | None = None
    side: Literal["left", "right"] | None = None


# A mount is a name or a pose document; the discriminator keeps errors to the branch that was meant.
MountSpec = Annotated[Union[Annotated[Annotated[str, Field(min_length=1, max_length=200)], Tag("mount-name")],
                            Annotated[MountDoc, Tag("mount-pose")]],
                      Discriminator(lambda v: "mount-name" if isinstance(v, str) else "mount-pose")]
_UNION_TAGS = {"mount-name", "mount-pose", "scene-name", "scene-document", "one-value", "value-list", "axis-value",
               "axis-list", "axis-values", "axis-range"}


class FeasibilityGoalDoc(PlanRequest):
    """A plan request plus the goal-set options of a local feasibility run (docs/FEASIBILITY.md).

    ``mode``: ``plan`` (full pipeline, default) or ``reach`` (IK + collision + static torque);
    ``user_size``: a body size; ``mount``: ``"default"``, a name from the request's ``mounts``, or
    ``{id?, position, rpy?, side?}``. ``seed`` (default: the request's, else 1), ``planner`` and
    ``time_budget_s`` as in a plan request. Variants are built by the service itself (a generated
    scene that extends ``scene``), so nothing needs to be shared between machines.
    """

    mode: Mode | None = None
    user_size: UserSize | None = None
    mount: MountSpec | None = None


class FeasibilityRequest(StrictDoc):
    goals: Annotated[list[FeasibilityGoalDoc], Field(min_length=1, max_length=MAX_GOALS)]
    seed: Seed | None = None  # for every goal without its own (default 1)
    mode: Mode | None = None  # for every goal without its own (default plan)
    mounts: dict[Annotated[str, Field(min_length=1, max_length=200)], MountDoc] | None = None  # named mounts
    _raw: Any = PrivateAttr(default=None)

    @model_validator(mode="wrap")
    @classmethod
    def _keep_document(cls, data, handler):
        # The planner gets the document as sent (validated, nulls dropped), not the model's dump:
        # pydantic turns 0 into 0.0, which would change the content-addressed plan_id of a goal, so a
        # goal judged through the service would not equal the same goal judged locally.
        req = handler(data)
        req._raw = data
        return req

    @model_validator(mode="after")
    def _known_mounts(self) -> "FeasibilityRequest":
        names = sorted(self.mounts or {})
        for i, g in enumerate(self.goals):
            if isinstance(g.mount, str) and g.mount != "default" and g.mount not in names:
                fld = f"goals[{i}].mount"
                problem = f"unknown mount {g.mount!r}"
                fix = (f"name one of {['default'] + names} (the request's 'mounts') or give "
                       "{position: [x, y, z], rpy: [r, p, y]} (xArm base in the wheelchair frame, m, rad)")
                raise InvalidInput(f"{fld}: {problem}; {fix}", code="invalid_request",
                                   errors=[{"field": fld, "problem": problem, "fix": fix}])
        return self


# -- goal-set files (docs/FEASIBILITY.md, "Goal-set files"): a goal set of a local feasibility run --------
Payload = Annotated[Finite, Field(ge=0.0, le=20.0)]
GoalId = Annotated[str, Field(min_length=1, max_length=160)]


def _one_or_list(item):
    """``item``, or a non-empty list of them (a list makes one variant per value)."""
    return Annotated[Union[Annotated[item, Tag("one-value")],
                           Annotated[Annotated[list[item], Field(min_length=1)], Tag("value-list")]],
                     Discriminator(lambda v: "value-list" if isinstance(v, list) else "one-value")]


class AxisRangeDoc(StrictDoc):
    start: Finite
    stop: Finite
    num: Annotated[int, Field(ge=1, le=1000)] | None = None
    step: Annotated[Finite, Field(gt=0.0)] | None = None

    @model_validator(mode="after")
    def _num_or_step(self) -> "AxisRangeDoc":
        if (self.num is None) == (self.step is None):
            raise ValueError("give exactly one of 'num' (points) or 'step' (m)")
        return self


def _axis_num(v: list[float]) -> list[float]:
    if not (v[2].is_integer() and 1 <= v[2] <= 1000):
        raise ValueError("[start, stop, num]: num must be a whole number of points in [1, 1000]")
    return v


class AxisValuesDoc(StrictDoc):
    values: Annotated[list[Finite], Field(min_length=1, max_length=1000)]


# One grid axis (m): a number, [start, stop, num], {start, stop, num | step} or {values: [...]}.
Axis = Annotated[Union[Annotated[Finite, Tag("axis-value")],
                       Annotated[Annotated[list[Finite], Field(min_length=3, max_length=3), AfterValidator(_axis_num)],
                                 Tag("axis-list")],
                       Annotated[AxisValuesDoc, Tag("axis-values")],
                       Annotated[AxisRangeDoc, Tag("axis-range")]],
                 Discriminator(lambda v: "axis-list" if isinstance(v, list) else
                               ("axis-values" if isinstance(v, dict) and "values" in v else
                                ("axis-range" if isinstance(v, dict) else "axis-value")))]


class OrientationDoc(StrictDoc):
    rpy: Vec3 | None = None
    quaternion_wxyz: Quat | None = None

    @model_validator(mode="after")
    def _one(self) -> "OrientationDoc":
        if (self.rpy is None) == (self.quaternion_wxyz is None):
            raise ValueError("give exactly one of 'rpy' [r, p, y] (radians) or 'quaternion_wxyz' [w, x, y, z]")
        return self


class GridDoc(StrictDoc):
    """A grid of TCP positions (m) in ``frame`` (default wheelchair), each at every orientation."""

    frame: Literal["base", "wheelchair"] | None = None
    x: Axis
    y: Axis
    z: Axis
    orientations: Annotated[list[OrientationDoc], Field(min_length=1)] | None = None
    rpy: Vec3 | None = None
    quaternion_wxyz: Quat | None = None


class GoalSetCommon(StrictDoc):
    """The keys a goal-set file's ``defaults`` may give every goal (and each goal itself)."""

    payload_kg: _one_or_list(Payload) | None = None
    user_size: _one_or_list(UserSize) | None = None
    mount: _one_or_list(MountSpec) | None = None
    scene: SceneRef | None = None
    frame: Literal["base", "wheelchair"] | None = None
    mode: Mode | None = None
    start: Joints | None = None
    seed: Seed | None = None
    planner: Name | None = None
    time_budget_s: Annotated[Finite, Field(gt=0.0, le=120.0)] | None = None


class GoalSetEntry(GoalSetCommon):
    """One goal of a goal-set file: exactly one of ``adl``, ``pose``, ``joints``, ``grid``."""

    id: GoalId | None = None
    adl: Name | None = None
    pose: PoseDoc | None = None
    joints: Joints | None = None
    grid: GridDoc | None = None

    @model_validator(mode="after")
    def _one_goal(self) -> "GoalSetEntry":
        given = [k for k in ("adl", "pose", "joints", "grid") if getattr(self, k) is not None]
        if len(given) != 1:
            raise ValueError(f"give exactly one of adl, pose, joints, grid (got {given or 'none'})")
        return self


class SweepDoc(StrictDoc):
    """Lists crossed with every goal that does not set the key itself."""

    payload_kg: Annotated[list[Payload], Field(min_length=1)] | None = None
    user_size: Annotated[list[UserSize], Field(min_length=1)] | None = None
    mount: Annotated[list[MountSpec], Field(min_length=1)] | None = None


class GoalSetDoc(StrictDoc):
    """A goal-set file (YAML or JSON). ``goals`` absent: the eleven Table 1 ADLs."""

    version: int | None = None
    name: Name | None = None
    description: Annotated[str, Field(max_length=2000)] | None = None
    seed: Seed | None = None
    mode: Mode | None = None
    defaults: GoalSetCommon | None = None
    sweep: SweepDoc | None = None
    mounts: dict[Annotated[str, Field(min_length=1, max_length=200)], MountDoc] | None = None
    goals: Annotated[list[GoalSetEntry], Field(min_length=1)] | None = None


M = TypeVar("M", bound=BaseModel)

_FIXES = {
    "extra_forbidden": "remove it; see docs/PROTOCOL.md for the accepted keys",
    "missing": "add it",
    "finite_number": "send a finite number (NaN and infinity are refused)",
    "float_type": "send a number",
    "int_type": "send an integer",
    "bool_type": "send true or false",
    "string_type": "send a string",
    "list_type": "send a JSON array",
    "model_type": "send a JSON object",
    "too_short": "send the required number of items",
    "too_long": "send the required number of items",
    "literal_error": "use one of the allowed values",
    "string_pattern_mismatch": "use the id the service gave (plan_id from adl/<arm>/plan, arm_id from service/status)",
}


def _field(loc: tuple) -> str:
    out = ""
    for p in loc:
        if isinstance(p, int):
            out += f"[{p}]"
        elif not p.startswith("function-") and p not in _UNION_TAGS:
            out += ("." if out else "") + p
    return out or "(document)"


def parse_json(payload: bytes | str | None, *, allow_empty: bool = False) -> dict[str, Any]:
    """Decode a request payload: one JSON object, UTF-8, without NaN/Infinity literals."""
    if payload is None or len(payload) == 0 or (isinstance(payload, (bytes, str)) and not payload.strip()):
        if allow_empty:
            return {}
        raise InvalidInput("empty request; send a JSON object (see docs/PROTOCOL.md)", code="invalid_json")
    if len(payload) > MAX_PAYLOAD_BYTES:
        raise InvalidInput(f"request is {len(payload)} bytes; the limit is {MAX_PAYLOAD_BYTES}", code="request_too_large")
    try:
        doc = json.loads(payload)  # NaN/Infinity literals parse; the schema then names the field
    except (ValueError, UnicodeDecodeError) as e:
        raise InvalidInput(f"request is not valid UTF-8 JSON ({e}); send one JSON object", code="invalid_json") from None
    except RecursionError:
        raise InvalidInput("request nests too deeply; send a flat JSON object (see docs/PROTOCOL.md)",
                           code="invalid_json") from None
    if not isinstance(doc, dict):
        raise InvalidInput(f"request must be a JSON object, got {type(doc).__name__}", code="invalid_json")
    return doc


def validate(model: type[M], doc: dict[str, Any]) -> M:
    """Validate ``doc`` against ``model``; every problem becomes one entry naming field and fix."""
    try:
        return model.model_validate(doc)
    except ValidationError as e:
        problems = []
        for err in e.errors(include_url=False):
            field = _field(err["loc"])
            fix = _FIXES.get(err["type"], "see docs/PROTOCOL.md")
            msg = err["msg"].removeprefix("Value error, ")
            problems.append({"field": field, "problem": msg, "fix": fix})
        first = problems[0]
        more = f" (and {len(problems) - 1} more)" if len(problems) > 1 else ""
        raise InvalidInput(
            f"{first['field']}: {first['problem']}; {first['fix']}{more}", code="invalid_request", errors=problems
        ) from None


def _drop_nulls(v):
    if isinstance(v, dict):
        return {k: _drop_nulls(x) for k, x in v.items() if x is not None}
    if isinstance(v, list):
        return [_drop_nulls(x) for x in v]
    return v


def planner_document(req: BaseModel) -> dict[str, Any]:
    """The validated request as the planner's dict (only the keys the client gave).

    A feasibility request goes as sent (it has been validated; numbers keep their JSON type so a
    goal's plan_id equals the local run's); every other request as the model's dump.
    """
    raw = getattr(req, "_raw", None)
    if isinstance(raw, dict):
        return _drop_nulls(raw)
    return req.model_dump(exclude_none=True)
