"""Closed-loop simulations of the scan diagram: smoke run, e-stop, watchdog, rising arm, hardware.

Every assertion is on logged truth (the plant's state and Drake's contact results).
"""

import numpy as np
import pytest
from drake import lcmt_iiwa_command, lcmt_iiwa_status
from pydrake.lcm import DrakeLcm
from pydrake.math import RigidTransform
from pydrake.multibody.tree import JacobianWrtVariable
from pydrake.systems.analysis import Simulator
from pydrake.systems.framework import DiagramBuilder, LeafSystem

from drake_us.scan.simulate import CollectLogs, MeasureScan, SimulateScan
from drake_us.robot.model import MakeRobotModel
from drake_us.control.safety import Mode, Reason, SafetyConfig
from drake_us.control.supervisor_system import Interventions
from drake_us.planning.command import Phase
from drake_us.planning.ik import PathIk
from drake_us.planning.path import PlaceholderArmTopPath
from drake_us.planning.scan_plan import PlanScan, ScanConfig
from drake_us.scan.diagram import MakeScanDiagram
from drake_us.scenario import LoadScenario
from tests.conftest import SCENARIO_FILE


def _Scenario(name="SimScan"):
    return LoadScenario(filename=SCENARIO_FILE, scenario_name=name)


def _ShortPlan(scenario, *, length_m=0.02, start_above_m=0.01):
    """A short scan whose robot starts just above the approach pose (short approach)."""
    X_WA = scenario.patient.X_WA.GetDeterministicValue()
    path = PlaceholderArmTopPath(X_WA, start_x_m=0.06, end_x_m=0.06 + length_m)
    config = ScanConfig(hover_distance_m=0.01)
    ik = PathIk(scenario, config.ik)
    X0 = path[0]
    z = X0.rotation().matrix()[:, 2]
    up = RigidTransform(X0.rotation(), X0.translation() - (0.01 + start_above_m) * z)
    scenario.home_position_rad = list(ik.Solve(up, ik.home))
    ik = PathIk(scenario, config.ik)
    return PlanScan(scenario, path, config, force_limit_N=15.0, ik=ik)


def _TipSpeeds(scenario, logs):
    robot = MakeRobotModel(scenario)
    plant = robot.plant
    ctx = plant.CreateDefaultContext()
    out = []
    for x in logs.state.T:
        plant.SetPositionsAndVelocities(ctx, x)
        J = plant.CalcJacobianSpatialVelocity(ctx, JacobianWrtVariable.kV, robot.tip_frame,
                                              np.zeros(3), plant.world_frame(), plant.world_frame())
        out.append(np.linalg.norm(J[3:] @ x[7:]))
    return np.array(out)


def _TipPositions(scenario, logs):
    robot = MakeRobotModel(scenario)
    plant = robot.plant
    ctx = plant.CreateDefaultContext()
    out = []
    for x in logs.state.T:
        plant.SetPositions(ctx, x[:7])
        out.append(plant.CalcRelativeTransform(ctx, plant.world_frame(), robot.tip_frame).translation())
    return np.array(out)


def test_smoke_short_scan_holds_target_force():
    scenario = _Scenario()
    plan = _ShortPlan(scenario)
    logs, diagram = SimulateScan(scenario, plan, end_time_s=5.5)
    # The loop never reads the RGB-D camera, so its station is built without one.
    assert not diagram.station.HasOutputPort("camera.rgb_image")
    scan = logs.phase == Phase.SCAN
    assert scan.sum() > 500, "the scan phase was not reached"
    metrics = MeasureScan(scenario, logs)
    assert metrics.force_rms_N <= 0.5 and metrics.force_max_err_N <= 2.0
    assert metrics.tangential_rms_m <= 1e-3 and metrics.orientation_rms_deg <= 1.0
    assert np.all(logs.status[0] == Mode.NOMINAL)
    assert np.all(np.isfinite(logs.torque))


class _Clock(LeafSystem):
    """Outputs the time, frozen from ``freeze_s`` on: a state feed that stops updating."""

    def __init__(self, freeze_s):
        super().__init__()
        self._freeze = freeze_s
        self.DeclareVectorOutputPort("t", 1, self._Calc)

    def _Calc(self, context, output):
        output.SetAtIndex(0, min(context.get_time(), self._freeze))


def _RunWith(scenario, plan, end_s, *, estop_s=None, freeze_s=None):
    scan = MakeScanDiagram(scenario, plan)
    builder = DiagramBuilder()
    builder.AddSystem(scan.diagram)
    if freeze_s is not None:
        clock = builder.AddSystem(_Clock(freeze_s))
        builder.Connect(clock.get_output_port(), scan.diagram.GetInputPort("state_timestamp"))
    if estop_s is not None:
        from pydrake.systems.primitives import TrajectorySource
        from pydrake.trajectories import PiecewisePolynomial
        step = PiecewisePolynomial.ZeroOrderHold([0.0, estop_s, end_s + 1], [[0.0, 1.0, 1.0]])
        source = builder.AddSystem(TrajectorySource(step))
        builder.Connect(source.get_output_port(), scan.diagram.GetInputPort("estop"))
    diagram = builder.Build()
    simulator = Simulator(diagram)
    simulator.AdvanceTo(end_s)
    return CollectLogs(scan, simulator.get_context(), 0.0)


