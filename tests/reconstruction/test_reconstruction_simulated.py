"""Slow: a simulated B-mode sweep of volunteer V1 (elbow 140 deg) with the simulator's masks."""

import numpy as np
import pytest


@pytest.mark.slow
def test_simulated_v1_sweep_matches_the_analytic_radial_artery(tmp_path):
    from drake_us.atlas.anatomy.model import ArmModel
    from drake_us.imaging import sweep
    from drake_us.imaging.bmode import BModeSimulator
    from drake_us.imaging.frame_folder import LoadFrameFolder
    from drake_us.imaging.tissue import AnalyticTissue
    from drake_us.reconstruction.comparison import CompareWithTruth
    from drake_us.reconstruction.config import ReconstructionConfig
    from drake_us.reconstruction.reconstruct import ReconstructVessel

    arm = ArmModel("V1", 140.0)
    path = sweep.ArterySkinPath(arm)
    p = np.array([X.translation() for X in path])
    arc = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(p, axis=0), axis=1))])
    stretch = [X for X, s in zip(path, arc) if abs(s - arc[-1] / 2) <= 0.0085]
    t, poses = sweep.SweepPoses(stretch, speed_m_s=0.01, frame_rate_Hz=30.0)
    sweep.SimulateSweep(BModeSimulator(AnalyticTissue(arm)), t, poses, tmp_path / "frames", progress=False)
    rec = ReconstructVessel(LoadFrameFolder(tmp_path / "frames"), ReconstructionConfig())
    truth = arm.VesselCenterline("radial", 0.2e-3)  # frame A = B: the sweep was written in A
    f = CompareWithTruth(truth, rec.mesh, rec.centerline, rec.subsegments).as_reconstructed.figures
    assert len(rec.subsegments.radius_m) >= 2
    assert f["radius_error_mean_mm"] <= 0.06 and f["radius_error_max_mm"] <= 0.13
    assert f["surface_within_0_4mm"] >= 0.8
