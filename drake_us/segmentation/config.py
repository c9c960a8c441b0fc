"""Every parameter of the segmentation stage, as dataclasses loadable from YAML.

``LoadSegmentationConfig(path)`` reads a YAML file through ``pydrake.common.yaml.yaml_load_typed``;
keys left out keep the defaults documented here. Example::

    network:
      features: [64, 128, 256, 512, 1024]   # the authors' wide configuration
      input_size_px: 256
    train:
      epochs: 2
      max_frames: 1000
    centering:
      sigma: 0.8
"""

# No `from __future__ import annotations`: yaml_load_typed needs real field types.

import dataclasses as dc
from pathlib import Path

from drake_us.errors import DrakeUsError


@dc.dataclass
class NetworkConfig:
    """Architecture of both networks (U-Net and OF-UNet share the encoder-decoder)."""

    # Channels of the encoder levels, finest first; the last one is the bottleneck. The authors'
    # code uses [64, 128, 256, 512, 1024]; the default is 8x narrower to run at > 30 frames/s on
    # two CPU cores (measured against the wide one in the README).
    features: list[int] = dc.field(default_factory=lambda: [8, 16, 32, 64, 128])
    # Channels m that an OF-A module encodes the features to before concatenating the mask map.
    attention_channels: int = 16
    # Groups of the GroupNorm in each conv block (clipped to divide the channel count).
    norm_groups: int = 8
    # Side of the square network input, px: frames are resampled to it and masks back to the
    # frame size (128 keeps the radial artery, about 15 px wide at 256, at about 8 px).
    input_size_px: int = 128
    # Dropout probability in the bottleneck block.
    dropout: float = 0.0


@dc.dataclass
class FlowConfig:
    """The optical flow between consecutive frames (OpenCV DIS)."""

    # "dis" (OpenCV DIS) or "zero" (no motion: the previous mask as is).
    method: str = "dis"
    # DIS preset: "ultrafast", "fast" or "medium".
    preset: str = "ultrafast"


@dc.dataclass
class TrainConfig:
    """Training schedule, perturbation of the previous mask and augmentation."""

    # Passes over the training frames.
    epochs: int = 6
    # Frames per optimiser step.
    batch_size: int = 16
    # Adam's initial learning rate (the paper's 1e-3).
    learning_rate: float = 1e-3
    # The learning rate is divided by ten when the loss changed by less than this ...
    plateau_delta: float = 1e-4
    # ... for this many successive steps (the paper: 1e-4 over ten steps).
    plateau_steps: int = 10
    # Floor of the learning rate.
    min_learning_rate: float = 1e-6
    # No decay before this many steps: the dice loss of a fresh network is flat near 1 at first,
    # which the plateau rule would take for convergence.
    plateau_warmup_steps: int = 150
    # At most this many training frames (0 = all); a random subset, fixed by the seed.
    max_frames: int = 0
    # Seed of torch, numpy and the frame order.
    seed: int = 0
    # torch threads (the shared 2-core machine).
    threads: int = 2
    # Probability that the previous mask is dropped (empty prior: the artery enters the view).
    prior_drop_prob: float = 0.15
    # Largest shift of the previous mask before it is warped, px at the network input.
    prior_shift_px: float = 6.0
    # Probability that the previous mask is eroded or dilated by 1..2 px.
    prior_morph_prob: float = 0.5
    # Probability that the previous mask is replaced by a disk at a random place (a lost track).
    prior_wrong_prob: float = 0.05
    # Probability of each image augmentation (applied alike to both frames of a pair).
    augment_prob: float = 0.5
    # Range of the gain factor on the grey values.
    gain_range: list[float] = dc.field(default_factory=lambda: [0.6, 1.4])
    # Range of the gamma exponent (changes the apparent dynamic range).
    gamma_range: list[float] = dc.field(default_factory=lambda: [0.6, 1.6])
    # B-mode grey is log-compressed (0 = the dynamic range below white, 255 = white), so another
    # scanner's dynamic range and dB gain are an affine map of it: the display re-compressed to
    # ratio r times the dynamic range (grey g -> 1 - (1 - g) / r, r < 1 darkens and stretches) ...
    # Off by default ([1, 1] and [0, 0], drawn only when on, so configs/subset.yaml and the tests
    # keep their random stream); configs/shipped.yaml, which trained the shipped weights, turns it
    # on ([0.75, 1.33] and [-0.15, 0.1]; README, Segmentation).
    dynamic_range_ratio_range: list[float] = dc.field(default_factory=lambda: [1.0, 1.0])
    # ... and a gain offset in fractions of the full grey scale (-0.15: -9 dB on 60 dB). The
    # multiplicative gain and the gamma above change contrast about black (a display's contrast and gamma).
    gain_offset_range: list[float] = dc.field(default_factory=lambda: [0.0, 0.0])
    # Largest Gaussian blur sigma, px at the network input.
    max_blur_px: float = 1.2
    # Largest standard deviation of additive Gaussian noise, grey levels of 255.
    max_noise: float = 12.0
    # Range of the displayed depth as a fraction of the frame (< 1 crops the bottom off).
    depth_range: list[float] = dc.field(default_factory=lambda: [0.75, 1.0])
    # Save a checkpoint every this many steps (and at every epoch's end).
    checkpoint_every: int = 200
    # Validation frames evaluated after each epoch (0 = none).
    val_frames: int = 300


