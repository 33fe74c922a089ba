import math

import numpy as np

from planner.kinematics import Kinematics
from reports.paper_comparison import tcp_extents_cm


def test_extents_of_a_joint1_sweep_match_the_circle():
    """A pure J1 sweep of 180 deg moves the TCP on a horizontal half circle of radius rho; its X and Y
    ranges follow from the circle's angles, computed here without the product's code."""
    kin = Kinematics()
    q0 = np.array([0.0, 0.3, -1.0, 0.0, 0.7, 0.0])
    p = kin.tcp(q0)[:3, 3]
    rho, phi0 = math.hypot(p[0], p[1]), math.atan2(p[1], p[0])
    angles = np.linspace(-math.pi / 2, math.pi / 2, 2001)
    Q = np.tile(q0, (angles.size, 1))
    Q[:, 0] = angles
    ex, ey, ez = tcp_extents_cm(kin, Q)
    phis = phi0 + angles
    assert ex == pytest_approx((np.cos(phis).max() - np.cos(phis).min()) * rho * 100)
    assert ey == pytest_approx((np.sin(phis).max() - np.sin(phis).min()) * rho * 100)
    assert ez < 1e-9


def pytest_approx(v):
    import pytest

    return pytest.approx(v, rel=1e-6)
