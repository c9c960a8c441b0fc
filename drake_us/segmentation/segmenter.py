"""Frame-by-frame artery segmentation and tracking: the functional core of prediction, of the
evaluation and of the ArterySegmenter system.

:meth:`Segmenter.Step` takes one frame and the previous :class:`TrackState` and returns the mask
and the next state; the OF-UNet's attention feeds on the previous mask (warped by the flow,
Eq. 1), the U-Net ignores it. The network runs at ``input_size_px`` and its probabilities are
resampled back to the frame's size. :func:`TrackFrame` adds the choice of the tracked artery
among the mask's blobs, re-seeds the OF-UNet's prior with that artery alone, and takes a second
look with a single-frame network where the tracking network lost it; :meth:`Segmenter.Sequence`
and :func:`TrackSequence` run it over a sweep.
"""

from __future__ import annotations

import dataclasses as dc
import math
from typing import NamedTuple

import cv2
import numpy as np
import torch

from drake_us.errors import DrakeUsError
from drake_us.segmentation.centering import TrackedComponentMask, TrackRules  # noqa: F401 (re-exported)
from drake_us.segmentation.config import CenteringConfig, FlowConfig, NetworkConfig
from drake_us.segmentation.flow import MakeFlow, OpticalFlow, WarpMask
from drake_us.segmentation.networks import OFUNet, UNet


@dc.dataclass
class TrackState:
    """What carries over from one frame to the next (at the network's input size S)."""

    frame: np.ndarray | None = None  # (S, S) uint8, the previous frame resampled
    mask: np.ndarray | None = None   # (S, S) bool, the previous mask (TrackFrame: the artery's)
    # Frames in a row in which another artery on the target's side challenged the track (TrackFrame).
    challenged: int = 0


class TrackedFrame(NamedTuple):
    """One frame of :func:`TrackFrame`: the network's whole ``mask`` (H, W) bool, the next
    ``state``, the tracked artery's ``centroid_uv`` (2,) px (None: not found) and its
    component ``artery`` (H, W) bool (None: not found)."""

    mask: np.ndarray
    state: TrackState
    centroid_uv: np.ndarray | None
    artery: np.ndarray | None


def CheckFrame(frame) -> np.ndarray:
    """A frame must be (H, W) uint8 grey; raises DrakeUsError otherwise."""
    if not isinstance(frame, np.ndarray):
        raise DrakeUsError(f"a frame must be a numpy array, got {type(frame).__name__}.")
    if frame.dtype != np.uint8:
        raise DrakeUsError(f"a frame must be 8-bit (uint8), got {frame.dtype}.")
    if frame.ndim != 2:
        raise DrakeUsError(f"a frame must have one channel (H, W), got shape {frame.shape}.")
    if min(frame.shape) < 8:
        raise DrakeUsError(f"a frame must be at least 8 x 8 pixels, got {frame.shape}.")
    return frame


def Resample(frame: np.ndarray, size_px: int) -> np.ndarray:
    """(H, W) uint8 -> (S, S) uint8 (area averaging when shrinking)."""
    if frame.shape == (size_px, size_px):
        return frame
    shrink = frame.shape[0] >= size_px and frame.shape[1] >= size_px
    return cv2.resize(frame, (size_px, size_px), interpolation=cv2.INTER_AREA if shrink else cv2.INTER_LINEAR)


class Segmenter:
    """A trained network with its flow; :meth:`Step` segments one frame.

    ``threads``: torch threads used by the network (None leaves torch's setting).
    """

    def __init__(self, model: str, network: NetworkConfig, net: UNet, *, flow: OpticalFlow | None = None,
                 flow_config: FlowConfig | None = None, threshold: float = 0.5):
        self.model = model
        self.network = network
        self.net = net.eval()
        self.uses_prior = isinstance(net, OFUNet)
        self.flow = flow if flow is not None else MakeFlow(flow_config or FlowConfig())
        self.threshold = threshold
        self.size = int(network.input_size_px)

    @classmethod
    def FromCheckpoint(cls, path, *, model: str | None = None, **kwargs) -> "Segmenter":
        from drake_us.segmentation.checkpoint import LoadNetwork

        name, network, net = LoadNetwork(path, model=model)
        return cls(name, network, net, **kwargs)

    def Prior(self, small: np.ndarray, state: TrackState) -> np.ndarray:
        """The previous mask moved to this frame, (S, S) float32 (zeros without a previous frame)."""
        if state.frame is None or state.mask is None or not state.mask.any():
            return np.zeros((self.size, self.size), np.float32)
        return WarpMask(state.mask, self.flow.Calc(state.frame, small))

    def Step(self, frame: np.ndarray, state: TrackState | None = None) -> tuple[np.ndarray, TrackState]:
        """frame (H, W) uint8 -> (mask (H, W) bool at the frame's size, next TrackState)."""
        frame = CheckFrame(frame)
        state = state or TrackState()
        small = Resample(frame, self.size)
        image = torch.from_numpy(small).float().div_(255.0)[None, None]
        prior = None
        if self.uses_prior:
            prior = torch.from_numpy(self.Prior(small, state))[None, None]
        with torch.inference_mode():
            prob = torch.sigmoid(self.net(image, prior))[0, 0].numpy()
        small_mask = prob > self.threshold
        if frame.shape != prob.shape:
            prob = cv2.resize(prob, (frame.shape[1], frame.shape[0]), interpolation=cv2.INTER_LINEAR)
        return prob > self.threshold, TrackState(frame=small, mask=small_mask)

    def Sequence(self, frames, rules: "TrackRules | None" = None) -> list[np.ndarray]:
        """Masks (H, W) bool of an iterable of frames, in order, tracked as
        :func:`TrackSequence` does (the OF-UNet's prior is the tracked artery)."""
        return [t.mask for t in TrackSequence(self, frames, rules)]


