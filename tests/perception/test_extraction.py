import numpy as np
import pytest

from drake_us.errors import DrakeUsError
from drake_us.perception import extraction as ex
from drake_us.perception.extraction import (
    ArmExtractionConfig, ElbowSideHalf, ExtractArm, FitTablePlane, MaskIoU)
from drake_us.perception.synthetic import LABEL_FOREARM, LABEL_UPPERARM


def _Ious(frame, mode):
    r = ExtractArm(frame.depth_m, frame.intrinsics, frame.joints_px, ArmExtractionConfig(mode=mode))
    half = ElbowSideHalf(frame.depth_m.shape, frame.joints_px["elbow"], frame.joints_px["shoulder"])
    return (MaskIoU(r.forearm_mask, frame.labels == LABEL_FOREARM),
            MaskIoU(r.upperarm_mask & half, (frame.labels == LABEL_UPPERARM) & half), r)


def test_robust_mode_finds_both_segments(bent_arm):
    fore, upper, r = _Ious(bent_arm, "robust")
    assert fore > 0.92 and upper > 0.92
    assert not (r.forearm_mask & r.upperarm_mask).any()


def test_robust_mode_holds_in_a_cluttered_tilted_room(cluttered_arm):
    fore, upper, _ = _Ious(cluttered_arm, "robust")
    assert fore > 0.90 and upper > 0.90


def test_paper_mode_runs_and_stops_early_on_the_flank(bent_arm):
    # The plain 5 mm step fires on the steep flank before the silhouette: narrower masks.
    fore_p, upper_p, r = _Ious(bent_arm, "paper")
    fore_r, _, rr = _Ious(bent_arm, "robust")
    assert 0.5 < fore_p < fore_r
    assert r.forearm_mask.sum() < rr.forearm_mask.sum()
    assert r.table_plane_C is None


def test_table_plane_of_a_tilted_camera(cluttered_arm):
    plane = FitTablePlane(cluttered_arm.depth_m, cluttered_arm.intrinsics)
    X_CT = cluttered_arm.X_CT
    n_true = X_CT[:3, 2]  # table +z in C
    assert abs(plane[:3] @ n_true) > 0.999
    assert plane[:3] @ n_true > 0  # towards the camera, as is table +z
    assert abs(plane[3] - (-n_true @ X_CT[:3, 3])) < 0.003


def test_threshold_matches_the_plain_depth_step():
    # One line: arm at 900 mm then a step of 6 mm (edge) after 4.9 mm steps (no edge).
    vals = np.array([900, 900, 900, 904.9, 904.9, 904.9, 910.9, 910.9, 910.9], float)
    lines = np.broadcast_to(vals, (1, 2, len(vals))).copy()
    inside = np.ones_like(lines, bool)
    dist, found = ex._EdgeDistances(lines, inside, k=2, step_mm=5.0, rise_stops=False,
                                    floor_mm=None)
    assert found.all()
    np.testing.assert_allclose(dist, 5.5)  # edge at sample 6, boundary half a pixel before


def test_invalid_samples_do_not_stop_or_fool_the_walk():
    vals = np.array([900, np.nan, np.nan, 901, 902, np.nan, np.nan, np.nan, 950, 950], float)
    lines = np.broadcast_to(vals, (1, 2, len(vals))).copy()
    dist, found = ex._EdgeDistances(lines, np.ones_like(lines, bool), k=2, step_mm=5.0,
                                    rise_stops=True, floor_mm=None)
    assert found.all()
    np.testing.assert_allclose(dist, 0.5 * (4 + 8))  # middle of the invalid run before the jump


def test_growth_rule_is_the_sequential_recursion():
    rng = np.random.default_rng(0)
    e = rng.uniform(5, 30, size=(50, 2))
    got = ex._Growth(e, 1.0)
    want = e.copy()
    for i in range(1, len(e)):
        want[i] = np.minimum(e[i], want[i - 1] + 1.0)
    np.testing.assert_allclose(got, want)


def test_dropout_robustness(bent_arm):
    depth = bent_arm.depth_m.copy()
    rng = np.random.default_rng(1)
    depth[rng.random(depth.shape) < 0.15] = np.nan  # 15% extra dropout
    r = ExtractArm(depth, bent_arm.intrinsics, bent_arm.joints_px)
    assert MaskIoU(r.forearm_mask, bent_arm.labels == LABEL_FOREARM) > 0.88


@pytest.mark.parametrize("mode", ["robust", "paper"])
def test_no_arm_under_the_joints(bent_arm, mode):
    joints = {n: p + np.array([0.0, 150.0]) for n, p in bent_arm.joints_px.items()}
    with pytest.raises(DrakeUsError, match="No (fore|upper)"):
        ExtractArm(bent_arm.depth_m, bent_arm.intrinsics, joints, ArmExtractionConfig(mode=mode))


def test_bad_joints_and_depth(bent_arm):
    K = bent_arm.intrinsics
    joints = dict(bent_arm.joints_px)
    with pytest.raises(DrakeUsError, match="outside"):
        ExtractArm(bent_arm.depth_m, K, {**joints, "wrist": np.array([-5.0, 10.0])})
    with pytest.raises(DrakeUsError, match="missing"):
        ExtractArm(bent_arm.depth_m, K, {"elbow": joints["elbow"], "wrist": joints["wrist"]})
    with pytest.raises(DrakeUsError, match="no valid"):
        ExtractArm(np.full(bent_arm.depth_m.shape, np.nan), K, joints)
    with pytest.raises(DrakeUsError, match="intrinsics"):
        ExtractArm(bent_arm.depth_m[:-1], K, joints)


def test_flank_meeting_the_table_without_a_jump():
    """A half-sunk arm seen 30 deg off vertical: one flank runs down into the table with no depth
    jump. The paper's depth feature walks on over the table there; the robust mode stops."""
    from drake_us.perception.camera import DepthNoiseModel
    from drake_us.perception.synthetic import RenderSyntheticArm, SyntheticArmScene

    frame = RenderSyntheticArm(
        SyntheticArmScene(elbow_deg=140, sink_fraction=1.0, camera_tilt_deg=30,
                          camera_azimuth_deg=270), noise=DepthNoiseModel(),
        rng=np.random.default_rng(5))
    fore_r, upper_r, _ = _Ious(frame, "robust")
    _, upper_p, _ = _Ious(frame, "paper")
    assert fore_r > 0.9 and upper_r > 0.88
    assert upper_p < 0.75
