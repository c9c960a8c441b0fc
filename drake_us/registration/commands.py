"""``drake-us register`` and ``drake-us calibrate``.

    drake-us register --source S.ply --source-joints SJ.json --target T.ply --target-joints TJ.json
                      --path P.csv --out OUT.csv [--config C.yaml]
    drake-us calibrate --robot R.csv --camera C.csv --out X_BC.yaml

Files are in metres. ``OUT.csv`` has one row per row of ``P.csv``, in order, columns
``x,y,z,qw,qx,qy,qz`` (probe pose X_TP in the target cloud's frame); path rows that land past the
end of the target's visible arm are clipped (the printed line says how many). Without
``--source`` the default atlas is the source, and without ``--path`` its trajectory: the atlas
pipeline's V1 atlas (``drake-us atlas``, built once into the user cache dir), ``--atlas DIR`` a
user's own atlas folder (``drake-us atlas --labels ...``), ``--analytic-atlas`` the anatomy
model's skin and centrelines. Nothing is written unless the registration converged.
"""

from __future__ import annotations

import datetime
import logging
from pathlib import Path

from drake_us.errors import DrakeUsError

_log = logging.getLogger(__name__)


def Register(subparsers) -> None:
    p = subparsers.add_parser(
        "register", help="carry the atlas scan path onto a patient's arm cloud (probe poses)",
        description="Per-segment initial alignment + robust non-rigid registration (Yao et al. "
        "2020) of the source arm onto the target cloud; writes probe poses along the path.")
    p.add_argument("--source", help="source (atlas) skin cloud, PLY, metres; default: the atlas")
    p.add_argument("--source-joints", help="source joints JSON {shoulder, elbow, wrist}")
    which = p.add_mutually_exclusive_group()
    which.add_argument("--atlas", metavar="DIR", help="an atlas folder (drake-us atlas output) "
                       "as the source; default: the atlas pipeline's V1 atlas (cached)")
    which.add_argument("--analytic-atlas", action="store_true",
                       help="the anatomy model's V1 skin and centrelines as the source")
    p.add_argument("--target", required=True, help="target (camera) arm cloud, PLY, metres")
    p.add_argument("--target-joints", required=True, help="target joints JSON, target frame")
    p.add_argument("--path", help="CSV x,y,z of path points on the source surface; default: "
                   "the atlas trajectory (with the default source only)")
    p.add_argument("--out", required=True, help="output CSV x,y,z,qw,qx,qy,qz")
    p.add_argument("--config", help="registration config YAML (RegistrationConfig)")
    p.set_defaults(func=_RunRegister)

    c = subparsers.add_parser(
        "calibrate", help="hand-eye calibration X_BC from corresponding points",
        description="Least-squares rigid transform from >= 4 points measured in the robot base "
        "(--robot) and camera (--camera) frames; writes a calibration YAML.")
    c.add_argument("--robot", required=True, help="CSV x,y,z of the points in the robot base B")
    c.add_argument("--camera", required=True, help="CSV x,y,z of the same points in camera C")
    c.add_argument("--out", required=True, help="calibration YAML to write (e.g. X_BC.yaml)")
    c.set_defaults(func=_RunCalibrate)


def _RunRegister(args) -> int:
    import numpy as np

    from drake_us.registration.config import LoadRegistrationConfig
    from drake_us.registration.io import ReadCloudPly, ReadJointsJson, ReadXyzCsv, WritePosesCsv
    from drake_us.registration.register import ArmCloud, RegisterArm

    config = LoadRegistrationConfig(args.config)
    if args.source is not None:
        if args.atlas is not None or args.analytic_atlas:
            raise DrakeUsError("--source replaces the atlas: leave out --atlas/--analytic-atlas.")
        if args.source_joints is None:
            raise DrakeUsError("--source needs --source-joints.")
        if args.path is None:
            raise DrakeUsError("--source needs --path (the default path belongs to the atlas).")
        pS, nS = ReadCloudPly(args.source, "source")
        source = ArmCloud(pS, ReadJointsJson(args.source_joints, "source"), nS)
        path = None
    else:
        from drake_us.registration.atlas_source import DefaultAtlasSource

        source, path = DefaultAtlasSource(
            config, kind="analytic" if args.analytic_atlas else "pipeline", atlas_dir=args.atlas)
    if args.path is not None:
        path = ReadXyzCsv(args.path, "path")
    pT, _ = ReadCloudPly(args.target, "target")
    target = ArmCloud(pT, ReadJointsJson(args.target_joints, "target"))
    result = RegisterArm(source, target, path, config)
    if not result.converged:
        raise DrakeUsError(f"registration did not converge ({result.message}); nothing written.")
    if not np.all(np.isfinite(result.poses_T)):
        raise DrakeUsError("registration produced non-finite poses; nothing written.")
    WritePosesCsv(args.out, result.poses_T)
    if result.clipped_wrist or result.clipped_shoulder:
        print(f"clipped {result.clipped_wrist + result.clipped_shoulder} path rows past the end "
              "of the visible arm (input rows "
              f"{', '.join(str(i) for i in sorted(set(range(len(path))) - set(result.kept)))})")
    print(f"wrote {len(result.poses_T)} probe poses to {args.out} ({result.message}, "
          f"{result.seconds:.2f} s)")
    return 0


def _RunCalibrate(args) -> int:
    from drake_us.registration.handeye import FitRigidTransform
    from drake_us.registration.io import ReadXyzCsv

    p_B = ReadXyzCsv(args.robot, "robot points")
    p_C = ReadXyzCsv(args.camera, "camera points")
    fit = FitRigidTransform(p_B, p_C)
    try:
        from drake_us.calibration import Calibration, SaveCalibration
    except ImportError:
        raise DrakeUsError("drake_us.calibration is not available to write the file.") from None
    cal = Calibration(X=fit.RigidTransform(), parent="B", child="C",
                      date=datetime.date.today().isoformat(), residual_m=fit.residual_m,
                      num_points=fit.num_points,
                      method="least-squares rigid fit (Kabsch) of corresponding points, "
                      "drake-us calibrate")
    SaveCalibration(Path(args.out), cal)
    print(f"wrote X_BC to {args.out}: residual {fit.residual_m * 1e3:.2f} mm RMS over "
          f"{fit.num_points} points")
    return 0
