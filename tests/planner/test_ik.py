import math

import numpy as np
import pytest

from core.poses import pose_error
from planner.ik import POSITION_TOL_M, ROTATION_TOL_RAD, InverseKinematics
from planner.kernels.ik import complete, f_scalar
from planner.robot_model import L5, L6, RobotModel
from tests.independent import fk_frames

TWO_PI = 2 * math.pi


@pytest.fixture(scope="module")
def ik():
    return InverseKinematics(RobotModel.default())


def random_q(n, seed):
    lim = RobotModel.default().limits
    return np.random.default_rng(seed).uniform(lim.lower, lim.upper, size=(n, 6))


def same_up_to_turns(a, b, tol=1e-6):
    d = np.mod(np.asarray(a) - np.asarray(b) + math.pi, TWO_PI) - math.pi
    return float(np.max(np.abs(d))) < tol


def test_round_trip_1000_configs(ik):
    """Every returned solution reproduces the pose (checked by an independent FK) and the original
    configuration is among the solutions up to turns."""
    lim = RobotModel.default().limits
    missing = 0
    for q in random_q(1000, seed=7):
        T = fk_frames(q)[5]
        res = ik.solve_all(T)
        assert res.ok, res.detail
        for s in res.solutions:
            dp, dr = pose_error(fk_frames(s.q)[5], T)
            assert dp < POSITION_TOL_M and dr < ROTATION_TOL_RAD
            assert lim.within_position(s.q)
            for e in s.equivalents:
                assert lim.within_position(e) and same_up_to_turns(e, s.q)
        if not any(same_up_to_turns(s.q, q) for s in res.solutions):
            missing += 1
    assert missing == 0


def test_solutions_are_distinct_and_at_most_16(ik):
    for q in random_q(200, seed=11):
        sols = ik.solve_all(fk_frames(q)[5]).solutions
        assert 1 <= len(sols) <= 16
        for i in range(len(sols)):
            for j in range(i):
                assert not same_up_to_turns(sols[i].q, sols[j].q, tol=1e-6)


def test_equivalent_turns_cover_wide_joints(ik):
    q = np.array([0.3, 0.2, -1.0, 0.4, 0.8, 0.5])
    sol = next(s for s in ik.solve_all(fk_frames(q)[5]).solutions if same_up_to_turns(s.q, q))
    # J1, J4, J6 each have two representatives within +-360 deg: 2^3 combinations
    assert len(sol.equivalents) == 8


def test_nearest_is_the_closest_of_all(ik):
    rng = np.random.default_rng(3)
    for q in random_q(100, seed=5):
        T = fk_frames(q)[5]
        seed = q + rng.normal(0, 0.3, 6)
        best = ik.solve_nearest(T, seed)
        # brute force over all solutions and all their turns
        cands = [e for s in ik.solve_all(T).solutions for e in s.equivalents]
        d_best = min(float(np.max(np.abs(c - seed))) for c in cands)
        assert best is not None
        assert float(np.max(np.abs(best - seed))) <= d_best + 1e-9


def test_local_continuation_returns_seed_solution(ik):
    rng = np.random.default_rng(9)
    hits = 0
    Q = random_q(300, seed=13)
    for q in Q:
        T = fk_frames(q)[5]
        got = ik.solve_local(T, q + rng.normal(0, 0.01, 6))
        dp, dr = pose_error(fk_frames(got)[5], T)
        assert dp < POSITION_TOL_M and dr < ROTATION_TOL_RAD
        hits += float(np.max(np.abs(got - q))) < 1e-6
    assert hits >= 0.98 * len(Q)


def test_f_is_the_joint4_axis_dot_the_joint5_axis_under_an_independent_fk():
    """f(theta6) on branch b is z4 . z5 (joints 4 and 5 can realise the orientation where it vanishes):
    the closed form's theta1..theta3 for that theta6 put the independent FK's wrist (frame 5's origin)
    at W(theta6), and its joint-4 axis dotted with z5(theta6) = R (-sin, -cos, 0) is f."""
    rng = np.random.default_rng(21)
    checked = 0
    for q in random_q(50, seed=23):
        T = np.ascontiguousarray(fk_frames(q)[5])
        for th6, b in zip(rng.uniform(-math.pi, math.pi, 12), np.tile(np.arange(4), 3)):
            f, reachable = f_scalar(T, float(th6), int(b))
            if not reachable:
                continue
            q_closed = np.empty(6)
            complete(T, float(th6), int(b), q_closed)
            frames = fk_frames(q_closed)
            W = T[:3, 3] + T[:3, :3] @ np.array([-L5 * math.cos(th6), L5 * math.sin(th6), -L6])
            z5 = T[:3, :3] @ np.array([-math.sin(th6), -math.cos(th6), 0.0])
            assert np.linalg.norm(frames[4][:3, 3] - W) < 1e-12
            assert abs(frames[3][:3, 2] @ z5 - f) < 1e-12
            checked += 1
    assert checked > 300


