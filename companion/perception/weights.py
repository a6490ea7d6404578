"""Weights files in torch: load a trained network, export it to ONNX.

Training and export only; the companion's runtime reads the ONNX file through
:class:`companion.perception.segmenter.Segmenter` without torch.
"""

from __future__ import annotations

import json
import warnings
from pathlib import Path

import torch

from companion.errors import ModelError
from companion.perception.model_info import ModelInfo
from companion.perception.models import build


def load_weights(path: Path) -> tuple[ModelInfo, torch.nn.Module]:
    """The network in eval mode and its metadata; ModelError names what is wrong."""
    try:
        saved = torch.load(path, map_location="cpu", weights_only=True)
    except FileNotFoundError:
        raise ModelError(str(path), "no such file") from None
    except Exception as exc:  # torch raises many kinds for a corrupt file
        raise ModelError(str(path), f"not a weights file ({exc.__class__.__name__})") from exc
    try:
        hw = saved["input_hw"]
        info = ModelInfo(str(saved["arch"]), int(saved["num_classes"]), (int(hw[0]), int(hw[1])))
        model = build(info.arch, info.num_classes)
        model.load_state_dict(saved["state_dict"])
    except (KeyError, RuntimeError, TypeError) as exc:
        raise ModelError(str(path), f"does not match its architecture: {exc}") from exc
    return info, model.eval()


def export_onnx(weights: Path, out: Path, opset: int = 17) -> ModelInfo:
    """Write an ONNX model at the weights' input size, with their metadata."""
    import onnx

    info, model = load_weights(weights)
    example = torch.zeros(1, 3, *info.input_hw)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # the TorchScript exporter announces its deprecation
        torch.onnx.export(
            model,
            (example,),
            str(out),
            input_names=["image"],
            output_names=["logits"],
            dynamic_axes={"image": {0: "n"}, "logits": {0: "n"}},
            opset_version=opset,
            dynamo=False,
        )
    proto = onnx.load(str(out))
    entry = proto.metadata_props.add()
    entry.key, entry.value = "companion", json.dumps(info.__dict__)
    onnx.save(proto, str(out))
    return info
