"""One autonomous scan of a virtual volunteer, end to end, and its run folder.

``RunScanCase(volunteer, elbow_deg, out_dir)`` builds ``MakeScanPipeline``, simulates it until
the scan is done (or stopped), and writes the run folder::

    RUN/config.yaml          ScanPipelineConfig, everything resolved (rerun with --config)
    RUN/camera/              the frame the plan was made on: color.png, depth.npy (m, NaN
                             invalid), X_BC.yaml
    RUN/registration/        poses.csv (x,y,z,qw,qx,qy,qz of X_BP, base B), truth.csv (the
                             volunteer's skin trajectory, the paper's rule), errors.csv
                             (cross-track and pointwise error per pose, m)
    RUN/ultrasound/          the frame folder (frames/, masks/ by the OF-UNet, masks_truth/ and
                             vessel_ids/ of the simulator, frames.csv, image.json, X_PI.yaml)
    RUN/force_log.csv        one row per control tick (drake_us.scan.simulate.WriteForceLog)
    RUN/reconstruction/      drake-us reconstruct's outputs over the measured stretch, against
                             the volunteer's vessels/radial.csv (the "MRI")
    RUN/report.json          the figures (REPORT_KEYS) and status
    RUN/report.html          self-contained report (when drake_us.scan.report is present)
    RUN/replay.html          Meshcat's recording (with ``replay=True``)

``status`` is ``completed`` or why not (``registration failed: ...``, ``planning refused:
...``, ``stopped by the operator``, ``artery lost: ...``, ``patient moved: ...``,
``supervisor: ...``, ``timeout``).
Where the robot never moved, the report says so (``robot_moved`` false).
"""

from __future__ import annotations

import dataclasses
import json
import logging
import math
import signal
import sys
import time
from pathlib import Path

import numpy as np

from drake_us.errors import DrakeUsError
from drake_us.scan.config import ScanPipelineConfig

_log = logging.getLogger(__name__)

# The figures every report.json holds (NaN -> null where a stage did not run).
REPORT_KEYS = ("cross_track_mean_mm", "cross_track_max_mm", "along_track_mean_mm",
               "force_rms_N", "force_max_err_N", "visible_fraction", "radius_error_mean_mm",
               "radius_error_max_mm", "realtime_factor", "status")
# The stretch of radial artery a scan is measured on (the paper: 70 mm, fourteen 5 mm
# sub-segments), starting this far distal of the artery's proximal end (the elbow crease).
MEASURED_START_M = 0.010
MEASURED_LENGTH_M = 0.070


class _Interrupt:
    """SIGINT while a scan runs: the first asks the scan to lift off and stop; the handler is
    put back afterwards."""

    def __init__(self):
        self.requested = False
        self._old = None

    def __enter__(self):
        try:
            self._old = signal.signal(signal.SIGINT, self._Handle)
        except ValueError:   # not the main thread (a Dask worker): no signal handling
            self._old = None
        return self

    def _Handle(self, signum, frame):
        if self.requested:
            raise KeyboardInterrupt
        self.requested = True

    def __exit__(self, *exc):
        if self._old is not None:
            signal.signal(signal.SIGINT, self._old)


def VolunteerTruth(volunteer: str, elbow_deg: float, cache_dir: "Path | None" = None) -> Path:
    """The volunteer's atlas folder (``drake-us volunteer``: the "MRI", vessels/radial.csv in A),
    built once per volunteer and elbow angle in a cache folder."""
    import contextlib
    import io

    from drake_us.cli import main as drake_us
    from drake_us.paths import CacheDir

    folder = (cache_dir or CacheDir() / "volunteers") / f"{volunteer}_{elbow_deg:g}_{_AtlasCodeHash()}"
    if (folder / "vessels" / "radial.csv").is_file():
        return folder
    with contextlib.redirect_stdout(io.StringIO()):
        rc = drake_us(["volunteer", "--id", volunteer, "--elbow-deg", f"{elbow_deg:g}", "--out",
                       str(folder), "--no-report"])
    if rc != 0:
        raise DrakeUsError(f"could not build volunteer {volunteer} at {elbow_deg:g} deg")
    return folder


