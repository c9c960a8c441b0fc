"""The parts of the scan Diagram that only the real station has (``Hardware*`` scenarios).

In simulation the scan knows things no real station does: the volunteer's true joint centres
(the simulated keypoint detector projects them), the plant's body poses, the B-mode simulator's
image geometry and its true masks. On hardware each has a stand-in that needs none of them:

- ``DepthKeypoints``: joints from the depth frame itself (``MedialAxisKeypoints``), in place of
  ``SimulatedKeypoints``;
- ``ProbePoseFromPositions``: the probe tip's pose from forward kinematics of the measured joint
  positions on the controller's robot model, in place of the plant's ``body_poses``;
- ``HardwareImageGeometry``: the image's size, pixel spacing and ``X_PI`` from the config and the
  scenario's ``probe.image_calibration``, in place of the simulator's;
- ``CameraFrameLookTrigger``: the look waits for the first camera frame over LCM (a simulated
  camera always has one, a real one after its driver started).

The ultrasound frames come from ``drake_us.imaging.systems.FrameGrabberSource``.
"""

from __future__ import annotations

import dataclasses

import numpy as np
from pydrake.common.value import AbstractValue
from pydrake.math import RigidTransform
from pydrake.systems.framework import LeafSystem
from pydrake.systems.sensors import ImageDepth32F

from drake_us.perception.camera import CameraIntrinsics
from drake_us.perception.keypoints import JointKeypoints, MedialAxisConfig, MedialAxisKeypoints


class DepthKeypoints(LeafSystem):
    """Shoulder, elbow and wrist pixels found in the depth frame (no detector, no truth).

    .. pydrake_system::

        name: DepthKeypoints
        input_ports:
        - depth_image
        output_ports:
        - joints

    ``depth_image``: ``ImageDepth32F`` in metres (0 or inf invalid, Drake's convention), the
    CameraSource's port of that name. ``joints``: :class:`JointKeypoints` (the same type as
    ``SimulatedKeypoints``' port), from ``MedialAxisKeypoints`` (confidence 0.5 each). A frame
    with no arm in it raises DrakeUsError on evaluation, which the registration reports as its
    failure.
    """

    def __init__(self, intrinsics: CameraIntrinsics, config: MedialAxisConfig | None = None):
        super().__init__()
        self._detector = MedialAxisKeypoints(intrinsics, config)
        W, H = intrinsics.width, intrinsics.height
        self._depth_in = self.DeclareAbstractInputPort("depth_image",
                                                       AbstractValue.Make(ImageDepth32F(W, H)))
        self.DeclareAbstractOutputPort("joints", lambda: AbstractValue.Make(JointKeypoints({}, {})),
                                       self._CalcJoints)

    def _CalcJoints(self, context, output):
        image = self._depth_in.Eval(context)
        depth = np.array(image.data, dtype=np.float32).reshape(image.height(), image.width())
        output.set_value(self._detector.Detect(depth))


class ProbePoseFromPositions(LeafSystem):
    """The probe tip P in the base B from the measured joint positions (forward kinematics).

    .. pydrake_system::

        name: ProbePoseFromPositions
        input_ports:
        - iiwa.position_measured
        output_ports:
        - X_BP

    ``iiwa.position_measured``: (7,) rad, the station's port of that name. ``X_BP``: abstract
    RigidTransform of ``robot.tip_frame`` (``drake_us.robot.model.MakeRobotModel``: the iiwa with
    the probe at its mount calibration; W = B).
    """

    def __init__(self, robot):
        super().__init__()
        self._robot = robot  # the plant must outlive the context made from it
        self._plant = robot.plant
        self._tip = robot.tip_frame
        self._q_in = self.DeclareVectorInputPort("iiwa.position_measured", 7)
        self._plant_context = self._plant.CreateDefaultContext()
        self.DeclareAbstractOutputPort("X_BP", lambda: AbstractValue.Make(RigidTransform()), self._Calc)

    def _Calc(self, context, output):
        # A scratch context of the robot model: only positions are set, nothing is simulated.
        self._plant.SetPositions(self._plant_context, self._q_in.Eval(context))
        output.set_value(self._plant.CalcRelativeTransform(self._plant_context, self._plant.world_frame(),
                                                           self._tip))


@dataclasses.dataclass
class ImageGeometryOfScan:
    """What the centering, the recorder and the drawer need of the ultrasound image: its size
    (pixels), pixel spacing (m, along columns and rows), X_PI (the image frame I in the probe
    tip P) and the frame period (s)."""

    width_px: int
    height_px: int
    sx: float
    sy: float
    X_PI: RigidTransform
    period_s: float


def SimulatedImageGeometry(simulator) -> ImageGeometryOfScan:
    """The B-mode simulator's own image geometry (what it images is what the scan measures)."""
    return ImageGeometryOfScan(simulator.W, simulator.H, simulator.sx, simulator.sy, simulator.X_PI,
                               1.0 / simulator.config.image.frame_rate_Hz)


def HardwareImageGeometry(scenario, ultrasound, grabber) -> ImageGeometryOfScan:
    """The grabbed image's geometry from configuration alone.

    ``ultrasound``: the UltrasoundConfig (the scanner's settings: the array width spans the
    image columns, ``image.depth_m`` its rows); ``grabber``: the FrameGrabberConfig (the size the
    grabbed B-mode region is resized to, the frame rate); ``X_PI`` from the scenario's
    ``probe.image_calibration`` file.
    """
    from drake_us.calibration import LoadCalibration

    X_PI = LoadCalibration(scenario.ResolvePath(scenario.probe.image_calibration)).X
    W, H = int(grabber.width_px), int(grabber.height_px)
    return ImageGeometryOfScan(W, H, ultrasound.probe.array_width_m / W, ultrasound.image.depth_m / H,
                               X_PI, 1.0 / grabber.frame_rate_Hz)


class CameraFrameLookTrigger(LeafSystem):
    """``request`` (1,): 1 from the first time at or after ``look_time_s`` at which a depth
    frame of the camera's size is on ``depth_image``, 0 before (one registration request).

    .. pydrake_system::

        name: CameraFrameLookTrigger
        input_ports:
        - depth_image
        output_ports:
        - request

    Before the camera's first LCM message the station's depth image is empty; registering then
    would fail on a frame that was never taken. The station keeps the last message, so once a
    frame has come the request stays 1.
    """

    def __init__(self, look_time_s: float, intrinsics: CameraIntrinsics):
        super().__init__()
        self._t = float(look_time_s)
        self._size = (intrinsics.width, intrinsics.height)
        self._depth_in = self.DeclareAbstractInputPort(
            "depth_image", AbstractValue.Make(ImageDepth32F(*self._size)))
        self.DeclareVectorOutputPort("request", 1, self._Calc,
                                     prerequisites_of_calc={self.time_ticket(),
                                                            self._depth_in.ticket()})

    def _Calc(self, context, output):
        ready = context.get_time() >= self._t - 1e-9
        if ready:
            image = self._depth_in.Eval(context)
            ready = (image.width(), image.height()) == self._size
        output.SetAtIndex(0, 1.0 if ready else 0.0)
