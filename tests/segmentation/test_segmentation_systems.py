import math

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


class _Fixed:
    """A stand-in network whose mask is given (the same for every frame)."""

    def __init__(self, mask, size=32):
        self.mask, self.size = mask, size

    def Step(self, frame, state=None):
        from drake_us.segmentation.segmenter import TrackState

        return self.mask.copy(), TrackState(frame=np.zeros((self.size, self.size), np.uint8),
                                            mask=np.zeros((self.size, self.size), bool))


def test_segmentation_fallback_looks_again_and_reseeds_the_prior():
    from drake_us.segmentation.segmenter import TrackFrame, TrackRules

    frame = np.full((64, 64), 100, np.uint8)
    found = np.zeros((64, 64), bool)
    found[30:36, 30:36] = True   # the artery
    found[2:20, 56:64] = True    # a vein at the edge
    rules = TrackRules(gate_px=8.0, leash_px=12.0)
    lost = _Fixed(np.zeros((64, 64), bool))
    # without a fallback the lost artery stays lost
    mask, track, uv, _ = TrackFrame(lost, frame, None, (33.0, 33.0), expected_u=32.0, rules=rules)
    assert uv is None and not mask.any()
    mask, track, uv, _ = TrackFrame(lost, frame, None, (33.0, 33.0), expected_u=32.0, rules=rules,
                                 fallback=_Fixed(found))
    assert np.allclose(uv, (32.5, 32.5)) and mask.sum() == found.sum()
    # the prior is the tracked artery alone, at the network's size, not the vein
    assert track.mask.shape == (32, 32) and track.mask[16, 16] and not track.mask[:10, 28:].any()


def test_segmentation_prior_is_the_tracked_artery_alone():
    """A false blob in the OF-UNet's output is not fed back as its next prior (it lived on for
    several frames on hard sweeps); the output itself stays the whole mask."""
    from drake_us.segmentation.segmenter import TrackFrame, TrackRules

    frame = np.full((64, 64), 100, np.uint8)
    artery = np.zeros((64, 64), bool)
    artery[30:36, 30:36] = True
    seen = artery.copy()
    seen[2:20, 56:64] = True     # a false blob far from the track
    rules = TrackRules(gate_px=8.0)
    t = TrackFrame(_Fixed(seen), frame, None, (33.0, 33.0), rules=rules)
    assert np.array_equal(t.mask, seen) and np.array_equal(t.artery, artery)
    assert np.allclose(t.centroid_uv, (32.5, 32.5))
    assert t.state.mask.shape == (32, 32) and t.state.mask[16, 16]
    assert not t.state.mask[:10, 28:].any()
    # the artery lost: no prior at all (not the blob)
    t = TrackFrame(_Fixed(seen & ~artery), frame, None, (33.0, 33.0), rules=rules)
    assert t.centroid_uv is None and t.artery is None and not t.state.mask.any()


def test_segmentation_fallback_never_keeps_a_track_a_new_one_would_not_take():
    from drake_us.segmentation.segmenter import TrackFrame, TrackRules

    frame = np.full((64, 64), 100, np.uint8)
    seen = np.zeros((64, 64), bool)
    seen[30:33, 30:33] = True    # the small blob of the other branch the track was on
    seen[28:40, 38:50] = True    # the artery beside it, within the plan's leash
    rules = TrackRules(gate_px=8.0, leash_px=20.0)
    lost = _Fixed(np.zeros((64, 64), bool))
    mask, track, uv, _ = TrackFrame(lost, frame, None, (31.0, 31.0), expected_u=32.0, rules=rules,
                                 fallback=_Fixed(seen))
    # the track drops (the next frame starts on the artery) instead of staying on the branch
    assert uv is None and not mask.any()
    # with the track lost already, the fallback starts it on the artery
    mask, track, uv, _ = TrackFrame(lost, frame, None, (math.nan, math.nan), expected_u=32.0, rules=rules,
                                 fallback=_Fixed(seen))
    assert np.allclose(uv, (43.5, 33.5))


def test_segmentation_artery_segmenter_takes_the_plan_column():
    mask = np.zeros((64, 64), bool)
    mask[30:34, 28:32] = True   # near the plan
    mask[5:25, 50:63] = True    # bigger, at the edge
    from drake_us.segmentation.segmenter import TrackRules

    b = DiagramBuilder()
    frame = np.random.default_rng(0).integers(0, 255, (64, 64)).astype(np.uint8)  # not blank
    src = b.AddSystem(ConstantValueSource(AbstractValue.Make(frame)))
    seg = b.AddSystem(ArterySegmenter(_Fixed(mask), numpy_input=True, rules=TrackRules(gate_px=5, leash_px=10)))
    from pydrake.systems.primitives import ConstantVectorSource

    col = b.AddSystem(ConstantVectorSource([33.0]))
    b.Connect(src.get_output_port(), seg.GetInputPort("ultrasound.image"))
    b.Connect(col.get_output_port(), seg.GetInputPort("expected_column"))
    sim = Simulator(b.Build())
    sim.AdvanceTo(0.1)
    c = seg.GetOutputPort("centroid").Eval(seg.GetMyContextFromRoot(sim.get_context()))
    assert np.isclose(c[0], 29.5)


class _Sequence(_Fixed):
    """A stand-in network whose masks are given frame by frame."""

    def __init__(self, masks, size=32):
        super().__init__(masks[0], size)
        self.masks = list(masks)

    def Step(self, frame, state=None):
        self.mask = self.masks.pop(0)
        return super().Step(frame, state)


