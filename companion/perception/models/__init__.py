"""Segmentation networks by name: the paper's network and same-budget baselines.

``build(name)`` makes one; ``REGISTRY`` maps each name to its constructor and a
one-line description. Every network takes (N, 3, H, W) normalised RGB of any H, W
and returns (N, num_classes, H, W) logits in eval mode; the paper's network
also returns auxiliary logits in training mode.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

from torch import nn

from companion.perception.models.canh import CanhConfig, CanhNet
from companion.perception.models.fan import FanHybridLike
from companion.perception.models.resnet import FPN, DeepLabV3, PSPNet
from companion.perception.models.segformer import SegformerB0Like


@dataclass(frozen=True)
class Architecture:
    name: str
    description: str
    make: Callable[[int], nn.Module]


REGISTRY: dict[str, Architecture] = {
    a.name: a
    for a in (
        Architecture(
            "canh",
            "the paper's network: atrous encoder, edge fusion, two decoder layers, "
            "attention, auxiliary head",
            lambda n: CanhNet(CanhConfig(num_classes=n)),
        ),
        Architecture(
            "deeplabv3-r18",
            "DeepLabV3, atrous ResNet-18-like (width 24), output stride 8",
            lambda n: DeepLabV3(n),
        ),
        Architecture(
            "pspnet-r18",
            "PSPNet, atrous ResNet-18-like (width 24), bins 1-2-4-8",
            lambda n: PSPNet(n),
        ),
        Architecture("fpn-r18", "FPN head on a ResNet-18-like (width 24)", lambda n: FPN(n)),
        Architecture(
            "segformer-b0h",
            "Segformer-B0-like, half width (16-32-80-128)",
            lambda n: SegformerB0Like(n),
        ),
        Architecture(
            "fan-h",
            "FAN-Hybrid-like: conv stem, 4 fully attentional blocks (width 128), MLP decoder",
            lambda n: FanHybridLike(n),
        ),
    )
}


def build(name: str, num_classes: int = 23) -> nn.Module:
    """The network called ``name``; KeyError lists the known names."""
    try:
        arch = REGISTRY[name]
    except KeyError:
        raise KeyError(f"unknown architecture {name!r}; known: {', '.join(REGISTRY)}") from None
    return arch.make(num_classes)


__all__ = ["REGISTRY", "Architecture", "build"]
