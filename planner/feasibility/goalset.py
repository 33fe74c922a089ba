"""Goal sets: a YAML/JSON file or document -> jobs (one plan request each) (docs/FEASIBILITY.md).

A goal set (YAML or JSON, or the service's ``{"goals": [...]}``) expands to *jobs*: one plan
request each (a plan-request goal document plus its seed), with the body size and mount variants
folded into a generated scene file that ``extends`` the goal's scene, so every variant goes through
the planner's ordinary request path (in this process, a pool worker or a Dask worker).
"""

from __future__ import annotations

import hashlib
import itertools
import json
import math
import os
import re
import tempfile
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import yaml

from collision_models.loader import list_scenes
from core.errors import InvalidInput
from core.requests import GoalSetDoc, PlanRequest, validate

from ..adl_catalog import ADL_CATALOG, ADL_TASKS

DEFAULT_SEED = 1
MODES = ("plan", "reach")
# Keys of a goal entry that go into its plan request (the schema is core.requests.GoalSetDoc).
_PLAN_KEYS = ("payload_kg", "scene", "start", "seed", "planner", "time_budget_s")
_VARIANT_KEYS = ("payload_kg", "user_size", "mount")  # may be lists: each value is one variant
MAX_GRID_POSITIONS = 100_000
TOOL_DOWN_RPY = [math.pi, 0.0, 0.0]


# ---------------------------------------------------------------------------------------------
# goal sets
# ---------------------------------------------------------------------------------------------

@dataclass(frozen=True)
class Job:
    """One goal to judge: a plan request plus what the report shows about it."""

    id: str
    kind: str  # adl | pose | joints
    mode: str  # plan | reach
    request: dict  # the plan request (goal document + seed, docs/PROTOCOL.md); "scene" may be a variant file
    meta: dict = field(default_factory=dict)  # adl, payload_kg, user_size, mount, base scene, entry

    @property
    def key(self) -> str:
        blob = json.dumps({"id": self.id, "mode": self.mode, "request": self.request, "meta": self.meta},
                          sort_keys=True, separators=(",", ":"))
        return hashlib.sha256(blob.encode()).hexdigest()[:20]

    def to_dict(self) -> dict:
        return {"id": self.id, "kind": self.kind, "mode": self.mode, "request": self.request, "meta": self.meta}

    def result_meta(self) -> dict:
        """The fields every result row of this job starts with (whoever answers it)."""
        return {"id": self.id, "kind": self.kind, "mode": self.mode, **{k: v for k, v in self.meta.items() if k != "entry"}}

    @staticmethod
    def from_dict(d: dict) -> "Job":
        return Job(d["id"], d["kind"], d["mode"], d["request"], d.get("meta", {}))


@dataclass(frozen=True)
class GoalSet:
    jobs: tuple[Job, ...]
    seed: int
    name: str = "goals"
    source: str = "<document>"


def default_goal_document() -> dict:
    """The eleven ADLs of the seed's Table 1, one goal each."""
    return {"name": "table1", "goals": [{"id": t.id, "adl": t.id} for t in ADL_TASKS]}


def load_goal_set(source: "str | Path | dict | None" = None, seed: int | None = None, mode: str | None = None) -> GoalSet:
    """A goal set from a YAML/JSON file, a document, or None (the eleven Table 1 ADLs).

    Every problem raises ``InvalidInput`` naming the file, the entry (index and id) and the field.
    """
    if source is None:
        doc, where = default_goal_document(), "<table1>"
    elif isinstance(source, dict):
        doc, where = source, "<document>"
    else:
        path = Path(source)
        if not path.is_file():
            raise InvalidInput(f"goal file {str(path)!r} not found; give an existing .yaml/.json file", code="invalid_goal_file",
                               file=str(path), field="<file>")
        try:
            doc = yaml.safe_load(path.read_text())  # YAML is a superset of JSON
        except yaml.YAMLError as e:
            raise InvalidInput(f"{path}: not valid YAML/JSON ({e}); fix the syntax", code="invalid_goal_file",
                               file=str(path), field="<file>") from None
        where = str(path)
    gs = _expand(doc, where, seed)
    if mode is not None:
        if mode not in MODES:
            raise InvalidInput(f"unknown mode {mode!r}; use one of {list(MODES)}", field="mode")
        gs = GoalSet(tuple(Job(j.id, j.kind, mode, j.request, j.meta) for j in gs.jobs), gs.seed, gs.name, gs.source)
    return gs


