"""Batch feasibility (planner/feasibility/): verdicts of crafted goals of every reason code, goal-set
files and their errors, determinism, workers, resume after an interruption, and no pool worker
outliving a SIGKILLed CLI. The Dask engine: tests/planner/test_feasibility_dask.py."""

from __future__ import annotations

import json
import math
import os
import signal
import threading
from pathlib import Path

import pytest
import yaml

from core.errors import InvalidInput
from planner.adl_catalog import ADL_TASKS
from planner.api import Planner
from planner.feasibility import Journal, load_goal_set, run_feasibility, to_csv
from tests.planner.test_goalset_schema import SCHEMA_CASES

STRETCHED = [-math.pi / 2, 1.0, -2.0, 0.0, 0.0, 0.0]  # arm horizontal to the right, TCP 0.87 m out
TOOL_DOWN = [math.pi, 0.0, 0.0]

CRAFTED = {
    "name": "crafted",
    "seed": 1,
    "goals": [
        {"id": "far", "pose": {"position": [1.3, 0.0, 0.3], "rpy": TOOL_DOWN}, "frame": "base"},
        # the user's torso centre (wheelchair frame)
        {"id": "inside_user", "pose": {"position": [-0.11, 0.0, 0.79], "rpy": TOOL_DOWN}, "frame": "wheelchair"},
        {"id": "beyond_limit", "joints": [0.0, 0.0, 0.5, 0.0, 0.0, 0.0]},
        {"id": "too_heavy", "adl": "table_pick", "payload_kg": 6.0},
        {"id": "stretched_heavy", "joints": STRETCHED, "payload_kg": 4.1},  # 4.92 kg at the flange with the gripper
        {"id": "free", "joints": [0.2, -0.4, -1.1, 0.0, 1.5, 0.0]},
        {"id": "r_stretched_heavy", "joints": STRETCHED, "payload_kg": 4.1, "mode": "reach"},
        {"id": "r_stretched_light", "joints": STRETCHED, "mode": "reach"},
        {"id": "r_inside_user", "pose": {"position": [-0.11, 0.0, 0.79], "rpy": TOOL_DOWN}, "frame": "wheelchair", "mode": "reach"},
    ],
}


@pytest.fixture(scope="module")
def planner():
    return Planner()


@pytest.fixture(scope="module")
def crafted(planner):
    doc = run_feasibility(CRAFTED, planner=planner)
    return {r["id"]: r for r in doc["results"]}, doc


def test_reply_shape(crafted):
    by_id, doc = crafted
    assert doc["ok"] is True
    assert [r["id"] for r in doc["results"]] == [g["id"] for g in CRAFTED["goals"]]
    for r in doc["results"]:
        assert {"id", "feasible", "reason", "detail"} <= set(r)
        assert isinstance(r["feasible"], bool) and r["detail"]
        assert r["feasible"] == (r["reason"] == "ok")
    s = doc["summary"]
    assert s["n"] == len(CRAFTED["goals"]) and s["feasible"] + s["infeasible"] == s["n"]
    assert sum(s["by_reason"].values()) == s["n"]
    json.dumps(doc, allow_nan=False)


def test_out_of_reach_says_how_far(crafted):
    r = crafted[0]["far"]
    assert r["reason"] == "unreachable" and not r["feasible"]
    assert r["out_of_reach_m"] > 0.3 and "mm beyond" in r["detail"]


def test_inside_the_user_names_the_bodies(crafted):
    for gid in ("inside_user", "r_inside_user"):
        r = crafted[0][gid]
        assert r["reason"] == "collision"
        assert any("torso" in pair for pair in r["bodies"]), r
        assert r["clearance_mm"] < 0


def test_beyond_a_joint_limit_names_the_joint(crafted):
    r = crafted[0]["beyond_limit"]
    assert r["reason"] == "joint_limits" and "joint3" in r["detail"]


def test_payload_over_rating(crafted):
    r = crafted[0]["too_heavy"]
    assert r["reason"] == "payload_limit"
    # 6 kg object + 0.82 kg gripper at the flange against the 5 kg rating
    assert r["excess_kg"] == pytest.approx(6.0 + r["tool_kg"] - 5.0) and r["rated_kg"] == pytest.approx(5.0)
    assert r["tool_kg"] == pytest.approx(0.82)


