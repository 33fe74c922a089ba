"""Scene data: every shipped scene loads, the bodies follow their parameters, the six feasible
ADLs are reachable from the default mount, and bad files fail with file + field + fix."""

from __future__ import annotations

import json

import numpy as np
import pytest

from collision_models.arm import LINK_ORDER, load_arm_acm, load_arm_shapes
from collision_models.loader import list_scenes, load_scene_spec
from core.errors import SceneError

FEASIBLE = {"ground": 1, "table": 2, "shelf": 3, "board": 5, "kitchen": 6, "closet": 8}  # seed section 4


def _extent(spec, axis, group="wheelchair"):
    from collision_models.geometry import outline as _outline

    pts = np.concatenate([_outline(b.shape, b.size, b.matrix(), n=64) for b in spec.bodies
                          if b.group == group and not b.name.startswith("mount")])
    return float(pts[:, axis].max() - pts[:, axis].min())


def test_every_scene_loads_with_unique_names():
    names = list_scenes()
    for required in ("default", "ground", "table", "shelf", "closet", "kitchen", "board", "feeding", "phone"):
        assert required in names
    for n in names:
        s = load_scene_spec(n)
        assert len(set(s.body_names)) == len(s.bodies)
        assert {b.group for b in s.bodies} >= {"wheelchair", "user"}


def test_adl_scenes_cover_table_1():
    covered = set()
    for n in list_scenes():
        covered |= set(load_scene_spec(n).adl)
    assert covered == set(range(1, 12))


def test_wheelchair_envelope_matches_m3_corpus():
    s = load_scene_spec("default")
    assert _extent(s, 1) == pytest.approx(0.61, abs=0.01)
    assert _extent(s, 0) == pytest.approx(1.10, abs=0.06)
    seat = s.body("seat")
    assert seat.pose.position[2] + seat.size[2] / 2 == pytest.approx(0.50)
    assert s.body("joystick").margin_m > s.body("seat").margin_m


def test_user_sizes_scale_and_margins_favour_the_head():
    tops = []
    for size in ("p05", "p50", "p95"):
        s = load_scene_spec("default", user_size=size)
        head = s.body("head")
        tops.append(head.pose.position[2] + head.size[1] / 2 + head.size[0])
        assert s.landmark("head_top")[2] == pytest.approx(tops[-1], abs=0.02)
        regions = {b.region for b in s.bodies if b.group == "user"}
        assert {"head", "face", "chest", "arms", "lap"} <= regions
        assert s.body("face").margin_m > s.body("head").margin_m > s.body("armrest_left").margin_m
    assert tops[0] < tops[1] < tops[2]
    assert load_scene_spec("default", user_size="p05").user_size == "p05_female"


def test_arm_shapes_and_acm():
    shapes = load_arm_shapes()
    assert {s.link for s in shapes} == set(LINK_ORDER)
    acm = {frozenset(p) for p in load_arm_acm()}
    for a, b in zip(LINK_ORDER[:-1], LINK_ORDER[1:]):
        assert frozenset((a, b)) in acm
    assert frozenset(("gripper", "attached")) in acm and frozenset(("link_base", "mount")) in acm


@pytest.mark.parametrize("scene", sorted(FEASIBLE))
def test_feasible_adl_targets_reachable_collision_free(scene):
    from planner.collision import CollisionChecker
    from planner.ik import InverseKinematics
    from planner.scene import Scene

    sc = Scene.load(scene)
    ik = InverseKinematics()
    targets = [t for t in sc.spec.targets if t.paper_feasible]
    assert targets and all(t.adl == FEASIBLE[scene] for t in targets)
    for t in targets:
        checker = CollisionChecker(sc, allow=tuple(("gripper", b) for b in t.allowed_bodies))
        res = ik.solve_all(ik.tcp_to_flange(sc.to_base(t.pose.matrix())))
        assert res.ok, (scene, t.name, res.reason)
        free = [s.q for s in res.solutions if checker.is_valid(s.q)]
        assert free, (scene, t.name)


# -- bad files ------------------------------------------------------------------------------------
def _write(tmp_path, text, name="bad.yaml"):
    p = tmp_path / name
    p.write_text(text)
    return str(p)


# case -> (text after "extends: default", field, line, words of the fix, file content that must not come back)
BAD = {
    "unknown_shape": ("bodies:\n  - {name: x, shape: cone, size: [0.1], pose: {position: [1, 0, 0.5], rpy: [0, 0, 0]}}\n",
                      "bodies[0].shape", 3, "allowed values", "cone"),
    "negative_size": ("bodies:\n  - {name: x, shape: box, size: [0.1, -0.2, 0.1], pose: {position: [1, 0, 0.5], rpy: [0, 0, 0]}}\n",
                      "bodies[0].size", 3, "each > 0", "-0.2"),
    "missing_field": ("bodies:\n  - {name: x, shape: box, size: [0.1, 0.2, 0.1]}\n", "bodies[0].pose", 3, "add it", None),
    "unknown_matrix_body": ("allowed_collisions:\n  - [gripper, nothing_here]\n", "allowed_collisions[0][1]", 3, "name bodies",
                            "nothing_here"),
    "inside_user": ("bodies:\n  - {name: box_in_lap, shape: box, size: [0.1, 0.1, 0.1], pose: {position: [0.1, 0.0, 0.6], rpy: [0, 0, 0]}}\n",
                    "bodies[0].pose", 3, "move it out of the user", "box_in_lap"),
    "bad_mount": ("mount: {position: [0.1, 0.2]}\n", "mount.position", 2, "", None),
    "unknown_key": ("bodys: []\n", "(document)", 2, "use only", "bodys"),
    "bad_wheelchair": ("wheelchair: {seat_height: -0.5}\n", "wheelchair.seat_height", 2, "positive", "-0.5"),
    "bad_user_size": ("user: {size: p99}\n", "user.size", 2, "use one of", "p99"),
    "secret_key": ("api_key: hunter2-s3cret\n", "(document)", 2, "use only", "hunter2"),
}


@pytest.mark.parametrize("case", sorted(BAD))
def test_bad_scene_files_name_file_field_line_and_fix(tmp_path, case):
    text, fld, line, fix, content = BAD[case]
    path = _write(tmp_path, "extends: default\n" + text)
    with pytest.raises(SceneError) as e:
        load_scene_spec(path)
    msg = e.value.message
    assert path in msg and fld in msg and fix in msg and "wheelchair frame" in msg, msg
    assert e.value.detail["field"] == fld and e.value.detail.get("line") == line, e.value.detail
    if content is not None:  # what the file says never comes back
        assert content not in msg and content not in json.dumps(e.value.to_dict()), msg
    if case in ("unknown_key", "secret_key"):  # the unknown key's own line is said instead
        assert "on line 2" in msg, msg


def test_bad_json_export_files(tmp_path):
    p = _write(tmp_path, json.dumps({"frame": "tool", "bodies": []}), "a.json")
    with pytest.raises(SceneError, match="frame"):
        load_scene_spec(p)
    p = _write(tmp_path, "{not json", "b.json")
    with pytest.raises(SceneError, match="not valid JSON at line 1, column 2"):
        load_scene_spec(p)
    p = _write(tmp_path, json.dumps({"frame": "base", "bodies": [{"name": "b", "shape": "box", "size": [1, 1], "pose": {
        "position": [0, 0, 0], "rpy": [0, 0, 0]}}]}), "c.json")
    with pytest.raises(SceneError, match=r"base frame\): bodies\[0\]\.size"):
        load_scene_spec(p)
    with pytest.raises(SceneError, match="unknown scene"):
        load_scene_spec("no_such_scene")
