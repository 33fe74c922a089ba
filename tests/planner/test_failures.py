"""Typed failures through the real pipeline: each carries its stage and segment (``Failure``), the
plan's ``status`` names the stage, the wire error is the failure's own form, and feasibility
verdicts take their cause fields from the structured facts, never from the message."""

from __future__ import annotations

import math
from dataclasses import replace

import numpy as np
import pytest

from core.arm import HOME
from core.errors import ErrorCode, PlanStatus, Stage
from planner.api import Planner
from planner.collision import CollisionChecker
from planner.feasibility.judge import explain
from planner.path_planning import PlannerSettings
from planner.pipeline import PlanningPipeline, SegmentGoal
from planner.robot_model import RobotModel

GOAL_JOINTS = [0.4, -0.2, -1.2, 0.3, 1.0, -0.4]
SHOULDER_M = np.array([0.0, 0.0, 0.267])  # J2's axis above the base (L1 = 267 mm, docs/MODEL.md)


@pytest.fixture(scope="module")
def planner():
    return Planner()


def _wire_keys_unchanged(res):
    assert set(res.to_dict()) == {"ok", "plan_id", "status", "error", "timing_ms", "warnings"}
    assert res.to_dict()["status"] == res.status.value  # the stage that failed, on the wire
    assert res.failure.to_dict()["error"] == res.error  # one wire form, the failure's


def test_success_has_no_failure(planner):
    res = planner.plan({"joints": GOAL_JOINTS, "seed": 1})
    assert res.ok and res.status is PlanStatus.SUCCESS and res.failure is None
    assert res.to_dict()["status"] == "success"


def test_a_goal_out_of_reach_fails_in_the_ik_stage_with_how_far(planner):
    goal = np.array([1.6, 0.0, 0.3])
    res = planner.plan({"pose": {"position": goal.tolist(), "rpy": [math.pi, 0, 0]}, "seed": 1})
    assert not res.ok and res.reason == "unreachable"
    assert res.status is PlanStatus.GOAL_FAILED and res.failure.stage is Stage.IK
    assert res.failure.code is ErrorCode.UNREACHABLE and res.failure.segment == res.error["segment"]
    _wire_keys_unchanged(res)
    facts = res.error["detail"]
    # The wrist point is within a tool length (< 0.3 m) of the goal, and the arm reaches about
    # 0.7 m from the shoulder: the excess is the distance less that, give or take those.
    d = float(np.linalg.norm(goal - SHOULDER_M))
    assert facts["reach_side"] == "too far" and d - 1.0 < facts["out_of_reach_m"] < d - 0.4
    verdict = explain(res.error)
    assert verdict["out_of_reach_m"] == facts["out_of_reach_m"] and verdict["reach_side"] == "too far"


def test_a_goal_inside_the_user_names_the_bodies_from_the_facts(planner):
    torso = next(b for b in planner.pipeline().checker.scene.export("base")["bodies"] if b["name"] == "torso")
    res = planner.plan({"pose": {"position": torso["pose"]["position"], "rpy": [math.pi, 0, 0]}, "seed": 1})
    assert not res.ok and res.reason == "collision" and res.status is PlanStatus.GOAL_FAILED
    _wire_keys_unchanged(res)
    facts = res.error["detail"]
    verdict = explain(res.error)
    assert "torso" in facts["bodies"] and facts["clearance_mm"] < 0
    assert verdict["bodies"] == [sorted(facts["bodies"])] and verdict["clearance_mm"] == facts["clearance_mm"]


def test_a_torque_limit_fails_in_a_later_stage_and_its_verdict_is_the_facts():
    lim = RobotModel.default().limits
    weak_nm = (50.0, 3.0, 32.0, 32.0, 32.0, 20.0)
    weak = RobotModel.default().with_limits(replace(lim, torque=weak_nm))
    pipe = PlanningPipeline(weak, CollisionChecker("default", weak))
    res = pipe.run({"joints": GOAL_JOINTS}, np.array(HOME), [SegmentGoal("free", "weak", joints=np.array(GOAL_JOINTS))],
                   PlannerSettings(seed=1), "default")
    assert not res.ok and res.reason == "torque_limit"
    assert res.status in (PlanStatus.TIMING_FAILED, PlanStatus.VERIFICATION_FAILED)
    assert res.failure.segment == "weak" == res.error["segment"]
    _wire_keys_unchanged(res)
    facts = res.error["detail"]
    j = int(facts["joint"])
    assert facts["limit_nm"] <= weak_nm[j - 1] + 1e-9 < facts["needed_nm"] + 1e-9
    verdict = explain(res.error)
    assert verdict["joint"] == f"joint{j}" and verdict["torque_nm"] == pytest.approx(facts["needed_nm"], abs=1e-3)
    assert verdict["excess_nm"] == pytest.approx(facts["needed_nm"] - facts["limit_nm"], abs=2e-3) and verdict["segment"] == "weak"


def test_a_verdict_never_reads_numbers_out_of_the_message():
    loud = {"code": "torque_limit", "message": "setpoint 3: joint2 needs 99.00 N m, limit 3.00 N m"}
    assert explain(loud) == {}
    quiet = {"code": "torque_limit", "message": "over", "detail": {"joint": 2, "needed_nm": 4.5, "limit_nm": 3.0}}
    assert explain(quiet) == {"joint": "joint2", "torque_nm": 4.5, "limit_nm": 3.0, "excess_nm": 1.5, "excess_pct": 50.0}
    near = {"code": "collision", "message": "a - b (-12 mm clearance)"}
    assert explain(near) == {}
