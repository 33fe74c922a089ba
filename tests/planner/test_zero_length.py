"""A free move whose start already satisfies its goal is a segment at rest of zero duration (said in
its ``path_notes``), not a ``zero_length_path`` error; the plan goes on (planner/stages.py PathStage).
Oracles: forward kinematics for the poses, finite differences of q for the motion, not the verifier."""

import math

import numpy as np
import pytest

from planner.api import Planner
from planner.kinematics import Kinematics
from planner.robot_model import RobotModel

KIN = Kinematics()
LIM = RobotModel.default().limits
Q = [0.5, -0.3, -0.5, 0.4, 0.3, 0.6]


@pytest.fixture(scope="module")
def planner():
    return Planner()


def _within_velocity_limits(q: np.ndarray, dt: float) -> bool:
    """Finite differences of the joints, against the velocity limits (1 % slack for the differencing)."""
    return len(q) < 2 or bool(np.all(np.abs(np.diff(q, axis=0)) / dt <= np.asarray(LIM.velocity) * 1.01))


def test_a_joint_goal_equal_to_the_start_is_one_setpoint_at_rest(planner):
    res = planner.plan(goal_joints=Q, start_joints=Q, seed=1)
    assert res.ok and str(res.status) == "success", res
    assert len(res.stream) == 1 and res.stream.duration == 0.0
    assert np.array_equal(res.stream.q[0], Q) and not np.any(res.stream.qd) and not np.any(res.stream.qdd)
    (seg,) = res.to_dict()["segments"]
    assert seg["kind"] == "rest" and seg["duration_s"] == 0.0 and "start already at the goal" in seg["path_notes"][0]


def test_a_joint_goal_a_hair_from_the_start_is_at_rest_too(planner):
    goal = list(np.asarray(Q) + 1e-5)  # TCP well under the verifier's 1 mm / 0.5 deg
    err = np.linalg.norm(KIN.tcp(goal)[:3, 3] - KIN.tcp(Q)[:3, 3])
    assert err < 1e-4
    res = planner.plan(goal_joints=goal, start_joints=Q, seed=1)
    assert res.ok and len(res.stream) == 1 and res.to_dict()["segments"][0]["kind"] == "rest"


def test_the_same_pose_on_another_turn_of_joint6_is_a_real_move(planner):
    """J6 one full turn away reaches the same TCP pose; the user asked for the joints: the arm turns."""
    start = [0.5, -0.3, -0.5, 0.4, 0.3, -3.0]
    goal = start[:5] + [-3.0 + 2 * math.pi]
    assert np.allclose(KIN.tcp(start), KIN.tcp(goal), atol=1e-9)
    res = planner.plan(goal_joints=goal, start_joints=start, seed=1)
    assert res.ok and res.to_dict()["segments"][0]["kind"] != "rest"
    assert abs(res.stream.q[-1][5] - goal[5]) < 1e-3 and res.stream.duration > 0.5


def test_door_open_planned_from_its_own_end_plans_and_verifies(planner):
    """door_open ends backed away at the pre-grasp stand-off, the goal of its first move: from there the
    first move is a segment at rest, and the rest of the task is planned and verified."""
    home = planner.plan(adl="door_open", seed=1)
    assert home.ok, home
    end = [float(v) for v in home.stream.q[-1]]
    res = planner.plan(adl="door_open", seed=1, start_joints=end)
    assert res.ok and str(res.status) == "success", res.error
    segs, home_segs = res.to_dict()["segments"], home.to_dict()["segments"]
    assert [s["label"] for s in segs] == [s["label"] for s in home_segs]
    assert segs[0]["kind"] == "rest" and segs[0]["duration_s"] == 0.0 and segs[0]["path_notes"]
    assert all(s["duration_s"] > 0 for s in segs[1:])
    # it starts where it was asked to and ends where the task ends (FK of both plans' last setpoints)
    assert np.allclose(res.stream.q[0], end, atol=1e-9)
    assert np.linalg.norm(KIN.tcp(res.stream.q[-1])[:3, 3] - KIN.tcp(home.stream.q[-1])[:3, 3]) < 2e-3
    assert _within_velocity_limits(np.asarray(res.stream.q), res.stream.dt)
