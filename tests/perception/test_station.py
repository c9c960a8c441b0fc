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
            ious.append(_Ious(frame, "robust", hash((subject, angle)) % 1000))
    ious = np.array(ious)
    assert ious.mean(axis=0).min() >= 0.95
    assert ious.min() >= 0.90


def test_station_diagram_camera_source_keypoints_perception(tmp_path):
    """The station's camera ports -> CameraSource (noise) -> ArmPerception with the simulated
    keypoint sensor model; the target clouds lie on the volunteer's skin in B."""
    from pydrake.systems.framework import DiagramBuilder

    from drake_us.atlas.anatomy import ArmModel, GetSubject
    from drake_us.paths import DEFAULT_SCENARIO_FILE
    from drake_us.perception.simulation import StationIntrinsics, _EnsureObjNormals
    from drake_us.perception.systems import ArmPerception, CameraSource, SimulatedKeypoints
    from drake_us.scenario import LoadScenario
    from drake_us.station import MakeScanStation

    arm = ArmModel(GetSubject("V3"), 120)
    sdf = arm.WriteDrakeModel(tmp_path)
    _EnsureObjNormals(tmp_path)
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
    target = perc.GetOutputPort("target").Eval(perc.GetMyContextFromRoot(ctx))
    p_AS, _ = arm.SampleSkin(2e-3)
    from scipy.spatial import cKDTree
    tree = cKDTree(np.asarray([X_WA @ p for p in p_AS]))
    for seg in (target.forearm, target.upperarm):
        dist, _ = tree.query(seg.p_B)
        assert len(seg.p_B) > 300 and np.median(dist) < 0.003
    for n, p in arm.landmarks_A.items():
        assert np.linalg.norm(target.joints_B[n] - X_WA @ p) < 0.03
