"""Scenes from outside: export -> import -> plan gives the same plan for every shipped ADL, and
hand-written worlds (frame ``base``, no user) plan pose and joint goals.

The oracle of the round trip is the plan on the shipped scene itself, with the same seed: same
verdict, setpoint count, duration and final joints. The round trip goes through a file (both
frames) and, for one ADL, inline (the document a service request carries).
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from clients.cli import main
from planner import Planner
from planner.adl_catalog import ADL_CATALOG
from planner.scene import Scene

SEED = 1


@pytest.fixture(scope="module")
def planner():
    return Planner()


def _outcome(res) -> dict:
    d = res.to_dict()
    if not res.ok:
        return {"ok": False, "code": d["error"]["code"]}
    traj = res.trajectory()
    return {"ok": True, "n": d["n_setpoints"], "duration": d["duration_s"], "q_end": np.asarray(traj["q"][-1])}


def _same(a: dict, b: dict) -> None:
    assert a["ok"] == b["ok"], (a, b)
    if not a["ok"]:
        assert a["code"] == b["code"]
        return
    assert a["n"] == b["n"] and a["duration"] == pytest.approx(b["duration"], abs=1e-12)
    assert np.allclose(a["q_end"], b["q_end"], atol=1e-9, rtol=0), (a["q_end"], b["q_end"])


@pytest.mark.parametrize("i_adl", list(enumerate(sorted(ADL_CATALOG))), ids=lambda x: x[1])
def test_every_adl_plans_identically_on_its_exported_scene(planner, tmp_path, i_adl):
    i, adl = i_adl
    task = ADL_CATALOG[adl]
    frame = ("base", "wheelchair")[i % 2]
    path = tmp_path / f"{task.scene}_{frame}.json"
    path.write_text(json.dumps(Scene.load(task.scene).export(frame), indent=1))
    shipped = planner.plan({"adl": adl, "seed": SEED})
    exported = planner.plan({"adl": adl, "seed": SEED, "scene": str(path)})
    _same(_outcome(shipped), _outcome(exported))
    if adl == "table_pick":  # inline, as a service request carries it
        inline = planner.plan({"adl": adl, "seed": SEED, "scene": Scene.load(task.scene).export("base")})
        _same(_outcome(shipped), _outcome(inline))
        assert inline.to_dict()["scene"].startswith("document:table@")


def test_export_carries_targets_and_objects_back():
    sc = Scene.load("kitchen")
    doc = sc.export("base")
    assert {t["name"] for t in doc["targets"]} == {t.name for t in sc.spec.targets}
    assert {o["name"] for o in doc["objects"]} >= {"bottle", "cup", "pen"}
    assert any("articulation" in b for b in doc["bodies"])  # the doors' hinges
    back = Scene.load(doc)
    for t, u in zip(sc.spec.targets, back.spec.targets):  # wheelchair frame in both specs
        assert t.name == u.name and t.allowed_bodies == u.allowed_bodies and t.adl == u.adl
        assert np.allclose(t.pose.matrix(), u.pose.matrix(), atol=1e-12)
    assert [b.articulation for b in sc.spec.bodies] == [b.articulation for b in back.spec.bodies]


def test_cli_export_then_plan_the_adl_on_the_file(tmp_path, capsys):
    """The issue's reproduction: export-scene --scene table, then plan --adl table_pick --scene the file."""
    out = tmp_path / "exported.json"
    assert main(["export-scene", "--scene", "table", "--out", str(out), "--json"]) == 0
    capsys.readouterr()
    code = main(["plan", "--adl", "table_pick", "--scene", str(out), "--seed", "1", "--json"])
    doc = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    assert code == 0 and doc["ok"], doc
    assert doc["scene"] == str(out)


# -- hand-written worlds ---------------------------------------------------------------------

def _world(*bodies) -> dict:
    """A world as someone would write it by hand: base frame, no user, no groups, no margins."""
    return {"frame": "base", "name": "workbench", "bodies": list(bodies)}


EXAMPLE = Path(__file__).resolve().parents[2] / "examples" / "scenes" / "workbench.json"
WALL = {"name": "wall", "shape": "box", "size": [0.05, 1.2, 1.0], "pose": {"position": [-0.40, 0.0, 0.40], "rpy": [0, 0, 0]}}
JOINT_GOAL = [0.6, -0.2, -0.9, 0.0, 1.1, 0.0]
POSE_GOAL = {"position": [0.35, 0.15, 0.30], "rpy": [3.141592653589793, 0.0, 0.0]}


def test_a_hand_written_world_loads_where_it_was_written():
    """examples/scenes/workbench.json: base frame, no user, no groups, margins mostly left out."""
    doc = json.loads(EXAMPLE.read_text())
    sc = Scene.load(str(EXAMPLE))
    assert {b.group for b in sc.bodies} == {"environment"} and sc.regions == {}
    for b in doc["bodies"]:
        assert np.allclose(sc.body(b["name"]).T[:3, 3], b["pose"]["position"], atol=1e-12)
        assert sc.body(b["name"]).margin_m == b.get("margin_m", 0.01)  # the documented default (docs/API.md)
    assert np.allclose(sc.targets_base()["above_crate"][:3, 3], doc["targets"][0]["pose"]["position"], atol=1e-12)
    # the bench top's upper face is 9 cm under the base's mounting face, the base's envelope 6.5 cm
    bench = sc.body("bench_top")
    assert bench.T[2, 3] + bench.size[2] / 2 == pytest.approx(-0.09)


def test_a_world_without_a_user_plans_joint_and_pose_goals(planner):
    world = _world(WALL)
    for goal in ({"joints": JOINT_GOAL}, {"pose": POSE_GOAL}):
        res = planner.plan({**goal, "scene": world, "seed": SEED})
        assert res.ok, res.to_dict()
        assert res.to_dict()["warnings"] == ["no user regions: near-user speed limits off"]


def test_a_bench_top_just_under_the_base_plans_joint_goals(planner):
    res = planner.plan({"joints": JOINT_GOAL, "scene": str(EXAMPLE), "seed": SEED})
    assert res.ok, res.to_dict()
