"""U-Net and the paper's OF-UNet (Jiang et al. 2022, Sec. IV-D, Fig. 6), in torch.

Both share one encoder-decoder of conv-GroupNorm-ReLU blocks. OF-UNet adds

- a *mask encoder*: the previous mask moved to the current frame by the optical flow (Eq. 1, see
  :func:`drake_us.segmentation.flow.WarpMask`) is encoded by 3x3 conv + 2x2 max-pool into one map
  per encoder level;
- an *OF-A module* after the bottleneck and after each decoder's skip concatenation (as in the
  authors' code): the features F_c are encoded to m channels, concatenated with the mask map of
  that level and encoded to one channel F_a; the output is ``F_o = F_c + F_c * sigmoid(F_a)``.

Every hyper-parameter is a keyword with a default; :func:`MakeNetwork` builds either network from
a :class:`~drake_us.segmentation.config.NetworkConfig`.
"""

from __future__ import annotations

import math

import torch
from torch import nn
from torch.nn import functional as F

from drake_us.errors import DrakeUsError

MODEL_NAMES = ("unet", "ofunet")


def _Groups(channels: int, groups: int) -> int:
    g = max(1, min(groups, channels))
    while channels % g:
        g -= 1
    return g


class ConvBlock(nn.Sequential):
    """Two (3x3 conv, GroupNorm, ReLU): (B, in_channels, H, W) -> (B, out_channels, H, W)."""

    def __init__(self, in_channels: int, out_channels: int, *, norm_groups: int = 8,
                 dropout: float = 0.0):
        layers = []
        for c_in in (in_channels, out_channels):
            layers += [nn.Conv2d(c_in, out_channels, 3, padding=1, bias=False),
                       nn.GroupNorm(_Groups(out_channels, norm_groups), out_channels),
                       nn.ReLU(inplace=True)]
        if dropout > 0:
            layers.append(nn.Dropout2d(dropout))
        super().__init__(*layers)


class OFAttention(nn.Module):
    """OF-A module: F_o = F_c + F_c * sigmoid(F_a), F_a from [enc(F_c), mask map].

    forward(features (B, C, H, W), mask_map (B, mask_channels, H, W)) -> (B, C, H, W).
    """

    def __init__(self, channels: int, *, attention_channels: int = 16, mask_channels: int = 1,
                 norm_groups: int = 8):
        super().__init__()
        m = attention_channels
        self.encode = nn.Sequential(nn.Conv2d(channels, m, 3, padding=1, bias=False),
                                    nn.GroupNorm(_Groups(m, norm_groups), m), nn.ReLU(inplace=True))
        self.attend = nn.Conv2d(m + mask_channels, 1, 3, padding=1)
        # Start by attending where the warped mask is (sigmoid 0.12 off it, 0.88 on it): with a
        # random start the network learns to segment without the prior and never looks at it.
        with torch.no_grad():
            self.attend.weight[:, m:] = 0.0
            self.attend.weight[:, m:, 1, 1] = 4.0 / mask_channels
            self.attend.weight[:, :m] *= 0.1
            self.attend.bias.fill_(-2.0)

    def forward(self, features: torch.Tensor, mask_map: torch.Tensor) -> torch.Tensor:
        a = self.attend(torch.cat([self.encode(features), mask_map], dim=1))
        return features + features * torch.sigmoid(a)


class UNet(nn.Module):
    """The baseline U-Net.

    Args:
        in_channels: image channels (1: grey B-mode).
        out_channels: logit channels (1: artery vs. background).
        features: channels per level, finest first; the last level is the bottleneck.
        norm_groups: GroupNorm groups per block.
        dropout: dropout probability in the bottleneck block.
        foreground_prior: initial foreground probability of every pixel (the head's bias); the
            artery covers < 1 % of a frame, and starting from 0.5 everywhere the dice loss first
            spends hundreds of steps pushing the background down (RetinaNet's prior init).
    """

    def __init__(self, *, in_channels: int = 1, out_channels: int = 1,
                 features: tuple[int, ...] = (8, 16, 32, 64, 128), norm_groups: int = 8,
                 dropout: float = 0.0, foreground_prior: float = 0.01):
        super().__init__()
        features = tuple(int(f) for f in features)
        if len(features) < 2:
            raise DrakeUsError(f"a U-Net needs at least two levels, got features={features}.")
        self.features = features
        n = len(features)
        self.down = nn.ModuleList(
            ConvBlock(in_channels if i == 0 else features[i - 1], features[i], norm_groups=norm_groups,
                      dropout=dropout if i == n - 1 else 0.0) for i in range(n))
        self.up = nn.ModuleList(nn.ConvTranspose2d(features[i + 1], features[i], 2, stride=2)
                                for i in range(n - 1))
        self.dec = nn.ModuleList(ConvBlock(2 * features[i], features[i], norm_groups=norm_groups)
                                 for i in range(n - 1))
        self.head = nn.Conv2d(features[0], out_channels, 1)
        nn.init.constant_(self.head.bias, math.log(foreground_prior / (1.0 - foreground_prior)))

    @property
    def levels(self) -> int:
        return len(self.features)

    def _Attend(self, level: int, x: torch.Tensor, maps) -> torch.Tensor:
        return x

    def _Run(self, image: torch.Tensor, maps) -> torch.Tensor:
        size = image.shape[-1]
        if image.ndim != 4 or size % (2 ** (self.levels - 1)) or image.shape[-2] % (2 ** (self.levels - 1)):
            raise DrakeUsError(f"the network input must be (B, C, H, W) with H and W multiples of "
                               f"{2 ** (self.levels - 1)}, got {tuple(image.shape)}.")
        skips = []
        x = image
        for i, block in enumerate(self.down):
            x = block(x)
            if i < self.levels - 1:
                skips.append(x)
                x = F.max_pool2d(x, 2)
        x = self._Attend(self.levels - 1, x, maps)
        for i in reversed(range(self.levels - 1)):
            x = torch.cat([skips[i], self.up[i](x)], dim=1)
            x = self.dec[i](self._Attend(i, x, maps))
        return self.head(x)

    def forward(self, image: torch.Tensor, prior: torch.Tensor | None = None) -> torch.Tensor:
        """image (B, in_channels, H, W), grey values scaled to [0, 1]; H, W multiples of
        2^(levels-1). ``prior`` is ignored (same call as OF-UNet). Returns logits
        (B, out_channels, H, W)."""
        return self._Run(image, None)


