"""Running a scan in simulation and measuring it: the force log and the tracking figures."""

from __future__ import annotations

import csv
import dataclasses
import time
from pathlib import Path

import numpy as np
from pydrake.systems.analysis import ApplySimulatorConfig, Simulator

from drake_us.control.force_sensor import ForceSensorConfig, SeedForceSensorNoise
from drake_us.control.hybrid_impedance import ContactForceFromWrench, ImpedanceConfig
from drake_us.robot.model import MakeRobotModel
from drake_us.control.safety import Mode, SafetyConfig
from drake_us.planning import command as cmd
from drake_us.planning.command import PHASE_NAMES, Phase
from drake_us.planning.scan_plan import ScanPlan
from drake_us.scan.diagram import MakeScanDiagram, ScanDiagram, TickLogSlices


@dataclasses.dataclass
class ScanLogs:
    """Per-control-tick logs of a simulated scan (K ticks)."""

    t: np.ndarray            # (K,) s
    phase: np.ndarray        # (K,) Phase values (RETRACT where the supervisor retracted)
    force_N: np.ndarray      # (K,) beam-axis force the controller saw (the contact result
                             # itself with an ideal sensor, else through the sensor model)
    target_N: np.ndarray     # (K,) force target of the command
    command: np.ndarray      # (27, K)
    state: np.ndarray        # (14, K)
    status: np.ndarray       # (4, K) supervisor status
    torque: np.ndarray       # (7, K) torque sent to the robot
    wall_s: float            # wall-clock time of the simulation
    sim_s: float             # simulated time
    # (M, 3) at each simulator stop: simulated time (s), wall time since the start (s), phase.
    clock: np.ndarray = dataclasses.field(default_factory=lambda: np.zeros((0, 3)))
    # (K,) beam-axis force of Drake's contact result at the logged probe pose, N (the truth).
    true_force_N: np.ndarray = dataclasses.field(default_factory=lambda: np.zeros(0))

    def PhaseRealtimeFactor(self, phase: int) -> float:
        """Simulated / wall time over the simulator stops spent wholly in ``phase`` (NaN if
        none): the real-time factor of one phase, e.g. the in-contact scan."""
        c = self.clock
        inside = (c[:-1, 2] == phase) & (c[1:, 2] == phase)
        sim = np.sum(np.diff(c[:, 0])[inside])
        wall = np.sum(np.diff(c[:, 1])[inside])
        return float(sim / wall) if wall > 0 else float("nan")


def CollectLogs(scan: ScanDiagram, context, wall_s: float) -> ScanLogs:
    """The logs of ``scan`` from the simulator's root ``context``."""
    log = scan.tick_log.FindLog(context)
    data, rows = log.data(), TickLogSlices()
    command, status = data[rows["command"]], data[rows["status"]]
    phase = command[cmd.PHASE].copy()
    phase[status[0] == Mode.RETRACT] = Phase.RETRACT
    state = data[rows["state"]]
    return ScanLogs(
        t=log.sample_times(), phase=phase, force_N=data[rows["force"]][0],
        target_N=command[cmd.TARGET_FORCE], command=command, state=state,
        status=status, torque=data[rows["torque"]], wall_s=wall_s, sim_s=context.get_time(),
        true_force_N=_BeamForces(scan.robot, state, data[rows["true_wrench"]]))


def _BeamForces(robot, state: np.ndarray, wrench_W: np.ndarray) -> np.ndarray:
    """(K,) beam-axis pressing force of the wrenches (6, K) at the probe poses of ``state``."""
    plant = robot.plant
    ctx = plant.CreateDefaultContext()
    out = np.empty(state.shape[1])
    for k in range(state.shape[1]):
        plant.SetPositions(ctx, state[:7, k])
        R_WP = plant.CalcRelativeTransform(ctx, plant.world_frame(), robot.tip_frame).rotation()
        out[k] = ContactForceFromWrench(wrench_W[:, k], R_WP.matrix())
    return out


