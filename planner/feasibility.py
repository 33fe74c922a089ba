"""Batch feasibility: goal sets -> one verdict, reason code and cause per goal (docs/FEASIBILITY.md).

A goal set (YAML or JSON, or the service's ``{"goals": [...]}``) expands to *jobs*: one plan
request each (DESIGN.md goal document + seed), with the body size and mount variants folded into a
generated scene file that ``extends`` the goal's scene (so every variant goes through the planner's
ordinary request path, in this process, in a worker, or in a service on the same machine).

Two modes per job:

- ``plan`` (default): the full pipeline (``Planner.plan``): IK, OMPL path, TOPP-RA under torque
  limits, 250 Hz setpoints, verification. The verdict is the planner's own: ``reason`` is its error
  code, ``detail`` its message, with the cause pulled out into fields (``bodies``, ``joint``,
  ``torque_nm`` / ``limit_nm`` / ``excess_nm``, ``out_of_reach_m``).
- ``reach``: IK + collision + static gravity torque at the goal only (no path): about 2 ms a
  goal (15x faster than planning a grid, most of whose unreachable poses fail fast anyway; 30-50x
  for reachable poses), for position grids and mount sweeps. A ``reach`` ok means "a collision-free, torque-feasible goal
  configuration exists", not "a path exists".

Determinism: every job's seed is fixed by the file (default 1), independent of worker count and
order; results come back in goal order. Resumable: each finished job is appended (and flushed) to a
JSONL journal keyed by a hash of the job; a rerun with the same journal skips those jobs.
"""

from __future__ import annotations

import csv
import hashlib
import io
import itertools
import json
import math
import os
import re
import tempfile
import time
from concurrent.futures import FIRST_COMPLETED, ProcessPoolExecutor, wait
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable, Iterable

import numpy as np
import yaml

from .wire import jsonable
from .errors import AdlMotionError, InvalidInput

DEFAULT_SEED = 1
MODES = ("plan", "reach")
JOURNAL_VERSION = 1
# Keys of one goal entry (a DESIGN.md goal document plus the goal-set extensions).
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
    request: dict  # the plan request (DESIGN.md goal document + seed); "scene" may be a variant file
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
    from .adl_catalog import ADL_TASKS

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
    from .poses import Pose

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
    from service.protocol import PlanRequest, validate

    from .adl_catalog import ADL_CATALOG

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
        tmp.write_text(f"# generated by planner/feasibility.py: {scene} with {', '.join(tag)}\n" + text)
        os.replace(tmp, path)
    return str(path)


def _variant_scene(where, entry, scene, adl, user_size, mount) -> str | None:
    if not user_size and not mount:
        return None
    from collision_models.loader import list_scenes

    from .adl_catalog import ADL_CATALOG

    base = scene or (ADL_CATALOG[adl].scene if adl else "default")
    if base not in list_scenes():
        raise _fail(where, entry, "scene", f"body-size and mount variants need a shipped scene name, got {base!r}",
                    f"use one of {list(list_scenes())}")
    return variant_scene_file(base, user_size, mount)


# ---------------------------------------------------------------------------------------------
# judging one goal
# ---------------------------------------------------------------------------------------------

_RE_TORQUE = (
    re.compile(r"joint(\d) needs ([\d.]+) N m, limit ([\d.]+) N m"),
    re.compile(r"needs ([\d.]+) N m at joint(\d) \(allowed ([\d.]+) N m"),
)
_RE_PAIR = re.compile(r"([A-Za-z0-9_]+) - ([A-Za-z0-9_]+) \((-?\d+) mm clearance\)")
_RE_REACH = re.compile(r"([\d.]+) mm (beyond the arm's reach|too close to the shoulder)")


