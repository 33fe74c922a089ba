"""Wire schemas of every request document the service accepts (docs/PROTOCOL.md).

Strict on purpose: unknown keys, wrong types, NaN/inf and wrong lengths are refused with a
structured error naming the field and the fix, before anything reaches a worker or the arm.
Value checks that need the robot or the scene (joint limits, reachability, scene names) stay in
the planner, which raises ``InvalidInput`` itself.
"""

from __future__ import annotations

import json
import math
from typing import Annotated, Any, Literal, TypeVar

from pydantic import BaseModel, ConfigDict, Field, ValidationError, model_validator

from planner.errors import InvalidInput

MAX_PAYLOAD_BYTES = 1 << 20  # a request is a small document; trajectories only flow out
MAX_GOALS = 256

Finite = Annotated[float, Field(allow_inf_nan=False)]
Joints = Annotated[list[Finite], Field(min_length=6, max_length=6)]
Vec3 = Annotated[list[Finite], Field(min_length=3, max_length=3)]
Quat = Annotated[list[Finite], Field(min_length=4, max_length=4)]
Name = Annotated[str, Field(min_length=1, max_length=200)]


class _Doc(BaseModel):
    model_config = ConfigDict(extra="forbid", strict=True, frozen=True, allow_inf_nan=False)


class PoseDoc(_Doc):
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


class GoalDoc(_Doc):
    """DESIGN.md goal document: exactly one of ``adl``, ``pose``, ``joints``."""

    id: Name | None = None
    adl: Name | None = None
    pose: PoseDoc | None = None
    frame: Literal["base", "wheelchair"] | None = None
    joints: Joints | None = None
    payload_kg: Annotated[Finite, Field(ge=0.0, le=20.0)] | None = None
    scene: Annotated[str, Field(min_length=1, max_length=4096)] | None = None
    start: Joints | None = None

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
    seed: Annotated[int, Field(ge=0, le=2**32 - 1)] | None = None
    planner: Name | None = None
    time_budget_s: Annotated[Finite, Field(gt=0.0, le=120.0)] | None = None


class FeasibilityRequest(_Doc):
    goals: Annotated[list[GoalDoc], Field(min_length=1, max_length=MAX_GOALS)]


class ExecuteRequest(_Doc):
    plan_id: Annotated[str, Field(min_length=1, max_length=128, pattern=r"^[A-Za-z0-9_.-]+$")]
    # Plan a short jerk-limited connection when the arm is near, not at, the plan's start.
    connect: bool = True
    # The client's liveliness token adl/<arm>/alive/client/<client_id> (clients.client.Client declares it):
    # when it disappears mid-execution (client crashed, link lost: the user lost their STOP button),
    # ``on_client_loss`` decides: "stop" (default) or "continue".
    client_id: Annotated[str, Field(min_length=1, max_length=64, pattern=r"^[A-Za-z0-9_.-]+$")] | None = None
    on_client_loss: Literal["stop", "continue"] = "stop"


class StopRequest(_Doc):
    reason: Annotated[str, Field(max_length=200)] | None = None


class StatusRequest(_Doc):
    pass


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
    "string_pattern_mismatch": "use the plan_id returned by adl/<arm>/plan",
}


def _field(loc: tuple) -> str:
    out = ""
    for p in loc:
        if isinstance(p, int):
            out += f"[{p}]"
        elif not p.startswith("function-"):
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


def parse(model: type[M], payload: bytes | str | None) -> M:
    return validate(model, parse_json(payload, allow_empty=model in (StopRequest, StatusRequest)))


def planner_document(req: BaseModel) -> dict[str, Any]:
    """The validated request as the planner's dict (only the keys the client gave)."""
    return req.model_dump(exclude_none=True)
