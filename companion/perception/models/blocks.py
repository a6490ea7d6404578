"""Building blocks shared by the segmentation networks (plain torch)."""

from __future__ import annotations

import torch
import torch.nn.functional as F
from torch import nn


class ConvBNAct(nn.Sequential):
    """Conv2d + BatchNorm + ReLU (``act=False`` leaves the ReLU out)."""

    def __init__(
        self,
        in_ch: int,
        out_ch: int,
        kernel: int = 3,
        stride: int = 1,
        dilation: int = 1,
        groups: int = 1,
        act: bool = True,
    ) -> None:
        padding = dilation * (kernel - 1) // 2
        layers: list[nn.Module] = [
            nn.Conv2d(in_ch, out_ch, kernel, stride, padding, dilation, groups, bias=False),
            nn.BatchNorm2d(out_ch),
        ]
        if act:
            layers.append(nn.ReLU(inplace=True))
        super().__init__(*layers)


class SeparableConv(nn.Sequential):
    """Depthwise 3x3 (optionally atrous) then pointwise 1x1, each with BN + ReLU."""

    def __init__(self, in_ch: int, out_ch: int, stride: int = 1, dilation: int = 1) -> None:
        super().__init__(
            ConvBNAct(in_ch, in_ch, 3, stride, dilation, groups=in_ch),
            ConvBNAct(in_ch, out_ch, 1),
        )


class InvertedResidual(nn.Module):
    """MobileNetV2 block: 1x1 expand, depthwise 3x3 (atrous when ``dilation`` > 1), 1x1 project."""

    def __init__(
        self, in_ch: int, out_ch: int, stride: int = 1, expand: int = 4, dilation: int = 1
    ) -> None:
        super().__init__()
        hidden = in_ch * expand
        self.use_residual = stride == 1 and in_ch == out_ch
        self.body = nn.Sequential(
            ConvBNAct(in_ch, hidden, 1),
            ConvBNAct(hidden, hidden, 3, stride, dilation, groups=hidden),
            ConvBNAct(hidden, out_ch, 1, act=False),
        )

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        out: torch.Tensor = self.body(x)
        return x + out if self.use_residual else out


class AttentionBlock(nn.Module):
    """The paper's attention block, exactly as its equations say.

    g = GAP(f); g' = W1 g + b1 (1x1 conv); f' = W2 * f + b2 (3x3 conv);
    w = f' ⊙ g'; out = f + w. No normalisation or activation is added.
    """

    def __init__(self, channels: int) -> None:
        super().__init__()
        self.context = nn.Conv2d(channels, channels, 1, bias=True)
        self.local = nn.Conv2d(channels, channels, 3, padding=1, bias=True)

    def forward(self, f: torch.Tensor) -> torch.Tensor:
        g = f.mean(dim=(2, 3), keepdim=True)
        g_prime = self.context(g)
        f_prime = self.local(f)
        w: torch.Tensor = f_prime * g_prime
        return f + w


class ASPP(nn.Module):
    """Atrous spatial pyramid pooling (DeepLabv3): 1x1, atrous 3x3 branches, image pooling."""

    def __init__(
        self, in_ch: int, out_ch: int, rates: tuple[int, ...], separable: bool = False
    ) -> None:
        super().__init__()
        branches: list[nn.Module] = [ConvBNAct(in_ch, out_ch, 1)]
        for rate in rates:
            if separable:
                branches.append(SeparableConv(in_ch, out_ch, dilation=rate))
            else:
                branches.append(ConvBNAct(in_ch, out_ch, 3, dilation=rate))
        self.branches = nn.ModuleList(branches)
        self.pool = nn.Sequential(
            nn.AdaptiveAvgPool2d(1), nn.Conv2d(in_ch, out_ch, 1, bias=False), nn.ReLU(inplace=True)
        )
        self.project = ConvBNAct(out_ch * (len(branches) + 1), out_ch, 1)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        size = x.shape[-2:]
        outs = [branch(x) for branch in self.branches]
        outs.append(F.interpolate(self.pool(x), size=size, mode="nearest"))
        result: torch.Tensor = self.project(torch.cat(outs, dim=1))
        return result


def upsample_to(x: torch.Tensor, like: torch.Tensor) -> torch.Tensor:
    """Bilinear resize of ``x`` to the spatial size of ``like``."""
    out: torch.Tensor = F.interpolate(x, size=like.shape[-2:], mode="bilinear", align_corners=False)
    return out
