"""TOPP-RA stage: path shape, limits on the sampled reference, torque and near-user speed constraints."""

import numpy as np
import pinocchio as pin
import pytest

from core.arm import DT
from core.errors import Infeasible
from planner.parameterization import ParameterizationOptions, parameterize
from planner.path_geometry import PathOptions, build_path
from planner.speed_limits import RegionSpeedLimits
from planner.robot_model import JointLimits, RobotModel

WAYPOINTS = np.array(
    [
        [0.0, 0.0, 0.0, 0.0, 0.0, 0.0],
        [0.8, -0.3, -0.5, 0.4, 0.6, 0.2],
        [1.2, 0.2, -1.0, -0.3, 1.0, -0.5],
        [0.5, 0.3, -0.4, 0.0, 0.5, 0.0],
    ]
)
ROBOT = RobotModel.default()


def _tcp_positions(Q):
    """Independent FK: pinocchio frame placement, one state at a time."""
    model = ROBOT.pin_model
    data = model.createData()
    fid = model.getFrameId("tcp")
    out = []
    for q in Q:
        pin.framesForwardKinematics(model, data, q)
        out.append(data.oMf[fid].translation.copy())
    return np.array(out)


def _rnea(Q, QD, QDD, payload):
    model = ROBOT.pin_model_with_payload(payload)
    data = model.createData()
    return np.array([pin.rnea(model, data, q, v, a) for q, v, a in zip(Q, QD, QDD)])


@pytest.fixture(scope="module")
def traj():
    return parameterize(WAYPOINTS, payload_kg=1.0)


def _reference(tr):
    t = np.arange(0.0, tr.duration + DT, DT)
    return (t, *tr.sample(t))


def test_blended_path_is_c2_bounded_and_exact_at_ends():
    for bound in (0.005, 0.02, 0.05):
        path = build_path(WAYPOINTS, PathOptions(max_deviation_rad=bound))
        a, b = path.path_interval
        np.testing.assert_allclose(path(a), WAYPOINTS[0], atol=1e-12)
        np.testing.assert_allclose(path(b), WAYPOINTS[-1], atol=1e-12)
        # Independent deviation: dense samples against a brute-force polyline distance.
        P = path(np.linspace(a, b, 4000))
        seg = [(WAYPOINTS[i], WAYPOINTS[i + 1]) for i in range(len(WAYPOINTS) - 1)]
        dist = []
        for p in P:
            best = np.inf
            for A, B in seg:
                u = np.clip(np.dot(p - A, B - A) / np.dot(B - A, B - A), 0, 1)
                best = min(best, np.linalg.norm(p - (A + u * (B - A))))
            dist.append(best)
        assert max(dist) <= bound * (1 + 1e-6)
        # C2 across every breakpoint: left and right limits of q, q', q'' agree.
        for x in path._pp[0].x[1:-1]:
            for order in range(3):
                np.testing.assert_allclose(path(x - 1e-9, order), path(x + 1e-9, order), atol=1e-5)


def test_reference_derivatives_agree_with_finite_differences(traj):
    t, q, qd, qdd = _reference(traj)
    np.testing.assert_allclose(np.diff(q, axis=0) / DT, 0.5 * (qd[1:] + qd[:-1]), atol=5e-4)
    np.testing.assert_allclose(np.diff(qd, axis=0) / DT, 0.5 * (qdd[1:] + qdd[:-1]), atol=0.2)
    np.testing.assert_allclose(q[0], WAYPOINTS[0], atol=1e-12)
    np.testing.assert_allclose(q[-1], WAYPOINTS[-1], atol=1e-12)
    assert np.all(qd[[0, -1]] == 0)


def test_reference_respects_limits_at_every_4ms_sample(traj):
    lim = ROBOT.limits.arrays()
    t, q, qd, qdd = _reference(traj)
    jerk = np.diff(qdd, axis=0) / DT
    assert np.all(np.abs(qd) <= lim["velocity"])
    assert np.all(np.abs(qdd) <= lim["acceleration"])
    assert np.all(np.abs(jerk) <= lim["jerk"])
    assert np.all(np.abs(_rnea(q, qd, qdd, 1.0)) <= lim["torque"])


