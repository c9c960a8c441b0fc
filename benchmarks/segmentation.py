"""Benchmark of the segmentation stage: frames per second of flow + network at 256 x 256 on CPU.

    python benchmarks/segmentation.py [--frames DIR] [--num 300] [--threads 2] [--wide]

Prints one JSON line:

- ``frames_per_s``: flow (OpenCV DIS) + OF-UNet (the shipped weights, default width, run at its
  input size and resampled back) per 256 x 256 frame, the network feeding on its own previous
  output; frames already in memory.
- ``predict_frames_per_s``: ``segment predict`` end to end on a frame folder (PNG read,
  segmentation, PNG write), model loading excluded; ``predict_wall_s`` with loading.
- ``unet_frames_per_s``: the same loop with the U-Net; ``flow_ms`` and ``network_ms``: the parts.
- with ``--wide``: ``wide_frames_per_s`` of the authors' 64..1024-channel OF-UNet at 256 x 256
  (random weights; speed only).
Frames come from ``--frames`` (a frame folder) or a synthetic sequence. The machine is shared:
timings are noisy.
"""

from __future__ import annotations

import argparse
import json
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

import torch  # noqa: E402

from drake_us.segmentation.checkpoint import ShippedCheckpoint  # noqa: E402
from drake_us.segmentation.config import NetworkConfig  # noqa: E402
from drake_us.segmentation.flow import DisFlow  # noqa: E402
from drake_us.segmentation.networks import MakeNetwork  # noqa: E402
from drake_us.segmentation.predict import PredictFolder  # noqa: E402
from drake_us.segmentation.segmenter import Resample, Segmenter  # noqa: E402


def _Segmenter(model: str) -> Segmenter:
    path = ShippedCheckpoint(model)
    if path.is_file():
        return Segmenter.FromCheckpoint(path, model=model)
    network = NetworkConfig()
    return Segmenter(model, network, MakeNetwork(model, network))


def _Fps(seg: Segmenter, frames, repeat: int = 1) -> float:
    """Frames per second of the tracked sequence (flow, network and the choice of the artery
    that seeds the next prior), as ``segment predict`` and the scan run it."""
    seg.Sequence(frames[:5])
    start = time.perf_counter()
    for _ in range(repeat):
        seg.Sequence(frames)
    return repeat * len(frames) / (time.perf_counter() - start)


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--frames", help="a frame folder (default: a synthetic 256 x 256 sequence)")
    parser.add_argument("--num", type=int, default=300, help="frames to time")
    parser.add_argument("--threads", type=int, default=2)
    parser.add_argument("--wide", action="store_true", help="also time the authors' wide OF-UNet")
    args = parser.parse_args()
    torch.set_num_threads(args.threads)
    from drake_us.imaging.frame_folder import FrameFolderWriter, ImageGeometry, LoadFrameFolder
    from drake_us.segmentation.synthetic import SyntheticSequence

    if args.frames:
        folder = LoadFrameFolder(args.frames)
        frames = [folder.Frame(i) for i in range(min(args.num, len(folder)))]
    else:
        frames = list(SyntheticSequence(args.num, size_px=256, seed=0)[0])
    shape = frames[0].shape
    of = _Segmenter("ofunet")
    un = _Segmenter("unet")
    out = {"frame_shape": list(shape), "threads": args.threads, "network_input_px": of.size,
           "features": list(of.network.features), "weights": "shipped" if ShippedCheckpoint("ofunet").is_file() else "random"}
    out["frames_per_s"] = round(_Fps(of, frames), 1)
    out["unet_frames_per_s"] = round(_Fps(un, frames), 1)
    small = [Resample(f, of.size) for f in frames]
    dis = DisFlow()
    t = time.perf_counter()
    for a, b in zip(small[:-1], small[1:]):
        dis.Calc(a, b)
    out["flow_ms"] = round(1e3 * (time.perf_counter() - t) / (len(small) - 1), 3)
    image = torch.rand(1, 1, of.size, of.size)
    prior = torch.zeros(1, 1, of.size, of.size)
    with torch.inference_mode():
        for _ in range(3):
            of.net(image, prior)
        t = time.perf_counter()
        for _ in range(50):
            of.net(image, prior)
    out["network_ms"] = round(1e3 * (time.perf_counter() - t) / 50, 2)
    with tempfile.TemporaryDirectory() as tmp:
        geometry = ImageGeometry(width_px=shape[1], height_px=shape[0])
        from pydrake.math import RigidTransform

        with FrameFolderWriter(Path(tmp) / "f", geometry, RigidTransform()) as w:
            for i, f in enumerate(frames):
                w.Write(i / 30.0, RigidTransform(), f)
        t0 = time.perf_counter()
        seg = Segmenter.FromCheckpoint(ShippedCheckpoint("ofunet"), model="ofunet") \
            if ShippedCheckpoint("ofunet").is_file() else of
        t1 = time.perf_counter()
        n = PredictFolder(seg, Path(tmp) / "f", Path(tmp) / "o")
        t2 = time.perf_counter()
    out["predict_frames_per_s"] = round(n / (t2 - t1), 1)
    out["predict_wall_s"] = round(t2 - t0, 2)
    if args.wide:
        wide = NetworkConfig(features=[64, 128, 256, 512, 1024], input_size_px=256)
        seg = Segmenter("ofunet", wide, MakeNetwork("ofunet", wide))
        out["wide_frames_per_s"] = round(_Fps(seg, frames[:20]), 2)
    print(json.dumps(out))
    return 0


if __name__ == "__main__":
    sys.exit(main())
