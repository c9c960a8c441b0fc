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


class _Scripted:
    """A 'network' whose mask for a frame is read off the frame's first pixel (the script)."""

    def __init__(self, script):
        self.script = script

    def Step(self, frame, state=None):
        from drake_us.segmentation.segmenter import TrackState

        mask = np.zeros(frame.shape, bool)
        for u, v, r in self.script[int(frame[0, 0])]:
            yy, xx = np.ogrid[:frame.shape[0], :frame.shape[1]]
            mask |= (xx - u) ** 2 + (yy - v) ** 2 <= r * r
        return mask, TrackState()


def test_a_frame_or_two_without_the_artery_does_not_hand_the_track_to_another_blob():
    artery, blob = (40, 40, 5), (110, 100, 12)   # the distractor is the larger one
    script = [[artery], [artery], [], [blob], [blob, (42, 40, 5)], [blob, (44, 41, 5)]]
    b = DiagramBuilder()
    seg = b.AddSystem(ArterySegmenter(_Scripted(script), numpy_input=True, period_s=0.1))
    b.ExportInput(seg.GetInputPort("ultrasound.image"), "image")
    diagram = b.Build()
    sim = Simulator(diagram)
    ctx = sim.get_mutable_context()
    rng = np.random.default_rng(0)
    centroids = []
    for k in range(len(script)):
        frame = rng.integers(40, 200, (128, 128), dtype=np.uint8)
        frame[0, 0] = k
        diagram.get_input_port(0).FixValue(ctx, frame)
        sim.AdvanceTo(0.1 * k + 0.05)
        centroids.append(np.array(seg.GetOutputPort("centroid").Eval(seg.GetMyContextFromRoot(ctx))))
    assert np.allclose(centroids[1], [40, 40], atol=0.5)
    assert np.all(np.isnan(centroids[2]))           # missed
    assert np.all(np.isnan(centroids[3]))           # only the distractor: not the artery
    assert np.allclose(centroids[4], [42, 40], atol=0.5)   # back on the artery, not the larger blob
    assert np.allclose(centroids[5], [44, 41], atol=0.5)
