"""Benchmark of the motion stage: a full simulated scan of a volunteer along a registered path.

    python benchmarks/control.py --out DIR [--id V3] [--elbow-deg 140] [--case volunteer|line]
                                 [--no-ideal] [--target-force 5]

The case (default): volunteer V3 with the elbow bent to 140 deg lies on the table as its soft
hydroelastic model; the station's camera renders it (Kinect-like depth noise, simulated keypoints:
the true joints plus 2 px noise); the V1 atlas path (one third of the upper arm across the bent
elbow to the wrist: curvature, a changing normal) is registered onto the extracted surface; the
iiwa scans along the registered probe poses holding 5 N. The force the loop sees comes through
the model of the iiwa's joint-torque estimate (``IiwaJointTorqueSensor``: 0.5 N RMS noise per
tick, 5 ms delay, 0.3 N bias); the same scan with an ideal sensor (the contact result itself)
runs beside it unless ``--no-ideal``. ``--case line`` is the old case: a straight 18 cm line on
the uniform placeholder capsule.

Writes ``DIR/force_log.csv`` (``t,phase,force_N,target_N,true_force_N``: one row per control
tick, ``force_N`` what the controller saw, ``true_force_N`` Drake's contact result) and
``DIR/force_log_ideal.csv``, and prints one JSON line: true_force_rms_N, true_force_max_err_N
(scan phase, true contact force against the target: the acceptance figures), seen_force_rms_N
(what the controller saw against the target), tangential_rms_mm, orientation_rms_deg, the same
under ``ideal`` for the ideal sensor, controller_update_ms (median of timed updates on live scan
states), toppra_ms, realtime_factor, scan_phase_realtime_factor and
station_in_contact_realtime_factor (the station alone stepping from a mid-scan state: the ceiling
the hydroelastic contact leaves the closed loop). Timings on a shared machine are noisy.
"""

import argparse
import json
import logging
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from drake_us.scan.simulate import MeasureScan, SimulateScan, WriteForceLog  # noqa: E402
from drake_us.control.force_sensor import IiwaJointTorqueSensor  # noqa: E402
from drake_us.control.safety import SafetyConfig  # noqa: E402
from drake_us.paths import DEFAULT_SCENARIO_FILE  # noqa: E402
from drake_us.planning.command import Phase  # noqa: E402
from drake_us.planning.path import LimitBeamTilt, PlaceholderArmTopPath, PosesFromArray  # noqa: E402
from drake_us.scan.config import ScanPipelineConfig  # noqa: E402
from drake_us.planning.scan_plan import PlanScan, ScanConfig  # noqa: E402
from drake_us.scenario import LoadScenario  # noqa: E402


def _TimeControllerUpdate(scan, logs, num: int = 2000) -> float:
    """Median wall time (ms) of one controller update, inputs refreshed every call."""
    controller = scan.controller
    context = controller.CreateDefaultContext()
    rows = np.where(logs.phase == 2)[0]
    rows = rows[np.linspace(0, len(rows) - 1, min(num, len(rows))).astype(int)]
    wrench = np.zeros(6)
    values = controller.AllocateDiscreteVariables()
    times = []
    for k in rows:
        # Fixing new input values invalidates the plant-context cache, as a real tick does.
        controller.GetInputPort("iiwa_state").FixValue(context, logs.state[:, k])
        controller.GetInputPort("command").FixValue(context, logs.command[:, k])
        wrench[5] = logs.force_N[k]
        controller.GetInputPort("probe_wrench").FixValue(context, wrench)
        start = time.perf_counter()
        controller.UpdateOnce(context, values)
        times.append(time.perf_counter() - start)
    return float(np.median(times) * 1e3)


