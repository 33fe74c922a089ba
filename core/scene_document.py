"""The scene document (docs/API.md "Scene document"): its one schema (pydantic).

One schema for every way a scene arrives: a JSON file given to the CLI, a document inline in a
request (``core.requests`` uses :class:`SceneDocument` as the ``scene`` field), the bodies of the
YAML authoring files. Reading files, the line map and the export are in
``collision_models/document.py``. Poses are in metres and radians, in the document's ``frame``.
"""

from __future__ import annotations

from typing import Annotated, Literal

from pydantic import BaseModel, ConfigDict, Field, PrivateAttr, ValidationInfo, field_validator, model_validator

from .errors import InvalidInput
from .poses import Pose

SHAPES: dict[str, tuple[int, str]] = {
    # shape -> (number of size values, their meaning)
    "box": (3, "[x, y, z] full extents"),
    "sphere": (1, "[radius]"),
    "capsule": (2, "[radius, length] along local z (length of the segment between the end caps)"),
    "cylinder": (2, "[radius, length] along local z"),
}
USER_REGIONS = ("head", "face", "neck", "chest", "arms", "hands", "lap", "legs", "feet")
MAX_BODIES = 2000
MAX_TARGETS = 1000
DEFAULT_MARGIN_M = 0.01  # a body without margin_m keeps this clearance (m)
FRAMES = ("base", "wheelchair")

Finite = Annotated[float, Field(allow_inf_nan=False)]
Vec3 = Annotated[list[Finite], Field(min_length=3, max_length=3)]
Quat = Annotated[list[Finite], Field(min_length=4, max_length=4)]
BodyName = Annotated[str, Field(min_length=1, max_length=200, pattern=r"^[A-Za-z0-9_-]+$")]
Text = Annotated[str, Field(max_length=2000)]


class StrictDoc(BaseModel):
    """A wire document: unknown keys, other types, NaN and infinity are refused (frozen once valid)."""

    model_config = ConfigDict(extra="forbid", strict=True, frozen=True, allow_inf_nan=False)


class ScenePoseDoc(StrictDoc):
    """A pose: ``position`` (m) and ``quaternion_wxyz`` or ``rpy`` (rad, fixed-axis x-y-z); exports give
    both, which must then agree."""

    position: Vec3
    quaternion_wxyz: Quat | None = None
    rpy: Vec3 | None = None
    _pose: Pose = PrivateAttr()

    @model_validator(mode="after")
    def _orientation(self) -> "ScenePoseDoc":
        if self.quaternion_wxyz is None and self.rpy is None:
            raise ValueError("needs an orientation: give quaternion_wxyz [w, x, y, z] or rpy [r, p, y] (rad)")
        try:
            self._pose = Pose.from_dict(self.model_dump(exclude_none=True))
        except InvalidInput as e:  # its message quotes numbers: say what is wrong in our words
            if e.detail.get("field") == "pose.quaternion_wxyz":
                raise ValueError("quaternion_wxyz must be a unit quaternion [w, x, y, z]; normalize it") from None
            raise ValueError("quaternion_wxyz and rpy describe different rotations; give one of them") from None
        return self

    @property
    def pose(self) -> Pose:
        return self._pose


class ShapeDoc(StrictDoc):
    """A primitive: ``size`` box [x, y, z] full extents, sphere [radius], capsule/cylinder [radius,
    length] along local z (m); ``pose`` places its centre; ``margin_m`` its clearance (m)."""

    name: BodyName
    shape: Literal[tuple(SHAPES)]
    size: Annotated[list[Finite], Field(min_length=1, max_length=3)]
    pose: ScenePoseDoc
    margin_m: Annotated[Finite, Field(ge=0.0, lt=1.0)] = DEFAULT_MARGIN_M

    @field_validator("size")
    @classmethod
    def _size(cls, v: list[float], info: ValidationInfo) -> list[float]:
        shape = info.data.get("shape")
        if shape is None:
            return v
        n, meaning = SHAPES[shape]
        if len(v) != n:
            raise ValueError(f"a {shape} needs {n} numbers: {meaning}, in metres")
        # a capsule of length 0 is a sphere; every other extent must be positive
        if any(x <= 0 for x in v) and not (shape == "capsule" and v[0] > 0 and v[1] == 0):
            raise ValueError(f"sizes must be positive: {meaning}, in metres, each > 0")
        return v


class ArticulationDoc(StrictDoc):
    """A door's hinge (``revolute``: ``axis`` through ``point``, ``range`` in rad) or a drawer's slide
    (``prismatic``: along ``axis``, ``range`` in m); recorded, the checker uses the closed pose."""

    type: Literal["revolute", "prismatic"]
    axis: Vec3
    point: Vec3
    range: Annotated[list[Finite], Field(min_length=2, max_length=2)]


class BodyDoc(ShapeDoc):
    """A scene body; without ``group`` it is ``environment``; a ``user`` body names its ``region``."""

    group: Literal["wheelchair", "user", "environment"] | None = None
    region: Annotated[Literal[USER_REGIONS] | None, Field(validate_default=True)] = None
    articulation: ArticulationDoc | None = None

    @field_validator("region")
    @classmethod
    def _region(cls, v, info: ValidationInfo):
        if info.data.get("group") == "user" and v is None:
            raise ValueError(f"a user body needs a region, one of {list(USER_REGIONS)}")
        return v


class TargetDoc(StrictDoc):
    """A TCP target (``pose`` in the document's frame) that ADL tasks of this scene move to."""

    name: BodyName
    pose: ScenePoseDoc
    adl: Annotated[int, Field(ge=1, le=99)] | None = None
    paper_feasible: bool = True
    allowed_bodies: Annotated[list[BodyName], Field(max_length=64)] = []
    note: Text = ""


Pair = Annotated[list[BodyName], Field(min_length=2, max_length=2)]


class SceneDocument(StrictDoc):
    """The export format: ``frame`` of every pose, ``bodies``, and optionally the mount
    (wheelchair -> base), allowed pairs, ADL targets and the carried objects (TCP frame)."""

    frame: Literal[FRAMES]
    bodies: Annotated[list[BodyDoc], Field(max_length=MAX_BODIES)]
    name: BodyName | None = None
    description: Text | None = None
    mount: ScenePoseDoc | None = None
    allowed_collisions: Annotated[list[Pair], Field(max_length=20000)] | None = None
    targets: Annotated[list[TargetDoc], Field(max_length=MAX_TARGETS)] | None = None
    objects: Annotated[list[ShapeDoc], Field(max_length=200)] | None = None
    adl: Annotated[list[Annotated[int, Field(ge=1, le=99)]], Field(max_length=99)] | None = None
