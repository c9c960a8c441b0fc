"""Ultrasound frame sources and the frame-folder recorder: thin Drake shells.

Every source has the same output ports, so the segmenter, centering and recorder never know where
frames come from:

- ``ultrasound.image``: ``ImageGrey8U`` (H x W) B-mode frame;
- ``ultrasound.timestamp``: (1,) acquisition time of that frame, s (-1 before the first frame);
- ``ultrasound.X_BP``: abstract ``RigidTransform``, the probe tip in the robot base at acquisition;
- ``ultrasound.mask``: ``ImageGrey8U`` ground-truth target mask (0/255) where the source knows it
  (simulation, a recorded folder with masks), else zeros.

``SimulatedUltrasoundSource`` adds ``ultrasound.vessel_ids``: ``ImageGrey8U``, every artery's label
value (the frame folder's ``vessel_ids/``).

Sources: ``SimulatedUltrasoundSource`` (the B-mode simulator driven by the probe's pose in the
plant, at the frame rate), ``FrameFolderSource`` (replays a recorded frame folder on its own
clock), ``FrameGrabberSource`` (an OpenCV ``VideoCapture`` device, e.g. an Epiphan grabber on the
scanner's video output, or a video file). Each holds its latest frame in abstract state, updated
by a periodic event: outputs only read the state.
"""

from __future__ import annotations

import dataclasses
import logging

import cv2
import numpy as np
from pydrake.common.value import AbstractValue
from pydrake.math import RigidTransform
from pydrake.systems.framework import EventStatus, LeafSystem
from pydrake.systems.sensors import ImageGrey8U

from drake_us.errors import DrakeUsError
from drake_us.imaging.config import FrameGrabberConfig
from drake_us.imaging.frame_folder import FrameFolderWriter, ImageGeometry, LoadFrameFolder

_log = logging.getLogger(__name__)


@dataclasses.dataclass
class HeldFrame:
    """A source's abstract state: the latest frame and what came with it."""

    image: np.ndarray
    mask: np.ndarray
    t_s: float = -1.0
    X_BP: RigidTransform = dataclasses.field(default_factory=RigidTransform)
    count: int = 0
    # An asynchronous source's frame in the making: (t_s, X_BP, X_AP, force_N, seed).
    pending: tuple | None = None
    # The simulator's artery labels of the frame (H, W) uint8 (None: the source does not know them).
    vessel_ids: np.ndarray | None = None


def _ToImage(array: np.ndarray) -> ImageGrey8U:
    image = ImageGrey8U(array.shape[1], array.shape[0])
    image.mutable_data[:, :, 0] = array
    return image


class _FrameSourceBase(LeafSystem):
    """Declares the common ports and the held-frame state (subclasses add inputs and the update)."""

    def __init__(self, width_px: int, height_px: int, period_s: float):
        super().__init__()
        blank = np.zeros((height_px, width_px), np.uint8)
        self._blank = blank
        self._state = self.DeclareAbstractState(AbstractValue.Make(HeldFrame(blank, blank)))
        ticket = {self.abstract_state_ticket(self._state)}
        self._image_port = self.DeclareAbstractOutputPort(
            "ultrasound.image", lambda: AbstractValue.Make(_ToImage(blank)), self._CalcImage,
            prerequisites_of_calc=ticket)
        self._time_port = self.DeclareVectorOutputPort("ultrasound.timestamp", 1, self._CalcTimestamp,
                                                       prerequisites_of_calc=ticket)
        self._pose_port = self.DeclareAbstractOutputPort(
            "ultrasound.X_BP", lambda: AbstractValue.Make(RigidTransform()), self._CalcPose,
            prerequisites_of_calc=ticket)
        self._mask_port = self.DeclareAbstractOutputPort(
            "ultrasound.mask", lambda: AbstractValue.Make(_ToImage(blank)), self._CalcMask,
            prerequisites_of_calc=ticket)
        self.period_s = float(period_s)

    def _Held(self, context) -> HeldFrame:
        return context.get_abstract_state(self._state).get_value()

    def _CalcImage(self, context, output):
        output.set_value(_ToImage(self._Held(context).image))

    def _CalcMask(self, context, output):
        output.set_value(_ToImage(self._Held(context).mask))

    def _CalcTimestamp(self, context, output):
        output.SetAtIndex(0, self._Held(context).t_s)

    def _CalcPose(self, context, output):
        output.set_value(self._Held(context).X_BP)


