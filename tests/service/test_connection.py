"""The connection from the arm's state to a plan's start (service.executor.verified_connection), in process.

Oracles: the independent FK of tests/independent.py for the tool speed; python-fcl through the scene's
checker for the states passed; the model's torque limits for the verifier's torque facts.
"""

from __future__ import annotations

import numpy as np
import pytest

from planner.api import Planner
from planner.dynamics import Dynamics
from planner.kinematics import Kinematics
from planner.speed_limits import RegionSpeedLimits
from planner.stages import ConnectionStage
from planner.robot_model import RobotModel
from service.executor import ExecutorConfig, StartRefused, StateInvalid, parse_state, verified_connection
from tests.independent import fk_frames

ROBOT = RobotModel.default()
REST = np.array([0.3, -0.4, -1.1, 0.0, 1.5, 0.2])
CFG = ExecutorConfig()


@pytest.fixture(scope="module")
def pipe():
    return Planner().pipeline("default")


def _tcp_speed(Q, dt=0.004):
    off = np.append(np.asarray(ROBOT.tool.tcp_xyz, float), 1.0)
    P = np.array([(fk_frames(q)[5] @ off)[:3] for q in Q])
    return np.linalg.norm(np.diff(P, axis=0), axis=1) / dt


@pytest.mark.parametrize("offset", [0.09, 0.01, 1e-4, 0.0])
def test_a_connection_of_any_size_starts_at_the_arm_ends_at_rest_at_the_start_and_is_verified(pipe, offset):
    start = REST + offset
    stream, report = verified_connection(REST, np.zeros(6), start, pipe, 0.0, CFG)
    assert report.ok and report.n_setpoints == len(stream) >= 2
    assert np.array_equal(stream.q[0], REST) and np.array_equal(stream.q[-1], start)
    assert not stream.qd[-1].any() and not stream.qdd[-1].any()
    lim = pipe.speed_limits.for_segment(pipe.robot, 0.0).speed_limit(pipe.checker.region_distances(stream.q))
    assert np.all(_tcp_speed(stream.q) <= np.minimum(lim[1:], lim[:-1]) * (1 + 1e-3))
    assert np.all(pipe.checker.states_valid(stream.q))


def test_the_arm_s_measured_velocity_is_the_connection_s_first_state(pipe):
    qd = np.array([0.02, -0.01, 0.0, 0.03, 0.0, -0.02])
    stream, report = verified_connection(REST, qd, REST + 0.02, pipe, 0.0, CFG)
    assert report.ok and np.allclose(stream.qd[0], qd)


def test_a_connection_over_the_torque_limit_is_refused_with_the_verifier_s_facts(pipe):
    with pytest.raises(StartRefused) as e:
        verified_connection(REST, np.zeros(6), REST + [0.05, 0, 0, 0, 0, 0], pipe, 20.0, CFG)
    d = e.value.to_dict()["error"]
    assert d["code"] == "connection_unverified" and d["detail"]["check"] == "torque_limit"
    f = d["detail"]["facts"]
    assert f["needed_nm"] > f["limit_nm"] == ROBOT.limits.torque[f["joint"] - 1]
    assert isinstance(f["joint"], int) and isinstance(f["setpoint"], int)  # plain JSON numbers


def test_a_connection_through_a_body_is_refused_as_a_collision(pipe):
    # a joint-space straight line from REST across J2/J3 to a pose folded into the base
    into = REST + [0.0, 0.0, 0.0, 0.0, 0.0, 0.0]
    into[1], into[2] = 1.6, -3.0  # within the joint limits, far inside the arm's own envelope / the chair
    assert not pipe.checker.states_valid(into[None])[0]
    with pytest.raises(StartRefused) as e:
        verified_connection(REST, np.zeros(6), into, pipe, 0.0, CFG)
    assert e.value.detail["check"] == "collision"


class _Strict:
    """A stand-in pipeline with no scene and a 0.1 m/s cap everywhere: forces the slow-down."""

    robot = ROBOT
    checker = None
    speed_limits = RegionSpeedLimits(elsewhere_mps=0.1)
    kin = Kinematics(ROBOT)

    def checker_for(self, attached):
        return None

    def dynamics_for(self, payload_kg):
        return Dynamics(ROBOT, payload_kg)

    @property
    def connection(self):
        return ConnectionStage(self)


