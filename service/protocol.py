"""The service's own request documents (docs/PROTOCOL.md): execute, stop, status, and a plan
request's service-only keys; plus the checks only a service makes (which scene paths a client may
name, the plan store's key). The plan and feasibility documents and their one validation are in
``core.requests``.
"""

from __future__ import annotations

import json
import os
from dataclasses import replace
from typing import Annotated, Any, Literal, TypeVar

from pydantic import BaseModel, Field

from collision_models.loader import contained_scene_path, is_scene_path, list_scenes
from core.errors import SceneError
from core.requests import PlanRequest, StrictDoc, parse_json, validate

M = TypeVar("M", bound=BaseModel)

ArmId = Annotated[str, Field(min_length=1, max_length=64, pattern=r"^[A-Za-z0-9_.-]+$")]
SERVICE_PLAN_KEYS = frozenset({"arm_id", "allow_home_start"})


class ServicePlanRequest(PlanRequest):
    """A plan request to the service. Without ``start`` the plan begins at the connected arm's state
    (``arm_id`` names the arm when several are present); at HOME when no arm is connected, or, with
    ``allow_home_start``, when the arm's state is stale (docs/PROTOCOL.md)."""

    arm_id: ArmId | None = None
    allow_home_start: bool = False

    def planner_request(self, start: list[float] | None) -> dict[str, Any]:
        """The planner's document: the service-only keys dropped, ``start`` as resolved."""
        doc = self.model_dump(exclude_none=True, exclude=set(SERVICE_PLAN_KEYS))
        if start is not None:
            doc["start"] = [float(v) for v in start]
        return doc


class ExecuteRequest(StrictDoc):
    plan_id: Annotated[str, Field(min_length=1, max_length=128, pattern=r"^[A-Za-z0-9_.-]+$")]
    # Plan a short jerk-limited connection when the arm is near, not at, the plan's start.
    connect: bool = True
    # The client's liveliness token adl/<arm>/alive/client/<client_id> (clients.client.Client declares it):
    # when it disappears mid-execution (client crashed, link lost: the user lost their STOP button),
    # ``on_client_loss`` decides: "stop" (default) or "continue".
    client_id: Annotated[str, Field(min_length=1, max_length=64, pattern=r"^[A-Za-z0-9_.-]+$")] | None = None
    on_client_loss: Literal["stop", "continue"] = "stop"
    # The arm controller to bind to (its token adl/<arm>/alive/arm/<arm_id>); required when several are present.
    arm_id: ArmId | None = None


class StopRequest(StrictDoc):
    reason: Annotated[str, Field(max_length=200)] | None = None


class StatusRequest(StrictDoc):
    pass


def parse(model: type[M], payload: bytes | str | None) -> M:
    return validate(model, parse_json(payload, allow_empty=model in (StopRequest, StatusRequest)))


def check_scene_refs(doc: dict[str, Any], scenes_dir: str | None) -> dict[str, Any]:
    """A validated plan or feasibility document whose scene paths the service may open: a shipped
    scene name or an inline document as sent; a path only inside the operator's ``scenes_dir``
    (resolved, symlinks too), replaced by its real path. Without ``scenes_dir`` no path is looked at,
    so a client can neither read nor probe the service's files (docs/SECURITY.md)."""
    def check(scene, fld: str):
        if not isinstance(scene, str) or scene in list_scenes():
            return scene
        if not is_scene_path(scene):
            raise SceneError(f"{fld}: unknown scene; use one of {list(list_scenes())} or send the scene document "
                             "itself (docs/API.md, 'Scene document')", code="unknown_scene", field=fld)
        if scenes_dir is None:
            raise SceneError(f"{fld}: this service reads no scene file a client names; send a shipped scene name "
                             f"({list(list_scenes())}) or the scene document itself (docs/API.md, 'Scene document')",
                             code="scene_path_refused", field=fld, reason="paths_not_allowed")
        try:
            return str(contained_scene_path(scene, scenes_dir))
        except SceneError as e:  # the same refusal, naming the request's field
            raise SceneError.of(replace(e.failure, facts={**e.detail, "field": fld})) from None

    out = dict(doc)
    if "scene" in out:
        out["scene"] = check(out["scene"], "scene")
    if isinstance(out.get("goals"), list):
        out["goals"] = [{**g, "scene": check(g["scene"], f"goals[{i}].scene")} if isinstance(g, dict) and "scene" in g else g
                        for i, g in enumerate(out["goals"])]
    return out


def request_key(doc: dict[str, Any]) -> str:
    """The plan store's key of a checked plan request: the document, and for a scene file its
    modification time (an edited file is another world, never answered from the store)."""
    scene = doc.get("scene")
    version = None
    if isinstance(scene, str) and is_scene_path(scene):
        try:
            version = os.stat(scene).st_mtime_ns
        except OSError:
            version = "missing"
    return json.dumps({"request": doc, "scene_version": version}, sort_keys=True)
