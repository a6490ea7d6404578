"""Frame -> class-index mask, with torch or ONNX Runtime.

A weights file (``.pt``) holds ``arch``, ``num_classes``, ``input_hw`` and the
state dict; ONNX models are exported from one
(:func:`companion.perception.weights.export_onnx`) at the model's
input size (frames are resized to it anyway, and PSPNet's adaptive pooling does not
export with dynamic sizes), with the same metadata in the ONNX file's metadata_props.
Frames of any size are resized to the model's input size, segmented, and the
mask is brought back to the frame's size (nearest).

The ONNX back end is what runs on a companion board, and this module imports
torch only when the torch back end is asked for: ``from
companion.perception.segmenter import Segmenter`` leaves torch unloaded.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import cv2
import numpy as np
import numpy.typing as npt

from companion.core.choices import SEGMENTATION_BACKENDS, SegmentationBackend
from companion.errors import ConfigError, ModelError
from companion.perception.data import normalise
from companion.perception.model_info import ModelInfo

ONNX_TOLERANCE = 1e-3
"""Largest |logit| difference allowed between the torch and ONNX Runtime outputs."""


class Segmenter:
    """Segments BGR frames. ``threads``: intra-op threads of the back end (>= 1).

    With ONNX Runtime the count belongs to this Segmenter's session. Torch has
    no per-model setting, so the torch back end sets the whole process's
    intra-op thread count (``torch.set_num_threads``).

    ``model``: a ``.pt`` weights file (torch) or an ``.onnx`` file (onnx); with
    backend "onnx" and a ``.pt`` file, the ``.onnx`` beside it is used.
    """

    def __init__(
        self, model: Path, backend: SegmentationBackend = "torch", threads: int = 2
    ) -> None:
        if backend not in SEGMENTATION_BACKENDS:
            raise ModelError(
                str(model),
                f"unknown backend {backend!r}; use {' or '.join(SEGMENTATION_BACKENDS)}",
            )
        if threads < 1:
            raise ConfigError("threads", f"must be at least 1, got {threads}")
        self.backend = backend
        self.threads = threads
        self._session: Any = None
        self._model: Any = None  # a torch.nn.Module with the torch back end
        if backend == "torch":
            import torch

            from companion.perception.weights import load_weights

            torch.set_num_threads(threads)
            self.info, self._model = load_weights(model)
        else:
            self._open_onnx(model.with_suffix(".onnx") if model.suffix == ".pt" else model)

    def _open_onnx(self, path: Path) -> None:
        import onnxruntime as ort

        if not path.exists():
            raise ModelError(str(path), "no such file (make it with `companion export onnx`)")
        options = ort.SessionOptions()
        options.intra_op_num_threads = self.threads
        options.inter_op_num_threads = 1
        # Spinning pool threads burn a core between inferences, and on a companion
        # board that core belongs to the setpoint stream and the planner.
        options.add_session_config_entry("session.intra_op.allow_spinning", "0")
        try:
            self._session = ort.InferenceSession(
                str(path), options, providers=["CPUExecutionProvider"]
            )
        except Exception as exc:
            raise ModelError(str(path), f"ONNX Runtime cannot load it: {exc}") from exc
        meta = self._session.get_modelmeta().custom_metadata_map.get("companion")
        if meta is None:
            raise ModelError(
                str(path), "no companion metadata (not exported by `companion export onnx`)"
            )
        raw = json.loads(meta)
        hw = raw["input_hw"]
        self.info = ModelInfo(str(raw["arch"]), int(raw["num_classes"]), (int(hw[0]), int(hw[1])))

    def logits(self, x: npt.NDArray[np.float32]) -> npt.NDArray[np.float32]:
        """(N, 3, H, W) normalised RGB -> (N, C, H, W) logits."""
        if self._session is not None:
            return np.asarray(self._session.run(None, {"image": x})[0], np.float32)
        import torch

        with torch.inference_mode():
            out = self._model(torch.from_numpy(x))
        return np.asarray(out.numpy(), np.float32)

    def preprocess(self, frame_bgr: npt.NDArray[np.uint8]) -> npt.NDArray[np.float32]:
        if frame_bgr.ndim != 3 or frame_bgr.shape[2] != 3:
            raise ValueError(f"frame_bgr: expected (H, W, 3), got {frame_bgr.shape}")
        h, w = self.info.input_hw
        resized = cv2.resize(frame_bgr, (w, h), interpolation=cv2.INTER_AREA)
        return normalise(np.ascontiguousarray(resized[None, ..., ::-1]))

    def __call__(self, frame_bgr: npt.NDArray[np.uint8]) -> npt.NDArray[np.uint8]:
        """Class indices (H, W) uint8 for a BGR frame (H, W, 3) of any size."""
        pred = self.logits(self.preprocess(frame_bgr))[0].argmax(0).astype(np.uint8)
        height, width = frame_bgr.shape[:2]
        if pred.shape != (height, width):
            pred = cv2.resize(pred, (width, height), interpolation=cv2.INTER_NEAREST)
        return np.asarray(pred, np.uint8)