def test_torque_constraint_is_active():
    lim = ROBOT.limits
    loose = parameterize(WAYPOINTS, payload_kg=2.0)
    t, q, qd, qdd = _reference(loose)
    tau = _rnea(q, qd, qdd, 2.0)
    # Independent torque path agrees with planner.dynamics.
    from planner.dynamics import Dynamics

    np.testing.assert_allclose(Dynamics(ROBOT, 2.0).inverse_dynamics_batch(q, qd, qdd), tau, atol=1e-9)
    peak = np.abs(tau).max(axis=0)
    gravity = np.array([np.abs(Dynamics(ROBOT, 2.0).gravity(x)) for x in q]).max(axis=0)
    # Tighten joints 2 and 3 between their static need and their dynamic peak: the motion must slow down.
    tight_tau = np.array(lim.torque)
    tight_tau[1:3] = gravity[1:3] + 0.5 * (peak[1:3] - gravity[1:3]) / 0.95
    tight_tau[1:3] = np.maximum(tight_tau[1:3], gravity[1:3] / 0.95 + 0.2)
    tight = JointLimits(lim.lower, lim.upper, lim.velocity, lim.acceleration, lim.jerk, tuple(tight_tau))
    slow = parameterize(WAYPOINTS, tight, payload_kg=2.0)
    # TOPP-RA's own time (without the smoothing window both add) is what the torque rows slow down
    assert slow.law.duration > loose.law.duration * 1.02
    t, q, qd, qdd = _reference(slow)
    assert np.all(np.abs(_rnea(q, qd, qdd, 2.0)) <= tight_tau * (1 + 1e-6))


def test_statically_impossible_payload_is_torque_limit():
    with pytest.raises(Infeasible) as e:
        parameterize(WAYPOINTS, payload_kg=20.0)
    assert e.value.code == "torque_limit"


def _fake_face(center, radius=0.05):
    """Distances of the TCP from a sphere (the 'face') and, far away, a 'lap' region."""
    from planner.kinematics import Kinematics

    kin = Kinematics(ROBOT)

    def region_distances(Q):
        p = kin.tcp_batch(Q)[:, :3, 3]
        return {"face": np.linalg.norm(p - center, axis=1) - radius, "lap": np.full(len(Q), 5.0)}

    return region_distances


def test_near_face_speed_limit_holds_on_the_reference():
    path = build_path(WAYPOINTS)
    a, b = path.path_interval
    center = _tcp_positions(path(np.array([0.45 * (a + b)])))[0]
    fn = _fake_face(center)
    tr = parameterize(WAYPOINTS, payload_kg=0.5, region_distances=fn)
    free = parameterize(WAYPOINTS, payload_kg=0.5)
    assert tr.duration > free.duration
    t, q, qd, qdd = _reference(tr)
    P = _tcp_positions(q)
    v = np.linalg.norm(np.diff(P, axis=0), axis=1) / DT
    near = (fn(q)["face"] < 0.3)
    near_step = near[1:] | near[:-1]
    assert near_step.sum() > 50  # the fake face is really on the way
    assert v[near_step].max() <= 0.15 + 1e-6
    assert v.max() <= 1.0 + 1e-6
    # Without the limit the same stretch is faster than 0.15 m/s.
    tf, qf, _, _ = _reference(free)
    vf = np.linalg.norm(np.diff(_tcp_positions(qf), axis=0), axis=1) / DT
    assert vf.max() > 0.3


def test_region_speed_limits_take_the_strictest_near_region():
    rsl = RegionSpeedLimits()
    d = {"face": np.array([0.1, 0.5, 0.5, 0.2]), "chest": np.array([0.5, 0.1, 0.5, 0.1])}
    np.testing.assert_allclose(rsl.speed_limit(d), [0.15, 0.25, 1.0, 0.15])
    custom = RegionSpeedLimits(near_m=0.2, per_region_mps=(("chest", 0.1),), body_mps=0.2)
    np.testing.assert_allclose(custom.speed_limit(d), [0.2, 0.1, 1.0, 0.1])