class FramePoseFromBodyPoses(LeafSystem):
    """The pose in the world of a frame fixed to a plant body, from the plant's body poses.

    .. pydrake_system::

        name: FramePoseFromBodyPoses
        input_ports:
        - body_poses
        output_ports:
        - X_WF

    ``body_poses``: the plant's (or the simulated station's) ``body_poses`` output; ``X_WF``:
    abstract RigidTransform of ``frame`` (e.g. the probe's ``probe_tip``: the simulated source's
    ``X_BP``, with the world = the robot base).
    """

    def __init__(self, plant, frame):
        super().__init__()
        self._body_index = int(frame.body().index())
        self._X_BF = frame.GetFixedPoseInBodyFrame()
        self._in = self.DeclareAbstractInputPort("body_poses", AbstractValue.Make([RigidTransform()]))
        self.DeclareAbstractOutputPort("X_WF", lambda: AbstractValue.Make(RigidTransform()), self._Calc)

    def _Calc(self, context, output):
        output.set_value(self._in.Eval(context)[self._body_index] @ self._X_BF)


class SimulatedUltrasoundSource(_FrameSourceBase):
    """The B-mode simulator at the frame rate, at the probe's pose in the plant.

    .. pydrake_system::

        name: SimulatedUltrasoundSource
        input_ports:
        - X_BP
        - X_BA (optional)
        - force_N (optional)
        output_ports:
        - ultrasound.image
        - ultrasound.timestamp
        - ultrasound.X_BP
        - ultrasound.mask
        - ultrasound.vessel_ids

    ``X_BP``: abstract RigidTransform, the probe tip in the robot base now. ``X_BA``: abstract
    RigidTransform, the patient's arm frame in the base (default: the constructor's, for a patient
    who does not move). ``force_N``: (1,) contact force along the beam, N (default: the
    simulator's estimate from the penetration). Every ``1 / frame_rate_Hz`` a frame is simulated
    with ``X_AP = X_BA^-1 X_BP``; the frame number seeds its electronic noise, so runs repeat.
    """

    def __init__(self, simulator, X_BA: RigidTransform = RigidTransform(), *,
                 asynchronous: bool = False):
        super().__init__(simulator.W, simulator.H, 1.0 / simulator.config.image.frame_rate_Hz)
        self._sim = simulator
        self._X_BA = X_BA
        self._async = asynchronous
        self._jobs = {}
        self._executor = None
        self._pose_in = self.DeclareAbstractInputPort("X_BP", AbstractValue.Make(RigidTransform()))
        self._arm_in = self.DeclareAbstractInputPort("X_BA", AbstractValue.Make(RigidTransform()))
        self._force_in = self.DeclareVectorInputPort("force_N", 1)
        self.DeclareAbstractOutputPort(
            "ultrasound.vessel_ids", lambda: AbstractValue.Make(_ToImage(self._blank)), self._CalcVesselIds,
            prerequisites_of_calc={self.abstract_state_ticket(self._state)})
        self.DeclarePeriodicUnrestrictedUpdateEvent(self.period_s, 0.0, self._Acquire)

    def _CalcVesselIds(self, context, output):
        ids = self._Held(context).vessel_ids
        output.set_value(_ToImage(self._blank if ids is None else ids))

    def _Simulate(self, X_AP, force, seed):
        """(image, mask 0/255, vessel ids, why) of one frame, all (H, W) uint8."""
        try:
            frame = self._sim.Simulate(X_AP, force_N=force, noise_seed=seed)
            return frame.image, np.where(frame.mask, 255, 0).astype(np.uint8), frame.vessel_ids, ""
        except DrakeUsError as e:
            # A pose the simulator refuses (NaN from a diverging plant) shows as a black frame.
            return self._blank, self._blank, self._blank, str(e)

    @staticmethod
    def _Key(job) -> tuple:
        t, _, X_AP, force, seed = job
        return (t, seed, force, X_AP.GetAsMatrix34().tobytes())

    def _Acquire(self, context, state):
        X_BP = self._pose_in.Eval(context)
        X_BA = self._arm_in.Eval(context) if self._arm_in.HasValue(context) else self._X_BA
        force = float(self._force_in.Eval(context)[0]) if self._force_in.HasValue(context) else None
        force = None if force is None else max(0.0, force)
        held = self._Held(context)
        # The frame number seeds the electronic noise (asynchronously, the frame in the making
        # already has the next number).
        seed = held.pending[4] + 1 if held.pending is not None else held.count
        job = (context.get_time(), X_BP, X_BA.inverse() @ X_BP, force, seed)
        if not self._async:
            image, mask, ids, why = self._Simulate(*job[2:])
            out = HeldFrame(image, mask, job[0], X_BP, held.count + 1, vessel_ids=ids)
        else:
            # The frame of the previous period comes out now (one period of latency, as a real
            # scanner's); this period's is simulated on a worker thread meanwhile (the kernels
            # release the GIL), so the imaging runs beside the plant. The worker only computes a
            # pure function of the job's inputs: a missing result (a restored context) is
            # simply computed here, so runs repeat exactly.
            image, mask, ids, why = held.image, held.mask, held.vessel_ids, ""
            t_frame, X_frame, count = held.t_s, held.X_BP, held.count
            if held.pending is not None:
                future = self._jobs.pop(self._Key(held.pending), None)
                image, mask, ids, why = future.result() if future is not None else self._Simulate(*held.pending[2:])
                t_frame, X_frame, count = held.pending[0], held.pending[1], held.count + 1
            if self._executor is None:
                from drake_us.worker_threads import SingleWorkerExecutor

                self._executor = SingleWorkerExecutor("ultrasound")
            self._jobs = {self._Key(job): self._executor.submit(self._Simulate, *job[2:])}
            out = HeldFrame(image, mask, t_frame, X_frame, count, pending=job, vessel_ids=ids)
        if why:
            _log.warning("ultrasound frame at t = %.3f s is black: %s", out.t_s, why)
        state.get_mutable_abstract_state(self._state).set_value(out)
        return EventStatus.Succeeded()


