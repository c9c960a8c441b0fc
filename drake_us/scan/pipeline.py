"""The autonomous scan as one Diagram: camera to torque, with the ultrasound loop closed.

``MakeScanPipeline(scenario, config, patient)`` wires, inside one simulation (or, for the
``Hardware*`` scenarios, one real-time Diagram over LCM: see ``drake_us.scan.hardware``)::

    station.camera.* -> CameraSource -> ArmPerception (+ keypoints) -> RegistrationSystem
        -> ScanPlanner -> ScanTrajectorySource -> HybridImpedanceController -> SafetySupervisor
        -> station.iiwa.torque
    station.body_poses -> probe pose -> SimulatedUltrasoundSource -> ArterySegmenter
        -> CenteringSystem -> ScanTrajectorySource.lateral_correction (and .stop)
    CameraSource (again, while the robot is near the arm) -> PatientMotionMonitor
        -> ScanTrajectorySource.stop
    ultrasound frames + predicted masks (+ the simulator's masks) -> FrameFolderRecorder

On hardware the keypoints come from the depth frame (``DepthKeypoints``), the probe pose from
forward kinematics of ``iiwa.position_measured`` and the frames from the OpenCV frame grabber;
there is no truth (no ``PatientModel``, no true masks).

The phases run in simulated time: look (the camera frame at ``look_time_s``), register and plan
(in unrestricted updates, zero simulated time: the robot holds its home pose, phase ``wait``),
approach, descend, scan, lift-off, home. Nothing outside the simulation decides where the robot
goes. The control loop itself (source, controller, supervisor, force sensor, tick log) is the
one of ``drake_us.scan.diagram``.
"""

from __future__ import annotations

import dataclasses
import logging
from pathlib import Path

import numpy as np
from pydrake.common.value import AbstractValue
from pydrake.math import RigidTransform
from pydrake.systems.framework import Diagram, DiagramBuilder, EventStatus, LeafSystem
from pydrake.systems.primitives import Adder, ConstantValueSource

from drake_us.errors import DrakeUsError
from drake_us.planning.command import Phase
from drake_us.planning.planner_system import ScanPlanner
from drake_us.planning.trajectory_source import ScanTrajectorySource
from drake_us.scan.config import ScanPipelineConfig
from drake_us.scan.diagram import AddControlLoop, ScanDiagram

_log = logging.getLogger(__name__)

# A dry run's hover pose stands at least this far (m) above its lifted path's first pose.
DRY_RUN_MIN_HOVER_M = 0.005


@dataclasses.dataclass
class PatientModel:
    """What the simulation knows of the patient (truth the pipeline itself never reads, except
    through the sensor models: the camera renders the model, the keypoint model projects the
    joints, the ultrasound simulator images the tissue)."""

    arm: object              # drake_us.atlas.anatomy.ArmModel
    sdf: Path                # its Drake model (the station's patient)
    X_BA: RigidTransform     # the arm frame A in the robot base B
    p_BJ: dict               # true joint centres in B


@dataclasses.dataclass
class ScanPipeline:
    """The built diagram and handles to the parts a run reads after (or during) simulation."""

    diagram: Diagram
    loop: ScanDiagram
    camera: LeafSystem
    perception: LeafSystem
    registration: LeafSystem
    planner: ScanPlanner
    ultrasound: LeafSystem
    segmenter: LeafSystem
    centering: LeafSystem
    recorder: LeafSystem
    watchdog: LeafSystem
    motion_monitor: LeafSystem
    # The Meshcat layers of the scan (None without Meshcat).
    drawer: LeafSystem | None = None
    # Built for a dry run (MakeScanPipeline's dry_run): the centering steers nothing.
    dry_run: bool = False


class FrameWatchdog(LeafSystem):
    """``pause`` (1,) = 1 while the newest ultrasound frame is older than ``timeout_s``.

    .. pydrake_system::

        name: FrameWatchdog
        input_ports:
        - ultrasound.timestamp
        output_ports:
        - pause

    Before the first frame (timestamp < 0) nothing pauses. Evaluated by the trajectory source
    every control tick.
    """

    def __init__(self, timeout_s: float):
        super().__init__()
        self._timeout = float(timeout_s)
        self._time_in = self.DeclareVectorInputPort("ultrasound.timestamp", 1)
        self.DeclareVectorOutputPort("pause", 1, self._CalcPause,
                                     prerequisites_of_calc={self.time_ticket(),
                                                            self._time_in.ticket()})

    def _CalcPause(self, context, output):
        stamp = self._time_in.Eval(context)[0]
        stale = stamp >= 0.0 and context.get_time() - stamp > self._timeout
        output.SetAtIndex(0, 1.0 if stale else 0.0)


