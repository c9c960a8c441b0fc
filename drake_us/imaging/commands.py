"""``drake-us ultrasound simulate`` and ``drake-us ultrasound phantom``: simulated frame folders.

``simulate`` sweeps the probe along a volunteer's radial-artery skin path (the paper's trajectory,
elbow -> wrist) or along a given probe-pose path, pressing with a force, at the frame rate;
``phantom`` images the calibration phantom once. Both write a frame folder (see
``drake_us/imaging/frame_folder.py`` and the README); poses are in the robot base B of the default
station, where the volunteer lies at the scenario's ``patient.X_WA`` (written as ``X_BA.yaml``).
"""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np

from drake_us.errors import DrakeUsError


def Register(subparsers) -> None:
    parser = subparsers.add_parser("ultrasound", help="simulated ultrasound: volunteer sweeps, calibration phantom",
                                   description=__doc__.splitlines()[0])
    sub = parser.add_subparsers(dest="ultrasound_command", metavar="SUBCOMMAND")
    sub.required = True

    sim = sub.add_parser("simulate", help="sweep a volunteer's radial artery (or a given path) into a frame folder")
    who = sim.add_mutually_exclusive_group()
    who.add_argument("--volunteer", default="V1", help="fixed subject V1..V6 (default: %(default)s)")
    who.add_argument("--seed", type=int, help="a random subject drawn from this seed instead")
    who.add_argument("--atlas", type=Path, help="an atlas folder (drake-us atlas / volunteer: labels.nii.gz, "
                                                "labels.json, trajectory.csv) to image instead of the anatomy model")
    sim.add_argument("--elbow-deg", type=float, default=140.0, help="elbow angle, deg (default: %(default)s)")
    sim.add_argument("--path", type=Path, help="probe-pose path CSV x,y,z,qw,qx,qy,qz (X_BP on the skin, robot "
                                               "base; as drake-us register writes) instead of the artery path")
    sim.add_argument("--length-mm", type=float, help="sweep only the first L mm of the path (the paper measures "
                                                      "70 mm of the radial artery); default: all of it")
    sim.add_argument("--force-N", type=float, default=5.0, help="contact force, N (default: %(default)s)")
    sim.add_argument("--speed-mm-s", type=float, default=10.0, help="probe speed, mm/s (default: %(default)s)")
    sim.add_argument("--config", type=Path, help="UltrasoundConfig YAML (drake_us/imaging/config.py)")
    sim.add_argument("--out", type=Path, default=Path("out/ultrasound"), help="frame folder (default: %(default)s)")
    sim.add_argument("--quiet", action="store_true", help="no progress bar")
    sim.set_defaults(func=_Simulate)

    ph = sub.add_parser("phantom", help="one frame of the calibration phantom, with its envelope")
    ph.add_argument("--shift-mm", type=float, default=0.0, help="probe shift along the array, mm (default: 0)")
    ph.add_argument("--config", type=Path, help="UltrasoundConfig YAML (drake_us/imaging/config.py)")
    ph.add_argument("--out", type=Path, required=True, help="frame folder")
    ph.set_defaults(func=_Phantom)


def _Config(path):
    from drake_us.imaging.config import LoadUltrasoundConfig

    return LoadUltrasoundConfig(path)


def _Station():
    """(X_BA, X_PI) of the default simulated station."""
    from drake_us.calibration import LoadCalibration
    from drake_us.paths import DEFAULT_SCENARIO_FILE
    from drake_us.scenario import LoadScenario

    scenario = LoadScenario(filename=DEFAULT_SCENARIO_FILE, scenario_name="Sim")
    X_WA = scenario.patient.X_WA.GetDeterministicValue()
    X_PI = LoadCalibration(DEFAULT_SCENARIO_FILE.parent / scenario.probe.image_calibration).X
    return X_WA, X_PI


