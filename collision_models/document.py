"""The scene document (the export format, docs/API.md "Scene document"): its schema, the safe reading
of scene files, and the export.

One schema for every way a scene arrives: a JSON file given to the CLI, a document inline in a
service request (``service/protocol.py`` uses :class:`SceneDocument` as the ``scene`` field), and
the bodies of the YAML authoring files. Errors name the source, the field and the line and never
quote what the file contains: a service may be asked to read a file whose content is nobody
else's business (docs/SECURITY.md, "Scenes over the wire").
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Annotated, Any, Literal

import numpy as np
import yaml
from pydantic import BaseModel, ConfigDict, Field, PrivateAttr, ValidationError, ValidationInfo, field_validator, model_validator

from planner.errors import InvalidInput, SceneError
from planner.poses import Pose

from .spec import SHAPES, USER_REGIONS, BodySpec, Where, _freeze

MAX_SCENE_BYTES = 1 << 20  # a scene file (an inline one is bounded by the request's 1 MiB); shipped exports are ~16 kB
MAX_BODIES = 2000
MAX_TARGETS = 1000
DEFAULT_MARGIN_M = 0.01  # a body without margin_m keeps this clearance (m)
FRAMES = ("base", "wheelchair")

Finite = Annotated[float, Field(allow_inf_nan=False)]
Vec3 = Annotated[list[Finite], Field(min_length=3, max_length=3)]
Quat = Annotated[list[Finite], Field(min_length=4, max_length=4)]
BodyName = Annotated[str, Field(min_length=1, max_length=200, pattern=r"^[A-Za-z0-9_-]+$")]
Text = Annotated[str, Field(max_length=2000)]


class _Doc(BaseModel):
    model_config = ConfigDict(extra="forbid", strict=True, frozen=True, allow_inf_nan=False)


class ScenePoseDoc(_Doc):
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
            if "disagree" in e.message:
                raise ValueError("quaternion_wxyz and rpy describe different rotations; give one of them") from None
            raise ValueError("quaternion_wxyz must be a unit quaternion [w, x, y, z]; normalize it") from None
        return self

    @property
    def pose(self) -> Pose:
        return self._pose


class ShapeDoc(_Doc):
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


class ArticulationDoc(_Doc):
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


class TargetDoc(_Doc):
    """A TCP target (``pose`` in the document's frame) that ADL tasks of this scene move to."""

    name: BodyName
    pose: ScenePoseDoc
    adl: Annotated[int, Field(ge=1, le=99)] | None = None
    paper_feasible: bool = True
    allowed_bodies: Annotated[list[BodyName], Field(max_length=64)] = []
    note: Text = ""


Pair = Annotated[list[BodyName], Field(min_length=2, max_length=2)]


class SceneDocument(_Doc):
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


# -- errors ------------------------------------------------------------------------------------

def schema_error(where: Where, e: ValidationError, prefix: tuple = ()) -> SceneError:
    """A pydantic error as a SceneError naming the field path and line, never the input value (an
    unknown key is reported at its parent: its name is the file's content too)."""
    first = e.errors(include_url=False)[0]
    loc = prefix + tuple(p for p in first["loc"] if not (isinstance(p, str) and p.startswith("function-")))
    if first["type"] == "extra_forbidden":
        err = where.unknown_key(loc[:-1], loc[-1], "use only the fields of the scene document (docs/API.md, 'Scene document')")
    else:
        err = where.err(loc, first["msg"].removeprefix("Value error, "), _fix(first["type"]))
    err.detail["errors"] = len(e.errors())
    return err


def _fix(kind: str) -> str:
    return {"missing": "add it", "float_type": "give a number", "int_type": "give an integer",
            "finite_number": "give a finite number", "list_type": "give a list", "model_type": "give a mapping",
            "string_type": "give a string", "literal_error": "use one of the allowed values",
            "string_pattern_mismatch": "use letters, digits, '_' or '-'"}.get(
        kind, "see docs/API.md, 'Scene document'")


# -- reading a scene file ------------------------------------------------------------------------

class _NoAliasLoader(yaml.SafeLoader):
    """YAML without anchors and aliases: an alias bomb (nested aliases that expand to billions of
    nodes) is refused at its first alias, before anything is built."""

    def compose_node(self, parent, index):
        if self.check_event(yaml.AliasEvent):
            raise _AliasFound(self.peek_event().start_mark)
        return super().compose_node(parent, index)


class _AliasFound(Exception):
    def __init__(self, mark):
        self.mark = mark


def _line_map(node, path: tuple = (), out: dict | None = None) -> dict:
    out = {} if out is None else out
    out.setdefault(path, node.start_mark.line + 1)
    if isinstance(node, yaml.MappingNode):
        for k, v in node.value:
            key = k.value if isinstance(k, yaml.ScalarNode) else None
            if key is not None:
                out[path + (key,)] = k.start_mark.line + 1
                _line_map(v, path + (key,), out)
    elif isinstance(node, yaml.SequenceNode):
        for i, v in enumerate(node.value):
            _line_map(v, path + (i,), out)
    return out


def _compose(text: str, where: Where, construct: bool = True):
    """(the node tree, the data) of a YAML text; the data only when ``construct``."""
    loader = _NoAliasLoader(text)
    try:
        node = loader.get_single_node()
        return node, (loader.construct_document(node) if node is not None and construct else None)
    except _AliasFound as a:  # the bomb's expansion never starts
        raise where.err((), f"YAML anchors and aliases are not accepted (an alias on line {a.mark.line + 1})",
                        "write the values out", line=a.mark.line + 1) from None
    except yaml.MarkedYAMLError as e:  # its text quotes the file: give the position only
        mark = e.problem_mark or e.context_mark
        at = f"line {mark.line + 1}, column {mark.column + 1}" if mark else "an unknown position"
        raise where.err((), f"not valid YAML at {at}", "fix the syntax there", line=mark.line + 1 if mark else None) from None
    except (yaml.YAMLError, RecursionError):
        raise where.err((), "not valid YAML (or nested too deeply)", "fix the syntax") from None
    finally:
        loader.dispose()


def read_scene_file(path: Path | str) -> tuple[Any, Where]:
    """A scene file's data and its line map. At most MAX_SCENE_BYTES, UTF-8; JSON (``.json``) or YAML."""
    path = Path(path)
    where = Where(str(path))
    try:
        with path.open("rb") as f:
            raw = f.read(MAX_SCENE_BYTES + 1)
    except OSError as e:
        raise where.err((), f"cannot be read ({e.strerror})", "give a readable scene file") from None
    if len(raw) > MAX_SCENE_BYTES:
        raise where.err((), f"is larger than the {MAX_SCENE_BYTES} bytes a scene may have", "split or simplify the scene")
    try:
        text = raw.decode("utf-8")
    except UnicodeDecodeError as e:
        raise where.err((), f"is not UTF-8 text (byte {e.start})", "save it as UTF-8") from None
    if path.suffix == ".json":
        try:
            data = json.loads(text)
        except json.JSONDecodeError as e:  # e.msg is the decoder's own words ("Expecting ',' delimiter")
            raise where.err((), f"not valid JSON at line {e.lineno}, column {e.colno} ({e.msg})", "fix the syntax there",
                            line=e.lineno) from None
        except RecursionError:
            raise where.err((), "not valid JSON (nested too deeply)", "flatten it") from None
        try:  # lines only: valid JSON has tabs outside strings alone, which YAML will not take
            node, _ = _compose(text.replace("\t", " "), where, construct=False)
            lines = _line_map(node) if node is not None else {}
        except (SceneError, RecursionError):
            lines = {}
        return data, Where(str(path), lines=lines)
    node, data = _compose(text, where)
    try:
        lines = _line_map(node) if node is not None else {}
    except RecursionError:
        raise where.err((), "nested too deeply", "flatten it") from None
    return data, Where(str(path), lines=lines)


def validate_document(data: Any, where: Where) -> tuple[SceneDocument, Where]:
    """The validated document and its Where (now knowing the document's frame)."""
    if not isinstance(data, dict):
        raise where.err((), "expected a mapping at the top level", 'write the scene as {"frame": ..., "bodies": [...]}')
    if isinstance(data.get("frame"), str) and data["frame"] in FRAMES:
        where = Where(where.source, data["frame"], where.lines)
    try:
        return SceneDocument.model_validate(data), where
    except ValidationError as e:
        raise schema_error(where, e) from None


def validate_body(data: Any, where: Where, path: tuple) -> BodyDoc:
    try:
        return BodyDoc.model_validate(data)
    except ValidationError as e:
        raise schema_error(where, e, path) from None


def body_spec(d: BodyDoc, group_default: str = "environment", to_wheelchair: np.ndarray | None = None) -> BodySpec:
    """A validated body as a BodySpec (``to_wheelchair``: the document frame -> wheelchair, if not identity)."""
    pose = d.pose.pose if to_wheelchair is None else Pose.from_matrix(to_wheelchair @ d.pose.pose.matrix())
    art = () if d.articulation is None else tuple(sorted((k, _freeze(v)) for k, v in d.articulation.model_dump().items()))
    return BodySpec(d.name, d.shape, tuple(float(v) for v in d.size), pose, float(d.margin_m), d.group or group_default,
                    d.region, art)


# -- export -------------------------------------------------------------------------------------

def export_document(spec, frame: str = "base", objects: dict | None = None) -> dict:
    """The export document of a scene spec: every body, the mount, allowed pairs, ADL targets and
    the carried objects; ``load_scene_spec`` of it (as a file or inline) gives the same world."""
    if frame not in FRAMES:
        raise SceneError(f"unknown frame {frame!r}; use 'base' or 'wheelchair'", code="invalid_input", field="frame")
    M = spec.mount.matrix()  # wheelchair -> base
    to_frame = np.linalg.inv(M) if frame == "base" else np.eye(4)  # from the wheelchair frame
    if spec.frame == "base":
        to_frame = to_frame @ M

    def pose(p: Pose) -> dict:
        return Pose.from_matrix(to_frame @ p.matrix()).to_dict()

    bodies = []
    for b in spec.bodies:
        doc = {"name": b.name, "shape": b.shape, "size": [float(v) for v in b.size], "pose": pose(b.pose),
               "margin_m": float(b.margin_m), "group": b.group}
        if b.region:
            doc["region"] = b.region
        if b.articulation:
            doc["articulation"] = {k: _thaw(v) for k, v in b.articulation}
        bodies.append(doc)
    targets = []
    for t in spec.targets:
        doc = {"name": t.name, "pose": pose(t.pose), "paper_feasible": t.paper_feasible,
               "allowed_bodies": list(t.allowed_bodies), "note": t.note}
        if t.adl is not None:
            doc["adl"] = int(t.adl)
        targets.append(doc)
    out = {"frame": frame, "name": spec.name, "description": spec.description, "mount": spec.mount.to_dict(),
           "bodies": bodies, "allowed_collisions": [list(p) for p in sorted(sorted(p) for p in spec.allowed)],
           "targets": targets, "adl": list(spec.adl)}
    if objects:
        out["objects"] = [{"name": n, **o} for n, o in sorted(objects.items())]
    return out


def _thaw(v):
    return [_thaw(x) for x in v] if isinstance(v, tuple) else v