class UltrasoundDropout(LeafSystem):
    """A fault: passes the frame source's image, timestamp, pose and mask through, except in a
    window of the scan phase where it holds the last ones (frames stop coming).

    .. pydrake_system::

        name: UltrasoundDropout
        input_ports:
        - ultrasound.image
        - ultrasound.timestamp
        - ultrasound.X_BP
        - ultrasound.mask
        - phase
        output_ports:
        - ultrasound.image
        - ultrasound.timestamp
        - ultrasound.X_BP
        - ultrasound.mask

    The window starts ``start_s`` after the trajectory source entered the scan phase and lasts
    ``duration_s``; what is passed on lives in abstract state (as numpy arrays), refreshed every
    ``period_s``.
    """

    def __init__(self, start_s: float, duration_s: float, period_s: float, width_px: int, height_px: int):
        super().__init__()
        from pydrake.systems.sensors import ImageGrey8U

        self._start, self._duration = float(start_s), float(duration_s)
        blank = np.zeros((height_px, width_px), np.uint8)
        image_model = AbstractValue.Make(ImageGrey8U(width_px, height_px))
        self._image_in = self.DeclareAbstractInputPort("ultrasound.image", image_model)
        self._time_in = self.DeclareVectorInputPort("ultrasound.timestamp", 1)
        self._pose_in = self.DeclareAbstractInputPort("ultrasound.X_BP", AbstractValue.Make(RigidTransform()))
        self._mask_in = self.DeclareAbstractInputPort("ultrasound.mask", image_model)
        self._phase_in = self.DeclareVectorInputPort("phase", 1)
        held = dict(image=blank, mask=blank, X_BP=RigidTransform(), t=-1.0, scan_t0=-1.0, dropping=False)
        self._state = self.DeclareAbstractState(AbstractValue.Make(held))
        # Just after the source's frame (offset 0) and before the segmenter (a third of a period).
        self.DeclarePeriodicUnrestrictedUpdateEvent(period_s, 0.1 * period_s, self._Pass)
        ticket = {self.abstract_state_ticket(self._state)}
        from drake_us.imaging.systems import _ToImage as ToImage

        self.DeclareAbstractOutputPort("ultrasound.image", lambda: AbstractValue.Make(ImageGrey8U()),
                                       lambda c, o: o.set_value(ToImage(self._Held(c)["image"])),
                                       prerequisites_of_calc=ticket)
        self.DeclareVectorOutputPort("ultrasound.timestamp", 1,
                                     lambda c, o: o.SetAtIndex(0, self._Held(c)["t"]),
                                     prerequisites_of_calc=ticket)
        self.DeclareAbstractOutputPort("ultrasound.X_BP", lambda: AbstractValue.Make(RigidTransform()),
                                       lambda c, o: o.set_value(self._Held(c)["X_BP"]),
                                       prerequisites_of_calc=ticket)
        self.DeclareAbstractOutputPort("ultrasound.mask", lambda: AbstractValue.Make(ImageGrey8U()),
                                       lambda c, o: o.set_value(ToImage(self._Held(c)["mask"])),
                                       prerequisites_of_calc=ticket)

    def _Held(self, context) -> dict:
        return context.get_abstract_state(self._state).get_value()

    def _Pass(self, context, state):
        held = dict(self._Held(context))
        t = context.get_time()
        if held["scan_t0"] < 0 and int(self._phase_in.Eval(context)[0]) == Phase.SCAN:
            held["scan_t0"] = t
        s = t - held["scan_t0"] if held["scan_t0"] >= 0 else -1.0
        if self._duration > 0 and self._start <= s < self._start + self._duration:
            if not held["dropping"]:
                _log.warning("t=%.3f s: fault: ultrasound frames stop for %.2f s", t, self._duration)
                held["dropping"] = True
        else:
            held["image"] = np.array(self._image_in.Eval(context).data[:, :, 0])
            held["mask"] = np.array(self._mask_in.Eval(context).data[:, :, 0])
            held["X_BP"] = self._pose_in.Eval(context)
            held["t"] = float(self._time_in.Eval(context)[0])
        state.get_mutable_abstract_state(self._state).set_value(held)
        return EventStatus.Succeeded()