class FrameFolderSource(_FrameSourceBase):
    """Replays a recorded frame folder: at time t, the last frame acquired at or before t.

    .. pydrake_system::

        name: FrameFolderSource
        output_ports:
        - ultrasound.image
        - ultrasound.timestamp
        - ultrasound.X_BP
        - ultrasound.mask

    Time 0 of the simulation is the folder's first frame time (``start_time_s`` shifts it). The
    folder is checked when the system is built (one error for a malformed folder); frames are read
    when they become current.
    """

    def __init__(self, folder, *, start_time_s: float = 0.0, check_period_s: float | None = None):
        self._folder = LoadFrameFolder(folder)
        if len(self._folder) == 0:
            raise DrakeUsError(f"the frame folder {folder} holds no frames.")
        g = self._folder.geometry
        t = self._folder.t_s
        # Checked as often as frames arrive (at most every millisecond, a frame of a 1 kHz grabber).
        gaps = np.diff(t)
        period = check_period_s or (max(float(np.min(gaps[gaps > 0])), 1e-3) if np.any(gaps > 0) else 1.0 / 30)
        super().__init__(g.width_px, g.height_px, period)
        self._times = t - t[0] + float(start_time_s)
        self.DeclarePeriodicUnrestrictedUpdateEvent(self.period_s, 0.0, self._Acquire)
        self.DeclareInitializationUnrestrictedUpdateEvent(self._Acquire)

    def _Acquire(self, context, state):
        i = int(np.searchsorted(self._times, context.get_time() + 1e-9, side="right")) - 1
        held = self._Held(context)
        if i < 0 or i == held.count - 1:
            return EventStatus.DidNothing()
        image = self._folder.Frame(i)
        mask = (self._folder.Mask(i).astype(np.uint8) * 255) if self._folder.mask_paths is not None else self._blank
        state.get_mutable_abstract_state(self._state).set_value(
            HeldFrame(image, mask, float(self._times[i]), self._folder.X_BP(i), i + 1))
        return EventStatus.Succeeded()


