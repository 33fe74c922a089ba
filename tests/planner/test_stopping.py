"""The path-keeping stop (planner/stopping.py) on real plans, against independent computations:
flange positions by pinocchio FK directly, limits by finite differences of q, torques by pinocchio
RNEA with the payload on the stop's own samples, the quintic pieces by scipy's BPoly."""

import numpy as np
import pinocchio as pin
import pytest
from scipy.interpolate import BPoly

from harness.invariant_cases import polyline_distance
from planner.api import Planner
from planner.kinematics import Kinematics
from planner.robot_model import RobotModel
from planner.setpoints import STOP_JERK_RESERVE, ArmState, connect
from planner.stopping import AT_REST, ON_PATH, RUCKIG, STREAM, PathStopPlanner, StopEnvelope, stop_envelope

ROBOT = RobotModel.default()
LIM = ROBOT.limits.arrays()
TOL = 1e-6
CASES = [
    ("table_pick", {"adl": "table_pick", "seed": 1}),
    ("ground_pick", {"adl": "ground_pick", "seed": 1}),
    ("joints_payload", {"joints": [0.5, -0.3, -0.5, 0.4, 0.3, 0.6], "payload_kg": 1.5, "seed": 3}),
]


@pytest.fixture(scope="module")
def plans():
    p = Planner()
    out = {}
    for name, req in CASES:
        res = p.plan(req)
        assert res.ok, res.to_dict()
        payload = float(res.trajectory().get("payload_kg") or 0.0)
        out[name] = (res.stream, payload, PathStopPlanner.for_stream(res.stream, payload_kg=payload))
    return out


def _flange(model, data, fid, Q):
    out = np.empty((len(Q), 3))
    for i, q in enumerate(Q):
        pin.framesForwardKinematics(model, data, q)
        out[i] = data.oMf[fid].translation
    return out


def _setpoints(stream):
    n = len(stream)
    speed = np.abs(stream.qd).max(axis=1)
    return sorted({0, 1, 2, n - 2, n - 1, int(np.argmax(speed)), *range(3, n - 2, 41)})


def _assert_stop_ok(stop, stream, payload, model, data, fid, path_xyz):
    s = stop.stream
    k = stop.from_setpoint
    np.testing.assert_array_equal(s.q[0], stream.q[k])
    assert np.all(s.qd[-1] == 0) and np.all(s.qdd[-1] == 0), "not at rest"
    # limits as sent and on finite differences of q, joined to the setpoints sent before the stop
    b = max(k - 3, 0)
    Q = np.vstack([stream.q[b:k], s.q])
    QDD = np.vstack([stream.qdd[b:k], s.qdd])
    assert np.all(Q >= LIM["lower"] - 1e-9) and np.all(Q <= LIM["upper"] + 1e-9)
    for n, key in ((1, "velocity"), (2, "acceleration"), (3, "jerk")):
        if len(Q) > n:
            d = np.abs(np.diff(Q, n=n, axis=0)) / s.dt**n
            assert np.all(d <= LIM[key] * (1 + TOL)), (key, k, float(d.max()))
    assert np.all(np.abs(s.qd) <= LIM["velocity"] * (1 + TOL))
    assert np.all(np.abs(s.qdd) <= LIM["acceleration"] * (1 + TOL))
    assert np.all(np.abs(np.diff(QDD, axis=0)) / s.dt <= LIM["jerk"] * (1 + TOL))
    # torque: pinocchio RNEA with the payload at every stop sample
    pm = ROBOT.pin_model_with_payload(payload)
    pd = pm.createData()
    tau = np.array([pin.rnea(pm, pd, q, qd, qdd) for q, qd, qdd in zip(s.q, s.qd, s.qdd)])
    assert np.all(np.abs(tau) <= LIM["torque"] * (1 + 1e-3)), (k, float((np.abs(tau) / LIM["torque"]).max()))
    # on the planned path: every stop flange position within 1 mm of the stream's flange polyline
    if stop.method != RUCKIG:
        dist = polyline_distance(path_xyz, _flange(model, data, fid, s.q))
        assert dist.max() <= 1e-3, (k, float(dist.max()))
    return float(dist.max()) if stop.method != RUCKIG else None