class ArmMotionFault(LeafSystem):
    """A fault: the patient moves. ``lift`` (1,) is the travel of the station's patient joint,
    m: 0, then a minimum-jerk ramp to ``distance_m`` over ``duration_s`` that starts
    ``start_s`` after the trajectory source entered the scan phase.

    .. pydrake_system::

        name: ArmMotionFault
        input_ports:
        - phase
        output_ports:
        - lift

    The scan's start time is latched in discrete state (checked every ``period_s``).
    """

    def __init__(self, distance_m: float, start_s: float, duration_s: float, period_s: float = 0.01):
        super().__init__()
        self._d, self._start, self._T = float(distance_m), float(start_s), max(float(duration_s), 1e-3)
        self._phase_in = self.DeclareVectorInputPort("phase", 1)
        self._t0 = self.DeclareDiscreteState([-1.0])
        self.DeclarePeriodicDiscreteUpdateEvent(period_s, 0.0, self._Latch)
        self.DeclareVectorOutputPort("lift", 1, self._CalcLift,
                                     prerequisites_of_calc={self.time_ticket(),
                                                            self.discrete_state_ticket(self._t0)})

    def _Latch(self, context, discrete_state):
        t0 = context.get_discrete_state(self._t0).GetAtIndex(0)
        if t0 < 0 and int(self._phase_in.Eval(context)[0]) == Phase.SCAN:
            _log.warning("t=%.3f s: fault: the arm will move %.1f cm %.1f s into the scan",
                         context.get_time(), 100 * self._d, self._start)
            discrete_state.get_mutable_vector(self._t0).SetAtIndex(0, context.get_time())

    def _CalcLift(self, context, output):
        from drake_us.control.safety import MinJerk

        t0 = context.get_discrete_state(self._t0).GetAtIndex(0)
        s = 0.0 if t0 < 0 else (context.get_time() - t0 - self._start) / self._T
        output.SetAtIndex(0, self._d * MinJerk(s)[0])


def _SimulatedPatient(subject: str, elbow_deg: float, work_dir: Path, X_WA: RigidTransform) -> PatientModel:
    from drake_us.atlas.anatomy import ArmModel, GetSubject

    arm = ArmModel(GetSubject(subject), elbow_deg)
    sdf = arm.WriteDrakeModel(work_dir)
    p_BJ = {n: X_WA @ np.asarray(p) for n, p in arm.landmarks_A.items()}
    return PatientModel(arm=arm, sdf=Path(sdf), X_BA=X_WA, p_BJ=p_BJ)


def MakeSimulatedPatient(config: ScanPipelineConfig, scenario, work_dir) -> PatientModel:
    """The volunteer of ``config`` written as a Drake model into ``work_dir`` and put in the
    station of ``scenario`` (its ``patient.model`` is set)."""
    from drake_us.perception.simulation import _EnsureObjNormals

    work_dir = Path(work_dir)
    work_dir.mkdir(parents=True, exist_ok=True)
    patient = _SimulatedPatient(config.volunteer, config.elbow_deg, work_dir,
                                scenario.patient.X_WA.GetDeterministicValue())
    _EnsureObjNormals(work_dir)
    scenario.patient.model = str(patient.sdf)
    if config.faults.arm_move_m != 0.0:
        # A patient who moves needs a joint under the arm (welded otherwise: cheaper).
        scenario.patient.lift_joint = True
        scenario.patient.lift_axis_W = list(config.faults.arm_move_direction_W)
    return patient


