"""The simulated arm's controller on MuJoCo, offline (no zenoh): tracking, limits, watchdog."""

import numpy as np
import pytest

from clients.sim_arm import ArmController, MujocoBackend, Setpoint
from harness.fake_planner import quintic
from planner.robot_model import RobotModel

LIM = RobotModel.default().limits
GOAL = np.array([1.0, -0.5, -0.8, 1.0, 0.8, 1.5])


@pytest.fixture
def arm():
    return ArmController(MujocoBackend())


def feed(ctl, Q, QD, QDD, seq0=1):
    errs = []
    for k in range(len(Q)):
        ctl.cycle(Setpoint("x", seq0 + k, Q[k], QD[k], QDD[k]))
        errs.append(ctl.tracking_error)
    return errs


def test_tracks_a_quintic_with_bounded_error(arm):
    _, Q, QD, QDD = quintic(np.zeros(6), GOAL, 2.5)
    errs = feed(arm, Q, QD, QDD)
    for _ in range(50):
        arm.cycle(None)
    q, qd = arm.backend.read()
    assert max(errs) < 0.01 and np.abs(q - GOAL).max() < 1e-3 and np.abs(qd).max() < 1e-2
    assert arm.stats.rejected == 0 and arm.mode == "idle" and not arm.backend.saturated


@pytest.mark.parametrize("mutate, words", [
    (lambda q, qd: (q + np.array([0, 0, 1.0, 0, 0, 0]), qd), "position"),
    (lambda q, qd: (q, qd + np.array([5.0, 0, 0, 0, 0, 0])), "velocity"),
    (lambda q, qd: (q + np.array([0.2, 0, 0, 0, 0, 0]), qd), "jumps"),
    (lambda q, qd: (q * np.nan, qd), "non-finite"),
])
def test_rejects_and_reports_bad_setpoints_then_stops(arm, mutate, words):
    _, Q, QD, QDD = quintic(np.zeros(6), GOAL, 2.5)
    feed(arm, Q[:200], QD[:200], QDD[:200])
    q, qd = mutate(Q[200], QD[200])
    events = arm.cycle(Setpoint("x", 201, q, qd, QDD[200]))
    assert events[0]["event"] == "setpoint_rejected" and words in events[0]["reason"]
    assert arm.mode == "fault"
    for _ in range(400):
        arm.cycle(None)
        if arm.mode == "idle":
            break
    q_now, qd_now = arm.backend.read()
    assert arm.mode == "idle" and np.abs(qd_now).max() < 0.05
    assert LIM.within_position(q_now)


def test_watchdog_three_missed_cycles_jerk_limited_stop(arm):
    _, Q, QD, QDD = quintic(np.zeros(6), GOAL, 2.5)
    feed(arm, Q[:300], QD[:300], QDD[:300])
    events = [arm.cycle(None) for _ in range(3)]
    assert events[2] and events[2][0]["event"] == "watchdog_stop" and arm.mode == "stopping"
    refs = []
    for _ in range(500):
        arm.cycle(None)
        refs.append(arm.ref[2].copy())
        if arm.mode == "idle":
            break
    assert arm.mode == "idle" and np.abs(np.array(refs)).max() <= max(LIM.acceleration) * 1.001
    assert np.abs(arm.backend.read()[1]).max() < 0.05


def test_stale_and_repeated_setpoints_are_ignored(arm):
    q0 = arm.backend.read()[0]
    arm.cycle(Setpoint("x", 5, q0, np.zeros(6), np.zeros(6)))
    arm.cycle(Setpoint("x", 5, q0 + 0.001, np.zeros(6), np.zeros(6)))
    arm.cycle(Setpoint("x", 4, q0 + 0.001, np.zeros(6), np.zeros(6)))
    assert arm.applied_seq == 5 and arm.stats.accepted == 1