def _Simulate(args) -> int:
    from drake_us.atlas.anatomy import ArmModel, GetSubject, RandomSubject
    from drake_us.calibration import Calibration, SaveCalibration
    from drake_us.imaging.bmode import BModeSimulator
    from drake_us.imaging.sweep import ArterySkinPath, ReadPosePathCsv, SimulateSweep, SweepPoses
    from drake_us.imaging.tissue import AnalyticTissue

    for name, value in (("--force-N", args.force_N), ("--speed-mm-s", args.speed_mm_s)):
        if not math.isfinite(value) or value < 0 or (name == "--speed-mm-s" and value == 0):
            raise DrakeUsError(f"{name} must be a positive number, got {value}.")
    config = _Config(args.config)
    X_BA, X_PI = _Station()
    if args.atlas is not None:
        from drake_us.imaging.tissue import LoadAtlasTissue

        tissue, path_A = LoadAtlasTissue(args.atlas)
    else:
        subject = RandomSubject(args.seed) if args.seed is not None else GetSubject(args.volunteer)
        model = ArmModel(subject, args.elbow_deg)
        tissue = AnalyticTissue(model)
        path_A = ArterySkinPath(model, config.target_vessel)
    if args.path is not None:
        path_A = [X_BA.inverse() @ X for X in ReadPosePathCsv(args.path)]
    if args.length_mm is not None:
        path_A = _FirstStretch(path_A, args.length_mm * 1e-3)
    press = args.force_N / config.tissue.contact_stiffness_N_m
    t, poses = SweepPoses(path_A, speed_m_s=args.speed_mm_s * 1e-3, frame_rate_Hz=config.image.frame_rate_Hz,
                          press_depth_m=press)
    simulator = BModeSimulator(tissue, config, X_PI=X_PI)
    out = SimulateSweep(simulator, t, poses, args.out, X_BA=X_BA, forces_N=args.force_N, progress=not args.quiet)
    SaveCalibration(out / "X_BA.yaml", Calibration(X=X_BA, parent="B", child="A",
                                                   method="simulation: the volunteer's pose on the table"))
    from drake_us.imaging.frame_folder import LoadFrameFolder

    folder = LoadFrameFolder(out)
    visible = float(np.mean([folder.Mask(i).any() for i in range(len(folder))]))
    print(json.dumps({"frames": len(folder), "out": str(out), "duration_s": float(t[-1]),
                      "target_visible_fraction": visible}))
    return 0


def _FirstStretch(path, length_m: float):
    """The poses of ``path`` within its first ``length_m`` of arc length (at least two)."""
    if not (math.isfinite(length_m) and length_m > 0):
        raise DrakeUsError(f"--length-mm must be a positive number, got {length_m * 1e3}.")
    p = np.array([X.translation() for X in path])
    arc = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(p, axis=0), axis=1))])
    if length_m > arc[-1] + 1e-9:
        raise DrakeUsError(f"--length-mm {length_m * 1e3:g} is longer than the path ({arc[-1] * 1e3:.1f} mm).")
    return path[:max(2, int(np.searchsorted(arc, length_m, side="right")))]


def _Phantom(args) -> int:
    from pydrake.math import RigidTransform

    from drake_us.imaging.frame_folder import FrameFolderWriter, ImageGeometry
    from drake_us.imaging.phantom import MakePhantomSimulator, PhantomFrame

    if not math.isfinite(args.shift_mm) or abs(args.shift_mm) > 100:
        raise DrakeUsError(f"--shift-mm must be a number within +-100 mm, got {args.shift_mm}.")
    config = _Config(args.config)
    _, X_PI = _Station()
    simulator = MakePhantomSimulator(config, X_PI=X_PI)
    frame = PhantomFrame(simulator, args.shift_mm * 1e-3)
    geometry = ImageGeometry(width_px=simulator.W, height_px=simulator.H, pixel_spacing_m=[simulator.sx, simulator.sy])
    out = Path(args.out)
    # The phantom's frame is the base: the probe tip sits at the shift along the array.
    with FrameFolderWriter(out, geometry, X_PI) as writer:
        writer.Write(0.0, RigidTransform([args.shift_mm * 1e-3, 0.0, 0.0]), frame.image, mask=frame.mask,
                     vessel_ids=frame.vessel_ids)
    np.save(out / "envelope.npy", frame.envelope.astype(np.float32))
    (out / "envelope.json").write_text(json.dumps({"spacing_m": list(frame.envelope_spacing_m),
                                                   "origin_m": list(frame.envelope_origin_m)}) + "\n")
    print(json.dumps({"out": str(out), "envelope_shape": list(frame.envelope.shape),
                      "envelope_spacing_m": list(frame.envelope_spacing_m)}))
    return 0
