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
import tempfile
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import yaml

from core.errors import AdlMotionError, InvalidInput


DEFAULT_SEED = 1
MODES = ("plan", "reach")
# Keys of one goal entry (a plan-request goal document plus the goal-set extensions).
_PLAN_KEYS = ("payload_kg", "scene", "start", "seed", "planner", "time_budget_s")
_GOAL_KEYS = {"id", "adl", "pose", "frame", "joints", "grid", "mode", "user_size", "mount", *_PLAN_KEYS}
_TOP_KEYS = {"version", "name", "description", "seed", "mode", "defaults", "sweep", "mounts", "goals"}
_VARIANT_KEYS = ("payload_kg", "user_size", "mount")  # may be lists: each value is one variant
_GRID_KEYS = {"frame", "x", "y", "z", "orientations", "rpy", "quaternion_wxyz"}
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
    from ..adl_catalog import ADL_TASKS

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


def _expand(doc: Any, where: str, seed_override: int | None) -> GoalSet:
    if not isinstance(doc, dict):
        raise _fail(where, None, "<top>", f"expected a mapping, got {type(doc).__name__}", "write `goals: [...]` (docs/FEASIBILITY.md)")
    unknown = sorted(set(doc) - _TOP_KEYS)
    if unknown:
        raise _fail(where, None, unknown[0], "unknown key", f"use only {sorted(_TOP_KEYS)}")
    seed = doc.get("seed", DEFAULT_SEED) if seed_override is None else seed_override
    if not isinstance(seed, int) or isinstance(seed, bool) or not 0 <= seed < 2**32:
        raise _fail(where, None, "seed", f"must be an integer in [0, 2^32), got {seed!r}", "give e.g. seed: 1")
    mode = doc.get("mode", None)
    if mode is not None and mode not in MODES:
        raise _fail(where, None, "mode", f"unknown mode {mode!r}", f"use one of {list(MODES)}")
    mounts = doc.get("mounts") or {}
    if not isinstance(mounts, dict):
        raise _fail(where, None, "mounts", "expected a mapping name -> {position, rpy}", "see docs/FEASIBILITY.md")
    for name, m in mounts.items():
        _check_mount(where, None, f"mounts.{name}", m)
    defaults = doc.get("defaults") or {}
    sweep = doc.get("sweep") or {}
    for key, block in (("defaults", defaults), ("sweep", sweep)):
        if not isinstance(block, dict):
            raise _fail(where, None, key, "expected a mapping", "see docs/FEASIBILITY.md")
    bad = sorted(set(defaults) - (_GOAL_KEYS - {"id", "adl", "pose", "joints", "grid"}))
    if bad:
        raise _fail(where, None, f"defaults.{bad[0]}", "not a default", "give only payload_kg, user_size, mount, scene, frame, mode, start, seed, planner, time_budget_s")
    bad = sorted(set(sweep) - set(_VARIANT_KEYS))
    if bad:
        raise _fail(where, None, f"sweep.{bad[0]}", "cannot be swept", f"sweep only {list(_VARIANT_KEYS)}")
    for k, v in sweep.items():
        if not isinstance(v, list) or not v:
            raise _fail(where, None, f"sweep.{k}", "expected a non-empty list", f"write `{k}: [a, b, ...]`")
    goals = doc.get("goals")
    if goals is None:
        goals = default_goal_document()["goals"]
    if not isinstance(goals, list) or not goals:
        raise _fail(where, None, "goals", "expected a non-empty list", "write `goals: [{id: a, adl: table_pick}, ...]`")

    jobs: list[Job] = []
    seen: dict[str, str] = {}
    for i, g in enumerate(goals):
        entry = f"goals[{i}]"
        if not isinstance(g, dict):
            raise _fail(where, entry, "<entry>", f"expected a mapping, got {g!r}", "give {id, adl|pose|joints|grid, ...}")
        if "id" in g:
            entry = f"goals[{i}] (id {g['id']!r})"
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