class FrameGrabberSource(_FrameSourceBase):
    """Frames from a video-capture device (hardware) with the probe pose at acquisition.

    .. pydrake_system::

        name: FrameGrabberSource
        input_ports:
        - X_BP
        output_ports:
        - ultrasound.image
        - ultrasound.timestamp
        - ultrasound.X_BP
        - ultrasound.mask

    ``X_BP``: the probe tip in the base now (from the robot's measured state). A failed read keeps
    the last frame (its timestamp does not advance, which the supervisor's image watchdog sees).
    The pose stamped on a frame is the input's value ``latency_s`` earlier (kept in a short
    history in the state).
    """

    def __init__(self, config: FrameGrabberConfig | None = None, *, capture=None):
        config = config or FrameGrabberConfig()
        super().__init__(config.width_px, config.height_px, 1.0 / config.frame_rate_Hz)
        self._config = config
        if capture is None:
            device = int(config.device) if str(config.device).isdigit() else config.device
            capture = cv2.VideoCapture(device)
        if not capture.isOpened():
            raise DrakeUsError(f"cannot open the frame grabber {config.device!r} (no device or file).")
        self._capture = capture
        self._pose_in = self.DeclareAbstractInputPort("X_BP", AbstractValue.Make(RigidTransform()))
        self._history = self.DeclareAbstractState(AbstractValue.Make(list()))
        self.DeclarePeriodicUnrestrictedUpdateEvent(self.period_s, 0.0, self._Acquire)

    def _Acquire(self, context, state):
        t = context.get_time()
        history = [h for h in context.get_abstract_state(self._history).get_value()
                   if h[0] >= t - self._config.latency_s - 1.0]
        history.append((t, self._pose_in.Eval(context)))
        state.get_mutable_abstract_state(self._history).set_value(history)
        ok, frame = self._capture.read()
        if not ok or frame is None:
            return EventStatus.DidNothing()
        image = GrabbedToFrame(frame, self._config)
        t_acq = t - self._config.latency_s
        X_BP = min(history, key=lambda h: abs(h[0] - t_acq))[1]
        held = self._Held(context)
        state.get_mutable_abstract_state(self._state).set_value(
            HeldFrame(image, self._blank, t_acq, X_BP, held.count + 1))
        return EventStatus.Succeeded()


def GrabbedToFrame(frame: np.ndarray, config: FrameGrabberConfig) -> np.ndarray:
    """A grabbed video frame (H, W) or (H, W, 3) BGR -> the (height_px, width_px) uint8 B-mode image."""
    if frame.ndim == 3:
        frame = cv2.cvtColor(frame, cv2.COLOR_BGR2GRAY)
    if frame.dtype != np.uint8:
        raise DrakeUsError(f"the frame grabber delivers {frame.dtype} images; 8-bit video is expected.")
    if config.crop_px:
        if len(config.crop_px) != 4:
            raise DrakeUsError("frame grabber crop_px must be [x, y, width, height].")
        x, y, w, h = (int(v) for v in config.crop_px)
        if w <= 0 or h <= 0 or x < 0 or y < 0 or x + w > frame.shape[1] or y + h > frame.shape[0]:
            raise DrakeUsError(f"frame grabber crop_px {config.crop_px} lies outside the {frame.shape[1]} x "
                               f"{frame.shape[0]} video.")
        frame = frame[y:y + h, x:x + w]
    return cv2.resize(frame, (config.width_px, config.height_px), interpolation=cv2.INTER_AREA)


def _MaskArray(value, shape) -> np.ndarray:
    """(H, W) uint8 from an ImageGrey8U or a numpy mask; a segmenter's empty mask (before its
    first frame) as zeros of the frame's shape."""
    array = np.asarray(value.data[:, :, 0] if hasattr(value, "data") and not isinstance(value, np.ndarray)
                       else value)
    if array.shape != tuple(shape):
        return np.zeros(shape, np.uint8)
    return array.astype(np.uint8)


