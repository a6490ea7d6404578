"""The keyframe gate in torch, for training and for checking the NumPy form against.

The companion runs :class:`companion.perception.gate.GateWeights` (NumPy); this
module is the only part of the gate that imports torch.
"""

from __future__ import annotations

import torch
import torch.nn.functional as F
from torch import nn

from companion.perception.gate import GateConfig


class KeyframeGate(nn.Module):
    """Torch form for training: (N, 3, H, W) frames in [0, 1] (BGR) -> probability (N,)."""

    def __init__(self, config: GateConfig | None = None) -> None:
        super().__init__()
        self.config = config or GateConfig()
        self.fc = nn.Linear(self.config.features, 1)

    def patches(self, frames: torch.Tensor) -> torch.Tensor:
        rows, cols = self.config.grid_hw
        h, w = frames.shape[-2:]
        if h % rows or w % cols:
            raise ValueError(f"frames {h}x{w} do not divide into a {rows}x{cols} patch grid")
        pooled = F.avg_pool2d(frames, kernel_size=(h // rows, w // cols))
        return pooled.permute(0, 2, 3, 1).reshape(frames.shape[0], -1)  # (row, col, channel) order

    def forward(self, frames: torch.Tensor, keyframes: torch.Tensor | None = None) -> torch.Tensor:
        x = self.patches(frames)
        if self.config.reference:
            last = torch.zeros_like(x) if keyframes is None else self.patches(keyframes)
            x = torch.cat([x, (x - last).abs()], dim=1)
        return torch.sigmoid(self.fc(x)).squeeze(1)

    def forward_features(self, x: torch.Tensor) -> torch.Tensor:
        """Probability from precomputed :func:`gate_features` rows (N, features)."""
        return torch.sigmoid(self.fc(x)).squeeze(1)