def _AtlasCodeHash() -> str:
    """8 hex digits of the atlas code (anatomy model and pipeline): a cached volunteer built by
    other code is rebuilt, not reused."""
    import hashlib

    root = Path(__file__).resolve().parent.parent / "atlas"
    digest = hashlib.sha1()
    for path in sorted(root.rglob("*.py")):
        digest.update(path.read_bytes())
    return digest.hexdigest()[:8]


def _WithFields(config: ScanPipelineConfig, fields: dict) -> ScanPipelineConfig:
    """``config`` with the named top-level fields set from plain values (YAML types). The case's
    own volunteer and elbow angle come from its arguments: naming them here is refused, as any
    name that is no field is, rather than overwritten."""
    from drake_us.yaml_config import ConfigWithFields

    names = {f.name for f in dataclasses.fields(ScanPipelineConfig)} - {"volunteer", "elbow_deg"}
    unknown = sorted(set(fields) - names)
    if unknown:
        raise DrakeUsError(f"unknown scan option(s) {', '.join(unknown)}: a case option is a "
                           "RunScanCase keyword (replay, dry_run) or a ScanPipelineConfig field "
                           f"({', '.join(sorted(names))}); the volunteer and the elbow angle are "
                           "the case's own")
    return ConfigWithFields(config, fields, what="scan option(s)")


def RunScanCase(volunteer: str, elbow_deg: float, out_dir, *, config: ScanPipelineConfig | None = None,
                replay: bool = False, meshcat=None, progress: bool = True, dry_run: bool = False,
                **config_fields) -> dict:
    """Runs one scan (see the module docstring); returns the report dictionary. Errors a user
    can cause before anything moves (a bad config, an unknown volunteer) raise DrakeUsError; a
    scan that cannot go on ends with its status in the report instead.

    ``config_fields``: ScanPipelineConfig fields set over ``config`` (``drake-us evaluate
    --case-option patient_shift_W=[0.1,0,0]``), read as YAML against the schema; a name that is
    no field is refused rather than dropped.

    ``dry_run``: the hardware dry run rehearsed in simulation (MakeScanPipeline's ``dry_run``):
    the path is flown ``config.hardware.dry_run_lift_m`` above the skin and never touches, so
    the report has no force-tracking or reconstruction figures; ``true_force_max_N`` says what
    the patient felt (0 when nothing touched)."""
    from pydrake.common.yaml import yaml_dump_typed
    from pydrake.systems.analysis import ApplySimulatorConfig, Simulator

    from drake_us.atlas.anatomy import SUBJECT_IDS
    from drake_us.control.force_sensor import SeedForceSensorNoise
    from drake_us.paths import DEFAULT_SCENARIO_FILE
    from drake_us.scan.pipeline import MakeScanPipeline, MakeSimulatedPatient
    from drake_us.scenario import LoadScenario

    config = dataclasses.replace(config) if config is not None else ScanPipelineConfig()
    if config_fields:
        config = _WithFields(config, config_fields)
    config.volunteer, config.elbow_deg = volunteer, float(elbow_deg)
    if volunteer not in SUBJECT_IDS:
        raise DrakeUsError(f"--volunteer must be one of {', '.join(SUBJECT_IDS)}, got {volunteer!r}")
    if not (math.isfinite(config.elbow_deg) and 60.0 <= config.elbow_deg <= 180.0):
        raise DrakeUsError(f"--elbow-deg must lie in [60, 180], got {elbow_deg}")
    _OneThreadPerWorker()
    out = Path(out_dir).resolve()
    out.mkdir(parents=True, exist_ok=True)
    (out / "config.yaml").write_text(yaml_dump_typed(config))
    scenario = LoadScenario(filename=str(DEFAULT_SCENARIO_FILE), scenario_name="SimScan")
    shift = np.asarray(config.patient_shift_W, dtype=float)
    if shift.shape != (3,) or not np.all(np.isfinite(shift)) or np.linalg.norm(shift) > 0.3:
        raise DrakeUsError(f"patient_shift_W must be 3 finite values within 0.3 m, got {config.patient_shift_W}")
    if np.any(shift):
        from drake_us.planning.reach import ShiftedScenario

        scenario = ShiftedScenario(scenario, shift)
    # The plant steps with the control loop (a finer plant step would only be sampled by it).
    scenario.plant_config.time_step = config.impedance.period_s
    scenario.simulator_config.max_step_size = config.impedance.period_s
    patient = MakeSimulatedPatient(config, scenario, out / "patient")
    if replay and meshcat is None:
        from pydrake.geometry import Meshcat

        meshcat = Meshcat()
    recording = None
    if meshcat is not None and replay:
        recording = _StartReplay(meshcat)
    pipe = MakeScanPipeline(scenario, config, patient, ultrasound_dir=out / "ultrasound", meshcat=meshcat,
                            dry_run=dry_run)
    simulator = Simulator(pipe.diagram)
    ApplySimulatorConfig(scenario.simulator_config, simulator)
    context = simulator.get_mutable_context()
    if pipe.loop.force_noise is not None:
        SeedForceSensorNoise(pipe.loop.force_noise, context, config.seed + config.force_sensor.seed)
    pipe.diagram.GetInputPort("stop_request").FixValue(context, [0.0])
    pipe.diagram.GetInputPort("estop").FixValue(context, [0.0])
    simulator.Initialize()
    report = {"volunteer": volunteer, "elbow_deg": float(elbow_deg), "status": "running"}
    if dry_run:
        report["dry_run"] = True
    status, clock, wall = RunScanLoop(simulator, pipe, config, out, f"{volunteer} {elbow_deg:g} deg",
                                      progress=progress)
    pipe.recorder.Close()
    report["status"] = status
    report.update(_Figures(config, scenario, patient, pipe, context, out, wall, clock,
                           reconstruct=not dry_run))
    if recording is not None:
        _StopReplay(meshcat, pipe, context.get_time(), out / "replay.html")
    elif pipe.drawer is not None:
        pipe.drawer.Finish(context.get_time())
    _WriteReport(out, report)
    return report