def MakeScanPipeline(scenario, config: ScanPipelineConfig, patient: PatientModel | None, *,
                     ultrasound_dir: "str | Path", meshcat=None, atlas_source=None, lcm=None,
                     dry_run: bool = False) -> ScanPipeline:
    """Builds the whole scan for ``scenario``; the frame folder is written to ``ultrasound_dir``
    as the scan goes. ``atlas_source``: ``(ArmCloud, path (K, 3))`` of the registration
    (default: the registration's default atlas source).

    Simulated scenarios need the ``patient`` (its model already set in the scenario, see
    ``MakeSimulatedPatient``). Hardware scenarios (``scenario.hardware``) take None: the station
    talks LCM (``lcm``: the instance to use instead of the scenario's buses, e.g.
    ``DrakeLcm("memq://")``), the joints come from the depth frame, the probe pose from forward
    kinematics of the measured joints and the frames from ``config.hardware.frame_grabber``.
    ``dry_run``: the path is planned ``config.hardware.dry_run_lift_m`` above the registered one
    and followed without contact (ScanTrajectorySource's ``dry_run``); the centering's corrections
    and its artery-lost stop are left out (nothing is imaged in the air).
    """
    from drake_us.imaging.frame_folder import ImageGeometry
    from drake_us.imaging.systems import FrameFolderRecorder
    from drake_us.perception.camera import DepthNoiseModel
    from drake_us.perception.simulation import StationIntrinsics
    from drake_us.perception.systems import ArmPerception, CameraSource, PatientMotionMonitor
    from drake_us.registration.atlas_source import DefaultAtlasSource
    from drake_us.registration.system import RegistrationSystem
    from drake_us.robot.model import MakeRobotModel
    from drake_us.segmentation.checkpoint import ShippedCheckpoint
    from drake_us.segmentation.segmenter import Segmenter, TrackRules
    from drake_us.segmentation.systems import ArterySegmenter, CenteringSystem
    from drake_us.station import MakeScanStation

    hardware = bool(scenario.hardware)
    if hardware and patient is not None:
        raise DrakeUsError("a hardware scan has no simulated patient (pass patient=None)")
    if not hardware and patient is None:
        raise DrakeUsError("the simulated scan needs its patient (MakeSimulatedPatient)")
    c = config
    builder = DiagramBuilder()
    station = builder.AddSystem(MakeScanStation(scenario, meshcat, camera=True, lcm=lcm))
    robot = MakeRobotModel(scenario)

    # Perception: one camera frame, keypoints, the arm's surface per segment.
    intrinsics = StationIntrinsics(scenario)
    noise = DepthNoiseModel() if c.camera_noise and not hardware else None
    camera = builder.AddSystem(CameraSource(intrinsics, noise=noise, seed=c.seed))
    camera.set_name("camera_source")
    builder.Connect(station.GetOutputPort("camera.rgb_image"), camera.GetInputPort("rgb_image"))
    builder.Connect(station.GetOutputPort("camera.X_BC"), camera.GetInputPort("X_BC"))
    if c.faults.camera_missing:
        from pydrake.systems.sensors import ImageDepth32F

        # Every pixel invalid (0), as from a camera that sends nothing.
        blank = ImageDepth32F(intrinsics.width, intrinsics.height)
        blank.mutable_data[...] = 0.0
        blank = builder.AddSystem(ConstantValueSource(AbstractValue.Make(blank)))
        builder.Connect(blank.get_output_port(), camera.GetInputPort("depth_image"))
    else:
        builder.Connect(station.GetOutputPort("camera.depth_image"), camera.GetInputPort("depth_image"))
    keypoints = _AddKeypoints(builder, camera, intrinsics, c, patient)
    perception = builder.AddSystem(ArmPerception(intrinsics))
    builder.Connect(camera.GetOutputPort("depth_image"), perception.GetInputPort("depth_image"))
    builder.Connect(keypoints, perception.GetInputPort("joints"))
    builder.Connect(camera.GetOutputPort("X_BC"), perception.GetInputPort("X_BC"))

    # Registration: once, when the look time comes.
    source_S, path_S = atlas_source if atlas_source is not None else DefaultAtlasSource(c.registration)
    registration = builder.AddSystem(RegistrationSystem(source_S, path_S, c.registration, poll_period_s=0.01))
    if c.faults.registration_fails:
        empty = builder.AddSystem(ConstantValueSource(AbstractValue.Make(np.zeros((0, 3)))))
        builder.Connect(empty.get_output_port(), registration.GetInputPort("target_cloud"))
    else:
        builder.Connect(perception.GetOutputPort("target_cloud"), registration.GetInputPort("target_cloud"))
        builder.Connect(perception.GetOutputPort("target_normals"),
                        registration.GetInputPort("target_normals"))
    builder.Connect(perception.GetOutputPort("target_joints"), registration.GetInputPort("target_joints"))
    builder.Connect(_AddLookTrigger(builder, camera, intrinsics, c.look_time_s, hardware),
                    registration.GetInputPort("request"))

    # Planning, then the trajectory source that waits for the plan.
    c.impedance.target_force_N = c.scan.target_force_N
    lift_m = c.hardware.dry_run_lift_m if dry_run else 0.0
    if dry_run and not (np.isfinite(lift_m) and lift_m > 0):
        raise DrakeUsError(f"hardware.dry_run_lift_m must be a positive distance, got {lift_m}")
    scan_config = c.scan
    if dry_run:
        # The lifted path starts lift_m above the skin already, so the hover pose above it is
        # lowered by as much (to 5 mm at least): it stays where the real scan's is. lift_m higher,
        # the default V1@140 dry run was refused (its approach pose near the shoulder out of
        # reach) although the real scan plans.
        scan_config = dataclasses.replace(
            c.scan, hover_distance_m=max(c.scan.hover_distance_m - lift_m, DRY_RUN_MIN_HOVER_M))
    planner = builder.AddSystem(ScanPlanner(scenario, scan_config, force_limit_N=c.safety.force_limit_N,
                                            lateral_offset_m=c.faults.path_lateral_offset_m,
                                            max_beam_tilt_rad=np.radians(c.max_beam_tilt_deg),
                                            lift_m=lift_m))
    builder.Connect(registration.GetOutputPort("probe_path_array"), planner.GetInputPort("probe_path_array"))
    builder.Connect(registration.GetOutputPort("converged"), planner.GetInputPort("converged"))
    q_home = np.asarray(scenario.home_position_rad, float)
    ctx = robot.plant.CreateDefaultContext()
    robot.plant.SetPositions(ctx, q_home)
    X_WP_home = robot.plant.CalcRelativeTransform(ctx, robot.plant.world_frame(), robot.tip_frame)
    source = builder.AddSystem(ScanTrajectorySource(None, period_s=c.impedance.period_s, config=scan_config,
                                                    q_home=q_home, X_WP_home=X_WP_home,
                                                    dry_run=dry_run))
    builder.Connect(planner.GetOutputPort("plan"), source.GetInputPort("plan"))
    impedance = (dataclasses.replace(c.impedance, loop_delay_s=c.hardware.controller_loop_delay_s)
                 if hardware else c.impedance)
    loop = AddControlLoop(builder, scenario, station, source, robot, impedance=impedance,
                          safety=c.safety, force_sensor=c.force_sensor, add_gravity=False)

    # The camera keeps watching the arm while the robot is near it.
    monitor = builder.AddSystem(PatientMotionMonitor(
        intrinsics, c.look_time_s, (Phase.APPROACH, Phase.DESCEND, Phase.SCAN), c.motion_monitor))
    builder.Connect(camera.GetOutputPort("depth_image"), monitor.GetInputPort("depth_image"))
    builder.Connect(perception.GetOutputPort("target"), monitor.GetInputPort("target"))
    builder.Connect(source.GetOutputPort("phase"), monitor.GetInputPort("phase"))
    patient_pose = None
    if not hardware and scenario.patient.lift_joint:
        from drake_us.imaging.systems import FramePoseFromBodyPoses

        motion = builder.AddSystem(ArmMotionFault(c.faults.arm_move_m, c.faults.arm_move_start_s,
                                                  c.faults.arm_move_duration_s))
        builder.Connect(source.GetOutputPort("phase"), motion.GetInputPort("phase"))
        builder.Connect(motion.get_output_port(), station.GetInputPort("patient.lift_height"))
        plant = station.GetSubsystemByName("plant")
        patient_pose = builder.AddSystem(FramePoseFromBodyPoses(
            plant, plant.GetFrameByName("__model__", plant.GetModelInstanceByName("patient"))))
        builder.Connect(station.GetOutputPort("body_poses"), patient_pose.get_input_port())

    # Imaging: the probe's pose -> B-mode frames at 30 Hz.
    probe_pose, ultrasound, image = _AddUltrasound(builder, scenario, station, robot, c, patient)
    builder.Connect(probe_pose, ultrasound.GetInputPort("X_BP"))
    if ultrasound.HasInputPort("force_N"):
        builder.Connect(loop.controller.GetOutputPort("measured_force"), ultrasound.GetInputPort("force_N"))
    period = image.period_s
    if patient_pose is not None:
        # The tissue is imaged where the arm is now.
        builder.Connect(patient_pose.get_output_port(), ultrasound.GetInputPort("X_BA"))
    frames = {name: ultrasound.GetOutputPort(name) for name in
              ("ultrasound.image", "ultrasound.timestamp", "ultrasound.X_BP", "ultrasound.mask")}
    if c.faults.ultrasound_drop_s > 0:
        dropout = builder.AddSystem(UltrasoundDropout(c.faults.ultrasound_drop_start_s, c.faults.ultrasound_drop_s,
                                                      period, image.width_px, image.height_px))
        for name, port in frames.items():
            builder.Connect(port, dropout.GetInputPort(name))
        builder.Connect(source.GetOutputPort("phase"), dropout.GetInputPort("phase"))
        frames = {name: dropout.GetOutputPort(name) for name in frames}
    builder.Connect(frames["ultrasound.timestamp"], loop.supervisor.GetInputPort("image_timestamp"))
    watchdog = builder.AddSystem(FrameWatchdog(c.frame_timeout_s))
    builder.Connect(frames["ultrasound.timestamp"], watchdog.get_input_port())
    builder.Connect(watchdog.get_output_port(), source.GetInputPort("pause"))

    # Tracking and centering.
    checkpoint = Path(c.segmentation_checkpoint) if c.segmentation_checkpoint else ShippedCheckpoint(c.segmentation_model)
    fallback = (Segmenter.FromCheckpoint(ShippedCheckpoint(c.segmentation_fallback_model),
                                         model=c.segmentation_fallback_model)
                if c.segmentation_fallback_model else None)
    rules = TrackRules.FromConfig(c.centering, image.sx)
    segmenter = builder.AddSystem(ArterySegmenter(Segmenter.FromCheckpoint(checkpoint, model=c.segmentation_model),
                                                  period_s=period, offset_s=period / 3, rules=rules,
                                                  fallback=fallback, asynchronous=True))
    builder.Connect(frames["ultrasound.image"], segmenter.GetInputPort("ultrasound.image"))
    builder.Connect(frames["ultrasound.timestamp"], segmenter.GetInputPort("ultrasound.timestamp"))
    centering = builder.AddSystem(CenteringSystem(c.centering, image.X_PI, image.width_px, image.sx,
                                                  period_s=period, blending=c.scan.blending,
                                                  blend_period_s=c.impedance.period_s,
                                                  pixel_spacing_y_m=image.sy))
    builder.Connect(segmenter.GetOutputPort("centroid"), centering.GetInputPort("centroid"))
    builder.Connect(segmenter.GetOutputPort("visible"), centering.GetInputPort("visible"))
    builder.Connect(source.GetOutputPort("phase"), centering.GetInputPort("phase"))
    builder.Connect(centering.GetOutputPort("expected_column"), segmenter.GetInputPort("expected_column"))
    # Where the planner turned a beam back within its image plane, the plan's column slants with
    # depth: the aimed artery lies on the aimed beam (planning.path.LimitBeamTilt).
    builder.Connect(source.GetOutputPort("aimed_beam"), centering.GetInputPort("aimed_beam"))
    builder.Connect(centering.GetOutputPort("expected_slope"), segmenter.GetInputPort("expected_slope"))
    # Stop: a lost artery (the centering's), a patient who moved (the monitor's) or a request
    # from outside (Ctrl-C, an operator). A dry run images air: the centering runs and is
    # recorded but steers nothing.
    stop = builder.AddSystem(Adder(2 if dry_run else 3, 1))
    stop.set_name("stop_requests")
    builder.ExportInput(stop.get_input_port(0), "stop_request")
    builder.Connect(monitor.GetOutputPort("moved"), stop.get_input_port(1))
    if not dry_run:
        builder.Connect(centering.GetOutputPort("lateral_correction"), source.GetInputPort("lateral_correction"))
        builder.Connect(centering.GetOutputPort("stop"), stop.get_input_port(2))
    builder.Connect(stop.get_output_port(), source.GetInputPort("stop"))

    # The frame folder, as the scan goes: frames, the network's masks (and the simulator's).
    geometry = ImageGeometry(width_px=image.width_px, height_px=image.height_px,
                             pixel_spacing_m=[image.sx, image.sy])
    # The PNGs are written on a thread of their own: the plant's thread is the scan's bottleneck.
    # The folder is complete once the run closes the recorder.
    recorder = builder.AddSystem(FrameFolderRecorder(ultrasound_dir, geometry, image.X_PI, period_s=period,
                                                     offset_s=2 * period / 3, mask_is_array=True,
                                                     background_writes=True))
    for name in ("ultrasound.image", "ultrasound.timestamp", "ultrasound.X_BP"):
        builder.Connect(frames[name], recorder.GetInputPort(name))
    builder.Connect(segmenter.GetOutputPort("mask"), recorder.GetInputPort("ultrasound.mask"))
    if not hardware:
        builder.Connect(frames["ultrasound.mask"], recorder.GetInputPort("ultrasound.mask_truth"))
        # Straight from the (simulated) source: a dropout withholds whole frames, and the
        # recorder writes only a frame whose timestamp moved on, which is then the source's own.
        builder.Connect(ultrasound.GetOutputPort("ultrasound.vessel_ids"),
                        recorder.GetInputPort("ultrasound.vessel_ids"))
    builder.Connect(segmenter.GetOutputPort("mask_timestamp"), recorder.GetInputPort("ultrasound.mask_timestamp"))

    drawer = None
    if meshcat is not None:
        drawer = builder.AddSystem(ScanSceneDrawer(meshcat, image.X_PI, (image.sx, image.sy)))
        builder.Connect(perception.GetOutputPort("target_cloud"), drawer.GetInputPort("target_cloud"))
        builder.Connect(planner.GetOutputPort("plan"), drawer.GetInputPort("plan"))
        builder.Connect(probe_pose, drawer.GetInputPort("X_WP"))
        for name in ("ultrasound.image", "ultrasound.X_BP", "ultrasound.timestamp"):
            builder.Connect(frames[name], drawer.GetInputPort(name))
        builder.Connect(segmenter.GetOutputPort("centroid"), drawer.GetInputPort("centroid"))
        builder.Connect(segmenter.GetOutputPort("visible"), drawer.GetInputPort("visible"))

    loop.ExportAndLog(builder)
    diagram = builder.Build()
    diagram.set_name("ScanPipeline")
    loop.diagram = diagram
    return ScanPipeline(diagram=diagram, loop=loop, camera=camera, perception=perception,
                        registration=registration, planner=planner, ultrasound=ultrasound,
                        segmenter=segmenter, centering=centering, recorder=recorder,
                        watchdog=watchdog, motion_monitor=monitor, drawer=drawer, dry_run=dry_run)


