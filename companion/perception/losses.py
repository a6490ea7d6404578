"""Training losses."""

from __future__ import annotations

import torch
import torch.nn.functional as F

from companion.perception.metrics import IGNORE


def segmentation_loss(
    logits: torch.Tensor, target: torch.Tensor, weight: torch.Tensor | None
) -> torch.Tensor:
    """Class-weighted cross-entropy; unlabeled pixels (index 0) do not count."""
    return F.cross_entropy(logits, target, weight=weight, ignore_index=IGNORE)


def combined_loss(main: torch.Tensor, aux: torch.Tensor, lam: float) -> torch.Tensor:
    """The paper's L = λ L_main + (1 − λ) L_aux, λ in [0, 1]."""
    if not 0.0 <= lam <= 1.0:
        raise ValueError(f"lam: must be in [0, 1], got {lam}")
    return lam * main + (1.0 - lam) * aux