def explain(error: dict) -> dict:
    """Fields naming the cause, from a planner error document (``{"code", "message", "detail"?}``)."""
    code, msg = error.get("code", "error"), error.get("message", "")
    out: dict = {}
    detail = error.get("detail") or {}
    if code == "torque_limit":
        m = _RE_TORQUE[0].search(msg)
        if m:
            j, need, lim = int(m.group(1)), float(m.group(2)), float(m.group(3))
        else:
            m = _RE_TORQUE[1].search(msg)
            j, need, lim = (int(m.group(2)), float(m.group(1)), float(m.group(3))) if m else (detail.get("joint"), None, None)
        if j is not None:
            out["joint"] = f"joint{j}"
        if need is not None:
            out.update(torque_nm=need, limit_nm=lim, excess_nm=round(need - lim, 3), excess_pct=round(100 * (need - lim) / lim, 1))
    elif code in ("collision", "start_in_collision"):
        pairs = _RE_PAIR.findall(msg)
        if pairs:
            out["bodies"] = sorted({tuple(sorted((a, b))) for a, b, _ in pairs})
            out["clearance_mm"] = min(int(c) for _, _, c in pairs)
        elif detail.get("pairs"):
            out["bodies"] = [p.split(" (")[0].split(" - ") for p in detail["pairs"]]
    elif code == "unreachable":
        m = _RE_REACH.search(msg)
        if m:
            out["out_of_reach_m"] = round(float(m.group(1)) / 1000.0, 4)
            out["reach_side"] = "too far" if m.group(2).startswith("beyond") else "too close"
    elif code == "payload_limit":
        for k in ("payload_kg", "rated_kg", "excess_kg"):
            if k in detail:
                out[k] = detail[k]
    if error.get("segment"):
        out["segment"] = error["segment"]
    return out


def _payload_detail(payload: float, tool: float, rated: float) -> dict:
    total = payload + tool
    return {"feasible": False, "reason": "payload_limit",
            "detail": f"payload {payload:g} kg plus the {tool:g} kg tool is {total:g} kg at the flange, over the xArm6's "
                      f"rated {rated:g} kg by {total - rated:.3g} kg; lighten the object or use a stronger arm",
            "payload_kg": payload, "tool_kg": tool, "rated_kg": rated, "excess_kg": round(total - rated, 4)}


def evaluate(planner, job: Job) -> dict:
    """The verdict of one job with this process's ``Planner`` (never raises for a goal's content)."""
    t0 = time.perf_counter()
    base = job.result_meta()
    if job.kind == "adl":
        from .adl_catalog import get_task

        task = get_task(job.meta["adl"])
        base.update(table1_no=task.table1_no, paper_verdict=task.paper_verdict)
    try:
        payload = float(job.request.get("payload_kg") or 0.0)
        rated, tool = planner.robot.rated_payload_kg, planner.robot.tool.mass
        if payload + tool > rated + 1e-9:  # the rating is the load at the flange, tool included
            out = _payload_detail(payload, tool, rated)
        elif job.mode == "reach":
            out = _evaluate_reach(planner, job)
        else:
            out = _evaluate_plan(planner, job)
    except AdlMotionError as e:
        err = e.to_dict()["error"]
        # A goal beyond a joint limit is refused as input by the planner: that is this goal's verdict.
        out = {"feasible": False, "reason": err["code"], "detail": err["message"], **explain(err)}
        if err["code"] not in ("joint_limits",):
            out["error"] = err
    except Exception as e:  # noqa: BLE001 - a planner fault is reported for this goal, the batch goes on
        out = {"feasible": False, "reason": "internal_error", "detail": f"{type(e).__name__}: {e} (a planner bug; report it)"}
    res = {**base, **out}
    if job.kind == "adl" and not job.request.get("payload_kg") and "user_size" not in job.meta and "mount" not in job.meta:
        res["agrees_with_paper"] = res["feasible"] == (res["paper_verdict"] == "achieved")
    res["ms"] = round((time.perf_counter() - t0) * 1000, 1)
    return res


def _evaluate_plan(planner, job: Job) -> dict:
    res = planner.plan(dict(job.request))
    if not res.ok:
        err = res.error or {"code": "error", "message": "planning failed"}
        out = {"feasible": False, "reason": err["code"], "detail": err.get("message", ""), **explain(err)}
        if err["code"] == "payload_limit":  # e.g. an ADL's own object (hold_heavy): the planner's figures
            d = err.get("detail") or {}
            out.update(_payload_detail(float(d.get("payload_kg", job.request.get("payload_kg") or 0.0)),
                                       float(d.get("tool_kg", planner.robot.tool.mass)),
                                       float(d.get("rated_kg", planner.robot.rated_payload_kg))))
        return out
    s = res.summary()
    lim = np.asarray(planner.robot.limits.torque)
    peak = np.asarray(s["peak_torque_nm"])
    j = int(np.argmax(peak / lim))
    return {"feasible": True, "reason": "ok",
            "detail": f"planned and verified: {s['duration_s']:.2f} s, {s['n_setpoints']} setpoints; peak torque joint{j + 1} "
                      f"{peak[j]:.1f} of {lim[j]:.0f} N m; min clearance {1000 * (s['min_clearance_m'] or 0):.0f} mm",
            "plan_id": res.plan_id, "duration_s": s["duration_s"], "peak_torque_nm": s["peak_torque_nm"],
            "energy_j": s["energy_j"], "min_clearance_m": s["min_clearance_m"], "goal_error_m": s["goal_error_m"],
            "planning_ms": s["timing_ms"].get("total")}


