"""``drake-us dataset`` and ``drake-us segment train|eval|predict``.

    drake-us dataset --volunteers V1 V2 V3 V4 --sweeps 5 --elbow-sweeps 2 --out D [--frames 300] [--look train]
    drake-us dataset --volunteers V5 V6 --sweeps 1 --frames 250 --hard --out T   (the hard test profile)
    drake-us segment train --data D --model ofunet|unet --out CKPT [--config C.yaml] [--resume]
    drake-us segment eval --data T --volunteers V5 V6 [--out DIR] [--ofunet CKPT] [--unet CKPT]
    drake-us segment predict --frames DIR [--model ofunet|unet] [--checkpoint C] --out OUT

Frame folders are ``drake_us/imaging/frame_folder.py``'s format; dataset folders are described in
``drake_us/segmentation/data.py``; checkpoints in ``drake_us/segmentation/checkpoint.py``.
Without ``--checkpoint`` the weights shipped in the package are used.
"""

from __future__ import annotations

import json
import logging
from pathlib import Path

from drake_us.errors import DrakeUsError

_log = logging.getLogger(__name__)


def Register(subparsers) -> None:
    d = subparsers.add_parser(
        "dataset", help="simulate free-hand-like B-mode sweeps (frames + artery masks) for training/testing",
        description="Sweeps from the elbow to the wrist along each volunteer's radial artery with jitter "
        "in lateral offset, tilt, speed and force, through the B-mode simulator; one frame folder per "
        "sweep and a dataset.json (the last 10%% of each sweep is the validation part).")
    d.add_argument("--volunteers", nargs="+", required=True, help="volunteer ids, e.g. V1 V2 V3 V4")
    d.add_argument("--sweeps", type=int, default=5, help="sweeps per volunteer (default 5)")
    d.add_argument("--frames", type=int, default=300, help="frames per sweep (default 300)")
    d.add_argument("--look", default="train",
                   help="scanner look: train (randomised per sweep), or a held-out variation: "
                   "probe7, probe12, lowgain, washed, hard (default train)")
    d.add_argument("--hard", action="store_true",
                   help="the test profile as hard as real scans (= --look hard): low gain, heavy speckle and "
                   "noise, out-of-plane drift, a lifted probe edge, fast compression changes (dataset.py)")
    d.add_argument("--elbow-sweeps", type=int, default=0,
                   help="more sweeps per volunteer that start 5-15 mm above the bifurcation, over the brachial "
                   "artery, where the ulnar artery branches off (default 0; the shipped weights: 2)")
    d.add_argument("--elbow-frames", type=int, default=150, help="frames per elbow sweep (default 150)")
    d.add_argument("--seed", type=int, default=0, help="seed of the sweep jitter and looks")
    d.add_argument("--out", required=True, help="dataset folder to write")
    d.set_defaults(func=_RunDataset)

    s = subparsers.add_parser("segment", help="train, evaluate or run the artery segmentation networks",
                              description="U-Net and the paper's OF-UNet for the target artery.")
    sub = s.add_subparsers(dest="segment_command", metavar="ACTION")
    sub.required = True
    t = sub.add_parser("train", help="train a network on a dataset folder",
                       description="Dice loss, Adam 1e-3 divided by ten on a loss plateau, checkpoints "
                       "(resume with --resume), a loss-curve PNG next to the checkpoint.")
    t.add_argument("--data", required=True, help="dataset folder (drake-us dataset)")
    t.add_argument("--model", choices=("ofunet", "unet"), default="ofunet")
    t.add_argument("--out", required=True, help="checkpoint file to write (.pt)")
    t.add_argument("--config", help="segmentation config YAML (SegmentationConfig)")
    t.add_argument("--epochs", type=int, help="override train.epochs")
    t.add_argument("--max-frames", type=int, help="override train.max_frames (0 = all)")
    t.add_argument("--resume", action="store_true", help="continue from --out if it exists")
    t.add_argument("--no-progress", action="store_true", help="no tqdm bar")
    t.set_defaults(func=_RunTrain)

    e = sub.add_parser("eval", help="Table I on unseen volunteers (Markdown, JSON, contour PNG)")
    e.add_argument("--data", required=True, help="dataset folder with the test volunteers' sweeps")
    e.add_argument("--volunteers", nargs="+", required=True, help="e.g. V5 V6")
    e.add_argument("--ofunet", help="OF-UNet checkpoint (default: shipped)")
    e.add_argument("--unet", help="U-Net checkpoint (default: shipped)")
    e.add_argument("--models", nargs="+", choices=("ofunet", "unet"), default=["unet", "ofunet"])
    e.add_argument("--looks", nargs="+", help="one row per volunteer and look (e.g. probe7 lowgain hard)")
    e.add_argument("--out", default="out/segment_eval", help="folder for table1.md/json, contours.png")
    e.set_defaults(func=_RunEval)

    p = sub.add_parser("predict", help="masks for every frame of a frame folder")
    p.add_argument("--frames", required=True, help="frame folder (frames/*.png is enough) or a folder of PNGs")
    p.add_argument("--model", choices=("ofunet", "unet"), default="ofunet")
    p.add_argument("--checkpoint", help="checkpoint (default: the shipped weights of --model)")
    p.add_argument("--out", required=True, help="output folder: OUT/masks/000000.png ...")
    p.add_argument("--whole-mask", action="store_true",
                   help="write the network's whole output, not only the tracked artery")
    p.set_defaults(func=_RunPredict)


