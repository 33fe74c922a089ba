"""Scene: frames, mount, export format and its round trip as an input."""

from __future__ import annotations

import json

import numpy as np
import pytest

from core.errors import SceneError
from core.poses import Pose
from planner.collision import CollisionChecker
from planner.scene import Scene


def test_default_scene_bodies_in_base_frame():
    sc = Scene.load("default")
    assert sc is Scene.load("default")  # built once
    seat = sc.body("seat")
    # wheelchair -> base is the mount; the seat top is 0.5 m above the floor
    Tw = sc.to_wheelchair(seat.T)
    assert Tw[2, 3] + seat.size[2] / 2 == pytest.approx(0.5)
    assert np.allclose(sc.to_base(Tw), seat.T)
    assert set(sc.regions) >= {"head", "face", "chest", "arms", "lap"}


@pytest.mark.parametrize("frame", ["base", "wheelchair"])
def test_export_format_and_round_trip(tmp_path, frame):
    sc = Scene.load("table")
    doc = sc.export(frame=frame)
    assert doc["frame"] == frame
    for b in doc["bodies"]:
        assert set(b) >= {"name", "shape", "size", "pose", "margin_m"}
        assert b["shape"] in ("box", "sphere", "capsule", "cylinder")
        assert set(b["pose"]) >= {"position", "quaternion_wxyz"}
    p = tmp_path / f"table_{frame}.json"
    p.write_text(json.dumps(doc))
    sc2 = Scene.load(str(p))
    for a, b in zip(sc.bodies, sc2.bodies):
        assert a.name == b.name and a.shape == b.shape and np.allclose(a.T, b.T, atol=1e-9)
    c1, c2 = CollisionChecker(sc), CollisionChecker(sc2)
    rng = np.random.default_rng(3)
    Q = rng.uniform(-2.0, 1.0, (40, 6))
    assert np.array_equal(c1.states_valid(Q), c2.states_valid(Q))
    assert np.allclose(c1.clearances(Q[:10]), c2.clearances(Q[:10]))


def test_foreign_json_without_groups_is_environment(tmp_path):
    p = tmp_path / "w.json"
    p.write_text(json.dumps({"frame": "base", "bodies": [
        {"name": "ball", "shape": "sphere", "size": [0.05], "pose": {"position": [0.4, 0.0, 0.3], "rpy": [0, 0, 0]}, "margin_m": 0.0}]}))
    sc = Scene.load(str(p))
    assert sc.body("ball").group == "environment"
    assert np.allclose(sc.body("ball").T[:3, 3], [0.4, 0.0, 0.3])


def test_custom_mount_moves_the_world_and_bad_mount_is_an_error():
    m = Scene.load("default").spec.mount
    moved = Pose((m.position[0] + 0.05, m.position[1], m.position[2]), m.quaternion_wxyz)
    sc = Scene.load("default", mount=moved)
    assert sc.body("seat").T[0, 3] == pytest.approx(Scene.load("default").body("seat").T[0, 3] - 0.05)
    inside = Pose((0.0, 0.0, 0.6), (1.0, 0.0, 0.0, 0.0))  # arm base in the middle of the seat/user
    with pytest.raises(SceneError, match="move the mount"):
        CollisionChecker(Scene.load("default", mount=inside))


def test_export_rejects_unknown_frame():
    with pytest.raises(SceneError):
        Scene.load("default").export(frame="tool")