class OFUNet(UNet):
    """OF-UNet: the U-Net with OF-A modules fed by the flow-warped previous mask.

    Args: those of :class:`UNet`, and
        attention_channels: m, channels an OF-A module encodes the features to (authors: 16).
        mask_channels: channels of each level's mask map.
    """

    def __init__(self, *, in_channels: int = 1, out_channels: int = 1,
                 features: tuple[int, ...] = (8, 16, 32, 64, 128), norm_groups: int = 8,
                 dropout: float = 0.0, foreground_prior: float = 0.01, attention_channels: int = 16,
                 mask_channels: int = 1):
        super().__init__(in_channels=in_channels, out_channels=out_channels, features=features,
                         norm_groups=norm_groups, dropout=dropout, foreground_prior=foreground_prior)
        n = self.levels
        self.mask_encoder = nn.ModuleList(
            nn.Sequential(nn.Conv2d(1 if i == 0 else mask_channels, mask_channels, 3, padding=1),
                          nn.ReLU(inplace=True)) for i in range(n))
        # Each level starts as the (max-pooled) mask itself: a random single-channel conv + ReLU
        # can start dead, and then no gradient ever reaches it.
        with torch.no_grad():
            for i, block in enumerate(self.mask_encoder):
                conv = block[0]
                conv.weight.zero_()
                conv.bias.zero_()
                for c in range(mask_channels):
                    conv.weight[c, 0 if i == 0 else c, 1, 1] = 1.0
        # Level i's attention acts on the concatenated skip (2 f_i channels); the bottleneck's on f_{n-1}.
        self.attention = nn.ModuleList(
            OFAttention(self.features[i] * (1 if i == n - 1 else 2), attention_channels=attention_channels,
                        mask_channels=mask_channels, norm_groups=norm_groups) for i in range(n))

    def _Attend(self, level: int, x: torch.Tensor, maps) -> torch.Tensor:
        return self.attention[level](x, maps[level])

    def EncodeMask(self, prior: torch.Tensor) -> list[torch.Tensor]:
        """prior (B, 1, H, W) in [0, 1] -> one map (B, mask_channels, H / 2^i, W / 2^i) per level i."""
        maps = []
        x = prior
        for i, encode in enumerate(self.mask_encoder):
            x = encode(x if i == 0 else F.max_pool2d(x, 2))
            maps.append(x)
        return maps

    def forward(self, image: torch.Tensor, prior: torch.Tensor | None = None) -> torch.Tensor:
        """image (B, in_channels, H, W) in [0, 1]; prior (B, 1, H, W): the previous mask warped to
        this frame by the flow (zeros when there is none). Returns logits (B, out_channels, H, W)."""
        if prior is None:
            prior = image.new_zeros((image.shape[0], 1, *image.shape[-2:]))
        if prior.shape[0] != image.shape[0] or prior.shape[-2:] != image.shape[-2:]:
            raise DrakeUsError(f"the prior mask {tuple(prior.shape)} must match the image {tuple(image.shape)}.")
        return self._Run(image, self.EncodeMask(prior))


def MakeNetwork(model: str, config) -> UNet:
    """``"unet"`` or ``"ofunet"`` built from a NetworkConfig."""
    kwargs = dict(features=tuple(config.features), norm_groups=config.norm_groups, dropout=config.dropout)
    if model == "unet":
        return UNet(**kwargs)
    if model == "ofunet":
        return OFUNet(attention_channels=config.attention_channels, **kwargs)
    raise DrakeUsError(f"unknown model {model!r}: choose one of {', '.join(MODEL_NAMES)}.")
