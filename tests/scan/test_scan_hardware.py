"""The hardware variant of the scan Diagram, with the hardware played by a simulation over LCM.

One process, one memq LCM: a second Diagram plays the robot (the simulated station behind Drake's
IiwaCommandReceiver / IiwaStatusSender, as the iiwa driver would) and the camera (its frames as
lcmt_image_array); the hardware pipeline is built on the same LCM and reads the ultrasound from
a video file of simulated B-mode frames; both Diagrams advance in lockstep in this thread.
Assertions are on the robot simulation's own state.
"""

import json

import cv2
import numpy as np
import pytest
from pydrake.lcm import DrakeLcm
from pydrake.systems.analysis import Simulator
from pydrake.systems.framework import DiagramBuilder

from drake_us.paths import DEFAULT_SCENARIO_FILE
from drake_us.planning.command import Phase
from drake_us.scenario import LoadScenario


def _SimulatedRobotAndCamera(lcm, patient_dir, config):
    """The "hardware": the SimScan station with the volunteer, driven by IIWA_COMMAND torques,
    publishing IIWA_STATUS every millisecond and its camera every 0.1 s."""
    from drake import lcmt_iiwa_command, lcmt_iiwa_status
    from pydrake.manipulation import IiwaCommandReceiver, IiwaControlMode, IiwaStatusSender
    from pydrake.systems.lcm import LcmInterfaceSystem, LcmPublisherSystem, LcmSubscriberSystem

    from drake_us.perception.lcm_camera import AddImageArrayPublisher
    from drake_us.scan.pipeline import MakeSimulatedPatient
    from drake_us.station import MakeScanStation

    scenario = LoadScenario(filename=DEFAULT_SCENARIO_FILE, scenario_name="SimScan")
    patient = MakeSimulatedPatient(config, scenario, patient_dir)
    builder = DiagramBuilder()
    builder.AddSystem(LcmInterfaceSystem(lcm))
    station = builder.AddSystem(MakeScanStation(scenario, camera=True))
    command = builder.AddSystem(LcmSubscriberSystem.Make("IIWA_COMMAND", lcmt_iiwa_command, lcm,
                                                         use_cpp_serializer=True))
    receiver = builder.AddSystem(IiwaCommandReceiver(7, IiwaControlMode.kTorqueOnly))
    builder.Connect(command.get_output_port(), receiver.GetInputPort("lcmt_iiwa_command"))
    builder.Connect(station.GetOutputPort("iiwa.position_measured"), receiver.GetInputPort("position_measured"))
    builder.Connect(receiver.GetOutputPort("torque"), station.GetInputPort("iiwa.torque"))
    sender = builder.AddSystem(IiwaStatusSender(7))
    for name in ("position_commanded", "position_measured", "velocity_estimated", "torque_commanded",
                 "torque_measured", "torque_external"):
        builder.Connect(station.GetOutputPort(f"iiwa.{name}"), sender.GetInputPort(name))
    status = builder.AddSystem(LcmPublisherSystem.Make("IIWA_STATUS", lcmt_iiwa_status, lcm,
                                                       publish_period=0.001, use_cpp_serializer=True))
    builder.Connect(sender.get_output_port(), status.get_input_port())
    AddImageArrayPublisher(builder, station.GetOutputPort("camera.rgb_image"),
                           station.GetOutputPort("camera.depth_image"), lcm, scenario.camera.lcm_channel,
                           period_s=0.1)
    return builder.Build(), station, patient


