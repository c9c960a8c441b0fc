import numpy as np
from pydrake.common.value import AbstractValue
from pydrake.systems.analysis import Simulator
from pydrake.systems.framework import DiagramBuilder
from pydrake.systems.primitives import ConstantValueSource

from drake_us.segmentation.segmenter import Segmenter
from drake_us.segmentation.synthetic import SyntheticSequence
from drake_us.segmentation.systems import ArterySegmenter


def _Run(segmenter, frame, t=0.1):
    b = DiagramBuilder()
    src = b.AddSystem(ConstantValueSource(AbstractValue.Make(frame)))
    seg = b.AddSystem(ArterySegmenter(segmenter, numpy_input=True))
    b.Connect(src.get_output_port(), seg.GetInputPort("ultrasound.image"))
    sim = Simulator(b.Build())
    sim.AdvanceTo(t)
    ctx = seg.GetMyContextFromRoot(sim.get_context())
    return (seg.GetOutputPort("mask").Eval(ctx), seg.GetOutputPort("centroid").Eval(ctx),
            seg.GetOutputPort("visible").Eval(ctx)[0])


class _Dark:
    def Step(self, frame, state=None):
        from drake_us.segmentation.segmenter import CheckFrame, TrackState

        return CheckFrame(frame) < 30, TrackState()


def test_segmentation_artery_segmenter_outputs():
    frames, masks = SyntheticSequence(1, size_px=128, radius_px=10, distractor=False)
    mask, c, visible = _Run(_Dark(), frames[0])
    assert visible == 1.0 and mask.shape == (128, 128)
    ys, xs = np.nonzero(masks[0])
    assert np.hypot(c[0] - xs.mean(), c[1] - ys.mean()) < 3.0


def test_segmentation_artery_segmenter_bad_and_blank_frames(tiny_checkpoints):
    seg = Segmenter.FromCheckpoint(tiny_checkpoints["ofunet"])
    for frame in (np.zeros((64, 64), np.uint8), np.full((64, 64), 200, np.uint8),
                  np.zeros((64, 64, 3), np.uint8), np.zeros((64, 64), np.float64)):
        mask, c, visible = _Run(seg, frame)
        assert visible == 0.0 and np.all(np.isnan(c))
