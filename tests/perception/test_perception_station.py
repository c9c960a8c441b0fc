"""Acceptance in the simulated station: volunteers rendered by Drake's RgbdSensor (VTK)."""

import numpy as np
import pytest

from drake_us.perception.camera import DepthNoiseModel
from drake_us.perception.extraction import ArmExtractionConfig, ElbowSideHalf, ExtractArm, MaskIoU

anatomy = pytest.importorskip("drake_us.atlas.anatomy")


def _Ious(frame, mode, seed):
    depth = DepthNoiseModel().Apply(frame.depth_m, np.random.default_rng(seed))
    r = ExtractArm(depth, frame.intrinsics, frame.joints_px, ArmExtractionConfig(mode=mode))
    half = ElbowSideHalf(depth.shape, frame.joints_px["elbow"], frame.joints_px["shoulder"])
    return (MaskIoU(r.forearm_mask, frame.forearm_truth),
            MaskIoU(r.upperarm_mask & half, frame.upperarm_truth & half))


def _Seed(subject, angle):
    """The same noise seed in every process (``hash()`` of a str changes per process)."""
    return 1000 * anatomy.SUBJECT_IDS.index(subject) + int(angle)


def _Frame(tmp_path, subject, angle):
    from drake_us.perception.simulation import RenderVolunteer
    return RenderVolunteer(subject, angle, tmp_path / f"{subject}_{angle}")


def test_one_volunteer_in_the_station(tmp_path):
    frame = _Frame(tmp_path, "V1", 140)
    assert frame.forearm_truth.sum() > 1000 and frame.upperarm_truth.sum() > 1000
    fore, upper = _Ious(frame, "robust", 0)
    assert fore >= 0.90 and upper >= 0.90


@pytest.mark.slow
def test_all_volunteers_at_three_angles(tmp_path):
    ious = []
    for subject in anatomy.SUBJECT_IDS:
        for angle in (120, 140, 160):
            frame = _Frame(tmp_path, subject, angle)
            ious.append(_Ious(frame, "robust", _Seed(subject, angle)))
    ious = np.array(ious)
    assert ious.mean(axis=0).min() >= 0.95
    assert ious.min() >= 0.90


@pytest.fixture(scope="module")
def station_diagram(tmp_path_factory):
    """The station's camera ports -> CameraSource (noise) -> ArmPerception, with the simulated
    keypoint sensor model, for volunteer V3 at 120 deg."""
    from pydrake.systems.framework import DiagramBuilder

    from drake_us.atlas.anatomy import ArmModel, GetSubject
    from drake_us.paths import DEFAULT_SCENARIO_FILE
    from drake_us.perception.simulation import StationIntrinsics, _EnsureObjNormals
    from drake_us.perception.systems import ArmPerception, CameraSource, SimulatedKeypoints
    from drake_us.scenario import LoadScenario
    from drake_us.station import MakeScanStation

    folder = tmp_path_factory.mktemp("V3_120")
    arm = ArmModel(GetSubject("V3"), 120)
    sdf = arm.WriteDrakeModel(folder)
    _EnsureObjNormals(folder)
    scenario = LoadScenario(filename=str(DEFAULT_SCENARIO_FILE), scenario_name="Sim")
    scenario.patient.model = str(sdf)
    K = StationIntrinsics(scenario)
    X_WA = scenario.patient.X_WA.GetDeterministicValue()
    builder = DiagramBuilder()
    station = builder.AddSystem(MakeScanStation(scenario, None))
    cam = builder.AddSystem(CameraSource(K, noise=DepthNoiseModel(), seed=1))
    kp = builder.AddSystem(SimulatedKeypoints(
        {n: X_WA @ p for n, p in arm.landmarks_A.items()}, K, seed=2))
    perc = builder.AddSystem(ArmPerception(K))
    builder.Connect(station.GetOutputPort("camera.rgb_image"), cam.GetInputPort("rgb_image"))
    builder.Connect(station.GetOutputPort("camera.depth_image"), cam.GetInputPort("depth_image"))
    builder.Connect(station.GetOutputPort("camera.X_BC"), cam.GetInputPort("X_BC"))
    builder.Connect(cam.GetOutputPort("X_BC"), kp.GetInputPort("X_BC"))
    builder.Connect(cam.GetOutputPort("depth_image"), perc.GetInputPort("depth_image"))
    builder.Connect(cam.GetOutputPort("X_BC"), perc.GetInputPort("X_BC"))
    builder.Connect(kp.GetOutputPort("joints"), perc.GetInputPort("joints"))
    diagram = builder.Build()
    ctx = diagram.CreateDefaultContext()
    return dict(arm=arm, X_WA=X_WA, K=K, cam=cam, kp=kp, perc=perc, ctx=ctx)