def test_deterministic():
    a = parameterize(WAYPOINTS, payload_kg=1.0)
    b = parameterize(WAYPOINTS, payload_kg=1.0)
    np.testing.assert_array_equal(a.law.sd, b.law.sd)
    t = np.linspace(0, a.duration, 97)
    np.testing.assert_array_equal(a.sample(t)[0], b.sample(t)[0])


def test_random_paths_parameterize_inside_limits():
    rng = np.random.default_rng(7)
    lim = ROBOT.limits.arrays()
    for _ in range(3):
        W = np.cumsum(rng.uniform(-0.6, 0.6, size=(5, 6)), axis=0) * np.array([1, 0.3, 0.3, 1, 0.5, 1])
        W = np.clip(W, lim["lower"] + 0.1, lim["upper"] - 0.1)
        tr = parameterize(W, payload_kg=float(rng.uniform(0, 2)))
        t, q, qd, qdd = _reference(tr)
        assert np.all(np.abs(qd) <= lim["velocity"])
        assert np.all(np.abs(qdd) <= lim["acceleration"])
        assert np.all(np.abs(np.diff(qdd, axis=0) / DT) <= lim["jerk"])
        assert tr.path.deviation_rad <= ParameterizationOptions().path.max_deviation_rad * (1 + 1e-6)


def _fixed_segments():
    rng = np.random.default_rng(21)
    lim = ROBOT.limits.arrays()
    out = [WAYPOINTS]
    for n in (2, 3, 6, 9):
        W = np.cumsum(rng.uniform(-0.6, 0.6, size=(n, 6)), axis=0) * np.array([1, 0.3, 0.3, 1, 0.5, 1])
        out.append(np.clip(W, lim["lower"] + 0.1, lim["upper"] - 0.1))
    # a dense, Cartesian-like path: many short steps
    s = np.linspace(0.0, 1.0, 120)[:, None]
    out.append(np.hstack([0.6 * s, -0.2 + 0.3 * s**2, -0.8 + 0.4 * s, 0.1 * np.sin(6 * s), 0.9 - 0.5 * s, s]))
    return out


def _tight_torque_limits(W, payload):
    """Limits with every joint's torque halfway between its static need and its free-motion peak."""
    from planner.dynamics import Dynamics

    lim = ROBOT.limits
    t, q, qd, qdd = _reference(parameterize(W, payload_kg=payload))
    peak = np.abs(_rnea(q, qd, qdd, payload)).max(axis=0)
    static = np.abs(Dynamics(ROBOT, payload).gravity_batch(q)).max(axis=0)
    tau = np.maximum(static + 0.5 * (peak - static), static / 0.95 + 0.2)
    return JointLimits(lim.lower, lim.upper, lim.velocity, lim.acceleration, lim.jerk, tuple(np.minimum(tau, lim.torque)))


@pytest.mark.parametrize("case", ["free", "tight_torque", "near_face"])
def test_compiled_toppra_gives_toppras_own_profile(case):
    """The compiled path (batched torque rows, parameters built once, compiled passes) against
    toppra's own TOPPRA/seidel with its pinocchio callbacks: same velocity profile (1e-9), same
    controllable sets, same refinement count, on fixed segments."""
    n_compared = 0
    for W in _fixed_segments():
        limits = _tight_torque_limits(W, 2.0) if case == "tight_torque" else ROBOT.limits
        fn = None
        if case == "near_face":
            path = build_path(W)
            a, b = path.path_interval
            fn = _fake_face(_tcp_positions(path(np.array([0.5 * (a + b)])))[0])
        kw = dict(payload_kg=2.0, region_distances=fn)
        try:
            ref = parameterize(W, limits, options=ParameterizationOptions(compiled=False), **kw)
        except Infeasible as e:  # both implementations must refuse alike
            with pytest.raises(Infeasible) as got:
                parameterize(W, limits, **kw)
            assert got.value.code == e.code
            continue
        got = parameterize(W, limits, **kw)
        assert got.refinements == ref.refinements
        np.testing.assert_allclose(got.law.sd, ref.law.sd, atol=1e-9, rtol=0)
        np.testing.assert_allclose(got.toppra_data.K, ref.toppra_data.K, atol=1e-9, rtol=0)
        assert got.duration == pytest.approx(ref.duration, abs=1e-9)
        if case == "tight_torque":
            assert got.duration > parameterize(W, payload_kg=2.0).duration * 1.01  # the torque rows bind
        n_compared += 1
    assert n_compared >= 5


