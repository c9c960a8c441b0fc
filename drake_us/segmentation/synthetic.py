"""Small synthetic B-mode sequences for tests: a dark artery with a bright rim moving in speckle.

Not a simulator (that is ``drake_us.imaging``): just enough structure (Rayleigh speckle, a bright
skin line, a dark disk with an echogenic wall, a second dark vessel as a distractor) to test the
networks, the flow, training and the systems quickly.
"""

from __future__ import annotations

import cv2
import numpy as np


def SyntheticSequence(num_frames: int, *, size_px: int = 256, seed: int = 0, radius_px: float = 12.0,
                      speed_px: float = 1.5, speckle_px: float = 1.5, gain: float = 1.0,
                      start_x_px: float | None = None, distractor: bool = True
                      ) -> tuple[np.ndarray, np.ndarray]:
    """frames (N, S, S) uint8 and masks (N, S, S) bool of the target artery.

    The artery drifts laterally (sinusoid of amplitude ~ size/6) and in depth; the speckle
    pattern is fixed to the tissue and moves with it (as under a sliding probe), plus new noise
    per frame.
    """
    rng = np.random.default_rng(seed)
    S = size_px
    big = S + 64
    # Tissue speckle: Rayleigh amplitude smoothed to a correlation length of ``speckle_px``.
    re = rng.standard_normal((big, big * 4)).astype(np.float32)
    im = rng.standard_normal((big, big * 4)).astype(np.float32)
    k = max(1, int(round(speckle_px * 3)) | 1)
    re = cv2.GaussianBlur(re, (k, k), speckle_px)
    im = cv2.GaussianBlur(im, (k, k), speckle_px)
    tissue = np.sqrt(re * re + im * im)
    tissue /= tissue.mean()
    yy, xx = np.mgrid[0:S, 0:S].astype(np.float32)
    x0 = S / 2 if start_x_px is None else start_x_px
    phase = rng.uniform(0, 2 * np.pi)
    frames = np.empty((num_frames, S, S), np.uint8)
    masks = np.empty((num_frames, S, S), bool)
    for t in range(num_frames):
        scroll = int(t * speed_px) % (big * 3)
        img = tissue[16:16 + S, scroll:scroll + S].copy() * 0.45
        cx = x0 + S / 6 * np.sin(phase + 0.02 * t * speed_px)
        cy = 0.45 * S + 0.05 * S * np.sin(phase * 0.7 + 0.013 * t * speed_px)
        r = np.hypot(xx - cx, yy - cy)
        rr = radius_px * (1 + 0.05 * np.sin(0.3 * t))
        inside = r < rr
        img[inside] *= 0.12
        img += 0.6 * np.exp(-((r - rr) ** 2) / 4.0) * (0.7 + 0.6 * rng.random((S, S), np.float32))
        if distractor:
            dx, dy = cx + 0.25 * S * (1 if cx < S / 2 else -1), cy + 0.12 * S
            rd = np.hypot((xx - dx) / 1.6, yy - dy)
            img[rd < radius_px * 0.8] *= 0.2
        img[:6] += 1.2
        img *= gain * (1 + 0.6 * yy / S)
        img += 0.05 * rng.standard_normal((S, S)).astype(np.float32)
        frames[t] = np.clip(255 * np.log1p(3 * np.maximum(img, 0)) / np.log1p(3 * 2.5), 0, 255).astype(np.uint8)
        masks[t] = inside
    return frames, masks


def WriteSyntheticFolder(out_dir, num_frames: int, *, seed: int = 0, **kwargs):
    """A frame folder (drake_us.imaging.frame_folder) of a synthetic sequence; returns its path."""
    from pydrake.math import RigidTransform

    from drake_us.imaging.frame_folder import FrameFolderWriter, ImageGeometry

    frames, masks = SyntheticSequence(num_frames, seed=seed, **kwargs)
    S = frames.shape[1]
    geometry = ImageGeometry(width_px=S, height_px=S, pixel_spacing_m=[38.4e-3 / S, 45e-3 / S])
    with FrameFolderWriter(out_dir, geometry, RigidTransform()) as w:
        for t in range(num_frames):
            w.Write(t / 30.0, RigidTransform([0.001 * t, 0.0, 0.0]), frames[t], mask=masks[t])
    return out_dir
