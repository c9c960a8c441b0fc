"""``drake-us scan``: the autonomous scan of a volunteer (``--volunteer``, simulated), of a patient
on the real station (``--hardware``), or a force-controlled scan along a given probe-pose path
(simulated)."""

from __future__ import annotations

import argparse
import json
import logging
import math
from pathlib import Path

import numpy as np

from drake_us.errors import DrakeUsError
from drake_us.paths import DEFAULT_SCENARIO_FILE

_log = logging.getLogger(__name__)


def Register(subparsers) -> None:
    parser = subparsers.add_parser(
        "scan",
        help="the autonomous scan of a virtual volunteer (--volunteer), or a force-controlled "
        "scan along a probe-pose path",
        description="With --volunteer: the whole autonomous scan in one simulated Diagram "
        "(camera, arm extraction, atlas registration, planning, approach, force-controlled scan "
        "with the OF-UNet keeping the artery centred, lift-off, home), then the 3D reconstruction "
        "against the volunteer's truth; writes the run folder --out (config.yaml, camera/, "
        "registration/, ultrasound/, force_log.csv, reconstruction/, report.json, report.html, "
        "replay.html). Ctrl-C lifts the probe off, stops and keeps what was recorded. "
        "Without --volunteer: plan a scan along a probe-pose path (CSV rows x,y,z,qw,qx,qy,qz of "
        "X_BP, metres; default: a line along the top of the placeholder arm) and run it in "
        "simulation with the hybrid impedance controller and the safety supervisor. Every check "
        "(NaN poses, unreachable poses, a target force above the limit) runs before anything moves. "
        "With --hardware: the same autonomous scan on the real station (HardwareScan: the iiwa "
        "over Drake's LCM driver messages, the camera's lcmt_image_array, the scanner's video "
        "through a frame grabber) in real time, into the run folder --out without the truth's "
        "figures; --dry-run plans the path above the skin and never touches.",
    )
    parser.add_argument("--volunteer", default=None,
                        help="virtual volunteer V1..V6: run the autonomous scan on it")
    parser.add_argument("--elbow-deg", type=float, default=None,
                        help="the volunteer's elbow angle, deg (default: the config's, 140)")
    parser.add_argument("--replay", dest="replay", action="store_true", default=True,
                        help="record Meshcat into RUN/replay.html (default)")
    parser.add_argument("--no-replay", dest="replay", action="store_false",
                        help="no Meshcat recording (faster)")
    parser.add_argument("--meshcat", action="store_true",
                        help="also serve the live scene in Meshcat (prints its URL)")
    parser.add_argument("--quiet", action="store_true", help="no progress line")
    parser.add_argument("--scenario-file", default=str(DEFAULT_SCENARIO_FILE),
                        help="scenario YAML file (default: %(default)s)")
    parser.add_argument("--scenario-name", default=None,
                        help="torque-mode variant to run (default: SimScan; HardwareScan with "
                        "--hardware)")
    parser.add_argument("--hardware", action="store_true",
                        help="scan on the real station (a Hardware* scenario): see the README's "
                        "Hardware section for the steps before")
    grabber = parser.add_mutually_exclusive_group()
    grabber.add_argument("--ultrasound-device", type=int, default=None,
                         help="--hardware: OpenCV device index of the frame grabber on the "
                         "scanner's video output (default: the config's hardware.frame_grabber)")
    grabber.add_argument("--ultrasound-video", type=Path, default=None,
                         help="--hardware: read the ultrasound frames from this video file instead")
    parser.add_argument("--lcm-url", default=None,
                        help="--hardware: LCM URL instead of the scenario's bus (memq:// in tests)")
    parser.add_argument("--dry-run", action="store_true",
                        help="--hardware (or --volunteer, to rehearse it in simulation): "
                        "everything runs, but the path is planned hardware.dry_run_lift_m (3 cm) "
                        "above the skin along the beam and followed without contact")
    parser.add_argument("--path", type=Path, default=None,
                        help="probe-pose path CSV (N rows x,y,z,qw,qx,qy,qz; a header is allowed)")
    parser.add_argument("--config", type=Path, default=None,
                        help="config YAML: with --volunteer a ScanPipelineConfig "
                        "(drake_us/scan/config.py; RUN/config.yaml of a run is one), else a "
                        "ScanRunConfig (drake_us/control/config.py: scan, impedance, safety); the "
                        "options below override it")
    parser.add_argument("--target-force", type=float, default=None,
                        help="contact force to hold along the beam, N (default: the config's, 5)")
    parser.add_argument("--scan-speed", type=float, default=None,
                        help="probe speed along the path, m/s (default: the config's, 0.01)")
    parser.add_argument("--out", type=Path, default=None,
                        help="folder for force_log.csv and summary.json")
    parser.set_defaults(func=_RunScan)


