"""Training data: sweeps (frame folders) held in memory at the network's input size, pairs of
consecutive frames, the perturbed previous mask and the scanner-look augmentation.

A dataset folder (written by ``drake-us dataset``) holds one frame folder per sweep and a
``dataset.json``::

    {"sweeps": [{"name": "V1_s00", "volunteer": "V1", "look": "train"}, ...],
     "val_fraction": 0.1}

The last ``val_fraction`` of every sweep's frames is the validation part, the rest the training
part (consecutive frames stay together, so pairs never straddle the split). A folder without
``dataset.json`` is read as one sweep (if it is a frame folder) or as every frame folder below it.
"""

from __future__ import annotations

import dataclasses as dc
import json
from pathlib import Path

import cv2
import numpy as np
import torch

from drake_us.errors import DrakeUsError
from drake_us.imaging.frame_folder import LoadFrameFolder
from drake_us.segmentation.config import TrainConfig
from drake_us.segmentation.flow import OpticalFlow, WarpMask
from drake_us.segmentation.segmenter import Resample

DATASET_JSON = "dataset.json"


@dc.dataclass
class SweepEntry:
    name: str
    path: Path
    volunteer: str = ""
    look: str = "train"


def ListSweeps(root, *, volunteers=None, looks=None) -> list[SweepEntry]:
    """The sweeps of a dataset folder, optionally only those of some volunteers / looks."""
    root = Path(root)
    if not root.is_dir():
        raise DrakeUsError(f"dataset folder not found: {root}")
    if (root / DATASET_JSON).is_file():
        try:
            data = json.loads((root / DATASET_JSON).read_text())
            entries = [SweepEntry(s["name"], root / s["name"], s.get("volunteer", ""), s.get("look", "train"))
                       for s in data["sweeps"]]
        except (ValueError, KeyError, TypeError) as e:
            raise DrakeUsError(f"{root / DATASET_JSON} is malformed ({type(e).__name__}: {e}).") from None
    elif (root / "frames.csv").is_file():
        entries = [SweepEntry(root.name, root)]
    else:
        entries = [SweepEntry(p.parent.name, p.parent) for p in sorted(root.glob("*/frames.csv"))]
    if volunteers:
        entries = [e for e in entries if e.volunteer in volunteers]
    if looks:
        entries = [e for e in entries if e.look in looks]
    if not entries:
        what = f" of volunteers {' '.join(volunteers)}" if volunteers else ""
        raise DrakeUsError(f"the dataset folder {root} holds no sweeps{what}.")
    return entries


def ValFraction(root) -> float:
    path = Path(root) / DATASET_JSON
    if path.is_file():
        return float(json.loads(path.read_text()).get("val_fraction", 0.1))
    return 0.1


@dc.dataclass
class Sweep:
    """One sweep at the network's input size S: frames (N, S, S) uint8; masks (N, S, S) uint8, the
    area fraction of artery in each pixel times 255 (soft: the artery is only ~8 px wide at S =
    128, so the soft target keeps its boundary to sub-pixel precision)."""

    name: str
    frames: np.ndarray
    masks: np.ndarray


def LoadSweeps(entries: list[SweepEntry], size_px: int, *, part: str = "all", val_fraction: float = 0.1
               ) -> list[Sweep]:
    """Reads the sweeps (masks required); ``part`` is "train", "val" or "all"."""
    sweeps = []
    for e in entries:
        folder = LoadFrameFolder(e.path, require_masks=True)
        n = len(folder)
        if n == 0:
            raise DrakeUsError(f"the frame folder {e.path} holds no frames.")
        cut = n - int(round(val_fraction * n)) if part != "all" else n
        idx = range(0, cut) if part == "train" else range(cut, n) if part == "val" else range(n)
        if len(idx) < 2:
            continue
        frames = np.stack([Resample(folder.Frame(i), size_px) for i in idx])
        masks = np.stack([Resample(folder.Mask(i).astype(np.uint8) * 255, size_px) for i in idx])
        sweeps.append(Sweep(e.name, frames, masks))
    if not sweeps:
        raise DrakeUsError(f"no sweep has frames in the {part} part.")
    return sweeps


# --- perturbation of the previous mask and augmentation ----------------------------------------
_DISK = {r: cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (2 * r + 1, 2 * r + 1)) for r in (1, 2)}


def PerturbPrior(mask: np.ndarray, rng: np.random.Generator, config: TrainConfig) -> np.ndarray:
    """The previous mask as the tracker might have it: dropped, replaced, shifted, eroded or dilated.

    mask (S, S) {0, 1} uint8 -> (S, S) {0, 1} uint8. At run time the prior is the network's own previous
    output, so training on perfect previous masks would teach it to trust them too much.
    """
    S = mask.shape[0]
    if rng.random() < config.prior_drop_prob:
        return np.zeros_like(mask)
    if rng.random() < config.prior_wrong_prob:
        out = np.zeros_like(mask)
        cv2.circle(out, (int(rng.integers(0, S)), int(rng.integers(0, S))), int(rng.integers(3, 10)), 1, -1)
        return out
    out = mask
    if config.prior_shift_px > 0:
        dx, dy = rng.normal(0, config.prior_shift_px / 2, 2).clip(-config.prior_shift_px, config.prior_shift_px)
        M = np.float32([[1, 0, dx], [0, 1, dy]])
        out = cv2.warpAffine(out, M, (S, S), flags=cv2.INTER_NEAREST)
    if rng.random() < config.prior_morph_prob:
        k = _DISK[int(rng.integers(1, 3))]
        out = cv2.erode(out, k) if rng.random() < 0.5 else cv2.dilate(out, k)
    return out