_DYN: dict = {}


def _dynamics(robot, payload: float):
    from .dynamics import Dynamics

    key = (id(robot), round(payload, 6))
    if key not in _DYN:
        _DYN[key] = Dynamics(robot, payload)
    return _DYN[key]


def _evaluate_reach(planner, job: Job) -> dict:
    """IK + collision + static torque at the goal (no path)."""
    from service.protocol import PlanRequest, validate

    from .api import HOME
    from .goals import rank_configurations, resolve_pose
    from .pipeline import pose_goal_base
    from .poses import Pose

    req = validate(PlanRequest, dict(job.request))
    payload = float(req.payload_kg or 0.0)
    start = planner.joints_within_limits(req.start, "start") if req.start is not None else np.array(HOME)
    if req.adl is not None:
        from .adl_catalog import compile_task, get_task

        task = get_task(req.adl)
        pipe = planner.pipeline(req.scene or task.scene)
        goals = compile_task(task, pipe.checker.scene, planner.kin.tcp(start), payload_override=req.payload_kg)
        checks = [(g.label, pipe.checker_for(g.attached, g.allow), g.tcp_pose, None, g.payload_kg) for g in goals if g.tcp_pose is not None]
    else:
        pipe = planner.pipeline(req.scene)
        if req.joints is not None:
            checks = [("joint goal", pipe.checker, None, planner.joints_within_limits(req.joints, "joints"), payload)]
        else:
            T = pose_goal_base(pipe.checker.scene, Pose.from_dict(req.pose.model_dump(exclude_none=True), "pose"), req.frame or "base")
            checks = [("pose goal", pipe.checker, T, None, payload)]
    lim = np.asarray(planner.robot.limits.torque)
    worst_ratio, worst = 0.0, None
    from .errors import Infeasible

    for label, checker, T, q, pl in checks:
        try:
            cands = resolve_pose(planner.iksolver, checker, T, start, label) if T is not None else rank_configurations(checker, [q], start, label)
        except Infeasible as e:
            err = e.to_dict()["error"]
            err["segment"] = label
            return {"feasible": False, "reason": err["code"], "detail": err["message"], **explain(err)}
        dyn = _dynamics(planner.robot, pl)
        best, best_ratio = None, math.inf
        for c in cands.configurations:
            g = np.abs(dyn.gravity(c))
            r = float(np.max(g / lim))
            if r < best_ratio:
                best, best_ratio = (c, g), r
        if best_ratio > 1.0:
            c, g = best
            j = int(np.argmax(g / lim))
            return {"feasible": False, "reason": "torque_limit", "segment": label, "joint": f"joint{j + 1}",
                    "torque_nm": round(float(g[j]), 3), "limit_nm": float(lim[j]), "excess_nm": round(float(g[j] - lim[j]), 3),
                    "excess_pct": round(100 * float(g[j] - lim[j]) / lim[j], 1),
                    "detail": f"{label}: holding {pl:g} kg still needs {g[j]:.1f} N m at joint{j + 1} in the best of "
                              f"{len(cands.configurations)} collision-free goal configurations, {g[j] - lim[j]:.1f} N m over its {lim[j]:.0f} N m limit"}
        if best_ratio > worst_ratio:
            worst_ratio, worst = best_ratio, best
        start = cands.best
    return {"feasible": True, "reason": "ok",
            "detail": f"{len(checks)} goal pose(s) reachable collision-free; static torque at most {100 * worst_ratio:.0f}% of a joint's limit "
                      "(reach mode: no path planned)",
            "goal_joints": [round(float(v), 5) for v in start], "static_torque_ratio": round(worst_ratio, 4)}


# ---------------------------------------------------------------------------------------------
# running a batch
# ---------------------------------------------------------------------------------------------

