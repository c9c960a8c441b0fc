"""The iiwa joint-torque force estimate's model (noise, delay, bias) and a scan that sees it."""

import numpy as np
import pytest
from pydrake.systems.analysis import Simulator
from pydrake.systems.framework import DiagramBuilder
from pydrake.systems.primitives import LogVectorOutput, TrajectorySource
from pydrake.trajectories import PiecewisePolynomial

from drake_us.scan.simulate import MeasureScan, SimulateScan
from drake_us.control.safety import Mode, SafetyConfig
from drake_us.control.force_sensor import (
    AddForceSensorModel, ForceSensorConfig, IiwaJointTorqueSensor, SeedForceSensorNoise)
from drake_us.errors import DrakeUsError
from drake_us.planning.command import Phase


def _Sensed(config, seed=0, end_s=1.0):
    """Sensed wrench (6, K) and times of a force step of 4 N along z_W at t = 0.5 s."""
    builder = DiagramBuilder()
    step = PiecewisePolynomial.ZeroOrderHold(
        [0.0, 0.5, 2.0], np.array([[0, 0, 0, 0, 0, 0], [0, 0, 0, 0, 0, 4.0], [0, 0, 0, 0, 0, 4.0]]).T)
    truth = builder.AddSystem(TrajectorySource(step))
    port, noise = AddForceSensorModel(builder, truth.get_output_port(), config, period_s=0.001)
    log = LogVectorOutput(port, builder, 0.001)
    diagram = builder.Build()
    simulator = Simulator(diagram)
    SeedForceSensorNoise(noise, simulator.get_mutable_context(), seed)
    simulator.AdvanceTo(end_s)
    data = log.FindLog(simulator.get_context())
    return data.sample_times(), data.data()


def test_noise_delay_and_bias_are_what_the_config_says():
    t, F = _Sensed(IiwaJointTorqueSensor())
    before = (t > 0.05) & (t < 0.49)
    after = t > 0.52
    fz = F[5]
    # Bias 0.3 N on z, white noise 0.5 N RMS on each force axis, none on the torques.
    assert np.mean(fz[before]) == pytest.approx(0.3, abs=0.06)
    assert np.mean(fz[after]) == pytest.approx(4.3, abs=0.06)
    for axis in (3, 4, 5):
        assert np.std(F[axis][before]) == pytest.approx(0.5, rel=0.1)
    assert np.allclose(F[:3], 0.0)
    # The 5 ms delay: a noise-free copy shows the step 5 ticks late.
    t, F = _Sensed(ForceSensorConfig(enabled=True, noise_rms_N=0.0, bias_force_W_N=[0, 0, 0]))
    first = t[np.argmax(F[5] > 2.0)]
    assert first == pytest.approx(0.505, abs=1.1e-3)
    # The same seed repeats the noise, another seed does not.
    a = _Sensed(IiwaJointTorqueSensor(), seed=3, end_s=0.1)[1]
    b = _Sensed(IiwaJointTorqueSensor(), seed=3, end_s=0.1)[1]
    c = _Sensed(IiwaJointTorqueSensor(), seed=4, end_s=0.1)[1]
    np.testing.assert_array_equal(a, b)
    assert not np.allclose(a, c)


def test_bad_sensor_settings_are_refused():
    builder = DiagramBuilder()
    source = builder.AddSystem(TrajectorySource(PiecewisePolynomial(np.zeros((6, 1)))))
    for bad in (ForceSensorConfig(enabled=True, bias_force_W_N=[0.3]),
                ForceSensorConfig(enabled=True, noise_rms_N=-1.0),
                ForceSensorConfig(enabled=True, delay_s=float("nan"))):
        with pytest.raises(DrakeUsError):
            AddForceSensorModel(builder, source.get_output_port(), bad, period_s=0.001)


def test_short_scan_through_the_sensor_model_holds_the_true_force():
    from tests.control.test_closed_loop import _Scenario, _ShortPlan

    scenario = _Scenario()
    plan = _ShortPlan(scenario)
    # The supervisor watches the rate of the force low-passed by 20 ms (a raw noisy rate would
    # trip its look-ahead).
    logs, _ = SimulateScan(scenario, plan, end_time_s=5.5, force_sensor=IiwaJointTorqueSensor(),
                           safety=SafetyConfig(force_filter_s=0.02))
    scan = logs.phase == Phase.SCAN
    assert scan.sum() > 500
    assert np.all(logs.status[0] == Mode.NOMINAL)
    seen_err = logs.force_N[scan] - logs.true_force_N[scan]
    # The controller saw the noisy, biased estimate, not the contact result ...
    assert np.std(seen_err) > 0.3 and abs(np.mean(seen_err) - 0.3) < 0.15
    # ... and still held the true force near the target (the bias shows as a 0.3 N offset).
    metrics = MeasureScan(scenario, logs)
    assert metrics.true_force_rms_N <= 0.5 and metrics.true_force_max_err_N <= 2.0
    assert np.mean(logs.true_force_N[scan] - logs.target_N[scan]) == pytest.approx(-0.3, abs=0.15)


def test_ideal_sensor_logs_the_contact_result_as_seen():
    from tests.control.test_closed_loop import _Scenario, _ShortPlan

    scenario = _Scenario()
    plan = _ShortPlan(scenario)
    logs, _ = SimulateScan(scenario, plan, end_time_s=4.0)
    contact = logs.true_force_N > 1.0
    assert contact.sum() > 200
    # What the controller saw is the contact result.
    assert np.median(np.abs(logs.force_N[contact] - logs.true_force_N[contact])) < 1e-3
