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
    seg = b.AddSystem(ArterySegmenter(ThresholdSegmenter()))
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


class SimulatedImage(LeafSystem):
    """B-mode frames of the simulator along a path ``path_offset_m`` beside the volunteer's radial
    artery, scanned at ``speed_m_s`` from ``start_fraction`` of the artery, the probe shifted by
    the blended lateral offset. ``truth`` collects (t, lateral error of the probe from the
    artery's centre in mm, from the simulator's own mask) for every frame rendered."""

    def __init__(self, volunteer="V5", path_offset_m=0.004, speed_m_s=0.01, start_fraction=0.4):
        super().__init__()
        from drake_us.atlas.anatomy.model import ArmModel
        from drake_us.imaging.bmode import BModeSimulator
        from drake_us.imaging.tissue import AnalyticTissue
        from drake_us.segmentation.dataset import ArteryRange

        self.arm = ArmModel(volunteer, 140.0)
        self.sim = BModeSimulator(AnalyticTissue(self.arm))
        lo, hi = ArteryRange(self.arm)
        self._s0 = lo + start_fraction * (hi - lo)
        self._v = speed_m_s
        self._d = path_offset_m
        self.truth = []
        self._offset = self.DeclareVectorInputPort("offset", 6)
        self.DeclareAbstractOutputPort("image", lambda: AbstractValue.Make(np.zeros((0, 0), np.uint8)), self._Calc)

    def _Calc(self, context, output):
        from drake_us.segmentation.dataset import SkinPose

        t = context.get_time()
        x = self._offset.Eval(context)[0]
        f = self.sim.Simulate(SkinPose(self.arm, self._s0 + self._v * t, self._d + x), force_N=5.0,
                              noise_seed=int(t * 1000))
        ys, xs = np.nonzero(f.mask)
        err = ((xs.mean() + 0.5) - self.sim.W / 2) * self.sim.sx * 1e3 if len(xs) else np.nan
        self.truth.append((t, err))
        output.set_value(f.image)


def RunImagedLoop(config: CenteringConfig, segmenter, duration_s=3.0, **kwargs):
    """The loop with simulated B-mode frames and a real segmenter; returns (t, error mm) per frame."""
    b = DiagramBuilder()
    probe = b.AddSystem(KinematicProbe())
    image = b.AddSystem(SimulatedImage(**kwargs))
    seg = b.AddSystem(ArterySegmenter(segmenter))
    cen = b.AddSystem(CenteringSystem(config, image.sim.X_PI, image.sim.W, image.sim.sx))
    b.Connect(probe.get_output_port(), image.get_input_port())
    b.Connect(image.get_output_port(), seg.GetInputPort("ultrasound.image"))
    b.Connect(seg.GetOutputPort("centroid"), cen.GetInputPort("centroid"))
    b.Connect(seg.GetOutputPort("visible"), cen.GetInputPort("visible"))
    b.Connect(cen.GetOutputPort("lateral_correction"), probe.get_input_port())
    sim = Simulator(b.Build())
    sim.AdvanceTo(duration_s)
    data = np.array(image.truth)
    return data[:, 0], data[:, 1]
