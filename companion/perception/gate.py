"""The keyframe gate (Canh et al., section III-A): a frame in, whether to segment it out.

The network is the paper's: the frame is cut into P x P patches, each patch is
average-pooled (GAP) per colour channel, the pooled grid is flattened, and one
fully connected layer with a sigmoid says whether to segment the frame.

Its label must say what segmenting the frame would be worth to the planner,
and that depends on what the cost map already holds. So the gate sees two
pooled grids: the current frame's and its difference from the last keyframe's
(the frame that was last segmented). Both go through the same patching and
GAP; the FC layer is the only learned part. ``reference=False`` gives the
paper's input alone, for comparison.

The label rule that says which frames were worth it is defined on the map, so
it lives with the map: :func:`companion.mapping.keyframe_label.keyframe_label`.
"""

from __future__ import annotations

import functools
import json
from dataclasses import asdict, dataclass
from pathlib import Path

import cv2
import numpy as np
import numpy.typing as npt

from companion.errors import ModelError


@dataclass(frozen=True)
class GateConfig:
    """``grid_hw``: patch rows and columns (P = frame height / rows; 80 px at 640x480)."""

    grid_hw: tuple[int, int] = (6, 8)
    reference: bool = True

    @property
    def features(self) -> int:
        return self.grid_hw[0] * self.grid_hw[1] * 3 * (2 if self.reference else 1)


def pooled_patches(
    frame_bgr: npt.NDArray[np.uint8], grid_hw: tuple[int, int]
) -> npt.NDArray[np.float32]:
    """GAP of every P x P patch, flattened (row, col, channel): (rows * cols * 3,) in [0, 1].

    When the frame divides evenly into patches (640x480 into 6x8: P = 80) the
    sums are exact integer block sums; other sizes fall back to OpenCV's area
    resampling (the same averages, rounded to whole grey levels).
    """
    rows, cols = grid_hw
    h, w = frame_bgr.shape[:2]
    channels = 1 if frame_bgr.ndim == 2 else frame_bgr.shape[2]
    if h % rows or w % cols:
        pooled = cv2.resize(frame_bgr, (cols, rows), interpolation=cv2.INTER_AREA)
        return np.asarray(pooled, np.float32).reshape(-1) / 255.0
    ph, pw = h // rows, w // cols
    flat = np.ascontiguousarray(frame_bgr).reshape(h, w * channels)
    # One vectorised column sum per patch row (cv2.reduce reads the frame once,
    # which is what keeps the gate near a tenth of a millisecond), then the
    # columns of each patch are added by a 0/1 matrix in float32, which holds
    # these integer sums exactly while P * P * 255 < 2**24 (P <= 256).
    row_sums = np.empty((rows, w * channels), np.int32)
    for r in range(rows):
        band = flat[r * ph : (r + 1) * ph]
        cv2.reduce(band, 0, cv2.REDUCE_SUM, dst=row_sums[r : r + 1], dtype=cv2.CV_32S)
    dtype = np.float32 if ph * pw * 255 < 2**24 else np.float64
    sums = row_sums.astype(dtype) @ _column_blocks(cols, pw, channels).astype(dtype, copy=False)
    return np.asarray(sums.reshape(-1) / (ph * pw * 255.0), np.float32)


@functools.cache
def _column_blocks(cols: int, pw: int, channels: int) -> npt.NDArray[np.float32]:
    """(cols * pw * channels, cols * channels) 0/1 matrix: pixel column sums -> patch sums."""
    eye = np.eye(cols * channels, dtype=np.float32).reshape(cols, 1, channels, cols * channels)
    return np.ascontiguousarray(
        np.broadcast_to(eye, (cols, pw, channels, cols * channels))
    ).reshape(cols * pw * channels, cols * channels)


def gate_features(
    current: npt.NDArray[np.float32],
    keyframe: npt.NDArray[np.float32] | None,
    config: GateConfig,
) -> npt.NDArray[np.float32]:
    """The FC layer's input from pooled patches (:func:`pooled_patches`) of the frame and of
    the last keyframe (None: no keyframe yet, counted as a black frame).

    The difference enters as its magnitude: a linear layer cannot tell "changed"
    from a signed difference whose sign depends on the scene.
    """
    if not config.reference:
        return current
    last = np.zeros_like(current) if keyframe is None else keyframe
    return np.concatenate([current, np.abs(current - last)])


@dataclass(frozen=True)
class GateWeights:
    """The trained gate as plain arrays: what runs on the companion (no torch needed)."""

    config: GateConfig
    weight: npt.NDArray[np.float32]
    bias: float
    threshold: float = 0.5

    def decide(
        self, frame_bgr: npt.NDArray[np.uint8], keyframe_pooled: npt.NDArray[np.float32] | None
    ) -> tuple[float, npt.NDArray[np.float32]]:
        """Probability that ``frame_bgr`` is worth segmenting, and its pooled patches
        (keep them as ``keyframe_pooled`` for the next calls when it becomes the keyframe)."""
        pooled = pooled_patches(frame_bgr, self.config.grid_hw)
        return float(self.probability(gate_features(pooled, keyframe_pooled, self.config))), pooled

    def probability(self, features: npt.NDArray[np.float32]) -> npt.NDArray[np.float64]:
        """The FC layer and sigmoid on :func:`gate_features` rows, (features,) or (N, features)."""
        z = features @ self.weight + self.bias
        return np.asarray(1.0 / (1.0 + np.exp(-z)), np.float64)

    def save(self, path: Path, meta: dict[str, object] | None = None) -> None:
        body = {
            "config": asdict(self.config),
            "weight": [round(float(v), 7) for v in self.weight],
            "bias": self.bias,
            "threshold": self.threshold,
            "meta": meta or {},
        }
        path.write_text(json.dumps(body, indent=1) + "\n")

    @classmethod
    def load(cls, path: Path) -> GateWeights:
        try:
            raw = json.loads(path.read_text())
            config = GateConfig(
                (int(raw["config"]["grid_hw"][0]), int(raw["config"]["grid_hw"][1])),
                bool(raw["config"]["reference"]),
            )
            weight = np.asarray(raw["weight"], np.float32)
        except FileNotFoundError:
            raise ModelError(str(path), "no such file") from None
        except (ValueError, KeyError, TypeError) as exc:
            raise ModelError(str(path), f"not a gate file: {exc}") from exc
        if weight.shape != (config.features,):
            raise ModelError(
                str(path), f"{weight.shape[0]} weights, the config needs {config.features}"
            )
        return cls(config, weight, float(raw["bias"]), float(raw.get("threshold", 0.5)))
