"""Optical flow between consecutive frames, behind a small interface, and the mask warp (Eq. 1).

The paper uses FlowNet2; its weights cannot be had here, so the default is OpenCV's DIS. Any
object with ``Calc(previous, current) -> (H, W, 2) float32`` plugs in (see :class:`OpticalFlow`).
The flow F maps the previous frame to the current one: the content at pixel p = (x, y) of the
previous frame is at p + F(p) in the current frame (F[..., 0] along columns x, F[..., 1] along rows y).
"""

from __future__ import annotations

from typing import Protocol

import cv2
import numpy as np

from drake_us.errors import DrakeUsError

_DIS_PRESETS = {"ultrafast": cv2.DISOPTICAL_FLOW_PRESET_ULTRAFAST,
                "fast": cv2.DISOPTICAL_FLOW_PRESET_FAST,
                "medium": cv2.DISOPTICAL_FLOW_PRESET_MEDIUM}


class OpticalFlow(Protocol):
    """What the segmenter needs of a flow method."""

    def Calc(self, previous: np.ndarray, current: np.ndarray) -> np.ndarray:
        """previous, current: (H, W) uint8 -> flow (H, W, 2) float32, pixels (dx, dy)."""


class DisFlow:
    """OpenCV's dense inverse search flow (Kroeger et al. 2016); about 0.5 ms at 256 x 256."""

    def __init__(self, preset: str = "ultrafast"):
        if preset not in _DIS_PRESETS:
            raise DrakeUsError(f"unknown DIS preset {preset!r}: choose one of {', '.join(_DIS_PRESETS)}.")
        self._dis = cv2.DISOpticalFlow_create(_DIS_PRESETS[preset])

    def Calc(self, previous: np.ndarray, current: np.ndarray) -> np.ndarray:
        return self._dis.calc(previous, current, None)


class ZeroFlow:
    """No motion: the previous mask is used where it was (an ablation and a test double)."""

    def Calc(self, previous: np.ndarray, current: np.ndarray) -> np.ndarray:
        return np.zeros((*current.shape[:2], 2), np.float32)


def MakeFlow(config) -> OpticalFlow:
    """The flow method a FlowConfig names."""
    if config.method == "dis":
        return DisFlow(config.preset)
    if config.method == "zero":
        return ZeroFlow()
    raise DrakeUsError(f"unknown flow method {config.method!r}: choose dis or zero.")


_CLOSE = np.ones((3, 3), np.uint8)


def WarpMask(mask: np.ndarray, flow: np.ndarray) -> np.ndarray:
    """Eq. (1): every foreground pixel p of ``mask`` goes to p + F(p).

    mask (H, W) bool or {0, 1}; flow (H, W, 2) pixels. Returns (H, W) float32 in {0, 1}. Forward
    splatting leaves pinholes where the flow stretches; a 3x3 closing fills them.
    """
    if mask.shape != flow.shape[:2]:
        raise DrakeUsError(f"mask {mask.shape} and flow {flow.shape} sizes differ.")
    ys, xs = np.nonzero(mask)
    out = np.zeros(mask.shape, np.uint8)
    if len(ys):
        f = flow[ys, xs]
        u = np.rint(xs + f[:, 0]).astype(np.int64)
        v = np.rint(ys + f[:, 1]).astype(np.int64)
        keep = (u >= 0) & (u < mask.shape[1]) & (v >= 0) & (v < mask.shape[0])
        out[v[keep], u[keep]] = 1
        out = cv2.morphologyEx(out, cv2.MORPH_CLOSE, _CLOSE)
    return out.astype(np.float32)
