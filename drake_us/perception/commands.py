"""``drake-us extract-arm``: one depth frame + joint pixels -> forearm/upper-arm masks, clouds."""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import cv2
import numpy as np

from drake_us.errors import DrakeUsError


def Register(subparsers) -> None:
    p = subparsers.add_parser(
        "extract-arm",
        help="find the forearm and upper-arm surface in a depth image (paper section IV-B)",
        description="Writes DIR/forearm_mask.png, DIR/upperarm_mask.png (8-bit, 255 = arm) and "
                    "DIR/forearm.ply, DIR/upperarm.ply (camera frame, metres, with normals).")
    p.add_argument("--depth", required=True, type=Path,
                   help="16-bit PNG depth in millimetres, 0 = invalid")
    p.add_argument("--intrinsics", required=True, type=Path,
                   help="intrinsics.json with fx, fy, cx, cy, width, height")
    src = p.add_mutually_exclusive_group(required=True)
    src.add_argument("--joints", type=Path,
                     help='joints_px.json: {"shoulder": [u, v], "elbow": [u, v], "wrist": [u, v]}')
    src.add_argument("--color", type=Path,
                     help="colour image aligned to depth; runs the configured detector")
    p.add_argument("--config", type=Path,
                   help="perception YAML (extraction, cloud, detector; see "
                        "drake_us/perception/config.py); the flags below override it")
    p.add_argument("--detector", choices=("openpose", "medial-axis"),
                   help="detector for --color (default: the config's, medial-axis)")
    p.add_argument("--openpose-prototxt", type=Path, help="OpenPose pose_deploy .prototxt")
    p.add_argument("--openpose-model", type=Path, help="OpenPose .caffemodel")
    p.add_argument("--mode", choices=("robust", "cluttered", "paper"),
                   help="robust (default): feature on height above the fitted table; "
                        "cluttered: robust, and a towel under the arm, a sleeve's hem, the "
                        "elbow split in 3D; paper: raw depth")
    p.add_argument("--voxel-size", type=float, help="cloud voxel size, metres (default 0.003)")
    p.add_argument("--out", required=True, type=Path, help="output folder")
    p.set_defaults(func=_Run)


def _Run(args: argparse.Namespace) -> int:
    from drake_us.perception.camera import LoadIntrinsics, ReadColor, ReadDepthPng
    from drake_us.perception.clouds import MaskCloud, WritePly
    from drake_us.perception.config import LoadPerceptionConfig, MakeDetector
    from drake_us.perception.extraction import ExtractArm
    from drake_us.perception.keypoints import LoadJointsJson

    config = LoadPerceptionConfig(args.config)
    if args.mode is not None:
        config.extraction.mode = args.mode
    if args.voxel_size is not None:
        config.cloud.voxel_size_m = args.voxel_size
    if args.detector is not None:
        config.detector.kind = args.detector
    if args.openpose_prototxt is not None:
        config.detector.openpose_prototxt = str(args.openpose_prototxt)
    if args.openpose_model is not None:
        config.detector.openpose_model = str(args.openpose_model)
    intrinsics = LoadIntrinsics(args.intrinsics)
    depth = ReadDepthPng(args.depth)
    intrinsics.CheckImage(depth, f"depth image {args.depth}")
    if not np.isfinite(depth).any():
        raise DrakeUsError(f"The depth image {args.depth} has no valid pixel.")
    if args.joints is not None:
        keypoints = LoadJointsJson(args.joints)
    else:
        color = ReadColor(args.color)
        intrinsics.CheckImage(color, f"colour image {args.color}")
        keypoints = MakeDetector(config.detector, intrinsics)(color, depth)
    joints = keypoints.Require(config.detector.min_confidence if args.joints is None else 0.0)
    result = ExtractArm(depth, intrinsics, joints, config.extraction)
    try:
        args.out.mkdir(parents=True, exist_ok=True)
    except OSError as e:
        raise DrakeUsError(f"Cannot create the output folder {args.out}: {e.strerror}.") from None
    summary = {"mode": config.extraction.mode,
               "joints_px": {n: [float(v) for v in p] for n, p in joints.items()}}
    for name, mask in (("forearm", result.forearm_mask), ("upperarm", result.upperarm_mask)):
        cv2.imwrite(str(args.out / f"{name}_mask.png"), mask.astype(np.uint8) * 255)
        cloud = MaskCloud(depth, intrinsics, mask, config.cloud)
        WritePly(args.out / f"{name}.ply", cloud.p_C, cloud.n_C)
        summary[name] = {"mask_pixels": int(mask.sum()), "cloud_points": len(cloud.p_C)}
    print(json.dumps(summary))
    return 0
