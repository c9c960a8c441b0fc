"""Everything ``drake-us scan --volunteer`` can be told: one typed YAML file (``--config``).

``LoadScanPipelineConfig(path)`` reads it through ``yaml_load_typed``; keys left out keep the
defaults. ``RUN/config.yaml`` of a run is this file with everything resolved, so a run can be
repeated with ``--config RUN/config.yaml``. Example (any subset)::

    volunteer: V2
    elbow_deg: 120.0
    scan: {target_force_N: 4.0, timing: {scan_speed_m_s: 0.008}}
    centering: {sigma: 0.8}
    faults: {ultrasound_drop_start_s: 5.0, ultrasound_drop_s: 0.5}
    # or: faults: {arm_move_m: 0.02, arm_move_start_s: 3.0}
"""

# No `from __future__ import annotations`: yaml_load_typed needs real field types.

import dataclasses
import typing
from pathlib import Path

from drake_us.control.force_sensor import ForceSensorConfig
from drake_us.control.hybrid_impedance import ImpedanceConfig
from drake_us.control.safety import SafetyConfig
from drake_us.imaging.config import FrameGrabberConfig, UltrasoundConfig
from drake_us.perception.motion import MotionMonitorConfig
from drake_us.planning.scan_plan import ScanConfig
from drake_us.registration.config import RegistrationConfig
from drake_us.segmentation.config import CenteringConfig
from drake_us.yaml_config import LoadConfigFile


# The scan's control period and, in simulation, the plant's step, s: 500 Hz, as Drake's own
# ManipulationStation steps its iiwa (the paper's controller ran at 100 Hz). Against 1 kHz the
# demo's figures are the same to a few hundredths (force error 0.165 N RMS both, radius error
# 0.011 / 0.030 mm against 0.012 / 0.028 mm) at 70 % of the plant thread's cost
# (benchmarks/scan.py). Set impedance.period_s and safety.period_s to 0.001 for 1 kHz.
PIPELINE_CONTROL_PERIOD_S = 0.002


def _PipelineImpedance() -> ImpedanceConfig:
    return ImpedanceConfig(period_s=PIPELINE_CONTROL_PERIOD_S)


def _PipelineSafety() -> SafetyConfig:
    # The ultrasound watchdog is the scan's own (it pauses the path when frames stop, see
    # ScanPipelineConfig.frame_timeout_s); the supervisor's is the last line behind it: a grabber
    # frozen for 2 s holds the robot for good.
    return SafetyConfig(image_deadline_s=2.0, period_s=PIPELINE_CONTROL_PERIOD_S)


def _PipelineCentering() -> CenteringConfig:
    # Frames between an image's acquisition and the centering update that reads its mask: the
    # simulated scanner outputs each frame one period after it is taken, the segmenter's
    # result for it comes one period after that (both run on worker threads beside the plant),
    # and the centering reads it at its next update.
    return CenteringConfig(image_latency_frames=3)


@dataclasses.dataclass
class FaultConfig:
    """Faults the simulation can inject (tests and demonstrations); all off by default."""

    # The camera delivers no frame at planning (depth all invalid, as an unplugged camera).
    camera_missing: bool = False
    # Ultrasound frames stop for ultrasound_drop_s from ultrasound_drop_start_s after the scan
    # phase began (s; a duration of 0 = no drop).
    ultrasound_drop_start_s: float = 0.0
    ultrasound_drop_s: float = 0.0
    # The registration gets the atlas's path but no arm (its target cloud is emptied).
    registration_fails: bool = False
    # A registration error: the registered path moved this far across the artery (along each
    # probe pose's x axis, the image's lateral direction) before planning, m.
    path_lateral_offset_m: float = 0.0
    # The patient moves: the arm slides arm_move_m along arm_move_direction_W (world frame; the
    # default is sideways across the table) over arm_move_duration_s (minimum jerk), starting
    # arm_move_start_s after the scan phase began (m, s; 0 m = the arm stays still).
    arm_move_m: float = 0.0
    arm_move_start_s: float = 3.0
    arm_move_duration_s: float = 0.5
    arm_move_direction_W: typing.List[float] = dataclasses.field(default_factory=lambda: [1.0, 0.0, 0.0])


