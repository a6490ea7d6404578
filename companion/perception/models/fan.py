"""A FAN-like baseline (Zhou et al., "Understanding The Robustness in Vision
Transformers", ICML 2022) in plain torch.

A Fully Attentional Network block mixes tokens by self-attention and then
processes channels with attention as well: the MLP (with a depthwise 3x3 on
its hidden layer) is followed by per-channel weights that come from the tokens
themselves, instead of the plain MLP of a ViT block.

Layout as in FAN-Hybrid: a convolutional stem (strides 4 and 8) feeds the FAN
blocks at stride 16; positions enter as a Fourier encoding, so any input size
works. The segmentation head is the all-MLP decoder (Segformer's, which FAN
uses for segmentation) over the stride-4, 8 and 16 features. Width is reduced
(four blocks of 128 channels) to train in the same CPU budget as the other
baselines; nothing is pretrained.
"""

from __future__ import annotations

import math

import torch
import torch.nn.functional as F
from torch import nn

from companion.perception.models.blocks import ConvBNAct, upsample_to


class FourierPositions(nn.Module):
    """Sine-cosine features of the normalised row and column, projected to ``dim``."""

    def __init__(self, dim: int, hidden: int = 16, temperature: float = 10000.0) -> None:
        super().__init__()
        self.project = nn.Conv2d(hidden * 2, dim, 1)
        self.hidden = hidden
        self.temperature = temperature

    def forward(self, h: int, w: int, like: torch.Tensor) -> torch.Tensor:
        """(1, dim, h, w) for a grid of h x w tokens (device and dtype of ``like``)."""
        device, dtype = like.device, like.dtype
        # Rows and columns run over (0, 2 pi], whatever the grid size.
        rows = torch.arange(1, h + 1, device=device, dtype=dtype) / h * (2 * math.pi)
        cols = torch.arange(1, w + 1, device=device, dtype=dtype) / w * (2 * math.pi)
        i = torch.arange(self.hidden, device=device, dtype=dtype)
        freq = self.temperature ** (2 * torch.div(i, 2, rounding_mode="floor") / self.hidden)
        even = (i % 2 == 0).to(dtype)

        def encode(t: torch.Tensor) -> torch.Tensor:  # (L,) -> (L, hidden): sin, cos alternating
            phase = t[:, None] / freq
            out: torch.Tensor = even * torch.sin(phase) + (1 - even) * torch.cos(phase)
            return out

        grid = torch.cat(
            [
                encode(rows)[:, None, :].expand(h, w, self.hidden),
                encode(cols)[None, :, :].expand(h, w, self.hidden),
            ],
            dim=-1,
        )
        out: torch.Tensor = self.project(grid.permute(2, 0, 1)[None])
        return out