def test_an_adls_own_object_over_the_rating(planner):
    r = run_feasibility({"goals": [{"adl": "hold_heavy"}]}, planner=planner)["results"][0]
    assert r["reason"] == "payload_limit" and r["payload_kg"] == pytest.approx(4.54), r
    assert r["excess_kg"] == pytest.approx(4.54 + 0.82 - 5.0) and r["agrees_with_paper"] is True


def test_torque_at_full_stretch_with_heavy_payload(crafted):
    r = crafted[0]["stretched_heavy"]
    assert r["reason"] == "torque_limit", r
    assert r["joint"].startswith("joint") and r["excess_nm"] > 0 and r["torque_nm"] > r["limit_nm"]
    rr = crafted[0]["r_stretched_heavy"]
    assert rr["reason"] == "torque_limit" and rr["joint"] == "joint2" and rr["excess_nm"] > 10
    # the same stretch without the payload holds
    assert crafted[0]["r_stretched_light"]["feasible"]


def test_reachable_and_free(crafted, planner):
    r = crafted[0]["free"]
    assert r["feasible"] and r["reason"] == "ok" and r["plan_id"]
    assert r["peak_torque_nm"] and len(r["peak_torque_nm"]) == 6 and r["duration_s"] > 0


def test_deterministic_for_a_seed(planner):
    goals = {"goals": [CRAFTED["goals"][5], {"id": "pose", "pose": {"position": [0.45, -0.1, 0.1], "rpy": TOOL_DOWN}}]}
    a = run_feasibility(goals, planner=planner)["results"]
    b = run_feasibility(goals, planner=planner)["results"]
    strip = lambda rs: [{k: v for k, v in r.items() if k not in ("ms", "planning_ms")} for r in rs]  # noqa: E731
    assert strip(a) == strip(b)


def test_default_goal_set_is_table1():
    gs = load_goal_set(None)
    assert [j.id for j in gs.jobs] == [t.id for t in ADL_TASKS]
    assert all(j.kind == "adl" and j.mode == "plan" and j.request["seed"] == 1 for j in gs.jobs)


def test_grids_and_variants_expand(tmp_path):
    doc = {"seed": 3, "mounts": {"low": {"position": [0.18, -0.41, 0.5]}},
           "goals": [
               {"id": "g", "grid": {"frame": "wheelchair", "x": [0.3, 0.7, 3], "y": {"values": [-0.4, -0.2]}, "z": 0.8,
                                    "orientations": [{"rpy": TOOL_DOWN}, {"rpy": [0, math.pi / 2, 0]}]}},
               {"id": "cup", "adl": "table_pick", "payload_kg": [0.3, 1.0], "user_size": ["p05", "p95"], "mount": ["default", "low"]},
           ]}
    gs = load_goal_set(doc)
    grid = [j for j in gs.jobs if j.id.startswith("g/")]
    assert len(grid) == 3 * 2 * 1 * 2 and all(j.mode == "reach" and j.kind == "pose" for j in grid)
    cup = [j for j in gs.jobs if j.id.startswith("cup|")]
    assert len(cup) == 8 and len({j.id for j in cup}) == 8
    assert all(j.request["seed"] == 3 for j in gs.jobs)
    v = next(j for j in cup if j.meta.get("user_size") == "p95" and j.meta.get("mount") == "low")
    scene = yaml.safe_load(Path(v.request["scene"]).read_text())
    assert scene["extends"] == "table" and scene["user"] == {"size": "p95"}
    assert scene["wheelchair"]["mount_base_position"] == [0.18, -0.41, 0.5]


def test_variant_scene_is_used(planner):
    from planner.feasibility import variant_scene_file

    path = variant_scene_file("default", "p95", {"position": [0.18, -0.41, 0.70]})
    sc = planner.pipeline(path).checker.scene
    assert sc.spec.user_size == "p95_male"
    assert sc.mount[2, 3] == pytest.approx(0.70)
    assert sc.to_wheelchair(sc.body("mount").T)[2, 3] < 0.70  # the column moved up with the arm