def test_station_diagram_camera_source_keypoints_perception(station_diagram):
    """The target clouds lie on the volunteer's skin in B; the joints near the true centres."""
    from scipy.spatial import cKDTree

    d = station_diagram
    arm, X_WA, perc = d["arm"], d["X_WA"], d["perc"]
    target = perc.GetOutputPort("target").Eval(perc.GetMyContextFromRoot(d["ctx"]))
    p_AS, n_AS = arm.SampleSkin(1e-3)
    R_WA = X_WA.rotation().matrix()
    p_BS, n_BS = p_AS @ R_WA.T + X_WA.translation(), n_AS @ R_WA.T
    tree = cKDTree(p_BS)
    J = {n: X_WA @ p for n, p in arm.landmarks_A.items()}
    for seg, (j0, j1) in ((target.forearm, ("elbow", "wrist")),
                          (target.upperarm, ("shoulder", "elbow"))):
        dist, i = tree.query(seg.p_B)
        assert len(seg.p_B) > 300 and np.median(dist) < 0.003
        # No shift of the cloud across the segment against the skin: the shift t whose n . t
        # best explains each point's signed distance along the skin normal n (a half-pixel
        # offset of the renderer moved it 1.4 mm). The depth noise averages out over the
        # points; along the axis a cylinder's normals say little, so that part is left out.
        signed = np.sum((seg.p_B - p_BS[i]) * n_BS[i], axis=1)
        A = np.column_stack([n_BS[i], np.ones(len(i))])
        t = np.linalg.lstsq(A, signed, rcond=None)[0][:3]
        axis = (J[j1] - J[j0]) / np.linalg.norm(J[j1] - J[j0])
        assert np.linalg.norm(t - (t @ axis) * axis) < 3e-4, t
    for n, p in arm.landmarks_A.items():
        assert np.linalg.norm(target.joints_B[n] - X_WA @ p) < 0.03


