"""ruckig 250 Hz stage: following, connection, stop; checked against independent computations."""

import numpy as np
import pinocchio as pin
import pytest

from planner.parameterization import parameterize
from planner.robot_model import JOINT_NAMES, RobotModel
from planner.setpoints import ArmState, chain, connect, follow, stop_from

from tests.planner.sample_paths import WAYPOINTS

ROBOT = RobotModel.default()
LIM = ROBOT.limits.arrays()
TOL = 1e-6


@pytest.fixture(scope="module")
def traj():
    return parameterize(WAYPOINTS, payload_kg=1.0)


@pytest.fixture(scope="module")
def stream(traj):
    return follow(traj)


def _assert_limits_from_q(s):
    """Velocity, acceleration and jerk limits on finite differences of q alone, every setpoint."""
    dt = s.dt
    for n, key in ((1, "velocity"), (2, "acceleration"), (3, "jerk")):
        d = np.diff(s.q, n=n, axis=0) / dt**n
        assert np.all(np.abs(d) <= LIM[key] * (1 + TOL)), key
    assert np.all(np.abs(s.qd) <= LIM["velocity"] * (1 + TOL))
    assert np.all(np.abs(s.qdd) <= LIM["acceleration"] * (1 + TOL))


def _assert_consistent(s):
    dt = s.dt
    j = LIM["jerk"]
    # Trapezoid-rule bounds for a C2 motion with |jerk| <= j (the tightest that a correct stream meets).
    assert np.all(np.abs(np.diff(s.q, axis=0) / dt - 0.5 * (s.qd[1:] + s.qd[:-1])) <= j * dt**2 / 12 + 1e-9)
    assert np.all(np.abs(np.diff(s.qd, axis=0) / dt - 0.5 * (s.qdd[1:] + s.qdd[:-1])) <= j * dt / 4 + 1e-9)
    np.testing.assert_allclose(s.t, np.arange(len(s)) * dt, atol=1e-12)


def test_follow_starts_and_ends_exactly_at_rest(traj, stream):
    np.testing.assert_array_equal(stream.q[0], traj.start)
    np.testing.assert_array_equal(stream.q[-1], traj.goal)
    assert np.all(stream.qd[[0, -1]] == 0) and np.all(stream.qdd[[0, -1]] == 0)
    assert stream.dt == 0.004 and stream.kind == "follow"


def test_follow_derivatives_and_limits(stream):
    _assert_consistent(stream)
    _assert_limits_from_q(stream)
    np.testing.assert_allclose(stream.jerk[:-1], np.diff(stream.qdd, axis=0) / stream.dt)


def test_follow_deviation_is_small_and_measured_correctly(traj, stream):
    # Independent: brute-force distance to very dense path samples (upper bound of the true distance).
    a, b = traj.path.path_interval
    P = traj.path(np.linspace(a, b, 20001))
    idx = np.arange(0, len(stream), 7)
    d = np.array([np.linalg.norm(P - q, axis=1).min() for q in stream.q[idx]])
    assert d.max() <= stream.max_path_deviation_rad + 2e-4
    assert stream.max_path_deviation_rad < 1e-3
    assert stream.max_tcp_deviation_m < 1e-3
    assert stream.max_lag_rad < 1e-2


def test_stop_from_full_speed_respects_jerk_and_ends_at_rest():
    rng = np.random.default_rng(3)
    for sync in (True, False):
        sign = rng.choice([-1.0, 1.0], size=6)
        state = ArmState.of(np.zeros(6), sign * 0.95 * LIM["velocity"], -sign * 0.5 * LIM["acceleration"])
        s = stop_from(state, synchronize=sync)
        assert s.kind == "stop"
        np.testing.assert_array_equal(s.q[0], np.zeros(6))
        assert np.all(s.qd[-1] == 0) and np.all(s.qdd[-1] == 0)
        _assert_consistent(s)
        _assert_limits_from_q(s)
        # A stop is short: v/a + a/j plus the time to undo the initial acceleration, well under 1.5 s.
        assert s.duration < 1.5


def test_stop_from_every_point_of_a_followed_stream(stream):
    for k in range(10, len(stream) - 10, 97):
        s = stop_from(ArmState.of(stream.q[k], stream.qd[k], stream.qdd[k]))
        _assert_consistent(s)
        _assert_limits_from_q(s)
        assert np.all(s.qd[-1] == 0)


def test_connect_reaches_target_at_rest():
    rng = np.random.default_rng(11)
    for _ in range(3):
        q0 = rng.uniform(-1, 1, 6)
        state = ArmState.of(q0, rng.uniform(-1, 1, 6), rng.uniform(-2, 2, 6))
        target = q0 + rng.uniform(-0.8, 0.8, 6)
        s = connect(state, target)
        np.testing.assert_array_equal(s.q[-1], target)
        assert np.all(s.qd[-1] == 0) and np.all(s.qdd[-1] == 0)
        np.testing.assert_array_equal(s.q[0], q0)
        _assert_consistent(s)
        _assert_limits_from_q(s)