def test_over_the_speed_limit_the_connection_is_made_again_slower():
    fast, rep_fast = verified_connection(REST, np.zeros(6), REST + 0.09, None, 0.0, CFG)
    assert rep_fast.max_tcp_speed_mps > 0.1
    slow, rep = verified_connection(REST, np.zeros(6), REST + 0.09, _Strict(), 0.0, CFG)
    assert rep.ok and _tcp_speed(slow.q).max() <= 0.1 * (1 + 1e-3) and len(slow) > len(fast)
    with pytest.raises(StartRefused) as e:  # no slow-downs allowed: the verifier's speed_limit
        verified_connection(REST, np.zeros(6), REST + 0.09, _Strict(), 0.0, ExecutorConfig(connect_slowdowns=0))
    assert e.value.detail["check"] == "speed_limit"


GOOD = {"arm_id": "a", "seq": 3, "q": [0.0] * 6, "qd": [0.0] * 6, "mode": "idle", "setpoint_seq": 7}


@pytest.mark.parametrize("change,field", [
    ({"q": [float("nan")] + [0.0] * 5}, "q"), ({"q": [float("inf")] * 6}, "q"), ({"q": [0.0] * 3}, "q"),
    ({"q": [True] * 6}, "q"), ({"q": "000000"}, "q"), ({"qd": None}, "qd"), ({"qd": [0.0] * 7}, "qd"),
    ({"mode": "run"}, "mode"), ({"mode": None}, "mode"), ({"seq": 1.0}, "seq"), ({"seq": True}, "seq"),
    ({"arm_id": "b"}, "arm_id"), ({"setpoint_seq": "7"}, "setpoint_seq"),
])
def test_parse_state_names_the_bad_field(change, field):
    with pytest.raises(StateInvalid) as e:
        parse_state({**GOOD, **change}, "a")
    assert e.value.field == field
    assert parse_state(GOOD, "a")["setpoint_seq"] == 7
    with pytest.raises(StateInvalid):
        parse_state([GOOD], "a")


def _object_points(name: str) -> np.ndarray:
    """Flange-frame points spread over the carried object's whole bounding box (objects.yaml read directly,
    rpy by scipy): the oracle of its speed, independent of the verifier's own corner points."""
    import yaml
    from scipy.spatial.transform import Rotation

    from collision_models.loader import OBJECTS_FILE

    o = yaml.safe_load(OBJECTS_FILE.read_text())["objects"][name]
    size = o["size"]
    half = np.asarray(size) / 2 if o["shape"] == "box" else np.array([size[0], size[0], size[1] / 2])  # or a cylinder
    g = np.linspace(-1, 1, 5)
    local = np.array([[x, y, z] for x in g for y in g for z in g]) * half
    R = Rotation.from_euler("xyz", o["pose"]["rpy"]).as_matrix()
    return local @ R.T + np.asarray(o["pose"]["position"]) + np.asarray(ROBOT.tool.tcp_xyz)


def test_a_connection_carrying_an_object_keeps_the_object_within_the_near_user_speed():
    """A 0.09 rad wrist turn moves the TCP slowly but swings a carried hanger (42 cm wide): the connection to a
    plan whose first segment carries it is slowed until every point of the hanger is within the 0.1 m/s cap."""
    q0 = REST.copy()
    start = REST + [0.0, 0.0, 0.0, 0.09, 0.09, 0.09]
    bare, _ = verified_connection(q0, np.zeros(6), start, _Strict(), 0.0, CFG)
    carried, rep = verified_connection(q0, np.zeros(6), start, _Strict(), 0.0, CFG, attached="hanger")
    pts = _object_points("hanger")

    def fastest(Q):
        P = np.array([(fk_frames(q)[5] @ np.c_[pts, np.ones(len(pts))].T).T[:, :3] for q in Q])
        return float((np.linalg.norm(np.diff(P, axis=0), axis=2) / 0.004).max())

    assert rep.ok and len(carried) > len(bare)
    assert fastest(bare.q) > 0.1  # the check was needed: the hanger was over the cap in the bare connection
    assert fastest(carried.q) <= 0.1 * (1 + 1e-3)
