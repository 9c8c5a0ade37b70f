"""Two-stream se(3)-TrackNet-style network, sized for a 2-core CPU.

Inputs: the rendered prior crop at T(t-1) and the observed crop I(t), 4 channels each (RGB and
depth relative to the prior's centre depth), 64x64. Each has its own convolutional stem; the
features are concatenated and a shared trunk predicts the relative motion: translation dt and
rotation dw (axis-angle), both in camera axes, bounded by tanh to the training range.

inputs="depth" uses the depth channel alone, at its own scale (depth_scale_m): on 40k pairs and
one CPU core, the RGB-D network learned no rotation in 3400 steps while the depth-only one
(10 mm scale) took the held-out median from 5.6 to 4.5 deg (the appearance of the randomised
scenes drowns the millimetre depth changes a few degrees make).
"""
from __future__ import annotations

import numpy as np
import torch
from torch import nn

from tightfit.perception.render import CROP_PX

MAX_TRANS_M = 0.02  # output range = training perturbation range (SyntheticConfig)
MAX_ROT_RAD = float(np.radians(15.0))
DEPTH_SCALE_M = 0.05  # relative depth is divided by this and clipped to +-2
INPUTS = ("rgbd", "depth")


def _block(cin: int, cout: int, stride: int) -> nn.Sequential:
    return nn.Sequential(nn.Conv2d(cin, cout, 3, stride, 1, bias=False), nn.BatchNorm2d(cout), nn.ReLU(inplace=True))


class _Stem(nn.Sequential):
    def __init__(self, width: int, channels: int = 4) -> None:
        # Stride 2 from the first layer: full-resolution layers cost 3-4x the time on CPU.
        super().__init__(_block(channels, width, 2),                                    # 32x32
                         _block(width, 2 * width, 2), _block(2 * width, 2 * width, 1),  # 16x16
                         _block(2 * width, 4 * width, 2), _block(4 * width, 4 * width, 1))  # 8x8


class TrackNet(nn.Module):
    """(prior, observed) -> (dt / MAX_TRANS_M, dw / MAX_ROT_RAD), each in (-1, 1)."""

    def __init__(self, width: int = 16, crop_px: int = CROP_PX, inputs: str = "rgbd",
                 depth_scale_m: float = DEPTH_SCALE_M) -> None:
        super().__init__()
        if inputs not in INPUTS:
            raise ValueError(f"inputs must be one of {INPUTS}, not {inputs!r}")
        if depth_scale_m <= 0:
            raise ValueError(f"depth_scale_m must be > 0, not {depth_scale_m}")
        self.width, self.crop_px, self.inputs, self.depth_scale_m = width, crop_px, inputs, float(depth_scale_m)
        channels = 4 if inputs == "rgbd" else 1
        self.stem_prior = _Stem(width, channels)
        self.stem_obs = _Stem(width, channels)
        c = 8 * width
        self.trunk = nn.Sequential(_block(c, c, 1), _block(c, 2 * c, 2))  # 4x4
        feat = 2 * c * (crop_px // 16) ** 2
        self.fc = nn.Sequential(nn.Flatten(), nn.Linear(feat, 256), nn.ReLU(inplace=True))
        self.head_t = nn.Linear(256, 3)
        self.head_r = nn.Linear(256, 3)

    def forward(self, prior: torch.Tensor, obs: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """prior, obs: (B, 4, H, W) from to_input; the network takes the channels it was built for."""
        x = torch.cat([self.stem_prior(self._channels(prior)), self.stem_obs(self._channels(obs))], dim=1)
        h = self.fc(self.trunk(x))
        return torch.tanh(self.head_t(h)), torch.tanh(self.head_r(h))


    def _channels(self, x: torch.Tensor) -> torch.Tensor:
        if self.inputs == "rgbd" and self.depth_scale_m == DEPTH_SCALE_M:
            return x
        d = (x[:, 3:4] * (DEPTH_SCALE_M / self.depth_scale_m)).clamp(-2.0, 2.0)
        return d if self.inputs == "depth" else torch.cat([x[:, :3], d], dim=1)


def to_input(rgb: np.ndarray | torch.Tensor, depth_rel: np.ndarray | torch.Tensor) -> torch.Tensor:
    """(B, H, W, 3) uint8 RGB and (B, H, W) relative depth (NaN = none) -> (B, 4, H, W) float."""
    rgb_t = torch.as_tensor(rgb).float().div_(255.0).sub_(0.5).permute(0, 3, 1, 2)
    d = torch.as_tensor(depth_rel).float()
    d = torch.nan_to_num(d, nan=0.0).div_(DEPTH_SCALE_M).clamp_(-2.0, 2.0).unsqueeze(1)
    return torch.cat([rgb_t, d], dim=1)


def count_parameters(net: nn.Module) -> int:
    return sum(p.numel() for p in net.parameters())
