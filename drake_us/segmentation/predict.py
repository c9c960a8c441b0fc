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


def PredictFolder(segmenter: Segmenter, frames_dir, out_dir, *, whole_mask: bool = False) -> int:
    """Writes ``out_dir/masks/000000.png ...`` (0/255, each frame's size); returns the count.
    The sweep is tracked (``segmenter.TrackSequence``): the OF-UNet's prior is the previous
    frame's tracked artery. Each mask written is the tracked artery alone (empty where none was
    tracked), as the scan records it and the reconstruction reads it: where another artery is in
    view (the ulnar beside the radial below the bifurcation) the networks mark it too. With
    ``whole_mask`` it is the network's whole output."""
    from drake_us.imaging.frame_folder import ReadImageJson
    from drake_us.segmentation.segmenter import SweepRules, TrackSequence

    paths = FramePaths(frames_dir)
    rules = None
    if (Path(frames_dir) / "image.json").is_file():
        # A frame folder: the scan's rules at its pixel size (4 mm gate, the target's side).
        rules = SweepRules(ReadImageJson(Path(frames_dir) / "image.json").pixel_spacing_m[0])
    masks_dir = Path(out_dir) / "masks"
    masks_dir.mkdir(parents=True, exist_ok=True)
    frames = (ReadGrey(path, "frame") for path in paths)
    for i, t in enumerate(TrackSequence(segmenter, frames, rules)):
        mask = t.mask if whole_mask else (t.artery if t.artery is not None else np.zeros(t.mask.shape, bool))
        cv2.imwrite(str(masks_dir / FrameName(i)), mask.astype(np.uint8) * 255)
    return len(paths)
