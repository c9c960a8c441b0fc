"""The hardware wrench path, checked in simulation, and the hardware tests (``-m hardware``).

On the real iiwa ``probe.wrench`` is the external joint torques mapped through the probe tip's
Jacobian (``ProbeWrenchFromJointTorques``); in simulation it is Drake's contact result. Here the
simulated probe presses on the arm during a scan and the joint-torque estimate, fed the plant's
own external joint torques (``iiwa.torque_external``: the generalized contact forces), must
agree with the contact result in sign and size.
"""

import time

import numpy as np
import pytest
from pydrake.systems.analysis import Simulator

from drake_us.control.hybrid_impedance import ContactForceFromWrench
from drake_us.robot.model import MakeRobotModel
from drake_us.planning.command import Phase
from drake_us.scan.diagram import MakeScanDiagram
from drake_us.scenario import LoadScenario
from drake_us.station_systems import ProbeWrenchFromJointTorques
from tests.conftest import SCENARIO_FILE
from tests.control.test_closed_loop import _ShortPlan


def _PressingSamples(scenario, times_s):
    """(wrench from contact, position, external torque, X_WP rotation) at each time in contact."""
    plan = _ShortPlan(scenario)
    scan = MakeScanDiagram(scenario, plan)
    simulator = Simulator(scan.diagram)
    root = simulator.get_mutable_context()
    station_context = scan.station.GetMyContextFromRoot(root)
    source_context = scan.source.GetMyContextFromRoot(root)
    robot = MakeRobotModel(scenario)
    plant_context = robot.plant.CreateDefaultContext()
    samples = []
    for t in times_s:
        simulator.AdvanceTo(t)
        phase = scan.source.GetOutputPort("phase").Eval(source_context)[0]
        q = scan.station.GetOutputPort("iiwa.position_measured").Eval(station_context)
        robot.plant.SetPositions(plant_context, q)
        R_WP = robot.plant.CalcRelativeTransform(
            plant_context, robot.plant.world_frame(), robot.tip_frame).rotation().matrix()
        samples.append(dict(
            phase=phase, q=q.copy(), R_WP=R_WP,
            contact=scan.station.GetOutputPort("probe.wrench").Eval(station_context).copy(),
            tau_ext=scan.station.GetOutputPort("iiwa.torque_external").Eval(
                station_context).copy()))
    return robot, samples


def test_joint_torque_wrench_matches_the_contact_result_while_pressing():
    scenario = LoadScenario(filename=SCENARIO_FILE, scenario_name="SimScan")
    robot, samples = _PressingSamples(scenario, np.arange(3.0, 5.51, 0.25))
    estimator = ProbeWrenchFromJointTorques(robot.plant, scenario.probe.tip_frame)
    context = estimator.CreateDefaultContext()
    pressing = 0
    for s in samples:
        if s["phase"] != Phase.SCAN:
            continue
        pressing += 1
        estimator.get_position_input_port().FixValue(context, s["q"])
        estimator.get_torque_input_port().FixValue(context, s["tau_ext"])
        F_est = estimator.get_wrench_output_port().Eval(context)
        f_contact = s["contact"][3:]
        force = ContactForceFromWrench(s["contact"], s["R_WP"])
        force_est = ContactForceFromWrench(F_est, s["R_WP"])
        assert force > 3.0, "the probe is not pressing"
        # Sign and size of the beam-axis force, and the whole force vector, within 10 %.
        assert abs(force_est - force) <= 0.10 * force, (force_est, force)
        assert np.linalg.norm(F_est[3:] - f_contact) <= 0.10 * np.linalg.norm(f_contact)
        assert np.dot(F_est[3:], f_contact) > 0
    assert pressing >= 5, "too few samples in the scan phase"


# ---- Hardware: run with `pytest -m hardware` next to a powered iiwa (drake-iiwa-driver on LCM,
# FRI in torque mode) and the camera driver; skipped from the default run by the marker.