class TokenMixing(nn.Module):
    """Multi-head self-attention over all tokens."""

    def __init__(self, dim: int, heads: int) -> None:
        super().__init__()
        self.heads = heads
        self.qkv = nn.Linear(dim, dim * 3)
        self.proj = nn.Linear(dim, dim)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        n, tokens, dim = x.shape
        q, k, v = self.qkv(x).reshape(n, tokens, 3, self.heads, dim // self.heads).unbind(2)
        out = F.scaled_dot_product_attention(
            q.transpose(1, 2), k.transpose(1, 2), v.transpose(1, 2)
        )
        result: torch.Tensor = self.proj(out.transpose(1, 2).reshape(n, tokens, dim))
        return result


class DepthwiseMlp(nn.Module):
    """fc1, a residual depthwise 3x3 (conv, GELU, BN, conv) on the hidden grid, fc2."""

    def __init__(self, dim: int, hidden: int) -> None:
        super().__init__()
        self.fc1 = nn.Linear(dim, hidden)
        self.dw = nn.Sequential(
            nn.Conv2d(hidden, hidden, 3, padding=1, groups=hidden),
            nn.GELU(),
            nn.BatchNorm2d(hidden),
            nn.Conv2d(hidden, hidden, 3, padding=1, groups=hidden),
        )
        self.gamma = nn.Parameter(torch.ones(hidden))
        self.fc2 = nn.Linear(hidden, dim)

    def forward(self, x: torch.Tensor, h: int, w: int) -> torch.Tensor:
        n = x.shape[0]
        y = self.fc1(x)
        grid = y.transpose(1, 2).reshape(n, -1, h, w)
        y = y + self.gamma * self.dw(grid).flatten(2).transpose(1, 2)
        result: torch.Tensor = self.fc2(y)
        return result


class ChannelAttention(nn.Module):
    """FAN's channel processing, per head of ``dim / heads`` channels:

    a = sigmoid(softmax_tokens(q)^T . mean_channels(softmax_tokens(x))) * tau,
    out = a * LayerNorm(DepthwiseMlp(x)),

    with q = Linear(x) and a learned temperature tau per head. ``a`` weighs each
    channel by how its attention over the tokens agrees with the tokens' own.
    """

    def __init__(self, dim: int, heads: int, mlp_ratio: float) -> None:
        super().__init__()
        self.heads = heads
        self.q = nn.Linear(dim, dim)
        self.temperature = nn.Parameter(torch.ones(heads, 1, 1))
        self.mlp = DepthwiseMlp(dim, int(dim * mlp_ratio))
        self.norm = nn.LayerNorm(dim)

    def weights(self, x: torch.Tensor) -> torch.Tensor:
        """(N, heads, dim / heads, 1) channel weights."""
        n, tokens, dim = x.shape
        q = self.q(x).reshape(n, tokens, self.heads, dim // self.heads).transpose(1, 2)
        k = x.reshape(n, tokens, self.heads, dim // self.heads).transpose(1, 2)
        pooled_k = k.softmax(dim=-2).mean(dim=-1, keepdim=True)  # (N, heads, tokens, 1)
        out: torch.Tensor = torch.sigmoid(q.softmax(dim=-2).transpose(-1, -2) @ pooled_k)
        return out * self.temperature

    def forward(self, x: torch.Tensor, h: int, w: int) -> torch.Tensor:
        n, tokens, dim = x.shape
        v = self.norm(self.mlp(x, h, w)).reshape(n, tokens, self.heads, dim // self.heads)
        weighted = v * self.weights(x).squeeze(-1)[:, None]  # broadcast over tokens
        out: torch.Tensor = weighted.reshape(n, tokens, dim)
        return out


class FanBlock(nn.Module):
    """x + g1 * TokenMixing(LN(x)), then + g2 * ChannelAttention(LN(x))."""

    def __init__(self, dim: int, heads: int, mlp_ratio: float) -> None:
        super().__init__()
        self.norm1 = nn.LayerNorm(dim)
        self.tokens = TokenMixing(dim, heads)
        self.norm2 = nn.LayerNorm(dim)
        self.channels = ChannelAttention(dim, heads, mlp_ratio)
        self.gamma1 = nn.Parameter(torch.ones(dim))
        self.gamma2 = nn.Parameter(torch.ones(dim))

    def forward(self, x: torch.Tensor, h: int, w: int) -> torch.Tensor:
        x = x + self.gamma1 * self.tokens(self.norm1(x))
        result: torch.Tensor = x + self.gamma2 * self.channels(self.norm2(x), h, w)
        return result


class FanHybridLike(nn.Module):
    def __init__(
        self,
        num_classes: int = 23,
        stem: tuple[int, int] = (32, 64),
        dim: int = 128,
        depth: int = 4,
        heads: int = 4,
        mlp_ratio: float = 2.0,
        decoder_ch: int = 96,
    ) -> None:
        super().__init__()
        c4, c8 = stem
        self.stem4 = nn.Sequential(ConvBNAct(3, c4 // 2, 3, 2), ConvBNAct(c4 // 2, c4, 3, 2))
        self.stem8 = nn.Sequential(ConvBNAct(c4, c8, 3, 2), ConvBNAct(c8, c8, 3))
        self.embed = nn.Conv2d(c8, dim, 3, 2, 1)
        self.positions = FourierPositions(dim)
        self.blocks = nn.ModuleList(FanBlock(dim, heads, mlp_ratio) for _ in range(depth))
        self.norm = nn.LayerNorm(dim)
        self.linear = nn.ModuleList(nn.Conv2d(c, decoder_ch, 1) for c in (c4, c8, dim))
        self.fuse = ConvBNAct(decoder_ch * 3, decoder_ch, 1)
        self.classifier = nn.Conv2d(decoder_ch, num_classes, 1)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        f4 = self.stem4(x)
        f8 = self.stem8(f4)
        grid = self.embed(f8)
        n, dim, h, w = grid.shape
        tokens = (grid + self.positions(h, w, grid)).flatten(2).transpose(1, 2)
        for block in self.blocks:
            tokens = block(tokens, h, w)
        f16 = self.norm(tokens).transpose(1, 2).reshape(n, dim, h, w)
        feats = (f4, f8, f16)
        ups = [upsample_to(lin(f), f4) for lin, f in zip(self.linear, feats, strict=True)]
        logits = self.classifier(self.fuse(torch.cat(ups, dim=1)))
        return F.interpolate(logits, size=x.shape[-2:], mode="bilinear", align_corners=False)