def _check_mount(where, entry, fld, m):
    from core.poses import Pose

    if m in (None, "default"):
        return
    if not isinstance(m, dict) or "position" not in m or set(m) - {"id", "position", "rpy", "side"}:
        raise _fail(where, entry, fld, f"bad mount {m!r}", "give {position: [x, y, z], rpy: [r, p, y]} (xArm base in the wheelchair frame, m, rad) or a name from `mounts`")
    try:
        Pose.from_dict({"position": m["position"], "rpy": m.get("rpy", [0.0, 0.0, 0.0])}, field=fld)
    except AdlMotionError as e:
        raise _fail(where, entry, fld, e.message, "give position [x, y, z] in metres and rpy [r, p, y] in radians") from None
    if m.get("side", "right") not in ("left", "right"):
        raise _fail(where, entry, f"{fld}.side", f"got {m.get('side')!r}", "write left or right")


def _as_list(v) -> list:
    return v if isinstance(v, list) else [v]


def _expand_goal(where, entry, index, g, mounts, seed, top_mode) -> list[Job]:
    from core.requests import PlanRequest, validate

    from ..adl_catalog import ADL_CATALOG

    unknown = sorted(set(g) - _GOAL_KEYS)
    if unknown:
        raise _fail(where, entry, unknown[0], "unknown key", f"use only {sorted(_GOAL_KEYS)}")
    given = [k for k in ("adl", "pose", "joints", "grid") if k in g]
    if len(given) != 1:
        raise _fail(where, entry, "<goal>", f"give exactly one of adl, pose, joints, grid (got {given or 'none'})",
                    "see docs/FEASIBILITY.md")
    kind = given[0]
    gid = g.get("id", f"goal{index}" if kind != "adl" else g["adl"])
    if not isinstance(gid, str) or not gid or len(gid) > 160:
        raise _fail(where, entry, "id", f"must be a non-empty string, got {gid!r}", "give a short unique name")
    mode = g.get("mode", top_mode or ("reach" if kind == "grid" else "plan"))
    if mode not in MODES:
        raise _fail(where, entry, "mode", f"unknown mode {mode!r}", f"use one of {list(MODES)}")
    if kind == "adl" and g["adl"] not in ADL_CATALOG:
        raise _fail(where, entry, "adl", f"unknown ADL {g['adl']!r}", f"use one of {list(ADL_CATALOG)}")
    if "frame" in g and kind not in ("pose", "grid"):
        g = {k: v for k, v in g.items() if k != "frame"}  # a default frame applies to poses only
    # Variants: each list-valued variant key multiplies the goal.
    axes = []
    for k in _VARIANT_KEYS:
        if k in g:
            vals = _as_list(g[k])
            if not vals:
                raise _fail(where, entry, k, "empty list", "give at least one value")
            axes.append((k, vals))
    for k, vals in axes:
        for j, v in enumerate(vals):
            fld = k if len(vals) == 1 else f"{k}[{j}]"
            if k == "payload_kg" and (not isinstance(v, (int, float)) or isinstance(v, bool) or not math.isfinite(v) or v < 0):
                raise _fail(where, entry, fld, f"must be a number >= 0 (kg), got {v!r}", "give the payload in kg")
            if k == "user_size":
                from collision_models.builders import anthropometry

                if not isinstance(v, str):
                    raise _fail(where, entry, fld, f"must be a size name, got {v!r}", "give p05, p50 or p95 (or p05_female, p50_female, p50_male, p95_male)")
                try:
                    anthropometry(v)
                except AdlMotionError as e:
                    raise _fail(where, entry, fld, e.message, "use a size from collision_models/bodies/anthropometry.yaml") from None
            if k == "mount":
                if isinstance(v, str) and v != "default" and v not in mounts:
                    raise _fail(where, entry, fld, f"unknown mount {v!r}", f"name one of {sorted(mounts) + ['default']} or give {{position, rpy}}")
                if not isinstance(v, str):
                    _check_mount(where, entry, fld, v)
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