def _fail(where: str, entry: str | None, fld: str, problem: str, fix: str) -> InvalidInput:
    at = f"{where}: {entry}: {fld}" if entry else f"{where}: {fld}"
    return InvalidInput(f"{at}: {problem}; {fix}", code="invalid_goal_file", file=where, entry=entry, field=fld)


def _schema_error(where: str, doc: Any, e: InvalidInput) -> InvalidInput:
    """The schema's first problem (``validate``'s structured error) as the goal file's: file, entry, field."""
    first = (e.detail.get("errors") or [{}])[0]
    fld, problem, fix = first.get("field", "(document)"), first.get("problem", e.message), first.get("fix", "see docs/FEASIBILITY.md")
    m = re.fullmatch(r"goals\[(\d+)\](?:\.(.+)|(\[.+))?", fld)
    if m is None:
        return _fail(where, None, "<top>" if fld == "(document)" else fld, problem, fix)
    i = int(m.group(1))
    g = doc["goals"][i]
    entry = f"goals[{i}] (id {g['id']!r})" if isinstance(g, dict) and "id" in g else f"goals[{i}]"
    rest = m.group(2) or m.group(3)
    return _fail(where, entry, rest or ("<goal>" if isinstance(g, dict) else "<entry>"), problem, fix)


def _expand(doc: Any, where: str, seed_override: int | None) -> GoalSet:
    try:  # the one validation of the file's shape and types (core/requests.py); names, ids and sizes below
        validate(GoalSetDoc, doc)
    except InvalidInput as e:
        raise _schema_error(where, doc, e) from None
    seed = doc.get("seed", DEFAULT_SEED) if seed_override is None else seed_override
    if not isinstance(seed, int) or isinstance(seed, bool) or not 0 <= seed < 2**32:  # the override's (the file's: the schema)
        raise _fail(where, None, "seed", f"must be an integer in [0, 2^32), got {seed!r}", "give e.g. seed: 1")
    mode = doc.get("mode", None)
    mounts = doc.get("mounts") or {}
    defaults = doc.get("defaults") or {}
    sweep = doc.get("sweep") or {}
    goals = doc.get("goals")
    if goals is None:
        goals = default_goal_document()["goals"]

    jobs: list[Job] = []
    seen: dict[str, str] = {}
    for i, g in enumerate(goals):
        entry = f"goals[{i}] (id {g['id']!r})" if "id" in g else f"goals[{i}]"
        merged = {**defaults, **g}
        for k, v in sweep.items():
            if k not in g:
                merged[k] = v
        for job in _expand_goal(where, entry, i, merged, mounts, seed, mode):
            if job.id in seen:
                raise _fail(where, entry, "id", f"duplicate goal id {job.id!r} (also {seen[job.id]})", "give every goal a unique id")
            seen[job.id] = entry
            jobs.append(job)
    return GoalSet(tuple(jobs), int(seed), str(doc.get("name", Path(where).stem if where[0] != "<" else where.strip("<>"))), where)


def _as_list(v) -> list:
    return v if isinstance(v, list) else [v]


