"""Scene documents (docs/API.md "Scene document"; the schema is ``core.scene_document``): the safe
reading of scene files, their validation, and the export.

Errors name the source, the field and the line and never quote what the file contains: a service
may be asked to read a file whose content is nobody else's business (docs/SECURITY.md, "Scenes
over the wire").
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import numpy as np
import yaml
from pydantic import ValidationError

from core.errors import SceneError
from core.poses import Pose
from core.scene_document import FRAMES, BodyDoc, SceneDocument

from .spec import BodySpec, Where, _freeze

MAX_SCENE_BYTES = 1 << 20  # a scene file (an inline one is bounded by the request's 1 MiB); shipped exports are ~16 kB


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
