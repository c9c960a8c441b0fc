"""``drake-us reconstruct``: 3-D vessel from a tracked frame folder, optionally against a truth.

    drake-us reconstruct --frames DIR [--masks DIR] [--truth radial.csv [--truth-pose X_BA.yaml]]
                         [--latency-s 0] [--config C.yaml] --out OUT

Outputs are described in :mod:`drake_us.reconstruction`.
"""

from __future__ import annotations

import dataclasses
import json


def Register(subparsers) -> None:
    p = subparsers.add_parser(
        "reconstruct", help="3-D vessel, radius per 5 mm sub-segment, and comparison with a truth",
        description="Compounds a frame folder's masks into a 0.1 mm voxel grid (pixel nearest-neighbour "
        "with gap filling, poses interpolated to each frame's time), extracts the lumen surface, "
        "its centerline and the area-equivalent radius along it, and compares them with a truth "
        "vessel. Writes vessel.ply, centerline.csv, subsegments.csv, volume.nii.gz, report.json, "
        "surface_error.png and radii.png into --out.")
    p.add_argument("--frames", required=True, help="frame folder (frames/, frames.csv, image.json, X_PI.yaml)")
    p.add_argument("--masks", help="folder of mask PNGs named as the frames (default: FRAMES/masks)")
    p.add_argument("--truth", help="truth vessel CSV x,y,z,radius (metres; robot base B unless --truth-pose)")
    p.add_argument("--truth-pose", help="calibration file X_BA.yaml mapping a truth in frame A to B")
    p.add_argument("--latency-s", type=float, default=None,
                   help="image-to-pose latency, s (a frame stamped t was acquired at t - latency); "
                   "overrides the config's latency_s")
    p.add_argument("--config", help="reconstruction config YAML (ReconstructionConfig)")
    p.add_argument("--out", required=True, help="output folder")
    p.set_defaults(func=_RunReconstruct)


def _RunReconstruct(args) -> int:
    from drake_us.reconstruction.config import LoadReconstructionConfig
    from drake_us.reconstruction.reconstruct import RunReconstruction

    config = LoadReconstructionConfig(args.config)
    if args.latency_s is not None:
        config = dataclasses.replace(config, latency_s=float(args.latency_s))
        config.Validate("--latency-s")
    report = RunReconstruction(args.frames, args.out, config=config, masks_dir=args.masks,
                               truth_path=args.truth, truth_pose_path=args.truth_pose)
    keys = ("radius_mean_mm", "radius_sd_mm", "length_mm", "frames_used", "radius_error_mean_mm",
            "radius_error_max_mm", "surface_within_0_4mm")
    print(json.dumps({k: round(report[k], 4) if isinstance(report[k], float) else report[k]
                      for k in keys if k in report}))
    return 0
