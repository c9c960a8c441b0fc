"""End to end in simulation: a volunteer on the table, seen by the camera, the atlas trajectory
registered onto the bent arm, and a force-controlled scan along it.

    .venv/bin/python examples/atlas_to_scan.py [--id V3] [--elbow-deg 140] [--out DIR]
                                               [--no-scan] [--meshcat]

1. The volunteer's patient model (anatomy) replaces the placeholder arm in the station.
2. The simulated RGB-D camera renders it; the documented Kinect-like noise model is applied;
   simulated keypoints give the joints: the true joint centres projected into the image plus
   2 px of noise, a stand-in for a trained detector (perception).
3. The arm's surface is extracted per segment (the paper's adaptive-threshold search, robust
   mode) into a cloud in the robot base B (perception).
4. The straight V1 atlas and its paper path (1/3 of the upper arm to the wrist) are registered
   onto that cloud (registration); the probe poses come out in B.
5. The scan is planned (IK, toppra) and simulated with the hybrid impedance controller and the
   safety supervisor (motion), holding 5 N on an ideal force signal (the contact result).

Steps 1-4 are ``drake_us.scan.volunteer.RegisterVolunteer``.

Prints one JSON line with the registration's cross-track error against the volunteer's true
trajectory and the scan's force and tracking figures; writes force_log.csv and poses.csv.
"""

import argparse
import json
import logging
import sys
import tempfile
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from drake_us.errors import DrakeUsError  # noqa: E402


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--id", default="V3", help="volunteer V1..V6 (default V3)")
    parser.add_argument("--elbow-deg", type=float, default=140.0)
    parser.add_argument("--out", default=None, help="output folder (default: a temporary one)")
    parser.add_argument("--no-scan", action="store_true", help="stop after registration")
    parser.add_argument("--meshcat", action="store_true", help="draw the scan in Meshcat")
    args = parser.parse_args(argv)
    logging.basicConfig(level=logging.WARNING, format="%(levelname)s %(name)s: %(message)s")
    try:
        figures = Run(args)
    except DrakeUsError as e:
        print(f"atlas_to_scan: error: {e}", file=sys.stderr)
        return 2
    print(json.dumps(figures))
    return 0


def Run(args) -> dict:
    from drake_us.scan.simulate import MeasureScan, SimulateScan, WriteForceLog
    from drake_us.control.safety import SafetyConfig
    from drake_us.paths import DEFAULT_SCENARIO_FILE
    from drake_us.planning.path import LimitBeamTilt, PosesFromArray
    from drake_us.scan.config import ScanPipelineConfig
    from drake_us.planning.scan_plan import PlanScan, ScanConfig
    from drake_us.registration.evaluation import CrossTrack, Pointwise
    from drake_us.scan.diagram import MakeScanDiagram
    from drake_us.scenario import LoadScenario
    from drake_us.scan.volunteer import RegisterVolunteer, WidenWorkspaceToPath

    # Absolute: scenario paths that are relative are taken from the scenario file's folder.
    out = (Path(args.out) if args.out else Path(tempfile.mkdtemp(prefix="drake_us_scan_"))).resolve()
    out.mkdir(parents=True, exist_ok=True)
    figures = {"volunteer": args.id, "elbow_deg": args.elbow_deg, "out": str(out)}

    # 1-4. The volunteer in the station, one camera frame (depth noise, simulated keypoints:
    # the true joints plus 2 px noise), arm extraction, atlas -> patient registration.
    case = RegisterVolunteer(args.id, args.elbow_deg, out / "patient", keypoints="simulated")
    figures["perception_s"] = round(case.perception_s, 2)
    figures["target_points"] = case.target_points
    figures["registration_s"] = round(case.registration_s, 2)
    figures["registration_converged"] = case.converged
    if not case.converged:
        raise DrakeUsError(f"registration did not converge ({case.message}); not scanning")
    np.savetxt(out / "poses.csv", case.poses_B, delimiter=",", header="x,y,z,qw,qx,qy,qz",
               comments="")
    # Truth: the volunteer's own trajectory (the skin point nearest each point of its
    # brachial/radial centreline) in B; pointwise: each point against the truth's point at the
    # same fraction of the same segment (where the atlas puts it relative to the joints).
    cross = CrossTrack(case.path_B, case.truth_B)
    figures["cross_track_mean_mm"] = round(float(cross.mean() * 1e3), 2)
    figures["cross_track_max_mm"] = round(float(cross.max() * 1e3), 2)
    pointwise = Pointwise(case.path_B, case.pointwise_truth_B)
    figures["pointwise_mean_mm"] = round(float(pointwise.mean() * 1e3), 2)
    figures["pointwise_max_mm"] = round(float(pointwise.max() * 1e3), 2)
    figures["path_points_clipped"] = int(case.result.clipped_wrist + case.result.clipped_shoulder)
    if figures["path_points_clipped"]:
        print(f"atlas_to_scan: {case.message}", file=sys.stderr)
    if args.no_scan:
        return figures

    # 5. The scan on this volunteer (an ideal force signal: the contact result itself; see
    # benchmarks/control.py for the iiwa's joint-torque estimate).
    scenario = LoadScenario(filename=DEFAULT_SCENARIO_FILE, scenario_name="SimScan")
    scenario.patient.model = str(case.patient_sdf)
    # The scan goes where the registration says the arm is: the workspace box grows to hold the
    # registered path (plus a margin for the hover and lift-off poses above it), and no further.
    safety = WidenWorkspaceToPath(SafetyConfig(), case.path_B)
    # As the scan pipeline's planner: beams that lean too far are turned back toward the
    # vertical within their image plane (the iiwa cannot reach a hover pose over the flank).
    poses, _ = LimitBeamTilt(PosesFromArray(case.poses_B),
                             np.radians(ScanPipelineConfig().max_beam_tilt_deg))
    plan = PlanScan(scenario, poses, ScanConfig(), force_limit_N=safety.force_limit_N)
    meshcat = None
    if args.meshcat:
        from pydrake.geometry import Meshcat

        meshcat = Meshcat()
        print(f"Meshcat: {meshcat.web_url()}", flush=True)
    scan = MakeScanDiagram(scenario, plan, safety=safety, meshcat=meshcat)
    logs, _ = SimulateScan(scenario, plan, safety=safety, scan=scan)
    WriteForceLog(logs, out / "force_log.csv")
    metrics = MeasureScan(scenario, logs)
    figures.update(
        scan_sim_s=round(float(logs.sim_s), 2),
        realtime_factor=round(float(logs.sim_s / logs.wall_s), 3),
        force_rms_N=round(float(metrics.force_rms_N), 4),
        force_max_err_N=round(float(metrics.force_max_err_N), 4),
        tangential_rms_mm=round(float(metrics.tangential_rms_m * 1e3), 3),
        orientation_rms_deg=round(float(metrics.orientation_rms_deg), 4),
    )
    return figures


if __name__ == "__main__":
    sys.exit(main())