def test_compiled_stage_solver_matches_toppra_under_refinement_caps():
    """One solve at a time, with the caps the refinement loop adds (including caps that bind)."""
    from planner.dynamics import Dynamics
    from planner.parameterization import (
        BatchedTorqueConstraint, CurvatureJerkConstraint, _CompiledSolver, _ToppraSolver, torque_constraint,
    )
    from planner.path_geometry import make_gridpoints
    import toppra.constraint as tc

    rng = np.random.default_rng(4)
    for W in _fixed_segments()[:4]:
        lim = _tight_torque_limits(W, 2.0).arrays()
        path = build_path(W)
        grid = make_gridpoints(path)
        dyn_ref, dyn = Dynamics(ROBOT, 2.0, compiled=False), Dynamics(ROBOT, 2.0)
        common = [tc.JointVelocityConstraint(0.95 * lim["velocity"]),
                  tc.JointAccelerationConstraint(0.95 * lim["acceleration"], discretization_scheme=tc.DiscretizationType.Interpolation)]
        jerk = CurvatureJerkConstraint(0.95 * lim["acceleration"], lim["jerk"])
        ref = _ToppraSolver(common + [torque_constraint(dyn_ref, 0.95 * lim["torque"]), jerk], path, grid)
        got = _CompiledSolver(common + [BatchedTorqueConstraint(dyn, 0.95 * lim["torque"]), jerk], path, grid)
        caps = np.full(len(grid), 1e4)
        for _ in range(3):
            law_ref, _d = ref.solve(caps)
            law, _d = got.solve(caps)
            np.testing.assert_allclose(law.sd, law_ref.sd, atol=1e-9, rtol=0)
            np.testing.assert_allclose(law.sdd, law_ref.sdd, atol=1e-9, rtol=0)
            caps = np.minimum(caps, law_ref.sd**2 * rng.uniform(0.3, 1.2, len(grid)))
            caps[0] = caps[-1] = 1e4


def test_constraint_points_are_the_independent_fk_of_tcp_frame_points():
    """The Cartesian constraint's points (compiled FK, planner.kernels.geometry.tcp_points) against
    the independent MDH chain of tests/independent.py with the tool offset, on random states and
    points fixed in the TCP frame (a carried object's corners)."""
    from planner.kinematics import Kinematics
    from planner.parameterization import CartesianSpeedConstraint
    from tests.independent import fk_frames

    rng = np.random.default_rng(5)
    lim = ROBOT.limits.arrays()
    Q = rng.uniform(lim["lower"], lim["upper"], size=(200, 6))
    pts = np.vstack([np.zeros(3), rng.uniform(-0.3, 0.3, size=(4, 3))])
    got = CartesianSpeedConstraint(lambda Q: np.ones(len(Q)), Kinematics(ROBOT), pts).points_at(Q)
    tool = ROBOT.tcp_offset
    for q, P in zip(Q, got):
        T = fk_frames(q)[5] @ tool
        np.testing.assert_allclose(P, pts @ T[:3, :3].T + T[:3, 3], atol=1e-12, rtol=0)
    np.testing.assert_allclose(got[:, 0], _tcp_positions(Q), atol=1e-12, rtol=0)


