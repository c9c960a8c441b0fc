"""The autonomous scan on the real station: ``drake-us scan --hardware``.

``RunHardwareScan(out_dir, ...)`` builds ``MakeScanPipeline`` for a ``Hardware*`` scenario
(torque mode: ``HardwareScan``), waits for the robot's first ``IIWA_STATUS`` and the camera's
first frame, runs the Diagram in real time until the scan is done or stopped (Ctrl-C lifts the
probe off, as in simulation) and writes the run folder as the simulated scan does
(``drake_us.scan.run``): ``config.yaml``, ``camera/``, ``registration/poses.csv``,
``ultrasound/`` (frames and the network's masks; no true masks), ``force_log.csv``,
``report.json`` / ``report.html``. Without a truth the report holds the figures that need none
(force error against the target as the robot's own estimate saw it, the fraction of scan frames
with the artery found, real-time factor, status) and lists the others under
``unavailable_without_truth``.

``dry_run``: the plan is lifted ``config.hardware.dry_run_lift_m`` along each pose's beam and
followed without contact (see ``MakeScanPipeline``): everything runs, the probe never touches.
"""

from __future__ import annotations

import dataclasses
import logging
import math
import time
from pathlib import Path

import numpy as np

from drake_us.errors import DrakeUsError
from drake_us.scan.config import ScanPipelineConfig

_log = logging.getLogger(__name__)

# Report figures that only a truth (the simulated volunteer) gives.
TRUTH_ONLY_KEYS = ("cross_track_mean_mm", "cross_track_max_mm", "along_track_mean_mm",
                   "along_track_max_mm", "true_force_rms_N", "tangential_rms_mm",
                   "radius_error_mean_mm", "radius_error_max_mm", "surface_within_0_4mm")


@dataclasses.dataclass
class HardwareScan:
    """A built hardware scan: its pipeline, simulator (real time or not) and LCM."""

    pipe: object
    simulator: object
    scenario: object
    config: ScanPipelineConfig
    out: Path
    dry_run: bool
    lcm: object


def HardwareScanConfig(config: ScanPipelineConfig | None, *, ultrasound_device: "int | None" = None,
                       ultrasound_video: "str | Path | None" = None) -> ScanPipelineConfig:
    """A copy of ``config`` with the frame grabber's device set from the command line (a device
    index or a video file), checked before anything is built."""
    config = dataclasses.replace(config) if config is not None else ScanPipelineConfig()
    config.hardware = dataclasses.replace(config.hardware)
    grabber = config.hardware.frame_grabber = dataclasses.replace(config.hardware.frame_grabber)
    if ultrasound_device is not None and ultrasound_video is not None:
        raise DrakeUsError("give --ultrasound-device or --ultrasound-video, not both")
    if ultrasound_device is not None:
        if int(ultrasound_device) < 0:
            raise DrakeUsError(f"--ultrasound-device must be a device index >= 0, got {ultrasound_device}")
        grabber.device = str(int(ultrasound_device))
    if ultrasound_video is not None:
        if not Path(ultrasound_video).is_file():
            raise DrakeUsError(f"--ultrasound-video: no video file {ultrasound_video}")
        grabber.device = str(ultrasound_video)
    h = config.hardware
    for name, value, lowest in (("dry_run_lift_m", h.dry_run_lift_m, 0.0),
                                ("wait_for_devices_s", h.wait_for_devices_s, 0.0)):
        if not (math.isfinite(value) and value > lowest):
            raise DrakeUsError(f"hardware.{name} must be a positive number, got {value}")
    if not (math.isfinite(h.controller_loop_delay_s) and h.controller_loop_delay_s >= 0):
        raise DrakeUsError(f"hardware.controller_loop_delay_s must be >= 0, got {h.controller_loop_delay_s}")
    if not (math.isfinite(grabber.frame_rate_Hz) and grabber.frame_rate_Hz > 0
            and grabber.width_px > 0 and grabber.height_px > 0):
        raise DrakeUsError("hardware.frame_grabber needs a positive frame rate and image size")
    return config


def MakeLcm(url_or_params):
    """A DrakeLcm from a URL or DrakeLcmParams; one DrakeUsError when it cannot be opened."""
    from pydrake.lcm import DrakeLcm

    try:
        return DrakeLcm(url_or_params)
    except RuntimeError as e:
        url = getattr(url_or_params, "lcm_url", url_or_params)
        raise DrakeUsError(f"cannot open LCM {url}: {str(e).strip().splitlines()[0]}") from None


def LcmOfScenario(scenario):
    """The DrakeLcm of the bus the scenario's iiwa driver talks on."""
    bus = scenario.iiwa_driver.lcm_bus
    if bus not in scenario.lcm_buses:
        raise DrakeUsError(f"the iiwa driver's lcm_bus '{bus}' is not in the scenario's lcm_buses")
    return MakeLcm(scenario.lcm_buses[bus])


def WaitForDevices(lcm, scenario, timeout_s: float) -> None:
    """Handles LCM until the robot's IIWA_STATUS and the camera's first frame have come (the
    station's subscribers hold them, and the Diagram starts from them); a DrakeUsError saying
    which is missing after ``timeout_s`` of wall-clock time."""
    from drake_us.station import IIWA_STATUS_CHANNEL

    seen = {IIWA_STATUS_CHANNEL: 0, scenario.camera.lcm_channel: 0}
    for channel in seen:
        lcm.Subscribe(channel, lambda data, channel=channel: seen.__setitem__(channel, seen[channel] + 1))
    deadline = time.monotonic() + timeout_s
    while min(seen.values()) == 0 and time.monotonic() < deadline:
        lcm.HandleSubscriptions(50)
    if seen[IIWA_STATUS_CHANNEL] == 0:
        raise DrakeUsError(f"no {IIWA_STATUS_CHANNEL} from the robot within {timeout_s:g} s: is the iiwa "
                           "driver (kuka_driver) running on this LCM bus?")
    if seen[scenario.camera.lcm_channel] == 0:
        raise DrakeUsError(f"no camera frame on {scenario.camera.lcm_channel} within {timeout_s:g} s: start "
                           "`drake-us camera publish` first")