def RunScanLoop(simulator, pipe, config: ScanPipelineConfig, out: Path, label: str, *,
                progress: bool = True) -> tuple:
    """Advances the initialized scan ``pipe`` (simulated, or on hardware in real time) until the
    scan is done, stopped, refused or out of time, and saves the camera frame the registration
    was given to ``out/camera``. Ctrl-C asks the scan to lift off and stop. Returns ``(status,
    clock, wall_s)``: the status line, the (N, 3) rows ``t, wall s, phase`` of each step, and the
    wall-clock seconds it took."""
    from drake_us.planning.command import PHASE_NAMES, Phase
    from drake_us.planning.planner_system import PlanStatus

    context = simulator.get_mutable_context()

    def Sub(system):
        return system.GetMyContextFromRoot(context)

    stop_port = pipe.diagram.GetInputPort("stop_request")
    phase_port = pipe.loop.source.GetOutputPort("phase")
    status_port = pipe.loop.supervisor.GetOutputPort("status")
    status, clock, camera_saved = None, [], False
    start = time.perf_counter()
    step = 0.25
    expected = None
    with _Interrupt() as interrupt:
        while True:
            t = context.get_time()
            if t >= config.max_sim_s:
                status = "timeout"
                break
            simulator.AdvanceTo(t + (0.01 if not camera_saved else step))
            t = context.get_time()
            phase = int(phase_port.Eval(Sub(pipe.loop.source))[0])
            clock.append((t, time.perf_counter() - start, phase))
            registration = pipe.registration.Held(Sub(pipe.registration))
            planner = pipe.planner.Held(Sub(pipe.planner))
            # Once the registration has its frame (on hardware the look waits for the camera).
            if not camera_saved and registration.request > 0:
                _SaveCamera(pipe, Sub(pipe.camera), out / "camera")
                camera_saved = True
            if phase == Phase.WAIT:
                if registration.request > 0 and not registration.converged:
                    status = f"registration failed: {registration.message}"
                    break
                if planner.status == PlanStatus.FAILED:
                    status = f"planning refused: {planner.message}"
                    break
            elif expected is None and planner.plan is not None:
                p = planner.plan
                c = p.config
                expected = t + p.approach.duration + c.hover_distance_m / c.descend_speed_m_s + \
                    c.settle_time_s + p.scan.duration + c.liftoff_duration_s + p.home.duration
            mode = int(status_port.Eval(Sub(pipe.loop.supervisor))[0])
            if mode != 0 and status is None:
                from drake_us.control.safety import REASON_TEXT, Reason

                reason = int(status_port.Eval(Sub(pipe.loop.supervisor))[1])
                status = f"supervisor: {REASON_TEXT.get(Reason(reason), reason)}"
                # Let the hold / retract play out for a moment, then end.
                simulator.AdvanceTo(context.get_time() + 0.5)
                break
            if interrupt.requested and stop_port.Eval(context)[0] < 0.5:
                _log.warning("t=%.3f s: interrupted: lifting off and stopping", t)
                stop_port.FixValue(context, [1.0])
            if progress:
                pct = 0.0 if expected is None else min(100.0, 100.0 * t / expected)
                sys.stderr.write(f"\rscan {label}: {PHASE_NAMES[phase]:<8} "
                                 f"{pct:5.1f} %  (t = {t:6.2f} s)")
                sys.stderr.flush()
            if phase == Phase.DONE:
                centering_stop = pipe.centering.GetOutputPort("stop").Eval(Sub(pipe.centering))[0]
                motion = pipe.motion_monitor.Held(Sub(pipe.motion_monitor)).verdict
                if interrupt.requested:
                    status = "stopped by the operator"
                elif motion.moved:
                    status = f"patient moved: {motion.message}"
                elif centering_stop > 0.5 and not pipe.dry_run:  # a dry run's centering steers nothing
                    status = "artery lost: the tracking found no artery in too many frames in a row"
                else:
                    status = "completed"
                break
    if progress:
        sys.stderr.write("\n")
    return status, np.array(clock), time.perf_counter() - start


