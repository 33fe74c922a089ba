"""The compiled Newton-Euler (planner.kernels.dynamics) against pinocchio and the independent one."""
import numpy as np
import pinocchio as pin
import pytest

from planner.dynamics import Dynamics
from planner.robot_model import RobotModel
from tests.independent import rnea
from tests.planner.test_dynamics import reference_bodies


def _states(n, seed):
    rng = np.random.default_rng(seed)
    lim = RobotModel.default().limits
    return rng.uniform(lim.lower, lim.upper, (n, 6)), rng.uniform(-3, 3, (n, 6)), rng.uniform(-10, 10, (n, 6))


@pytest.mark.parametrize("payload", [0.0, 1.5, 5.0])
def test_compiled_rnea_matches_pinocchio(payload):
    dyn = Dynamics(RobotModel.default(), payload)
    assert dyn.compiled
    Q, QD, QDD = _states(2000, 7)
    tau = dyn.inverse_dynamics_batch(Q, QD, QDD)
    data = dyn.model.createData()
    ref = np.array([pin.rnea(dyn.model, data, Q[k], QD[k], QDD[k]) for k in range(len(Q))])
    np.testing.assert_allclose(tau, ref, atol=1e-12, rtol=0)
    G = dyn.gravity_batch(Q)
    ref_g = np.array([pin.computeGeneralizedGravity(dyn.model, data, q) for q in Q])
    np.testing.assert_allclose(G, ref_g, atol=1e-12, rtol=0)


@pytest.mark.parametrize("payload", [0.0, 2.5])
def test_compiled_rnea_matches_independent_newton_euler(payload):
    robot = RobotModel.default()
    bodies = reference_bodies(robot, payload)
    Q, QD, QDD = _states(300, 11)
    tau = Dynamics(robot, payload).inverse_dynamics_batch(Q, QD, QDD)
    ref = np.array([rnea(Q[k], QD[k], QDD[k], bodies) for k in range(len(Q))])
    np.testing.assert_allclose(tau, ref, atol=1e-9, rtol=0)


def test_torque_rows_match_reference_and_reproduce_the_torque():
    """(a, b, c) agree with the per-point pinocchio rows, and a s'' + b s'^2 + c is the torque of
    the path motion q(t) with qd = q' s', qdd = q' s'' + q'' s'^2."""
    Q, Ps, Pss = _states(400, 3)
    compiled, reference = Dynamics(RobotModel.default(), 1.0), Dynamics(RobotModel.default(), 1.0, compiled=False)
    rows = compiled.torque_rows(Q, Ps, Pss)
    for got, want in zip(rows, reference.torque_rows(Q, Ps, Pss)):
        np.testing.assert_allclose(got, want, atol=1e-12, rtol=0)
    a, b, c = rows
    rng = np.random.default_rng(5)
    sd, sdd = rng.uniform(0, 2, (len(Q), 1)), rng.uniform(-5, 5, (len(Q), 1))
    tau = reference.inverse_dynamics_batch(Q, Ps * sd, Ps * sdd + Pss * sd**2)
    np.testing.assert_allclose(a * sdd + b * sd**2 + c, tau, atol=1e-10, rtol=0)


def test_rejects_a_model_it_cannot_compute():
    from planner.kernels.dynamics import chain_arrays

    m = pin.buildSampleModelManipulator()
    with pytest.raises(ValueError, match="revolute-z"):
        chain_arrays(m)
