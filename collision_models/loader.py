"""Scene files and documents -> validated ``SceneSpec`` (built once per name/file/size/mount and cached).

Inputs: a scene name (collision_models/scenes/NAME.yaml), a path to such a YAML file, a path to a
JSON file in the export format, or the export document itself (a dict; docs/API.md, "Scene
document"). Every problem is a SceneError naming the source, its frame, the field, the line and
the fix, never the content found there; a spec is returned only when fully valid.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from functools import lru_cache
from pathlib import Path

import numpy as np
import yaml
from pydantic import ValidationError

from core.errors import SceneError
from core.poses import Pose
from core.scene_document import ScenePoseDoc

from .arm import LINK_ORDER
from .builders import anthropometry, build_user, build_wheelchair, wheelchair_params
from .document import body_spec, read_scene_file, schema_error, validate_body, validate_document
from .geometry import body_axis, fcl_object, signed_distance
from .spec import SceneSpec, TargetSpec, Where

SCENES_DIR = Path(__file__).parent / "scenes"
OBJECTS_FILE = Path(__file__).parent / "bodies" / "objects.yaml"
SCENE_SUFFIXES = (".json", ".yaml", ".yml")
_SCENE_KEYS = {"name", "description", "adl", "extends", "wheelchair", "user", "mount", "bodies", "remove",
               "allowed_collisions", "targets"}
_TARGET_KEYS = {"name", "position", "landmark", "offset", "rpy", "adl", "paper_feasible", "allowed_bodies", "note"}
# A body counts as "inside the user" when it penetrates a user body by more than this.
INSIDE_USER_TOL_M = 1e-4
FRAME_WORDS = {"wheelchair": "x forward, y left, z up from the floor below the drive axle",
               "base": "the xArm6 base: z up along joint 1"}
INLINE_SOURCE = "request scene"


def list_scenes() -> tuple[str, ...]:
    return tuple(sorted(p.stem for p in SCENES_DIR.glob("*.yaml")))


def is_scene_path(scene: str) -> bool:
    """A scene string names a file (rather than a shipped scene) when it looks like one."""
    return scene.endswith(SCENE_SUFFIXES) or "/" in scene or "\\" in scene


def load_scene_spec(scene: "str | Path | dict" = "default", user_size: str | None = None,
                    mount: Pose | None = None) -> SceneSpec:
    """The validated spec of a scene name, file or document; ``user_size``/``mount`` override the file's."""
    if isinstance(scene, dict):
        return _from_document(scene, Where(INLINE_SOURCE), mount, "inline")
    path = _resolve(scene)
    mkey = None if mount is None else (tuple(mount.position), tuple(mount.quaternion_wxyz))
    return _load_cached(str(path), path.stat().st_mtime_ns, user_size, mkey)


def _resolve(scene) -> Path:
    if isinstance(scene, Path) or (isinstance(scene, str) and is_scene_path(scene)):
        p = Path(scene)
        if not p.is_file():
            raise SceneError(f"{p}: scene file not found; give an existing .json/.yaml path or one of {list(list_scenes())}",
                             file=str(p), field="scene")
        return p
    if not isinstance(scene, str) or not (SCENES_DIR / f"{scene}.yaml").is_file():
        raise SceneError(f"unknown scene {scene!r}; use one of {list(list_scenes())} or a path to a scene .json/.yaml file",
                         code="unknown_scene", field="scene")
    return SCENES_DIR / f"{scene}.yaml"


def contained_scene_path(scene: str, scenes_dir: "str | Path") -> Path:
    """The real path of a scene file inside ``scenes_dir`` (relative to it, or absolute), or a
    ``scene_path_refused`` error. Symlinks are resolved before the containment check, and a path
    outside the directory is refused without looking at it (so nothing can be probed)."""
    root = Path(scenes_dir).resolve()
    real = Path(root / scene).resolve()  # an absolute path stays itself; '..' and symlinks are resolved
    if not real.is_relative_to(root):
        raise SceneError("the service reads scene files inside its --scenes-dir only; give a path relative to it, "
                         "a shipped scene name or the scene document itself",
                         code="scene_path_refused", field="scene", reason="outside_scenes_dir")
    if real.suffix not in SCENE_SUFFIXES or not real.is_file():
        raise SceneError(f"no scene file {scene!r} in the service's scenes directory; give an existing "
                         f"{'/'.join(SCENE_SUFFIXES)} file there", code="scene_path_refused", field="scene",
                         reason="not_found")
    return real


