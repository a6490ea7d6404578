"""The paper's segmentation network (Canh et al., ICCAS 2024, section III-B), in plain torch.

What the paper states, and where it is here:

- atrous convolutions in the DeepLabv3 style: the last encoder stage keeps output
  stride 16 with dilated depthwise convolutions, followed by a (separable) ASPP;
- edge information from the early layers fused at the last layer: the stride-4
  features are projected and concatenated right before the classifier;
- intermediate features merged so that two decoder layers suffice: stride-8
  features join after the first decoder layer, the edge features after the second;
- the attention block exactly as its equations say (:class:`AttentionBlock`);
- an auxiliary head on the top decoder layer, trained with
  L = λ L_main + (1 − λ) L_aux (:func:`companion.perception.losses.combined_loss`).

The paper gives no layer widths or backbone; the encoder here is a MobileNetV2-style
stack sized for a 2-core companion board (see the model card for its budget).
"""

from __future__ import annotations

from dataclasses import dataclass

import torch
import torch.nn.functional as F
from torch import nn

from companion.perception.models.blocks import (
    ASPP,
    AttentionBlock,
    ConvBNAct,
    InvertedResidual,
    SeparableConv,
    upsample_to,
)


@dataclass(frozen=True)
class CanhConfig:
    """Widths of the network. ``widths``: stride 2, 4, 8, 16, 16 (atrous) stages."""

    num_classes: int = 23
    widths: tuple[int, int, int, int, int] = (16, 24, 40, 80, 112)
    depths: tuple[int, int, int, int, int] = (1, 2, 3, 3, 2)
    aspp_ch: int = 96
    aspp_rates: tuple[int, ...] = (2, 4, 6)
    decoder_ch: int = 64
    edge_ch: int = 24
    expand: int = 4


def _stage(
    in_ch: int, out_ch: int, depth: int, stride: int, expand: int, dilation: int = 1
) -> nn.Sequential:
    blocks: list[nn.Module] = [InvertedResidual(in_ch, out_ch, stride, expand, dilation)]
    blocks += [InvertedResidual(out_ch, out_ch, 1, expand, dilation) for _ in range(depth - 1)]
    return nn.Sequential(*blocks)


class CanhNet(nn.Module):
    """Returns ``(logits, aux_logits)`` in training mode, ``logits`` in eval mode.

    Logits are at the input resolution, shape (N, num_classes, H, W); any H, W.
    """

    def __init__(self, config: CanhConfig | None = None) -> None:
        super().__init__()
        cfg = config or CanhConfig()
        w, d = cfg.widths, cfg.depths
        self.stem = ConvBNAct(3, w[0], 3, stride=2)
        self.stage1 = _stage(w[0], w[0], d[0], 1, 1)
        self.stage2 = _stage(w[0], w[1], d[1], 2, cfg.expand)  # stride 4: early (edge) layers
        self.stage3 = _stage(w[1], w[2], d[2], 2, cfg.expand)  # stride 8: intermediate
        self.stage4 = _stage(w[2], w[3], d[3], 2, cfg.expand)  # stride 16
        self.stage5 = _stage(w[3], w[4], d[4], 1, cfg.expand, dilation=2)  # atrous, stride 16
        self.aspp = ASPP(w[4], cfg.aspp_ch, cfg.aspp_rates, separable=True)
        self.attention = AttentionBlock(cfg.aspp_ch)
        self.mid_proj = ConvBNAct(w[2], cfg.decoder_ch // 2, 1)
        self.decoder1 = SeparableConv(cfg.aspp_ch + cfg.decoder_ch // 2, cfg.decoder_ch)
        self.edge_proj = ConvBNAct(w[1], cfg.edge_ch, 1)
        self.decoder2 = SeparableConv(cfg.decoder_ch + cfg.edge_ch, cfg.decoder_ch)
        self.classifier = nn.Conv2d(cfg.decoder_ch, cfg.num_classes, 1)
        self.aux_head = nn.Conv2d(cfg.decoder_ch, cfg.num_classes, 1)

    def forward(self, x: torch.Tensor) -> torch.Tensor | tuple[torch.Tensor, torch.Tensor]:
        size = x.shape[-2:]
        s2 = self.stage1(self.stem(x))
        s4 = self.stage2(s2)
        s8 = self.stage3(s4)
        s16 = self.stage5(self.stage4(s8))
        context = self.attention(self.aspp(s16))
        top = self.decoder1(torch.cat([upsample_to(context, s8), self.mid_proj(s8)], dim=1))
        fused = self.decoder2(torch.cat([upsample_to(top, s4), self.edge_proj(s4)], dim=1))
        logits = F.interpolate(
            self.classifier(fused), size=size, mode="bilinear", align_corners=False
        )
        if not self.training:
            return logits
        aux = F.interpolate(self.aux_head(top), size=size, mode="bilinear", align_corners=False)
        return logits, aux
