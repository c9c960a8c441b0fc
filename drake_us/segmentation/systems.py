"""Drake shells: :class:`ArterySegmenter` (frames -> tracked artery) and :class:`CenteringSystem`
(tracked artery -> the scan diagram's ``lateral_correction``)."""

from __future__ import annotations

import dataclasses as dc
import logging

import numpy as np
from pydrake.common.value import AbstractValue
from pydrake.systems.framework import EventStatus, LeafSystem
from pydrake.systems.sensors import ImageGrey8U

from drake_us.errors import DrakeUsError
from drake_us.planning.blending import BlendingConfig
from drake_us.segmentation import centering as law
from drake_us.segmentation.centering import CenteringLaw
from drake_us.segmentation.config import CenteringConfig
from drake_us.segmentation.segmenter import (Segmenter, TrackedFrame, TrackFrame, TrackRules,
                                             TrackState)

_log = logging.getLogger(__name__)

# A frame whose grey values spread less than this is blank (probe in the air, frozen grabber).
BLANK_STD = 2.0


@dc.dataclass
class SegmenterState:
    """The ArterySegmenter's abstract state: the track and the last outputs."""

    track: TrackState = dc.field(default_factory=TrackState)
    mask: np.ndarray = dc.field(default_factory=lambda: np.zeros((0, 0), bool))
    centroid: np.ndarray = dc.field(default_factory=lambda: np.full(2, np.nan))
    visible: bool = False
    message: str = "no frame yet"
    # Timestamp of the frame segmented last (with the timestamp input connected), s.
    frame_t_s: float = float("-inf")
    # Asynchronously: the frame on the worker, (timestamp, frame (H, W) uint8).
    pending: tuple | None = None


def _AsArray(frame):
    """numpy (H, W) from a numpy array or a pydrake Image (ImageGray8U: (H, W, 1))."""
    if hasattr(frame, "data") and hasattr(frame, "width") and not isinstance(frame, np.ndarray):
        frame = np.asarray(frame.data)
    frame = np.asarray(frame)
    if frame.ndim == 3 and frame.shape[2] == 1:
        frame = frame[:, :, 0]
    return frame