def test_shared_kinematics_and_dynamics_give_the_same_profile():
    """A worker's Kinematics and Dynamics (pipeline.dynamics_for) reused across segments: the same
    profile as building them per call; a Dynamics of another payload is not used for this one."""
    from planner.dynamics import Dynamics
    from planner.kinematics import Kinematics

    own = parameterize(WAYPOINTS, payload_kg=1.0)
    shared = parameterize(WAYPOINTS, payload_kg=1.0, kinematics=Kinematics(ROBOT), dynamics=Dynamics(ROBOT, 1.0))
    other = parameterize(WAYPOINTS, payload_kg=1.0, dynamics=Dynamics(ROBOT, 0.0))
    for tr in (shared, other):
        np.testing.assert_array_equal(tr.law.sd, own.law.sd)
        np.testing.assert_array_equal(tr.gridpoints, own.gridpoints)


def test_refinements_reuse_only_unchanged_samples(monkeypatch):
    """A re-solve takes the samples its time law did not change from the previous reference: on
    fixed segments (near a fake face, so the speed limit is evaluated) every reference and every
    ratio equals the one sampled and evaluated afresh, bit for bit, and samples are reused."""
    import planner.parameterization as pz

    fresh, reused = [], []
    sample, ratios = pz._Reference.sample, pz._reference_ratios

    def checked_sample(traj, dyn, cart, dt, prev):
        got = sample(traj, dyn, cart, dt, prev)
        fresh.append(sample(traj, dyn, cart, dt, None))
        reused.append(pz._unchanged_samples(prev, traj.law, got.t))
        for name in ("t", "q", "qd", "qdd", "tau", "P"):
            np.testing.assert_array_equal(getattr(got, name), getattr(fresh[-1], name))
        return got

    def checked_ratios(ref, lim, vfn, v_range, margins):
        got = ratios(ref, lim, vfn, v_range, margins)
        want = ratios(fresh[-1], lim, vfn, v_range, margins)
        assert got[0] == want[0]
        np.testing.assert_array_equal(got[1], want[1])
        return got

    monkeypatch.setattr(pz._Reference, "sample", staticmethod(checked_sample))
    monkeypatch.setattr(pz, "_reference_ratios", checked_ratios)
    for W in _fixed_segments():
        path = build_path(W)
        a, b = path.path_interval
        fn = _fake_face(_tcp_positions(path(np.array([0.5 * (a + b)])))[0])
        parameterize(W, payload_kg=2.0, region_distances=fn)
    assert len(reused) > len(_fixed_segments()) and sum(reused) > 0


def test_compiled_leg_distances_equal_numpy_and_brute_force():
    """The blend sizing's point-to-leg distances (planner.kernels.path) against the numpy formula,
    bit for bit (so blends are unchanged), and against brute-force dense sampling of the legs."""
    from planner.kernels.path import leg_distances

    def numpy_segment(P, A, B):
        AB = (B - A)[:, None, :]
        AP = P - A[:, None, :]
        t = np.clip((AP * AB).sum(axis=2) / np.maximum((AB * AB).sum(axis=2), 1e-300), 0.0, 1.0)
        return np.linalg.norm(AP - t[..., None] * AB, axis=2)

    rng = np.random.default_rng(8)
    u = np.linspace(0.0, 1.0, 20001)[None, :, None]
    for k in (2, 6):
        P, A, C, B = rng.normal(size=(40, 30, k)), rng.normal(size=(40, k)), rng.normal(size=(40, k)), rng.normal(size=(40, k))
        got = leg_distances(P, A, C, B)
        np.testing.assert_array_equal(got, np.minimum(numpy_segment(P, A, C), numpy_segment(P, C, B)))
        legs = np.concatenate([A[:, None] + u * (C - A)[:, None], C[:, None] + u * (B - C)[:, None]], axis=1)  # (40, S, k)
        brute = np.array([np.linalg.norm(P[i][:, None] - legs[i][None], axis=2).min(axis=1) for i in range(40)])
        assert np.all(got <= brute + 1e-12) and np.all(brute - got <= 1e-3)


