"""The scene document (export format) from files and inline: what any tool may write loads, and a
bad file gets an error naming its own frame, the field and the line, never what the file says.

Line oracles are found in the written text itself (the line where the offending key is written).
"""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from collision_models.document import MAX_SCENE_BYTES
from collision_models.loader import load_scene_spec
from core.errors import SceneError
from core.scene_document import DEFAULT_MARGIN_M
from planner.scene import Scene

SECRET = "hunter2-s3cret-token"


def _line_of(text: str, needle: str, after: str | None = None) -> int:
    """1-based line of the first ``needle`` (after the first ``after``) in ``text``."""
    lines = text.splitlines()
    start = 0
    if after is not None:
        start = next(i for i, ln in enumerate(lines) if after in ln)
    return next(i for i, ln in enumerate(lines) if i >= start and needle in ln) + 1


def _load_error(path: Path) -> SceneError:
    with pytest.raises(SceneError) as e:
        load_scene_spec(str(path))
    return e.value


def _body(name, pos, **kw):
    return {"name": name, "shape": "box", "size": [0.1, 0.1, 0.1], "pose": {"position": list(pos), "rpy": [0, 0, 0]}, **kw}


@pytest.mark.parametrize("frame", ["base", "wheelchair"])
def test_an_error_names_the_files_own_frame_field_and_line(tmp_path, frame):
    sc = Scene.load("default")
    doc = sc.export(frame)
    torso = sc.spec.body("torso").pose.matrix()  # wheelchair frame
    p = (np.linalg.inv(sc.mount) @ torso if frame == "base" else torso)[:3, 3]
    doc["bodies"].append(_body("intruder", p))
    path = tmp_path / "w.json"
    text = json.dumps(doc, indent=1)
    path.write_text(text)
    e = _load_error(path)
    i = len(doc["bodies"]) - 1
    assert e.detail["frame"] == frame and e.detail["field"] == f"bodies[{i}].pose"
    assert e.detail["line"] == _line_of(text, '"pose"', after='"intruder"')
    assert f"({frame} frame)" in e.message and f"are in the {frame} frame" in e.message
    other = {"base": "wheelchair", "wheelchair": "base"}[frame]
    assert f"{other} frame" not in e.message, e.message
    assert "intruder" not in e.message  # the file's own words stay out


def test_syntax_errors_give_the_position_not_the_text(tmp_path):
    j = tmp_path / "bad.json"
    j.write_text('{"frame": "base",\n "bodies": [],\n "note": ' + SECRET + '\n}\n')
    e = _load_error(j)
    assert e.detail["line"] == 3 and "not valid JSON at line 3" in e.message and SECRET not in e.message
    y = tmp_path / "bad.yaml"
    y.write_text(f"extends: default\nbodies: [{{name: x, {SECRET}: [}}\n  :: ]\n")
    e = _load_error(y)
    assert "not valid YAML at line" in e.message and SECRET not in e.message and e.detail["line"] >= 2
    b = tmp_path / "latin1.yaml"
    b.write_bytes(b"extends: default\nname: caf\xe9\n")
    e = _load_error(b)
    assert "not UTF-8" in e.message and "caf" not in e.message


def test_yaml_alias_bomb_is_refused_before_it_expands(tmp_path):
    lines = ['a0: &a0 ["lol", "lol", "lol", "lol", "lol", "lol", "lol", "lol", "lol"]']
    for i in range(1, 14):  # 9**14 strings if anything expanded it
        lines.append(f"a{i}: &a{i} [" + ", ".join([f"*a{i - 1}"] * 9) + "]")
    path = tmp_path / "bomb.yaml"
    path.write_text("\n".join(lines) + "\n")
    e = _load_error(path)  # expanded, this would not return
    assert e.detail["line"] == 2 and "aliases are not accepted" in e.message and "lol" not in e.message


def test_huge_file_is_refused_unread(tmp_path):
    path = tmp_path / "huge.json"
    path.write_text(json.dumps({"frame": "base", "bodies": [], "pad": "x" * MAX_SCENE_BYTES}))
    e = _load_error(path)
    assert "larger than" in e.message and "xxxx" not in e.message


def test_unknown_keys_are_located_not_named(tmp_path):
    path = tmp_path / "k.json"
    doc = {"frame": "base", "bodies": [{**_body("b", (1, 0, 0)), "api_key": SECRET}]}
    text = json.dumps(doc, indent=2)
    path.write_text(text)
    e = _load_error(path)
    assert e.detail["field"] == "bodies[0]" and e.detail["line"] == _line_of(text, '"api_key"')
    assert "api_key" not in e.message and SECRET not in e.message


def test_what_a_foreign_tool_writes_loads(tmp_path):
    """No groups, regions, targets, margins, mount or allowed pairs: environment bodies with the
    documented default margin, in the file's frame."""
    doc = {"frame": "base", "bodies": [_body("crate", (0.5, 0.2, 0.1)),
                                       {"name": "pole", "shape": "capsule", "size": [0.02, 0.0],
                                        "pose": {"position": [0.4, -0.3, 0.2], "quaternion_wxyz": [1, 0, 0, 0]}}]}
    path = tmp_path / "foreign.json"
    path.write_text(json.dumps(doc))
    for sc in (Scene.load(str(path)), Scene.load(doc)):
        assert [b.group for b in sc.bodies] == ["environment"] * 2
        assert all(b.margin_m == DEFAULT_MARGIN_M for b in sc.bodies)
        assert np.allclose(sc.body("crate").T[:3, 3], [0.5, 0.2, 0.1], atol=1e-12)
        assert sc.spec.targets == () and sc.regions == {}


