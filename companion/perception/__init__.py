"""Perception: class taxonomy, camera geometry, keyframe gate and segmentation."""

from companion.core.taxonomy import CLASSES, NAMES, NUM_CLASSES, class_index

__all__ = ["CLASSES", "NAMES", "NUM_CLASSES", "class_index"]