@dataclasses.dataclass
class HardwareConfig:
    """The real station (``drake-us scan --hardware``); unused in simulation."""

    # The scanner's video output through an OpenCV frame grabber: where the B-mode image sits in
    # the video, the size it is resized to and the frame rate (--ultrasound-device /
    # --ultrasound-video override its device). Pixel spacing follows from the ultrasound
    # section: the probe's array spans the columns, image.depth_m the rows.
    frame_grabber: FrameGrabberConfig = dataclasses.field(default_factory=FrameGrabberConfig)
    # --dry-run: the registered path is planned this far above the skin along each pose's beam,
    # and followed without contact, m (more than the registration's error, so the probe never
    # touches).
    dry_run_lift_m: float = 0.03
    # The controller's loop_delay_s on the real robot, s: a measured state reaches the torque it
    # causes a few milliseconds later over LCM (status, command, the robot's cycle); the gains
    # are capped for it (drake_us.control.hybrid_impedance).
    controller_loop_delay_s: float = 0.003
    # How long the runner waits for the robot's first IIWA_STATUS and the camera's first frame
    # before anything runs, s of wall-clock time.
    wait_for_devices_s: float = 10.0


@dataclasses.dataclass
class ScanPipelineConfig:
    """One autonomous scan: the patient, and every stage's settings."""

    # Virtual volunteer (V1..V6) and elbow angle in simulation, deg.
    volunteer: str = "V1"
    elbow_deg: float = 140.0
    # Seed of the depth noise, keypoint noise and the force sensor model.
    seed: int = 0
    # Kinect-like depth noise on the simulated camera (perception.camera.DepthNoiseModel).
    camera_noise: bool = True
    # Simulation: the volunteer lies this far (m, world = robot base frame) from the station's
    # patient.X_WA, e.g. where a refused plan asked the arm to be slid ("slide the arm 8 cm
    # away from the robot (by [+0.08, +0.01, 0] m ...)").
    patient_shift_W: typing.List[float] = dataclasses.field(default_factory=lambda: [0.0, 0.0, 0.0])
    # When the camera frame the plan is made on is taken, s of simulated time.
    look_time_s: float = 0.02
    # The scan's own ultrasound watchdog: no new frame for this long pauses the path (the probe
    # holds in place, pressing) until frames come again, s.
    frame_timeout_s: float = 0.15
    # Segmentation network of the tracking (shipped weights): ofunet or unet.
    segmentation_model: str = "ofunet"
    # A checkpoint instead of the shipped weights ("" = shipped).
    segmentation_checkpoint: str = ""
    # Shipped single-frame network that looks again where the tracking network lost the artery
    # (unet, or "" for none); what it finds re-seeds the OF-UNet's prior (segmenter.TrackFrame),
    # and only where a new track would start on it too. At the wrist of V5 at 120 deg, where the
    # radial artery lies 0.9 mm under the skin, the OF-UNet's attention loses it and the scan
    # stopped "artery lost" without this.
    segmentation_fallback_model: str = "unet"
    # The registered probe poses' beams are turned back toward straight down, within their image
    # plane, to at most this tilt before planning (planning.path.LimitBeamTilt), deg: where the
    # paper's rule aims the beam at the arm's flank (the brachial artery high on the upper arm)
    # the station's iiwa cannot reach the hover pose; the centering takes up the sideways shift.
    max_beam_tilt_deg: float = 40.0
    # Largest simulated time, s (a stuck scan ends with status "timeout").
    max_sim_s: float = 400.0
    scan: ScanConfig = dataclasses.field(default_factory=ScanConfig)
    # impedance.period_s is the control loop's period and the simulated plant's step.
    impedance: ImpedanceConfig = dataclasses.field(default_factory=_PipelineImpedance)
    safety: SafetyConfig = dataclasses.field(default_factory=_PipelineSafety)
    force_sensor: ForceSensorConfig = dataclasses.field(default_factory=ForceSensorConfig)
    registration: RegistrationConfig = dataclasses.field(default_factory=RegistrationConfig)
    ultrasound: UltrasoundConfig = dataclasses.field(default_factory=UltrasoundConfig)
    centering: CenteringConfig = dataclasses.field(default_factory=_PipelineCentering)
    # The camera keeps watching the arm while the robot is near it; an arm that left the place
    # it was planned on stops the scan (lift off along the beam).
    motion_monitor: MotionMonitorConfig = dataclasses.field(default_factory=MotionMonitorConfig)
    faults: FaultConfig = dataclasses.field(default_factory=FaultConfig)
    hardware: HardwareConfig = dataclasses.field(default_factory=HardwareConfig)


def LoadScanPipelineConfig(path: "str | Path | None" = None) -> ScanPipelineConfig:
    """Reads a ScanPipelineConfig from YAML (None -> the defaults); bad files raise DrakeUsError."""
    return LoadConfigFile(ScanPipelineConfig, path, what="scan pipeline config")