def BuildHardwareScan(scenario, config: ScanPipelineConfig, out_dir, *, lcm=None, dry_run: bool = False,
                      meshcat=None, realtime: bool = True) -> HardwareScan:
    """Builds the hardware scan (run folder ``out_dir``); ``InitializeHardwareScan`` starts it."""
    from pydrake.common.yaml import yaml_dump_typed
    from pydrake.systems.analysis import Simulator

    from drake_us.scan.pipeline import MakeScanPipeline

    if not scenario.hardware:
        raise DrakeUsError("--hardware needs a Hardware* scenario (HardwareScan)")
    if scenario.iiwa_driver.control_mode != "torque_only":
        raise DrakeUsError(f"the scan controller needs the iiwa in torque_only mode; scenario has "
                           f"'{scenario.iiwa_driver.control_mode}' (use HardwareScan)")
    out = Path(out_dir).resolve()
    out.mkdir(parents=True, exist_ok=True)
    (out / "config.yaml").write_text(yaml_dump_typed(config))
    lcm = lcm if lcm is not None else LcmOfScenario(scenario)
    pipe = MakeScanPipeline(scenario, config, None, ultrasound_dir=out / "ultrasound", meshcat=meshcat,
                            lcm=lcm, dry_run=dry_run)
    simulator = Simulator(pipe.diagram)
    if realtime:
        simulator.set_target_realtime_rate(1.0)
    return HardwareScan(pipe=pipe, simulator=simulator, scenario=scenario, config=config, out=out,
                        dry_run=dry_run, lcm=lcm)


def InitializeHardwareScan(scan: HardwareScan) -> None:
    """Waits for the robot's state and the camera's first frame, then initializes the Diagram
    from them; the robot must stand at the scenario's home posture. Nothing is commanded before
    the robot's state is known."""
    pipe, scenario, simulator = scan.pipe, scan.scenario, scan.simulator
    WaitForDevices(scan.lcm, scenario, scan.config.hardware.wait_for_devices_s)
    context = simulator.get_mutable_context()
    pipe.diagram.GetInputPort("stop_request").FixValue(context, [0.0])
    pipe.diagram.GetInputPort("estop").FixValue(context, [0.0])
    simulator.Initialize()
    station = pipe.loop.station
    q = station.GetOutputPort("iiwa.position_measured").Eval(station.GetMyContextFromRoot(context))
    if not np.all(np.isfinite(q)) or not np.any(q):
        raise DrakeUsError("the robot's first IIWA_STATUS holds no joint positions")
    home = np.asarray(scenario.home_position_rad, float)
    if np.max(np.abs(q - home)) > 0.02:
        raise DrakeUsError(f"the robot is not at the scenario's home posture (off by "
                           f"{np.degrees(np.max(np.abs(q - home))):.1f} deg): move it home first")


def FinishHardwareScan(scan: HardwareScan, status: str, clock, wall_s: float, *,
                       replay_meshcat=None) -> dict:
    """Closes the frame folder and writes the truth-free report; returns it."""
    from drake_us.scan.run import TruthFreeFigures, _StopReplay, _WriteReport

    pipe, context = scan.pipe, scan.simulator.get_context()
    pipe.recorder.Close()
    figures, _, _ = TruthFreeFigures(scan.scenario, pipe, context, scan.out, wall_s, clock)
    report = {"hardware": True, "dry_run": bool(scan.dry_run), "status": status}
    report.update({k: v for k, v in figures.items() if k not in TRUTH_ONLY_KEYS})
    report["unavailable_without_truth"] = list(TRUTH_ONLY_KEYS)
    report["truth_note"] = ("no truth on hardware: registration and reconstruction errors need the "
                            "patient's own vessel (e.g. an MRI); run `drake-us reconstruct --frames "
                            "RUN/ultrasound --truth ...` when there is one")
    if replay_meshcat is not None:
        _StopReplay(replay_meshcat, pipe, context.get_time(), scan.out / "replay.html")
    elif pipe.drawer is not None:
        pipe.drawer.Finish(context.get_time())
    _WriteReport(scan.out, report)
    return report


def RunHardwareScan(out_dir, *, scenario, config: ScanPipelineConfig, dry_run: bool = False,
                    lcm=None, meshcat=None, replay: bool = False, progress: bool = True) -> dict:
    """The whole hardware scan in real time (see the module docstring); returns the report."""
    from drake_us.scan.run import RunScanLoop, _StartReplay

    if replay and meshcat is None:
        from pydrake.geometry import Meshcat

        meshcat = Meshcat()
    recording = _StartReplay(meshcat) if (meshcat is not None and replay) else None
    scan = BuildHardwareScan(scenario, config, out_dir, lcm=lcm, dry_run=dry_run, meshcat=meshcat)
    InitializeHardwareScan(scan)
    label = "hardware (dry run)" if dry_run else "hardware"
    status, clock, wall = RunScanLoop(scan.simulator, scan.pipe, config, scan.out, label, progress=progress)
    return FinishHardwareScan(scan, status, clock, wall, replay_meshcat=meshcat if recording else None)
