"""The scan station: every scenario variant builds; simulated ones run; hardware talks LCM."""

import numpy as np
import pytest
from drake import lcmt_iiwa_command
from pydrake.lcm import DrakeLcm
from pydrake.multibody.inverse_kinematics import InverseKinematics
from pydrake.solvers import Solve
from pydrake.systems.analysis import Simulator

from drake_us.errors import DrakeUsError
from drake_us.scenario import LoadScenario
from drake_us.station import MakeScanStation

SIM_VARIANTS = ["Sim", "SimScan"]
HARDWARE_VARIANTS = ["Hardware", "HardwareScan"]
COMMON_PORTS = [
    "iiwa.position_commanded", "iiwa.position_measured", "iiwa.velocity_estimated",
    "iiwa.state_estimated", "iiwa.torque_external", "probe.wrench", "camera.rgb_image",
    "camera.depth_image", "camera.X_BC",
]


def _HoldHome(station, context, scenario):
    home = np.asarray(scenario.home_position_rad)
    if station.HasInputPort("iiwa.position"):
        station.GetInputPort("iiwa.position").FixValue(context, home)
    if station.HasInputPort("iiwa.torque"):
        station.GetInputPort("iiwa.torque").FixValue(context, np.zeros(7))


@pytest.mark.parametrize("name", SIM_VARIANTS)
def test_sim_variant_holds_home(scenario_file, name):
    scenario = LoadScenario(filename=scenario_file, scenario_name=name)
    station = MakeScanStation(scenario)
    for port in COMMON_PORTS + ["camera.label_image", "contact_results", "query_object"]:
        assert station.HasOutputPort(port), port
    simulator = Simulator(station)
    context = simulator.get_mutable_context()
    _HoldHome(station, context, scenario)
    simulator.AdvanceTo(0.3)
    q = station.GetOutputPort("iiwa.position_measured").Eval(context)
    np.testing.assert_allclose(q, scenario.home_position_rad, atol=1e-3)
    # Nothing touches the probe at home.
    np.testing.assert_allclose(station.GetOutputPort("probe.wrench").Eval(context), 0, atol=1e-6)


def test_sim_station_without_camera(scenario_file):
    """The scan loop's station: no camera or renderer, the same robot and wrench ports."""
    scenario = LoadScenario(filename=scenario_file, scenario_name="SimScan")
    station = MakeScanStation(scenario, camera=False)
    for port in COMMON_PORTS:
        assert station.HasOutputPort(port) == (not port.startswith("camera.")), port
    assert not station.HasOutputPort("camera.label_image")
    query = station.GetOutputPort("query_object").Eval(station.CreateDefaultContext())
    assert query.inspector().num_geometries() > 0


@pytest.mark.parametrize("name", HARDWARE_VARIANTS)
def test_hardware_variant_has_the_same_ports(scenario_file, name):
    scenario = LoadScenario(filename=scenario_file, scenario_name=name)
    station = MakeScanStation(scenario, lcm=DrakeLcm("memq://"))
    for port in COMMON_PORTS:
        assert station.HasOutputPort(port), port


@pytest.mark.parametrize("name", HARDWARE_VARIANTS)
def test_hardware_publishes_iiwa_command(scenario_file, name):
    scenario = LoadScenario(filename=scenario_file, scenario_name=name)
    lcm = DrakeLcm("memq://")
    received = []
    lcm.Subscribe("IIWA_COMMAND", lambda data: received.append(lcmt_iiwa_command.decode(data)))
    station = MakeScanStation(scenario, lcm=lcm)
    simulator = Simulator(station)
    context = simulator.get_mutable_context()
    _HoldHome(station, context, scenario)
    simulator.AdvanceTo(0.05)
    lcm.HandleSubscriptions(0)
    # One command per driver period (5 ms) over 50 ms.
    assert len(received) >= 9
    message = received[-1]
    if station.HasInputPort("iiwa.position"):
        assert message.num_joints == 7
        np.testing.assert_allclose(message.joint_position, scenario.home_position_rad)
    if station.HasInputPort("iiwa.torque"):
        assert message.num_torques == 7
        np.testing.assert_allclose(message.joint_torque, 0.0)