@lru_cache(maxsize=64)
def _load_cached(path: str, _mtime: int, user_size, mkey) -> SceneSpec:
    mount = None if mkey is None else Pose(mkey[0], mkey[1])
    if path.endswith(".json"):
        data, where = read_scene_file(path)
        return _from_document(data, where, mount, Path(path).stem)
    return _load_yaml(path, user_size, mount)


@dataclass(frozen=True)
class _Origin:
    """Where an entry of a merged (``extends``) YAML scene was written: file and field path."""

    where: Where
    path: tuple


def _merged(path: str, seen: tuple[str, ...] = ()) -> tuple[dict, dict, Where]:
    """The scene document with its `extends` chain applied (parent first), and the origin of every
    body, allowed pair and target (``{"bodies": [...], "allowed_collisions": [...], "targets": [...]}``)."""
    doc, where = read_scene_file(path)
    where = Where(where.source, "wheelchair", where.lines)
    if not isinstance(doc, dict):
        raise where.err((), "expected a mapping at the top level", "write the scene as key: value pairs")
    unknown = sorted(set(doc) - _SCENE_KEYS, key=str)
    if unknown:
        raise where.unknown_key((), unknown[0], f"use only {sorted(_SCENE_KEYS)}")
    for k in ("bodies", "remove", "allowed_collisions", "targets"):
        if doc.get(k) is not None and not isinstance(doc[k], list):
            raise where.err((k,), "expected a list", f"write {k} as a YAML list")
    own = {k: [_Origin(where, (k, i)) for i in range(len(doc.get(k) or []))]
           for k in ("bodies", "allowed_collisions", "targets")}
    parent_name = doc.get("extends")
    if parent_name is None:
        return doc, own, where
    if not isinstance(parent_name, str) or parent_name in seen or not (SCENES_DIR / f"{parent_name}.yaml").is_file():
        raise where.err(("extends",), "not a shipped scene (or a cycle)",
                        f"name an existing scene, one of {list(list_scenes())}, without cycles")
    base, origins, _ = _merged(str(SCENES_DIR / f"{parent_name}.yaml"), seen + (parent_name,))
    out = dict(base)
    removed = set(x for x in (doc.get("remove") or []) if isinstance(x, str))
    keep = [i for i, b in enumerate(base.get("bodies") or []) if not (isinstance(b, dict) and b.get("name") in removed)]
    out["bodies"] = [base["bodies"][i] for i in keep] + list(doc.get("bodies") or [])
    origins = {**origins, "bodies": [origins["bodies"][i] for i in keep] + own["bodies"]}
    for k, v in doc.items():
        if k == "wheelchair":
            if not isinstance(v or {}, dict):
                raise where.err((k,), "expected a mapping", "give wheelchair parameters as key: value pairs")
            out[k] = {**(base.get(k) or {}), **(v or {})}
        elif k == "allowed_collisions":
            out[k] = list(base.get(k) or []) + list(v or [])
            origins[k] = origins[k] + own[k]
        elif k == "targets":
            out[k], origins[k] = v, own[k]
        elif k != "bodies":
            out[k] = v
    return out, origins, where