def TrackFrame(segmenter: Segmenter, frame: np.ndarray, track: TrackState | None, previous_uv, *,
               expected_u: float = math.nan, expected_slope: float = 0.0,
               rules: TrackRules = TrackRules(), fallback: Segmenter | None = None) -> TrackedFrame:
    """One frame of tracking (:class:`TrackedFrame`).

    ``previous_uv``: the track's centroid in the previous frame, px (NaN: none); ``expected_u``:
    the column where the plan puts the artery, px (NaN: no plan), at the probe face, and
    ``expected_slope`` how it moves per row down the image (a pose turned within its image plane:
    centering.TrackedComponentMask). The next frame's prior is the
    tracked artery's component alone (none when it was not found), not the network's whole
    output: a false blob that the OF-UNet's prior carried forward lived on for several frames
    (earlier weights, hard test sweeps of V5: dice 0.745 +- 0.140 fed the whole output, 0.859 +-
    0.085 fed the artery, the U-Net 0.819 +- 0.117). ``fallback``: a single-frame network that
    looks again where the tracking network's mask holds no tracked artery (once the OF-UNet has
    lost the artery its attention stays on what it still sees). The fallback's find counts only
    where a new track would start on it too (TrackedComponentMask without a track): where the
    OF-UNet let go of a small blob of the other branch, the fallback that simply continued the
    track kept it on that branch while the artery lay beside it (V1 at 140 deg, path moved
    4 mm). What the fallback finds is then the output.

    With ``rules.target_side`` set, a running track is handed over to the blob a new track would
    start on (the one farthest toward that side among those of comparable size within the leash)
    once it has lain on the target's side of the tracked one, by more than half the gate, for
    ``rules.challenge_frames`` frames in a row. The scan starts on the brachial artery, which the
    network marks though it is not the target, and the radial artery leaves it as a new blob 5 mm
    to the lateral side while the brachial runs on into the ulnar (V1 at 140 deg, path moved
    4 mm: the track stayed on the ulnar for 0.6 s with the earlier weights; weights trained as
    the shipped ones, which mark the ulnar more often, kept it there for 3 s, until it left the
    plan's leash).
    """
    mask, nxt = segmenter.Step(frame, track)
    where = dict(expected_u=expected_u, expected_slope=expected_slope, leash_px=rules.leash_px,
                 target_side=rules.target_side)
    found = TrackedComponentMask(mask, previous_uv, rules.gate_px, **where)
    challenged = 0
    if found is not None and rules.target_side and math.isfinite(previous_uv[0]):
        # The blob a new track would start on, if it lies on the target's side of the tracked one:
        # after ``rules.challenge_frames`` such frames in a row it takes the track over.
        rival = TrackedComponentMask(mask, (math.nan, math.nan), rules.gate_px, **where)
        if rival is not None and rules.target_side * (rival[1][0] - found[1][0]) > rules.gate_px / 2:
            challenged = (track.challenged if track is not None else 0) + 1
            if challenged >= rules.challenge_frames:
                found, challenged = rival, 0
    if found is None and fallback is not None:
        mask_fb, _ = fallback.Step(frame, None)
        found = TrackedComponentMask(mask_fb, previous_uv, rules.gate_px, **where)
        if found is not None:
            fresh = TrackedComponentMask(mask_fb, (math.nan, math.nan), rules.gate_px, **where)
            if fresh is None or not np.array_equal(fresh[1], found[1]):
                found = None
        if found is not None:
            mask = mask_fb
    nxt = dc.replace(nxt, challenged=challenged)
    if nxt.mask is not None:
        size = nxt.mask.shape
        nxt = dc.replace(nxt, mask=np.zeros(size, bool) if found is None else cv2.resize(
            found[0].astype(np.uint8), (size[1], size[0]), interpolation=cv2.INTER_NEAREST) > 0)
    if found is None:
        return TrackedFrame(mask, nxt, None, None)
    return TrackedFrame(mask, nxt, np.asarray(found[1], float), found[0])


def SweepRules(pixel_spacing_x_m: float) -> TrackRules:
    """The scan's tracking rules (the default CenteringConfig's gate and target side) for a
    recorded sweep whose columns are ``pixel_spacing_x_m`` apart, m."""
    return TrackRules.FromConfig(CenteringConfig(), pixel_spacing_x_m)


def TrackSequence(segmenter: Segmenter, frames, rules: TrackRules | None = None, *,
                  forget_after_frames: int = 15):
    """Yields :class:`TrackedFrame` for an iterable of frames in order, each feeding the next.
    A recorded sweep has no plan: the largest blob starts the track, and a frame without the
    artery keeps its last centroid, so the track resumes where it was (the scan instead drops it
    and restarts within the plan's leash). After ``forget_after_frames`` such frames in a row
    (0.5 s at 30 frames/s) the track is dropped and the largest blob starts a new one: a track
    begun on a false blob that then vanished was otherwise never resumed, and the OF-UNet ran
    without its prior for the rest of the sweep (V5, ``washed`` look: every frame after the
    first). ``rules``: default :class:`TrackRules`' gate."""
    rules = rules or TrackRules()
    state, uv, lost = TrackState(), (math.nan, math.nan), 0
    for frame in frames:
        tracked = TrackFrame(segmenter, frame, state, uv, rules=rules)
        state = tracked.state
        if tracked.centroid_uv is not None:
            uv, lost = tuple(tracked.centroid_uv), 0
        else:
            lost += 1
            if lost >= forget_after_frames:
                uv = (math.nan, math.nan)
        yield tracked
