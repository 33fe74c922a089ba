"""The simulated arm's controller on MuJoCo, offline (no zenoh): tracking, limits, watchdog."""

import numpy as np
import pytest

from clients.sim_arm import AT_REST_RAD_S, ArmController, ClearRefused, MujocoBackend, Setpoint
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
    assert arm.mode == "fault" and arm.fault["reason"] == events[0]["reason"] and arm.fault["seq"] == 201
    assert events[1]["event"] == "fault" and events[1]["check"] == arm.fault["check"]
    for _ in range(400):
        if any(e["event"] == "at_rest" for e in arm.cycle(None)):
            break
    q_now, qd_now = arm.backend.read()
    # stopped, and the fault latched (as on the xArm controller): only a clear-fault request ends it
    assert arm.mode == "fault" and np.abs(qd_now).max() < 0.05 and arm.fault["reason"] == events[0]["reason"]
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


def test_a_new_execution_numbered_anew_is_applied(arm):
    """A restarted streamer numbers its setpoints from 0 again: a new execution's are not stale."""
    q0 = arm.backend.read()[0]
    arm.cycle(Setpoint("old", 500, q0, np.zeros(6), np.zeros(6)))
    arm.cycle(Setpoint("new", 1, q0 + 0.001, np.zeros(6), np.zeros(6)))
    assert arm.applied_seq == 1 and arm.stats.accepted == 2 and arm.mode != "fault"


def _fault_at_speed(arm):
    """A rejected setpoint (a jump) at 200 cycles into a quintic: the arm brakes from speed."""
    _, Q, QD, QDD = quintic(np.zeros(6), GOAL, 2.5)
    feed(arm, Q[:200], QD[:200], QDD[:200])
    arm.cycle(Setpoint("x", 201, Q[200] + np.array([0.2, 0, 0, 0, 0, 0]), QD[200], QDD[200]))
    assert arm.mode == "fault" and arm.fault["check"] == "jump" and arm.fault["joint"] == 1


def test_a_fault_is_kept_setpoints_refused_until_cleared_at_rest(arm):
    _fault_at_speed(arm)
    with pytest.raises(ClearRefused) as moving:  # still braking
        arm.clear_fault()
    assert moving.value.code == "arm_moving" and moving.value.detail["max_qd_rad_s"] > AT_REST_RAD_S
    for _ in range(400):
        arm.cycle(None)
    q_rest = arm.backend.read()[0]
    # at rest, still in fault: a setpoint where the arm stands is refused too
    accepted = arm.stats.accepted
    arm.cycle(Setpoint("x", 300, q_rest, np.zeros(6), np.zeros(6)))
    assert arm.mode == "fault" and arm.stats.accepted == accepted
    reply = arm.clear_fault()
    assert reply["ok"] and reply["mode"] == "idle" and reply["cleared"]["check"] == "jump"
    assert arm.mode == "idle" and arm.fault is None and np.allclose(arm.ref[0], q_rest) and not np.any(arm.ref[1])
    with pytest.raises(ClearRefused) as again:
        arm.clear_fault()
    assert again.value.code == "arm_not_in_fault" and again.value.detail["mode"] == "idle"
    # the next motion runs: a quintic from where the arm stopped, tracked without a rejection
    _, Q, QD, QDD = quintic(q_rest, q_rest + np.array([-0.3, 0.2, 0, 0, 0, 0]), 1.5)
    feed(arm, Q, QD, QDD, seq0=301)
    assert arm.stats.accepted == accepted + len(Q) and arm.mode in ("tracking", "idle")


def test_a_clear_is_refused_while_tracking(arm):
    _, Q, QD, QDD = quintic(np.zeros(6), GOAL, 2.5)
    feed(arm, Q[:100], QD[:100], QDD[:100])
    with pytest.raises(ClearRefused) as e:
        arm.clear_fault()
    assert e.value.code == "arm_not_in_fault" and e.value.detail["mode"] == "tracking"
    assert e.value.to_dict()["error"]["code"] == "arm_not_in_fault"


def test_a_watchdog_stop_then_a_resumed_stream_is_a_fault_with_its_reason(arm):
    """The stall of the demo: no setpoint for the watchdog's cycles, the arm stops itself, then the stream
    resumes where it was (too far from the stopped reference): rejected, a fault that stays."""
    _, Q, QD, QDD = quintic(np.zeros(6), GOAL, 2.5)
    feed(arm, Q[:300], QD[:300], QDD[:300])
    for _ in range(60):
        arm.cycle(None)
    assert arm.stats.watchdog_stops == 1
    feed(arm, Q[300:310], QD[300:310], QDD[300:310], seq0=301)
    assert arm.mode == "fault" and arm.fault["check"] == "jump" and arm.fault["mode_before"] in ("stopping", "idle")


def test_an_arm_run_in_process_leaves_its_callers_thread_as_it_found_it():
    """run_sim_arm raises the calling thread to SCHED_FIFO and nice -10 for its 250 Hz loop; when it returns
    or fails (here: no service), the thread's policy, priority, nice value and the interpreter's switch
    interval are back. A test process left real-time made every browser it started later real-time too."""
    import os
    import sys
    import threading

    from clients.sim_arm import run_sim_arm
    from core.errors import AdlMotionError
    from harness.procs import free_port
    from service.config import boost_priority, realtime_thread, restored_scheduling

    seen = {}

    def state():
        return (os.sched_getscheduler(0), os.sched_getparam(0).sched_priority, os.getpriority(os.PRIO_PROCESS, 0),
                sys.getswitchinterval())

    def caller():  # a thread of its own: the policy is per thread, and the main thread's signal handlers stay pytest's
        seen["before"] = state()
        with restored_scheduling():
            boost_priority()
            seen["raised"] = realtime_thread(5)
            seen["inside"] = state()
        seen["after_block"] = state()
        try:
            run_sim_arm(connect=f"tcp/127.0.0.1:{free_port()}", wait_s=0.2)
        except AdlMotionError as e:
            seen["error"] = e.code
        seen["after_arm"] = state()

    t = threading.Thread(target=caller)
    t.start()
    t.join(60)
    assert seen["error"] == "service_unavailable"
    if seen["raised"]:  # this machine lets us raise it (CAP_SYS_NICE): the block really changed it
        assert seen["inside"][0] == os.SCHED_FIFO and seen["inside"] != seen["before"]
    assert seen["after_block"] == seen["before"] and seen["after_arm"] == seen["before"]
