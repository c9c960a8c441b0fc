"""Synthetic sweeps shared by the reconstruction tests (written once per session)."""

import numpy as np
import pytest

from drake_us.reconstruction import synthetic
from drake_us.reconstruction.report import WriteCsv

# A straight tube crossing the workspace diagonally, slightly rising, radial-artery sized.
STRAIGHT_RADIUS_M = 1.2e-3
LATENCY_S = 0.1


def StraightTube() -> synthetic.Tube:
    return synthetic.StraightTube([0.5, -0.05, 0.06], [1.0, 0.3, 0.05], 0.022, STRAIGHT_RADIUS_M)


def CurvedRadius(s):
    """A radius that narrows and widens along the tube (a mild stenosis), m."""
    return 1.3e-3 - 0.3e-3 * np.exp(-0.5 * ((s - 0.016) / 0.005) ** 2) + 4e-6 * s / 1e-3


def CurvedTube() -> synthetic.Tube:
    return synthetic.CurvedTube([0.45, 0.1, 0.05], 0.032, 0.045, CurvedRadius)


def WriteTruth(path, tube: synthetic.Tube) -> None:
    WriteCsv(path, ("x", "y", "z", "radius"), tube.Rows()[::25])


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
