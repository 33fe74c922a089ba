"""Scene files -> validated ``SceneSpec`` (built once per name/size/mount and cached).

Inputs: a scene name (collision_models/scenes/NAME.yaml), a path to such a YAML file, or a path to
a JSON file in DESIGN.md's export format (``{"frame", "bodies": [...]}``). Every problem is a
SceneError naming the file, the field and the fix; a spec is returned only when fully valid.
"""

from __future__ import annotations

import json
import math
from functools import lru_cache
from pathlib import Path

import numpy as np
import yaml

from planner.errors import SceneError
from planner.poses import Pose

from .arm import LINK_ORDER
from .builders import anthropometry, build_user, build_wheelchair, transform_body, wheelchair_params
from .geometry import fcl_object, signed_distance
from .spec import SceneSpec, TargetSpec, err, make_body

SCENES_DIR = Path(__file__).parent / "scenes"
OBJECTS_FILE = Path(__file__).parent / "bodies" / "objects.yaml"
_SCENE_KEYS = {"name", "description", "adl", "extends", "wheelchair", "user", "mount", "bodies", "remove",
               "allowed_collisions", "targets"}
# A body counts as "inside the user" when it penetrates a user body by more than this.
INSIDE_USER_TOL_M = 1e-4


def list_scenes() -> tuple[str, ...]:
    return tuple(sorted(p.stem for p in SCENES_DIR.glob("*.yaml")))


def load_scene_spec(scene: str | Path = "default", user_size: str | None = None, mount: Pose | None = None) -> SceneSpec:
    """The validated spec of a scene name or file; ``user_size``/``mount`` override the file's."""
    path = _resolve(scene)
    mkey = None if mount is None else (tuple(mount.position), tuple(mount.quaternion_wxyz))
    return _load_cached(str(path), path.stat().st_mtime_ns, user_size, mkey)


def _resolve(scene) -> Path:
    if isinstance(scene, Path) or (isinstance(scene, str) and (scene.endswith((".json", ".yaml", ".yml")) or "/" in scene)):
        p = Path(scene)
        if not p.is_file():
            raise SceneError(f"{p}: scene file not found; give an existing .json/.yaml path or one of {list(list_scenes())}",
                             file=str(p), field="scene")
        return p
    if not isinstance(scene, str) or not (SCENES_DIR / f"{scene}.yaml").is_file():
        raise SceneError(f"unknown scene {scene!r}; use one of {list(list_scenes())} or a path to a scene .json/.yaml file",
                         code="unknown_scene", field="scene")
    return SCENES_DIR / f"{scene}.yaml"


@lru_cache(maxsize=64)
def _load_cached(path: str, _mtime: int, user_size, mkey) -> SceneSpec:
    mount = None if mkey is None else Pose(mkey[0], mkey[1])
    if path.endswith(".json"):
        return _load_json(path, mount)
    return _load_yaml(path, user_size, mount)


def _read(path: str, loader) -> dict:
    try:
        doc = loader(Path(path).read_text())
    except (yaml.YAMLError, json.JSONDecodeError) as e:
        raise SceneError(f"{path}: not valid {'JSON' if path.endswith('.json') else 'YAML'} ({e}); fix the syntax",
                         file=path, field="<file>") from None
    if not isinstance(doc, dict):
        raise err(path, "<top>", "expected a mapping at the top level", "write the scene as key: value pairs")
    return doc