def _ReadPath(path: Path) -> np.ndarray:
    if not path.is_file():
        raise DrakeUsError(f"probe-pose path file not found: {path}")
    try:
        rows = np.genfromtxt(path, delimiter=",", dtype=float, invalid_raise=True)
    except ValueError as e:
        raise DrakeUsError(f"probe-pose path file {path} is not a numeric CSV: {e}") from None
    rows = np.atleast_2d(rows)
    if rows.size and np.all(np.isnan(rows[0])):
        rows = rows[1:]       # header line
    return rows


def _RunScan(args: argparse.Namespace) -> int:
    for name in ("target_force", "scan_speed"):
        value = getattr(args, name)
        if value is not None and not (math.isfinite(value) and value > 0):
            raise DrakeUsError(f"--{name.replace('_', '-')} must be a positive number")
    if args.hardware:
        return _RunHardwareScan(args)
    if args.dry_run and args.volunteer is None:
        raise DrakeUsError("--dry-run is for --hardware, or for --volunteer (the hardware dry run "
                           "rehearsed in simulation)")
    if args.ultrasound_device is not None or args.ultrasound_video is not None or args.lcm_url is not None:
        raise DrakeUsError("--ultrasound-device, --ultrasound-video and --lcm-url are for --hardware")
    if args.volunteer is not None:
        return _RunVolunteerScan(args)
    args.scenario_name = args.scenario_name or "SimScan"
    from drake_us.control.config import LoadScanRunConfig
    from drake_us.scan.simulate import MeasureScan, SimulateScan, WriteForceLog
    from drake_us.planning.path import PlaceholderArmTopPath, PosesFromArray
    from drake_us.planning.scan_plan import PlanScan
    from drake_us.scenario import LoadScenario

    run = _OverrideAndValidate(LoadScanRunConfig(args.config), args)

    scenario = LoadScenario(filename=args.scenario_file, scenario_name=args.scenario_name)
    if scenario.hardware:
        raise DrakeUsError(
            f"scenario '{args.scenario_name}' drives the real robot: add --hardware (the autonomous "
            "scan) or use a Sim* scenario")
    if args.path is not None:
        poses = PosesFromArray(_ReadPath(args.path))
    else:
        poses = PlaceholderArmTopPath(scenario.patient.X_WA.GetDeterministicValue())
    plan = PlanScan(scenario, poses, run.scan, force_limit_N=run.safety.force_limit_N)
    logs, _ = SimulateScan(scenario, plan, impedance=run.impedance, safety=run.safety,
                           force_sensor=run.force_sensor)
    metrics = MeasureScan(scenario, logs)
    summary = {
        "sim_s": round(logs.sim_s, 3), "wall_s": round(logs.wall_s, 2),
        "scan_s": round(plan.scan.duration, 2), "force_rms_N": round(metrics.force_rms_N, 4),
        "force_max_err_N": round(metrics.force_max_err_N, 4),
        "true_force_rms_N": round(metrics.true_force_rms_N, 4),
        "true_force_max_err_N": round(metrics.true_force_max_err_N, 4),
        "tangential_rms_mm": round(metrics.tangential_rms_m * 1e3, 4),
        "orientation_rms_deg": round(metrics.orientation_rms_deg, 4),
        "interventions": int(np.count_nonzero(np.diff(logs.status[0]) != 0)),
    }
    if args.out is not None:
        WriteForceLog(logs, args.out / "force_log.csv")
        (args.out / "summary.json").write_text(json.dumps(summary, indent=1) + "\n")
    print(json.dumps(summary))
    return 0