def _WaitForMessage(lcm, channel, message_type, timeout_s=5.0):
    received = []
    sub = lcm.Subscribe(channel, lambda data: received.append(message_type.decode(data)))
    deadline = time.monotonic() + timeout_s
    while not received and time.monotonic() < deadline:
        lcm.HandleSubscriptions(100)
    lcm.Unsubscribe(sub)
    if not received:
        pytest.fail(f"no {channel} message within {timeout_s:g} s: is the driver running?")
    return received[-1]


@pytest.mark.hardware
def test_hardware_iiwa_status_arrives_and_matches_the_model():
    from drake import lcmt_iiwa_status
    from pydrake.lcm import DrakeLcm

    status = _WaitForMessage(DrakeLcm(), "IIWA_STATUS", lcmt_iiwa_status)
    assert status.num_joints == 7
    scenario = LoadScenario(filename=SCENARIO_FILE, scenario_name="HardwareScan")
    robot = MakeRobotModel(scenario)
    q = np.array(status.joint_position_measured)
    lower = robot.plant.GetPositionLowerLimits()
    upper = robot.plant.GetPositionUpperLimits()
    assert np.all(q >= lower) and np.all(q <= upper)


@pytest.mark.hardware
def test_hardware_probe_wrench_sign_with_a_hand_press():
    """Press the probe tip by hand, straight up into the lens (against +z of P), with about 10 N
    for the 3 s the test samples: the estimated pressing force must be positive and 5..15 N."""
    from drake import lcmt_iiwa_status
    from pydrake.lcm import DrakeLcm

    scenario = LoadScenario(filename=SCENARIO_FILE, scenario_name="HardwareScan")
    robot = MakeRobotModel(scenario)
    estimator = ProbeWrenchFromJointTorques(robot.plant, scenario.probe.tip_frame)
    context = estimator.CreateDefaultContext()
    plant_context = robot.plant.CreateDefaultContext()
    lcm = DrakeLcm()
    forces = []
    deadline = time.monotonic() + 3.0
    while time.monotonic() < deadline:
        status = _WaitForMessage(lcm, "IIWA_STATUS", lcmt_iiwa_status)
        q = np.array(status.joint_position_measured)
        estimator.get_position_input_port().FixValue(context, q)
        estimator.get_torque_input_port().FixValue(context, np.array(status.joint_torque_external))
        robot.plant.SetPositions(plant_context, q)
        R_WP = robot.plant.CalcRelativeTransform(
            plant_context, robot.plant.world_frame(), robot.tip_frame).rotation().matrix()
        forces.append(ContactForceFromWrench(estimator.get_wrench_output_port().Eval(context), R_WP))
    assert 5.0 <= np.median(forces) <= 15.0, np.median(forces)


@pytest.mark.hardware
def test_hardware_camera_images_arrive():
    from drake import lcmt_image_array
    from pydrake.lcm import DrakeLcm

    scenario = LoadScenario(filename=SCENARIO_FILE, scenario_name="HardwareScan")
    images = _WaitForMessage(DrakeLcm(), scenario.camera.lcm_channel, lcmt_image_array)
    assert images.num_images >= 2  # colour and depth


def test_scan_diagram_never_adds_gravity_twice():
    """Both of MakeScanStation's drivers compensate gravity: asking the loop to add it too is
    refused; a station built elsewhere must say whether it needs it."""
    from drake_us.errors import DrakeUsError
    from drake_us.station import MakeScanStation

    scenario = LoadScenario(filename=SCENARIO_FILE, scenario_name="SimScan")
    plan = _ShortPlan(scenario)
    with pytest.raises(DrakeUsError, match="twice"):
        MakeScanDiagram(scenario, plan, add_gravity=True)
    with pytest.raises(DrakeUsError, match="needs add_gravity"):
        MakeScanDiagram(scenario, plan, station=MakeScanStation(scenario, camera=False))
    scan = MakeScanDiagram(scenario, plan)
    assert not scan.controller._add_gravity