def _axis(where, entry, name, spec) -> np.ndarray:
    """[start, stop, num] or {start, stop, num|step} or a single value or {values: [...]}."""
    try:
        if isinstance(spec, (int, float)) and not isinstance(spec, bool):
            return np.array([float(spec)])
        if isinstance(spec, dict):
            if "values" in spec:
                return np.array([float(v) for v in spec["values"]])
            a, b = float(spec["start"]), float(spec["stop"])
            if "num" in spec:
                n = int(spec["num"])
            else:
                n = int(round(abs(b - a) / float(spec["step"]))) + 1
            spec = [a, b, n]
        if isinstance(spec, list) and len(spec) == 3:
            a, b, n = float(spec[0]), float(spec[1]), spec[2]
            if not isinstance(n, int) or isinstance(n, bool) or not 1 <= n <= 1000:
                raise ValueError("num must be an integer in [1, 1000]")
            if not (math.isfinite(a) and math.isfinite(b)):
                raise ValueError("start and stop must be finite")
            return np.linspace(a, b, n)
    except (KeyError, TypeError, ValueError) as e:
        raise _fail(where, entry, f"grid.{name}", f"bad axis {spec!r} ({e})",
                    "give [start, stop, num], {start, stop, step} or {values: [...]} in metres") from None
    raise _fail(where, entry, f"grid.{name}", f"bad axis {spec!r}", "give [start, stop, num], {start, stop, step} or {values: [...]} in metres")


def _grid_targets(where, entry, grid) -> list[tuple[str, dict]]:
    if not isinstance(grid, dict):
        raise _fail(where, entry, "grid", "expected a mapping {x, y, z, orientations, frame}", "see docs/FEASIBILITY.md")
    bad = sorted(set(grid) - _GRID_KEYS)
    if bad:
        raise _fail(where, entry, f"grid.{bad[0]}", "unknown key", f"use only {sorted(_GRID_KEYS)}")
    for k in ("x", "y", "z"):
        if k not in grid:
            raise _fail(where, entry, f"grid.{k}", "missing axis", "give [start, stop, num]")
    xs, ys, zs = (_axis(where, entry, k, grid[k]) for k in ("x", "y", "z"))
    if len(xs) * len(ys) * len(zs) > 100_000:
        raise _fail(where, entry, "grid", f"{len(xs) * len(ys) * len(zs)} positions", "keep a grid under 100000 positions")
    if "orientations" in grid:
        oris = grid["orientations"]
        if not isinstance(oris, list) or not oris:
            raise _fail(where, entry, "grid.orientations", "expected a non-empty list", "give [{rpy: [r, p, y]}, ...]")
    elif "quaternion_wxyz" in grid:
        oris = [{"quaternion_wxyz": grid["quaternion_wxyz"]}]
    else:
        oris = [{"rpy": grid.get("rpy", TOOL_DOWN_RPY)}]
    frame = grid.get("frame", "wheelchair")
    if frame not in ("base", "wheelchair"):
        raise _fail(where, entry, "grid.frame", f"unknown frame {frame!r}", "use base or wheelchair")
    out = []
    for o_i, o in enumerate(oris):
        if not isinstance(o, dict) or len(set(o) & {"rpy", "quaternion_wxyz"}) != 1 or set(o) - {"rpy", "quaternion_wxyz"}:
            raise _fail(where, entry, f"grid.orientations[{o_i}]", f"bad orientation {o!r}", "give {rpy: [r, p, y]} or {quaternion_wxyz: [w, x, y, z]}")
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
    from collision_models.loader import list_scenes

    from ..adl_catalog import ADL_CATALOG

    base = scene or (ADL_CATALOG[adl].scene if adl else "default")
    if base not in list_scenes():
        raise _fail(where, entry, "scene", f"body-size and mount variants need a shipped scene name, got {base!r}",
                    f"use one of {list(list_scenes())}")
    return variant_scene_file(base, user_size, mount)

