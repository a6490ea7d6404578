"""The evaluation's choices, apart from its flights so that the command line can offer
them without loading the simulator."""

from __future__ import annotations

from companion.core.choices import GATE_KINDS

GATES = (*GATE_KINDS, "every-k", "overlap")
"""The app's gate kinds and the evaluation's own references (every k-th frame, a
footprint-overlap rule)."""
SEGMENTATIONS = ("learned", "oracle")
"""The learned segmenter, or the world's true labels (perfect perception)."""
PRIORS = ("site", "none", "saved")
"""The site map's true labels as the prior for unseen cells, none, or the map a first
flight over the same world saved (a second flight)."""
