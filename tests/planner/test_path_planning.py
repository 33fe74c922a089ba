"""Cartesian segments: the batched edge checks give the per-edge reference's path and failure."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from core.errors import Infeasible
from core.poses import pose_error
from planner import path_planning
from planner.collision import AttachedObject, CollisionChecker
from planner.ik import InverseKinematics
from planner.path_planning import _closest, _continue, interpolate_poses, plan_cartesian

_IK = InverseKinematics()


def _reference(checker, start, poses, what="segment"):
    """The sequential definition: IK sample by sample, ``motion_valid`` on each edge as it is made."""
    q = np.asarray(start, float)
    path = [q]
    n = len(poses) - 1
    for k in range(1, n + 1):
        for qn in _continue(_IK, q, poses[k - 1], poses[k], k, n, what):
            if not checker.motion_valid(q, qn):
                rep = _closest(checker, q, qn)
                raise Infeasible(f"the {what} collides at sample {k} of {n}: "
                                 f"{' - '.join(rep.closest)} ({rep.min_clearance_m * 1000:.0f} mm clearance)",
                                 code="collision")
            path.append(qn)
            q = qn
    return np.array(path)


def _outcome(fn):
    try:
        return "ok", fn()
    except Infeasible as e:
        return str(e.code), e.message


def _problems(checker, rng, count):
    """Random free starts and straight TCP moves of 0.1-0.6 m with a turn of up to 60 deg."""
    lo, hi = np.array([-3.0, -1.5, -3.0, -3.0, -1.5, -3.0]), np.array([3.0, 1.5, 0.0, 3.0, 2.5, 3.0])
    out = []
    while len(out) < count:
        q0 = rng.uniform(lo, hi)
        if not checker.is_valid(q0):
            continue
        T0 = _IK.kin.tcp(q0)
        T1 = T0.copy()
        d = rng.normal(size=3)
        T1[:3, 3] += d / np.linalg.norm(d) * rng.uniform(0.1, 0.6)
        axis = rng.normal(size=3)
        axis *= rng.uniform(0.0, np.pi / 3) / np.linalg.norm(axis)
        T1[:3, :3] = Rotation.from_rotvec(axis).as_matrix() @ T0[:3, :3]
        out.append((q0, interpolate_poses(T0, T1)))
    return out


@pytest.mark.parametrize("chunk", [32, 3])
@pytest.mark.parametrize("carrying", [None, "phone"])
def test_batched_cartesian_edges_match_the_per_edge_reference(monkeypatch, chunk, carrying):
    checker = CollisionChecker("table")
    if carrying:
        checker = checker.with_attached(AttachedObject.named(carrying))
    monkeypatch.setattr(path_planning, "CARTESIAN_CHUNK", chunk)
    rng = np.random.default_rng(13)
    seen = set()
    for q0, poses in _problems(checker, rng, 40):
        ref = _outcome(lambda: _reference(checker, q0, poses))
        got = _outcome(lambda: plan_cartesian(checker, _IK, q0, poses).waypoints)
        assert got[0] == ref[0]
        if ref[0] == "ok":
            assert np.array_equal(got[1], ref[1])
        else:
            assert got[1] == ref[1]
        seen.add(ref[0])
    # the problems reach each outcome, so each branch of the batched loop was compared
    assert {"ok", "collision"} <= seen and len(seen) >= 3, seen


def test_interpolated_poses_are_scipys_slerp_and_a_straight_line():
    """``interpolate_poses`` against scipy's Slerp (quaternions, an independent implementation) and the
    straight line, on random pose pairs up to a half turn, and its step bound."""
    from scipy.spatial.transform import Slerp

    from planner.path_planning import CARTESIAN_STEP_M, CARTESIAN_STEP_RAD

    rng = np.random.default_rng(5)
    for _ in range(200):
        T0, T1 = np.eye(4), np.eye(4)
        T0[:3, :3] = Rotation.random(random_state=rng).as_matrix()
        axis = rng.normal(size=3)
        T1[:3, :3] = Rotation.from_rotvec(axis / np.linalg.norm(axis) * rng.uniform(0.0, 0.999 * np.pi)).as_matrix() @ T0[:3, :3]
        T0[:3, 3], T1[:3, 3] = rng.uniform(-0.5, 0.5, 3), rng.uniform(-0.5, 0.5, 3)
        poses = np.array(interpolate_poses(T0, T1))
        s = np.linspace(0.0, 1.0, len(poses))
        slerp = Slerp([0.0, 1.0], Rotation.from_matrix(np.stack([T0[:3, :3], T1[:3, :3]])))
        np.testing.assert_allclose(poses[:, :3, :3], slerp(s).as_matrix(), atol=1e-12)
        np.testing.assert_allclose(poses[:, :3, 3], (1 - s)[:, None] * T0[:3, 3] + s[:, None] * T1[:3, 3], atol=1e-15)
        np.testing.assert_allclose(poses[:, 3], np.tile([0.0, 0.0, 0.0, 1.0], (len(s), 1)))
        steps = [pose_error(a, b) for a, b in zip(poses[:-1], poses[1:])]
        assert max(d for d, _ in steps) <= CARTESIAN_STEP_M * (1 + 1e-9)
        assert max(r for _, r in steps) <= CARTESIAN_STEP_RAD * (1 + 1e-9)
    same = np.array(interpolate_poses(T0, T0))
    np.testing.assert_array_equal(same[0], T0)
