"""Settings of the ultrasound stage: the probe, the image, the tissue acoustics, the simulator.

Defaults are the paper's machine (Siemens ACUSON NX3, linear probe VF12-4, THI 9.4 MHz, 45 mm
depth, 60 dB dynamic range, 30 fps). Loaded from YAML the Drake way::

    from pydrake.common.yaml import yaml_load_typed
    config = yaml_load_typed(schema=UltrasoundConfig, filename="us.yaml")

with a file such as::

    probe:
      centre_frequency_Hz: 7.5e6
      fractional_bandwidth: 0.6
    image:
      depth_m: 0.04
      dynamic_range_dB: 50
    tissue:
      gain_dB: -3
"""

# No `from __future__ import annotations`: yaml_load_typed needs real (not string) field types.
import dataclasses
import math
import typing

from drake_us.errors import DrakeUsError
from drake_us.yaml_config import LoadConfigFile


@dataclasses.dataclass
class ProbeConfig:
    """A linear array imaged line by line (focused transmit, dynamic receive focusing)."""

    # Number of elements of the array.
    num_elements: int = 128
    # Element pitch, m.
    pitch_m: float = 0.3e-3
    # Kerf (gap between elements), m.
    kerf_m: float = 0.03e-3
    # Centre frequency of the pulse-echo spectrum, Hz (the paper's THI setting).
    centre_frequency_Hz: float = 9.4e6
    # Pulse-echo -6 dB fractional bandwidth (0.65 = 65 %).
    fractional_bandwidth: float = 0.65
    # Element height (elevation aperture), m.
    elevation_aperture_m: float = 4.0e-3
    # Elevation lens focus, m.
    elevation_focus_m: float = 20.0e-3
    # Transmit focal depth of every line, m.
    transmit_focus_m: float = 20.0e-3
    # Elements transmitting per line (0 = all of them, the default).
    transmit_elements: int = 0
    # Receive aperture in elements for dynamic focusing (0 = the full array); with
    # receive_f_number > 0 the aperture grows with depth as z / f_number instead.
    receive_elements: int = 0
    # Receive f-number for an expanding aperture (0 = off).
    receive_f_number: float = 0.0
    # Receive apodization: "none" (the default), "hann" or "hamming".
    receive_apodization: str = "none"
    # Speed of sound, m/s.
    speed_of_sound_m_s: float = 1540.0
    # Attenuation of the reference medium, dB/cm/MHz; the time-gain compensation undoes it.
    attenuation_dB_cm_MHz: float = 0.5

    @property
    def element_width_m(self) -> float:
        return self.pitch_m - self.kerf_m

    @property
    def array_width_m(self) -> float:
        return self.num_elements * self.pitch_m

    @property
    def wavelength_m(self) -> float:
        return self.speed_of_sound_m_s / self.centre_frequency_Hz


@dataclasses.dataclass
class ImageConfig:
    """The B-mode image as the machine shows it and a frame grabber records it."""

    # Output width in pixels, spanning the array.
    width_px: int = 256
    # Output height in pixels, spanning the depth.
    height_px: int = 256
    # Imaging depth, m.
    depth_m: float = 45.0e-3
    # Log-compression dynamic range, dB (0 dB = white, -dynamic_range_dB = black).
    dynamic_range_dB: float = 60.0
    # Frame rate, frames/s.
    frame_rate_Hz: float = 30.0


@dataclasses.dataclass
class TissueAcoustics:
    """Acoustic properties of one tissue label."""

    # Mean backscatter amplitude relative to muscle (0 = anechoic).
    echogenicity: float = 1.0
    # Attenuation, dB/cm/MHz.
    attenuation_dB_cm_MHz: float = 0.5
    # Acoustic impedance, MRayl (sets the specular reflection at boundaries).
    impedance_MRayl: float = 1.6