def _OneThreadPerWorker() -> None:
    """The scan runs the plant on the main thread and the imaging and the segmentation on one
    worker thread each; intra-op thread pools of their own (torch, numba) would only fight over
    the same cores."""
    import torch

    torch.set_num_threads(1)
    try:
        import numba

        numba.set_num_threads(1)
    except (ImportError, ValueError):
        pass


def _StartReplay(meshcat):
    from drake_us.scan.meshcat_scene import SetScanView
    from drake_us.scan.replay import StartReplayRecording

    SetScanView(meshcat)
    StartReplayRecording(meshcat)
    return True


def _StopReplay(meshcat, pipe, t_end_s: float, path: Path) -> None:
    from drake_us.scan.meshcat_scene import LIVE_ULTRASOUND_PATH
    from drake_us.scan.replay import WriteReplayHtml

    if pipe.drawer is not None:
        pipe.drawer.Finish(t_end_s)
    WriteReplayHtml(meshcat, path, live_only_paths=(LIVE_ULTRASOUND_PATH,))


def _SaveCamera(pipe, camera_context, folder: Path) -> None:
    import cv2

    from drake_us.calibration import Calibration, SaveCalibration

    folder.mkdir(parents=True, exist_ok=True)
    rgb = np.array(pipe.camera.GetOutputPort("color_image").Eval(camera_context).data)[..., :3]
    cv2.imwrite(str(folder / "color.png"), cv2.cvtColor(rgb.astype(np.uint8), cv2.COLOR_RGB2BGR))
    depth = np.array(pipe.camera.GetOutputPort("depth_image").Eval(camera_context).data)[..., 0]
    depth = np.where(depth > 0, depth, np.nan).astype(np.float32)
    np.save(folder / "depth.npy", depth)
    X_BC = pipe.camera.GetOutputPort("X_BC").Eval(camera_context)
    SaveCalibration(folder / "X_BC.yaml", Calibration(X=X_BC, parent="B", child="C",
                                                      method="the station's camera calibration"))