def _expand_goal(where, entry, index, g, mounts, seed, top_mode) -> list[Job]:
    kind = next(k for k in ("adl", "pose", "joints", "grid") if k in g)  # exactly one: the schema's
    gid = g.get("id", f"goal{index}" if kind != "adl" else g["adl"])
    mode = g.get("mode", top_mode or ("reach" if kind == "grid" else "plan"))
    if kind == "adl" and g["adl"] not in ADL_CATALOG:
        raise _fail(where, entry, "adl", f"unknown ADL {g['adl']!r}", f"use one of {list(ADL_CATALOG)}")
    if "frame" in g and kind not in ("pose", "grid"):
        g = {k: v for k, v in g.items() if k != "frame"}  # a default frame applies to poses only
    # Variants: each list-valued variant key multiplies the goal.
    axes = [(k, _as_list(g[k])) for k in _VARIANT_KEYS if k in g]
    for k, vals in axes:
        for j, v in enumerate(vals):
            if k == "mount" and isinstance(v, str) and v != "default" and v not in mounts:
                raise _fail(where, entry, k if len(vals) == 1 else f"{k}[{j}]", f"unknown mount {v!r}",
                            f"name one of {sorted(mounts) + ['default']} or give {{position, rpy}}")
    varying = [k for k, vals in axes if len(vals) > 1]
    base_scene = g.get("scene")
    out: list[Job] = []
    for combo in itertools.product(*[vals for _, vals in axes]) if axes else [()]:
        var = dict(zip([k for k, _ in axes], combo))
        suffix = "".join(f"|{k}={_label(k, var[k], mounts)}" for k in varying)
        mount_doc = var.get("mount")
        if isinstance(mount_doc, str):
            mount_doc = None if mount_doc == "default" else mounts[mount_doc]
        user_size = var.get("user_size")
        meta = {"entry": entry, "payload_kg": float(var.get("payload_kg", 0.0) or 0.0)}
        if user_size:
            meta["user_size"] = user_size
        if "mount" in var:
            meta["mount"] = _label("mount", var["mount"], mounts)
            if mount_doc:
                meta["mount_pose"] = {"position": [float(x) for x in mount_doc["position"]],
                                      "rpy": [float(x) for x in mount_doc.get("rpy", [0, 0, 0])]}
                if mount_doc.get("side"):  # part of the variant scene (so a service instance can rebuild it)
                    meta["mount_pose"]["side"] = mount_doc["side"]
        req: dict = {}
        for k in _PLAN_KEYS:
            if k in g and k != "payload_kg":
                req[k] = g[k]
        if "payload_kg" in var:
            req["payload_kg"] = float(var["payload_kg"])
        req.setdefault("seed", seed)
        if kind == "adl":
            meta["adl"] = g["adl"]
        targets: list[tuple[str, dict]] = []
        if kind == "grid":
            targets = _grid_targets(where, entry, g["grid"])
        elif kind == "pose":
            targets = [("", {"pose": g["pose"], "frame": g.get("frame", "base")})]
        elif kind == "joints":
            targets = [("", {"joints": g["joints"]})]
        else:
            targets = [("", {"adl": g["adl"]})]
        for tsuffix, tdoc in targets:
            r = {**tdoc, **req}
            # Shape and type checks: the wire schema (the same document the service takes).
            try:
                validate(PlanRequest, r)
            except InvalidInput as e:
                first = (e.detail.get("errors") or [{}])[0]
                fld = first.get("field", "<goal>")
                raise _fail(where, entry, fld, first.get("problem", e.message), first.get("fix", "see docs/FEASIBILITY.md")) from None
            scene = _variant_scene(where, entry, base_scene, g.get("adl"), user_size, mount_doc)
            if scene is not None:
                r["scene"] = scene
                meta["scene"] = base_scene or (ADL_CATALOG[g["adl"]].scene if kind == "adl" else "default")
            jkind = "pose" if kind == "grid" else kind
            out.append(Job(gid + tsuffix + suffix, jkind, mode, r, dict(meta)))
    return out


def _label(k, v, mounts) -> str:
    if k == "mount":
        if isinstance(v, str):
            return v
        if isinstance(v, dict) and v.get("id"):
            return str(v["id"])
        return "(" + ",".join(f"{x:g}" for x in v["position"]) + ")"
    return f"{v:g}" if isinstance(v, (int, float)) else str(v)