def test_segmentation_sweep_track_begun_on_a_vanished_blob_is_dropped_and_restarted():
    """Offline (no plan) the first frame's largest blob is a false one far from the artery that
    never comes back: the track holds its place for a while, then starts again on the artery."""
    from drake_us.segmentation.segmenter import TrackRules, TrackSequence

    artery = np.zeros((64, 64), bool)
    artery[30:36, 10:16] = True
    first = artery.copy()
    first[20:34, 45:59] = True            # a larger false blob 40 px away
    frames = [np.zeros((64, 64), np.uint8)] * 40
    net = _Sequence([first] + [artery] * 39)
    tracked = list(TrackSequence(net, frames, TrackRules(gate_px=8.0), forget_after_frames=5))
    found = [t.centroid_uv is not None for t in tracked]
    assert found[0] and tracked[0].centroid_uv[0] > 40       # it began on the false blob
    assert not any(found[1:6])                                # held its place five frames
    assert all(found[6:]) and abs(tracked[6].centroid_uv[0] - 12.5) < 1.0
    # The next frame's prior is the artery again once it is tracked.
    assert tracked[-1].state.mask.any() and not tracked[3].state.mask.any()


def test_segmentation_eval_jitter_of_the_tracked_artery_ignores_a_flickering_false_blob(tmp_path):
    """Every other frame the stand-in network adds a false blob far from the artery: the whole
    mask's centroid jumps with it, the tracked artery's (the centering's v_x) does not."""
    from drake_us.imaging.frame_folder import LoadFrameFolder
    from drake_us.segmentation.evaluate import EvaluateFolder
    from drake_us.segmentation.synthetic import WriteSyntheticFolder

    root = WriteSyntheticFolder(tmp_path / "sweep", 12, size_px=96, radius_px=6, start_x_px=30, distractor=False)
    folder = LoadFrameFolder(root, require_masks=True)
    masks = []
    for i in range(len(folder)):
        m = folder.Mask(i).copy()
        if i % 2:
            m[70:84, 70:84] = True
        masks.append(m)
    scores = EvaluateFolder(_Sequence(masks), root)
    assert scores["jitter_px"] > 10.0
    assert scores["tracked_jitter_px"] < 0.5
    assert min(scores["tracked_dice"]) > 0.99


def test_segmentation_a_rival_on_the_target_side_takes_the_track_over_after_three_frames():
    """The track runs on the brachial (right); the radial artery appears as a new blob 20 px to
    its left (the target's side): after three frames in a row it has the track. A blob on the
    other side never takes it, nor one that shows for two frames only."""
    from drake_us.segmentation.segmenter import TrackRules, TrackSequence

    def Blobs(*columns):
        m = np.zeros((64, 64), bool)
        for c in columns:
            m[30:37, c - 3:c + 4] = True
        return m

    rules = TrackRules(gate_px=8.0, leash_px=40.0, target_side=-1)
    frames = [np.zeros((64, 64), np.uint8)] * 12
    net = _Sequence([Blobs(40)] * 2 + [Blobs(40, 20)] * 2 + [Blobs(40)] + [Blobs(40, 20)] * 7)
    u = [t.centroid_uv[0] for t in TrackSequence(net, frames, rules)]
    assert np.allclose(u[:7], 40.0)      # two frames, a break, then two more: not yet
    assert np.allclose(u[7:], 20.0)      # the third in a row hands it over
    net = _Sequence([Blobs(30)] * 2 + [Blobs(30, 50)] * 10)
    assert np.allclose([t.centroid_uv[0] for t in TrackSequence(net, frames, rules)], 30.0)
    # Without a side the track stays where it is.
    net = _Sequence([Blobs(40)] * 2 + [Blobs(40, 20)] * 10)
    assert np.allclose([t.centroid_uv[0] for t in TrackSequence(net, frames, TrackRules(gate_px=8.0))], 40.0)


def test_segmentation_predict_writes_the_tracked_artery_or_the_whole_mask(tmp_path):
    """``segment predict`` writes what the scan records (the tracked artery), or with
    ``whole_mask`` the network's whole output (here with a second vessel far from the first)."""
    import cv2

    from drake_us.imaging.frame_folder import LoadFrameFolder
    from drake_us.segmentation.predict import PredictFolder
    from drake_us.segmentation.synthetic import WriteSyntheticFolder

    root = WriteSyntheticFolder(tmp_path / "sweep", 6, size_px=96, radius_px=6, start_x_px=30, distractor=False)
    folder = LoadFrameFolder(root, require_masks=True)
    masks = []
    for i in range(len(folder)):
        m = folder.Mask(i).copy()
        m[70:84, 70:84] = True    # another vessel, larger, far to the right of the artery
        masks.append(m)
    for whole in (False, True):
        PredictFolder(_Sequence(list(masks)), root, tmp_path / f"out_{whole}", whole_mask=whole)
        written = [cv2.imread(str(p), cv2.IMREAD_GRAYSCALE) > 0
                   for p in sorted((tmp_path / f"out_{whole}" / "masks").glob("*.png"))]
        assert len(written) == 6
        assert all(w[75, 75] == whole for w in written)
    # A frame folder gives the scan's rules: of two comparable blobs the track starts on the one
    # on the target's side (smaller columns), the artery here, though the other is larger.
    tracked = [cv2.imread(str(p), cv2.IMREAD_GRAYSCALE) > 0 for p in sorted((tmp_path / "out_False" / "masks").glob("*.png"))]
    assert all((w & folder.Mask(i)).sum() >= 0.9 * folder.Mask(i).sum() for i, w in enumerate(tracked))
