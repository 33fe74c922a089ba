"""The payload rule (planner/payload.py) is one rule: the planner's refusal and the feasibility
verdict refuse exactly the loads whose object plus tool is over the arm's rating, with the same
figures. The oracle is the arithmetic on the model's rating and tool mass, around the boundary."""

from __future__ import annotations

import pytest

from core.arm import HOME
from planner.api import Planner
from planner.feasibility import run_feasibility
from planner.payload import payload_excess


@pytest.fixture(scope="module")
def planner():
    return Planner()


def test_the_rule_at_its_boundary(planner):
    rated, tool = planner.robot.rated_payload_kg, planner.robot.tool.mass
    assert payload_excess(planner.robot, 0.0) is None
    assert payload_excess(planner.robot, rated - tool) is None  # exactly the rating is within it
    over = payload_excess(planner.robot, rated - tool + 1e-6)
    assert over is not None and over.excess_kg == pytest.approx(1e-6, abs=1e-12)
    big = payload_excess(planner.robot, 20.0)
    assert (big.payload_kg, big.tool_kg, big.rated_kg) == (20.0, tool, rated)
    assert big.total_kg == pytest.approx(20.0 + tool) and big.excess_kg == pytest.approx(20.0 + tool - rated)


def test_planner_and_feasibility_refuse_the_same_loads(planner):
    rated, tool = planner.robot.rated_payload_kg, planner.robot.tool.mass
    loads = [0.0, 3.0, rated - tool, rated - tool + 1e-3, 6.0, 20.0]
    goals = [{"id": f"p{i}", "joints": list(HOME), "payload_kg": kg, "mode": "reach"} for i, kg in enumerate(loads)]
    verdicts = {r["id"]: r for r in run_feasibility({"goals": goals}, planner=planner)["results"]}
    for i, kg in enumerate(loads):
        over = kg + tool > rated + 1e-9
        res = planner.plan({"joints": list(HOME), "payload_kg": kg})
        assert (res.reason == "payload_limit") == over, (kg, res.error)
        v = verdicts[f"p{i}"]
        assert (v["reason"] == "payload_limit") == over, (kg, v)
        if over:
            assert res.failure is not None and res.failure.facts["payload_kg"] == pytest.approx(kg)
            assert res.error["detail"]["excess_kg"] == pytest.approx(kg + tool - rated, abs=1e-3)
            assert v["excess_kg"] == pytest.approx(kg + tool - rated, abs=1e-4)
            assert (v["payload_kg"], v["tool_kg"], v["rated_kg"]) == pytest.approx((kg, tool, rated))