@dc.dataclass
class CenteringConfig:
    """The image-feedback centering law (paper Sec. IV-D)."""

    # Decay sigma of the extrapolated correction per waypoint (0.5 < sigma < 1; 1 = no decay);
    # a waypoint is a frame. The request weighs the image's error by sigma^(image_latency_frames + 1).
    sigma: float = 0.8
    # How the paper's P'_{i+k} = P_{i+k} + dP_i sigma^k is applied each frame (centering.py):
    # "rebased" re-plans the remaining path from where the probe was when the frame was taken;
    # "cumulative" stacks every frame's profile on the last plan (the literal form: it overshoots
    # with the trajectory source's blend lag and keeps a bias at sigma < 1).
    rule: str = "rebased"
    # Where the probe was when the frame was taken: replay the trajectory source's ruckig blend
    # (true) or trust the request of that time as executed (false: the in-flight part of the
    # correction is counted again every frame).
    lag_compensation: bool = True
    # Frames between the image's acquisition and the update that reads its mask: 1 when the
    # segmenter reads the frame as it is acquired; 2 with a source that holds its frame in state
    # (drake_us.imaging.systems: the segmenter sees it one tick later, the centering one more).
    image_latency_frames: int = 2
    # Offsets of the artery from the image centre below this are not corrected (no dithering), m.
    dead_band_m: float = 0.0003
    # Frames in a row without the artery that stop the scan. The path is held meanwhile (the plan
    # runs within ~5 mm of the artery, and the plan's leash keeps other vessels from taking the
    # track), so the limit bounds the open-loop stretch: 30 frames = 1 s = 10 mm at the default
    # scan speed. (V5 at 120 deg, where the radial artery runs 0.9 mm under the skin near the
    # wrist, finishes with 30 and the scan's U-Net fallback; without the fallback it stops.)
    max_lost_frames: int = 30
    # Largest total lateral correction, m (beyond it the correction is clipped).
    max_correction_m: float = 0.015
    # A component must overlap (or lie within this distance of) the previous track to continue it, m.
    track_gate_m: float = 0.004
    # The tracked artery must lie within this of where the plan puts it (the image column of the
    # path without the correction), m: the registered path runs within ~5 mm of the artery, so a
    # blob farther off is another vessel (a superficial vein at the wrist's edge, the branch the
    # plan does not follow at the elbow) and neither starts nor continues the track.
    plan_leash_m: float = 0.008
    # The side of the image, in columns, on which the target lies where arteries compete for the
    # track (centering.TrackedComponentMask): -1 smaller columns, +1 larger, 0 no preference. The
    # scan starts on the brachial artery above its bifurcation; below it the radial artery (the
    # target) is the lateral branch, and with the station's probe (image +x along the probe's +x,
    # scan direction x beam: toward the medial side of an arm lying palm up, elbow to wrist) the
    # ulnar artery shows at larger columns (tests/segmentation: every volunteer). A probe turned
    # about its beam, or a scan from the wrist up, flips it.
    target_side: int = -1


@dc.dataclass
class SegmentationConfig:
    """The segmentation stage: networks, flow, training, centering."""

    network: NetworkConfig = dc.field(default_factory=NetworkConfig)
    flow: FlowConfig = dc.field(default_factory=FlowConfig)
    train: TrainConfig = dc.field(default_factory=TrainConfig)
    centering: CenteringConfig = dc.field(default_factory=CenteringConfig)


def LoadSegmentationConfig(path=None) -> SegmentationConfig:
    """The defaults, or ``path`` (YAML) over them; one error line when the file is wrong."""
    if path is None:
        return SegmentationConfig()
    from pydrake.common.yaml import yaml_load_typed

    path = Path(path)
    if not path.is_file():
        raise DrakeUsError(f"segmentation config not found: {path}")
    try:
        config = yaml_load_typed(schema=SegmentationConfig, filename=str(path),
                                 defaults=SegmentationConfig())
    except RuntimeError as e:
        raise DrakeUsError(f"{path} is not a valid segmentation config: {str(e).splitlines()[0]}") from None
    ValidateNetworkConfig(config.network)
    return config


def ValidateNetworkConfig(config: NetworkConfig) -> None:
    if len(config.features) < 2 or any(int(f) <= 0 for f in config.features):
        raise DrakeUsError(f"network.features must list >= 2 positive channel counts, got {config.features}.")
    levels = len(config.features) - 1
    if config.input_size_px <= 0 or config.input_size_px % (2 ** levels):
        raise DrakeUsError(f"network.input_size_px must be a positive multiple of {2 ** levels} "
                           f"for {levels + 1} levels, got {config.input_size_px}.")