def test_estop_stops_within_10ms():
    scenario = _Scenario()
    X_WA = scenario.patient.X_WA.GetDeterministicValue()
    plan = PlanScan(scenario, PlaceholderArmTopPath(X_WA, end_x_m=0.08), ScanConfig(),
                    force_limit_N=15.0)
    t_e = 1.5   # mid-approach, the probe moving at several cm/s
    logs = _RunWith(scenario, plan, t_e + 0.15, estop_s=t_e)
    speed = _TipSpeeds(scenario, logs)
    before = speed[np.searchsorted(logs.t, t_e) - 1]
    assert before > 0.01, "the probe should be moving when the e-stop is pressed"
    after = logs.t >= t_e + 0.010
    assert np.max(speed[after]) < 1e-3
    k = np.argmax(logs.status[0] == Mode.STOPPED)
    assert logs.status[1, k] == Reason.ESTOP and logs.t[k] <= t_e + 0.0015
    ((t_logged, mode, reason),) = Interventions(logs.t, logs.status)
    assert mode == "stopped" and reason == "e-stop pressed" and abs(t_logged - t_e) <= 0.0015


def test_stale_state_holds_the_robot():
    scenario = _Scenario()
    X_WA = scenario.patient.X_WA.GetDeterministicValue()
    plan = PlanScan(scenario, PlaceholderArmTopPath(X_WA, end_x_m=0.08), ScanConfig(),
                    force_limit_N=15.0)
    freeze = 1.5
    logs = _RunWith(scenario, plan, freeze + 0.4, freeze_s=freeze)
    deadline = SafetyConfig().state_deadline_s
    hold = logs.status[0] == Mode.HOLD
    assert hold.any()
    k = np.argmax(hold)
    assert logs.status[1, k] == Reason.STALE_STATE
    assert freeze + deadline <= logs.t[k] <= freeze + deadline + 0.002
    # The command keeps moving (approach) but the robot stays where the hold began.
    p = _TipPositions(scenario, logs)
    assert np.linalg.norm(p[-1] - p[k]) < 2e-3
    assert _TipSpeeds(scenario, logs)[-1] < 1e-3
    c = logs.command
    assert np.linalg.norm(c[0:3, -1] - c[0:3, k]) > 0.01


def test_hardware_scan_sends_driver_commands_on_lcm():
    scenario = _Scenario("HardwareScan")
    X_WA = scenario.patient.X_WA.GetDeterministicValue()
    plan = PlanScan(scenario, PlaceholderArmTopPath(X_WA, end_x_m=0.08), ScanConfig(),
                    force_limit_N=15.0)
    lcm = DrakeLcm("memq://")
    received = []
    lcm.Subscribe("IIWA_COMMAND", lambda data: received.append(lcmt_iiwa_command.decode(data)))
    scan = MakeScanDiagram(scenario, plan, lcm=lcm)
    # The "robot": one status message at the home pose (a real arm would stream them).
    status = lcmt_iiwa_status()
    status.num_joints = 7
    home = list(scenario.home_position_rad)
    for name in ("joint_position_measured", "joint_position_commanded", "joint_position_ipo"):
        setattr(status, name, home)
    for name in ("joint_velocity_estimated", "joint_torque_measured", "joint_torque_commanded",
                 "joint_torque_external"):
        setattr(status, name, [0.0] * 7)
    simulator = Simulator(scan.diagram)
    lcm.Publish("IIWA_STATUS", status.encode())
    simulator.AdvanceTo(0.5)
    lcm.HandleSubscriptions(0)
    period = scenario.iiwa_driver.lcm_status_period
    assert len(received) >= int(0.5 / period) - 2
    utimes = np.array([m.utime for m in received])
    assert np.allclose(np.diff(utimes), period * 1e6, atol=1.0)
    robot = MakeRobotModel(scenario)
    for m in received:
        assert m.num_torques == 7
        tau = np.array(m.joint_torque)
        assert np.all(np.isfinite(tau)) and np.all(np.abs(tau) <= robot.effort_limit + 1e-9)
    # Torque-only mode: the driver is commanded torques, not positions.
    assert any(np.abs(m.joint_torque).max() > 0.0 for m in received[5:])


@pytest.mark.slow
def test_full_path_on_the_arm_meets_acceptance():
    scenario = _Scenario()
    X_WA = scenario.patient.X_WA.GetDeterministicValue()
    plan = PlanScan(scenario, PlaceholderArmTopPath(X_WA), ScanConfig(), force_limit_N=15.0)
    logs, _ = SimulateScan(scenario, plan)
    assert logs.phase[-1] == Phase.DONE
    metrics = MeasureScan(scenario, logs)
    assert metrics.scan_ticks > 0.9 * plan.scan.duration / 0.001
    assert metrics.force_rms_N <= 0.5 and metrics.force_max_err_N <= 2.0
    assert metrics.tangential_rms_m <= 1e-3 and metrics.orientation_rms_deg <= 1.0
    assert np.all(logs.status[0] == Mode.NOMINAL)


@pytest.mark.slow
@pytest.mark.parametrize("period_s", [0.002, 0.01])
def test_slower_control_rates_stay_stable(period_s):
    from drake_us.control.hybrid_impedance import ImpedanceConfig

    scenario = _Scenario()
    plan = _ShortPlan(scenario)
    logs, _ = SimulateScan(scenario, plan, impedance=ImpedanceConfig(period_s=period_s),
                           end_time_s=6.0)
    assert np.all(logs.status[0] == Mode.NOMINAL)
    metrics = MeasureScan(scenario, logs)
    assert metrics.scan_ticks > 0
    assert metrics.force_rms_N <= 0.5 and metrics.force_max_err_N <= 2.0