class FrameFolderRecorder(LeafSystem):
    """Writes the frames of a source into a frame folder as they arrive.

    .. pydrake_system::

        name: FrameFolderRecorder
        input_ports:
        - ultrasound.image
        - ultrasound.timestamp
        - ultrasound.X_BP
        - ultrasound.mask (optional)
        - ultrasound.mask_truth (optional)
        - ultrasound.vessel_ids (optional)
        - ultrasound.mask_timestamp (optional)

    ``ultrasound.mask``: abstract ImageGrey8U, or with ``mask_is_array`` an (H, W) numpy mask (the
    ArterySegmenter's), to write to masks/; ``ultrasound.mask_truth``: the simulator's mask, to masks_truth/;
    ``ultrasound.vessel_ids``: the simulator's artery labels, to vessel_ids/. Connect
    them so that they belong to the frame on ``ultrasound.image`` when the recorder runs (its
    events fall at ``offset_s`` into each period), or give ``ultrasound.mask_timestamp`` (1,) the
    time of the frame ``ultrasound.mask`` belongs to (an asynchronous segmenter's masks come
    later than their frames): every frame is then written with an empty mask, rewritten when its
    own arrives, so each frame has one.
    A frame is written when the timestamp moves on (checked by a publish event every ``period_s``,
    so run it at least as often as the source's frame rate); ``frames.csv`` is
    kept current every 30 frames and at ``Close()``, so an interrupted scan keeps a readable folder.
    ``background_writes``: the PNGs are written on a worker thread (FrameFolderWriter's
    ``background``); the folder is whole after ``Close()``.
    """

    def __init__(self, out_dir, geometry: ImageGeometry, X_PI: RigidTransform, *, period_s: float = 1.0 / 30,
                 with_masks: bool = True, offset_s: float | None = None, mask_is_array: bool = False,
                 background_writes: bool = False):
        super().__init__()
        self.writer = FrameFolderWriter(out_dir, geometry, X_PI, background=background_writes)
        self._with_masks = with_masks
        blank = _ToImage(np.zeros((geometry.height_px, geometry.width_px), np.uint8))
        self._image_in = self.DeclareAbstractInputPort("ultrasound.image", AbstractValue.Make(blank))
        self._time_in = self.DeclareVectorInputPort("ultrasound.timestamp", 1)
        self._pose_in = self.DeclareAbstractInputPort("ultrasound.X_BP", AbstractValue.Make(RigidTransform()))
        # A segmenter's mask is a numpy (H, W) bool array, a source's an ImageGrey8U.
        mask_model = np.zeros((0, 0), bool) if mask_is_array else blank
        self._mask_in = self.DeclareAbstractInputPort("ultrasound.mask", AbstractValue.Make(mask_model))
        self._truth_in = self.DeclareAbstractInputPort("ultrasound.mask_truth", AbstractValue.Make(blank))
        self._ids_in = self.DeclareAbstractInputPort("ultrasound.vessel_ids", AbstractValue.Make(blank))
        self._mask_time_in = self.DeclareVectorInputPort("ultrasound.mask_timestamp", 1)
        self._blank = np.zeros((geometry.height_px, geometry.width_px), np.uint8)
        self._last_mask_index = None
        self.DeclarePeriodicPublishEvent(period_s, 0.5 * period_s if offset_s is None else offset_s,
                                         self._Record)

    def _Record(self, context):
        # A sink like Drake's loggers: the folder is its output; the last written time is the
        # writer's own record, not simulation state.
        wrote = False
        late_masks = self._mask_time_in.HasValue(context)
        t = float(self._time_in.Eval(context)[0])
        if t >= 0 and not (self.writer.count and t <= self.writer.last_time_s):
            image = self._image_in.Eval(context).data[:, :, 0]
            mask = truth = ids = None
            if self._with_masks and self._mask_in.HasValue(context):
                mask = self._blank if late_masks else _MaskArray(self._mask_in.Eval(context), image.shape)
            if self._with_masks and self._truth_in.HasValue(context):
                truth = _MaskArray(self._truth_in.Eval(context), image.shape)
            if self._with_masks and self._ids_in.HasValue(context):
                ids = np.array(self._ids_in.Eval(context).data[:, :, 0])
            self.writer.Write(t, self._pose_in.Eval(context), np.array(image), mask=mask, mask_truth=truth,
                              vessel_ids=ids)
            wrote = True
        if late_masks and self._with_masks and self._mask_in.HasValue(context):
            t_mask = float(self._mask_time_in.Eval(context)[0])
            index = self.writer.IndexAt(t_mask) if np.isfinite(t_mask) and t_mask >= 0 else None
            if index is not None and index != self._last_mask_index:
                self.writer.WriteMask(index, _MaskArray(self._mask_in.Eval(context), self._blank.shape))
                self._last_mask_index = index
                wrote = True
        return EventStatus.Succeeded() if wrote else EventStatus.DidNothing()

    def Close(self):
        return self.writer.Close()
