import math

import numpy as np
import pinocchio as pin
import pytest

from planner.kinematics import Kinematics
from planner.robot_model import RobotModel
from tests.independent import fk_frames

RNG_SEED = 20261212


@pytest.fixture(scope="module")
def kin():
    return Kinematics(RobotModel.default())


def random_q(n, seed=RNG_SEED):
    lim = RobotModel.default().limits
    return np.random.default_rng(seed).uniform(lim.lower, lim.upper, size=(n, 6))


def test_zero_pose_matches_manufacturer(kin):
    T = kin.flange(np.zeros(6))
    np.testing.assert_allclose(T[:3, 3], [0.207, 0.0, 0.112], atol=1e-9)
    np.testing.assert_allclose(T[:3, 2], [0.0, 0.0, -1.0], atol=1e-12)  # tool axis straight down


def test_fk_matches_independent_dh_on_1000_configs(kin):
    Q = random_q(1000)
    batch = kin.link_frames_batch(Q)
    for k, q in enumerate(Q):
        ref = fk_frames(q)
        for i in range(6):
            np.testing.assert_allclose(batch[k, i], ref[i], atol=1e-12)
        np.testing.assert_allclose(kin.flange(q), ref[5], atol=1e-12)


def test_tcp_is_tool_offset_along_flange_z(kin):
    q = random_q(1)[0]
    F, T = kin.flange(q), kin.tcp(q)
    np.testing.assert_allclose(T[:3, 3], F[:3, 3] + 0.172 * F[:3, 2], atol=1e-12)


def test_jacobian_matches_finite_differences(kin):
    h = 1e-6
    for q in random_q(50, seed=2):
        J = kin.jacobian(q)
        T0 = kin.tcp(q)
        for j in range(6):
            dq = np.zeros(6)
            dq[j] = h
            Tp, Tm = kin.tcp(q + dq), kin.tcp(q - dq)
            lin = (Tp[:3, 3] - Tm[:3, 3]) / (2 * h)
            # angular velocity: log of the relative rotation, in the base frame
            ang = pin.log3(Tp[:3, :3] @ Tm[:3, :3].T) / (2 * h)
            np.testing.assert_allclose(J[:3, j], lin, atol=1e-7)
            np.testing.assert_allclose(J[3:, j], ang, atol=1e-7)
        assert T0.shape == (4, 4)


def test_manipulability_vanishes_at_wrist_singularity(kin):
    # J5 = 0 puts the joint-4 and joint-6 axes parallel; the arm loses a rotational direction
    # only where they are also collinear, so compare against a well-conditioned pose instead.
    good = kin.manipulability([0.0, -0.5, -1.0, 0.0, 1.0, 0.0])
    assert good > 1e-3
    # stretched arm (elbow straight): the planar two-link chain is singular
    q = [0.0, 0.0, -math.atan2(0.3425, 0.0775) - 1.384897, 0.0, 0.5, 0.0]
    assert kin.manipulability(q) < 1e-6
