"""Hybrid impedance law and safety logic as plain functions."""

import numpy as np
import pytest
from pydrake.math import RollPitchYaw, RotationMatrix
from pydrake.multibody.tree import JacobianWrtVariable

from drake_us.control.hybrid_impedance import (
    ContactForceFromWrench, HybridImpedanceLaw, ImpedanceConfig, RotationError,
    ValidateImpedanceConfig)
from drake_us.robot.model import MakeRobotModel
from drake_us.control.safety import (
    CheckLimits, Mode, NextMode, Reason, RetractJointStep, SafetyConfig)
from drake_us.errors import DrakeUsError
from drake_us.scenario import LoadScenario


@pytest.fixture(scope="module")
def robot():
    from tests.conftest import SCENARIO_FILE
    return MakeRobotModel(LoadScenario(filename=SCENARIO_FILE, scenario_name="SimScan"))


@pytest.fixture(scope="module")
def kin(robot):
    plant = robot.plant
    ctx = plant.CreateDefaultContext()
    q = np.array([-0.45, 1.0, 0.08, -1.29, -0.09, 0.84, -0.35])
    plant.SetPositions(ctx, q)
    X = plant.CalcRelativeTransform(ctx, plant.world_frame(), robot.tip_frame)
    J = plant.CalcJacobianSpatialVelocity(ctx, JacobianWrtVariable.kV, robot.tip_frame,
                                          np.zeros(3), plant.world_frame(), plant.world_frame())
    return q, X, J, plant.CalcMassMatrix(ctx)


def test_rotation_error_matches_angle_axis():
    rng = np.random.default_rng(1)
    for _ in range(20):
        R1 = RotationMatrix(RollPitchYaw(rng.uniform(-3, 3, 3)))
        R2 = RotationMatrix(RollPitchYaw(rng.uniform(-3, 3, 3)))
        aa = R1.inverse().multiply(R2).ToAngleAxis()
        assert np.allclose(RotationError(R1.matrix(), R2.matrix()), aa.angle() * aa.axis(), atol=1e-6)
    assert np.allclose(RotationError(np.eye(3), np.eye(3)), 0.0)


def test_contact_force_sign():
    R = RotationMatrix.MakeXRotation(np.pi).matrix()   # beam axis pointing down (-z_W)
    F_W = np.array([0, 0, 0, 0, 0, 4.0])               # tissue pushes the probe up
    assert ContactForceFromWrench(F_W, R) == pytest.approx(4.0)


def _Law(robot, **kwargs):
    return HybridImpedanceLaw(ImpedanceConfig(**kwargs), effort_limit=robot.effort_limit,
                              velocity_limit=robot.velocity_limit)


def _Update(law, kin, *, dp_P=np.zeros(3), force_mode=False, measured=0.0, offset=0.0,
            was_force_mode=None, v=None):
    q, X, J, M = kin
    R = X.rotation().matrix()
    return law.Update(
        q=q, v=np.zeros(7) if v is None else v, R_WP=R, p_WP=X.translation(), J_WP_W=J, M=M,
        R_WPd=R, p_WPd=X.translation() + R @ dp_P, V_WPd_W=np.zeros(6), q_posture=q,
        force_mode=force_mode, target_force_N=5.0, measured_force_N=measured,
        force_offset_m=offset, was_force_mode=force_mode if was_force_mode is None else was_force_mode,
        compliant_beam=True, gravity_torque=None)


def test_stiffness_in_probe_frame(robot, kin):
    law = _Law(robot)
    q, X, J, M = kin
    step = _Update(law, kin, dp_P=np.array([0.001, -0.002, 0.003]))
    # The joint torque is J^T F (posture term vanishes at q = posture): recover F in W.
    F_W = np.linalg.lstsq(J.T, step.tau, rcond=None)[0]
    R = X.rotation().matrix()
    f_P = R.T @ F_W[3:]
    assert np.allclose(f_P, [2.0, -4.0, 0.9], atol=1e-6)     # 2000, 2000, 300 N/m
    assert np.allclose(F_W[:3], 0.0, atol=1e-6)


def test_force_loop_pushes_harder_when_force_is_low(robot, kin):
    law = _Law(robot)
    q, X, J, M = kin
    # Expected from the gains alone (not from the offset the law returns): one 1 ms tick of the
    # integral moves the rest point by dt * k_i * (target - measured) / k = 1e-3 * 12 * 2 / 300 =
    # 0.08 mm, and the beam force is the target plus k times the new offset (e_beam = 0 here).
    low = _Update(law, kin, force_mode=True, measured=3.0, offset=0.001)
    assert low.force_offset_m == pytest.approx(0.00108, rel=1e-9)
    F_W = np.linalg.lstsq(J.T, low.tau, rcond=None)[0]
    f_P = X.rotation().matrix().T @ F_W[3:]
    assert f_P[2] == pytest.approx(5.0 + 300.0 * 0.00108, rel=1e-6)    # 5.324 N
    high = _Update(law, kin, force_mode=True, measured=7.0, offset=0.001)
    assert high.force_offset_m == pytest.approx(0.00092, rel=1e-9)
    F_W = np.linalg.lstsq(J.T, high.tau, rcond=None)[0]
    assert (X.rotation().matrix().T @ F_W[3:])[2] == pytest.approx(5.0 + 300.0 * 0.00092, rel=1e-6)
    # Entering force mode is bumpless: the force command starts at the measured force.
    entry = _Update(law, kin, force_mode=True, measured=2.0, offset=0.0, was_force_mode=False)
    F_W = np.linalg.lstsq(J.T, entry.tau, rcond=None)[0]
    # (plus one tick of the integral: 1 ms * 12/s * 3 N)
    assert (X.rotation().matrix().T @ F_W[3:])[2] == pytest.approx(2.036, abs=1e-3)