@pytest.mark.parametrize("name", [c[0] for c in CASES])
def test_stops_from_many_setpoints_keep_to_the_path_and_the_limits(plans, name):
    stream, payload, stops = plans[name]
    model = ROBOT.pin_model
    data = model.createData()
    fid = model.getFrameId("flange")
    path_xyz = _flange(model, data, fid, stream.q)
    methods, worst = {}, 0.0
    for k in _setpoints(stream):
        st = stops.stop(k)
        methods[st.method.value] = methods.get(st.method.value, 0) + 1
        d = _assert_stop_ok(st, stream, payload, model, data, fid, path_xyz)
        worst = max(worst, d or 0.0)
        if stops.at_rest(k):
            assert st.method == AT_REST and len(st.stream) == 1
    print(f"\n{name}: {len(stream)} setpoints, stop methods {methods}, max flange distance {worst * 1e3:.4f} mm")
    assert methods.get(RUCKIG.value, 0) == 0  # on real plans the stop keeps to the path
    assert methods.get(ON_PATH.value, 0) + methods.get(STREAM.value, 0) > 0.8 * sum(methods.values())


def test_fastest_setpoint_stops_on_path_promptly(plans):
    for name, (stream, payload, stops) in plans.items():
        k = int(np.argmax(np.abs(stream.qd).max(axis=1)))
        st = stops.stop(k)
        assert st.method in (ON_PATH, STREAM), (name, st.method)
        # never longer than running the stream to its next point at rest
        assert st.duration_s <= (stops.next_rest(k) - k) * stream.dt, name


def test_stop_envelope_from_a_stream(plans):
    stream, payload, stops = plans["table_pick"]
    env = stop_envelope(stream, planner=stops)
    assert isinstance(env, StopEnvelope)
    tcp = ROBOT.pin_model
    data = tcp.createData()
    fid = tcp.getFrameId("tcp")
    xyz = _flange(tcp, data, fid, stream.q)
    speed = np.r_[0.0, np.linalg.norm(np.diff(xyz, axis=0), axis=1) / stream.dt]
    assert env.fastest_setpoint == int(np.argmax(speed))
    assert env.fastest_tcp_speed_mps == pytest.approx(speed.max(), rel=1e-9)
    st = stops.stop(env.fastest_setpoint)
    assert env.stop_duration_s == pytest.approx(st.duration_s)
    moved = _flange(tcp, data, fid, st.stream.q)
    assert env.stop_tcp_distance_m == pytest.approx(np.linalg.norm(np.diff(moved, axis=0), axis=1).sum(), rel=1e-9)
    assert env.worst_stop_duration_s >= env.stop_duration_s and env.off_path_stops == 0
    assert set(env.to_dict()) >= {"stop_duration_s", "stop_tcp_distance_m", "worst_stop_duration_s"}


