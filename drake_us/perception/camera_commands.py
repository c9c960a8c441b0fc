"""``drake-us camera publish``: the RGB-D camera's frames onto the hardware station's LCM channel."""

from __future__ import annotations

import argparse
import dataclasses
import json
import math
from pathlib import Path

from drake_us.errors import DrakeUsError
from drake_us.paths import DEFAULT_SCENARIO_FILE


def Register(subparsers) -> None:
    camera = subparsers.add_parser("camera", help="the RGB-D camera of the hardware station",
                                   description="The camera's side of the Hardware* station.")
    sub = camera.add_subparsers(dest="camera_command", metavar="SUBCOMMAND")
    sub.required = True
    p = sub.add_parser(
        "publish", help="publish colour + depth as lcmt_image_array on the station's camera channel",
        description="Publishes colour (RGBA) and depth (32-bit float metres) as one zlib-compressed "
        "lcmt_image_array per frame, in real time, on the scenario's camera.lcm_channel and LCM bus "
        "(what the Hardware* station subscribes to): from a live Azure Kinect (--k4a, needs the "
        "optional pyk4a package and the Azure Kinect SDK), or replaying a saved camera folder in a "
        "loop (--folder: a run folder's camera/ with color.png and depth.npy, or a recording with "
        "intrinsics.json and depth_*.png). Ctrl-C stops.")
    source = p.add_mutually_exclusive_group(required=True)
    source.add_argument("--k4a", action="store_true", help="a live Azure Kinect through pyk4a")
    source.add_argument("--folder", type=Path, help="a saved camera folder to replay")
    p.add_argument("--device-id", type=int, default=0, help="--k4a: the Kinect's index (default 0)")
    p.add_argument("--scenario-file", default=str(DEFAULT_SCENARIO_FILE),
                   help="scenario YAML file (default: %(default)s)")
    p.add_argument("--scenario-name", default="HardwareScan",
                   help="variant whose camera (intrinsics, channel) and LCM bus to use "
                   "(default: %(default)s)")
    p.add_argument("--fps", type=float, default=None, help="frames per second (default: the camera config's)")
    p.add_argument("--duration", type=float, default=math.inf,
                   help="stop after this many seconds (default: until Ctrl-C)")
    p.add_argument("--lcm-url", default=None,
                   help="LCM URL instead of the scenario's bus (e.g. memq:// for a test)")
    p.set_defaults(func=_Publish)


def _Publish(args: argparse.Namespace) -> int:
    from drake_us.perception.lcm_camera import FolderFrames, PublishCamera
    from drake_us.perception.simulation import StationIntrinsics
    from drake_us.scan.hardware_run import LcmOfScenario, MakeLcm
    from drake_us.scenario import LoadScenario

    scenario = LoadScenario(filename=args.scenario_file, scenario_name=args.scenario_name)
    intrinsics = StationIntrinsics(scenario)
    fps = float(args.fps) if args.fps is not None else float(scenario.camera.config.fps)
    if not (math.isfinite(fps) and fps > 0):
        raise DrakeUsError(f"--fps must be a positive number, got {fps}")
    if not args.duration > 0:
        raise DrakeUsError(f"--duration must be positive, got {args.duration}")
    close = None
    if args.k4a:
        from drake_us.perception.camera import AzureKinectSource

        kinect = AzureKinectSource(device_id=args.device_id)
        k = kinect.intrinsics
        if (k.width, k.height) != (intrinsics.width, intrinsics.height):
            kinect.Close()
            raise DrakeUsError(f"the Kinect's depth is {k.width} x {k.height}; the scenario's camera is "
                               f"{intrinsics.width} x {intrinsics.height}")
        # The scenario's camera.config should carry these (the extraction uses the scenario's).
        print(json.dumps({"kinect_intrinsics": dataclasses.asdict(k)}), flush=True)
        next_frame, close, what = kinect.Frame, kinect.Close, f"Azure Kinect {args.device_id}"
    else:
        next_frame = FolderFrames(args.folder, intrinsics)
        what = f"{args.folder} ({len(next_frame)} frames, looped)"
    lcm = MakeLcm(args.lcm_url) if args.lcm_url else LcmOfScenario(scenario)
    channel = scenario.camera.lcm_channel
    print(f"publishing {what} on {channel} at {fps:g} fps; Ctrl-C stops", flush=True)
    try:
        sent = PublishCamera(next_frame, intrinsics, lcm, channel, fps=fps, duration_s=args.duration)
    finally:
        if close is not None:
            close()
    print(json.dumps({"channel": channel, "messages": sent}))
    return 0