def _DefaultTissues() -> dict:
    # Echogenicities of a forearm at 9 MHz relative to muscle (blood about -40 dB), impedances and
    # attenuations from Duck, "Physical properties of tissue" (1990) and Szabo, "Diagnostic
    # ultrasound imaging".
    return {
        "background": TissueAcoustics(0.0, 0.0, 0.0004),  # air: nothing couples
        "skin": TissueAcoustics(1.6, 1.5, 1.70),
        "fat": TissueAcoustics(0.45, 0.6, 1.38),
        "muscle": TissueAcoustics(1.0, 0.6, 1.70),
        "humerus": TissueAcoustics(2.5, 15.0, 7.80),
        "radius_bone": TissueAcoustics(2.5, 15.0, 7.80),
        "ulna": TissueAcoustics(2.5, 15.0, 7.80),
        "brachial_artery": TissueAcoustics(0.01, 0.15, 1.66),
        "radial_artery": TissueAcoustics(0.01, 0.15, 1.66),
        "ulnar_artery": TissueAcoustics(0.01, 0.15, 1.66),
        "brachial_vein": TissueAcoustics(0.015, 0.15, 1.66),
        "radial_vein": TissueAcoustics(0.015, 0.15, 1.66),
        "ulnar_vein": TissueAcoustics(0.015, 0.15, 1.66),
        "phantom": TissueAcoustics(1.0, 0.5, 1.60),
    }


@dataclasses.dataclass
class TissueConfig:
    """How tissue scatters, reflects, attenuates and deforms under the probe."""

    # Per-label acoustics, keyed by label name (drake_us.atlas.anatomy LABEL_NAMES, + "phantom").
    tissues: typing.Dict[str, TissueAcoustics] = dataclasses.field(default_factory=_DefaultTissues)
    # Scale of the specular echo of a boundary per unit reflection coefficient (vessel walls,
    # fascia, skin, bone surface), relative to the speckle of muscle.
    specular_gain: float = 40.0
    # Exponent of the incidence-angle falloff |cos|^p of specular echoes (walls across the beam
    # are bright, walls along it dark).
    specular_angle_power: float = 4.0
    # Scatterer lattice cell in the image plane, m (tissue-fixed; about the PSF size or less).
    scatterer_cell_m: float = 0.09e-3
    # Scatterer cell along the limb (muscle fibres, and the elevational coherence), m.
    scatterer_cell_along_m: float = 0.30e-3
    # Relative strength of the muscle-fibre texture (0 = plain speckle), and its cells: fibre
    # bundles along the limb and across it, m.
    fibre_texture: float = 0.6
    fibre_cell_along_m: float = 3.0e-3
    fibre_cell_across_m: float = 0.4e-3
    # Seed of the tissue's scatterer field (fixed in tissue coordinates).
    seed: int = 7
    # Depth over which the tissue's compression under the lens decays, m.
    compression_decay_m: float = 12.0e-3
    # Stiffness of the tissue under the lens, N/m: penetration = force / stiffness when a pose is
    # given on the skin with a force (the sweep command); the closed loop measures it instead.
    contact_stiffness_N_m: float = 2000.0
    # Contact area of the lens, m^2 (pressure = force / area).
    lens_contact_area_m2: float = 40.0e-3 * 8.0e-3
    # Contact pressure at which a vein's height halves / an artery's height halves, Pa. Veins
    # (a few mmHg inside) collapse long before arteries (about 90 mmHg mean pressure).
    vein_half_collapse_Pa: float = 8.0e3
    artery_half_collapse_Pa: float = 400.0e3
    # Vessel wall (adventitia): thickness, m, echogenicity, and reflection coefficient of its
    # specular echo; walls are bright because of their collagen, not the blood's impedance.
    vessel_wall_thickness_m: float = 0.3e-3
    vessel_wall_echogenicity: float = 2.5
    vessel_wall_reflection: float = 0.08
    # Electronic noise floor before time-gain compensation, dB below muscle speckle.
    noise_floor_dB: float = 75.0
    # Air gap still coupled by gel between lens and skin, m; columns further off are black.
    coupling_gap_m: float = 0.3e-3
    # Where the mean speckle of muscle sits on the log scale, dB below white.
    speckle_level_dB: float = -28.0
    # Overall gain, dB, applied before log compression.
    gain_dB: float = 0.0


@dataclasses.dataclass
class SimulatorConfig:
    """The numerics of the B-mode simulator."""

    # Simulation grid per output pixel (lateral, axial): the speckle and PSF are computed this much
    # finer than the output image, then the envelope is averaged down.
    oversample: typing.List[int] = dataclasses.field(default_factory=lambda: [2, 2])
    # Elevation slices through the beam's thickness (odd), and their spacing, m.
    elevation_slices: int = 5
    elevation_slice_spacing_m: float = 0.3e-3
    # Depth bands of the depth-dependent lateral PSF.
    psf_depth_bands: int = 24
    # Frequencies sampled over the pulse spectrum for the beam profiles.
    psf_frequencies: int = 7
    # Threads for the image computations (OpenCV).
    threads: int = 2