def _BModeVideo(path, patient, config, *, num_frames: int):
    """A video file of simulated B-mode frames along the volunteer's artery (three frames, looped),
    as a frame grabber would deliver the scanner's screen."""
    from drake_us.imaging.bmode import BModeSimulator
    from drake_us.imaging.sweep import ArterySkinPath
    from drake_us.imaging.tissue import AnalyticTissue

    simulator = BModeSimulator(AnalyticTissue(patient.arm), config.ultrasound)
    skin = ArterySkinPath(patient.arm, config.ultrasound.target_vessel)
    frames = [simulator.Simulate(skin[i], force_N=5.0, noise_seed=i).image for i in (0, 20, 40)]
    H, W = frames[0].shape
    writer = cv2.VideoWriter(str(path), cv2.VideoWriter_fourcc(*"MJPG"), 30.0, (W, H))
    assert writer.isOpened()
    for k in range(num_frames):
        writer.write(cv2.cvtColor(frames[k % len(frames)], cv2.COLOR_GRAY2BGR))
    writer.release()
    return path


def _TipPose(robot, q):
    plant = robot.plant
    context = plant.CreateDefaultContext()
    plant.SetPositions(context, q)
    return plant.CalcRelativeTransform(context, plant.world_frame(), robot.tip_frame)


def test_hardware_pipeline_over_lcm_registers_plans_and_approaches(tmp_path):
    from drake_us.imaging.frame_folder import LoadFrameFolder
    from drake_us.robot.model import MakeRobotModel
    from drake_us.scan.config import ScanPipelineConfig
    import time

    from drake_us.scan.hardware_run import (BuildHardwareScan, FinishHardwareScan, HardwareScanConfig,
                                            InitializeHardwareScan)

    lcm = DrakeLcm("memq://")
    config = ScanPipelineConfig()
    robot_diagram, robot_station, patient = _SimulatedRobotAndCamera(lcm, tmp_path / "patient", config)
    video = _BModeVideo(tmp_path / "bmode.avi", patient, config, num_frames=150)
    config = HardwareScanConfig(config, ultrasound_video=video)
    config.hardware.wait_for_devices_s = 1.0
    scenario = LoadScenario(filename=DEFAULT_SCENARIO_FILE, scenario_name="HardwareScan")

    scan = BuildHardwareScan(scenario, config, tmp_path / "run", lcm=lcm, realtime=False)
    robot_sim = Simulator(robot_diagram)
    robot_sim.Initialize()  # publishes the first IIWA_STATUS and camera frame
    InitializeHardwareScan(scan)
    pipe, context = scan.pipe, scan.simulator.get_mutable_context()
    robot_context = robot_station.GetMyContextFromRoot(robot_sim.get_context())

    def Q():
        return robot_station.GetOutputPort("iiwa.position_measured").Eval(robot_context)

    model = MakeRobotModel(scenario)
    p_home = _TipPose(model, Q()).translation()
    t, dt, modes, clock = 0.0, 0.001, [], []
    supervisor, source = pipe.loop.supervisor, pipe.loop.source
    start = time.perf_counter()
    while t < 3.0 - 1e-9:
        t += dt
        robot_sim.AdvanceTo(t)
        scan.simulator.AdvanceTo(t)
        if round(t / dt) % 50 == 0:
            modes.append(supervisor.GetOutputPort("status").Eval(supervisor.GetMyContextFromRoot(context))[0])
            phase = source.GetOutputPort("phase").Eval(source.GetMyContextFromRoot(context))[0]
            clock.append((t, time.perf_counter() - start, phase))

    registration = pipe.registration.Held(pipe.registration.GetMyContextFromRoot(context))
    assert registration.converged, registration.message
    plan = pipe.planner.Held(pipe.planner.GetMyContextFromRoot(context)).plan
    assert plan is not None
    assert pipe.loop.source.GetOutputPort("phase").Eval(
        pipe.loop.source.GetMyContextFromRoot(context))[0] == Phase.APPROACH
    assert max(modes) == 0, "the supervisor intervened"
    # The simulated robot, moved only by the torques that came over LCM, heads for the approach
    # pose above the registered path's first pose.
    p_hover = plan.X_WP_hover.translation()
    p_now = _TipPose(model, Q()).translation()
    d0, d1 = np.linalg.norm(p_hover - p_home), np.linalg.norm(p_hover - p_now)
    assert d0 > 0.1 and d1 < 0.8 * d0, (d0, d1)
    # The run folder without a truth: the truth-free figures, and which are missing.
    report = FinishHardwareScan(scan, "stopped by the test", np.array(clock), time.perf_counter() - start)
    saved = json.loads((tmp_path / "run" / "report.json").read_text())
    assert saved["hardware"] is True and saved["status"] == "stopped by the test"
    assert saved["robot_moved"] is True and saved["realtime_factor"] > 0
    assert saved["registration_message"] == registration.message
    assert "cross_track_mean_mm" not in saved and "cross_track_mean_mm" in saved["unavailable_without_truth"]
    assert report["frames"] >= 80
    assert (tmp_path / "run" / "report.html").is_file()
    assert (tmp_path / "run" / "registration" / "poses.csv").is_file()
    assert not (tmp_path / "run" / "registration" / "truth.csv").exists()
    # The grabbed frames were recorded, each with the FK pose of the measured joints (no truth).
    folder = LoadFrameFolder(tmp_path / "run" / "ultrasound")
    assert len(folder) >= 80
    assert not (tmp_path / "run" / "ultrasound" / "masks_truth").exists()
    last = folder.X_BP(len(folder) - 1).translation()
    assert np.linalg.norm(last - p_now) < 0.01
    assert abs(folder.geometry.pixel_spacing_m[1] - config.ultrasound.image.depth_m / 256) < 1e-12