def test_targets_of_a_base_frame_document_land_in_the_wheelchair_frame():
    sc = Scene.load("default")
    T_base = np.eye(4)
    T_base[:3, 3] = [0.4, 0.1, 0.3]
    doc = {"frame": "base", "bodies": [], "targets": [{"name": "t", "pose": {"position": [0.4, 0.1, 0.3], "rpy": [0, 0, 0]}}]}
    spec = load_scene_spec(doc)
    assert np.allclose(spec.targets[0].pose.matrix(), sc.mount @ T_base, atol=1e-12)  # the default mount
    assert np.allclose(Scene.load(doc).targets_base()["t"], T_base, atol=1e-12)


@pytest.mark.parametrize("change, fld", [
    (lambda d: d["bodies"][0].update(size=[0.1, 0.1]), "bodies[0].size"),
    (lambda d: d["bodies"][0].update(group="user"), "bodies[0].region"),
    (lambda d: d["bodies"][0]["pose"].update(quaternion_wxyz=[0.5, 0, 0, 0]), "bodies[0].pose"),
    (lambda d: d.update(allowed_collisions=[["b0", "ghost"]]), "allowed_collisions[0][1]"),
    (lambda d: d.update(targets=[{"name": "t", "pose": {"position": [0, 0, 0], "rpy": [0, 0, 0]}, "allowed_bodies": ["ghost"]}]),
     "targets[0].allowed_bodies[0]"),
    (lambda d: d["bodies"].append(_body("b0", (2, 0, 0))), "bodies[1].name"),
    (lambda d: d.update(frame="tool"), "frame"),
])
def test_bad_documents_name_the_field(change, fld):
    doc = {"frame": "base", "bodies": [_body("b0", (1.0, 0.0, 0.0))]}
    change(doc)
    with pytest.raises(SceneError) as e:
        load_scene_spec(doc)
    assert e.value.detail["field"] == fld and e.value.detail["file"] == "request scene", e.value.detail
    assert "ghost" not in e.value.message


def test_every_entry_point_imports(tmp_path):
    """No import cycle between the scene data and the planner, whichever module comes first."""
    root = Path(__file__).resolve().parents[2]
    for mod in ("collision_models.spec", "collision_models.loader", "collision_models.document", "core.errors", "core.requests",
                "planner", "planner.scene", "service.protocol"):
        r = subprocess.run([sys.executable, "-c", f"import {mod}; from planner import Planner, PlanResult, SetpointStream"], cwd=root,
                           capture_output=True, text=True, timeout=120)
        assert r.returncode == 0, (mod, r.stderr[-2000:])


@pytest.mark.parametrize("name, text", [("deep.json", "[" * 5000 + "]" * 5000), ("deep.yaml", "a: " + "[" * 5000 + "]" * 5000),
                                        ("deepish.json", '{"frame": "base", "bodies": ' + "[" * 900 + "]" * 900 + "}")])
def test_deep_nesting_is_a_scene_error(tmp_path, name, text):
    path = tmp_path / name
    path.write_text(text)
    e = _load_error(path)
    assert e.code == "invalid_scene" and "[[" not in e.message


def test_the_simulated_arm_reads_scene_files_through_the_loader(tmp_path):
    """sim-arm --scene: the same errors (field and line, no content) before anything starts."""
    from concurrent.futures import ThreadPoolExecutor

    from clients.sim_arm import run_sim_arm

    path = tmp_path / "arm_scene.json"
    path.write_text(json.dumps({"frame": "base", "bodies": [{**_body("b", (1, 0, 0)), "size": [SECRET, 1, 1]}]}))
    with ThreadPoolExecutor(1) as ex:  # off the main thread: run_sim_arm installs no signal handlers there
        fut = ex.submit(run_sim_arm, connect="tcp/127.0.0.1:1", scene_file=str(path), wait_s=0.1, duration_s=0.1)
        with pytest.raises(SceneError) as e:
            fut.result(timeout=120)
    assert e.value.detail["field"] == "bodies[0].size[0]" and SECRET not in e.value.message


@pytest.mark.parametrize("pose, says", [
    ({"position": [1.0, 0, 0], "quaternion_wxyz": [0.9, 0, 0, 0]}, "unit quaternion"),
    ({"position": [1.0, 0, 0], "quaternion_wxyz": [1, 0, 0, 0], "rpy": [0.3, 0, 0]}, "different rotations"),
])
def test_a_bad_orientation_says_which_problem_it_is(pose, says):
    with pytest.raises(SceneError) as e:
        load_scene_spec({"frame": "base", "bodies": [{**_body("b0", (1.0, 0.0, 0.0)), "pose": pose}]})
    assert says in e.value.message and e.value.detail["field"].startswith("bodies[0].pose"), e.value.to_dict()