@dataclasses.dataclass
class UltrasoundConfig:
    """Everything the ultrasound stage needs (see the module docstring)."""

    probe: ProbeConfig = dataclasses.field(default_factory=ProbeConfig)
    image: ImageConfig = dataclasses.field(default_factory=ImageConfig)
    tissue: TissueConfig = dataclasses.field(default_factory=TissueConfig)
    simulator: SimulatorConfig = dataclasses.field(default_factory=SimulatorConfig)
    # Label name of the vessel whose mask is written to masks/ (the scan's target).
    target_vessel: str = "radial_artery"


@dataclasses.dataclass
class FrameGrabberConfig:
    """Where the B-mode image sits in the grabbed video and how to read it."""

    # OpenCV VideoCapture device index (an Epiphan grabber is a UVC camera) or a file/stream URL.
    device: str = "0"
    # Region of the scanner's screen that holds the B-mode image: [x, y, width, height] in
    # video pixels; [] = the whole frame.
    crop_px: typing.List[int] = dataclasses.field(default_factory=list)
    # Output size (the frame folder's image), pixels.
    width_px: int = 256
    height_px: int = 256
    # Grab rate, frames/s (the paper records at 30 fps).
    frame_rate_Hz: float = 30.0
    # Delay from the image's acquisition to its arrival here, s: the pose recorded with a frame is
    # the probe's pose this long before it was grabbed.
    latency_s: float = 0.0


def LoadUltrasoundConfig(path) -> UltrasoundConfig:
    """Reads an UltrasoundConfig YAML file (None: the defaults); any problem is one DrakeUsError."""
    config = LoadConfigFile(UltrasoundConfig, path, what="ultrasound config")
    ValidateUltrasoundConfig(config)
    return config


def ValidateUltrasoundConfig(config: UltrasoundConfig) -> None:
    """Refuses settings that make no image, with one sentence."""
    p, im, s = config.probe, config.image, config.simulator
    positive = {
        "probe.num_elements": p.num_elements, "probe.pitch_m": p.pitch_m,
        "probe.centre_frequency_Hz": p.centre_frequency_Hz, "probe.fractional_bandwidth": p.fractional_bandwidth,
        "probe.elevation_aperture_m": p.elevation_aperture_m, "probe.elevation_focus_m": p.elevation_focus_m,
        "probe.transmit_focus_m": p.transmit_focus_m, "probe.speed_of_sound_m_s": p.speed_of_sound_m_s,
        "image.width_px": im.width_px, "image.height_px": im.height_px, "image.depth_m": im.depth_m,
        "image.dynamic_range_dB": im.dynamic_range_dB, "image.frame_rate_Hz": im.frame_rate_Hz,
        "simulator.elevation_slices": s.elevation_slices, "simulator.psf_depth_bands": s.psf_depth_bands,
        "simulator.psf_frequencies": s.psf_frequencies,
    }
    for name, value in positive.items():
        if not (isinstance(value, (int, float)) and math.isfinite(value) and value > 0):
            raise DrakeUsError(f"ultrasound config: {name} must be a positive number, got {value!r}.")
    if not 0 <= p.kerf_m < p.pitch_m:
        raise DrakeUsError("ultrasound config: probe.kerf_m must be >= 0 and below the pitch.")
    if p.receive_apodization not in ("none", "hann", "hamming"):
        raise DrakeUsError(f"ultrasound config: probe.receive_apodization must be none, hann or hamming, got "
                           f"{p.receive_apodization!r}.")
    if len(s.oversample) != 2 or any(int(v) != v or v < 1 for v in s.oversample):
        raise DrakeUsError("ultrasound config: simulator.oversample must be two positive integers.")
    if s.elevation_slices % 2 != 1:
        raise DrakeUsError("ultrasound config: simulator.elevation_slices must be odd.")
    from drake_us.atlas.anatomy.labels import LABEL_NAMES

    missing = [n for n in LABEL_NAMES if n not in config.tissue.tissues]
    if missing:
        raise DrakeUsError(f"ultrasound config: tissue.tissues lacks {', '.join(missing)}.")
    if config.target_vessel not in LABEL_NAMES:
        raise DrakeUsError(f"ultrasound config: unknown target_vessel {config.target_vessel!r}.")