def _load_yaml(path: str, user_size: str | None, mount: Pose | None) -> SceneSpec:
    doc, origins, where = _merged(path)
    name = doc.get("name") or Path(path).stem
    wc = wheelchair_params(doc.get("wheelchair") or {}, source=where)
    user_doc = doc.get("user", {"size": "p50"})
    dims, size_name, margins = None, None, None
    if user_doc is not None:
        if not isinstance(user_doc, dict) or set(user_doc) - {"size"}:
            raise where.err(("user",), "not a user entry", "write `user: {size: p50}` (or `user: null` for no user)")
        size_name, dims, margins = anthropometry(user_size or user_doc.get("size", "p50"), source=where)
    bodies, default_mount = build_wheelchair(wc, dims)
    landmarks: dict = {}
    if dims is not None:
        ub, landmarks = build_user(wc, dims, margins)
        bodies = bodies + ub
    if doc.get("mount") is not None:
        default_mount = _pose(doc["mount"], where, ("mount",))
    env = [body_spec(validate_body(b, o.where, o.path)) for b, o in zip(doc.get("bodies") or [], origins["bodies"])]
    targets = tuple(_yaml_target(t, o, landmarks) for t, o in zip(doc.get("targets") or [], origins["targets"]))
    adl = doc.get("adl") or []
    if not (isinstance(adl, list) and all(isinstance(a, int) and not isinstance(a, bool) for a in adl)):
        raise where.err(("adl",), "expected a list of ADL numbers", "write adl: [1, 2] (Table 1 numbers)")
    pairs = tuple(_pair(pr, o) for pr, o in zip(doc.get("allowed_collisions") or [], origins["allowed_collisions"]))
    spec = SceneSpec(
        name=str(name), bodies=tuple(bodies) + tuple(env), mount=mount or default_mount, allowed=pairs, targets=targets,
        landmarks=tuple(sorted((k, tuple(float(x) for x in v)) for k, v in landmarks.items())),
        description=str(doc.get("description", "")), adl=tuple(adl), user_size=size_name, source=path,
    )
    n_built = len(bodies)
    body_origin = [None] * n_built + list(origins["bodies"])
    return _finish(spec, where, body_origin, origins["allowed_collisions"], origins["targets"])


def _pose(doc, where: Where, path: tuple) -> Pose:
    try:
        return ScenePoseDoc.model_validate(doc).pose
    except ValidationError as e:
        raise schema_error(where, e, path) from None


def _pair(pr, o: _Origin) -> tuple[str, str]:
    if not (isinstance(pr, list) and len(pr) == 2 and all(isinstance(x, str) for x in pr)):
        raise o.where.err(o.path, "not a pair of body names", "write each allowed pair as [body_a, body_b]")
    return pr[0], pr[1]


def _yaml_target(t, o: _Origin, landmarks: dict) -> TargetSpec:
    where, path = o.where, o.path
    fix = "give {name, position: [x,y,z] | landmark: NAME, rpy: [r,p,y]}"
    if not isinstance(t, dict) or not isinstance(t.get("name"), str) or "rpy" not in t or ("position" not in t and "landmark" not in t):
        raise where.err(path, "not a target (name, position or landmark, rpy)", fix)
    unknown = sorted(set(t) - _TARGET_KEYS, key=str)
    if unknown:
        raise where.unknown_key(path, unknown[0], f"use only {sorted(_TARGET_KEYS)}")
    try:
        if "landmark" in t:
            if t["landmark"] not in landmarks:
                raise where.err(path + ("landmark",), "not a landmark of this scene",
                                f"use one of {sorted(landmarks)} (needs a user)")
            p = np.asarray(landmarks[t["landmark"]]) + np.asarray(t.get("offset", [0.0, 0.0, 0.0]), float)
        else:
            p = np.asarray(t["position"], float)
        pose_doc = {"position": [float(v) for v in p], "rpy": [float(v) for v in t["rpy"]]}
    except (TypeError, ValueError):
        raise where.err(path, "position, offset and rpy must be 3 numbers each", fix) from None
    pose = _pose(pose_doc, where, path)
    allowed = t.get("allowed_bodies", [])
    if not (isinstance(allowed, list) and all(isinstance(x, str) for x in allowed)):
        raise where.err(path + ("allowed_bodies",), "expected a list of body names", "write [body, ...]")
    adl = t.get("adl")
    if adl is not None and (not isinstance(adl, int) or isinstance(adl, bool)):
        raise where.err(path + ("adl",), "expected an ADL number", "write the Table 1 number")
    return TargetSpec(t["name"], pose, adl, bool(t.get("paper_feasible", True)), tuple(allowed), str(t.get("note", "")))


