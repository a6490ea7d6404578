"""A Segformer-B0-like baseline (Xie et al., NeurIPS 2021) in plain torch.

Mix Transformer encoder (overlapping patch embeddings, efficient self-attention
with spatial reduction, Mix-FFN with a depthwise 3x3) and the all-MLP decoder.
Widths are half of B0's (16-32-80-128 instead of 32-64-160-256) so that it trains
in the same CPU budget as the other networks; nothing is pretrained.
"""

from __future__ import annotations

import torch
import torch.nn.functional as F
from torch import nn

from companion.perception.models.blocks import ConvBNAct, upsample_to


class EfficientSelfAttention(nn.Module):
    def __init__(self, dim: int, heads: int, reduction: int) -> None:
        super().__init__()
        self.heads = heads
        self.q = nn.Linear(dim, dim)
        self.kv = nn.Linear(dim, dim * 2)
        self.proj = nn.Linear(dim, dim)
        self.reduction = reduction
        if reduction > 1:
            self.sr = nn.Conv2d(dim, dim, reduction, reduction)
            self.norm = nn.LayerNorm(dim)

    def forward(self, x: torch.Tensor, h: int, w: int) -> torch.Tensor:
        n, tokens, dim = x.shape
        q = self.q(x).reshape(n, tokens, self.heads, dim // self.heads).transpose(1, 2)
        if self.reduction > 1:
            grid = x.transpose(1, 2).reshape(n, dim, h, w)
            x = self.norm(self.sr(grid).flatten(2).transpose(1, 2))
        k, v = self.kv(x).reshape(n, -1, 2, self.heads, dim // self.heads).permute(2, 0, 3, 1, 4)
        out = F.scaled_dot_product_attention(q, k, v)
        result: torch.Tensor = self.proj(out.transpose(1, 2).reshape(n, tokens, dim))
        return result


class MixFFN(nn.Module):
    def __init__(self, dim: int, ratio: int = 4) -> None:
        super().__init__()
        hidden = dim * ratio
        self.fc1 = nn.Linear(dim, hidden)
        self.dw = nn.Conv2d(hidden, hidden, 3, padding=1, groups=hidden)
        self.fc2 = nn.Linear(hidden, dim)

    def forward(self, x: torch.Tensor, h: int, w: int) -> torch.Tensor:
        n = x.shape[0]
        y = self.fc1(x)
        y = self.dw(y.transpose(1, 2).reshape(n, -1, h, w)).flatten(2).transpose(1, 2)
        result: torch.Tensor = self.fc2(F.gelu(y))
        return result


class MixBlock(nn.Module):
    def __init__(self, dim: int, heads: int, reduction: int) -> None:
        super().__init__()
        self.norm1 = nn.LayerNorm(dim)
        self.attn = EfficientSelfAttention(dim, heads, reduction)
        self.norm2 = nn.LayerNorm(dim)
        self.ffn = MixFFN(dim)

    def forward(self, x: torch.Tensor, h: int, w: int) -> torch.Tensor:
        x = x + self.attn(self.norm1(x), h, w)
        result: torch.Tensor = x + self.ffn(self.norm2(x), h, w)
        return result


class MixStage(nn.Module):
    def __init__(
        self, in_ch: int, dim: int, patch: int, stride: int, depth: int, heads: int, reduction: int
    ) -> None:
        super().__init__()
        self.embed = nn.Conv2d(in_ch, dim, patch, stride, patch // 2)
        self.embed_norm = nn.LayerNorm(dim)
        self.blocks = nn.ModuleList(MixBlock(dim, heads, reduction) for _ in range(depth))
        self.norm = nn.LayerNorm(dim)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        x = self.embed(x)
        n, c, h, w = x.shape
        tokens = self.embed_norm(x.flatten(2).transpose(1, 2))
        for block in self.blocks:
            tokens = block(tokens, h, w)
        result: torch.Tensor = self.norm(tokens).transpose(1, 2).reshape(n, c, h, w)
        return result


class SegformerB0Like(nn.Module):
    def __init__(
        self,
        num_classes: int = 23,
        dims: tuple[int, int, int, int] = (16, 32, 80, 128),
        depths: tuple[int, int, int, int] = (2, 2, 2, 2),
        heads: tuple[int, int, int, int] = (1, 2, 5, 8),
        reductions: tuple[int, int, int, int] = (8, 4, 2, 1),
        decoder_ch: int = 128,
    ) -> None:
        super().__init__()
        stages: list[nn.Module] = []
        in_ch = 3
        for i, (dim, depth, head, red) in enumerate(
            zip(dims, depths, heads, reductions, strict=True)
        ):
            patch, stride = (7, 4) if i == 0 else (3, 2)
            stages.append(MixStage(in_ch, dim, patch, stride, depth, head, red))
            in_ch = dim
        self.stages = nn.ModuleList(stages)
        self.linear = nn.ModuleList(nn.Conv2d(d, decoder_ch, 1) for d in dims)
        self.fuse = ConvBNAct(decoder_ch * 4, decoder_ch, 1)
        self.classifier = nn.Conv2d(decoder_ch, num_classes, 1)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        feats = []
        out = x
        for stage in self.stages:
            out = stage(out)
            feats.append(out)
        ups = [upsample_to(lin(f), feats[0]) for lin, f in zip(self.linear, feats, strict=True)]
        logits = self.classifier(self.fuse(torch.cat(ups, dim=1)))
        return F.interpolate(logits, size=x.shape[-2:], mode="bilinear", align_corners=False)