def _AddKeypoints(builder: DiagramBuilder, camera, intrinsics, config: ScanPipelineConfig,
                  patient: PatientModel | None):
    """The ``joints`` port for the arm extraction: in simulation the sensor model over the
    patient's true joints, on hardware the joints found in the depth frame."""
    if patient is None:
        from drake_us.scan.hardware import DepthKeypoints

        keypoints = builder.AddSystem(DepthKeypoints(intrinsics))
        builder.Connect(camera.GetOutputPort("depth_image"), keypoints.GetInputPort("depth_image"))
    else:
        from drake_us.perception.systems import SimulatedKeypoints

        keypoints = builder.AddSystem(SimulatedKeypoints(patient.p_BJ, intrinsics, seed=config.seed))
        builder.Connect(camera.GetOutputPort("X_BC"), keypoints.GetInputPort("X_BC"))
    return keypoints.GetOutputPort("joints")


def _AddLookTrigger(builder: DiagramBuilder, camera, intrinsics, look_time_s: float, hardware: bool):
    """The registration's ``request``: at the look time; on hardware not before the camera's
    first frame has come over LCM."""
    if not hardware:
        return builder.AddSystem(_LookTrigger(look_time_s)).get_output_port()
    from drake_us.scan.hardware import CameraFrameLookTrigger

    look = builder.AddSystem(CameraFrameLookTrigger(look_time_s, intrinsics))
    builder.Connect(camera.GetOutputPort("depth_image"), look.get_input_port())
    return look.get_output_port()


