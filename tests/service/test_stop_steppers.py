"""The executor's last-resort stops replay verified rows with ``StopStepper``'s ``step()`` (one stepper for
the stops on the plan's stream, ``PathStopPlanner.stream_stepper``; ``_StreamStepper`` for ruckig's stop
from the last setpoint sent). Oracle: the stream's own rows, and ruckig's stop computed directly."""

from __future__ import annotations

import numpy as np

from planner.robot_model import RobotModel
from planner.setpoints import ArmState, chain, connect, stop_from
from planner.stopping import STREAM, PathStopPlanner
from service.executor import _StreamStepper

ROBOT = RobotModel.default()
A = np.array([0.3, -0.4, -1.1, 0.0, 1.5, 0.2])


def _drain(stepper, limit=100000):
    rows = []
    for _ in range(limit):
        q, qd, qdd, done = stepper.step()
        rows.append((q, qd, qdd))
        if done:
            return rows
    raise AssertionError("the stepper never finished")


def test_the_stream_to_rest_is_the_stream_s_own_rows_and_a_point_at_rest_streams_no_motion():
    # two moves, at rest in between: the stream to rest from inside the first ends at the junction
    s = chain([connect(ArmState.at_rest(A), A + 0.2), connect(ArmState.at_rest(A + 0.2), A)])
    stops = PathStopPlanner.for_stream(s, ROBOT.limits, robot=ROBOT)
    k, junction = 40, int(np.flatnonzero(~s.qd.any(axis=1) & ~s.qdd.any(axis=1))[1])
    st = stops.stream_stepper(k)
    assert st.method is STREAM
    rows = _drain(st)
    assert len(rows) == junction - k
    for i, (q, qd, qdd) in enumerate(rows, start=k + 1):
        np.testing.assert_array_equal(q, s.q[i])
        np.testing.assert_array_equal(qd, s.qd[i])
        np.testing.assert_array_equal(qdd, s.qdd[i])
    still = _drain(stops.stream_stepper(junction))  # at rest: it stays there
    assert len(still) == 1 and np.array_equal(still[0][0], s.q[junction]) and not still[0][1].any()


def test_ruckig_s_stop_is_replayed_after_its_first_row():
    moving = connect(ArmState.at_rest(A), A + 0.3)
    state = ArmState.of(moving.q[60], moving.qd[60], moving.qdd[60])
    stop = stop_from(state, ROBOT.limits)
    rows = _drain(_StreamStepper(stop))
    assert len(rows) == len(stop) - 1
    np.testing.assert_array_equal(np.array([r[0] for r in rows]), stop.q[1:])
    assert not rows[-1][1].any() and not rows[-1][2].any()