def test_recorded_simulated_camera_replays_to_the_same_clouds(station_diagram, tmp_path):
    """Record the simulated camera's frame, replay the folder: identical clouds (the noise model
    already rounds to whole millimetres, as the 16-bit PNG stores them)."""
    from pydrake.systems.framework import DiagramBuilder
    from pydrake.systems.primitives import ConstantValueSource
    from pydrake.common.value import AbstractValue

    from drake_us.perception.camera import FrameRecorder, ReplaySource, RgbdFrame
    from drake_us.perception.systems import ArmPerception, CameraSource

    d = station_diagram
    K, cam, perc, ctx = d["K"], d["cam"], d["perc"], d["ctx"]
    cam_ctx = cam.GetMyContextFromRoot(ctx)
    depth_image = cam.GetOutputPort("depth_image").Eval(cam_ctx)
    color_image = cam.GetOutputPort("color_image").Eval(cam_ctx)
    X_BC = cam.GetOutputPort("X_BC").Eval(cam_ctx)
    depth = np.array(depth_image.data, np.float32).reshape(K.height, K.width)
    color = np.array(color_image.data, np.uint8).reshape(K.height, K.width, 4)[..., :3]
    recorder = FrameRecorder(tmp_path / "rec", K, X_BC=X_BC)
    recorder.Write(RgbdFrame(color=color, depth_m=np.where(depth > 0, depth, np.nan),
                             intrinsics=K))
    live = perc.GetOutputPort("target").Eval(perc.GetMyContextFromRoot(ctx))
    joints = d["kp"].GetOutputPort("joints").Eval(d["kp"].GetMyContextFromRoot(ctx))

    builder = DiagramBuilder()
    replay = builder.AddSystem(CameraSource(K, replay=ReplaySource(tmp_path / "rec")))
    source = builder.AddSystem(ConstantValueSource(AbstractValue.Make(joints)))
    perc2 = builder.AddSystem(ArmPerception(K))
    builder.Connect(replay.GetOutputPort("depth_image"), perc2.GetInputPort("depth_image"))
    builder.Connect(replay.GetOutputPort("X_BC"), perc2.GetInputPort("X_BC"))
    builder.Connect(source.get_output_port(), perc2.GetInputPort("joints"))
    diagram = builder.Build()
    replayed = perc2.GetOutputPort("target").Eval(
        perc2.GetMyContextFromRoot(diagram.CreateDefaultContext()))
    for a, b in ((live.forearm, replayed.forearm), (live.upperarm, replayed.upperarm)):
        np.testing.assert_array_equal(a.p_C, b.p_C)
        np.testing.assert_array_equal(a.n_C, b.n_C)
        np.testing.assert_allclose(a.p_B, b.p_B, atol=1e-9)  # X_BC via the calibration file
    assert (live.forearm_mask == replayed.forearm_mask).all()


def test_perception_feeds_the_registration_ports(station_diagram):
    d = station_diagram
    perc, ctx = d["perc"], d["ctx"]
    pc = perc.GetMyContextFromRoot(ctx)
    cloud = perc.GetOutputPort("target_cloud").Eval(pc)
    normals = perc.GetOutputPort("target_normals").Eval(pc)
    joints = perc.GetOutputPort("target_joints").Eval(pc)
    target = perc.GetOutputPort("target").Eval(pc)
    assert cloud.shape == normals.shape == (len(target.forearm.p_B) + len(target.upperarm.p_B), 3)
    assert set(joints) == {"shoulder", "elbow", "wrist"}
    # Outward: normals point up, away from the table (the camera looks down).
    assert (normals[:, 2] > 0).mean() > 0.95


@pytest.mark.slow
def test_all_volunteers_with_the_camera_30_deg_off_vertical(tmp_path):
    from drake_us.perception.simulation import RenderVolunteer

    ious = []
    for subject in anatomy.SUBJECT_IDS:
        for angle in (120, 140, 160):
            frame = RenderVolunteer(subject, angle, tmp_path / f"{subject}_{angle}",
                                    camera_tilt_deg=30.0)
            ious.append(_Ious(frame, "robust", angle))
    ious = np.array(ious)
    assert ious.mean(axis=0).min() >= 0.94
    assert ious.min() >= 0.90


def test_no_false_hem_on_a_bare_volunteer_arm(tmp_path):
    """V2 at 160 deg with the registration benchmark's noise and detected joints: the seed
    pixel's height alone stepped 3.5 mm 4 cm above the elbow and the hem test cut off all but
    that much of the upper arm (the scan's registration then had no shoulder to align)."""
    from drake_us.perception.keypoints import MedialAxisKeypoints

    frame = _Frame(tmp_path, "V2", 160)
    depth = DepthNoiseModel().Apply(frame.depth_m, np.random.default_rng(170))
    joints = MedialAxisKeypoints(frame.intrinsics).Detect(depth).Require()
    r = ExtractArm(depth, frame.intrinsics, joints, ArmExtractionConfig(mode="cluttered"))
    r0 = ExtractArm(depth, frame.intrinsics, joints,
                    ArmExtractionConfig(mode="cluttered", hem_step_m=0.0))
    assert r.upperarm_mask.sum() == r0.upperarm_mask.sum()
