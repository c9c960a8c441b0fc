"""The frame sources and the recorder as Drake systems."""

import cv2
import numpy as np
import pytest
from pydrake.math import RigidTransform
from pydrake.systems.analysis import Simulator
from pydrake.systems.framework import DiagramBuilder
from pydrake.systems.primitives import ConstantValueSource
from pydrake.common.value import AbstractValue

from drake_us.errors import DrakeUsError
from drake_us.imaging.config import FrameGrabberConfig, UltrasoundConfig
from drake_us.imaging.frame_folder import ImageGeometry, LoadFrameFolder
from drake_us.imaging.phantom import MakePhantomSimulator
from drake_us.imaging.systems import (FrameFolderRecorder, FrameFolderSource, FrameGrabberSource,
                                      SimulatedUltrasoundSource)


@pytest.fixture(scope="module")
def phantom_sim():
    config = UltrasoundConfig()
    return MakePhantomSimulator(config, envelope_oversample=2)


def _Record(builder, source, out, sim):
    geometry = ImageGeometry(width_px=sim.W, height_px=sim.H, pixel_spacing_m=[sim.sx, sim.sy])
    rec = builder.AddSystem(FrameFolderRecorder(out, geometry, sim.X_PI, period_s=source.period_s / 4))
    for name in ("ultrasound.image", "ultrasound.timestamp", "ultrasound.X_BP", "ultrasound.mask"):
        builder.Connect(source.GetOutputPort(name), rec.GetInputPort(name))
    return rec


def test_simulated_source_images_the_plant_pose_at_the_frame_rate_and_the_recorder_keeps_it(phantom_sim, tmp_path):
    builder = DiagramBuilder()
    source = builder.AddSystem(SimulatedUltrasoundSource(phantom_sim))
    X_BP = RigidTransform([0.001, 0.0, 0.0])
    pose = builder.AddSystem(ConstantValueSource(AbstractValue.Make(X_BP)))
    builder.Connect(pose.get_output_port(), source.GetInputPort("X_BP"))
    rec = _Record(builder, source, tmp_path / "rec", phantom_sim)
    builder.Connect(source.GetOutputPort("ultrasound.vessel_ids"), rec.GetInputPort("ultrasound.vessel_ids"))
    diagram = builder.Build()
    sim = Simulator(diagram)
    sim.AdvanceTo(0.21)  # frames at 0, 1/30, ..., 0.2 s
    rec.Close()
    ctx = source.GetMyContextFromRoot(sim.get_context())
    image = source.GetOutputPort("ultrasound.image").Eval(ctx).data[:, :, 0]
    frame = phantom_sim.Simulate(X_BP, force_N=None, noise_seed=6)  # the 7th frame, t = 0.2 s
    expected = frame.image
    assert np.array_equal(image, expected)
    # the simulator's artery labels, in the folder's vessel_ids/
    ids = cv2.imread(str(tmp_path / "rec" / "vessel_ids" / "000006.png"), cv2.IMREAD_UNCHANGED)
    assert np.array_equal(ids, frame.vessel_ids) and ids.any()
    assert source.GetOutputPort("ultrasound.timestamp").Eval(ctx)[0] == pytest.approx(0.2)
    folder = LoadFrameFolder(tmp_path / "rec")
    assert len(folder) == 7
    assert np.allclose(np.diff(folder.t_s), 1 / 30)
    assert np.allclose(folder.X_BP(3).translation(), X_BP.translation())
    assert folder.Mask(0).any()  # the phantom's cylinder is the target


def test_replay_source_plays_a_folder_back_on_its_clock(phantom_sim, tmp_path):
    # Record three frames at different poses, then replay and compare frame by frame.
    from drake_us.imaging.frame_folder import FrameFolderWriter

    geometry = ImageGeometry(width_px=phantom_sim.W, height_px=phantom_sim.H, pixel_spacing_m=[phantom_sim.sx, phantom_sim.sy])
    frames = []
    with FrameFolderWriter(tmp_path / "f", geometry, phantom_sim.X_PI) as w:
        for k in range(3):
            X = RigidTransform([k * 1e-3, 0, 0])
            f = phantom_sim.Simulate(X, noise_seed=k)
            frames.append(f.image)
            w.Write(10.0 + k * 0.1, X, f.image, mask=f.mask)
    builder = DiagramBuilder()
    source = builder.AddSystem(FrameFolderSource(tmp_path / "f"))
    diagram = builder.Build()
    sim = Simulator(diagram)
    ctx = source.GetMyContextFromRoot(sim.get_context())
    for k, t in enumerate((0.0, 0.1, 0.2)):
        sim.AdvanceTo(t + 0.05)
        assert np.array_equal(source.GetOutputPort("ultrasound.image").Eval(ctx).data[:, :, 0], frames[k])
        assert source.GetOutputPort("ultrasound.X_BP").Eval(ctx).translation()[0] == pytest.approx(k * 1e-3)
        assert source.GetOutputPort("ultrasound.timestamp").Eval(ctx)[0] == pytest.approx(t)