def _Segmenter(model: str, checkpoint):
    from drake_us.segmentation.checkpoint import ShippedCheckpoint
    from drake_us.segmentation.segmenter import Segmenter

    path = Path(checkpoint) if checkpoint else ShippedCheckpoint(model)
    return Segmenter.FromCheckpoint(path, model=model)


def _RunDataset(args) -> int:
    from drake_us.segmentation.dataset import BuildDataset

    if min(args.sweeps, args.elbow_sweeps) < 0 or args.sweeps + args.elbow_sweeps < 1 or min(
            args.frames, args.elbow_frames) < 2:
        raise DrakeUsError("--sweeps and --elbow-sweeps must be >= 0 with at least one sweep in all, and --frames "
                           "and --elbow-frames >= 2.")
    if args.hard and args.look not in ("train", "hard"):
        raise DrakeUsError(f"--hard is the look 'hard'; it cannot be combined with --look {args.look}.")
    look = "hard" if args.hard else args.look
    summary = BuildDataset(args.out, args.volunteers, sweeps=args.sweeps, frames=args.frames, look=look,
                           seed=args.seed, elbow_sweeps=args.elbow_sweeps, elbow_frames=args.elbow_frames)
    print(json.dumps(summary))
    return 0


def _RunTrain(args) -> int:
    import torch

    from drake_us.segmentation.config import LoadSegmentationConfig
    from drake_us.segmentation.train import Train

    config = LoadSegmentationConfig(args.config)
    if args.epochs is not None:
        config.train.epochs = args.epochs
    if args.max_frames is not None:
        config.train.max_frames = args.max_frames
    torch.set_num_threads(max(1, config.train.threads))
    r = Train(args.data, args.model, args.out, config, resume=args.resume, progress=not args.no_progress)
    print(json.dumps({"checkpoint": str(r.checkpoint), "loss_png": str(r.loss_png), "steps": r.steps,
                      "epochs": r.epochs, "wall_s": round(r.wall_s, 1), "val_dice": [round(d, 4) for d in r.val_dice]}))
    return 0


def _RunEval(args) -> int:
    from drake_us.segmentation.evaluate import ContourFigure, EvaluateDataset, TableMarkdown, WriteEvaluation

    checkpoints = {"ofunet": args.ofunet, "unet": args.unet}
    segmenters = {m: _Segmenter(m, checkpoints[m]) for m in args.models}
    table = EvaluateDataset(args.data, args.volunteers, segmenters, looks=args.looks)
    md, js = WriteEvaluation(args.out, table)
    ContourFigure(Path(args.out) / "contours.png", args.data, args.volunteers, segmenters, looks=args.looks)
    print(TableMarkdown(table), end="")
    _log.info("wrote %s, %s", md, js)
    return 0


def _RunPredict(args) -> int:
    from drake_us.segmentation.predict import PredictFolder

    n = PredictFolder(_Segmenter(args.model, args.checkpoint), args.frames, args.out, whole_mask=args.whole_mask)
    print(json.dumps({"frames": n, "masks": str(Path(args.out) / "masks")}))
    return 0