def test_enumeration_misses_no_root_a_dense_scan_finds(ik):
    """Every solution a dense scan of f finds (40,000 theta6 per branch, sign changes bisected, kept
    where the independent FK reproduces the pose) is among the enumerated ones (the 360-cell grid with
    its sub-grids; before joint limits), on poses near singularities too (J5 near 0: the wrist folds)."""
    Q = random_q(16, seed=41)
    Q[8:, 4] = np.random.default_rng(43).uniform(-0.02, 0.02, 8)  # J5 near 0
    grid = np.linspace(-math.pi, math.pi, 40000, endpoint=False)
    found = 0
    for q in Q:
        T = np.ascontiguousarray(fk_frames(q)[5])
        enumerated = ik._enumerate(T)[1]  # every distinct exact solution, before joint limits
        for b in range(4):
            F = np.array([f_scalar(T, float(t), b) for t in grid])
            f, ok = F[:, 0], F[:, 1] > 0
            for i in np.nonzero(ok & np.roll(ok, -1) & (np.sign(f) != np.sign(np.roll(f, -1))))[0]:
                lo, hi = grid[i], grid[i] + 2 * math.pi / grid.size
                for _ in range(60):
                    mid = 0.5 * (lo + hi)
                    if np.sign(f_scalar(T, mid, b)[0]) == np.sign(f[i]):
                        lo = mid
                    else:
                        hi = mid
                q_root = np.empty(6)
                complete(T, 0.5 * (lo + hi), b, q_root)
                dp, dr = pose_error(fk_frames(q_root)[5], T)
                if dp < POSITION_TOL_M and dr < ROTATION_TOL_RAD:
                    found += 1
                    assert any(same_up_to_turns(e, q_root, 1e-7) for e in enumerated), (q, b, q_root)
    assert found >= 16


def test_local_step_is_the_exact_nearest_solution(ik):
    """Where the compiled local step answers, it is one of the enumerated solutions (the turn nearest
    the seed) and reproduces the pose under an independent FK; nearly always it is the nearest one
    (not always: near a singularity two solutions lie close together, see ``solve_local``)."""
    rng = np.random.default_rng(31)
    answered = nearest = 0
    Q = random_q(300, seed=37)
    for q in Q:
        T = fk_frames(q)[5]
        seed = q + rng.normal(0, 0.02, 6)
        got = ik._local(T, seed)
        if got is None:
            continue
        answered += 1
        dp, dr = pose_error(fk_frames(got)[5], T)
        assert dp < POSITION_TOL_M and dr < ROTATION_TOL_RAD
        sols = [ik.nearest_turns(s.q, seed) for s in ik.solve_all(T).solutions]
        assert min(np.max(np.abs(got - s)) for s in sols if s is not None) < 1e-9
        nearest += np.max(np.abs(got - ik.solve_nearest(T, seed))) < 1e-9
    assert answered >= 0.95 * len(Q) and nearest >= 0.95 * answered


def test_unreachable_reasons(ik):
    far = np.eye(4)
    far[:3, 3] = [1.5, 0.0, 0.3]
    res = ik.solve_all(far)
    assert not res.ok and res.reason == "unreachable" and "mm beyond" in res.detail
    # orientation not achievable: this wrist position is reachable for some theta6, but no theta6
    # makes the joint-4 axis perpendicular to the joint-5 axis: the reason must name the orientation.
    import pinocchio as pin

    T = np.eye(4)
    T[:3, :3] = pin.rpy.rpyToMatrix(-2.1391901, 1.35848313, -0.60399423)
    T[:3, 3] = [0.56860276, 0.31770575, -0.112257]
    res2 = ik.solve_all(T)
    assert not res2.ok and res2.reason == "orientation_unreachable"
    th6 = np.linspace(-math.pi, math.pi, 20000, endpoint=False)
    assert any(f_scalar(np.ascontiguousarray(T), float(t), 0)[1] for t in th6)  # the position part is reachable


def test_joint_limit_reason():
    # a robot whose J2 range is tiny: every solution violates it
    lim = RobotModel.default().limits
    from dataclasses import replace

    tight = replace(lim, lower=(lim.lower[0], 0.0) + lim.lower[2:], upper=(lim.upper[0], 0.01) + lim.upper[2:])
    ik = InverseKinematics(RobotModel.default().with_limits(tight))
    res = ik.solve_all(fk_frames([0.0, -1.0, -1.0, 0.0, 1.0, 0.0])[5])
    assert not res.ok and res.reason == "joint_limits" and "J2=" in res.detail