class Journal:
    """Append-only JSONL of finished jobs: ``{"key", "id", "result"}`` per line, flushed and fsynced."""

    def __init__(self, path: str | Path):
        self.path = Path(path)
        self.done: dict[str, dict] = {}
        if self.path.exists():
            for line in self.path.read_text().splitlines():
                try:
                    rec = json.loads(line)
                except ValueError:
                    continue  # a line cut by the interruption: that job is redone
                if isinstance(rec, dict) and "key" in rec and "result" in rec:
                    self.done[rec["key"]] = rec["result"]
        self.path.parent.mkdir(parents=True, exist_ok=True)
        torn = self.path.exists() and self.path.stat().st_size > 0 and not self.path.read_bytes().endswith(b"\n")
        self._f = open(self.path, "a", encoding="utf-8")
        if torn:  # end the line an interruption cut off, so the next record starts clean
            self._f.write("\n")
        if self.path.stat().st_size == 0:
            self._write({"journal": "adl-motion feasibility", "version": JOURNAL_VERSION})

    def _write(self, rec: dict) -> None:
        self._f.write(json.dumps(rec, allow_nan=False, separators=(",", ":"), default=_json_default) + "\n")
        self._f.flush()
        os.fsync(self._f.fileno())

    def add(self, job: Job, result: dict) -> None:
        self.done[job.key] = result
        self._write({"key": job.key, "id": job.id, "result": result})

    def close(self) -> None:
        self._f.close()


def _json_default(o):
    if isinstance(o, np.generic):
        return o.item()
    if isinstance(o, np.ndarray):
        return o.tolist()
    if isinstance(o, tuple):
        return list(o)
    raise TypeError(type(o).__name__)


_WORKER_PLANNER = None


def _worker_init() -> None:
    global _WORKER_PLANNER
    from .api import Planner

    _WORKER_PLANNER = Planner()


def _worker_eval(job_doc: dict) -> dict:
    return jsonable(evaluate(_WORKER_PLANNER, Job.from_dict(job_doc)))


def _worker_eval_many(job_docs: list[dict]) -> list[dict]:
    return [_worker_eval(d) for d in job_docs]