def _OverrideAndValidate(config, args: argparse.Namespace):
    """``--target-force`` / ``--scan-speed`` applied to a config with ``scan``, ``impedance``,
    ``safety`` and ``force_sensor`` sections (ScanRunConfig, ScanPipelineConfig), the controller's
    force target tied to the plan's, and every section checked before anything runs."""
    from drake_us.control.force_sensor import ValidateForceSensorConfig
    from drake_us.control.hybrid_impedance import ValidateImpedanceConfig
    from drake_us.control.safety import ValidateSafetyConfig

    if args.target_force is not None:
        config.scan.target_force_N = args.target_force
    if args.scan_speed is not None:
        config.scan.timing.scan_speed_m_s = args.scan_speed
    config.impedance.target_force_N = config.scan.target_force_N
    ValidateSafetyConfig(config.safety)
    ValidateImpedanceConfig(config.impedance, force_limit_N=config.safety.force_limit_N)
    ValidateForceSensorConfig(config.force_sensor)
    return config


def _RunVolunteerScan(args: argparse.Namespace) -> int:
    from drake_us.scan.config import LoadScanPipelineConfig
    from drake_us.scan.run import RunScanCase

    if args.path is not None or args.scenario_name not in (None, "SimScan"):
        raise DrakeUsError("--volunteer plans its own path on the SimScan station; --path and "
                           "--scenario-name are for the path-following scan")
    if args.out is None:
        raise DrakeUsError("--volunteer needs --out RUN, the run folder")
    config = _OverrideAndValidate(LoadScanPipelineConfig(args.config), args)
    elbow = args.elbow_deg if args.elbow_deg is not None else config.elbow_deg
    meshcat = None
    if args.meshcat:
        from pydrake.geometry import Meshcat

        meshcat = Meshcat()
        print(f"Meshcat: {meshcat.web_url()}", flush=True)
    report = RunScanCase(args.volunteer, elbow, args.out, config=config, replay=args.replay,
                         meshcat=meshcat, progress=not args.quiet, dry_run=args.dry_run)
    keys = ("status", "cross_track_mean_mm", "cross_track_max_mm", "force_rms_N",
            "force_max_err_N", "visible_fraction", "radius_error_mean_mm", "radius_error_max_mm",
            "realtime_factor")
    print(json.dumps({k: _Round(report.get(k)) for k in keys}))
    print(f"run folder: {Path(args.out).resolve()} (report.json, report.html)")
    return 0 if report.get("status") == "completed" else 3


def _RunHardwareScan(args: argparse.Namespace) -> int:
    from drake_us.scan.config import LoadScanPipelineConfig
    from drake_us.scan.hardware_run import HardwareScanConfig, RunHardwareScan
    from drake_us.scenario import LoadScenario

    if args.volunteer is not None or args.elbow_deg is not None or args.path is not None:
        raise DrakeUsError("--hardware scans the patient on the table: --volunteer, --elbow-deg and "
                           "--path are for simulation")
    if args.out is None:
        raise DrakeUsError("--hardware needs --out RUN, the run folder")
    config = _OverrideAndValidate(LoadScanPipelineConfig(args.config), args)
    config = HardwareScanConfig(config, ultrasound_device=args.ultrasound_device,
                                ultrasound_video=args.ultrasound_video)
    scenario = LoadScenario(filename=args.scenario_file, scenario_name=args.scenario_name or "HardwareScan")
    if not scenario.hardware:
        raise DrakeUsError(f"scenario '{args.scenario_name}' is simulated; --hardware needs HardwareScan")
    meshcat = None
    if args.meshcat:
        from pydrake.geometry import Meshcat

        meshcat = Meshcat()
        print(f"Meshcat: {meshcat.web_url()}", flush=True)
    lcm = None
    if args.lcm_url:
        from drake_us.scan.hardware_run import MakeLcm

        lcm = MakeLcm(args.lcm_url)
    report = RunHardwareScan(args.out, scenario=scenario, config=config, dry_run=args.dry_run,
                             lcm=lcm, meshcat=meshcat, replay=args.replay, progress=not args.quiet)
    keys = ("status", "force_rms_N", "force_max_err_N", "visible_fraction", "realtime_factor")
    print(json.dumps({k: _Round(report.get(k)) for k in keys}))
    print(f"run folder: {Path(args.out).resolve()} (report.json, report.html)")
    return 0 if report.get("status") == "completed" else 3


def _Round(value):
    if isinstance(value, float):
        return round(value, 4) if math.isfinite(value) else None
    return value