def _merged(path: str, seen: tuple[str, ...] = ()) -> dict:
    """The scene document with its `extends` chain applied (parent first)."""
    doc = _read(path, yaml.safe_load)
    unknown = sorted(set(doc) - _SCENE_KEYS)
    if unknown:
        raise err(path, unknown[0], "unknown field", f"use only {sorted(_SCENE_KEYS)}")
    parent_name = doc.get("extends")
    if parent_name is None:
        doc["_sources"] = {id(b): path for b in (doc.get("bodies") or [])}
        return doc
    if parent_name in seen or not (SCENES_DIR / f"{parent_name}.yaml").is_file():
        raise err(path, "extends", f"cannot extend {parent_name!r}", f"name an existing scene, one of {list(list_scenes())}, without cycles")
    base = _merged(str(SCENES_DIR / f"{parent_name}.yaml"), seen + (parent_name,))
    out = dict(base)
    for k, v in doc.items():
        if k == "wheelchair":
            out[k] = {**(base.get(k) or {}), **(v or {})}
        elif k == "bodies":
            removed = set(doc.get("remove") or [])
            kept = [b for b in (base.get("bodies") or []) if not (isinstance(b, dict) and b.get("name") in removed)]
            out[k] = kept + list(v or [])
            out["_sources"] = {**base.get("_sources", {}), **{id(b): path for b in (v or [])}}
        elif k == "allowed_collisions":
            out[k] = list(base.get(k) or []) + list(v or [])
        else:
            out[k] = v
    if "bodies" not in doc and doc.get("remove"):
        removed = set(doc["remove"])
        out["bodies"] = [b for b in (base.get("bodies") or []) if not (isinstance(b, dict) and b.get("name") in removed)]
    return out


def _load_yaml(path: str, user_size: str | None, mount: Pose | None) -> SceneSpec:
    doc = _merged(path)
    name = doc.get("name") or Path(path).stem
    srcs = doc.get("_sources", {})
    wc = wheelchair_params(doc.get("wheelchair") or {}, source=path)
    user_doc = doc.get("user", {"size": "p50"})
    dims, size_name, margins = None, None, None
    if user_doc is not None:
        if not isinstance(user_doc, dict) or set(user_doc) - {"size"}:
            raise err(path, "user", f"bad user entry {user_doc!r}", "write `user: {size: p50}` (or `user: null` for no user)")
        size_name, dims, margins = anthropometry(user_size or user_doc.get("size", "p50"), source=path)
    bodies, default_mount = build_wheelchair(wc, dims)
    landmarks: dict = {}
    if dims is not None:
        ub, landmarks = build_user(wc, dims, margins)
        bodies = bodies + ub
    if doc.get("mount") is not None:
        try:
            default_mount = Pose.from_dict(doc["mount"], field="mount")
        except SceneError:
            raise
        except Exception as e:
            raise err(path, "mount", getattr(e, "message", str(e)), "give {position: [x, y, z], rpy: [r, p, y]} (wheelchair -> base)") from None
    extra = doc.get("bodies") or []
    if not isinstance(extra, list):
        raise err(path, "bodies", "expected a list", "write bodies as a YAML list of mappings")
    env = []
    for i, b in enumerate(extra):
        src = srcs.get(id(b), path)
        env.append(make_body(src, f"bodies[{i}]", b, group_default="environment"))
    targets = _targets(path, doc.get("targets") or [], landmarks)
    adl = doc.get("adl") or []
    return _finish(SceneSpec(
        name=name, bodies=tuple(bodies) + tuple(env), mount=mount or default_mount,
        allowed=_pairs(path, doc.get("allowed_collisions") or []), targets=targets,
        landmarks=tuple(sorted((k, tuple(float(x) for x in v)) for k, v in landmarks.items())),
        description=str(doc.get("description", "")), adl=tuple(int(a) for a in adl), user_size=size_name, source=path,
    ), path)


def _load_json(path: str, mount: Pose | None) -> SceneSpec:
    doc = _read(path, json.loads)
    frame = doc.get("frame")
    if frame not in ("base", "wheelchair"):
        raise err(path, "frame", f"got {frame!r}", "set \"frame\" to \"base\" or \"wheelchair\"")
    if "bodies" not in doc or not isinstance(doc["bodies"], list):
        raise err(path, "bodies", "missing or not a list", "give \"bodies\": [{name, shape, size, pose, margin_m}, ...]")
    if doc.get("mount") is not None:
        file_mount = Pose.from_dict(doc["mount"], field="mount")
    else:
        file_mount = load_scene_spec("default").mount
    mount = mount or file_mount
    bodies = [make_body(path, f"bodies[{i}]", b, group_default="environment") for i, b in enumerate(doc["bodies"])]
    if frame == "base":  # the spec lives in the wheelchair frame
        bodies = [transform_body(b, mount.matrix()) for b in bodies]
    return _finish(SceneSpec(
        name=str(doc.get("name") or Path(path).stem), bodies=tuple(bodies), mount=mount,
        allowed=_pairs(path, doc.get("allowed_collisions") or []), source=path,
        description=str(doc.get("description", "")),
    ), path)