@pytest.mark.parametrize("doc, entry, field", [
    ({"goals": [{"id": "a", "adl": "table_pick", "colour": 1}]}, "goals[0] (id 'a')", "colour"),
    ({"goals": [{"id": "a", "adl": "no_such_adl"}]}, "goals[0] (id 'a')", "adl"),
    ({"goals": [{"id": "a", "adl": "feed"}, {"id": "b", "pose": {"position": [0.1, 0.2], "rpy": [0, 0, 0]}}]}, "goals[1] (id 'b')", "pose.position"),
    ({"goals": [{"id": "a", "joints": [0, 0, 0]}]}, "goals[0] (id 'a')", "joints"),
    ({"goals": [{"id": "a", "adl": "feed"}, {"id": "a", "adl": "jar_lid"}]}, "goals[1] (id 'a')", "id"),
    ({"goals": [{"id": "a", "adl": "feed", "payload_kg": -1}]}, "goals[0] (id 'a')", "payload_kg"),
    ({"goals": [{"id": "a", "adl": "feed", "user_size": "p42"}]}, "goals[0] (id 'a')", "user_size"),
    ({"goals": [{"id": "a", "adl": "feed", "mount": "nowhere"}]}, "goals[0] (id 'a')", "mount"),
    ({"goals": [{"id": "g", "grid": {"x": [0, 1], "y": 0, "z": 0}}]}, "goals[0] (id 'g')", "grid.x"),
    ({"goals": [{"id": "a"}]}, "goals[0] (id 'a')", "<goal>"),
    ({"goals": [{"id": "a", "adl": "feed"}], "sweep": {"seed": [1, 2]}}, None, "sweep.seed"),
    *SCHEMA_CASES,  # the pydantic schema's (tests/planner/test_goalset_schema.py)
])
def test_bad_goal_files_name_entry_and_field(tmp_path, doc, entry, field):
    f = tmp_path / "goals.yaml"
    f.write_text(yaml.safe_dump(doc))
    with pytest.raises(InvalidInput) as ei:
        load_goal_set(f)
    e = ei.value
    assert e.code == "invalid_goal_file"
    assert e.detail["field"] == field, e.message
    assert e.detail["entry"] == entry
    assert str(f) in e.message and field in e.message and (entry is None or entry in e.message)
    assert e.detail["file"] == str(f) and e.message.startswith(f"{f}: ") and "; " in e.message  # problem; fix


def test_bad_yaml_and_missing_file(tmp_path):
    f = tmp_path / "bad.yaml"
    f.write_text("goals: [ {id: a, adl: feed\n")
    with pytest.raises(InvalidInput, match="not valid YAML"):
        load_goal_set(f)
    with pytest.raises(InvalidInput, match="not found"):
        load_goal_set(tmp_path / "missing.yaml")


REACH_SET = {"mode": "reach", "goals": [
    {"id": "cup", "adl": "table_pick"}, {"id": "floor", "adl": "ground_pick"},
    {"id": "far", "pose": {"position": [1.3, 0.0, 0.3], "rpy": TOOL_DOWN}},
    {"id": "g", "grid": {"x": [0.3, 0.6, 2], "y": [-0.5, -0.2, 2], "z": 0.7}},
]}


def _strip(results):
    return [{k: v for k, v in r.items() if k != "ms"} for r in results]


def test_resume_after_interruption(tmp_path, planner):
    journal = tmp_path / "j.jsonl"
    seen = []

    def interrupt(res):
        seen.append(res["id"])
        if len(seen) == 3:
            raise KeyboardInterrupt

    with pytest.raises(KeyboardInterrupt):
        run_feasibility(REACH_SET, planner=planner, journal=journal, on_result=interrupt)
    assert len(Journal(journal).done) == 3
    with open(journal, "a") as f:
        f.write('{"key": "cut-off li')  # a line torn by the interruption is ignored
    recomputed = []
    doc = run_feasibility(REACH_SET, planner=planner, journal=journal, on_result=lambda r: recomputed.append(r["id"]))
    assert doc["summary"]["resumed"] == 3 and doc["summary"]["computed"] == len(doc["results"]) - 3
    assert not set(recomputed) & set(seen)
    full = run_feasibility(REACH_SET, planner=planner)
    assert _strip(doc["results"]) == _strip(full["results"])
    # a third run computes nothing
    again = run_feasibility(REACH_SET, planner=planner, journal=journal)
    assert again["summary"]["computed"] == 0


def test_two_workers_equal_one(planner):
    one = run_feasibility(REACH_SET, planner=planner)
    two = run_feasibility(REACH_SET, workers=2)
    assert _strip(one["results"]) == _strip(two["results"])
    assert two["summary"]["workers"] == 2


