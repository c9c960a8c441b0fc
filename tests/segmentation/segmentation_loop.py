"""A kinematic closed loop for the centering tests (not a test module itself).

probe: the trajectory source's lateral blend (the same ruckig CorrectionBlender at 1 kHz) of the
``lateral_correction`` request; image: a synthetic frame with the artery (a dark disk) at the
column where it lies relative to the probe; a threshold "segmenter" (the network's interface);
the ArterySegmenter and CenteringSystem under test close the loop.
"""

import cv2
import numpy as np
from pydrake.common.value import AbstractValue
from pydrake.math import RigidTransform, RollPitchYaw
from pydrake.systems.analysis import Simulator
from pydrake.systems.framework import DiagramBuilder, LeafSystem
from pydrake.systems.primitives import VectorLogSink
from pydrake.systems.sensors import ImageGrey8U

from drake_us.planning.blending import BlendingConfig, CorrectionBlender
from drake_us.segmentation.config import CenteringConfig
from drake_us.segmentation.segmenter import TrackState
from drake_us.segmentation.systems import ArterySegmenter, CenteringSystem

W = 256
SX = 38.4e-3 / W
X_PI = RigidTransform(RollPitchYaw(np.pi / 2, 0, 0), [-0.0192, 0, 0])


class ThresholdSegmenter:
    """Dark pixels = artery (stands in for the network; same Step interface)."""

    def Step(self, frame, state=None):
        return frame < 40, TrackState()


class KinematicProbe(LeafSystem):
    """Lateral offset of the probe: ruckig blend of the request (what ScanTrajectorySource does)."""

    def __init__(self, period_s=0.001):
        super().__init__()
        self._blender = CorrectionBlender(BlendingConfig(), period_s)
        self._in = self.DeclareVectorInputPort("lateral_correction", 2)
        self._x = self.DeclareDiscreteState(6)
        self.DeclarePeriodicDiscreteUpdateEvent(period_s, 0.0, self._Update)
        self.DeclareStateOutputPort("offset", self._x)

    def _Update(self, context, state):
        x = context.get_discrete_state(self._x).get_value()
        p, v, a = self._blender.Step(x[0:2], x[2:4], x[4:6], self._in.Eval(context))
        state.set_value(self._x, np.concatenate([p, v, a]))


class ArteryImage(LeafSystem):
    """Frames with the artery at lateral position ``artery_x_m`` (along +x of P) from the path;
    ``blank_after_s``: frames become blank (probe lifted) from then on."""

    def __init__(self, artery_x_m, blank_after_s=np.inf, seed=0):
        super().__init__()
        self._a = artery_x_m
        self._blank = blank_after_s
        self._offset = self.DeclareVectorInputPort("offset", 6)
        rng = np.random.default_rng(seed)
        self._speckle = (90 + 60 * rng.random((256, 256))).astype(np.uint8)
        self.DeclareAbstractOutputPort("image", lambda: AbstractValue.Make(np.zeros((0, 0), np.uint8)), self._Calc)

    def _Calc(self, context, output):
        if context.get_time() >= self._blank:
            output.set_value(np.zeros((256, 256), np.uint8))
            return
        x = self._offset.Eval(context)[0]
        u = (self._a - x) / SX + W / 2 - 0.5
        frame = self._speckle.copy()
        cv2.circle(frame, (int(round(u * 16)), 120 * 16), 12 * 16, 10, -1, shift=4)
        output.set_value(frame)


def RunLoop(config: CenteringConfig, artery_x_m=0.004, duration_s=4.0, blank_after_s=np.inf):
    """Simulates the loop; returns times (s), probe offsets x (m) and the stop flag at the end."""
    b = DiagramBuilder()
    probe = b.AddSystem(KinematicProbe())
    image = b.AddSystem(ArteryImage(artery_x_m, blank_after_s))
    seg = b.AddSystem(ArterySegmenter(ThresholdSegmenter(), numpy_input=True))
    cen = b.AddSystem(CenteringSystem(config, X_PI, W, SX))
    b.Connect(probe.get_output_port(), image.get_input_port())
    b.Connect(image.get_output_port(), seg.GetInputPort("ultrasound.image"))
    b.Connect(seg.GetOutputPort("centroid"), cen.GetInputPort("centroid"))
    b.Connect(seg.GetOutputPort("visible"), cen.GetInputPort("visible"))
    b.Connect(cen.GetOutputPort("lateral_correction"), probe.get_input_port())
    log = b.AddSystem(VectorLogSink(6, publish_period=0.01))
    b.Connect(probe.get_output_port(), log.get_input_port())
    diagram = b.Build()
    sim = Simulator(diagram)
    sim.AdvanceTo(duration_s)
    ctx = sim.get_mutable_context()
    data = log.FindLog(ctx)
    stop = cen.GetOutputPort("stop").Eval(cen.GetMyContextFromRoot(ctx))[0]
    return data.sample_times(), data.data()[0], stop