class ArterySegmenter(LeafSystem):
    """Segments and tracks the target artery in every frame (U-Net or OF-UNet).

    .. pydrake_system::

        name: ArterySegmenter
        input_ports:
        - ultrasound.image
        - ultrasound.timestamp (optional)
        - expected_column (optional)
        - expected_slope (optional)
        output_ports:
        - mask
        - centroid
        - visible
        - mask_timestamp

    ``ultrasound.image``: abstract, the B-mode frame as a pydrake ``ImageGrey8U`` (what the
    sources of drake_us.imaging.systems output), or with ``numpy_input=True`` a numpy (H, W)
    uint8 array. It is read once per ``period_s`` (the frame rate, at ``offset_s`` into each
    period: after the source's update, the segmenter sees the frame acquired in that period) in an
    unrestricted update; with ``ultrasound.timestamp`` connected, only a frame newer than the last
    one segmented is read (a grabber that stops sending holds the track and its outputs); the track (previous frame and mask for the OF-UNet) lives in abstract
    state. ``mask``: abstract (H, W) bool of the tracked artery; ``centroid``: (2,) column, row of
    the tracked component, px (NaN when not visible); ``visible``: (1,) 1 when it is. A frame of
    the wrong type, dtype or channel count, or a blank frame, gives visible 0 and a logged reason,
    never a crash. ``mask_timestamp``: (1,) the timestamp of the frame the outputs belong to.
    ``asynchronous`` (needs ``ultrasound.timestamp``): each new frame is segmented on a worker
    thread while the simulation runs on; its result comes out one period later (the track still
    goes frame by frame: each frame's network call gets the previous frame's result).
    ``expected_column``: (1,) the column, px, where the plan puts the artery (the centering's
    output of that name; NaN or unconnected: no plan), which with ``rules`` tells the tracked
    artery from other vessels (segmenter.TrackFrame); ``expected_slope``: (1,) how that column
    moves per row down the image, px/px (the centering's output of that name; unconnected: 0).
    ``fallback``: a single-frame network that
    looks again at a frame where the tracked artery was not found.
    """

    def __init__(self, segmenter: Segmenter, *, period_s: float = 1 / 30, rules: TrackRules = TrackRules(),
                 fallback: Segmenter | None = None, numpy_input: bool = False, offset_s: float = 0.0,
                 asynchronous: bool = False):
        super().__init__()
        self._segmenter = segmenter
        self._async = asynchronous
        self._jobs = {}
        self._executor = None
        self._rules = rules
        self._fallback = fallback
        model = np.zeros((0, 0), np.uint8) if numpy_input else ImageGrey8U()
        self._image_port = self.DeclareAbstractInputPort("ultrasound.image", AbstractValue.Make(model))
        self._time_port = self.DeclareVectorInputPort("ultrasound.timestamp", 1)
        self._expected_port = self.DeclareVectorInputPort("expected_column", 1)
        self._slope_port = self.DeclareVectorInputPort("expected_slope", 1)
        self._state_index = self.DeclareAbstractState(AbstractValue.Make(SegmenterState()))
        self.DeclarePeriodicUnrestrictedUpdateEvent(period_s, offset_s, self._Segment)
        ticket = {self.abstract_state_ticket(self._state_index)}
        self._mask_port = self.DeclareAbstractOutputPort(
            "mask", lambda: AbstractValue.Make(np.zeros((0, 0), bool)), self._CalcMask, prerequisites_of_calc=ticket)
        self._centroid_port = self.DeclareVectorOutputPort("centroid", 2, self._CalcCentroid,
                                                           prerequisites_of_calc=ticket)
        self._visible_port = self.DeclareVectorOutputPort("visible", 1, self._CalcVisible,
                                                          prerequisites_of_calc=ticket)
        self.DeclareVectorOutputPort("mask_timestamp", 1,
                                     lambda c, o: o.SetAtIndex(0, self._State(c).frame_t_s),
                                     prerequisites_of_calc=ticket)

    def _State(self, context) -> SegmenterState:
        return context.get_abstract_state(self._state_index).get_value()

    def _Segment(self, context, state):
        old = self._State(context)
        stamp = None
        if self._time_port.HasValue(context):
            stamp = float(self._time_port.Eval(context)[0])
        if self._async:
            return self._SegmentAsync(context, state, old, stamp)
        if stamp is not None and stamp <= old.frame_t_s:
            return EventStatus.DidNothing()
        new = SegmenterState(track=old.track, centroid=np.full(2, np.nan),
                             frame_t_s=stamp if stamp is not None else old.frame_t_s)
        if not self._image_port.HasValue(context):
            new.message = "no image connected"
        else:
            frame, why = self._ReadFrame(context)
            if frame is None:
                new.message = why
                if why == "blank frame":
                    new.mask = np.zeros(_AsArray(self._image_port.Eval(context)).shape, bool)
            else:
                self._Finish(new, self._Track(frame, old.track, old.centroid, self._Expected(context)))
        self._Store(context, state, old, new)
        return EventStatus.Succeeded()

    def _ReadFrame(self, context):
        """(frame (H, W) uint8, "") or (None, why not)."""
        try:
            frame = _AsArray(self._image_port.Eval(context))
            if frame.size and frame.ndim == 2 and frame.dtype == np.uint8 and frame.std() < BLANK_STD:
                return None, "blank frame"
            from drake_us.segmentation.segmenter import CheckFrame

            return CheckFrame(frame), ""
        except DrakeUsError as e:
            return None, str(e)

    def _Expected(self, context) -> np.ndarray:
        """(2,) the plan's column at the probe face, px (NaN: no plan), and its slope, px/px."""
        u = float(self._expected_port.Eval(context)[0]) if self._expected_port.HasValue(context) else np.nan
        slope = float(self._slope_port.Eval(context)[0]) if self._slope_port.HasValue(context) else 0.0
        return np.array([u, slope if np.isfinite(slope) else 0.0])

    def _Track(self, frame, track, previous_uv, expected):
        return TrackFrame(self._segmenter, frame, track, previous_uv, expected_u=float(expected[0]),
                          expected_slope=float(expected[1]), rules=self._rules, fallback=self._fallback)

    def _Finish(self, new: SegmenterState, tracked: TrackedFrame) -> None:
        # The mask out is the tracked artery alone (empty when it was not found), the component
        # whose centroid is the output: the recorder writes it and the reconstruction builds the
        # vessel from it. At the bifurcation a network that finds arteries well also marks the
        # sister branch beside the target (V1 at 120 deg: 334 of 2152 frames), and the whole
        # mask took the reconstructed centreline onto it.
        new.track = tracked.state
        new.mask = tracked.artery if tracked.artery is not None else np.zeros(tracked.mask.shape, bool)
        if tracked.centroid_uv is not None:
            new.centroid, new.visible, new.message = tracked.centroid_uv, True, ""
        else:
            new.message = "no artery in the frame"

    def _Store(self, context, state, old, new) -> None:
        if new.message and new.message != old.message:
            _log.info("t=%.3f s: %s", context.get_time(), new.message)
        state.get_mutable_abstract_state(self._state_index).set_value(new)

    @staticmethod
    def _Key(stamp, frame, track, previous_uv, expected) -> tuple:
        prior = track.frame.tobytes() if track is not None and track.frame is not None else b""
        # As bytes: NaN (no track, no plan) never equals itself as a float.
        where = np.append(np.asarray(previous_uv, float), np.asarray(expected, float)).tobytes()
        return (stamp, hash(frame.tobytes()), hash(prior), where)

    def _SegmentAsync(self, context, state, old: SegmenterState, stamp):
        if stamp is None:
            raise DrakeUsError("an asynchronous ArterySegmenter needs ultrasound.timestamp")
        newest = old.pending[0] if old.pending is not None else old.frame_t_s
        if old.pending is None and stamp <= newest:
            return EventStatus.DidNothing()
        new = SegmenterState(track=old.track, centroid=np.full(2, np.nan), mask=old.mask,
                             frame_t_s=old.frame_t_s, message=old.message)
        if old.pending is not None:
            # The frame sent to the worker last period: its result becomes the outputs.
            t_frame, frame, previous_uv, expected = old.pending
            future = self._jobs.pop(self._Key(t_frame, frame, old.track, previous_uv, expected), None)
            result = (future.result() if future is not None
                      else self._Track(frame, old.track, previous_uv, expected))
            new.frame_t_s = t_frame
            self._Finish(new, result)
        if stamp > newest and self._image_port.HasValue(context):
            frame, why = self._ReadFrame(context)
            if frame is None:
                # Nothing to segment: the outputs say so at once (a blank frame is not queued).
                new.frame_t_s, new.visible, new.centroid, new.message = stamp, False, np.full(2, np.nan), why
                if why == "blank frame":
                    new.mask = np.zeros(frame.shape if frame is not None else
                                        _AsArray(self._image_port.Eval(context)).shape, bool)
            else:
                if self._executor is None:
                    from drake_us.worker_threads import SingleWorkerExecutor

                    self._executor = SingleWorkerExecutor("segmenter")
                # The track as it stands after the previous frame's result, and the plan's column
                # now, go with the frame.
                previous_uv, expected = new.centroid.copy(), self._Expected(context)
                self._jobs = {self._Key(stamp, frame, new.track, previous_uv, expected):
                              self._executor.submit(self._Track, frame, new.track, previous_uv, expected)}
                new.pending = (stamp, frame, previous_uv, expected)
        self._Store(context, state, old, new)
        return EventStatus.Succeeded()

    def _CalcMask(self, context, output):
        output.set_value(self._State(context).mask)

    def _CalcCentroid(self, context, output):
        output.SetFromVector(self._State(context).centroid)

    def _CalcVisible(self, context, output):
        output.SetAtIndex(0, 1.0 if self._State(context).visible else 0.0)


