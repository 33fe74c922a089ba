import json
import math

import pytest

from core import requests as R
from core.errors import InvalidInput
from service import protocol as P


def err(model, payload):
    with pytest.raises(InvalidInput) as e:
        P.parse(model, payload)
    return e.value.to_dict()["error"]


def test_valid_plan_request_keeps_only_given_keys():
    req = P.parse(R.PlanRequest, b'{"joints": [0, 0.1, -0.2, 0, 0.5, 1], "seed": 3, "payload_kg": 1}')
    assert R.planner_document(req) == {"joints": [0, 0.1, -0.2, 0, 0.5, 1], "seed": 3, "payload_kg": 1.0}


@pytest.mark.parametrize("payload, field", [
    (b'{"joints": [0, 0, 0, 0, 0, NaN]}', "joints[5]"),
    (b'{"joints": [0, 0, 0, 0, 0, Infinity]}', "joints[5]"),
    (b'{"joints": [0, 0, 0, 0, 0]}', "joints"),
    (b'{"joints": [0, 0, 0, 0, 0, "x"]}', "joints[5]"),
    (b'{"joints": [0, 0, 0, 0, 0, 0], "colour": "red"}', "colour"),
    (b'{"joints": [0, 0, 0, 0, 0, 0], "seed": 1.5}', "seed"),
    (b'{"joints": [0, 0, 0, 0, 0, 0], "payload_kg": -1}', "payload_kg"),
    (b'{"adl": "table_pick", "frame": "base"}', "(document)"),
    (b'{"pose": {"position": [0.3, 0, 0.2]}}', "pose"),
    (b'{"pose": {"position": [0.3, 0, 0.2], "rpy": [0, 0, 0]}, "frame": "moon"}', "frame"),
])
def test_invalid_plan_requests_name_the_field_and_fix(payload, field):
    e = err(R.PlanRequest, payload)
    assert e["code"] == "invalid_request"
    assert e["detail"]["errors"][0]["field"] == field
    assert e["message"].startswith(field) and e["detail"]["errors"][0]["fix"]


@pytest.mark.parametrize("payload, code", [(b"", "invalid_json"), (b"[1, 2]", "invalid_json"),
                                           (b"{not json", "invalid_json"), (b"\xff\xfe", "invalid_json"),
                                           (b'{"a": "' + b"x" * (R.MAX_PAYLOAD_BYTES + 1) + b'"}', "request_too_large")])
def test_undecodable_payloads(payload, code):
    assert err(R.PlanRequest, payload)["code"] == code


def test_goal_needs_exactly_one_target():
    assert "exactly one goal" in err(R.PlanRequest, b'{"adl": "a", "joints": [0,0,0,0,0,0]}')["message"]
    assert "exactly one goal" in err(R.PlanRequest, b'{"seed": 1}')["message"]


def test_feasibility_execute_stop_status():
    assert len(P.parse(R.FeasibilityRequest, b'{"goals": [{"adl": "table_pick"}, {"joints": [0,0,0,0,0,0]}]}').goals) == 2
    assert err(R.FeasibilityRequest, b'{"goals": []}')["detail"]["errors"][0]["field"] == "goals"
    assert err(R.FeasibilityRequest, b'{"goals": [{"adl": "x", "bogus": 1}]}')["detail"]["errors"][0]["field"] == "goals[0].bogus"
    assert P.parse(P.ExecuteRequest, b'{"plan_id": "abc-1"}').connect is True
    assert err(P.ExecuteRequest, b'{"plan_id": "../etc"}')["detail"]["errors"][0]["field"] == "plan_id"
    assert err(P.ExecuteRequest, b'{"plan_id": 5}')["detail"]["errors"][0]["field"] == "plan_id"
    assert P.parse(P.StopRequest, None).reason is None
    assert P.parse(P.StatusRequest, b"{}") == P.StatusRequest()
    assert err(P.StatusRequest, b'{"x": 1}')["code"] == "invalid_request"


def test_pose_quaternion_not_zero():
    e = err(R.PlanRequest, b'{"pose": {"position": [0.3, 0, 0.2], "quaternion_wxyz": [0, 0, 0, 0]}}')
    assert "zero quaternion" in e["message"]
    assert not math.isnan(P.parse(R.PlanRequest, b'{"pose": {"position": [0.3, 0, 0.2], "rpy": [0, 3, 0]}}').pose.rpy[1])