def _StationInContactRealtimeFactor(scenario, scan, logs, duration_s: float = 0.5) -> float:
    """Simulated/wall time of the bare station pressing on the arm (mid-scan state, held torque)."""
    from pydrake.systems.analysis import Simulator
    from pydrake.systems.framework import DiagramBuilder
    from pydrake.systems.primitives import ConstantVectorSource

    from drake_us.station import MakeScanStation

    rows = np.where(logs.phase == 2)[0]
    k = rows[len(rows) // 2]
    station = MakeScanStation(scenario, camera=False)
    builder = DiagramBuilder()
    builder.AddSystem(station)
    torque = builder.AddSystem(ConstantVectorSource(logs.torque[:, k]))
    builder.Connect(torque.get_output_port(), station.GetInputPort("iiwa.torque"))
    simulator = Simulator(builder.Build())
    plant = station.GetSubsystemByName("plant")
    context = simulator.get_mutable_context()
    plant_context = plant.GetMyMutableContextFromRoot(context)
    iiwa = plant.GetModelInstanceByName("iiwa")
    plant.SetPositions(plant_context, iiwa, logs.state[:7, k])
    plant.SetVelocities(plant_context, iiwa, logs.state[7:, k])
    simulator.Initialize()
    start = time.perf_counter()
    simulator.AdvanceTo(duration_s)
    return duration_s / (time.perf_counter() - start)


def _Figures(scenario, logs) -> dict:
    m = MeasureScan(scenario, logs)
    return {
        "true_force_rms_N": round(m.true_force_rms_N, 4),
        "true_force_max_err_N": round(m.true_force_max_err_N, 4),
        "seen_force_rms_N": round(m.force_rms_N, 4),
        "tangential_rms_mm": round(m.tangential_rms_m * 1e3, 4),
        "orientation_rms_deg": round(m.orientation_rms_deg, 4),
        "interventions": int(np.count_nonzero(np.diff(logs.status[0]) != 0)),
    }


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", required=True, type=Path)
    parser.add_argument("--case", choices=("volunteer", "line"), default="volunteer")
    parser.add_argument("--id", default="V3", help="volunteer V1..V6 (default V3)")
    parser.add_argument("--elbow-deg", type=float, default=140.0)
    parser.add_argument("--no-ideal", action="store_true", help="skip the ideal-sensor run")
    parser.add_argument("--target-force", type=float, default=5.0)
    args = parser.parse_args(argv)
    logging.basicConfig(level=logging.WARNING)
    args.out.mkdir(parents=True, exist_ok=True)
    scenario = LoadScenario(filename=str(DEFAULT_SCENARIO_FILE), scenario_name="SimScan")
    # The supervisor watches the rate of the force low-passed by 20 ms: the raw tick-to-tick rate
    # of a 0.5 N-noise estimate would trip its look-ahead (used for both runs alike).
    safety = SafetyConfig(force_filter_s=0.02)
    figures = {"case": args.case}
    if args.case == "volunteer":
        from drake_us.scan.volunteer import RegisterVolunteer, WidenWorkspaceToPath

        work = Path(tempfile.mkdtemp(prefix="drake_us_control_"))
        case = RegisterVolunteer(args.id, args.elbow_deg, work / "patient")
        if not case.converged:
            print(json.dumps({"case": args.case, "error": f"registration: {case.message}"}))
            return 1
        scenario.patient.model = str(case.patient_sdf)
        safety = WidenWorkspaceToPath(safety, case.path_B)
        # As the scan pipeline's planner: beams that lean too far are turned back toward the
        # vertical within their image plane (the iiwa cannot reach a hover pose over the flank).
        poses, _ = LimitBeamTilt(PosesFromArray(case.poses_B),
                                 np.radians(ScanPipelineConfig().max_beam_tilt_deg))
        length = float(np.sum(np.linalg.norm(np.diff(case.path_B, axis=0), axis=1)))
        figures.update(volunteer=args.id, elbow_deg=args.elbow_deg,
                       path_length_mm=round(length * 1e3, 1))
    else:
        poses = PlaceholderArmTopPath(scenario.patient.X_WA.GetDeterministicValue())
    plan = PlanScan(scenario, poses, ScanConfig(target_force_N=args.target_force),
                    force_limit_N=safety.force_limit_N)
    logs, scan = SimulateScan(scenario, plan, safety=safety, force_sensor=IiwaJointTorqueSensor())
    WriteForceLog(logs, args.out / "force_log.csv")
    figures["sensor"] = "iiwa joint-torque model: 0.5 N RMS, 5 ms, 0.3 N bias"
    figures.update(_Figures(scenario, logs))
    if not args.no_ideal:
        ideal_logs, _ = SimulateScan(scenario, plan, safety=safety)
        WriteForceLog(ideal_logs, args.out / "force_log_ideal.csv")
        figures["ideal"] = _Figures(scenario, ideal_logs)
    figures.update({
        "controller_update_ms": round(_TimeControllerUpdate(scan, logs), 4),
        "toppra_ms": round(plan.toppra_s * 1e3, 2),
        "realtime_factor": round(logs.sim_s / logs.wall_s, 3),
        "scan_phase_realtime_factor": round(logs.PhaseRealtimeFactor(Phase.SCAN), 3),
        "station_in_contact_realtime_factor": round(
            _StationInContactRealtimeFactor(scenario, scan, logs), 3),
        "scan_s": round(plan.scan.duration, 2),
        "sim_s": round(logs.sim_s, 2),
        "wall_s": round(logs.wall_s, 2),
    })
    print(json.dumps(figures))
    return 0


if __name__ == "__main__":
    sys.exit(main())
