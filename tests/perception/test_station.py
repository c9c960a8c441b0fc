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
