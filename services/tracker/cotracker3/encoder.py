"""The CNN feature encoder of CoTracker3 (``fnet``): images to 128-channel maps at a quarter of their size."""

from __future__ import annotations

import torch
import torch.nn.functional as F
from torch import nn


class ResidualBlock(nn.Module):
    """Two 3x3 conv + InstanceNorm + ReLU, added to the input (through a 1x1 conv + InstanceNorm when strided)."""

    def __init__(self, in_planes: int, planes: int, stride: int = 1) -> None:
        super().__init__()
        self.conv1 = nn.Conv2d(in_planes, planes, kernel_size=3, padding=1, stride=stride)
        self.conv2 = nn.Conv2d(planes, planes, kernel_size=3, padding=1)
        self.norm1 = nn.InstanceNorm2d(planes)
        self.norm2 = nn.InstanceNorm2d(planes)
        self.downsample: nn.Module | None = None
        if stride != 1:
            self.downsample = nn.Sequential(
                nn.Conv2d(in_planes, planes, kernel_size=1, stride=stride), nn.InstanceNorm2d(planes)
            )

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        y = F.relu(self.norm1(self.conv1(x)))
        y = F.relu(self.norm2(self.conv2(y)))
        if self.downsample is not None:
            x = self.downsample(x)
        return F.relu(x + y)


class Encoder(nn.Module):
    """(M, 3, H, W) images normalised to [-1, 1] -> (M, 128, H/4, W/4) features, not yet L2-normalised.

    H and W must be multiples of 4. The four stages' outputs (strides 2, 4, 8, 16) are resized to stride 4 and
    concatenated before the two output convolutions."""

    def __init__(self, output_dim: int = 128, stride: int = 4) -> None:
        super().__init__()
        self.stride = stride
        half = output_dim // 2
        self.conv1 = nn.Conv2d(3, half, kernel_size=7, stride=2, padding=3)
        self.norm1 = nn.InstanceNorm2d(half)
        widths = (half, output_dim // 4 * 3, output_dim, output_dim)
        stages = []
        in_planes = half
        for i, planes in enumerate(widths):
            s = 1 if i == 0 else 2
            stages.append(nn.Sequential(ResidualBlock(in_planes, planes, s), ResidualBlock(planes, planes, 1)))
            in_planes = planes
        self.layer1, self.layer2, self.layer3, self.layer4 = stages
        self.conv2 = nn.Conv2d(sum(widths), output_dim * 2, kernel_size=3, padding=1)
        self.norm2 = nn.InstanceNorm2d(output_dim * 2)
        self.conv3 = nn.Conv2d(output_dim * 2, output_dim, kernel_size=1)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        size = (x.shape[-2] // self.stride, x.shape[-1] // self.stride)
        x = F.relu(self.norm1(self.conv1(x)))
        outs = []
        for layer in (self.layer1, self.layer2, self.layer3, self.layer4):
            x = layer(x)
            outs.append(F.interpolate(x, size, mode="bilinear", align_corners=True))
        x = F.relu(self.norm2(self.conv2(torch.cat(outs, dim=1))))
        return self.conv3(x)


def l2_normalise(fmaps: torch.Tensor, dim: int = 1) -> torch.Tensor:
    """``fmaps`` divided by its L2 norm along ``dim`` (at least 1e-6, i.e. a squared norm of at least 1e-12)."""
    return fmaps / torch.sqrt(torch.clamp((fmaps**2).sum(dim=dim, keepdim=True), min=1e-12))
