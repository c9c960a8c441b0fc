"""RGB-D frames onto LCM as Drake's ``lcmt_image_array``: what the hardware station reads.

The ``Hardware*`` station subscribes to ``scenario.camera.lcm_channel`` and decodes colour
(``ImageRgba8U``) and depth (``ImageDepth32F``, metres) with Drake's ``LcmImageArrayToImages``.
``drake-us camera publish`` fills that channel from an Azure Kinect (``pyk4a``) or by replaying
a saved camera folder; ``AddImageArrayPublisher`` is the one place the message is made (Drake's
``ImageToLcmImageArrayT``), for the command and for a simulated camera in tests.

Folders replayed: a run folder's ``camera/`` (``color.png``, ``depth.npy`` in metres with NaN
invalid, ``X_BC.yaml``: see ``drake_us.scan.run``), or a recording ``ReplaySource`` plays
(``intrinsics.json``, ``depth_NNNNNN.png``, ``color_NNNNNN.png``).
"""

from __future__ import annotations

import logging
from pathlib import Path

import numpy as np
from pydrake.common.value import AbstractValue
from pydrake.systems.framework import DiagramBuilder, EventStatus, LeafSystem
from pydrake.systems.sensors import ImageDepth32F, ImageRgba8U

from drake_us.errors import DrakeUsError
from drake_us.perception.camera import CameraIntrinsics, RgbdFrame

_log = logging.getLogger(__name__)


def AddImageArrayPublisher(builder: DiagramBuilder, color_port, depth_port, lcm, channel: str, *,
                           period_s: float):
    """Publishes ``color_port`` (ImageRgba8U) and ``depth_port`` (ImageDepth32F, m) as one
    zlib-compressed ``lcmt_image_array`` on ``channel`` every ``period_s``; returns the
    publisher system."""
    from drake import lcmt_image_array
    from pydrake.systems.lcm import LcmPublisherSystem
    from pydrake.systems.sensors import ImageToLcmImageArrayT, PixelType

    # Compressed (zlib): Drake's LcmImageArrayToImages (1.51) decodes uncompressed depth images
    # wrongly (it copies one byte per pixel: a quarter of a 32F frame, half of a 16U one), and
    # a compressed depth frame is a fraction of the 1.5 MB.
    to_lcm = builder.AddSystem(ImageToLcmImageArrayT(do_compress=True))
    to_lcm.set_name("camera_to_lcm")
    color_in = to_lcm.DeclareImageInputPort[PixelType.kRgba8U]("color")
    depth_in = to_lcm.DeclareImageInputPort[PixelType.kDepth32F]("depth")
    builder.Connect(color_port, color_in)
    builder.Connect(depth_port, depth_in)
    publisher = builder.AddSystem(LcmPublisherSystem.Make(channel, lcmt_image_array, lcm,
                                                          publish_period=period_s,
                                                          use_cpp_serializer=True))
    publisher.set_name("camera_publisher")
    builder.Connect(to_lcm.image_array_t_msg_output_port(), publisher.get_input_port())
    return publisher


class RgbdFrameSource(LeafSystem):
    """Colour and depth images from a frame source, a new frame every ``period_s``.

    .. pydrake_system::

        name: RgbdFrameSource
        output_ports:
        - color_image
        - depth_image

    ``next_frame``: a callable returning the next :class:`RgbdFrame` (colour (H, W, 3) uint8,
    depth (H, W) metres with NaN invalid), called in a periodic event; the images are Drake's
    (invalid depth written as 0, Drake's "too close").
    """

    def __init__(self, next_frame, intrinsics: CameraIntrinsics, *, period_s: float):
        super().__init__()
        self._next = next_frame
        W, H = intrinsics.width, intrinsics.height
        self._size = (W, H)
        # numpy arrays in the state (Drake deep-copies abstract state; its images do not copy).
        blank = (np.zeros((H, W, 3), np.uint8), np.zeros((H, W), np.float32))
        self._state = self.DeclareAbstractState(AbstractValue.Make(blank))
        ticket = {self.abstract_state_ticket(self._state)}
        self.DeclareAbstractOutputPort("color_image", lambda: AbstractValue.Make(ImageRgba8U(W, H)),
                                       self._CalcColor, prerequisites_of_calc=ticket)
        self.DeclareAbstractOutputPort("depth_image", lambda: AbstractValue.Make(ImageDepth32F(W, H)),
                                       self._CalcDepth, prerequisites_of_calc=ticket)
        self.DeclarePeriodicUnrestrictedUpdateEvent(period_s, 0.0, self._Grab)
        self.DeclareInitializationUnrestrictedUpdateEvent(self._Grab)

    def _Held(self, context):
        return context.get_abstract_state(self._state).get_value()

    def _CalcColor(self, context, output):
        color = ImageRgba8U(*self._size)
        color.mutable_data[..., :3] = self._Held(context)[0]
        color.mutable_data[..., 3] = 255
        output.set_value(color)

    def _CalcDepth(self, context, output):
        depth = ImageDepth32F(*self._size)
        depth.mutable_data[..., 0] = self._Held(context)[1]
        output.set_value(depth)

    def _Grab(self, context, state):
        frame = self._next()
        W, H = self._size
        if frame.depth_m.shape != (H, W) or frame.color.shape[:2] != (H, W):
            raise DrakeUsError(f"a camera frame of {frame.depth_m.shape[1]} x {frame.depth_m.shape[0]} "
                               f"pixels does not match the camera's {W} x {H}")
        # Drake's depth images mark invalid pixels 0 ("too close"); NaN is never sent.
        held = (np.array(frame.color[..., :3], np.uint8), np.nan_to_num(frame.depth_m, nan=0.0, posinf=np.inf).astype(np.float32))
        state.get_mutable_abstract_state(self._state).set_value(held)
        return EventStatus.Succeeded()


