"""The trajectory source on its own: phase sequence from contact, and a 5 cm correction jump
blended into the command within the velocity/acceleration/jerk limits."""

import numpy as np
import pytest
from pydrake.systems.analysis import Simulator
from pydrake.systems.framework import DiagramBuilder
from pydrake.systems.primitives import ConstantVectorSource, LogVectorOutput, TrajectorySource
from pydrake.trajectories import PiecewisePolynomial

from drake_us.planning import command as cmd
from drake_us.planning.blending import BlendingConfig
from drake_us.planning.command import Phase
from drake_us.planning.path import PlaceholderArmTopPath
from drake_us.planning.scan_plan import PlanScan, ScanConfig
from drake_us.planning.trajectory_source import ScanTrajectorySource
from drake_us.scenario import LoadScenario
from tests.conftest import SCENARIO_FILE


@pytest.fixture(scope="module")
def plan():
    scenario = LoadScenario(filename=SCENARIO_FILE, scenario_name="SimScan")
    path = PlaceholderArmTopPath(scenario.patient.X_WA.GetDeterministicValue(), end_x_m=0.16)
    config = ScanConfig(blending=BlendingConfig(max_offset_m=0.06))
    return PlanScan(scenario, path, config, force_limit_N=15.0)


def test_phases_and_smoothed_5cm_correction_jump(plan):
    builder = DiagramBuilder()
    source = builder.AddSystem(ScanTrajectorySource(plan))
    # The tissue pushes the probe back with the target force (beam axis points down, -z_W).
    wrench = builder.AddSystem(ConstantVectorSource([0, 0, 0, 0, 0, plan.config.target_force_N]))
    builder.Connect(wrench.get_output_port(), source.GetInputPort("probe_wrench"))
    t_scan_est = plan.approach.duration + 0.5
    t_jump = t_scan_est + 2.0
    jump = PiecewisePolynomial.ZeroOrderHold([0.0, t_jump, 1e3], [[0.0, 0.05, 0.05], [0.0] * 3])
    correction = builder.AddSystem(TrajectorySource(jump))
    builder.Connect(correction.get_output_port(), source.GetInputPort("lateral_correction"))
    log = LogVectorOutput(source.get_command_output_port(), builder, 0.001)
    diagram = builder.Build()
    simulator = Simulator(diagram)
    simulator.AdvanceTo(t_jump + 6.0)
    data = log.FindLog(simulator.get_context()).data()
    t = log.FindLog(simulator.get_context()).sample_times()
    phases = data[cmd.PHASE]
    # approach -> descend (contact at once: the force is there) -> scan, in order.
    seen = [int(p) for i, p in enumerate(phases) if i == 0 or p != phases[i - 1]]
    assert seen[:3] == [Phase.APPROACH, Phase.DESCEND, Phase.SCAN]
    scan = phases == Phase.SCAN
    assert scan[np.searchsorted(t, t_jump)]
    # Offset of the command from the planned scan pose, along the probe's x axis.
    k0 = np.argmax(scan)
    rows = np.where(scan)[0]
    offsets = []
    for k in rows:
        tau = t[k] - t[k0]
        nominal = plan.scan.poses.GetPose(min(tau, plan.scan.duration))
        R = data[cmd.R_WPD, k].reshape(3, 3)
        offsets.append(R[:, 0] @ (data[cmd.P_WPD, k] - nominal.translation()))
    offsets = np.array(offsets)
    limits = plan.config.blending
    dt = 0.001
    v = np.diff(offsets) / dt
    a = np.diff(v) / dt
    j = np.diff(a) / dt
    assert offsets.max() == pytest.approx(0.05, abs=2e-4)
    assert np.abs(v).max() <= limits.max_velocity_m_s * 1.05
    assert np.abs(a).max() <= limits.max_acceleration_m_s2 * 1.1
    assert np.abs(j).max() <= limits.max_jerk_m_s3 * 1.2


def test_no_contact_lifts_off_and_goes_home(plan):
    builder = DiagramBuilder()
    source = builder.AddSystem(ScanTrajectorySource(plan))
    nothing = builder.AddSystem(ConstantVectorSource(np.zeros(6)))
    builder.Connect(nothing.get_output_port(), source.GetInputPort("probe_wrench"))
    log = LogVectorOutput(source.get_command_output_port(), builder, 0.001)
    simulator = Simulator(builder.Build())
    c = plan.config
    simulator.AdvanceTo(plan.approach.duration + c.max_descend_m / c.descend_speed_m_s
                        + c.liftoff_duration_s + plan.home_from_hover.duration + 0.5)
    data = log.FindLog(simulator.get_context()).data()
    phases = data[cmd.PHASE]
    seen = [int(p) for i, p in enumerate(phases) if i == 0 or p != phases[i - 1]]
    assert seen == [Phase.APPROACH, Phase.DESCEND, Phase.LIFTOFF, Phase.HOME, Phase.DONE]
    assert not np.any(data[cmd.TARGET_FORCE] > 0)
    # Back at home, at rest, and the command never jumped.
    assert np.allclose(data[cmd.Q_REF, -1], plan.q_home, atol=1e-6)
    steps = np.linalg.norm(np.diff(data[cmd.P_WPD], axis=1), axis=0)
    assert steps.max() < 0.2 * 0.001   # < 0.2 m/s anywhere
