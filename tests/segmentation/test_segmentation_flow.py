import numpy as np
import pytest

from drake_us.errors import DrakeUsError
from drake_us.segmentation.config import FlowConfig
from drake_us.segmentation.flow import DisFlow, MakeFlow, WarpMask, ZeroFlow
from drake_us.segmentation.metrics import Centroid, CentroidJitter, DiceLoss, FrameScores
from drake_us.segmentation.synthetic import SyntheticSequence


def _Disk(c, r=8, size=64):
    yy, xx = np.mgrid[0:size, 0:size]
    return np.hypot(xx - c[0], yy - c[1]) < r


def test_segmentation_warp_moves_foreground_by_flow():
    mask = _Disk((20, 30))
    flow = np.zeros((64, 64, 2), np.float32)
    flow[..., 0], flow[..., 1] = 5.0, -3.0
    out = WarpMask(mask, flow) > 0
    assert np.allclose(Centroid(out), Centroid(mask) + [5, -3], atol=0.2)
    assert abs(out.sum() - mask.sum()) <= 4
    # stretching flow leaves no pinholes (closing)
    yy, xx = np.mgrid[0:64, 0:64]
    flow[..., 0], flow[..., 1] = 0.3 * (xx - 20), 0.0
    out = WarpMask(mask, flow) > 0
    assert out[30, 18:24].all()


def test_segmentation_warp_rejects_mismatch():
    with pytest.raises(DrakeUsError):
        WarpMask(np.zeros((4, 4), bool), np.zeros((5, 4, 2), np.float32))


def test_segmentation_dis_recovers_speckle_motion():
    frames, masks = SyntheticSequence(3, size_px=128, speed_px=2.0, seed=3, distractor=False)
    flow = DisFlow().Calc(frames[0], frames[1])
    inside = masks[0] == 0
    assert abs(np.median(flow[..., 0][inside]) + 2.0) < 0.7  # tissue scrolls by -2 px
    assert isinstance(MakeFlow(FlowConfig(method="zero")), ZeroFlow)
    with pytest.raises(DrakeUsError):
        MakeFlow(FlowConfig(method="flownet2"))
    with pytest.raises(DrakeUsError):
        DisFlow("slowest")


def test_segmentation_metrics():
    a, b = _Disk((30, 30)), _Disk((34, 30))
    d, p, r = FrameScores(a, a)
    assert d == p == r == 1.0
    d, p, r = FrameScores(a, b)
    assert 0 < d < 1 and np.isclose(p, r)
    assert FrameScores(np.zeros_like(a), a) == (0.0, 0.0, 0.0)
    assert np.all(np.isnan(Centroid(np.zeros_like(a))))
    truth = np.array([[0, 0], [1, 0], [2, 0]], float)
    assert CentroidJitter(truth + 3, truth) == 0.0
    assert np.isclose(CentroidJitter(truth + [[0, 0], [1, 0], [0, 0]], truth), 1.0)
    import torch

    t = torch.zeros(1, 1, 8, 8)
    t[..., 2:5, 2:5] = 1
    assert float(DiceLoss(torch.where(t > 0, 20.0, -20.0), t)) < 1e-3
    assert float(DiceLoss(torch.where(t > 0, -20.0, 20.0), t)) > 0.95