def test_probe_wrench_pushes_probe_out_of_the_arm(scenario_file):
    """Pressing the probe 5 mm into the soft arm: the contact force on the probe points up."""
    scenario = LoadScenario(filename=scenario_file, scenario_name="Sim")
    station = MakeScanStation(scenario)
    plant = station.GetSubsystemByName("plant")
    X_WA = scenario.patient.X_WA.GetDeterministicValue()
    # Top of the placeholder forearm capsule (radius 35 mm) in frame A, 5 mm deep.
    p_WTarget = X_WA @ np.array([0.435, 0.0, 0.065])
    ik = InverseKinematics(plant)
    tip = plant.GetFrameByName("probe_tip")
    ik.AddPositionConstraint(tip, [0, 0, 0], plant.world_frame(), p_WTarget - 1e-4, p_WTarget + 1e-4)
    ik.AddAngleBetweenVectorsConstraint(tip, [0, 0, 1], plant.world_frame(), [0, 0, -1], 0, 0.01)
    ik.prog().SetInitialGuess(ik.q(), scenario.home_position_rad)
    result = Solve(ik.prog())
    assert result.is_success()
    q = result.GetSolution(ik.q())
    simulator = Simulator(station)
    context = simulator.get_mutable_context()
    plant.SetPositions(plant.GetMyMutableContextFromRoot(context), plant.GetModelInstanceByName("iiwa"), q)
    station.GetInputPort("iiwa.position").FixValue(context, q)
    station.GetInputPort("iiwa.torque").FixValue(context, np.zeros(7))
    simulator.AdvanceTo(0.2)
    wrench = station.GetOutputPort("probe.wrench").Eval(context)
    assert wrench[5] > 0.5  # newtons, upwards on the probe
    assert np.linalg.norm(wrench[3:5]) < 0.2 * wrench[5]


def test_camera_sees_the_patient(scenario_file):
    scenario = LoadScenario(filename=scenario_file, scenario_name="Sim")
    station = MakeScanStation(scenario)
    context = station.CreateDefaultContext()
    depth = np.asarray(station.GetOutputPort("camera.depth_image").Eval(context).data)[..., 0]
    assert depth.shape == (576, 640)
    X_BC = station.GetOutputPort("camera.X_BC").Eval(context)
    # The table top (z = 0) lies about 1.05 m below the camera; the arm is nearer.
    assert np.nanmedian(depth) == pytest.approx(X_BC.translation()[2], abs=0.05)
    assert np.nanmin(depth) < X_BC.translation()[2] - 0.05


def test_patient_lift_joint_follows_its_input(scenario_file):
    scenario = LoadScenario(filename=scenario_file, scenario_name="SimScan")
    scenario.patient.lift_joint = True
    station = MakeScanStation(scenario)
    simulator = Simulator(station)
    context = simulator.get_mutable_context()
    _HoldHome(station, context, scenario)
    lift = station.GetInputPort("patient.lift_height")
    lift.FixValue(context, [0.0])
    simulator.AdvanceTo(0.1)
    plant = station.GetSubsystemByName("plant")
    joint = plant.GetJointByName("patient_lift")
    assert joint.get_translation(plant.GetMyContextFromRoot(context)) == pytest.approx(0.0, abs=1e-5)
    lift.FixValue(context, [0.01])
    simulator.AdvanceTo(0.25)
    assert joint.get_translation(plant.GetMyContextFromRoot(context)) == pytest.approx(0.01, abs=2e-4)


def test_patient_lift_joint_slides_the_arm_along_its_world_axis(scenario_file):
    # Sideways across the table: the arm (its model frame) moves along W's x, not up.
    scenario = LoadScenario(filename=scenario_file, scenario_name="SimScan")
    scenario.patient.lift_joint = True
    scenario.patient.lift_axis_W = [2.0, 0.0, 0.0]  # normalised by the station
    station = MakeScanStation(scenario)
    simulator = Simulator(station)
    context = simulator.get_mutable_context()
    _HoldHome(station, context, scenario)
    station.GetInputPort("patient.lift_height").FixValue(context, [0.02])
    simulator.AdvanceTo(0.3)
    plant = station.GetSubsystemByName("plant")
    patient = plant.GetModelInstanceByName("patient")
    X_WA = plant.GetFrameByName("__model__", patient).CalcPoseInWorld(plant.GetMyContextFromRoot(context))
    moved = X_WA.translation() - scenario.patient.X_WA.GetDeterministicValue().translation()
    np.testing.assert_allclose(moved, [0.02, 0.0, 0.0], atol=5e-4)


def test_patient_lift_axis_must_be_a_direction(scenario_file):
    scenario = LoadScenario(filename=scenario_file, scenario_name="SimScan")
    scenario.patient.lift_joint = True
    scenario.patient.lift_axis_W = [0.0, 0.0, 0.0]
    with pytest.raises(DrakeUsError, match="lift_axis_W"):
        MakeScanStation(scenario)
