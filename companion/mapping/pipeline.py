"""One mapping step per camera frame: keyframe gate -> segmentation -> cost-map update.

:func:`perceive` is a pure function of (state, inputs, models, config): it
returns a new :class:`PerceptionState` and leaves its inputs alone. The models
are passed in as callables so that the caller decides where they run (a
worker thread; the event loop only awaits).

The step lives in the map's package, not perception's, because it writes the
map: perception (the gate, the segmenter) knows nothing of maps, and this step
takes its outputs.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import dataclass, replace

import numpy as np
import numpy.typing as npt

from companion.core.camera_model import CameraModel, Pose
from companion.mapping.config import CostMapConfig
from companion.mapping.costs import CostProfile
from companion.mapping.fusion import CostMap, integrate
from companion.perception.gate import GateWeights

SegmentFn = Callable[[npt.NDArray[np.uint8]], npt.NDArray[np.uint8]]


@dataclass(frozen=True)
class PerceptionConfig:
    camera: CameraModel
    profile: CostProfile
    costmap: CostMapConfig


@dataclass(frozen=True)
class PerceptionState:
    """``keyframe_pooled``: the gate's pooled patches of the last keyframe (None: none yet)."""

    cmap: CostMap
    keyframe_pooled: npt.NDArray[np.float32] | None = None
    frames: int = 0
    keyframes: int = 0


@dataclass(frozen=True)
class PerceptionResult:
    """What one frame did. ``mask`` is None when the gate skipped the frame."""

    keyframe: bool
    gate_probability: float
    gate_ms: float
    segment_ms: float | None
    mask: npt.NDArray[np.uint8] | None


def perceive(
    state: PerceptionState,
    frame_bgr: npt.NDArray[np.uint8],
    pose: Pose,
    time_s: float,
    gate: GateWeights | None,
    segment: SegmentFn,
    config: PerceptionConfig,
) -> tuple[PerceptionState, PerceptionResult]:
    """Gate the frame; segment and fuse it at ``pose`` (the estimated pose, map frame) if
    it is a keyframe. ``gate`` None segments every frame."""
    t0 = time.perf_counter()
    if gate is None:
        probability, pooled = 1.0, None
    else:
        probability, pooled = gate.decide(frame_bgr, state.keyframe_pooled)
    gate_ms = (time.perf_counter() - t0) * 1000.0
    if gate is not None and probability < gate.threshold:
        skipped = replace(state, frames=state.frames + 1)
        return skipped, PerceptionResult(False, probability, gate_ms, None, None)
    t1 = time.perf_counter()
    mask = segment(frame_bgr)
    segment_ms = (time.perf_counter() - t1) * 1000.0
    cmap = integrate(state.cmap, mask, pose, config.camera, config.profile, config.costmap, time_s)
    new_state = PerceptionState(cmap, pooled, state.frames + 1, state.keyframes + 1)
    return new_state, PerceptionResult(True, probability, gate_ms, segment_ms, mask)
