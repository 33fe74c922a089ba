import math

import numpy as np
import pytest

from planner.dynamics import Dynamics, mechanical_energy, torque_profile
from planner.robot_model import LINK_INERTIALS, THETA2_OFFSET, RobotModel, Tool
from tests.independent import G, fk_frames, rnea


def _rotz(a):
    c, s = math.cos(a), math.sin(a)
    return np.array([[c, -s, 0], [s, c, 0], [0, 0, 1.0]])


def reference_bodies(robot: RobotModel, payload_kg: float):
    """Bodies per MDH frame, converted independently from the vendor-URDF-frame data."""
    bodies = []
    for i, li in enumerate(LINK_INERTIALS):
        ixx, ixy, ixz, iyy, iyz, izz = li.inertia
        I = np.array([[ixx, ixy, ixz], [ixy, iyy, iyz], [ixz, iyz, izz]])
        c = np.array(li.com)
        if i == 1:  # URDF link-2 frame = MDH frame 2 rotated by +theta2_offset... about z
            R = _rotz(-THETA2_OFFSET)
            c, I = R @ c, R @ I @ R.T
        bodies.append([(li.mass, c, I)])
    tool = robot.tool
    bodies[5].append((tool.mass, np.array(tool.com), np.diag(tool.inertia_diag)))
    if payload_kg:
        bodies[5].append((payload_kg, np.array(tool.tcp_xyz), np.zeros((3, 3))))
    return bodies


@pytest.mark.parametrize("payload", [0.0, 1.5, 5.0])
def test_rnea_matches_independent_newton_euler(payload):
    robot = RobotModel.default()
    dyn = Dynamics(robot, payload)
    bodies = reference_bodies(robot, payload)
    rng = np.random.default_rng(42)
    lim = robot.limits
    for _ in range(200):
        q = rng.uniform(lim.lower, lim.upper)
        qd = rng.uniform(-3, 3, 6)
        qdd = rng.uniform(-10, 10, 6)
        np.testing.assert_allclose(dyn.inverse_dynamics(q, qd, qdd), rnea(q, qd, qdd, bodies), atol=1e-9, rtol=0)


def test_gravity_is_gradient_of_potential_energy():
    """G(q) = dV/dq with V = sum m g z_com, differentiated numerically with the independent FK."""
    robot = RobotModel.default()
    dyn = Dynamics(robot, 2.0)
    bodies = reference_bodies(robot, 2.0)

    def V(q):
        frames = fk_frames(q)
        return sum(m * G * (frames[i] @ np.append(c, 1.0))[2] for i in range(6) for m, c, _ in bodies[i])

    rng = np.random.default_rng(1)
    h = 1e-6
    for _ in range(20):
        q = rng.uniform(-2, 2, 6)
        grad = np.array([(V(q + h * e) - V(q - h * e)) / (2 * h) for e in np.eye(6)])
        np.testing.assert_allclose(dyn.gravity(q), grad, atol=1e-6)


def test_gravity_at_hand_derived_zero_pose():
    """At q = 0, axes 1 and 6 are vertical (no gravity torque); joint 2's axis is +y through the
    shoulder, so tau2 = -g * sum(m_k * x_k) over every mass outboard of joint 2."""
    robot = RobotModel.default().with_tool(Tool.none())
    dyn = Dynamics(robot, 0.0)
    tau = dyn.gravity(np.zeros(6))
    assert abs(tau[0]) < 1e-12 and abs(tau[5]) < 1e-12
    frames = fk_frames(np.zeros(6))
    bodies = reference_bodies(robot, 0.0)
    x_moment = sum(m * (frames[i] @ np.append(c, 1.0))[0] for i in range(1, 6) for m, c, _ in bodies[i])
    assert tau[1] == pytest.approx(-G * x_moment, abs=1e-9)


def test_mass_matrix_symmetric_positive_and_consistent_with_rnea():
    dyn = Dynamics(RobotModel.default(), 1.0)
    rng = np.random.default_rng(5)
    for _ in range(20):
        q, qd, qdd = rng.normal(size=(3, 6))
        M = dyn.mass_matrix(q)
        np.testing.assert_allclose(M, M.T, atol=1e-14)
        assert np.all(np.linalg.eigvalsh(M) > 0)
        tau = dyn.inverse_dynamics(q, qd, qdd)
        np.testing.assert_allclose(tau, M @ qdd + dyn.coriolis_times_qd(q, qd) + dyn.gravity(q), atol=1e-10)


def test_payload_gravity_torque_is_jacobian_transpose_of_its_weight():
    """A point payload m at the TCP adds J_v(q)^T (0, 0, m g) to the gravity torques (virtual work)."""
    from planner.kinematics import Kinematics

    kin = Kinematics(RobotModel.default())
    d0, d5 = Dynamics(RobotModel.default(), 0.0), Dynamics(RobotModel.default(), 5.0)
    rng = np.random.default_rng(8)
    for _ in range(20):
        q = rng.uniform(-2, 2, 6)
        J = kin.jacobian(q, "tcp")
        np.testing.assert_allclose(d5.gravity(q) - d0.gravity(q), J[:3].T @ np.array([0, 0, 5.0 * G]), atol=1e-9)


def test_energy_integral_matches_closed_form():
    # constant torque 2 N m on joint 1 moving at 0.5 rad/s for 3 s: 3 J
    t = np.linspace(0, 3, 301)
    tau = np.zeros((301, 6))
    tau[:, 0] = 2.0
    qd = np.zeros((301, 6))
    qd[:, 0] = -0.5  # sign must not matter: |tau qd|
    assert mechanical_energy(t, tau, qd) == pytest.approx(3.0, rel=1e-12)


def test_torque_profile_peaks():
    dyn = Dynamics(RobotModel.default(), 0.0)
    t = np.linspace(0, 1, 11)
    Q = np.outer(t, [0.1, 0.5, -0.5, 0, 0.5, 0])
    prof = torque_profile(dyn, t, Q, np.zeros_like(Q), np.zeros_like(Q))
    ref = np.abs([dyn.gravity(q) for q in Q]).max(axis=0)
    np.testing.assert_allclose(prof.peak_abs, ref, atol=1e-12)