def test_trajectory_doc_fields_and_torques(stream):
    doc = stream.to_trajectory_doc(payload_kg=1.0, scene="kitchen", goal={"joints": WAYPOINTS[-1].tolist()})
    assert doc["joint_names"] == list(JOINT_NAMES)
    assert doc["dt"] == 0.004 and doc["scene"] == "kitchen" and doc["payload_kg"] == 1.0
    n = len(stream)
    assert len(doc["t"]) == n and all(len(doc[k]) == n and len(doc[k][0]) == 6 for k in ("q", "qd", "qdd", "tau"))
    model = ROBOT.pin_model_with_payload(1.0)
    data = model.createData()
    for k in (0, n // 3, n // 2, n - 1):
        tau = pin.rnea(model, data, np.array(doc["q"][k]), np.array(doc["qd"][k]), np.array(doc["qdd"][k]))
        np.testing.assert_allclose(doc["tau"][k], tau, atol=1e-9)


def test_chain_joins_segments_without_duplicates(stream):
    back = connect(stream.final, WAYPOINTS[0])
    c = chain([stream, back], payloads_kg=[1.0, 0.0])
    assert len(c) == len(stream) + len(back) - 1
    _assert_consistent(c)
    _assert_limits_from_q(c)
    assert c.payload_kg[0] == 1.0 and c.payload_kg[-1] == 0.0


def test_deterministic(traj, stream):
    again = follow(parameterize(WAYPOINTS, payload_kg=1.0))
    np.testing.assert_array_equal(again.q, stream.q)
    np.testing.assert_array_equal(again.qdd, stream.qdd)


@pytest.mark.parametrize("lookahead_s", [0.02, 0.0, 0.006])
def test_lag_is_the_time_aligned_error_at_every_setpoint(traj, lookahead_s):
    """``max_lag_rad`` (reusing the lookahead targets where the lookahead is whole cycles) against
    sampling the trajectory at every setpoint's own time."""
    from planner.setpoints import FollowOptions

    s = follow(traj, options=FollowOptions(lookahead_s=lookahead_s))
    planned = traj.sample(np.arange(len(s)) * s.dt)[0]
    assert s.max_lag_rad == pytest.approx(np.linalg.norm(s.q - planned, axis=1).max(), abs=1e-12)


def test_follow_is_ruckig_driven_one_cycle_at_a_time(traj, stream):
    """The follower's stream, bit for bit, against ruckig driven as the module docstring says: each
    4 ms cycle a plan to the trajectory's state one lookahead ahead (minimum duration L), its first
    cycle kept; past the end, the goal at rest."""
    import math

    import ruckig

    from planner.setpoints import STOP_JERK_RESERVE, _target_in_limits

    dt, L, T = 0.004, 0.02, traj.duration
    vmax, amax, jmax = LIM["velocity"], LIM["acceleration"], LIM["jerk"] * (1.0 - STOP_JERK_RESERVE)
    otg, inp, out = ruckig.Ruckig(6, dt), ruckig.InputParameter(6), ruckig.OutputParameter(6)
    inp.max_velocity, inp.max_acceleration, inp.max_jerk = list(vmax), list(amax), list(jmax)
    inp.duration_discretization = ruckig.DurationDiscretization.Discrete
    inp.current_position = list(traj.start)
    rows = [(list(traj.start), [0.0] * 6, [0.0] * 6)]
    n_track = int(math.ceil((T - L) / dt))
    # cycle k's target: the trajectory at the time of setpoint k + L/dt (L is whole cycles here)
    tq, tqd, tqdd = traj.sample((np.arange(n_track) + round(L / dt)) * dt)
    tqd, tqdd = _target_in_limits(tqd, tqdd, vmax, amax, jmax)
    inp.minimum_duration = L
    for k in range(n_track):
        inp.target_position, inp.target_velocity, inp.target_acceleration = list(tq[k]), list(tqd[k]), list(tqdd[k])
        assert otg.update(inp, out) in (ruckig.Result.Working, ruckig.Result.Finished)
        out.pass_to_input(inp)
        rows.append((out.new_position, out.new_velocity, out.new_acceleration))
    inp.target_position, inp.target_velocity, inp.target_acceleration = list(traj.goal), [0.0] * 6, [0.0] * 6
    inp.minimum_duration = max(T - n_track * dt, dt)
    while True:
        res = otg.update(inp, out)
        out.pass_to_input(inp)
        rows.append((out.new_position, out.new_velocity, out.new_acceleration))
        if res == ruckig.Result.Finished:
            break
    Q, QD, QDD = (np.array([r[i] for r in rows]) for i in range(3))
    assert len(Q) == len(stream)
    # every setpoint as ruckig sent it; the last one is the goal at rest exactly (within 1e-8 of ruckig's)
    np.testing.assert_array_equal(stream.q[:-1], Q[:-1])
    np.testing.assert_array_equal(stream.qd[:-1], QD[:-1])
    np.testing.assert_array_equal(stream.qdd[:-1], QDD[:-1])
    np.testing.assert_allclose(stream.q[-1], Q[-1], atol=1e-8, rtol=0)


def test_the_trajectorys_own_samples_are_its_samples_and_the_follower_reads_them():
    """``TimedTrajectory.samples`` (the refinement's last reference, partly carried over from earlier
    solves) equals sampling the trajectory again, bit for bit, and the follower reading them streams
    exactly what it streams from a trajectory without them."""
    from dataclasses import replace

    refined = parameterize(WAYPOINTS, payload_kg=2.0)
    assert refined.refinements > 0  # the incremental reference (samples kept from earlier solves) is exercised
    dt, q, qd, qdd = refined.samples
    again = refined.sample(np.arange(len(q)) * dt)
    for mine, fresh in zip((q, qd, qdd), again):
        np.testing.assert_array_equal(mine, fresh)
    with_samples, without = follow(refined), follow(replace(refined, samples=None))
    for a, b in ((with_samples.q, without.q), (with_samples.qd, without.qd), (with_samples.qdd, without.qdd)):
        np.testing.assert_array_equal(a, b)
    assert with_samples.max_lag_rad == without.max_lag_rad


def _nearest_numpy(Q, P, j):
    """The follower's refinement as numpy (the compiled kernel's reference): the two segments at j."""
    n = len(P)
    best = np.full(len(Q), np.inf)
    proj = np.empty_like(Q)
    for lo in (j - 1, j):
        lo = np.clip(lo, 0, n - 2)
        A, B = P[lo], P[lo + 1]
        AB = B - A
        u = np.clip(((Q - A) * AB).sum(1) / np.maximum((AB * AB).sum(1), 1e-300), 0.0, 1.0)
        X = A + u[:, None] * AB
        d = np.linalg.norm(Q - X, axis=1)
        better = d < best
        best[better], proj[better] = d[better], X[better]
    return best, proj


def test_compiled_path_projection_equals_numpy_and_brute_force():
    from scipy.spatial import cKDTree

    from planner.kernels.path import nearest_on_polyline

    rng = np.random.default_rng(7)
    for n, N in ((2, 50), (40, 500), (300, 2000)):
        P = np.cumsum(rng.normal(scale=0.01, size=(n, 6)), axis=0)
        P[n // 2] = P[n // 2 - 1]  # a zero-length segment
        Q = P[rng.integers(0, n, N)] + rng.normal(scale=0.02, size=(N, 6))
        j = cKDTree(P).query(Q)[1]
        best, proj = nearest_on_polyline(Q, P, j.astype(np.int64))
        ref_best, ref_proj = _nearest_numpy(Q, P, j)
        assert np.array_equal(best, ref_best) and np.array_equal(proj, ref_proj)
        # brute force: the point is on the polyline, at the distance claimed, and no vertex is nearer
        assert np.allclose(np.linalg.norm(Q - proj, axis=1), best, rtol=0, atol=1e-15)
        assert np.all(best <= np.linalg.norm(Q[:, None] - P[None], axis=2).min(axis=1) + 1e-15)
        seg = [np.clip((proj - P[k]) @ (P[k + 1] - P[k]) / max(np.sum((P[k + 1] - P[k]) ** 2), 1e-300), 0, 1)
               for k in range(n - 1)]
        on = np.min([np.linalg.norm(proj - (P[k] + s[:, None] * (P[k + 1] - P[k])), axis=1) for k, s in enumerate(seg)], axis=0)
        assert on.max() < 1e-12


def test_sampled_reads_what_the_samples_hold_and_samples_the_rest():
    """``TimedTrajectory.sampled`` over ranges inside, across and past the end of its samples (and
    not consecutive) equals ``sample(k dt)`` bit for bit."""
    refined = parameterize(WAYPOINTS, payload_kg=2.0)
    dt, n = refined.samples[0], len(refined.samples[1])
    for k in (np.arange(0, 40), np.arange(n - 30, n + 20), np.arange(n + 3, n + 9), np.array([0, 5, 9]), np.arange(0)):
        got, fresh = refined.sampled(k, dt), refined.sample(k * dt)
        for a, b in zip(got, fresh):
            np.testing.assert_array_equal(a, b)
