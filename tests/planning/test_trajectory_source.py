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


def _RunSource(source_factory, plan, *, stop_at=None, pause=None, plan_at=None, end_s=None):
    """Simulates a source alone (the tissue pushing back with the target force); returns (t, command log)."""
    from pydrake.common.value import AbstractValue
    from pydrake.systems.framework import LeafSystem

    builder = DiagramBuilder()
    source = builder.AddSystem(source_factory())
    wrench = builder.AddSystem(ConstantVectorSource([0, 0, 0, 0, 0, plan.config.target_force_N]))
    builder.Connect(wrench.get_output_port(), source.GetInputPort("probe_wrench"))

    def Step(times_values):
        traj = PiecewisePolynomial.ZeroOrderHold([0.0] + [t for t, _ in times_values] + [1e4],
                                                 [[0.0] + [v for _, v in times_values] + [times_values[-1][1]]])
        return builder.AddSystem(TrajectorySource(traj))

    if stop_at is not None:
        builder.Connect(Step([(stop_at, 1.0)]).get_output_port(), source.GetInputPort("stop"))
    if pause is not None:
        builder.Connect(Step([(pause[0], 1.0), (pause[1], 0.0)]).get_output_port(), source.GetInputPort("pause"))
    if plan_at is not None:
        class PlanLater(LeafSystem):
            def __init__(self):
                super().__init__()
                self.DeclareAbstractOutputPort("plan", lambda: AbstractValue.Make(None),
                                               lambda c, o: o.set_value(plan if c.get_time() >= plan_at else None))

        builder.Connect(builder.AddSystem(PlanLater()).get_output_port(), source.GetInputPort("plan"))
    log = LogVectorOutput(source.get_command_output_port(), builder, 0.001)
    simulator = Simulator(builder.Build())
    simulator.AdvanceTo(end_s)
    found = log.FindLog(simulator.get_context())
    return found.sample_times(), found.data()


def test_without_a_plan_the_source_holds_home_until_one_arrives(plan):
    from drake_us.planning.trajectory_source import ScanTrajectorySource as Source

    X_home = plan.approach.poses.GetPose(0.0)
    t, data = _RunSource(lambda: Source(None, config=plan.config, q_home=plan.q_home, X_WP_home=X_home),
                         plan, plan_at=0.5, end_s=1.0)
    wait = data[cmd.PHASE] == Phase.WAIT
    assert wait[t < 0.49].all() and not wait[t > 0.52].any()
    assert np.allclose(data[cmd.P_WPD][:, wait], X_home.translation()[:, None])
    assert np.allclose(data[cmd.Q_REF][:, wait], np.asarray(plan.q_home)[:, None])
    assert set(np.unique(data[cmd.PHASE][~wait])) == {Phase.APPROACH}


def test_a_stop_mid_scan_lifts_off_along_the_beam_and_holds(plan):
    t_stop = plan.approach.duration + 3.0
    t, data = _RunSource(lambda: ScanTrajectorySource(plan), plan, stop_at=t_stop, end_s=t_stop + 3.0)
    phases = data[cmd.PHASE]
    k = np.searchsorted(t, t_stop + 0.01)
    assert phases[k - 20] == Phase.SCAN and phases[k] == Phase.LIFTOFF
    assert phases[-1] == Phase.DONE and Phase.HOME not in set(phases)
    p_stop, p_end = data[cmd.P_WPD, k - 1], data[cmd.P_WPD, -1]
    beam = data[cmd.R_WPD, k - 1].reshape(3, 3)[:, 2]
    lift = p_end - p_stop
    # Straight back along the beam by the hover distance, force regulation off.
    assert np.linalg.norm(lift + plan.config.hover_distance_m * beam) < 1e-3
    assert data[cmd.TARGET_FORCE, -1] == 0.0
    assert np.max(np.abs(np.diff(data[cmd.P_WPD][:, k - 1:], axis=1))) < 2e-4  # no jump


def test_a_pause_holds_the_scan_in_place_then_it_goes_on(plan):
    t0 = plan.approach.duration + 2.0
    t, data = _RunSource(lambda: ScanTrajectorySource(plan), plan, pause=(t0, t0 + 0.5), end_s=t0 + 1.5)
    held = (t > t0 + 0.01) & (t < t0 + 0.49)
    assert (data[cmd.PHASE][held] == Phase.SCAN).all()
    p = data[cmd.P_WPD][:, held]
    assert np.max(np.linalg.norm(p - p[:, :1], axis=0)) < 1e-6
    assert np.allclose(data[cmd.V_WPD][:, held], 0.0)
    after = (t > t0 + 0.6) & (t < t0 + 1.4)
    moved = np.linalg.norm(data[cmd.P_WPD][:, after][:, -1] - data[cmd.P_WPD][:, after][:, 0])
    assert moved > 0.5 * plan.config.timing.scan_speed_m_s * 0.8


def test_the_aimed_beam_is_the_registered_beam_seen_from_the_commanded_probe(plan):
    import dataclasses

    from pydrake.math import RollPitchYaw

    # The poses as if the planner had turned each registered beam 25 deg back about its y: the
    # registered beam is then 25 deg the other way in the commanded probe, within its image plane.
    turn = RollPitchYaw(0.0, np.radians(25.0), 0.0).ToRotationMatrix().matrix()
    ts = np.linspace(0.0, plan.scan.duration, 200)
    aims = []
    for tau in ts:
        X = plan.scan.poses.GetPose(tau)
        aims.append(np.concatenate([X.translation(), X.rotation().matrix() @ turn[:, 2]]))
    turned = dataclasses.replace(plan, beam_aims_W=np.array(aims))
    builder = DiagramBuilder()
    source = builder.AddSystem(ScanTrajectorySource(turned))
    wrench = builder.AddSystem(ConstantVectorSource([0, 0, 0, 0, 0, plan.config.target_force_N]))
    builder.Connect(wrench.get_output_port(), source.GetInputPort("probe_wrench"))
    aim_log = LogVectorOutput(source.GetOutputPort("aimed_beam"), builder, 0.01)
    phase_log = LogVectorOutput(source.GetOutputPort("phase"), builder, 0.01)
    simulator = Simulator(builder.Build())
    simulator.AdvanceTo(plan.approach.duration + 0.5 + 0.6 * plan.scan.duration)
    b = aim_log.FindLog(simulator.get_context()).data()
    phase = phase_log.FindLog(simulator.get_context()).data()[0]
    scan = phase == Phase.SCAN
    assert scan.sum() > 50
    assert np.allclose(b[:, scan].T, turn[:, 2], atol=2e-3), np.abs(b[:, scan].T - turn[:, 2]).max()
    # At home, far from every path pose, the beam is taken as aimed.
    assert np.allclose(b[:, 0], [0.0, 0.0, 1.0])
    # A plan without aims (poses planned as registered) gives +z throughout.
    builder = DiagramBuilder()
    source = builder.AddSystem(ScanTrajectorySource(plan))
    context = source.CreateDefaultContext()
    source.GetInputPort("probe_wrench").FixValue(context, np.zeros(6))
    assert np.allclose(source.GetOutputPort("aimed_beam").Eval(context), [0.0, 0.0, 1.0])
