"""What a segmentation network is: its architecture, classes and input size.

Its own module so that both back ends' loaders (ONNX Runtime in
:mod:`companion.perception.segmenter`, torch in :mod:`companion.perception.weights`)
share it without importing each other.
"""

from __future__ import annotations

from dataclasses import dataclass


@dataclass(frozen=True)
class ModelInfo:
    """``arch``: the architecture's name; ``num_classes``: output channels;
    ``input_hw``: the (height, width) in pixels the network is run at."""

    arch: str
    num_classes: int
    input_hw: tuple[int, int]