def _from_document(data, where: Where, mount: Pose | None, default_name: str) -> SceneSpec:
    """A spec from the export document (file or inline); the spec lives in the wheelchair frame."""
    d, where = validate_document(data, where)
    mount = mount or (d.mount.pose if d.mount is not None else load_scene_spec("default").mount)
    M = mount.matrix() if d.frame == "base" else None

    def wc(p: Pose) -> Pose:
        return p if M is None else Pose.from_matrix(M @ p.matrix())

    bodies = tuple(body_spec(b, to_wheelchair=M) for b in d.bodies)
    targets = tuple(TargetSpec(t.name, wc(t.pose.pose), t.adl, t.paper_feasible, tuple(t.allowed_bodies), t.note)
                    for t in d.targets or [])
    pairs = tuple((a, b) for a, b in d.allowed_collisions or [])
    spec = SceneSpec(name=d.name or default_name, bodies=bodies, mount=mount, allowed=pairs, targets=targets,
                     description=d.description or "", adl=tuple(d.adl or ()), source=where.source)

    def origins(key: str, n: int) -> list[_Origin]:
        return [_Origin(where, (key, i)) for i in range(n)]

    return _finish(spec, where, origins("bodies", len(bodies)), origins("allowed_collisions", len(pairs)),
                   origins("targets", len(targets)))


@lru_cache(maxsize=1)
def objects_table() -> dict[str, dict]:
    """objects.yaml's ``objects`` mapping, parsed once per process (shared; do not modify)."""
    return yaml.safe_load(OBJECTS_FILE.read_text())["objects"]


def known_objects() -> dict[str, dict]:
    return dict(objects_table())


def _finish(spec: SceneSpec, where: Where, body_origin: list, pair_origin: list, target_origin: list) -> SceneSpec:
    """Whole-scene checks: unique names, known names in the matrix, nothing inside the user.
    ``*_origin``: where each body (None: built from parameters), pair and target was written."""
    def at(origin, i: int, *sub) -> tuple[Where, tuple]:
        o = origin[i] if i < len(origin) else None
        return (o.where, o.path + sub) if o is not None else (where, ())

    names: dict[str, int] = {}
    for i, b in enumerate(spec.bodies):
        if b.name in names or b.name in LINK_ORDER:
            w, p = at(body_origin, i, "name")
            raise w.err(p, "a duplicate body name (or an arm link's name)", "give every body a unique name (not an arm link name)")
        names[b.name] = i
    known = set(names) | set(LINK_ORDER) | {"attached"} | set(known_objects())
    for i, pair in enumerate(spec.allowed):
        for j, n in enumerate(pair):
            if n not in known:
                w, p = at(pair_origin, i, j)
                raise w.err(p, "not a body of this scene",
                            "name bodies of this scene, arm links (link_base..link6, gripper), 'attached' or an object from objects.yaml")
    for i, t in enumerate(spec.targets):
        for j, n in enumerate(t.allowed_bodies):
            if n not in names:
                w, p = at(target_origin, i, "allowed_bodies", j)
                raise w.err(p, "not a body of this scene", "name a body of this scene")
    user = [b for b in spec.bodies if b.group == "user"]
    if user:
        uobjs = [(u, fcl_object(u), body_axis(u.shape, u.size, u.matrix())) for u in user]
        for i, b in enumerate(spec.bodies):
            if b.group != "environment":
                continue
            ob, b_axis = fcl_object(b), body_axis(b.shape, b.size, b.matrix())
            for u, uo, u_axis in uobjs:
                # cheap reject first: bounding spheres
                if np.linalg.norm(np.asarray(b.pose.position) - np.asarray(u.pose.position)) > b.bounding_radius() + u.bounding_radius():
                    continue
                d = signed_distance(ob, uo, b_axis, u_axis)
                if d < -INSIDE_USER_TOL_M:
                    w, p = at(body_origin, i, "pose")
                    frame = w.frame or "wheelchair"
                    raise w.err(p, f"the body is inside the user's {u.region or 'body'} ({-d * 1000:.0f} mm deep)",
                                f"move it out of the user (poses here are in the {frame} frame: {FRAME_WORDS[frame]})")
    assert all(math.isfinite(v) for b in spec.bodies for v in b.size)
    return spec