def _Figures(config, scenario, patient, pipe, context, out: Path, wall_s: float, clock, *,
             reconstruct: bool = True) -> dict:
    """Every figure of the report from the logs, the recorded folder and the truth
    (``reconstruct`` False: no reconstruction, a dry run images air)."""
    from drake_us.registration.atlas_source import SkinTrajectory
    from drake_us.registration.evaluation import CrossTrack

    figures, logs, metrics = TruthFreeFigures(scenario, pipe, context, out, wall_s, clock)
    # Registration against the volunteer's own skin trajectory.
    held = pipe.registration.Held(pipe.registration.GetMyContextFromRoot(context))
    if held.converged and len(held.poses):
        reg = out / "registration"
        X = patient.X_BA
        truth_B = (X @ SkinTrajectory(patient.arm).T).T
        np.savetxt(reg / "truth.csv", truth_B, delimiter=",", header="x,y,z", comments="")
        cross = CrossTrack(held.poses[:, :3], truth_B)
        # Pointwise (along the arm as well): each point against the truth's point at the same
        # place relative to the joints (registration.evaluation.PointwiseTruth).
        from drake_us.registration.atlas_source import ATLAS_SUBJECT, ArmModelOf
        from drake_us.registration.evaluation import Pointwise, PointwiseTruth

        own_A = PointwiseTruth(pipe.registration.path_S[held.kept], ArmModelOf(ATLAS_SUBJECT, 180.0),
                               SkinTrajectory(patient.arm), patient.arm)
        pointwise = Pointwise(held.poses[:, :3], (X @ own_A.T).T)
        np.savetxt(reg / "errors.csv", np.column_stack([cross, pointwise]), delimiter=",",
                   header="cross_track_m,pointwise_m", comments="")
        figures["cross_track_mean_mm"] = float(cross.mean() * 1e3)
        figures["cross_track_max_mm"] = float(cross.max() * 1e3)
        figures["along_track_mean_mm"] = float(pointwise.mean() * 1e3)
        figures["along_track_max_mm"] = float(pointwise.max() * 1e3)
    if metrics is not None:
        figures["true_force_rms_N"] = metrics.true_force_rms_N
        figures["tangential_rms_mm"] = metrics.tangential_rms_m * 1e3
    # The recorded folder, read once for the figures from the simulator's truth.
    folder, scan = _ScanFolder(out, logs)
    if folder is not None and scan.any():
        figures.update(_ArteryOffset(out, folder, scan))
        if reconstruct:
            figures.update(_Reconstruction(config, patient, folder, scan, out))
    return figures


