"""Acceptance: exact masks and poses of synthetic tubes give back their radius; latency is undone."""

import numpy as np
from recon_tubes import LATENCY_S, STRAIGHT_RADIUS_M, CurvedRadius

from drake_us.imaging.frame_folder import LoadFrameFolder
from drake_us.reconstruction.comparison import CompareWithTruth, LoadTruthVessel
from drake_us.reconstruction.config import ReconstructionConfig
from drake_us.reconstruction.reconstruct import ReconstructVessel


def _Reconstruct(frames, truth, config=None):
    rec = ReconstructVessel(LoadFrameFolder(frames), config or ReconstructionConfig())
    cmp = CompareWithTruth(LoadTruthVessel(truth), rec.mesh, rec.centerline, rec.subsegments)
    return rec, cmp


def test_straight_tube_radius_within_0_02_mm(straight_sweep):
    frames, truth, tube = straight_sweep
    rec, cmp = _Reconstruct(frames, truth)
    sub = rec.subsegments
    assert len(sub.radius_m) == 3  # 22 mm tube, 20 mm swept, ~17 mm with complete cross-sections
    assert abs(np.mean(sub.radius_m) - STRAIGHT_RADIUS_M) < 0.02e-3
    assert np.max(np.abs(sub.radius_m - STRAIGHT_RADIUS_M)) < 0.02e-3
    f = cmp.as_reconstructed.figures
    assert f["radius_error_max_mm"] < 0.02
    assert f["surface_within_0_4mm"] > 0.99
    assert f["surface_distance_mean_mm"] < 0.06
    # The centerline lies on the tube's axis, and ICP has little to correct.
    assert f["centerline_distance_mean_mm"] < 0.03
    assert np.linalg.norm(cmp.X_icp[:3, 3]) < 2e-3
    assert len(rec.frames_used) == len(LoadFrameFolder(frames))


def test_curved_tube_with_changing_radius_per_subsegment_within_0_05_mm(curved_sweep):
    frames, truth, tube = curved_sweep
    rec, cmp = _Reconstruct(frames, truth)
    sub = rec.subsegments
    assert len(sub.radius_m) >= 5
    truth_radius = cmp.as_reconstructed.truth_radius_m
    # The truth varies by more than the tolerance between sub-segments: the test can tell them apart.
    assert np.ptp(truth_radius) > 0.15e-3
    np.testing.assert_array_less(np.abs(sub.radius_m - truth_radius), 0.05e-3)
    # The sub-segment truth is the tube's own radius profile.
    s = np.linspace(0, tube.length_m, 2000)
    assert np.min(truth_radius) >= CurvedRadius(s).min() - 1e-6
    assert cmp.as_reconstructed.figures["surface_within_0_4mm"] > 0.99


def test_latency_parameter_undoes_a_time_shift_of_the_poses(latency_sweep):
    frames, truth, tube = latency_sweep
    n = len(LoadFrameFolder(frames))
    rec, cmp = _Reconstruct(frames, truth, ReconstructionConfig(latency_s=LATENCY_S))
    good = cmp.as_reconstructed.figures
    assert abs(np.mean(rec.subsegments.radius_m) - STRAIGHT_RADIUS_M) < 0.02e-3
    assert good["radius_error_max_mm"] < 0.03
    assert good["surface_within_0_4mm"] > 0.99
    # Frames acquired before the first pose sample (the first 0.1 s) are left out.
    assert len(rec.frames_used) == n - round(LATENCY_S * 30)
    # Ignoring the latency puts every frame where the probe was 0.1 s later: a wobbling tube.
    _, bad_cmp = _Reconstruct(frames, truth, ReconstructionConfig(latency_s=0.0))
    bad = bad_cmp.as_reconstructed.figures
    assert bad["surface_within_0_4mm"] < good["surface_within_0_4mm"] - 0.1
    assert bad["surface_distance_mean_mm"] > 3 * good["surface_distance_mean_mm"]


def test_lost_frames_in_the_middle_are_bridged_or_excluded(straight_sweep, tmp_path):
    """Masks missing over 2 mm of the sweep leave a gap wider than gap filling: the cross-sections
    there are excluded, the rest still measures the radius."""
    import shutil

    import cv2

    frames, truth, _ = straight_sweep
    copy = tmp_path / "frames"
    shutil.copytree(frames, copy)
    for i in range(25, 31):
        path = copy / "masks" / f"{i:06d}.png"
        cv2.imwrite(str(path), np.zeros_like(cv2.imread(str(path), cv2.IMREAD_UNCHANGED)))
    rec = ReconstructVessel(LoadFrameFolder(copy), ReconstructionConfig())
    assert len(rec.frames_used) == len(LoadFrameFolder(copy)) - 6
    assert not rec.centerline.valid.all()
    ok = np.isfinite(rec.subsegments.radius_m)
    assert np.all(np.abs(rec.subsegments.radius_m[ok] - STRAIGHT_RADIUS_M) < 0.03e-3)
