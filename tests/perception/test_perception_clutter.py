"""Issue 14: the towel under the forearm, the sleeve on the upper arm, and the failures they and
the tilted camera caused (the support under the arm, the hem, the 3D elbow split, the hand's
wrist, the growth rule's notches)."""

import numpy as np
import pytest

from drake_us.perception import extraction as ex
from drake_us.perception.camera import DepthNoiseModel
from drake_us.perception.extraction import (
    ArmExtractionConfig, ElbowSideHalf, ExtractArm, MaskIoU, SupportHeight)
from drake_us.perception.keypoints import MedialAxisKeypoints
from drake_us.perception.synthetic import (
    LABEL_CLUTTER, LABEL_FOREARM, LABEL_HAND, LABEL_SLEEVE, LABEL_UPPERARM, ArmSurfacePoints,
    RenderSyntheticArm, SyntheticArmScene, _ArmJoints)

CLUTTERED = ArmExtractionConfig(mode="cluttered")


@pytest.fixture(scope="module")
def towel_arm():
    """A 140-deg arm, its forearm on a 25 mm towel fold, hand on it, camera 25 deg off vertical."""
    return RenderSyntheticArm(
        SyntheticArmScene(elbow_deg=140, camera_tilt_deg=25, camera_azimuth_deg=100,
                          num_clutter=3, torso=True, hand=True, towel_under_m=0.025, seed=21),
        noise=DepthNoiseModel(), rng=np.random.default_rng(21))


@pytest.fixture(scope="module")
def sleeve_arm():
    """A 130-deg arm in a sleeve over 65% of the upper arm, camera 20 deg off vertical."""
    return RenderSyntheticArm(
        SyntheticArmScene(elbow_deg=130, camera_tilt_deg=20, camera_azimuth_deg=80,
                          num_clutter=3, torso=True, sleeve_fraction=0.65, seed=22),
        noise=DepthNoiseModel(), rng=np.random.default_rng(22))


def _Ious(frame, joints=None):
    joints = frame.joints_px if joints is None else joints
    r = ExtractArm(frame.depth_m, frame.intrinsics, joints, CLUTTERED)
    half = ElbowSideHalf(frame.depth_m.shape, frame.joints_px["elbow"], frame.joints_px["shoulder"])
    return (MaskIoU(r.forearm_mask, frame.labels == LABEL_FOREARM),
            MaskIoU(r.upperarm_mask & half, (frame.labels == LABEL_UPPERARM) & half), r)


def test_towel_lifts_the_wrist_and_hides_the_skin_inside_it():
    scene = SyntheticArmScene(towel_under_m=0.02, hand=True)
    _, elbow, wrist = _ArmJoints(scene)
    _, elbow0, wrist0 = _ArmJoints(SyntheticArmScene(hand=True))
    assert wrist[2] == pytest.approx(wrist0[2] + 0.02) and elbow[2] == pytest.approx(elbow0[2])
    p, lab = ArmSurfacePoints(scene)
    towel_top = np.isclose(p[:, 2], 0.02) & (lab == LABEL_CLUTTER)
    assert towel_top.sum() > 1000
    # No skin below the towel's top where the towel lies (beyond the elbow end of the fold).
    skin = np.isin(lab, (LABEL_FOREARM, LABEL_HAND))
    x_along = (p[:, :2] - elbow[:2]) @ ((wrist - elbow)[:2] / np.linalg.norm((wrist - elbow)[:2]))
    under = skin & (p[:, 2] < 0.0195) & (x_along > 0.5 * scene.forearm_length_m)
    assert not under.any()


def test_sleeve_is_labelled_apart_from_the_skin(sleeve_arm):
    labels = sleeve_arm.labels
    assert (labels == LABEL_SLEEVE).sum() > 2000
    # The bare upper arm lies between the hem and the elbow only.
    p, lab = ArmSurfacePoints(SyntheticArmScene(sleeve_fraction=0.65))
    x_bare = p[lab == LABEL_UPPERARM, 0]
    assert x_bare.min() > 0.65 * 0.30 - 1e-3


def test_support_height_keeps_a_towel_and_drops_a_limb():
    H, W = 200, 300
    h = np.zeros((H, W), np.float32)
    h[40:160, 20:200] = 0.02                         # a towel, 0.24 x 0.36 m at 500 px/m
    yy, xx = np.mgrid[0:H, 0:W]
    limb = np.clip(0.035 ** 2 - ((yy - 100) / 500.0) ** 2, 0, None) ** 0.5  # 7 cm across
    h = np.maximum(h, np.where(limb > 0, 0.02 + limb, 0)).astype(np.float32)
    h += np.random.default_rng(0).normal(0, 0.001, h.shape).astype(np.float32)
    h[np.random.default_rng(1).random(h.shape) < 0.02] = np.nan
    s = SupportHeight(h, 500.0)
    assert np.all(np.abs(s[60:140, 40:180] - 0.02) < 0.002)  # under the limb too
    assert np.all(s[:, 230:] == 0.0)                      # the bare table is the table
    assert s[100, 250] == 0.0                             # the limb beside the towel is no support