def _chunks(todo: list[Job], workers: int) -> list[list[Job]]:
    """Plan-mode jobs one by one; runs of cheap reach-mode jobs in chunks (IPC would dominate)."""
    out: list[list[Job]] = []
    n_reach = sum(j.mode == "reach" for j in todo)
    size = max(1, min(64, n_reach // (8 * workers)))
    for j in todo:
        if j.mode == "reach" and out and out[-1][0].mode == "reach" and len(out[-1]) < size:
            out[-1].append(j)
        else:
            out.append([j])
    return out


def run_feasibility(goals_doc: "dict | str | Path | None" = None, workers: int = 1, *, seed: int | None = None,
                    mode: str | None = None,
                    journal: "str | Path | None" = None, progress: bool = False, planner=None,
                    on_result: Callable[[dict], None] | None = None, service: "Iterable[str] | None" = None,
                    service_options: dict | None = None, pool: "FeasibilityPool | None" = None) -> dict:
    """Judge every goal of a goal set; the DESIGN.md reply ``{"ok", "results", "summary"}``.

    ``goals_doc``: a document (the goal-set schema, or the service's ``{"goals": [...]}``), a file
    path, or None for the eleven Table 1 ADLs. ``workers`` > 1 uses a process pool (one Planner per
    worker, built once). ``journal``: JSONL file; finished goals found there are not redone.
    ``planner``: reuse this Planner in-process (``Planner.feasibility``). ``service``: zenoh
    endpoints of ``adl-motion serve`` instances to fan the goals out to (clients/feasibility_fanout.py);
    ``service_options``: ``fan_out``'s options, e.g. ``routers=[endpoint]`` / ``config_file=path``
    (discover the instances through a zenoh router or session instead), ``timeout_s``, ``slots``.
    ``on_result(result)`` is called as each goal finishes (in completion order).
    """
    if not isinstance(workers, int) or workers < 1:
        raise InvalidInput(f"--workers must be an integer >= 1, got {workers!r}", field="workers")
    gs = load_goal_set(goals_doc, seed, mode)
    t0 = time.perf_counter()
    jr = Journal(journal) if journal else None
    results: dict[str, dict] = {}
    todo: list[Job] = []
    for job in gs.jobs:
        if jr is not None and job.key in jr.done:
            results[job.key] = jr.done[job.key]
        else:
            todo.append(job)
    resumed = len(results)

    bar = _Progress(len(gs.jobs), resumed, progress)

    def finish(job: Job, res: dict) -> None:
        res = jsonable(res)
        results[job.key] = res
        if jr is not None:
            jr.add(job, res)
        bar.advance(res)
        if on_result is not None:
            on_result(res)

    fanout_stats = None
    service = list(service or [])
    service_options = dict(service_options or {})
    sources = service + list(service_options.get("routers") or []) + (
        [str(service_options["config_file"])] if service_options.get("config_file") else [])
    try:
        if sources:
            from clients.feasibility_fanout import fan_out

            fanout_stats = fan_out(service, todo, finish, **service_options)
        elif pool is not None and todo:
            _run_pool(todo, pool.workers, finish, pool)
            workers = pool.workers
        elif workers == 1 or len(todo) <= 1:
            if todo and planner is None:
                from .api import Planner

                planner = Planner()
            for job in todo:
                finish(job, evaluate(planner, job))
        else:
            _run_pool(todo, workers, finish)
    finally:
        bar.close()
        if jr is not None:
            jr.close()
    ordered = [results[j.key] for j in gs.jobs]
    elapsed = time.perf_counter() - t0
    summary = summarize(ordered)
    summary.update(name=gs.name, source=gs.source, seed=gs.seed, workers=workers, resumed=resumed,
                   computed=len(todo), elapsed_s=round(elapsed, 3),
                   goals_per_s=round(len(todo) / elapsed, 3) if elapsed > 0 and todo else None)
    if sources:
        summary["service"] = sources
        if fanout_stats:
            summary["fanout"] = fanout_stats
    if journal:
        summary["journal"] = str(journal)
    return {"ok": True, "results": ordered, "summary": summary}


class FeasibilityPool:
    """A reusable pool of ``workers`` processes, each with its Planner built once (``with`` block).

    ``run_feasibility(..., pool=p)`` uses it instead of starting workers per call (mount sweeps,
    benchmarks); ``warm()`` starts every worker and builds its Planner before the first batch.
    """

    def __init__(self, workers: int):
        import multiprocessing as mp

        self.workers = workers
        self.executor = ProcessPoolExecutor(max_workers=workers, mp_context=mp.get_context("spawn"), initializer=_worker_init)

    def warm(self) -> "FeasibilityPool":
        job = Job("warm", "joints", "reach", {"joints": [0.0, -0.5, -1.0, 0.0, 1.5, 0.0], "seed": 1}).to_dict()
        for f in [self.executor.submit(_worker_eval, job) for _ in range(2 * self.workers)]:
            f.result()
        return self

    def close(self) -> None:
        self.executor.shutdown(wait=True, cancel_futures=True)

    def __enter__(self) -> "FeasibilityPool":
        return self

    def __exit__(self, *exc) -> None:
        self.close()


def _run_pool(todo: list[Job], workers: int, finish, pool: FeasibilityPool | None = None) -> None:
    import contextlib
    import multiprocessing as mp

    by_key = {j.key: j for j in todo}
    if pool is not None:
        workers = pool.workers
        ctx = contextlib.nullcontext(pool.executor)
    else:
        ctx = ProcessPoolExecutor(max_workers=min(workers, len(todo)), mp_context=mp.get_context("spawn"),
                                  initializer=_worker_init)
    with ctx as ex:
        pending = {}
        it = iter(_chunks(todo, workers))

        def submit(chunk):
            pending[ex.submit(_worker_eval_many, [j.to_dict() for j in chunk])] = [j.key for j in chunk]

        # Keep a bounded window in flight so an interruption loses little queued work.
        for chunk in itertools.islice(it, 2 * workers):
            submit(chunk)
        try:
            while pending:
                done, _ = wait(pending, return_when=FIRST_COMPLETED)
                for f in done:
                    keys = pending.pop(f)
                    for key, res in zip(keys, f.result()):
                        finish(by_key[key], res)
                    nxt = next(it, None)
                    if nxt is not None:
                        submit(nxt)
        except BaseException:
            for f in pending:
                f.cancel()
            raise


def summarize(results: list[dict]) -> dict:
    by_reason: dict[str, int] = {}
    for r in results:
        by_reason[r["reason"]] = by_reason.get(r["reason"], 0) + 1
    adl = [r for r in results if r.get("kind") == "adl"]
    out = {"n": len(results), "feasible": sum(r["feasible"] for r in results),
           "infeasible": sum(not r["feasible"] for r in results), "by_reason": dict(sorted(by_reason.items()))}
    if adl:
        out["adl"] = {"n": len(adl), "feasible": sum(r["feasible"] for r in adl),
                      "paper_achieved": sum(r.get("paper_verdict") == "achieved" for r in adl),
                      "agree_with_paper": sum(bool(r.get("agrees_with_paper")) for r in adl),
                      "feasible_ids": [r["id"] for r in adl if r["feasible"]]}
    return out


class _Progress:
    def __init__(self, total: int, done: int, enabled: bool):
        self.p = self.lines = None
        if not enabled:
            return
        from rich.console import Console
        from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeElapsedColumn, TimeRemainingColumn

        console = Console(stderr=True)
        if not console.is_terminal:  # piped or CI: a line per goal with elapsed time instead of a bar
            self.lines = (console, time.monotonic(), done, total)
            return
        self.p = Progress(TextColumn("feasibility"), BarColumn(bar_width=16), MofNCompleteColumn(), TextColumn("{task.fields[last]}"),
                          TimeElapsedColumn(), TimeRemainingColumn(), console=console, transient=False)
        self.p.start()
        self.task = self.p.add_task("goals", total=total, completed=done, last="")

    def advance(self, res: dict) -> None:
        if self.lines is not None:
            console, t0, done, total = self.lines
            self.lines = (console, t0, done + 1, total)
            mark = "ok" if res["feasible"] else res["reason"]
            console.print(f"feasibility {done + 1}/{total} {res['id'][:40]}: {mark} ({time.monotonic() - t0:.0f} s)",
                          highlight=False, markup=False)
        if self.p is not None:
            mark = "ok" if res["feasible"] else res["reason"]
            self.p.update(self.task, advance=1, last=f"{res['id'][:20]}: {mark[:14]}")  # the line fits 80 columns

    def close(self) -> None:
        if self.p is not None:
            self.p.stop()


# ---------------------------------------------------------------------------------------------
# outputs
# ---------------------------------------------------------------------------------------------

CSV_COLUMNS = ("id", "kind", "mode", "feasible", "reason", "detail", "adl", "paper_verdict", "agrees_with_paper",
               "payload_kg", "user_size", "mount", "segment", "joint", "torque_nm", "limit_nm", "excess_nm", "bodies",
               "out_of_reach_m", "duration_s", "energy_j", "min_clearance_m", "peak_torque_nm", "ms")


def to_csv(doc: dict) -> str:
    buf = io.StringIO()
    w = csv.writer(buf, lineterminator="\n")
    w.writerow(CSV_COLUMNS)
    for r in doc["results"]:
        row = []
        for c in CSV_COLUMNS:
            v = r.get(c)
            if isinstance(v, list):
                v = ";".join("-".join(x) if isinstance(x, list) else (f"{x:.3f}" if isinstance(x, float) else str(x)) for x in v)
            row.append("" if v is None else v)
        w.writerow(row)
    return buf.getvalue()


def render_table(doc: dict, console) -> None:
    from rich.markup import escape
    from rich.table import Table

    t = Table(title=f"feasibility: {doc['summary'].get('name', '')}", show_lines=False)
    for c in ("goal", "verdict", "reason", "paper", "detail"):
        t.add_column(c, overflow="fold")
    for r in doc["results"]:
        verdict = "[green]feasible[/]" if r["feasible"] else "[red]infeasible[/]"
        paper = ""
        if r.get("paper_verdict"):
            paper = r["paper_verdict"] + (" [yellow](differs)[/]" if r.get("agrees_with_paper") is False else "")
        t.add_row(escape(r["id"]), verdict, r["reason"], paper, escape(str(r.get("detail", ""))[:220]))
    console.print(t)
    s = doc["summary"]
    line = f"{s['feasible']}/{s['n']} feasible; by reason {s['by_reason']}"
    if "adl" in s:
        line += f"; agrees with the paper on {s['adl']['agree_with_paper']}/{s['adl']['n']} ADLs"
    line += f"; {s['computed']} computed, {s['resumed']} from the journal, {s['elapsed_s']:.1f} s"
    console.print(line)
    fo = s.get("fanout")
    if fo:
        line = f"answered by {fo.get('answered_by', {})} via {fo.get('sources', [])}; {fo.get('retried', 0)} retried"
        for k in ("dead", "joined_late", "unreachable"):
            if fo.get(k):
                line += f"; {k.replace('_', ' ')} {fo[k]}"
        console.print(escape(line))


__all__ = ["FeasibilityPool", "Job", "GoalSet", "load_goal_set", "default_goal_document", "evaluate", "explain", "run_feasibility",
           "summarize", "to_csv", "render_table", "Journal", "variant_scene_file", "MODES"]
