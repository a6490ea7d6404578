"""Same-budget baselines on a ResNet-18-like backbone: DeepLabV3, PSPNet and FPN.

The backbone is ResNet-18's layout (BasicBlocks, 2-2-2-2) at a reduced width
(``base`` channels in the first stage instead of 64) so that every baseline trains
in the same CPU budget as the paper's network; nothing is pretrained.
"""

from __future__ import annotations

import torch
import torch.nn.functional as F
from torch import nn

from companion.perception.models.blocks import ASPP, ConvBNAct, upsample_to


class BasicBlock(nn.Module):
    def __init__(self, in_ch: int, out_ch: int, stride: int = 1, dilation: int = 1) -> None:
        super().__init__()
        self.conv1 = ConvBNAct(in_ch, out_ch, 3, stride, dilation)
        self.conv2 = ConvBNAct(out_ch, out_ch, 3, 1, dilation, act=False)
        self.shortcut: nn.Module = (
            ConvBNAct(in_ch, out_ch, 1, stride, act=False)
            if stride != 1 or in_ch != out_ch
            else nn.Identity()
        )

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return F.relu(self.conv2(self.conv1(x)) + self.shortcut(x))


class ResNet18Like(nn.Module):
    """Returns the four stage outputs. ``output_stride`` 8 or 16 dilates the last stages."""

    def __init__(self, base: int = 24, output_stride: int = 32) -> None:
        super().__init__()
        if output_stride not in (8, 16, 32):
            raise ValueError(f"output_stride: expected 8, 16 or 32, got {output_stride}")
        widths = (base, base * 2, base * 4, base * 8)
        self.widths = widths
        self.stem = nn.Sequential(
            ConvBNAct(3, base, 3, 2), ConvBNAct(base, base, 3, 1), nn.MaxPool2d(3, 2, 1)
        )
        s3, d3 = (1, 2) if output_stride == 8 else (2, 1)
        s4, d4 = {8: (1, 4), 16: (1, 2), 32: (2, 1)}[output_stride]
        self.layer1 = nn.Sequential(BasicBlock(base, widths[0]), BasicBlock(widths[0], widths[0]))
        self.layer2 = nn.Sequential(
            BasicBlock(widths[0], widths[1], 2), BasicBlock(widths[1], widths[1])
        )
        self.layer3 = nn.Sequential(
            BasicBlock(widths[1], widths[2], s3, d3), BasicBlock(widths[2], widths[2], 1, d3)
        )
        self.layer4 = nn.Sequential(
            BasicBlock(widths[2], widths[3], s4, d4), BasicBlock(widths[3], widths[3], 1, d4)
        )

    def forward(self, x: torch.Tensor) -> list[torch.Tensor]:
        c1 = self.layer1(self.stem(x))
        c2 = self.layer2(c1)
        c3 = self.layer3(c2)
        c4 = self.layer4(c3)
        return [c1, c2, c3, c4]


def _to_input(logits: torch.Tensor, x: torch.Tensor) -> torch.Tensor:
    out: torch.Tensor = F.interpolate(
        logits, size=x.shape[-2:], mode="bilinear", align_corners=False
    )
    return out


class DeepLabV3(nn.Module):
    """DeepLabV3: atrous ResNet-18-like (output stride 8), ASPP rates 12/24/36, 1x1 classifier."""

    def __init__(self, num_classes: int = 23, base: int = 24) -> None:
        super().__init__()
        self.backbone = ResNet18Like(base, output_stride=8)
        self.aspp = ASPP(self.backbone.widths[3], 96, (12, 24, 36))
        self.head = nn.Sequential(ConvBNAct(96, 96, 3), nn.Conv2d(96, num_classes, 1))

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return _to_input(self.head(self.aspp(self.backbone(x)[-1])), x)


class PSPNet(nn.Module):
    """PSPNet: atrous ResNet-18-like (output stride 8), pyramid pooling with bins 1, 2, 4, 8.

    The original bins 1-2-3-6 do not export to ONNX at 256x384 (a 32x48 map does not
    divide by 3); 1-2-4-8 keep four levels of the same span.
    """

    def __init__(
        self, num_classes: int = 23, base: int = 24, bins: tuple[int, ...] = (1, 2, 4, 8)
    ) -> None:
        super().__init__()
        self.backbone = ResNet18Like(base, output_stride=8)
        top = self.backbone.widths[3]
        branch = top // len(bins)
        self.bins = bins
        self.stages = nn.ModuleList(ConvBNAct(top, branch, 1) for _ in bins)
        self.head = nn.Sequential(
            ConvBNAct(top + branch * len(bins), 96, 3), nn.Conv2d(96, num_classes, 1)
        )

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        feat = self.backbone(x)[-1]
        pooled = [
            upsample_to(stage(F.adaptive_avg_pool2d(feat, b)), feat)
            for b, stage in zip(self.bins, self.stages, strict=True)
        ]
        return _to_input(self.head(torch.cat([feat, *pooled], dim=1)), x)


class FPN(nn.Module):
    """FPN segmentation (Kirillov et al. panoptic FPN head) on the ResNet-18-like backbone."""

    def __init__(
        self, num_classes: int = 23, base: int = 24, pyramid_ch: int = 64, seg_ch: int = 48
    ) -> None:
        super().__init__()
        self.backbone = ResNet18Like(base, output_stride=32)
        self.lateral = nn.ModuleList(nn.Conv2d(c, pyramid_ch, 1) for c in self.backbone.widths)
        # Level k (stride 4 * 2^k) is brought to stride 4 by k (conv, x2 upsample) steps.
        self.seg_blocks = nn.ModuleList(
            nn.Sequential(
                *[ConvBNAct(pyramid_ch if i == 0 else seg_ch, seg_ch, 3) for i in range(max(k, 1))]
            )
            for k in range(4)
        )
        self.classifier = nn.Conv2d(seg_ch, num_classes, 1)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        feats = self.backbone(x)
        laterals = [lat(f) for lat, f in zip(self.lateral, feats, strict=True)]
        for k in range(3, 0, -1):
            laterals[k - 1] = laterals[k - 1] + upsample_to(laterals[k], laterals[k - 1])
        fused = torch.zeros(())
        for k, (p, block) in enumerate(zip(laterals, self.seg_blocks, strict=True)):
            out = p
            for layer in block.children():
                out = layer(out)
                if k > 0:
                    out = F.interpolate(out, scale_factor=2.0, mode="bilinear", align_corners=False)
            fused = fused + upsample_to(out, laterals[0])
        return _to_input(self.classifier(fused), x)