class PathPose(LeafSystem):
    """X_BP (abstract RigidTransform; B = the arm frame A here) of a probe scanning at ``speed_m_s``
    along a path ``path_offset_m`` beside the volunteer's radial artery, shifted by the blended
    lateral offset."""

    def __init__(self, arm, path_offset_m=0.004, speed_m_s=0.01, start_fraction=0.4):
        super().__init__()
        from drake_us.segmentation.dataset import ArteryRange

        lo, hi = ArteryRange(arm)
        self._arm, self._s0, self._v, self._d = arm, lo + start_fraction * (hi - lo), speed_m_s, path_offset_m
        self._offset = self.DeclareVectorInputPort("offset", 6)
        self.DeclareAbstractOutputPort("X_BP", lambda: AbstractValue.Make(RigidTransform()), self._Calc)

    def _Calc(self, context, output):
        from drake_us.segmentation.dataset import SkinPose

        x = self._offset.Eval(context)[0]
        output.set_value(SkinPose(self._arm, self._s0 + self._v * context.get_time(), self._d + x))


class MaskError(LeafSystem):
    """Lateral error (mm) of the probe from the artery's centre in the source's own truth mask,
    sampled each frame (NaN without the artery)."""

    def __init__(self, width_px, sx_m, period_s=1 / 30):
        super().__init__()
        self._w, self._sx = width_px, sx_m
        self._mask = self.DeclareAbstractInputPort("mask", AbstractValue.Make(ImageGrey8U()))
        self._x = self.DeclareDiscreteState(1)
        self.DeclarePeriodicDiscreteUpdateEvent(period_s, 0.0, self._Update)
        self.DeclareStateOutputPort("error_mm", self._x)

    def _Update(self, context, state):
        m = np.asarray(self._mask.Eval(context).data)[..., 0]
        xs = np.nonzero(m)[1]
        state.set_value(self._x, [((xs.mean() + 0.5) - self._w / 2) * self._sx * 1e3 if len(xs) else np.nan])


def RunImagedLoop(config: CenteringConfig, segmenter, duration_s=3.0, volunteer="V5", **kwargs):
    """Kinematic probe + the imaging stage's SimulatedUltrasoundSource + a real segmenter + the
    centering; returns (t, lateral error of the probe from the artery, mm) per frame."""
    from drake_us.atlas.anatomy.model import ArmModel
    from drake_us.imaging.bmode import BModeSimulator
    from drake_us.imaging.systems import SimulatedUltrasoundSource
    from drake_us.imaging.tissue import AnalyticTissue

    arm = ArmModel(volunteer, 140.0)
    us = BModeSimulator(AnalyticTissue(arm))
    b = DiagramBuilder()
    probe = b.AddSystem(KinematicProbe())
    pose = b.AddSystem(PathPose(arm, **kwargs))
    source = b.AddSystem(SimulatedUltrasoundSource(us))
    seg = b.AddSystem(ArterySegmenter(segmenter))
    cen = b.AddSystem(CenteringSystem(config, us.X_PI, us.W, us.sx))
    err = b.AddSystem(MaskError(us.W, us.sx))
    b.Connect(probe.get_output_port(), pose.get_input_port())
    b.Connect(pose.get_output_port(), source.GetInputPort("X_BP"))
    b.Connect(source.GetOutputPort("ultrasound.image"), seg.GetInputPort("ultrasound.image"))
    b.Connect(source.GetOutputPort("ultrasound.mask"), err.get_input_port())
    b.Connect(seg.GetOutputPort("centroid"), cen.GetInputPort("centroid"))
    b.Connect(seg.GetOutputPort("visible"), cen.GetInputPort("visible"))
    b.Connect(cen.GetOutputPort("lateral_correction"), probe.get_input_port())
    log = b.AddSystem(VectorLogSink(1, publish_period=1 / 30))
    b.Connect(err.get_output_port(), log.get_input_port())
    sim = Simulator(b.Build())
    sim.AdvanceTo(duration_s)
    data = log.FindLog(sim.get_mutable_context())
    t, e = data.sample_times(), data.data()[0]
    keep = t > 0.1  # the first frames precede the first image
    return t[keep], e[keep]
