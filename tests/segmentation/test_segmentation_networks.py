import numpy as np
import pytest
import torch

from drake_us.errors import DrakeUsError
from drake_us.segmentation.config import NetworkConfig
from drake_us.segmentation.networks import MakeNetwork, OFAttention, OFUNet, UNet

CASES = [
    dict(features=(4, 8), size=16),
    dict(features=(4, 8, 16), size=32),
    dict(features=(8, 16, 32, 64, 128), size=64),
]


@pytest.mark.parametrize("case", CASES)
@pytest.mark.parametrize("cls", [UNet, OFUNet])
def test_segmentation_network_shapes(case, cls):
    net = cls(features=case["features"])
    x = torch.rand(2, 1, case["size"], case["size"])
    prior = torch.zeros(2, 1, case["size"], case["size"])
    y = net(x, prior)
    assert y.shape == (2, 1, case["size"], case["size"])
    y.mean().backward()


def test_segmentation_ofunet_uses_prior_unet_does_not():
    torch.manual_seed(0)
    x = torch.rand(1, 1, 32, 32)
    p0, p1 = torch.zeros(1, 1, 32, 32), torch.zeros(1, 1, 32, 32)
    p1[..., 10:20, 10:20] = 1
    of, un = OFUNet(features=(4, 8, 16)).eval(), UNet(features=(4, 8, 16)).eval()
    assert not torch.allclose(of(x, p0), of(x, p1))
    assert torch.allclose(un(x, p0), un(x, p1))


def test_segmentation_of_attention_formula():
    m = OFAttention(6, attention_channels=4)
    torch.nn.init.zeros_(m.attend.weight)
    torch.nn.init.zeros_(m.attend.bias)
    f = torch.rand(1, 6, 8, 8)
    out = m(f, torch.ones(1, 1, 8, 8))
    assert torch.allclose(out, f * 1.5)  # F_c + F_c * sigmoid(0)


def test_segmentation_attention_placement():
    net = OFUNet(features=(4, 8, 16))
    # bottleneck (16 channels) and each decoder's skip concatenation (2 f_i)
    assert [a.encode[0].in_channels for a in net.attention] == [8, 16, 16]
    assert net.attention[0].encode[0].out_channels == 16  # m = 16


def test_segmentation_make_network_and_bad_input():
    assert isinstance(MakeNetwork("ofunet", NetworkConfig()), OFUNet)
    with pytest.raises(DrakeUsError):
        MakeNetwork("resnet", NetworkConfig())
    with pytest.raises(DrakeUsError):
        UNet(features=(4, 8, 16))(torch.rand(1, 1, 30, 30))
    with pytest.raises(DrakeUsError):
        OFUNet(features=(4, 8))(torch.rand(1, 1, 16, 16), torch.rand(1, 1, 8, 8))


def test_segmentation_wide_configuration_selectable():
    net = MakeNetwork("ofunet", NetworkConfig(features=[64, 128, 256, 512, 1024]))
    assert net.features == (64, 128, 256, 512, 1024)
    n = sum(p.numel() for p in net.parameters())
    assert n > 30e6  # the authors' width