def _pairs(path: str, pairs) -> tuple[tuple[str, str], ...]:
    out = []
    for i, pr in enumerate(pairs):
        if not (isinstance(pr, (list, tuple)) and len(pr) == 2 and all(isinstance(x, str) for x in pr)):
            raise err(path, f"allowed_collisions[{i}]", f"got {pr!r}", "write each allowed pair as [body_a, body_b]")
        out.append((pr[0], pr[1]))
    return tuple(out)


def _targets(path: str, docs, landmarks: dict) -> tuple[TargetSpec, ...]:
    out = []
    for i, t in enumerate(docs):
        fld = f"targets[{i}]"
        if not isinstance(t, dict) or "name" not in t or "rpy" not in t or ("position" not in t and "landmark" not in t):
            raise err(path, fld, f"bad target {t!r}", "give {name, position: [x,y,z] | landmark: NAME, rpy: [r,p,y]}")
        if "landmark" in t:
            if t["landmark"] not in landmarks:
                raise err(path, f"{fld}.landmark", f"unknown landmark {t['landmark']!r}", f"use one of {sorted(landmarks)} (needs a user)")
            p = np.asarray(landmarks[t["landmark"]]) + np.asarray(t.get("offset", [0.0, 0.0, 0.0]), float)
        else:
            p = np.asarray(t["position"], float)
        pose = Pose.from_dict({"position": [float(v) for v in p], "rpy": [float(v) for v in t["rpy"]]}, field=fld)
        out.append(TargetSpec(str(t["name"]), pose, t.get("adl"), bool(t.get("paper_feasible", True)),
                              tuple(t.get("allowed_bodies", ())), str(t.get("note", ""))))
    return tuple(out)


@lru_cache(maxsize=1)
def objects_table() -> dict[str, dict]:
    """objects.yaml's ``objects`` mapping, parsed once per process (shared; do not modify)."""
    return yaml.safe_load(OBJECTS_FILE.read_text())["objects"]


def known_objects() -> dict[str, dict]:
    return dict(objects_table())


def _finish(spec: SceneSpec, path: str) -> SceneSpec:
    """Whole-scene checks: unique names, known names in the matrix, nothing inside the user."""
    names: dict[str, int] = {}
    for i, b in enumerate(spec.bodies):
        if b.name in names or b.name in LINK_ORDER:
            raise err(path, f"bodies[{i}].name", f"duplicate body name {b.name!r}",
                      "give every body a unique name (not an arm link name)")
        names[b.name] = i
    known = set(names) | set(LINK_ORDER) | {"attached"} | set(known_objects())
    for i, (a, b) in enumerate(spec.allowed):
        for n in (a, b):
            if n not in known:
                raise err(path, f"allowed_collisions[{i}]", f"unknown body {n!r}",
                          "name bodies of this scene, arm links (link_base..link6, gripper), 'attached' or an object from objects.yaml")
    for t in spec.targets:
        for n in t.allowed_bodies:
            if n not in names:
                raise err(path, f"targets({t.name}).allowed_bodies", f"unknown body {n!r}", "name a body of this scene")
    user = [b for b in spec.bodies if b.group == "user"]
    if user:
        uobjs = [(u, fcl_object(u)) for u in user]
        for i, b in enumerate(spec.bodies):
            if b.group != "environment":
                continue
            ob = fcl_object(b)
            for u, uo in uobjs:
                # cheap reject first: bounding spheres
                if np.linalg.norm(np.asarray(b.pose.position) - np.asarray(u.pose.position)) > b.bounding_radius() + u.bounding_radius():
                    continue
                d = signed_distance(ob, uo)
                if d < -INSIDE_USER_TOL_M:
                    raise err(path, f"bodies({b.name}).pose", f"body {b.name!r} is inside the user's {u.name!r} ({-d * 1000:.0f} mm deep)",
                              "move it out of the user (poses are in the wheelchair frame: x forward, y left, z up from the floor)")
    assert all(math.isfinite(v) for b in spec.bodies for v in b.size)
    return spec
