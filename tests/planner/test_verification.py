"""Verification of every setpoint: each injected fault yields its reason code; a clean stream passes."""

from dataclasses import replace

import numpy as np
import pytest

from planner.kinematics import Kinematics
from planner.parameterization import parameterize
from planner.path_geometry import build_path
from planner.robot_model import JointLimits, RobotModel
from planner.setpoints import follow, stop_from, ArmState
from planner.verification import verify

from tests.planner.sample_paths import WAYPOINTS

ROBOT = RobotModel.default()
KIN = Kinematics(ROBOT)


@pytest.fixture(scope="module")
def stream():
    return follow(parameterize(WAYPOINTS, payload_kg=1.0))


def _with(limits: JointLimits, **scaled) -> JointLimits:
    return replace(limits, **{k: tuple(v) for k, v in scaled.items()})


class FakeChecker:
    """Duck-typed collision checker: TCP distance to a sphere ('face') and a box-like wall."""

    def __init__(self, face_center, face_radius=0.05, wall_x=None):
        self.c, self.r, self.wall_x = np.asarray(face_center), face_radius, wall_x

    def _p(self, Q):
        return KIN.tcp_batch(np.atleast_2d(Q))[:, :3, 3]

    def region_distances(self, Q):
        p = self._p(Q)
        return {"face": np.linalg.norm(p - self.c, axis=1) - self.r, "chest": np.full(len(p), 2.0)}

    def clearances(self, Q):
        d = self.region_distances(Q)["face"]
        if self.wall_x is not None:
            d = np.minimum(d, self.wall_x - self._p(Q)[:, 0])
        return d

    def states_valid(self, Q):
        return self.clearances(Q) > 0.01


def _far_checker():
    return FakeChecker(face_center=(5.0, 5.0, 5.0))


def _mid_face():
    path = build_path(WAYPOINTS)
    a, b = path.path_interval
    return KIN.tcp(path(0.45 * (a + b)))[:3, 3] + np.array([0.0, 0.0, 0.12])


def test_clean_stream_passes_with_figures(stream):
    r = verify(stream, ROBOT, payload_kg=1.0, checker=_far_checker(), goal=WAYPOINTS[-1])
    assert r.ok and r.reason == "ok" and r.failures == ()
    assert r.n_setpoints == len(stream)
    assert r.goal_error_m < 1e-9 and r.goal_error_rad < 1e-9
    assert r.min_clearance_m > 1.0
    # Energy and peak torque against an independent integral of the RNEA torques.
    from planner.dynamics import Dynamics

    tau = Dynamics(ROBOT, 1.0).inverse_dynamics_batch(stream.q, stream.qd, stream.qdd)
    p = np.abs(tau * stream.qd).sum(axis=1)
    assert r.energy_j == pytest.approx(np.trapezoid(p, stream.t), rel=1e-9)
    np.testing.assert_allclose(r.peak_torque_nm, np.abs(tau).max(axis=0))
    assert set(r.to_dict()) >= {"ok", "reason", "peak_torque_nm", "energy_j", "min_clearance_m", "goal_error_m"}


def test_tightened_torque_limit_is_caught(stream):
    r0 = verify(stream, ROBOT, payload_kg=1.0)
    tight = _with(ROBOT.limits, torque=np.array(r0.peak_torque_nm) * 0.9)
    r = verify(stream, ROBOT, tight, payload_kg=1.0)
    assert not r.ok and r.reason == "torque_limit"
    # The same stream with a heavier payload than it was made for also fails somewhere.
    heavy = verify(stream, ROBOT, _with(ROBOT.limits, torque=np.array(r0.peak_torque_nm) * 1.01), payload_kg=3.0)
    assert heavy.reason == "torque_limit"


@pytest.mark.parametrize(
    "field,code", [("velocity", "velocity_limit"), ("acceleration", "acceleration_limit"), ("jerk", "jerk_limit")]
)
def test_tightened_derivative_limits_are_caught(stream, field, code):
    lim = ROBOT.limits
    tight = _with(lim, **{field: np.array(getattr(lim, field)) * 0.4})
    r = verify(stream, ROBOT, tight, payload_kg=1.0)
    assert not r.ok and code in r.failures


def test_joint_limits(stream):
    lim = ROBOT.limits
    upper = np.array(lim.upper)
    upper[0] = 1.0  # joint 1 reaches 1.2 rad on this path
    r = verify(stream, ROBOT, _with(lim, upper=upper), payload_kg=1.0)
    assert r.reason == "joint_limits"


def test_collision_and_clearance(stream):
    p = KIN.tcp_batch(stream.q)[:, :3, 3]
    wall = float(np.percentile(p[:, 0], 80))  # a wall the TCP crosses
    r = verify(stream, ROBOT, payload_kg=1.0, checker=FakeChecker((5, 5, 5), wall_x=wall))
    assert r.reason == "collision"
    assert r.min_clearance_m < 0


