"""The peer-comparison problem file is valid: no peer installation needed, no timing asserted."""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pytest

from core.poses import Pose
from planner.collision import AttachedObject, CollisionChecker
from planner.robot_model import RobotModel

PROBLEMS = Path(__file__).resolve().parents[2] / "bench" / "peers" / "problems.json"
REGIONS = {"floor", "table", "shelf", "closet", "user_front"}


@pytest.fixture(scope="module")
def doc():
    return json.loads(PROBLEMS.read_text())


def test_count_regions_and_unique_ids(doc):
    probs = doc["problems"]
    assert len(probs) >= 50 and doc["count"] == len(probs)
    assert len({p["id"] for p in probs}) == len(probs)
    assert REGIONS <= {p["group"] for p in probs}
    assert any(p["group"] == "adl" for p in probs)


def test_every_start_and_goal_is_within_limits_and_collision_free(doc):
    robot = RobotModel.default()
    lo, hi = np.array(robot.limits.lower), np.array(robot.limits.upper)
    checkers = {}
    for p in doc["problems"]:
        Q = np.array([p["start"], p["goal"]], float)
        assert Q.shape == (2, 6) and np.all(np.isfinite(Q)), p["id"]
        assert np.all(Q >= lo) and np.all(Q <= hi), p["id"]
        # the peers get J1/J4/J6 limited to +-pi
        assert np.all(np.abs(Q[:, [0, 3, 5]]) <= math.pi + 1e-9), p["id"]
        att = p.get("attached")
        key = (p["scene"], json.dumps(att, sort_keys=True), json.dumps(p.get("allow") or []))
        if key not in checkers:
            objs = () if att is None else (AttachedObject(att["name"], att["shape"], tuple(att["size"]),
                                                          Pose.from_dict(att["pose"]), att["margin_m"]),)
            checkers[key] = CollisionChecker(p["scene"], robot, attached=objs,
                                             allow=tuple(tuple(x) for x in p.get("allow") or []))
        assert checkers[key].states_valid(Q).all(), f"{p['id']}: start or goal in collision"