def _AddUltrasound(builder: DiagramBuilder, scenario, station, robot, config: ScanPipelineConfig,
                   patient: PatientModel | None):
    """(the probe pose port X_BP, the frame source, its image geometry): in simulation the
    B-mode simulator at the plant's probe pose; on hardware the frame grabber, stamped with the
    forward kinematics of the measured joints. The source's ``X_BP`` input is left to connect."""
    from drake_us.scan.hardware import (HardwareImageGeometry, ProbePoseFromPositions,
                                        SimulatedImageGeometry)

    if patient is None:
        from drake_us.imaging.systems import FrameGrabberSource

        grabber = config.hardware.frame_grabber
        probe_pose = builder.AddSystem(ProbePoseFromPositions(robot))
        builder.Connect(station.GetOutputPort("iiwa.position_measured"), probe_pose.get_input_port())
        ultrasound = builder.AddSystem(FrameGrabberSource(grabber))
        return (probe_pose.get_output_port(), ultrasound,
                HardwareImageGeometry(scenario, config.ultrasound, grabber))
    from drake_us.imaging.bmode import BModeSimulator
    from drake_us.imaging.systems import FramePoseFromBodyPoses, SimulatedUltrasoundSource
    from drake_us.imaging.tissue import AnalyticTissue

    # The simulator runs on the source's one worker thread beside the plant. Its intra-op thread
    # count (numba's and OpenCV's, process-wide, set by the simulator: 2 by default) would undo
    # the scan's one thread per worker and put a second kernel thread on the plant's core. The
    # images do not depend on it (bit-identical).
    ultrasound_config = dataclasses.replace(
        config.ultrasound, simulator=dataclasses.replace(config.ultrasound.simulator, threads=1))
    simulator = BModeSimulator(AnalyticTissue(patient.arm), ultrasound_config)
    plant = station.GetSubsystemByName("plant")
    probe_pose = builder.AddSystem(FramePoseFromBodyPoses(plant, plant.GetFrameByName(scenario.probe.tip_frame)))
    builder.Connect(station.GetOutputPort("body_poses"), probe_pose.get_input_port())
    ultrasound = builder.AddSystem(SimulatedUltrasoundSource(simulator, patient.X_BA, asynchronous=True))
    return probe_pose.get_output_port(), ultrasound, SimulatedImageGeometry(simulator)