class FolderFrames:
    """The frames of a saved camera folder, played in a loop (see the module docstring)."""

    def __init__(self, folder: "str | Path", intrinsics: CameraIntrinsics):
        folder = Path(folder)
        if not folder.is_dir():
            raise DrakeUsError(f"the camera folder {folder} does not exist")
        self.X_BC = None
        if (folder / "depth.npy").is_file():
            from drake_us.perception.camera import ReadColor

            depth = np.load(folder / "depth.npy").astype(np.float32)
            color = (ReadColor(folder / "color.png") if (folder / "color.png").is_file()
                     else np.zeros(depth.shape + (3,), np.uint8))
            intrinsics.CheckImage(depth, f"depth frame {folder / 'depth.npy'}")
            self._frames = [RgbdFrame(color=color, depth_m=depth, intrinsics=intrinsics)]
            if (folder / "X_BC.yaml").is_file():
                from drake_us.calibration import LoadCalibration

                self.X_BC = LoadCalibration(folder / "X_BC.yaml").X
        elif (folder / "intrinsics.json").is_file():
            from drake_us.perception.camera import ReplaySource

            replay = ReplaySource(folder)
            if (replay.intrinsics.width, replay.intrinsics.height) != (intrinsics.width, intrinsics.height):
                raise DrakeUsError(f"the recording {folder} is {replay.intrinsics.width} x "
                                   f"{replay.intrinsics.height} pixels; the camera is {intrinsics.width} x "
                                   f"{intrinsics.height}")
            self._frames = [replay.Frame(i) for i in range(len(replay))]
            self.X_BC = replay.X_BC
        else:
            raise DrakeUsError(f"{folder} is no camera folder (a run's camera/ with depth.npy, or a "
                               "recording with intrinsics.json and depth_*.png)")
        self._next = 0

    def __len__(self) -> int:
        return len(self._frames)

    def __call__(self) -> RgbdFrame:
        frame = self._frames[self._next % len(self._frames)]
        self._next += 1
        return frame


def PublishCamera(next_frame, intrinsics: CameraIntrinsics, lcm, channel: str, *, fps: float,
                  duration_s: float, realtime: bool = True) -> int:
    """Publishes ``next_frame()`` frames on ``channel`` at ``fps`` for ``duration_s`` (inf: until
    Ctrl-C), in real time; returns the number of messages sent."""
    from pydrake.systems.analysis import Simulator
    from pydrake.systems.lcm import LcmInterfaceSystem

    if not (np.isfinite(fps) and fps > 0):
        raise DrakeUsError(f"--fps must be a positive number, got {fps}")
    if not duration_s > 0:
        raise DrakeUsError(f"--duration must be positive, got {duration_s}")
    builder = DiagramBuilder()
    builder.AddSystem(LcmInterfaceSystem(lcm))
    frames = builder.AddSystem(RgbdFrameSource(next_frame, intrinsics, period_s=1.0 / fps))
    AddImageArrayPublisher(builder, frames.GetOutputPort("color_image"), frames.GetOutputPort("depth_image"),
                           lcm, channel, period_s=1.0 / fps)
    simulator = Simulator(builder.Build())
    if realtime:
        simulator.set_target_realtime_rate(1.0)
    simulator.Initialize()
    t_end = duration_s if np.isfinite(duration_s) else np.inf
    try:
        while simulator.get_context().get_time() < t_end:
            simulator.AdvanceTo(min(simulator.get_context().get_time() + 1.0, t_end))
    except KeyboardInterrupt:
        pass
    # One message at the start and one per period after it.
    return int(np.floor(simulator.get_context().get_time() * fps + 1e-9)) + 1