# -- feasibility goal-set options (issue 6 §2: fan-out carries what a local run takes) -------------------

def test_feasibility_request_takes_the_goal_set_options():
    req = P.parse(R.FeasibilityRequest, b'{"seed": 4, "mode": "reach", "mounts": {"high": {"position": [0.18, -0.41, 0.7]}},'
                                        b' "goals": [{"id": "a", "adl": "table_pick", "mode": "plan", "seed": 2, "user_size": "p95",'
                                        b' "mount": "high", "time_budget_s": 2}, {"joints": [0, 0, 0, 0, 0, 0], "mount":'
                                        b' {"id": "low", "position": [0.18, -0.41, 0.5], "rpy": [0, 0, 0], "side": "left"}},'
                                        b' {"joints": [0, 0, 0, 0, 0, 0], "mount": "default", "user_size": "p05_female"}]}')
    g = req.goals
    assert (g[0].mode, g[0].seed, g[0].user_size, g[0].mount) == ("plan", 2, "p95", "high")
    assert g[1].mount.side == "left" and g[2].mount == "default" and req.seed == 4 and req.mode == "reach"
    # the planner gets the document as sent (ints stay ints: a goal's plan_id equals the local run's)
    doc = R.planner_document(req)
    assert doc["goals"][1]["joints"] == [0, 0, 0, 0, 0, 0] and doc["goals"][0]["time_budget_s"] == 2
    assert R.planner_document(P.parse(R.FeasibilityRequest, b'{"goals": [{"adl": "feed", "seed": null}]}')) == {"goals": [{"adl": "feed"}]}


@pytest.mark.parametrize("goal, field, says", [
    ({"adl": "feed", "mode": "fast"}, "goals[0].mode", "'plan' or 'reach'"),
    ({"adl": "feed", "seed": "1"}, "goals[0].seed", "integer"),
    ({"adl": "feed", "seed": 1.5}, "goals[0].seed", "integer"),
    ({"adl": "feed", "seed": -1}, "goals[0].seed", "greater than or equal"),
    ({"adl": "feed", "user_size": "p42"}, "goals[0].user_size", "'p05'"),
    ({"adl": "feed", "mount": "nowhere"}, "goals[0].mount", "unknown mount 'nowhere'"),
    ({"adl": "feed", "mount": 5}, "goals[0].mount", "dictionary"),
    ({"adl": "feed", "mount": {"position": [0.1, 0.2]}}, "goals[0].mount.position", "at least 3"),
    ({"adl": "feed", "mount": {"position": [0.1, 0.2, 0.3], "side": "up"}}, "goals[0].mount.side", "'left' or 'right'"),
    ({"adl": "feed", "mount": {"position": [0.1, 0.2, 0.3], "height": 1}}, "goals[0].mount.height", "Extra inputs"),
])
def test_feasibility_options_are_validated_naming_the_field(goal, field, says):
    e = err(R.FeasibilityRequest, json.dumps({"goals": [goal]}).encode())
    assert e["code"] == "invalid_request"
    first = e["detail"]["errors"][0]
    assert first["field"] == field and says in first["problem"] and first["fix"], e
    assert e["message"].startswith(field)


def test_feasibility_top_level_options_are_validated():
    assert err(R.FeasibilityRequest, b'{"goals": [{"adl": "feed"}], "mode": "x"}')["detail"]["errors"][0]["field"] == "mode"
    assert err(R.FeasibilityRequest, b'{"goals": [{"adl": "feed"}], "seed": true}')["detail"]["errors"][0]["field"] == "seed"
    e = err(R.FeasibilityRequest, b'{"goals": [{"adl": "feed"}], "mounts": {"m": {"rpy": [0, 0, 0]}}}')
    assert e["detail"]["errors"][0]["field"] == "mounts.m.position"


def test_user_sizes_match_the_anthropometry_file():
    import yaml

    from collision_models.builders import ANTHRO_FILE

    doc = yaml.safe_load(open(ANTHRO_FILE))
    assert set(R.USER_SIZES) == set(doc["sizes"]) | set(doc["aliases"])
