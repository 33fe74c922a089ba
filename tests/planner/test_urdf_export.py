import xml.etree.ElementTree as ET

import numpy as np
import pinocchio as pin
import pytest

from collision_models.arm import load_arm_shapes
from planner.dynamics import Dynamics
from planner.kinematics import Kinematics
from planner.robot_model import RobotModel
from planner.urdf_export import export_urdf


@pytest.fixture(scope="module")
def urdf_path(tmp_path_factory):
    p = tmp_path_factory.mktemp("urdf") / "xarm6.urdf"
    p.write_text(export_urdf())
    return p


def test_pinocchio_loads_export_and_agrees(urdf_path):
    m = pin.buildModelFromUrdf(str(urdf_path))
    d = m.createData()
    kin, dyn = Kinematics(), Dynamics()
    tcp = m.getFrameId("tcp")
    rng = np.random.default_rng(0)
    lim = RobotModel.default().limits
    for _ in range(100):
        q = rng.uniform(lim.lower, lim.upper)
        qd, qdd = rng.normal(size=(2, 6))
        pin.framesForwardKinematics(m, d, q)
        np.testing.assert_allclose(d.oMf[tcp].homogeneous, kin.tcp(q), atol=1e-12)
        np.testing.assert_allclose(pin.rnea(m, d, q, qd, qdd), dyn.inverse_dynamics(q, qd, qdd), atol=1e-9)
    np.testing.assert_allclose(m.lowerPositionLimit, lim.lower)
    np.testing.assert_allclose(m.effortLimit, lim.torque)


def test_collision_shapes_follow_arm_yaml(urdf_path):
    root = ET.parse(urdf_path).getroot()
    n_coll = sum(len(link.findall("collision")) for link in root.findall("link"))
    shapes = load_arm_shapes()
    assert n_coll == sum(3 if np.linalg.norm(np.subtract(s.b, s.a)) > 1e-9 else 2 for s in shapes)


def test_mujoco_loads_export(urdf_path):
    mujoco = pytest.importorskip("mujoco")
    model = mujoco.MjModel.from_xml_path(str(urdf_path))
    assert model.nq == 6
    total = RobotModel.default()
    expected = sum(li.mass for li in total.inertials) + total.tool.mass
    assert model.body_mass.sum() == pytest.approx(expected, rel=1e-6)


def test_wide_joints_can_be_limited_to_pi(tmp_path):
    p = tmp_path / "narrow.urdf"
    p.write_text(export_urdf(limit_wide_joints_to_pi=True))
    m = pin.buildModelFromUrdf(str(p))
    assert m.upperPositionLimit[0] == pytest.approx(np.pi)
    assert m.upperPositionLimit[1] == pytest.approx(np.radians(120))