def test_states_at_and_next_to_the_joint_limits_are_never_clamped():
    """Streams that run into a joint limit (and start at one): stops from their last setpoints keep to
    the stream, so no joint passes its limit and nothing is clamped (a clamp would show as a jump)."""
    lo, hi = LIM["lower"], LIM["upper"]
    cases = [
        (np.array([0.0, 0.0, -1.0, 0.0, 0.5, 0.0]), np.array([hi[0], 0.2, LIM["upper"][2], 1.0, hi[4], 0.0])),
        (np.array([lo[0], lo[1], -1.0, lo[3], lo[4], lo[5]]), np.array([0.0, 0.5, lo[2], 0.0, 0.0, 0.0])),
        (np.array([hi[0] - 0.3, 0.0, -0.5, 0.0, hi[4] - 0.05, hi[5] - 3.0]), np.array([hi[0], 0.0, -0.5, 0.0, hi[4], hi[5]])),
    ]
    for a, b in cases:
        s = connect(ArmState.at_rest(a), b, ROBOT.limits)
        stops = PathStopPlanner(s.q, s.qd, s.qdd, s.dt, ROBOT.limits)
        n = len(s)
        for k in sorted({0, 1, n // 2, int(np.argmax(np.abs(s.qd).max(1))), *range(max(n - 60, 0), n, 3), n - 2, n - 1}):
            st = stops.stop(k)
            Q = np.vstack([s.q[max(k - 3, 0):k], st.stream.q])
            assert np.all(Q >= lo - 1e-12) and np.all(Q <= hi + 1e-12), k
            for order, key in ((1, "velocity"), (2, "acceleration"), (3, "jerk")):
                if len(Q) > order:
                    assert np.all(np.abs(np.diff(Q, n=order, axis=0)) / s.dt**order <= LIM[key] * (1 + TOL)), (key, k)
            assert np.all(st.stream.qd[-1] == 0) and np.all(st.stream.qdd[-1] == 0)
            assert st.method in (ON_PATH, AT_REST, STREAM), (k, st.method)
            assert polyline_distance(s.q, st.stream.q).max() < 1e-5


def _check_stops(s, stops, lim, ks):
    seen = {}
    for k in ks:
        st = stops.stop(k)
        seen[st.method.value] = seen.get(st.method.value, 0) + 1
        Q = np.vstack([s.q[max(k - 3, 0):k], st.stream.q])
        for order, key in ((1, "velocity"), (2, "acceleration"), (3, "jerk")):
            assert np.all(np.abs(np.diff(Q, n=order, axis=0)) / s.dt**order <= lim[key] * (1 + TOL)), (key, k, st.method)
        assert np.all(Q >= lim["lower"]) and np.all(Q <= lim["upper"])
        assert np.all(st.stream.qd[-1] == 0) and np.all(st.stream.qdd[-1] == 0)
        if st.method in (ON_PATH, STREAM):
            assert polyline_distance(s.q, st.stream.q).max() < 1e-5
    return seen


def test_fast_joint_space_connection_stops_on_path():
    s = connect(ArmState.at_rest(np.zeros(6)), np.array([6.0, 0.0, 0.0, 6.0, 0.0, 6.0]), ROBOT.limits)
    stops = PathStopPlanner(s.q, s.qd, s.qdd, s.dt, ROBOT.limits)
    seen = _check_stops(s, stops, LIM, range(1, len(s) - 1, 7))
    print(f"\nfast connection: stop methods {seen}")
    assert seen.get(RUCKIG.value, 0) == 0 and seen.get(ON_PATH.value, 0) > 0


def test_ruckig_fallback_where_the_stream_brakes_at_its_limit_for_long():
    """With acceleration limits of 1 rad/s^2 a full-speed stream brakes at its limit for 3 s: no re-timing
    fits and its own rest point is beyond StopOptions.max_stream_s, so the stop is ruckig's (off the
    path, checked like the others, and within the joint limits)."""
    import dataclasses

    slow = dataclasses.replace(ROBOT.limits, acceleration=(1.0,) * 6, jerk=(10.0,) * 6)
    lim = slow.arrays()
    s = connect(ArmState.at_rest(np.zeros(6)), np.array([6.0, 0.0, 0.0, 6.0, 0.0, 6.0]), slow)
    stops = PathStopPlanner(s.q, s.qd, s.qdd, s.dt, slow)
    seen = _check_stops(s, stops, lim, range(1, len(s) - 1, 23))
    print(f"\nslow-braking connection: stop methods {seen}")
    assert seen.get(RUCKIG.value, 0) > 0 and seen.get(ON_PATH.value, 0) > 0


def test_quintic_pieces_match_scipy_bpoly(plans):
    stream, _, stops = plans["ground_pick"]
    bp = BPoly.from_derivatives(stops.t[:400], np.stack([stream.q[:400], stream.qd[:400], stream.qdd[:400]], axis=1))
    x = np.random.default_rng(0).uniform(0, stops.t[399], 500)
    P, P1, P2 = stops.path(x)
    np.testing.assert_allclose(P, bp(x), atol=1e-12)
    np.testing.assert_allclose(P1, bp.derivative(1)(x), atol=1e-9)
    np.testing.assert_allclose(P2, bp.derivative(2)(x), atol=1e-6)


def test_streams_keep_the_stop_jerk_reserve(plans):
    for stream, _, _ in plans.values():
        j = np.abs(np.diff(stream.qdd, axis=0)) / stream.dt
        assert j.max() <= LIM["jerk"].max() * (1 - STOP_JERK_RESERVE) * (1 + 1e-6)


def test_stepper_streams_the_stop_after_its_first_row(plans):
    stream, _, stops = plans["table_pick"]
    k = len(stream) // 3
    st = stops.stop(k)
    step = stops.stepper(k)
    rows = []
    while True:
        q, qd, qdd, done = step.step()
        rows.append(q)
        if done:
            break
    np.testing.assert_array_equal(np.array(rows), st.stream.q[1:])
    assert step.step()[3]  # stays finished, at rest
    with pytest.raises(IndexError):
        stops.stop(len(stream))


def test_every_plan_reports_its_stop_from_the_fastest_setpoint():
    """The reply's ``stop`` is the stop the executor would stream from the plan's fastest setpoint."""
    from planner.api import Planner

    planner = Planner()
    res = planner.plan({"adl": "table_pick", "seed": 1})
    assert res.ok
    reported = res.to_dict()["stop"]
    fresh = stop_envelope(res.stream, robot=planner.robot, payload_kg=max(s.goal.payload_kg for s in res.segments),
                          stride=None)
    assert reported["fastest_setpoint"] == fresh.fastest_setpoint
    assert reported["stop_duration_s"] == pytest.approx(fresh.stop_duration_s)
    assert reported["method"] != "ruckig" and 0 < reported["stop_duration_s"] < 2.0
    # the fastest setpoint really is the fastest: TCP speed by an independent FK (pinocchio)
    kin = Kinematics(planner.robot)
    p = np.array([kin.tcp(q)[:3, 3] for q in res.stream.q])
    speed = np.linalg.norm(np.diff(p, axis=0), axis=1) / res.stream.dt
    assert int(np.argmax(speed)) + 1 == reported["fastest_setpoint"]


def test_torque_terms_of_the_retiming_are_pinocchio_rnea_at_every_setpoint(plans):
    """g, c, m (torque = v^2 c + a m + g) against pinocchio RNEA with the payload, at every setpoint:
    g = ID(q, 0, 0), c + g = ID(q, qd, qdd), m + g = ID(q, 0, qd)."""
    stream, payload, stops = plans["joints_payload"]
    model = ROBOT.pin_model_with_payload(payload)
    data = model.createData()
    z = np.zeros(6)
    for k in range(0, len(stream), 7):
        q, qd, qdd = stream.q[k], stream.qd[k], stream.qdd[k]
        g = pin.rnea(model, data, q, z, z).copy()
        np.testing.assert_allclose(stops.g[k], g, atol=1e-9, rtol=0)
        np.testing.assert_allclose(stops.c[k] + stops.g[k], pin.rnea(model, data, q, qd, qdd), atol=1e-9, rtol=0)
        np.testing.assert_allclose(stops.m[k] + stops.g[k], pin.rnea(model, data, q, z, qd), atol=1e-9, rtol=0)


def test_envelope_without_stride_is_the_fastest_setpoints_stop(plans):
    stream, payload, stops = plans["ground_pick"]
    env = stop_envelope(stream, planner=stops, stride=None)
    sampled = stop_envelope(stream, planner=stops, stride=len(stream) + 1)  # only setpoint 0, at rest
    assert env.sampled == 0 and env.off_path_stops == 0
    assert env.worst_setpoint == env.fastest_setpoint and env.worst_stop_duration_s == env.stop_duration_s
    assert env.worst_tcp_distance_m == env.stop_tcp_distance_m
    for f in ("fastest_setpoint", "fastest_tcp_speed_mps", "stop_duration_s", "stop_tcp_distance_m", "method"):
        assert getattr(env, f) == getattr(sampled, f), f


def test_torque_rows_on_demand_give_the_same_stops_and_compute_only_what_they_read(plans):
    """A stop planner computing its torque rows on demand (the plan's envelope) stops exactly as one
    that computed them all (the executor's), from many setpoints, and the rows it computed are the
    same numbers; the fastest setpoint's stop alone reads a small part of them."""
    from planner.stopping import ROW_CHUNK

    for name, (stream, payload, eager) in plans.items():
        lazy = PathStopPlanner.for_stream(stream, payload_kg=payload, precompute=False)
        assert not lazy._rows_done.any()
        fast = int(np.argmax(np.abs(stream.qd).max(axis=1)))
        first = lazy.stop(fast)
        assert lazy._rows_done.sum() * ROW_CHUNK < len(stream) or len(stream) <= 2 * ROW_CHUNK, name
        for k in [fast] + _setpoints(stream):
            a, b = lazy.stop(k), eager.stop(k)
            assert a.method == b.method and a.duration_s == b.duration_s, (name, k)
            for x, y in ((a.stream.q, b.stream.q), (a.stream.qd, b.stream.qd), (a.stream.qdd, b.stream.qdd)):
                np.testing.assert_array_equal(x, y)
        assert first.duration_s == eager.stop(fast).duration_s
        done = np.repeat(lazy._rows_done, ROW_CHUNK)[:len(stream)]
        for rows_lazy, rows_eager in ((lazy.m, eager.m), (lazy.c, eager.c), (lazy.g, eager.g)):
            np.testing.assert_array_equal(rows_lazy[done], rows_eager[done])
