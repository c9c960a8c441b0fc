"""``drake-us atlas`` and ``drake-us volunteer``: build an atlas directory from a label volume.

``drake-us atlas --out DIR`` builds our V1 atlas (anatomy model, straight arm, elbow 180 deg);
``drake-us atlas --labels L.nii.gz --label-map labels.json --landmarks landmarks.json --out DIR``
runs the same pipeline on a user's annotated MRI. ``drake-us volunteer --id V3 --elbow-deg 140
--out DIR`` (or ``--seed N`` for a random subject) writes a virtual volunteer: the atlas files,
the Drake patient model (``patient.sdf`` + meshes) and ``truth.json``. Each writes ``report.png``.
"""

from __future__ import annotations

import argparse
import logging
import math
from pathlib import Path

from drake_us.errors import DrakeUsError

_log = logging.getLogger(__name__)


def _AddPipelineOptions(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--out", required=True, help="output directory (created if missing)")
    parser.add_argument("--config", help="atlas pipeline config YAML (AtlasPipelineConfig, "
                        "drake_us/atlas/pipeline/atlas.py); the options below override it")
    parser.add_argument("--skin-spacing-mm", type=float, default=None,
                        help="grid cell of the dense skin cloud, mm (default: the config's, 1)")
    parser.add_argument("--centerline-spacing-mm", type=float, default=None,
                        help="arc length between centerline points, mm (default: the config's, "
                        "1)")
    parser.add_argument("--no-report", action="store_true", help="skip report.png")


def Register(subparsers) -> None:
    atlas = subparsers.add_parser(
        "atlas",
        help="build an atlas (skin cloud, vessel centerlines, template trajectory)",
        description="Build an atlas directory from a label volume: our V1 atlas by default, or a "
        "user's annotated MRI given by --labels, --label-map and --landmarks. Writes "
        "labels.nii.gz, labels.json, landmarks.json, skin.ply, vessels/radial.csv, "
        "vessels/brachial.csv, trajectory.csv, atlas.json and report.png into --out.",
    )
    atlas.add_argument("--labels", help="integer label volume, NIfTI (.nii/.nii.gz), isotropic "
                       "voxels, affine in mm")
    atlas.add_argument("--label-map", help='labels.json: {"name": value}; must name the radial '
                       "and/or brachial artery: radial_artery, radial, a_radialis, "
                       "arteria_radialis; brachial_artery, brachial, a_brachialis, "
                       "arteria_brachialis (case, spaces, dots and hyphens ignored)")
    atlas.add_argument("--landmarks", help='landmarks.json: {"shoulder": [x,y,z], "elbow": '
                       '[...], "wrist": [...]} in metres in the volume\'s world frame')
    atlas.add_argument("--voxel-mm", type=float, default=0.5,
                       help="voxel size of our rasterised V1 volume, mm (default: %(default)s)")
    _AddPipelineOptions(atlas)
    atlas.set_defaults(func=_RunAtlas)

    vol = subparsers.add_parser(
        "volunteer",
        help="write a virtual volunteer: atlas files, Drake patient model and truth.json",
        description="Pose a subject of the anatomy model at an elbow angle, rasterise it and run "
        "the atlas pipeline; also writes patient.sdf (+ meshes), truth.json and report.png.",
    )
    who = vol.add_mutually_exclusive_group(required=True)
    who.add_argument("--id", help="fixed subject V1..V6")
    who.add_argument("--seed", type=int, help="random subject from this seed")
    vol.add_argument("--elbow-deg", type=float, default=180.0,
                     help="elbow angle, degrees, 180 = straight (default: %(default)s)")
    vol.add_argument("--voxel-mm", type=float, default=0.5,
                     help="voxel size of the label volume, mm (default: %(default)s)")
    _AddPipelineOptions(vol)
    vol.set_defaults(func=_RunVolunteer)


def _Config(args):
    from drake_us.atlas.pipeline import LoadAtlasPipelineConfig

    for name in ("skin_spacing_mm", "centerline_spacing_mm", "voxel_mm"):
        value = getattr(args, name)
        if value is not None and not (math.isfinite(value) and value > 0):
            raise DrakeUsError(f"--{name.replace('_', '-')} must be a positive number.")
    config = LoadAtlasPipelineConfig(args.config)
    if args.skin_spacing_mm is not None:
        config.skin_spacing_m = args.skin_spacing_mm * 1e-3
    if args.centerline_spacing_mm is not None:
        config.centerline_spacing_m = args.centerline_spacing_mm * 1e-3
    for name in ("skin_spacing_m", "centerline_spacing_m", "skin_mls_radius_m"):
        value = getattr(config, name)
        if not (math.isfinite(value) and value > 0):
            raise DrakeUsError(f"the atlas pipeline setting {name} must be a positive number.")
    return config


def _Summary(atlas, out: Path) -> str:
    parts = [f"{len(atlas.skin_points)} skin points"]
    for v, c in atlas.vessels.items():
        parts.append(f"{v}: {len(c)} points, mean radius {c[:, 3].mean() * 1e3:.2f} mm")
    return f"atlas written to {out} (" + "; ".join(parts) + ")"


def _ArmModel(subject, elbow_deg: float):
    from drake_us.atlas import anatomy

    lo = getattr(anatomy, "MIN_ELBOW_DEG", 90.0)
    hi = getattr(anatomy, "MAX_ELBOW_DEG", 180.0)
    if not (math.isfinite(elbow_deg) and lo <= elbow_deg <= hi):
        raise DrakeUsError(f"--elbow-deg must be within {lo:g}..{hi:g} degrees, got {elbow_deg}.")
    return anatomy.ArmModel(subject, elbow_deg)


def _BuildFromModel(model, out: Path, config, voxel_mm: float):
    from drake_us.atlas.anatomy import LABELS
    from drake_us.atlas.pipeline import BuildAtlasFromLabels

    labels, affine_mm = model.Rasterize(voxel_size_m=voxel_mm * 1e-3)
    return BuildAtlasFromLabels(labels, affine_mm, dict(LABELS), model.landmarks_A, out,
                                config=config)


def _RunAtlas(args: argparse.Namespace) -> int:
    from drake_us.atlas.pipeline import BuildAtlasFromLabels, LoadAtlasInputs, WriteReport

    config = _Config(args)
    out = Path(args.out)
    given = {"--labels": args.labels, "--label-map": args.label_map,
             "--landmarks": args.landmarks}
    if any(given.values()):
        missing = [k for k, v in given.items() if not v]
        if missing:
            raise DrakeUsError(f"a user's atlas needs --labels, --label-map and --landmarks; "
                               f"missing {', '.join(missing)}.")
        labels, affine, label_map, landmarks = LoadAtlasInputs(
            args.labels, args.label_map, args.landmarks)
        atlas = BuildAtlasFromLabels(labels, affine, label_map, landmarks, out, config=config)
        title = f"atlas from {Path(args.labels).name}"
    else:
        atlas = _BuildFromModel(_ArmModel("V1", 180.0), out, config, args.voxel_mm)
        title = "V1 atlas, elbow 180 deg"
    if not args.no_report:
        WriteReport(atlas, out / "report.png", title=title)
    print(_Summary(atlas, out))
    return 0


def _RunVolunteer(args: argparse.Namespace) -> int:
    from drake_us.atlas import anatomy
    from drake_us.atlas.pipeline import WriteReport
    from drake_us.atlas.pipeline.io import SaveJson

    config = _Config(args)
    out = Path(args.out)
    if args.id is not None:
        if args.id not in anatomy.SUBJECT_IDS:
            raise DrakeUsError(f"--id must be one of {', '.join(anatomy.SUBJECT_IDS)}, "
                               f"got {args.id!r}.")
        subject, name = anatomy.GetSubject(args.id), args.id
    else:
        subject, name = anatomy.RandomSubject(args.seed), f"random subject (seed {args.seed})"
    model = _ArmModel(subject, args.elbow_deg)
    atlas = _BuildFromModel(model, out, config, args.voxel_mm)
    model.WriteDrakeModel(out)
    SaveJson(out / "truth.json", model.Truth())
    if not args.no_report:
        WriteReport(atlas, out / "report.png", title=f"{name}, elbow {args.elbow_deg:g} deg")
    print(_Summary(atlas, out))
    return 0
