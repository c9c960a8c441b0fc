"""Our iiwa 14 model against KUKA's DH table and published limits."""

import importlib.util

import numpy as np
import pytest
from pydrake.multibody.parsing import Parser
from pydrake.multibody.plant import MultibodyPlant

from drake_us.paths import MODELS_DIR, AddDrakeUsPackage

DH_D = [0.36, 0.0, 0.42, 0.0, 0.40, 0.0, 0.126]
DH_ALPHA_DEG = [-90, 90, 90, -90, -90, 90, 0]
POSITION_LIMIT_DEG = [170, 120, 170, 120, 170, 120, 175]
VELOCITY_LIMIT_DEG_S = [85, 85, 100, 75, 130, 135, 135]
EFFORT_LIMIT_NM = [320, 320, 176, 176, 110, 40, 40]


def _DhFlangePose(q):
    """Standard DH (a = 0): T = prod Rz(q_i) Tz(d_i) Rx(alpha_i)."""
    T = np.eye(4)
    for qi, d, alpha in zip(q, DH_D, np.radians(DH_ALPHA_DEG)):
        ct, st, ca, sa = np.cos(qi), np.sin(qi), np.cos(alpha), np.sin(alpha)
        T = T @ np.array([[ct, -st * ca, st * sa, 0], [st, ct * ca, -ct * sa, 0], [0, sa, ca, d], [0, 0, 0, 1]])
    return T


@pytest.fixture(scope="module")
def iiwa():
    plant = MultibodyPlant(0.0)
    parser = Parser(plant)
    AddDrakeUsPackage(parser.package_map())
    parser.AddModels(url="package://drake_us/iiwa14/iiwa14.urdf")
    plant.WeldFrames(plant.world_frame(), plant.GetFrameByName("iiwa_link_0"))
    plant.Finalize()
    return plant


def test_flange_matches_dh_table(iiwa):
    context = iiwa.CreateDefaultContext()
    flange = iiwa.GetFrameByName("iiwa_flange")
    rng = np.random.default_rng(0)
    lower, upper = iiwa.GetPositionLowerLimits(), iiwa.GetPositionUpperLimits()
    for _ in range(50):
        q = rng.uniform(lower, upper)
        iiwa.SetPositions(context, q)
        X_WF = iiwa.CalcRelativeTransform(context, iiwa.world_frame(), flange).GetAsMatrix4()
        np.testing.assert_allclose(X_WF, _DhFlangePose(q), atol=1e-6)


def test_link7_origin_and_flange_offset(iiwa):
    context = iiwa.CreateDefaultContext()
    rng = np.random.default_rng(1)
    iiwa.SetPositions(context, rng.uniform(-1, 1, 7))
    X_W6 = iiwa.CalcRelativeTransform(context, iiwa.world_frame(), iiwa.GetFrameByName("iiwa_link_6"))
    X_W7 = iiwa.CalcRelativeTransform(context, iiwa.world_frame(), iiwa.GetFrameByName("iiwa_link_7"))
    X_7F = iiwa.GetFrameByName("iiwa_flange").GetFixedPoseInBodyFrame()
    # Link 7's origin lies 0.081 m along joint 7 (its own z) past the joint-6 axis (link 6's z).
    p_67 = X_W7.translation() - X_W6.translation()
    np.testing.assert_allclose(p_67, 0.081 * X_W7.rotation().col(2), atol=1e-9)
    np.testing.assert_allclose(X_7F.translation(), [0, 0, 0.045], atol=1e-12)
    np.testing.assert_allclose(X_7F.rotation().matrix(), np.eye(3), atol=1e-12)


def test_names_limits_and_mass(iiwa):
    for i in range(1, 8):
        joint = iiwa.GetJointByName(f"iiwa_joint_{i}")
        limit = np.radians(POSITION_LIMIT_DEG[i - 1])
        np.testing.assert_allclose(joint.position_lower_limits(), [-limit], atol=1e-8)
        np.testing.assert_allclose(joint.position_upper_limits(), [limit], atol=1e-8)
        np.testing.assert_allclose(
            joint.velocity_upper_limits(), [np.radians(VELOCITY_LIMIT_DEG_S[i - 1])], atol=1e-8
        )
        actuator = iiwa.get_joint_actuator(iiwa.GetJointActuatorIndices()[i - 1])
        assert actuator.joint().name() == f"iiwa_joint_{i}"
        assert actuator.effort_limit() == pytest.approx(EFFORT_LIMIT_NM[i - 1])
    masses = [iiwa.GetBodyByName(f"iiwa_link_{i}").default_mass() for i in range(8)]
    assert 28.0 <= sum(masses) <= 32.0
    for i in range(8):
        body = iiwa.GetBodyByName(f"iiwa_link_{i}")
        inertia = body.default_spatial_inertia()
        assert inertia.IsPhysicallyValid()


def test_shipped_urdf_is_what_the_generator_writes():
    path = MODELS_DIR / "iiwa14" / "generate_iiwa14.py"
    spec = importlib.util.spec_from_file_location("generate_iiwa14", path)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    assert (MODELS_DIR / "iiwa14" / "iiwa14.urdf").read_text() == module.MakeUrdf()


def test_models_need_no_remote_package():
    for path in MODELS_DIR.rglob("*"):
        if path.suffix in (".urdf", ".sdf", ".xml", ".yaml"):
            assert "drake_models" not in path.read_text(), path