def _axis(spec) -> np.ndarray:
    """A grid axis (validated by the schema): a number, [start, stop, num], {start, stop, num|step} or {values}."""
    if isinstance(spec, dict) and "values" in spec:
        return np.array([float(v) for v in spec["values"]])
    if isinstance(spec, dict):
        a, b = float(spec["start"]), float(spec["stop"])
        n = int(spec["num"]) if "num" in spec else int(round(abs(b - a) / float(spec["step"]))) + 1
        return np.linspace(a, b, n)
    if isinstance(spec, list):
        return np.linspace(float(spec[0]), float(spec[1]), int(spec[2]))
    return np.array([float(spec)])


def _grid_targets(where, entry, grid) -> list[tuple[str, dict]]:
    xs, ys, zs = (_axis(grid[k]) for k in ("x", "y", "z"))
    if len(xs) * len(ys) * len(zs) > MAX_GRID_POSITIONS:
        raise _fail(where, entry, "grid", f"{len(xs) * len(ys) * len(zs)} positions",
                    f"keep a grid under {MAX_GRID_POSITIONS} positions")
    if "orientations" in grid:
        oris = grid["orientations"]
    elif "quaternion_wxyz" in grid:
        oris = [{"quaternion_wxyz": grid["quaternion_wxyz"]}]
    else:
        oris = [{"rpy": grid.get("rpy", TOOL_DOWN_RPY)}]
    frame = grid.get("frame", "wheelchair")
    out = []
    for o_i, o in enumerate(oris):
        for x, y, z in itertools.product(xs, ys, zs):
            pose = {"position": [round(float(x), 6), round(float(y), 6), round(float(z), 6)], **o}
            out.append((f"/x{x:+.3f}y{y:+.3f}z{z:+.3f}" + (f"o{o_i}" if len(oris) > 1 else ""), {"pose": pose, "frame": frame}))
    return out


# -- scene variants (body size, mount) --------------------------------------------------------

def variant_dir() -> Path:
    d = Path(os.environ.get("ADL_MOTION_VARIANTS", Path(tempfile.gettempdir()) / "adl-motion-variants"))
    d.mkdir(parents=True, exist_ok=True)
    return d


def variant_scene_file(scene: str, user_size: str | None = None, mount: dict | None = None) -> str:
    """A scene file that ``extends`` a shipped scene with another body size and/or mount.

    The mount moves the wheelchair's mount column too (``wheelchair.mount_base_position``), so the
    world stays consistent. Content-addressed, written atomically; returns its path.
    """
    doc: dict = {"extends": scene, "name": scene}
    tag = []
    if user_size:
        doc["user"] = {"size": user_size}
        tag.append(user_size)
    if mount:
        wc = {"mount_base_position": [float(v) for v in mount["position"]],
              "mount_base_rpy": [float(v) for v in mount.get("rpy", [0.0, 0.0, 0.0])]}
        if mount.get("side"):
            wc["mount_side"] = mount["side"]
        doc["wheelchair"] = wc
        tag.append("mount")
    text = yaml.safe_dump(doc, sort_keys=True)
    h = hashlib.sha256(text.encode()).hexdigest()[:12]
    path = variant_dir() / f"{scene}__{'_'.join(tag) or 'same'}_{h}.yaml"
    if not path.exists():
        tmp = path.with_suffix(f".tmp{os.getpid()}")
        tmp.write_text(f"# generated by planner/feasibility/goalset.py: {scene} with {', '.join(tag)}\n" + text)
        os.replace(tmp, path)
    return str(path)


def _variant_scene(where, entry, scene, adl, user_size, mount) -> str | None:
    if not user_size and not mount:
        return None
    base = scene or (ADL_CATALOG[adl].scene if adl else "default")
    if base not in list_scenes():
        raise _fail(where, entry, "scene", f"body-size and mount variants need a shipped scene name, got {base!r}",
                    f"use one of {list(list_scenes())}")
    return variant_scene_file(base, user_size, mount)

