"""The shipped weights on the B-mode simulator (needs drake_us.imaging's simulator)."""

import numpy as np
import pytest

from drake_us.segmentation.checkpoint import ShippedCheckpoint
from drake_us.segmentation.config import CenteringConfig
from drake_us.segmentation.metrics import FrameScores
from drake_us.segmentation.segmenter import Segmenter

pytestmark = pytest.mark.skipif(not ShippedCheckpoint("ofunet").is_file(), reason="no shipped weights")


@pytest.mark.parametrize("model", ["ofunet", "unet"])
def test_segmentation_shipped_weights_segment_unseen_volunteer(model):
    from drake_us.atlas.anatomy.model import ArmModel
    from drake_us.imaging.bmode import BModeSimulator
    from drake_us.imaging.tissue import AnalyticTissue
    from drake_us.segmentation.dataset import ArteryRange, SkinPose

    arm = ArmModel("V6", 140.0)
    sim = BModeSimulator(AnalyticTissue(arm))
    lo, hi = ArteryRange(arm)
    seg = Segmenter.FromCheckpoint(ShippedCheckpoint(model), model=model)
    state, dice = None, []
    for k in range(6):
        f = sim.Simulate(SkinPose(arm, lo + 0.5 * (hi - lo) + 1e-3 * k, 0.001), force_N=5.0, noise_seed=k)
        mask, state = seg.Step(f.image, state)
        dice.append(FrameScores(mask, f.mask)[0])
    assert np.mean(dice) > 0.8


@pytest.mark.slow
def test_segmentation_centering_closed_loop_with_imaging():
    """Path 4 mm beside the artery; simulated frames, the shipped OF-UNet, the centering law and
    the trajectory source's blend: the artery reaches the image centre within 0.5 mm in < 2 s."""
    from segmentation_loop import RunImagedLoop

    seg = Segmenter.FromCheckpoint(ShippedCheckpoint("ofunet"))
    t, err = RunImagedLoop(CenteringConfig(), seg, duration_s=3.0, path_offset_m=0.004)
    assert abs(err[0]) > 2.5
    bad = np.nonzero(~(np.abs(err) < 0.5))[0]
    settled = t[bad[-1] + 1] if len(bad) else 0.0
    assert settled < 2.0
    assert np.all(np.abs(err[t > settled]) < 0.5)