def test_speed_limit_near_the_face():
    checker = FakeChecker(_mid_face())
    fast = follow(parameterize(WAYPOINTS, payload_kg=0.5))
    r = verify(fast, ROBOT, payload_kg=0.5, checker=checker)
    assert r.reason == "speed_limit" and r.max_speed_by_region_mps["face"] > 0.15
    slow = follow(parameterize(WAYPOINTS, payload_kg=0.5, region_distances=checker.region_distances))
    r = verify(slow, ROBOT, payload_kg=0.5, checker=checker, goal=WAYPOINTS[-1])
    assert r.ok, r.detail
    assert 0.0 < r.max_speed_by_region_mps["face"] <= 0.15
    # Independent: TCP speed from finite differences of pinocchio FK where the face is near.
    P = np.array([KIN.tcp(q)[:3, 3] for q in slow.q])
    v = np.linalg.norm(np.diff(P, axis=0), axis=1) / slow.dt
    near = checker.region_distances(slow.q)["face"] < 0.3
    assert v[near[1:] | near[:-1]].max() <= 0.15 + 1e-9


def test_goal_not_reached(stream):
    other = WAYPOINTS[-1] + np.array([0, 0, 0, 0, 0, 0.02])  # 1.1 deg about the tool axis
    r = verify(stream, ROBOT, payload_kg=1.0, goal=other)
    assert r.reason == "goal_not_reached" and r.goal_error_rad > np.radians(0.5)
    pose = KIN.tcp(WAYPOINTS[-1]).copy()
    pose[2, 3] += 0.002
    assert verify(stream, ROBOT, payload_kg=1.0, goal=pose).reason == "goal_not_reached"
    assert verify(stream, ROBOT, payload_kg=1.0, goal=KIN.tcp(WAYPOINTS[-1])).ok


def test_inconsistent_streams_are_rejected(stream):
    lying = replace(stream, qd=stream.qd * 1.1)
    assert verify(lying, ROBOT, payload_kg=1.0).reason == "inconsistent_stream"
    q = stream.q.copy()
    q[len(q) // 2, 2] += 1e-3  # a 1 mrad glitch in one setpoint
    assert verify(replace(stream, q=q), ROBOT, payload_kg=1.0).reason == "inconsistent_stream"
    moving = replace(stream, q=stream.q[:-50], qd=stream.qd[:-50], qdd=stream.qdd[:-50], t=stream.t[:-50])
    assert verify(moving, ROBOT, payload_kg=1.0).reason == "inconsistent_stream"
    nan = stream.q.copy()
    nan[3, 0] = np.nan
    assert verify(replace(stream, q=nan), ROBOT, payload_kg=1.0).reason == "inconsistent_stream"


def test_stop_stream_verifies(stream):
    k = len(stream) // 2
    s = stop_from(ArmState.of(stream.q[k], stream.qd[k], stream.qdd[k]))
    assert verify(s, ROBOT, payload_kg=1.0).ok


def test_frames_are_computed_once_and_reports_match_the_reference_checker(stream, monkeypatch):
    """With a real checker, verification runs FK once for the whole stream (shared by clearance,
    validity, region distances, speed and goal) and reports what the numpy reference checker gives."""
    from planner.collision import CollisionChecker

    compiled = CollisionChecker("default")
    reference = CollisionChecker("default", compiled=False)
    want = verify(stream, ROBOT, payload_kg=1.0, checker=reference, goal=WAYPOINTS[-1])
    calls = []
    real = Kinematics.frames_batch
    monkeypatch.setattr(Kinematics, "frames_batch", lambda self, Q: calls.append(len(Q)) or real(self, Q))
    monkeypatch.setattr(Kinematics, "tcp_batch", lambda self, Q: pytest.fail("TCP FK recomputed"))
    got = verify(stream, ROBOT, payload_kg=1.0, checker=compiled, goal=WAYPOINTS[-1])
    assert calls == [len(stream)]
    assert (got.ok, got.reason, got.failures) == (want.ok, want.reason, want.failures)
    assert got.min_clearance_m == pytest.approx(want.min_clearance_m, abs=1e-5)
    assert got.min_clearance_m <= want.min_clearance_m + 1e-12
    assert got.max_tcp_speed_mps == pytest.approx(want.max_tcp_speed_mps, rel=1e-12)
    assert got.max_speed_by_region_mps == pytest.approx(want.max_speed_by_region_mps, rel=1e-12)
    assert got.goal_error_m == pytest.approx(want.goal_error_m, abs=1e-12)
