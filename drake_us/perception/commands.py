"""``drake-us extract-arm``: one RGB-D frame + joint pixels -> forearm/upper-arm masks and clouds."""

from __future__ import annotations

import argparse
import json
import logging
from pathlib import Path

import cv2
import numpy as np

from drake_us.errors import DrakeUsError

_log = logging.getLogger(__name__)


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
    p.add_argument("--detector", choices=("openpose", "medial-axis"), default="medial-axis",
                   help="detector for --color: OpenPose (needs --openpose-*) or the detector-free "
                        "medial-axis fallback (default)")
    p.add_argument("--openpose-prototxt", type=Path, help="OpenPose pose_deploy .prototxt")
    p.add_argument("--openpose-model", type=Path, help="OpenPose .caffemodel")
    p.add_argument("--openpose-kind", choices=("COCO", "BODY_25"), default="COCO")
    p.add_argument("--side", choices=("left", "right"), default="left", help="which arm")
    p.add_argument("--mode", choices=("robust", "paper"), default="robust",
                   help="robust: feature on height above the fitted table; paper: raw depth")
    p.add_argument("--voxel-size", type=float, default=0.003, help="cloud voxel size, metres")
    p.add_argument("--out", required=True, type=Path, help="output folder")
    p.set_defaults(func=_Run)


def _Run(args: argparse.Namespace) -> int:
    from drake_us.perception.camera import LoadIntrinsics, ReadColor, ReadDepthPng
    from drake_us.perception.clouds import CloudConfig, MaskCloud, WritePly
    from drake_us.perception.extraction import ArmExtractionConfig, ExtractArm
    from drake_us.perception.keypoints import (
        LoadJointsJson, MedialAxisKeypoints, OpenPoseDetector)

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
        if args.detector == "openpose":
            if args.openpose_prototxt is None or args.openpose_model is None:
                raise DrakeUsError("--detector openpose needs --openpose-prototxt and "
                                   "--openpose-model.")
            keypoints = OpenPoseDetector(args.openpose_prototxt, args.openpose_model,
                                         model=args.openpose_kind, side=args.side).Detect(color)
        else:
            keypoints = MedialAxisKeypoints(intrinsics).Detect(depth)
    joints = keypoints.Require()
    result = ExtractArm(depth, intrinsics, joints, ArmExtractionConfig(mode=args.mode))
    cloud_config = CloudConfig(voxel_size_m=args.voxel_size)
    try:
        args.out.mkdir(parents=True, exist_ok=True)
    except OSError as e:
        raise DrakeUsError(f"Cannot create the output folder {args.out}: {e.strerror}.") from None
    summary = {"mode": args.mode, "joints_px": {n: [float(v) for v in p]
                                                for n, p in joints.items()}}
    for name, mask in (("forearm", result.forearm_mask), ("upperarm", result.upperarm_mask)):
        cv2.imwrite(str(args.out / f"{name}_mask.png"), mask.astype(np.uint8) * 255)
        cloud = MaskCloud(depth, intrinsics, mask, cloud_config)
        WritePly(args.out / f"{name}.ply", cloud.p_C, cloud.n_C)
        summary[name] = {"mask_pixels": int(mask.sum()), "cloud_points": len(cloud.p_C)}
    print(json.dumps(summary))
    return 0
