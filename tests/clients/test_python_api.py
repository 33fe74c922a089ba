"""Python API ergonomics: PlanResult prints as one line and saves its trajectory file; Planner.plan
takes the CLI's flag names as keyword arguments, and they mean the same request as the document."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest

from core.errors import InvalidInput
from planner.api import Planner, request_from_flags

START = [0.3, -0.5, -1.0, 0.0, 1.5, 0.0]


@pytest.fixture(scope="module")
def planner():
    return Planner()


def test_keywords_and_document_are_the_same_request(planner):
    a = planner.plan(goal_joints=START, seed=3)
    b = planner.plan({"joints": START, "seed": 3})
    assert a.ok and b.ok and a.plan_id == b.plan_id
    np.testing.assert_array_equal(a.stream.q, b.stream.q)
    # a position without orientation: the tool pointing down, as `adl-motion plan`
    assert request_from_flags(goal_position=[0.35, 0.0, 0.25]) == {"pose": {"position": [0.35, 0.0, 0.25],
                                                                            "rpy": [math.pi, 0.0, 0.0]}}
    assert request_from_flags(adl="table_pick", start_joints=START, payload_kg=0.2, frame="base") == \
        {"adl": "table_pick", "start": START, "payload_kg": 0.2, "frame": "base"}


def test_bad_keywords_are_structured_errors(planner):
    with pytest.raises(InvalidInput) as e:
        planner.plan(goal_joint=START)
    assert e.value.code == "invalid_arguments" and "goal_joints" in e.value.message
    with pytest.raises(InvalidInput):
        planner.plan({"joints": START}, seed=1)


def test_repr_is_one_line_and_save_writes_the_trajectory_file(planner, tmp_path):
    res = planner.plan(goal_joints=START)
    r = repr(res)
    assert "\n" not in r and len(r) < 200 and res.plan_id in r and "setpoints" in r
    path = res.save(tmp_path / "t.json")
    doc = json.loads(path.read_text())
    assert doc == json.loads(json.dumps(res.trajectory()))
    assert len(doc["q"]) == len(res.stream.q) and doc["plan_id"] == res.plan_id
    np.testing.assert_allclose(doc["q"][-1], START, atol=1e-6)
    bad = planner.plan(goal_joints=START, payload_kg=10.0)  # over the 5 kg rating: refused
    assert not bad.ok and bad.reason == "payload_limit"
    assert "\n" not in repr(bad) and "payload_limit" in repr(bad)