def _Draw(rng: np.random.Generator, p: float, span, identity: float) -> float:
    lo, hi = span
    if lo == hi == identity:
        return identity
    return rng.uniform(lo, hi) if rng.random() < p else identity


def AugmentParams(rng: np.random.Generator, config: TrainConfig) -> dict:
    """One draw of the look augmentation, shared by both frames of a pair."""
    p = config.augment_prob
    return {
        "gain": rng.uniform(*config.gain_range) if rng.random() < p else 1.0,
        "gamma": rng.uniform(*config.gamma_range) if rng.random() < p else 1.0,
        "blur": rng.uniform(0.3, config.max_blur_px) if rng.random() < p else 0.0,
        "noise": rng.uniform(0, config.max_noise) if rng.random() < p else 0.0,
        "depth": rng.uniform(*config.depth_range) if rng.random() < p else 1.0,
        # Drawn only when enabled, so that a config without them keeps its random stream (the
        # shipped weights' training).
        "dynamic_range_ratio": _Draw(rng, p, config.dynamic_range_ratio_range, 1.0),
        "gain_offset": _Draw(rng, p, config.gain_offset_range, 0.0),
        "seed": int(rng.integers(1 << 31)),
    }


def Augment(image: np.ndarray, params: dict, *, is_mask: bool = False) -> np.ndarray:
    """(S, S) uint8 frame (or soft 0..255 mask: geometry only) under one augmentation draw."""
    S = image.shape[0]
    if params["depth"] < 1.0:
        # A shallower depth setting: the top part of the image stretched over the whole frame.
        rows = max(8, int(round(S * params["depth"])))
        image = cv2.resize(image[:rows], (S, S), interpolation=cv2.INTER_LINEAR)
    if is_mask:
        return image
    x = image.astype(np.float32) / 255.0
    r, offset = params["dynamic_range_ratio"], params["gain_offset"]
    if r != 1.0 or offset != 0.0:
        # Another dynamic range and dB gain: affine in the log-compressed grey, clipped to black.
        x = np.clip(1.0 - (1.0 - x) / r + offset, 0.0, 1.0)
    if params["gamma"] != 1.0:
        x = x ** params["gamma"]
    x *= params["gain"]
    if params["blur"] > 0:
        x = cv2.GaussianBlur(x, (0, 0), params["blur"])
    if params["noise"] > 0:
        x += np.random.default_rng(params["seed"]).normal(0, params["noise"] / 255.0, x.shape).astype(np.float32)
    return np.clip(x * 255.0, 0, 255).astype(np.uint8)


class PairSampler:
    """Training samples (image, prior, target) from consecutive frames of the sweeps.

    ``Batch(indices, rng)`` -> tensors image (B, 1, S, S) in [0, 1], prior (B, 1, S, S) the
    perturbed previous mask warped by the flow between the two augmented frames, target
    (B, 1, S, S). Sample k is frame t of a sweep with its predecessor t - stride (stride 1 or 2,
    a faster sweep); frame 0 of a sweep has an empty prior.
    """

    def __init__(self, sweeps: list[Sweep], flow: OpticalFlow, config: TrainConfig, *, augment: bool = True,
                 perturb: bool = True):
        self.sweeps = sweeps
        self.flow = flow
        self.config = config
        self.augment = augment
        self.perturb = perturb
        self.index = np.array([(j, t) for j, s in enumerate(sweeps) for t in range(len(s.frames))])

    def __len__(self) -> int:
        return len(self.index)

    def Sample(self, k: int, rng: np.random.Generator):
        j, t = self.index[k]
        s = self.sweeps[j]
        params = AugmentParams(rng, self.config) if self.augment else None
        cur = s.frames[t]
        target = s.masks[t]  # soft, 0..255
        if params is not None:
            cur, target = Augment(cur, params), Augment(target, params, is_mask=True)
        stride = 1 if rng.random() < 0.7 else 2
        if t - stride < 0:
            prior = np.zeros(cur.shape, np.float32)
        else:
            prev, prev_mask = s.frames[t - stride], s.masks[t - stride]
            if params is not None:
                prev, prev_mask = Augment(prev, params), Augment(prev_mask, params, is_mask=True)
            prev_mask = (prev_mask > 127).astype(np.uint8)
            if self.perturb:
                prev_mask = PerturbPrior(prev_mask, rng, self.config)
            prior = WarpMask(prev_mask, self.flow.Calc(prev, cur)) if prev_mask.any() else np.zeros(cur.shape, np.float32)
        return cur, prior, target

    def Batch(self, indices, rng: np.random.Generator):
        images, priors, targets = zip(*(self.Sample(int(k), rng) for k in indices))
        image = torch.from_numpy(np.stack(images)).float().div_(255.0)[:, None]
        prior = torch.from_numpy(np.stack(priors))[:, None]
        target = torch.from_numpy(np.stack(targets).astype(np.float32) / 255.0)[:, None]
        return image, prior, target
