"""``segment predict``: masks for every frame of a frame folder, in frame order."""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np

from drake_us.errors import DrakeUsError
from drake_us.imaging.frame_folder import FrameName, ReadGrey
from drake_us.segmentation.segmenter import Segmenter


def FramePaths(root) -> list[Path]:
    """The frames of a folder: ``root/frames/*.png`` (a frame folder), or ``root/*.png``. Only
    ``frames/`` is needed (no ``frames.csv``); names must sort in acquisition order."""
    root = Path(root)
    if not root.is_dir():
        raise DrakeUsError(f"frame folder not found: {root}")
    folder = root / "frames" if (root / "frames").is_dir() else root
    paths = sorted(folder.glob("*.png"))
    if not paths:
        raise DrakeUsError(f"the folder {folder} holds no PNG frames.")
    return paths


def PredictFolder(segmenter: Segmenter, frames_dir, out_dir) -> int:
    """Writes ``out_dir/masks/000000.png ...`` (0/255, each frame's size); returns the count.
    The sweep is tracked (``Segmenter.Sequence``): the OF-UNet's prior is the previous frame's
    tracked artery; each mask written is the network's whole output."""
    paths = FramePaths(frames_dir)
    masks_dir = Path(out_dir) / "masks"
    masks_dir.mkdir(parents=True, exist_ok=True)
    frames = (ReadGrey(path, "frame") for path in paths)
    for i, mask in enumerate(segmenter.Sequence(frames)):
        cv2.imwrite(str(masks_dir / FrameName(i)), mask.astype(np.uint8) * 255)
    return len(paths)