def SimulateScan(scenario, plan: ScanPlan, *, impedance: ImpedanceConfig | None = None,
                 safety: SafetyConfig | None = None, end_time_s: float | None = None,
                 scan: ScanDiagram | None = None, prepare=None,
                 force_sensor: ForceSensorConfig | None = None) -> tuple[ScanLogs, ScanDiagram]:
    """Simulates the closed loop until the plan is done (or ``end_time_s``).

    ``prepare(scan, simulator)`` may fix inputs (e-stop, timestamps) before the run.
    ``force_sensor``: see ``MakeScanDiagram`` (its noise is seeded from the config's seed).
    """
    scan = scan or MakeScanDiagram(scenario, plan, impedance=impedance, safety=safety,
                                   force_sensor=force_sensor)
    simulator = Simulator(scan.diagram)
    ApplySimulatorConfig(scenario.simulator_config, simulator)
    if scan.force_noise is not None:
        SeedForceSensorNoise(scan.force_noise, simulator.get_mutable_context(),
                             scan.force_sensor.seed)
    if prepare is not None:
        prepare(scan, simulator)
    simulator.Initialize()
    context = simulator.get_mutable_context()
    source_context = scan.source.GetMyContextFromRoot(context)
    phase_port = scan.source.GetOutputPort("phase")
    # Upper bound on the duration: every phase plus generous descend and lift-off time.
    c = plan.config
    limit = end_time_s if end_time_s is not None else (
        plan.approach.duration + (c.hover_distance_m + c.max_descend_m) / c.descend_speed_m_s
        + plan.scan.duration + c.liftoff_duration_s + 5.0 + plan.home.duration)
    start = time.perf_counter()
    clock = [(context.get_time(), 0.0, phase_port.Eval(source_context)[0])]
    while context.get_time() < limit - 1e-9:
        simulator.AdvanceTo(min(context.get_time() + 0.5, limit))
        phase = phase_port.Eval(source_context)[0]
        clock.append((context.get_time(), time.perf_counter() - start, phase))
        if end_time_s is None and phase == Phase.DONE:
            break
    wall = time.perf_counter() - start
    logs = CollectLogs(scan, context, wall)
    logs.clock = np.array(clock)
    return logs, scan


def WriteForceLog(logs: ScanLogs, path: "str | Path") -> None:
    """CSV ``t,phase,force_N,target_N,true_force_N``, one row per control tick: ``force_N`` is
    what the controller saw, ``true_force_N`` the contact result (equal with an ideal sensor)."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    with path.open("w", newline="") as f:
        writer = csv.writer(f)
        writer.writerow(["t", "phase", "force_N", "target_N", "true_force_N"])
        for t, p, fN, tN, trueN in zip(logs.t, logs.phase, logs.force_N, logs.target_N,
                                       logs.true_force_N):
            writer.writerow([f"{t:.4f}", PHASE_NAMES[int(p)], f"{fN:.5f}", f"{tN:.3f}",
                             f"{trueN:.5f}"])


@dataclasses.dataclass
class ScanMetrics:
    """Figures of the scan phase (against the command)."""

    force_rms_N: float          # RMS of seen force - target (what the controller saw)
    force_max_err_N: float      # max |seen force - target|
    tangential_rms_m: float     # RMS of the probe-frame x, y position error
    orientation_rms_deg: float  # RMS of the orientation error angle
    scan_ticks: int
    true_force_rms_N: float = float("nan")      # RMS of true contact force - target
    true_force_max_err_N: float = float("nan")  # max |true contact force - target|


def MeasureScan(scenario, logs: ScanLogs, *, settle_s: float = 0.0) -> ScanMetrics:
    """Scan-phase figures (every scan tick; ``settle_s`` would exclude the first seconds)."""
    scan = logs.phase == Phase.SCAN
    if not np.any(scan):
        return ScanMetrics(np.nan, np.nan, np.nan, np.nan, 0)
    t0 = logs.t[scan][0]
    rows = np.where(scan & (logs.t >= t0 + settle_s))[0]
    err = logs.force_N[rows] - logs.target_N[rows]
    true_err = logs.true_force_N[rows] - logs.target_N[rows]
    robot = MakeRobotModel(scenario)
    plant = robot.plant
    ctx = plant.CreateDefaultContext()
    tangential, angles = [], []
    for k in rows:
        plant.SetPositions(ctx, logs.state[:7, k])
        X = plant.CalcRelativeTransform(ctx, plant.world_frame(), robot.tip_frame)
        R_d = logs.command[cmd.R_WPD, k].reshape(3, 3)
        e = R_d.T @ (X.translation() - logs.command[cmd.P_WPD, k])
        tangential.append(e[:2])
        R = R_d.T @ X.rotation().matrix()
        angles.append(np.arccos(np.clip((np.trace(R) - 1) / 2, -1, 1)))
    tangential = np.array(tangential)
    return ScanMetrics(
        force_rms_N=float(np.sqrt(np.mean(err**2))), force_max_err_N=float(np.max(np.abs(err))),
        tangential_rms_m=float(np.sqrt(np.mean(np.sum(tangential**2, axis=1)))),
        orientation_rms_deg=float(np.degrees(np.sqrt(np.mean(np.square(angles))))),
        scan_ticks=len(rows), true_force_rms_N=float(np.sqrt(np.mean(true_err**2))),
        true_force_max_err_N=float(np.max(np.abs(true_err))))