def test_replay_refuses_a_broken_folder(tmp_path):
    with pytest.raises(DrakeUsError, match="not found"):
        FrameFolderSource(tmp_path / "nothing")


def test_frame_grabber_reads_crops_and_stamps_video(tmp_path):
    # A 'scanner screen' video: the B-mode image in a box at (40, 20), a moving bright bar in it.
    video = tmp_path / "screen.avi"
    writer = cv2.VideoWriter(str(video), cv2.VideoWriter_fourcc(*"MJPG"), 30, (640, 480))
    for k in range(10):
        screen = np.full((480, 640, 3), 30, np.uint8)
        screen[20:420, 40:440] = 90
        screen[20:420, 40 + 20 * k:60 + 20 * k] = 250
        writer.write(screen)
    writer.release()
    config = FrameGrabberConfig(device=str(video), crop_px=[40, 20, 400, 400], width_px=256, height_px=256,
                                latency_s=0.0)
    builder = DiagramBuilder()
    source = builder.AddSystem(FrameGrabberSource(config))
    pose = builder.AddSystem(ConstantValueSource(AbstractValue.Make(RigidTransform([0.5, 0, 0.1]))))
    builder.Connect(pose.get_output_port(), source.GetInputPort("X_BP"))
    diagram = builder.Build()
    sim = Simulator(diagram)
    sim.AdvanceTo(3 / 30 + 1e-6)  # frames 0..3
    ctx = source.GetMyContextFromRoot(sim.get_context())
    image = source.GetOutputPort("ultrasound.image").Eval(ctx).data[:, :, 0]
    assert image.shape == (256, 256)
    bar = np.argmax(image.mean(axis=0))
    assert abs(bar - (3 * 20 + 10) * 256 / 400) < 4  # the 4th frame's bar, in the cropped image
    assert source.GetOutputPort("ultrasound.X_BP").Eval(ctx).translation()[0] == pytest.approx(0.5)


def test_frame_grabber_refuses_a_missing_device(tmp_path):
    with pytest.raises(DrakeUsError, match="cannot open the frame grabber"):
        FrameGrabberSource(FrameGrabberConfig(device=str(tmp_path / "none.avi")))


def test_simulated_source_follows_the_probe_in_the_station(phantom_sim, scenario_file):
    from drake_us.imaging.systems import FramePoseFromBodyPoses
    from drake_us.scenario import LoadScenario
    from drake_us.station import MakeScanStation

    scenario = LoadScenario(filename=scenario_file, scenario_name="Sim")
    builder = DiagramBuilder()
    station = builder.AddSystem(MakeScanStation(scenario, camera=False))
    plant = station.GetSubsystemByName("plant")
    tip = builder.AddSystem(FramePoseFromBodyPoses(plant, plant.GetFrameByName(scenario.probe.tip_frame)))
    builder.Connect(station.GetOutputPort("body_poses"), tip.get_input_port())
    # The phantom on the table: its surface at the table top, its +z (into the gel) down.
    from pydrake.math import RollPitchYaw

    X_BA = RigidTransform(RollPitchYaw(np.pi, 0, 0), [0.6, 0.0, 0.0])
    source = builder.AddSystem(SimulatedUltrasoundSource(phantom_sim, X_BA))
    builder.Connect(tip.get_output_port(), source.GetInputPort("X_BP"))
    diagram = builder.Build()
    sim = Simulator(diagram)
    ctx = sim.get_mutable_context()
    station_ctx = station.GetMyContextFromRoot(ctx)
    station.GetInputPort("iiwa.position").FixValue(station_ctx, scenario.home_position_rad)
    station.GetInputPort("iiwa.torque").FixValue(station_ctx, np.zeros(7))
    sim.AdvanceTo(0.05)
    plant_ctx = plant.GetMyContextFromRoot(ctx)
    X_WP = plant.GetFrameByName(scenario.probe.tip_frame).CalcPoseInWorld(plant_ctx)
    X_BP = source.GetOutputPort("ultrasound.X_BP").Eval(source.GetMyContextFromRoot(ctx))
    # The frame at 1/30 s was taken with the tip where the plant had it then (home: it holds still).
    assert np.allclose(X_BP.translation(), X_WP.translation(), atol=1e-4)
    # At home the probe is in the air above the phantom: nothing is imaged.
    assert X_WP.translation()[2] > 0.05
    assert source.GetOutputPort("ultrasound.image").Eval(source.GetMyContextFromRoot(ctx)).data.max() == 0


def _PhantomMean(shift_m):
    sim = MakePhantomSimulator(UltrasoundConfig(), envelope_oversample=2)
    return float(sim.Simulate(RigidTransform([shift_m, 0, 0]), noise_seed=1).image.mean())


def test_the_simulator_runs_in_forked_workers_after_the_parent_used_it():
    """Dataset builders fork worker processes; a threading layer that is not fork-safe hangs them."""
    import multiprocessing as mp

    parent = _PhantomMean(0.0)
    with mp.get_context("fork").Pool(2) as pool:
        children = pool.map_async(_PhantomMean, [0.0, 1e-4]).get(timeout=120)
    assert children[0] == pytest.approx(parent) and children[1] != pytest.approx(parent)