def _LiftedPlans():
    from drake_us.planning.path import PlaceholderArmTopPath
    from drake_us.planning.planner_system import ScanPlanner
    from drake_us.planning.scan_plan import ScanConfig

    scenario = LoadScenario(filename=DEFAULT_SCENARIO_FILE, scenario_name="SimScan")
    poses = PlaceholderArmTopPath(scenario.patient.X_WA.GetDeterministicValue(), end_x_m=0.08)
    path = np.array([np.concatenate([X.translation(), X.rotation().ToQuaternion().wxyz()]) for X in poses])
    plans = {}
    for lift in (0.0, 0.03):
        planner = ScanPlanner(scenario, ScanConfig(), force_limit_N=15.0, lift_m=lift)
        context = planner.CreateDefaultContext()
        planner.GetInputPort("probe_path_array").FixValue(context, path)
        planner.GetInputPort("converged").FixValue(context, [1.0])
        simulator = Simulator(planner, context)
        simulator.AdvanceTo(0.011)
        plans[lift] = planner.Held(simulator.get_context()).plan
    return plans


def test_dry_run_plans_above_the_path_and_follows_it_without_contact():
    from drake_us.planning import command as cmd
    from drake_us.planning.trajectory_source import ScanTrajectorySource

    plans = _LiftedPlans()
    assert plans[0.0] is not None and plans[0.03] is not None
    for s in np.linspace(0.0, plans[0.0].scan.duration, 5):
        X, X_dry = plans[0.0].scan.poses.GetPose(s), plans[0.03].scan.poses.GetPose(s)
        z_P = X.rotation().matrix()[:, 2]
        np.testing.assert_allclose(X_dry.translation(), X.translation() - 0.03 * z_P, atol=2e-3)
    # The dry run's source: down the hover distance to the lifted path, then along it with no
    # force target; 3 N on the probe (it touched something) lifts off.
    plan = plans[0.03]
    c = plan.config
    source = ScanTrajectorySource(plan, dry_run=True)
    context = source.CreateDefaultContext()
    wrench = source.GetInputPort("probe_wrench")
    wrench.FixValue(context, np.zeros(6))
    simulator = Simulator(source, context)
    simulator.Initialize()
    t_scan = plan.approach.duration + c.hover_distance_m / c.descend_speed_m_s + 0.05
    simulator.AdvanceTo(t_scan)
    phase = source.GetOutputPort("phase")
    assert phase.Eval(context)[0] == Phase.SCAN
    command = source.GetOutputPort("command").Eval(context)
    assert command[cmd.TARGET_FORCE] == 0.0
    np.testing.assert_allclose(command[cmd.P_WPD], plan.scan.poses.GetPose(0.0).translation(), atol=2e-3)
    z_P = plan.scan.poses.GetPose(0.0).rotation().matrix()[:, 2]
    wrench.FixValue(context, np.concatenate([np.zeros(3), -3.0 * z_P]))  # pushed back along -z_P
    simulator.AdvanceTo(t_scan + 0.2)
    assert phase.Eval(context)[0] in (Phase.LIFTOFF, Phase.DONE)


