"""Benchmark of the motion stage: a full simulated scan over the placeholder arm.

    python benchmarks/control.py --out DIR [--scenario-name SimScan] [--target-force 5]

Writes ``DIR/force_log.csv`` (t, phase, force_N, target_N; one row per control tick, force from
Drake's contact results) and prints one JSON line: controller_update_ms (median of timed updates
of the controller system on live scan states), toppra_ms (toppra on the full scan path),
realtime_factor (simulated / wall time of the whole closed loop, approach to home),
scan_phase_realtime_factor (the same over the in-contact scan phase alone), force_rms_N and force_max_err_N
(scan phase), tangential_rms_mm, orientation_rms_deg, and station_in_contact_realtime_factor:
the station alone (no controller, constant torque, no camera, as the scan loop builds it)
stepping from a mid-scan state, the ceiling that the hydroelastic contact leaves for the closed
loop. Timings on a shared machine are noisy.
"""

from __future__ import annotations

import argparse
import json
import logging
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from drake_us.control.evaluation import MeasureScan, SimulateScan, WriteForceLog  # noqa: E402
from drake_us.paths import DEFAULT_SCENARIO_FILE  # noqa: E402
from drake_us.planning.path import PlaceholderArmTopPath  # noqa: E402
from drake_us.planning.command import Phase  # noqa: E402
from drake_us.planning.scan_plan import PlanScan, ScanConfig  # noqa: E402
from drake_us.scenario import LoadScenario  # noqa: E402
from drake_us.control.safety import SafetyConfig  # noqa: E402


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


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", required=True, type=Path)
    parser.add_argument("--scenario-file", default=str(DEFAULT_SCENARIO_FILE))
    parser.add_argument("--scenario-name", default="SimScan")
    parser.add_argument("--target-force", type=float, default=5.0)
    args = parser.parse_args(argv)
    logging.basicConfig(level=logging.WARNING)
    scenario = LoadScenario(filename=args.scenario_file, scenario_name=args.scenario_name)
    safety = SafetyConfig()
    path = PlaceholderArmTopPath(scenario.patient.X_WA.GetDeterministicValue())
    plan = PlanScan(scenario, path, ScanConfig(target_force_N=args.target_force),
                    force_limit_N=safety.force_limit_N)
    logs, scan = SimulateScan(scenario, plan, safety=safety)
    WriteForceLog(logs, args.out / "force_log.csv")
    metrics = MeasureScan(scenario, logs)
    print(json.dumps({
        "controller_update_ms": round(_TimeControllerUpdate(scan, logs), 4),
        "toppra_ms": round(plan.toppra_s * 1e3, 2),
        "realtime_factor": round(logs.sim_s / logs.wall_s, 3),
        "scan_phase_realtime_factor": round(logs.PhaseRealtimeFactor(Phase.SCAN), 3),
        "force_rms_N": round(metrics.force_rms_N, 4),
        "force_max_err_N": round(metrics.force_max_err_N, 4),
        "tangential_rms_mm": round(metrics.tangential_rms_m * 1e3, 4),
        "orientation_rms_deg": round(metrics.orientation_rms_deg, 4),
        "station_in_contact_realtime_factor": round(
            _StationInContactRealtimeFactor(scenario, scan, logs), 3),
        "sim_s": round(logs.sim_s, 2),
        "wall_s": round(logs.wall_s, 2),
    }))
    return 0


if __name__ == "__main__":
    sys.exit(main())