def test_forearm_on_a_towel_stops_at_the_towel(towel_arm):
    """Without the support, the flank ran on over the towel's top to its edge."""
    fore, upper, r = _Ious(towel_arm)
    assert fore > 0.92 and upper > 0.94
    on_towel = (r.forearm_mask & (towel_arm.labels == LABEL_CLUTTER)).sum()
    assert on_towel < 0.03 * r.forearm_mask.sum()


def test_detector_on_a_towel(towel_arm):
    """The towel fold is as high as the arm's flank: it joined the arm's blob, and the wrist went
    to its far end."""
    j = MedialAxisKeypoints(towel_arm.intrinsics).Detect(towel_arm.depth_m).Require()
    for name in ("elbow", "wrist"):
        assert np.linalg.norm(j[name] - towel_arm.joints_px[name]) < 15, name
    fore, upper, _ = _Ious(towel_arm, j)
    assert fore > 0.88 and upper > 0.9


def test_upper_arm_ends_at_the_sleeve_hem(sleeve_arm):
    fore, upper, r = _Ious(sleeve_arm)
    assert upper > 0.93
    on_sleeve = (r.upperarm_mask & (sleeve_arm.labels == LABEL_SLEEVE)).sum()
    assert on_sleeve < 0.03 * r.upperarm_mask.sum()
    # Without the hem test the mask runs on over the sleeve.
    r0 = ExtractArm(sleeve_arm.depth_m, sleeve_arm.intrinsics, sleeve_arm.joints_px,
                    ArmExtractionConfig(mode="cluttered", hem_step_m=0.0))
    assert (r0.upperarm_mask & (sleeve_arm.labels == LABEL_SLEEVE)).sum() > 5 * max(on_sleeve, 1)


def test_robust_mode_the_scan_default_has_no_hem(sleeve_arm):
    r = ExtractArm(sleeve_arm.depth_m, sleeve_arm.intrinsics, sleeve_arm.joints_px)
    assert (r.upperarm_mask & (sleeve_arm.labels == LABEL_SLEEVE)).sum() > 2000


def test_no_hem_on_a_bare_arm(cluttered_arm):
    r = ExtractArm(cluttered_arm.depth_m, cluttered_arm.intrinsics, cluttered_arm.joints_px,
                   CLUTTERED)
    r0 = ExtractArm(cluttered_arm.depth_m, cluttered_arm.intrinsics, cluttered_arm.joints_px,
                    ArmExtractionConfig(mode="cluttered", hem_step_m=0.0))
    half = ElbowSideHalf(cluttered_arm.depth_m.shape, cluttered_arm.joints_px["elbow"],
                         cluttered_arm.joints_px["shoulder"])
    assert (r.upperarm_mask & half).sum() == (r0.upperarm_mask & half).sum()


def test_elbow_split_in_3d_under_a_tilted_camera():
    """The image bisector through the elbow pixel handed a band of upper arm to the forearm when
    the camera looks 30 deg off vertical along the arm."""
    frame = RenderSyntheticArm(
        SyntheticArmScene(elbow_deg=120, camera_tilt_deg=30, camera_azimuth_deg=0),
        noise=DepthNoiseModel(), rng=np.random.default_rng(8))
    r = ExtractArm(frame.depth_m, frame.intrinsics, frame.joints_px, CLUTTERED)
    wrong = (r.forearm_mask & (frame.labels == LABEL_UPPERARM)).sum() + (
        r.upperarm_mask & (frame.labels == LABEL_FOREARM)).sum()
    assert wrong < 0.01 * (r.forearm_mask.sum() + r.upperarm_mask.sum())


def test_wrist_beside_a_hand():
    """The narrowest point of the whole distal half was the blob's tapering tip on the hand."""
    frame = RenderSyntheticArm(
        SyntheticArmScene(elbow_deg=150, camera_tilt_deg=30, camera_azimuth_deg=135, hand=True,
                          torso=True, num_clutter=3, seed=7), noise=DepthNoiseModel(),
        rng=np.random.default_rng(7))
    j = MedialAxisKeypoints(frame.intrinsics).Detect(frame.depth_m).Require()
    assert np.linalg.norm(j["wrist"] - frame.joints_px["wrist"]) < 15


def test_one_short_line_does_not_notch_the_lines_after_it():
    """Cluttered mode: the growth rule both ways keeps one short line from capping the ones after."""
    dist = np.full((60, 2), 20.0)
    dist[25] = 3.0
    fwd = ex._Growth(dist, 1.0)
    assert (fwd[26:] < 19.5).sum() > 10  # the paper's rule alone: a notch of 16 lines
    both = np.maximum(fwd, ex._Growth(dist[::-1], 1.0)[::-1])
    assert np.all(both[np.arange(60) != 25] == 20.0)
