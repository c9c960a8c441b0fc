"""Synthetic tubes of the reconstruction tests (a helper module with a tree-unique name)."""

import numpy as np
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