@pytest.mark.parametrize("args, message", [
    (["--dry-run"], "is for --hardware, or for --volunteer"),
    (["--lcm-url", "memq://"], "are for --hardware"),
    (["--hardware", "--volunteer", "V1"], "are for simulation"),
    (["--hardware", "--ultrasound-video", "missing.avi"], "no video file"),
    (["--hardware", "--scenario-name", "SimScan"], "is simulated"),
    (["--hardware", "--lcm-url", "memq://"], "no IIWA_STATUS from the robot"),
])
def test_hardware_scan_command_refuses_in_one_line(tmp_path, capsys, args, message):
    from drake_us.cli import main

    config = tmp_path / "config.yaml"
    config.write_text("hardware: {wait_for_devices_s: 0.2, frame_grabber: {device: BMODE}}\n")
    video = tmp_path / "bmode.avi"
    writer = cv2.VideoWriter(str(video), cv2.VideoWriter_fourcc(*"MJPG"), 30.0, (64, 64))
    writer.write(np.zeros((64, 64, 3), np.uint8))
    writer.release()
    config.write_text(config.read_text().replace("BMODE", str(video)))
    assert main(["scan", *args, "--config", str(config), "--out", str(tmp_path / "run")]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and message in err[0], err


def test_camera_folder_replays_onto_the_station_channel(tmp_path):
    """A run folder's camera/ published by `drake-us camera publish --folder` arrives at the
    hardware station's camera ports as it was saved."""
    from drake_us.perception.lcm_camera import FolderFrames, PublishCamera
    from drake_us.perception.simulation import StationIntrinsics
    from drake_us.station import MakeScanStation

    scenario = LoadScenario(filename=DEFAULT_SCENARIO_FILE, scenario_name="HardwareScan")
    intrinsics = StationIntrinsics(scenario)
    H, W = intrinsics.height, intrinsics.width
    folder = tmp_path / "camera"
    folder.mkdir()
    depth = np.full((H, W), 1.05, np.float32)
    depth[200:300, 100:500] = 0.98
    depth[:10] = np.nan
    np.save(folder / "depth.npy", depth)
    color = np.zeros((H, W, 3), np.uint8)
    color[..., 1] = 200
    cv2.imwrite(str(folder / "color.png"), color)
    lcm = DrakeLcm("memq://")
    station = MakeScanStation(scenario, lcm=lcm)
    sent = PublishCamera(FolderFrames(folder, intrinsics), intrinsics, lcm, scenario.camera.lcm_channel,
                         fps=30.0, duration_s=0.1, realtime=False)
    assert sent == 4
    simulator = Simulator(station)
    station.GetInputPort("iiwa.torque").FixValue(simulator.get_mutable_context(), np.zeros(7))
    simulator.Initialize()  # takes the frames that came
    context = simulator.get_context()
    got = np.array(station.GetOutputPort("camera.depth_image").Eval(context).data)[..., 0]
    np.testing.assert_array_equal(got, np.nan_to_num(depth, nan=0.0))
    rgb = np.array(station.GetOutputPort("camera.rgb_image").Eval(context).data)
    assert np.all(rgb[..., 1] == 200) and np.all(rgb[..., 0] == 0)