class CenteringSystem(LeafSystem):
    """Keeps the tracked artery under the probe: the paper's sigma^k rule (centering.py).

    .. pydrake_system::

        name: CenteringSystem
        input_ports:
        - centroid
        - visible
        - phase (optional)
        - aimed_beam (optional)
        output_ports:
        - lateral_correction
        - stop
        - expected_column
        - expected_slope

    ``centroid`` (2,) px and ``visible`` (1,) from the ArterySegmenter; ``phase`` (1,) the
    trajectory source's phase (corrections only while it is ``scan``; unconnected: always).
    ``lateral_correction``: (2,) offset along +x, +y of the probe, m, for the scan diagram's
    input of that name. ``stop``: (1,) 1 once ``max_lost_frames`` frames in a row had no artery
    (the reason is logged). ``expected_column``: (1,) the image column, px, where the path without
    the correction puts the artery (for the ArterySegmenter's input of that name), at the probe
    face. ``aimed_beam``: (3,) the beam the planner aimed the commanded pose along, in the
    commanded probe frame (ScanTrajectorySource's output of that name; unconnected: +z): where
    the planner turned a pose within its image plane (planning.path.LimitBeamTilt) the aimed
    artery lies on that beam, and ``expected_slope`` (1,), px/px, is how far the plan's column
    moves per row down the image (needs ``pixel_spacing_y_m``). Updated once per ``period_s``;
    everything lives in discrete state.
    """

    def __init__(self, config: CenteringConfig, X_PI, image_width_px: int, pixel_spacing_x_m: float, *,
                 period_s: float = 1 / 30, blending: BlendingConfig | None = None,
                 blend_period_s: float = 0.001, scan_phase: int | None = None,
                 pixel_spacing_y_m: float | None = None):
        super().__init__()
        R_PI = X_PI.rotation().matrix() if hasattr(X_PI, "rotation") else np.asarray(X_PI)
        self._law = CenteringLaw(config, R_PI, image_width_px, pixel_spacing_x_m, blending=blending,
                                 blend_period_s=blend_period_s, pixel_spacing_y_m=pixel_spacing_y_m)
        if scan_phase is None:
            from drake_us.planning.command import Phase
            scan_phase = int(Phase.SCAN)
        self._scan_phase = scan_phase
        self._centroid_port = self.DeclareVectorInputPort("centroid", 2)
        self._visible_port = self.DeclareVectorInputPort("visible", 1)
        self._phase_port = self.DeclareVectorInputPort("phase", 1)
        self._aim_port = self.DeclareVectorInputPort("aimed_beam", 3)
        self._state_index = self.DeclareDiscreteState(law.InitialState())
        self.DeclarePeriodicDiscreteUpdateEvent(period_s, 0.0, self._Update)
        self._correction_port = self.DeclareVectorOutputPort(
            "lateral_correction", 2, self._CalcCorrection, prerequisites_of_calc={self.xd_ticket()})
        self._stop_port = self.DeclareVectorOutputPort("stop", 1, self._CalcStop,
                                                       prerequisites_of_calc={self.xd_ticket()})
        self.DeclareVectorOutputPort(
            "expected_column", 1, lambda c, o: o.SetAtIndex(0, self._law.ExpectedColumn(
                c.get_discrete_state(self._state_index).get_value())), prerequisites_of_calc={self.xd_ticket()})
        self.DeclareVectorOutputPort("expected_slope", 1, self._CalcSlope,
                                     prerequisites_of_calc={self._aim_port.ticket()})

    def _CalcSlope(self, context, output):
        slope = 0.0
        if self._aim_port.HasValue(context):
            slope = self._law.ExpectedSlope(self._aim_port.Eval(context))
        output.SetAtIndex(0, slope)

    def _Update(self, context, discrete_state):
        x = context.get_discrete_state(self._state_index).get_value()
        active = True
        if self._phase_port.HasValue(context):
            active = int(round(self._phase_port.Eval(context)[0])) == self._scan_phase
        uv = self._centroid_port.Eval(context)
        visible = self._visible_port.Eval(context)[0] > 0.5
        x_new, reason = self._law.Update(x, context.get_time(), None, active=active,
                                         centroid_uv=np.asarray(uv) if visible else np.full(2, np.nan))
        if reason and x[law.STOPPED] < 0.5:
            _log.warning("%s", reason)
        discrete_state.set_value(self._state_index, x_new)

    def _CalcCorrection(self, context, output):
        output.SetFromVector(context.get_discrete_state(self._state_index).get_value()[law.OUT])

    def _CalcStop(self, context, output):
        output.SetAtIndex(0, context.get_discrete_state(self._state_index).get_value()[law.STOPPED])
