"""A calibration phantom, as a user images one to check a probe: speckle, wires, an anechoic vessel.

The phantom is a block of tissue-mimicking gel (uniform speckle, 0.5 dB/cm/MHz) whose top surface
is the lens plane. Its frame A coincides with the probe tip P of the unshifted probe: +x along the
array, +y along the elevation, +z down into the gel. It holds

- nylon wires along +y at 5, 10, 15, 20, 30 and 40 mm depth on the image's centre column (x = 0);
- an anechoic cylinder along +y, 2.4 mm across (a radial artery), centred 8 mm deep and 8 mm
  left of the centre (x = -8 mm), labelled ``radial_artery`` so that its mask is the target's.

``PhantomFrame(shift_m)`` images it with the probe moved ``shift_m`` along the array.
"""

from __future__ import annotations

import copy
import dataclasses

import numpy as np
from pydrake.math import RigidTransform

from drake_us.imaging.bmode import BModeFrame, BModeSimulator
from drake_us.imaging.config import UltrasoundConfig
from drake_us.imaging.tissue import LABEL_VALUES, PHANTOM_LABEL

WIRE_DEPTHS_M = (5e-3, 10e-3, 15e-3, 20e-3, 30e-3, 40e-3)
CYLINDER_CENTRE_M = (-8.0e-3, 8.0e-3)  # x, z
CYLINDER_DIAMETER_M = 2.4e-3


@dataclasses.dataclass
class PhantomTissue:
    """The phantom's labels: gel below z = 0, the cylinder, air above; coordinates (y, x, z) of A."""

    cylinder_centre_m: tuple = CYLINDER_CENTRE_M
    cylinder_diameter_m: float = CYLINDER_DIAMETER_M

    def LabelsAt(self, p_A: np.ndarray) -> np.ndarray:
        p_A = np.asarray(p_A, float)
        out = np.where(p_A[:, 2] >= 0.0, PHANTOM_LABEL, 0).astype(np.uint8)
        cx, cz = self.cylinder_centre_m
        inside = (p_A[:, 0] - cx) ** 2 + (p_A[:, 2] - cz) ** 2 < (0.5 * self.cylinder_diameter_m) ** 2
        out[inside] = LABEL_VALUES["radial_artery"]
        return out

    def TissueCoords(self, p_A: np.ndarray) -> np.ndarray:
        # Column 0 runs "along the limb": for the phantom, along the wires (the elevation, +y).
        p_A = np.asarray(p_A, float)
        return np.column_stack([p_A[:, 1], p_A[:, 0], p_A[:, 2]])


def PhantomConfig(config: UltrasoundConfig | None = None, *, envelope_oversample: int = 6) -> UltrasoundConfig:
    """The simulator settings for the phantom: a grid fine enough to measure the PSF on.

    The envelope is sampled ``envelope_oversample`` times finer than the output pixels (0.025 mm x
    0.029 mm by default: at least four samples per axial and lateral FWHM), the scatterer cells
    as fine as the grid (fully developed speckle), no fibre texture (gel is uniform), and the
    cylinder's wall is the gel/water interface alone.
    """
    config = copy.deepcopy(config or UltrasoundConfig())
    config.simulator.oversample = [envelope_oversample, envelope_oversample]
    dx = config.probe.array_width_m / config.image.width_px / envelope_oversample
    config.tissue.scatterer_cell_m = dx
    config.tissue.scatterer_cell_along_m = config.simulator.elevation_slice_spacing_m
    config.tissue.fibre_texture = 0.0
    # The cylinder is a water-filled channel in the gel, not an artery: no adventitia, only the
    # gel/water interface's weak specular echo (1.60 vs 1.50 MRayl).
    config.tissue.vessel_wall_echogenicity = config.tissue.tissues["phantom"].echogenicity
    config.tissue.vessel_wall_reflection = 0.03
    return config


def MakePhantomSimulator(config: UltrasoundConfig | None = None, *, X_PI: RigidTransform | None = None,
                         envelope_oversample: int = 6) -> BModeSimulator:
    """A simulator of the phantom with ``config``'s probe and image in ``PhantomConfig``'s numerics."""
    wires_A = np.array([[0.0, 0.0, z] for z in WIRE_DEPTHS_M])
    return BModeSimulator(PhantomTissue(), PhantomConfig(config, envelope_oversample=envelope_oversample),
                          X_PI=X_PI, point_targets_A=wires_A)


def PhantomFrame(simulator: BModeSimulator, shift_m: float = 0.0, *, force_N: float = 0.0) -> BModeFrame:
    """One frame of the phantom with the probe moved ``shift_m`` along the array (envelope kept)."""
    X_AP = RigidTransform([float(shift_m), 0.0, 0.0])
    return simulator.Simulate(X_AP, force_N=force_N, keep_envelope=True)