def test_csv(planner):
    doc = run_feasibility(REACH_SET, planner=planner)
    lines = to_csv(doc).strip().splitlines()
    assert lines[0].startswith("id,kind,mode,feasible,reason,detail")
    assert len(lines) == 1 + len(doc["results"])


def test_invalid_workers():
    with pytest.raises(InvalidInput):
        run_feasibility(REACH_SET, workers=0)


def test_sigkill_of_the_cli_leaves_no_pool_worker(tmp_path):
    from tests.planner.feasibility_helpers import sigkill_leaves_no_worker

    out = sigkill_leaves_no_worker(tmp_path, "--workers", "2")
    assert len(out["descendants"]) >= 2, out  # the two spawned workers (and the resource tracker)
    assert out["alive_after"] == [], out
    # the journal is whole: a resume reads every line but the one the kill may have cut
    assert len(Journal(tmp_path / "big.jsonl").done) >= out["journal_lines"] - 2


def test_a_goal_that_kills_its_pool_worker_is_an_internal_error_and_the_rest_is_judged(planner):
    """A worker that dies fails only its own task and is replaced: the batch judges that task's goals
    again one at a time, and answers only the culprit internal_error."""
    from planner.feasibility import FeasibilityPool
    from tests.planner.feasibility_helpers import POISON, CrashingPlanner

    goals = {"name": "poison", "mode": "reach", "goals": [
        {"id": "before", "joints": [0.1, -0.4, -1.1, 0.0, 1.5, 0.0]},
        {"id": "poison", "joints": POISON},
        *[{"id": f"after{k}", "joints": [0.05 * k, -0.5, -1.0, 0.0, 1.5, 0.0]} for k in range(30)],
    ]}
    answered = []
    with FeasibilityPool(2, planner_factory=CrashingPlanner) as pool:
        doc = run_feasibility(goals, pool=pool, on_result=lambda r: answered.append(r["id"]))
        assert pool.restarts >= 2  # the batch's crash, then the poison judged alone
    assert sorted(answered) == sorted(g["id"] for g in goals["goals"])  # each goal answered once
    by_id = {r["id"]: r for r in doc["results"]}
    assert by_id["poison"]["reason"] == "internal_error" and by_id["poison"]["engine_error"] == "worker_crashed"
    others = {**goals, "goals": [g for g in goals["goals"] if g["id"] != "poison"]}
    assert [r for r in _strip(doc["results"]) if r["id"] != "poison"] == _strip(run_feasibility(others, planner=planner)["results"])


def test_chunks_keep_every_job_once_in_order_and_fit_the_workers():
    from planner.feasibility import Job
    from planner.feasibility.judge import chunks

    def jobs(n, mode):
        return [Job(f"{mode}{k}", "joints", mode, {"joints": [0.0] * 6, "seed": 1}) for k in range(n)]

    few = jobs(11, "plan")  # Table 1 on two workers: one goal a task
    assert [len(c) for c in chunks(few, 2)] == [1] * 11
    sweep = jobs(2000, "plan") + jobs(1000, "reach") + jobs(5, "plan")
    cs = chunks(sweep, 2)
    assert [j for c in cs for j in c] == sweep  # each job once, in goal order
    assert all(len({j.mode for j in c}) == 1 for c in cs)
    assert max(len(c) for c in cs if c[0].mode == "plan") == 8 and max(len(c) for c in cs if c[0].mode == "reach") == 62


def test_only_goals_under_the_papers_conditions_are_compared_with_it(planner):
    """hold_heavy with its own 10 lb object is the paper's question (refused, as the paper found); the same
    ADL with a payload given, even 0 kg, is another one: not compared, and not counted as a disagreement."""
    doc = run_feasibility({"goals": [{"adl": "hold_heavy"}, {"adl": "hold_heavy", "payload_kg": [0.0, 2.0]}]},
                          planner=planner)
    by_payload = {round(r["payload_kg"], 2): r for r in doc["results"]}
    assert by_payload[4.54]["agrees_with_paper"] is True and by_payload[4.54]["reason"] == "payload_limit"
    assert by_payload[2.0]["feasible"] and by_payload[0.0]["feasible"]
    assert "agrees_with_paper" not in by_payload[2.0] and "agrees_with_paper" not in by_payload[0.0]
    assert doc["summary"]["adl"]["compared_with_paper"] == 1 and doc["summary"]["adl"]["agree_with_paper"] == 1
