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


# The station's robot follows its commanded pose through the hybrid impedance controller
# (drake_us/control: 2000 N/m tangential stiffness, damping ratio 1): with an apparent mass of about
# 5 kg at the probe that is a critically damped follower at sqrt(2000 / 5) = 20 rad/s, 0.1 s behind
# a command moving at constant speed. The centering law cannot see this lag (no pose input).
ROBOT_NATURAL_FREQUENCY_RAD_S = 20.0


class KinematicProbe(LeafSystem):
    """Lateral offset of the probe: ruckig blend of the request (what ScanTrajectorySource does),
    followed by the robot (a critically damped second-order lag at ``robot_rad_s``; None = the
    probe is exactly at the blend). Output ``offset`` (6,): the probe's offset (2,), the blend's
    (2,), the probe's velocity (2,)."""

    def __init__(self, period_s=0.001, robot_rad_s=None):
        super().__init__()
        self._blender = CorrectionBlender(BlendingConfig(), period_s)
        self._dt, self._wn = period_s, robot_rad_s
        self._in = self.DeclareVectorInputPort("lateral_correction", 2)
        self._x = self.DeclareDiscreteState(10)  # blend p, v, a; robot position, velocity
        self.DeclarePeriodicDiscreteUpdateEvent(period_s, 0.0, self._Update)
        self.DeclareVectorOutputPort("offset", 6, self._Calc, prerequisites_of_calc={self.xd_ticket()})

    def _Update(self, context, state):
        x = context.get_discrete_state(self._x).get_value()
        p, v, a = self._blender.Step(x[0:2], x[2:4], x[4:6], self._in.Eval(context))
        if self._wn is None:
            q, qd = p, v
        else:
            w = self._wn
            qd = x[8:10] + self._dt * (w * w * (p - x[6:8]) - 2.0 * w * x[8:10])
            q = x[6:8] + self._dt * qd
        state.set_value(self._x, np.concatenate([p, v, a, q, qd]))

    def _Calc(self, context, output):
        x = context.get_discrete_state(self._x).get_value()
        output.SetFromVector(np.concatenate([x[6:8], x[0:2], x[8:10]]))


class ArteryImage(LeafSystem):
    """Frames with the artery at lateral position ``artery_x_m`` (along +x of P) from the path,
    rendered at 30 Hz into state as SimulatedUltrasoundSource does (so the centering reads a
    frame two ticks after it was taken: ``image_latency_frames`` = 2); ``blank_after_s``: frames
    become blank (probe lifted) from then on."""

    def __init__(self, artery_x_m, blank_after_s=np.inf, seed=0, period_s=1 / 30):
        super().__init__()
        self._a = artery_x_m
        self._blank = blank_after_s
        self._offset = self.DeclareVectorInputPort("offset", 6)
        rng = np.random.default_rng(seed)
        self._speckle = (90 + 60 * rng.random((256, 256))).astype(np.uint8)
        self._frame = self.DeclareAbstractState(AbstractValue.Make(self._speckle.copy()))
        self.DeclarePeriodicUnrestrictedUpdateEvent(period_s, 0.0, self._Render)
        self.DeclareStateOutputPort("image", self._frame)

    def _Render(self, context, state):
        if context.get_time() >= self._blank:
            frame = np.zeros((256, 256), np.uint8)
        else:
            x = self._offset.Eval(context)[0]
            u = (self._a - x) / SX + W / 2 - 0.5
            frame = self._speckle.copy()
            cv2.circle(frame, (int(round(u * 16)), 120 * 16), 12 * 16, 10, -1, shift=4)
        state.get_mutable_abstract_state(self._frame).set_value(frame)


def RunLoop(config: CenteringConfig, artery_x_m=0.004, duration_s=4.0, blank_after_s=np.inf,
            robot_rad_s=ROBOT_NATURAL_FREQUENCY_RAD_S):
    """Simulates the loop; returns times (s), probe offsets x (m) and the stop flag at the end.
    ``robot_rad_s``: the robot's lag behind the blend (None: none)."""
    b = DiagramBuilder()
    probe = b.AddSystem(KinematicProbe(robot_rad_s=robot_rad_s))
    image = b.AddSystem(ArteryImage(artery_x_m, blank_after_s))
    seg = b.AddSystem(ArterySegmenter(ThresholdSegmenter(), numpy_input=True))
    cen = b.AddSystem(CenteringSystem(config, X_PI, W, SX))
    b.Connect(probe.get_output_port(), image.get_input_port())
    b.Connect(image.get_output_port(), seg.GetInputPort("ultrasound.image"))
    b.Connect(seg.GetOutputPort("centroid"), cen.GetInputPort("centroid"))
    b.Connect(seg.GetOutputPort("visible"), cen.GetInputPort("visible"))
    b.Connect(cen.GetOutputPort("lateral_correction"), probe.get_input_port())
    log = b.AddSystem(VectorLogSink(6, publish_period=0.005))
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


def RunImagedLoop(config: CenteringConfig, segmenter, duration_s=3.0, volunteer="V5",
                  robot_rad_s=ROBOT_NATURAL_FREQUENCY_RAD_S, **kwargs):
    """Kinematic probe (blend + robot lag) + the imaging stage's SimulatedUltrasoundSource + a real
    segmenter + the centering; returns (t, lateral error of the probe from the artery, mm) per frame."""
    from drake_us.atlas.anatomy.model import ArmModel
    from drake_us.imaging.bmode import BModeSimulator
    from drake_us.imaging.systems import SimulatedUltrasoundSource
    from drake_us.imaging.tissue import AnalyticTissue

    arm = ArmModel(volunteer, 140.0)
    us = BModeSimulator(AnalyticTissue(arm))
    b = DiagramBuilder()
    probe = b.AddSystem(KinematicProbe(robot_rad_s=robot_rad_s))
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