def TruthFreeFigures(scenario, pipe, context, out: Path, wall_s: float, clock) -> tuple:
    """The figures a scan gives without any truth (on hardware as in simulation): timing,
    whether the robot moved, the registration's message and poses (``out/registration/
    poses.csv``), the force error against the target as the controller saw the force, the
    scan frames with the artery found; writes ``out/force_log.csv``. Returns ``(figures,
    logs, metrics)``: the figures that need a truth NaN, and the scan phase's ScanMetrics
    (None without a scan phase)."""
    from drake_us.planning.command import Phase
    from drake_us.scan.simulate import CollectLogs, MeasureScan, WriteForceLog

    figures = {k: float("nan") for k in REPORT_KEYS if k != "status"}
    sim_s = context.get_time()
    figures["sim_s"] = float(sim_s)
    figures["wall_s"] = float(wall_s)
    figures["realtime_factor"] = float(sim_s / wall_s) if wall_s > 0 else float("nan")
    logs = CollectLogs(pipe.loop, context, wall_s)
    logs.clock = clock
    WriteForceLog(logs, out / "force_log.csv")
    q = logs.state[:7]
    figures["robot_moved"] = bool(np.max(np.abs(q - q[:, :1])) > 1e-3) if q.size else False
    if clock.size:
        figures["scan_realtime_factor"] = logs.PhaseRealtimeFactor(Phase.SCAN)
    held = pipe.registration.Held(pipe.registration.GetMyContextFromRoot(context))
    figures["registration_message"] = held.message
    planner = pipe.planner.Held(pipe.planner.GetMyContextFromRoot(context))
    figures["poses_turned_to_max_tilt"] = int(planner.turned_poses)
    if planner.plan is not None:
        figures["planned_scan_s"] = float(planner.plan.scan.duration)
    if held.converged and len(held.poses):
        reg = out / "registration"
        reg.mkdir(exist_ok=True)
        np.savetxt(reg / "poses.csv", held.poses, delimiter=",", header="x,y,z,qw,qx,qy,qz", comments="")
        figures["path_rows_clipped"] = int(len(pipe.registration.path_S) - len(held.kept))
    if logs.true_force_N.size:
        # Over the whole run, faults included: what the patient felt at most.
        figures["true_force_max_N"] = float(np.max(logs.true_force_N))
    motion = pipe.motion_monitor.Held(pipe.motion_monitor.GetMyContextFromRoot(context)).verdict
    figures["patient_motion_max_fraction"] = float(motion.max_fraction)
    metrics = MeasureScan(scenario, logs) if np.any(logs.phase == Phase.SCAN) else None
    if metrics is not None:
        figures["force_rms_N"] = metrics.force_rms_N
        figures["force_max_err_N"] = metrics.force_max_err_N
    figures.update(_VisibleFraction(out, logs))
    return figures, logs, metrics


def _ScanFrames(folder, logs) -> np.ndarray:
    """(N,) bool: the frames taken during the scan phase."""
    from drake_us.planning.command import Phase

    k = np.clip(np.searchsorted(logs.t, folder.t_s), 0, len(logs.t) - 1)
    return logs.phase[k] == Phase.SCAN


def _MeasuredStretch(folder, patient) -> np.ndarray:
    """(N,) bool: frames whose probe lies over the measured stretch of the radial artery."""
    from scipy.spatial import cKDTree

    centre_A = patient.arm.VesselCenterline("radial_artery", spacing_m=0.5e-3)[::-1, :3]
    arc = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(centre_A, axis=0), axis=1))])
    X_AB = patient.X_BA.inverse()
    p_A = folder.pose_rows[:, :3] @ X_AB.rotation().matrix().T + X_AB.translation()
    d, j = cKDTree(centre_A).query(p_A)
    s = arc[j]
    return (s >= MEASURED_START_M) & (s <= MEASURED_START_M + MEASURED_LENGTH_M) & (d < 0.02)


def _ScanFolder(out: Path, logs) -> tuple:
    """(the recorded frame folder, (N,) bool its scan-phase frames), or (None, why not)."""
    from drake_us.imaging.frame_folder import LoadFrameFolder

    us = out / "ultrasound"
    if not (us / "frames.csv").is_file():
        return None, ""
    try:
        folder = LoadFrameFolder(us, require_masks=True)
    except DrakeUsError as e:
        return None, str(e)
    return folder, _ScanFrames(folder, logs)


def _VisibleFraction(out: Path, logs) -> dict:
    """Frame counts and the fraction of scan frames whose predicted mask holds the artery."""
    folder, scan = _ScanFolder(out, logs)
    if folder is None:
        return {"imaging_message": scan} if scan else {}
    figures = {"frames": int(len(folder.t_s)), "scan_frames": int(scan.sum())}
    if not scan.any():
        return figures
    import cv2

    found = np.array([cv2.imread(str(folder.mask_paths[i]), cv2.IMREAD_GRAYSCALE).any()
                      for i in np.flatnonzero(scan)])
    figures["visible_fraction"] = float(found.mean())
    return figures


