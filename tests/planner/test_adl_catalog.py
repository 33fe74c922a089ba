"""The ADL catalog (seed Table 1) and the six ADLs the paper achieved, planned and verified."""

import numpy as np
import pytest

from core.arm import HOME
from core.errors import InvalidInput
from planner.adl_catalog import ADL_CATALOG, ADL_TASKS, FEASIBLE_IN_PAPER, get_task
from planner.task_compiler import compile_task
from planner.api import Planner
from planner.collision import CollisionChecker
from planner.kinematics import Kinematics

TABLE1_IDS = ["ground_pick", "table_pick", "shelf_pick", "hold_medicine", "pen_draw", "door_open", "feed",
              "closet_hanger", "phone_ear", "hold_heavy", "jar_lid"]
# Known gaps, tracked in the issue notes (strict: a fix makes the test fail loudly until listed here no more).
KNOWN_GAPS: dict[str, str] = {}
@pytest.fixture(scope="module")
def planner():
    return Planner()


def test_catalog_is_table_1():
    assert [t.id for t in ADL_TASKS] == TABLE1_IDS
    assert [t.table1_no for t in ADL_TASKS] == list(range(1, 12))
    assert set(FEASIBLE_IN_PAPER) == {"ground_pick", "table_pick", "shelf_pick", "closet_hanger", "pen_draw", "door_open"}
    for t in ADL_TASKS:
        assert (t.paper_reach_cm is not None) == (t.id in FEASIBLE_IN_PAPER)


def test_adls_cli_lists_eleven(capsys):
    import json

    from clients.cli import main

    assert main(["adls", "--json"]) == 0
    doc = json.loads(capsys.readouterr().out)
    assert [a["id"] for a in doc["adls"]] == TABLE1_IDS
    assert all({"id", "table1_no", "title", "paper_verdict"} <= set(a) for a in doc["adls"])


@pytest.mark.parametrize("adl", TABLE1_IDS)
def test_every_task_compiles_in_its_scene(planner, adl):
    task = get_task(adl)
    scene = planner.pipeline(task.scene).checker.scene
    goals = compile_task(task, scene, Kinematics().tcp(np.array(HOME)))
    assert goals and all(g.kind in ("free", "linear", "poses") for g in goals)
    assert goals[0].kind == "free"


def test_unknown_adl_is_a_structured_error():
    with pytest.raises(InvalidInput) as e:
        get_task("make_coffee")
    assert e.value.code == "unknown_adl" and "ground_pick" in e.value.message


@pytest.mark.parametrize("adl", [pytest.param(a, marks=pytest.mark.xfail(strict=True, reason=KNOWN_GAPS[a])) if a in KNOWN_GAPS else a
                                 for a in FEASIBLE_IN_PAPER])
def test_feasible_adl_plans_and_verifies(planner, adl):
    res = planner.plan({"adl": adl, "seed": 1})
    assert res.ok, res.error
    assert res.goal_error_m <= 1e-3 and res.goal_error_rad <= np.radians(0.5)
    # independent re-check of every setpoint of every segment, with that segment's carried object
    t0 = 0
    for seg in res.segments:
        checker = CollisionChecker(planner.pipeline(get_task(adl).scene).checker.scene,
                                   attached=(seg.goal.attached,) if seg.goal.attached else (), allow=seg.goal.allow)
        assert checker.states_valid(seg.stream.q).all(), seg.goal.label
        t0 += len(seg.stream)
    assert len(res.stream) == t0 - (len(res.segments) - 1)  # chained: shared rest states counted once
    tr = res.trajectory()
    assert len(tr["segments"]) == len(res.segments) and tr["segments"][-1]["t_end"] == pytest.approx(res.stream.duration, abs=0.01)


def test_heavy_payload_is_refused_by_rating(planner):
    res = planner.plan({"adl": "hold_heavy", "payload_kg": 5.5})
    assert not res.ok and res.reason == "payload_limit"


def test_ten_pound_object_is_over_the_rating_with_the_gripper(planner):
    """Table 1 no. 10: 10 lb = 4.54 kg; with the 0.82 kg gripper that is 5.36 kg at the flange, over
    the xArm6's 5 kg: the paper's verdict (not achieved), for the reason it names (payload)."""
    res = planner.plan({"adl": "hold_heavy", "seed": 1})
    assert not res.ok and res.reason == "payload_limit"
    d = res.error["detail"]
    assert d["payload_kg"] == pytest.approx(4.54) and d["excess_kg"] == pytest.approx(4.54 + 0.82 - 5.0)