def test_compiled_blend_deviations_equal_polyval_and_leg_distances():
    """The blend sizing's unit deviations (one compiled pass) against numpy's polyval of the same
    coefficients and the point-to-leg distances, bit for bit, and against the closed form at 90 deg
    sampled densely (an independent evaluation of the quintic)."""
    from planner.kernels.path import leg_distances
    from planner.path_geometry import _quintic_blend, _unit_blend_deviations

    rng = np.random.default_rng(9)
    theta = np.r_[rng.uniform(0.0, np.pi, 500), 1e-10, 0.5 * np.pi, np.pi - 1e-9]
    n = len(theta)
    u1 = np.tile([1.0, 0.0], (n, 1))
    u2 = np.stack([np.cos(theta), np.sin(theta)], axis=1)
    c = _quintic_blend((-u1).ravel(), u1.ravel(), u2.ravel(), u2.ravel(), 2.0)
    x = np.linspace(0.0, 2.0, 201)
    P = np.polyval(c[:, None, :], x[:, None]).reshape(len(x), n, 2).transpose(1, 0, 2)
    ref = leg_distances(np.ascontiguousarray(P), -u1, np.zeros((n, 2)), u2).max(axis=1)
    got = _unit_blend_deviations(theta)
    np.testing.assert_array_equal(got, ref)
    # 90 deg: the quintic's points by its own coefficients at 20001 samples, nearer leg by geometry
    k = n - 2
    xs = np.linspace(0.0, 2.0, 20001)
    pts = np.stack([sum(c[j, 2 * k + d] * xs ** (5 - j) for j in range(6)) for d in range(2)], axis=1)
    # legs: x in [-1, 0] on y = 0, and y in [0, 1] on x = 0
    to_legs = np.minimum(np.hypot(np.maximum(pts[:, 0], 0.0), pts[:, 1]), np.hypot(pts[:, 0], np.minimum(pts[:, 1], 0.0)))
    assert abs(to_legs.max() - got[k]) < 1e-6


def test_blend_gridpoints_follow_the_corner_angle():
    """Inside each blend, one extra gridpoint per ``blend_turn_per_gridpoint_rad`` of its corner angle
    (at most ``blend_gridpoints``): the gentle corners of a dense Cartesian-like path get one, sharp
    free-space corners up to eight; 0 gives every blend all of them."""
    from planner.path_geometry import make_gridpoints

    s = np.linspace(0.0, 1.0, 40)[:, None]
    dense = np.hstack([0.6 * s, -0.2 + 0.3 * s**2, -0.8 + 0.4 * s, 0.1 * np.sin(6 * s), 0.9 - 0.5 * s, s])
    for W in (WAYPOINTS, dense):
        path = build_path(W)
        U = np.diff(W, axis=0)
        U /= np.linalg.norm(U, axis=1)[:, None]
        corner = np.arccos(np.clip((U[:-1] * U[1:]).sum(axis=1), -1, 1))  # independent corner angles
        np.testing.assert_allclose(np.sort(path.blend_angles), np.sort(corner[corner > 1e-9]), atol=1e-12)
        for opts, want in ((PathOptions(), np.minimum(8, np.ceil(path.blend_angles / 0.1))),
                           (PathOptions(blend_turn_per_gridpoint_rad=0.0), np.full(len(path.blend_angles), 8))):
            g = make_gridpoints(path, opts)
            a, b = path.path_interval
            uniform = np.linspace(a, b, max(opts.min_gridpoints, int(np.ceil((b - a) / opts.grid_spacing_rad)) + 1))
            for (lo, hi), k in zip(path.blend_intervals, want):
                inside = int(((g > lo) & (g < hi)).sum())
                from_uniform = int(((uniform > lo) & (uniform < hi)).sum())
                assert inside - from_uniform <= k <= inside
    assert max(build_path(WAYPOINTS).blend_angles) > 0.8 and max(build_path(dense).blend_angles) < 0.1