def test_qp_enforces_torque_and_velocity_limits(robot, kin):
    law = _Law(robot)
    q, X, J, M = kin
    step = _Update(law, kin, dp_P=np.array([0.5, 0.5, 0.0]))
    assert step.limited
    assert np.all(np.abs(step.tau) <= robot.effort_limit * 0.9 + 1e-6)
    v_next = np.linalg.solve(M, step.tau) * law.config.period_s
    assert np.all(np.abs(v_next) <= robot.velocity_limit + 1e-6)
    near_limit = robot.velocity_limit * 0.999
    step = _Update(law, kin, dp_P=np.array([0.05, 0.0, 0.0]), v=near_limit)
    v_next = near_limit + np.linalg.solve(M, step.tau) * law.config.period_s
    assert np.all(v_next <= robot.velocity_limit + 1e-6)


def test_bad_gains_refused():
    with pytest.raises(DrakeUsError, match="below the safety force limit"):
        ValidateImpedanceConfig(ImpedanceConfig(target_force_N=16.0), force_limit_N=15.0)
    with pytest.raises(DrakeUsError, match="125, 500"):
        ValidateImpedanceConfig(ImpedanceConfig(compliant_stiffness_N_m=1000.0), force_limit_N=15.0)
    with pytest.raises(DrakeUsError):
        ValidateImpedanceConfig(ImpedanceConfig(damping_ratio=np.nan), force_limit_N=15.0)


def _Check(**overrides):
    args = dict(t=1.0, force_N=5.0, p_WP=np.array([0.6, -0.2, 0.1]), speed_m_s=0.01,
                q=np.zeros(7), q_lower=-np.ones(7) * 2, q_upper=np.ones(7) * 2,
                tau_command=np.zeros(7), estop=False, state_stamp=0.999, command_stamp=0.999,
                image_stamp=None)
    args.update(overrides)
    return CheckLimits(SafetyConfig(), **args)


def test_check_limits_each_reason_and_priority():
    assert _Check() == Reason.NONE
    assert _Check(estop=True, force_N=30.0) == Reason.ESTOP
    assert _Check(force_N=15.5) == Reason.FORCE_LIMIT
    assert _Check(state_stamp=0.9) == Reason.STALE_STATE
    assert _Check(command_stamp=0.9) == Reason.STALE_COMMAND
    assert _Check(image_stamp=0.1) == Reason.STALE_IMAGE
    assert _Check(speed_m_s=0.5) == Reason.SPEED_LIMIT
    assert _Check(p_WP=np.array([0.6, -0.2, 0.0])) == Reason.WORKSPACE
    assert _Check(q=np.array([1.99, 0, 0, 0, 0, 0, 0])) == Reason.JOINT_LIMIT
    assert _Check(tau_command=np.full(7, np.nan)) == Reason.BAD_COMMAND
    # A non-finite measurement is outside every bound, never inside.
    assert _Check(p_WP=np.array([0.6, np.nan, 0.3])) == Reason.WORKSPACE
    assert _Check(q=np.array([0, 0, np.nan, 0, 0, 0, 0])) == Reason.JOINT_LIMIT
    # The supervisor passes its bounds precomputed, as lists: the same answers.
    c = SafetyConfig()
    lists = dict(workspace=(list(c.workspace_lower_m), list(c.workspace_upper_m)),
                 joint_bounds=([-2.0] * 7, [2.0] * 7))
    assert _Check(**lists) == Reason.NONE
    assert _Check(q=np.array([0, 0, 0, 2.01, 0, 0, 0]), **lists) == Reason.JOINT_LIMIT


def test_modes_only_escalate():
    assert NextMode(Mode.NOMINAL, Reason.NONE) == Mode.NOMINAL
    assert NextMode(Mode.NOMINAL, Reason.STALE_STATE) == Mode.HOLD
    assert NextMode(Mode.HOLD, Reason.FORCE_LIMIT) == Mode.RETRACT
    assert NextMode(Mode.RETRACT, Reason.STALE_STATE) == Mode.RETRACT
    assert NextMode(Mode.RETRACT, Reason.ESTOP) == Mode.STOPPED
    assert NextMode(Mode.HOLD, Reason.NONE) == Mode.HOLD


def test_retract_step_moves_back_along_beam(robot, kin):
    q, X, J, M = kin
    dq = RetractJointStep(J, X.rotation().matrix(), 0.03)
    plant = robot.plant
    ctx = plant.CreateDefaultContext()
    plant.SetPositions(ctx, q + dq)
    X2 = plant.CalcRelativeTransform(ctx, plant.world_frame(), robot.tip_frame)
    d_P = X.rotation().matrix().T @ (X2.translation() - X.translation())
    assert d_P[2] == pytest.approx(-0.03, abs=1e-3)
    assert np.linalg.norm(d_P[:2]) < 1e-3


def test_supervisor_passes_torque_through_clipped_and_never_nan(robot):
    from drake_us.control.supervisor_system import SafetySupervisor
    supervisor = SafetySupervisor(robot, SafetyConfig(), add_gravity=False)
    context = supervisor.CreateDefaultContext()
    port = supervisor.GetOutputPort("iiwa_torque")
    command = supervisor.GetInputPort("torque_command")
    tau = np.linspace(-1000.0, 1000.0, 7)
    command.FixValue(context, tau)
    np.testing.assert_array_equal(port.Eval(context),
                                  np.clip(tau, -robot.effort_limit, robot.effort_limit))
    for bad in (np.nan, np.inf, -np.inf):
        command.FixValue(context, np.r_[np.ones(6), bad])
        np.testing.assert_array_equal(port.Eval(context), np.zeros(7))