class _LookTrigger(LeafSystem):
    """``request`` (1,): 0 before ``look_time_s``, 1 from then on (one registration request)."""

    def __init__(self, look_time_s: float):
        super().__init__()
        self._t = float(look_time_s)
        self.DeclareVectorOutputPort("request", 1, self._Calc,
                                     prerequisites_of_calc={self.time_ticket()})

    def _Calc(self, context, output):
        output.SetAtIndex(0, 1.0 if context.get_time() >= self._t - 1e-9 else 0.0)


class ScanSceneDrawer(LeafSystem):
    """Draws the scan's own layers in Meshcat beside the station (drake_us.scan.meshcat_scene):
    the camera's arm cloud and the planned probe path once they exist, the executed probe path,
    the live ultrasound image under the probe and the growing vessel (the tracked artery's
    centre in 3D, frame by frame).

    .. pydrake_system::

        name: ScanSceneDrawer
        input_ports:
        - target_cloud
        - plan
        - X_WP
        - ultrasound.image
        - ultrasound.X_BP
        - ultrasound.timestamp
        - centroid
        - visible

    A sink: a publish event every ``period_s`` draws what changed (what was drawn is the
    drawer's own record, as a visualizer's is; the simulation state is untouched). Call
    ``Finish(t)`` when the simulation ends, before writing the replay page.
    """

    def __init__(self, meshcat, X_PI: RigidTransform, pixel_spacing_m, *, period_s: float = 1 / 15):
        super().__init__()
        from pydrake.systems.sensors import ImageGrey8U

        from drake_us.scan import meshcat_scene as scene

        self._scene = scene
        self._meshcat = meshcat
        self._X_PI = X_PI
        self._sx, self._sy = (float(v) for v in pixel_spacing_m)
        self._cloud_in = self.DeclareAbstractInputPort("target_cloud", AbstractValue.Make(np.zeros((0, 3))))
        self._plan_in = self.DeclareAbstractInputPort("plan", AbstractValue.Make(None))
        self._tip_in = self.DeclareAbstractInputPort("X_WP", AbstractValue.Make(RigidTransform()))
        self._image_in = self.DeclareAbstractInputPort("ultrasound.image", AbstractValue.Make(ImageGrey8U()))
        self._pose_in = self.DeclareAbstractInputPort("ultrasound.X_BP", AbstractValue.Make(RigidTransform()))
        self._time_in = self.DeclareVectorInputPort("ultrasound.timestamp", 1)
        self._centroid_in = self.DeclareVectorInputPort("centroid", 2)
        self._visible_in = self.DeclareVectorInputPort("visible", 1)
        self.DeclarePeriodicPublishEvent(period_s, 0.0, self._Draw)
        self._executed = scene.ExecutedPathTrace(meshcat)
        self._vessel = scene.ExecutedPathTrace(meshcat, path=f"{scene.ROOT_PATH}/vessel",
                                               rgba=scene.Rgba(0.85, 0.0, 0.0, 1.0), min_step_m=1e-3,
                                               redraw_every=10, line_width=6.0)
        self._images = scene.UltrasoundImageDrawer(meshcat, (self._sx, self._sy), live_period_s=period_s)
        self._drawn_cloud = self._drawn_plan = False
        self._last_image_t = -1.0

    def _Draw(self, context):
        scene, t = self._scene, context.get_time()
        if not self._drawn_cloud and t > 0.0:
            try:
                cloud = np.asarray(self._cloud_in.Eval(context))
            except DrakeUsError:
                cloud = np.zeros((0, 3))
            if len(cloud):
                scene.DrawPointCloud(self._meshcat, cloud)
            self._drawn_cloud = True
        if not self._drawn_plan:
            plan = self._plan_in.Eval(context)
            if plan is not None:
                times = np.linspace(0.0, plan.scan.duration, 400)
                scene.DrawPath(self._meshcat, np.array([plan.scan.poses.GetPose(s).translation() for s in times]))
                self._drawn_plan = True
        self._executed.Add(self._tip_in.Eval(context).translation())
        stamp = float(self._time_in.Eval(context)[0])
        if stamp > self._last_image_t:
            self._last_image_t = stamp
            frame = np.array(self._image_in.Eval(context).data[:, :, 0])
            X_WI = self._pose_in.Eval(context) @ self._X_PI
            self._images.Draw(t, frame, X_WI)
            if self._visible_in.Eval(context)[0] > 0.5:
                u, v = self._centroid_in.Eval(context)
                self._vessel.Add(X_WI @ np.array([(u + 0.5) * self._sx, (v + 0.5) * self._sy, 0.0]))
        return EventStatus.Succeeded()

    def Finish(self, t_end_s: float) -> None:
        self._executed.Draw()
        self._vessel.Draw()
        self._images.Finish(t_end_s)