def ArteryOffsetFigures(folder, truth_dir: Path, select: np.ndarray) -> dict:
    """How far a scan kept the artery from under the probe: the lateral offset of the true
    artery's centroid (``truth_dir``: masks named like the frames, the simulator's own) from
    the image centre, over the ``select``-ed frames that show it, mm (mean, 95th percentile,
    max). Beside the registration's cross-track error it says what the image feedback made of
    the planned path. {} when no selected frame shows the artery."""
    import cv2

    sx = folder.geometry.pixel_spacing_m[0]
    centre_px = 0.5 * (folder.geometry.width_px - 1)  # pixel u's centre lies at (u + 0.5) sx
    offsets = []
    for i in np.flatnonzero(select):
        mask = cv2.imread(str(Path(truth_dir) / folder.frame_paths[i].name), cv2.IMREAD_GRAYSCALE)
        if mask is None or not (mask > 127).any():
            continue
        m = cv2.moments((mask > 127).astype(np.uint8), binaryImage=True)
        offsets.append(abs(m["m10"] / m["m00"] - centre_px) * sx)
    if not offsets:
        return {}
    offsets = np.asarray(offsets) * 1e3
    return {"artery_offset_mean_mm": float(offsets.mean()),
            "artery_offset_p95_mm": float(np.percentile(offsets, 95)),
            "artery_offset_max_mm": float(offsets.max())}


def _ArteryOffset(out: Path, folder, scan: np.ndarray) -> dict:
    """ArteryOffsetFigures over the recorded ``scan`` frames (simulation: masks_truth/)."""
    truth_dir = out / "ultrasound" / "masks_truth"
    if not truth_dir.is_dir():
        return {}
    return ArteryOffsetFigures(folder, truth_dir, scan)


def _Reconstruction(config, patient, folder, scan: np.ndarray, out: Path) -> dict:
    """The reconstruction over the measured stretch of the recorded ``folder``'s ``scan``
    frames against the volunteer's "MRI"."""
    from drake_us.reconstruction.config import ReconstructionConfig
    from drake_us.reconstruction.reconstruct import RunReconstruction

    figures = {}
    us = out / "ultrasound"
    select = scan & _MeasuredStretch(folder, patient)
    figures["measured_frames"] = int(select.sum())
    if select.sum() < 10:
        figures["reconstruction_message"] = "fewer than 10 frames over the measured stretch"
        return figures
    truth = VolunteerTruth(config.volunteer, config.elbow_deg)
    from drake_us.calibration import Calibration, SaveCalibration

    SaveCalibration(out / "ultrasound" / "X_BA.yaml", Calibration(
        X=patient.X_BA, parent="B", child="A", method="the scenario's patient pose (simulation)"))
    try:
        rec = RunReconstruction(us, out / "reconstruction", config=ReconstructionConfig(),
                                truth_path=truth / "vessels" / "radial.csv",
                                truth_pose_path=out / "ultrasound" / "X_BA.yaml", select=select)
    except DrakeUsError as e:
        figures["reconstruction_message"] = str(e)
        return figures
    for key in ("radius_error_mean_mm", "radius_error_max_mm", "radius_mean_mm", "length_mm"):
        figures[key] = rec.get(key, float("nan"))
    figures["surface_within_0_4mm"] = rec.get("after_icp", {}).get("surface_within_0_4mm", float("nan"))
    figures["surface_within_0_4mm_unaligned"] = rec.get("surface_within_0_4mm", float("nan"))
    return figures


def _Clean(value):
    if isinstance(value, float) and not math.isfinite(value):
        return None
    if isinstance(value, (np.floating, np.integer)):
        return _Clean(value.item())
    if isinstance(value, dict):
        return {k: _Clean(v) for k, v in value.items()}
    return value


def _WriteReport(out: Path, report: dict) -> None:
    (out / "report.json").write_text(json.dumps(_Clean(report), indent=1) + "\n")
    try:
        from drake_us.scan.report import WriteReportHtml
    except ImportError:
        return
    try:
        WriteReportHtml(out)
    except Exception as e:  # noqa: BLE001 - the run folder stays whole without its HTML page
        _log.warning("report.html not written: %s", e)
