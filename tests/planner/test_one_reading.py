"""What planning and feasibility share is one implementation: the payload rule (planner/payload.py)
refuses, for the planner and for a verdict alike, exactly the loads whose object plus tool is over
the arm's rating (the oracle: arithmetic on the model's rating and tool mass, around the boundary);
and a request's goal is read once (Planner.request_goals) for a plan and for a reach verdict."""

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


def test_planning_and_reach_read_a_wheelchair_frame_goal_alike(planner):
    """One reading of a request's goal (Planner.request_goals): a pose given in the wheelchair frame
    is the same base-frame TCP goal for a plan and for a reach verdict. The oracle is forward
    kinematics of a reachable configuration, moved to the wheelchair frame by the scene's mount."""
    from core.poses import Pose

    q = [0.2, -0.4, -1.1, 0.0, 1.5, 0.0]
    T_base = planner.kin.tcp(q)
    scene = planner.pipeline().checker.scene
    pose = Pose.from_matrix(scene.to_wheelchair(T_base)).to_dict()
    assert abs(pose["position"][0] - T_base[0, 3]) > 0.05  # the frames differ: a wrong frame would show
    request = {"pose": {k: pose[k] for k in ("position", "quaternion_wxyz")}, "frame": "wheelchair"}
    (seg,) = planner.request_goals(request).segments
    assert seg.tcp_pose == pytest.approx(T_base, abs=1e-9)
    res = planner.plan(request)
    assert res.ok, res.error
    reach = run_feasibility({"goals": [{"id": "g", **request, "mode": "reach"}]}, planner=planner)["results"][0]
    assert reach["feasible"], reach
    for q_goal in (res.trajectory()["q"][-1], reach["goal_joints"]):
        assert planner.kin.tcp(q_goal)[:3, 3] == pytest.approx(T_base[:3, 3], abs=2e-3)
