"""Synthetic sweeps shared by the reconstruction tests (written once per session)."""

import pytest
from recon_tubes import LATENCY_S, CurvedTube, StraightTube, WriteTruth

from drake_us.reconstruction import synthetic


@pytest.fixture(scope="session")
def straight_sweep(tmp_path_factory):
    """(folder, truth CSV path, tube) of an exact straight-tube sweep."""
    root = tmp_path_factory.mktemp("straight")
    tube = StraightTube()
    synthetic.WriteTubeSweep(root / "frames", tube)
    WriteTruth(root / "truth.csv", tube)
    return root / "frames", root / "truth.csv", tube


@pytest.fixture(scope="session")
def curved_sweep(tmp_path_factory):
    root = tmp_path_factory.mktemp("curved")
    tube = CurvedTube()
    synthetic.WriteTubeSweep(root / "frames", tube, seed=1)
    WriteTruth(root / "truth.csv", tube)
    return root / "frames", root / "truth.csv", tube


@pytest.fixture(scope="session")
def latency_sweep(tmp_path_factory):
    """A sweep whose images arrive LATENCY_S after their poses, with a fast lateral wobble."""
    root = tmp_path_factory.mktemp("latency")
    tube = StraightTube()
    settings = synthetic.SweepSettings(wobble_m=2e-3, wobble_period_s=1.0, tilt_deg=10.0, tilt_period_s=1.3)
    synthetic.WriteTubeSweep(root / "frames", tube, settings, pose_time_shift_s=LATENCY_S, seed=2)
    WriteTruth(root / "truth.csv", tube)
    return root / "frames", root / "truth.csv", tube
