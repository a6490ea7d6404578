"""Segmenter: any frame size, torch and ONNX Runtime agree, errors name the file."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import torch

from companion.errors import ConfigError, ModelError
from companion.perception.models import build
from companion.perception.segmenter import ONNX_TOLERANCE, Segmenter, export_onnx
from companion.perception.taxonomy import NUM_CLASSES


@pytest.fixture(scope="module")
def weights(tmp_path_factory: pytest.TempPathFactory) -> Path:
    torch.manual_seed(0)
    model = build("canh", NUM_CLASSES)
    # Move the BatchNorm statistics off their initial values so that the test sees real logits.
    model.train()
    with torch.no_grad():
        for _ in range(3):
            model(torch.randn(4, 3, 64, 96) * 2.0)
    path = tmp_path_factory.mktemp("w") / "canh.pt"
    torch.save(
        {
            "arch": "canh",
            "num_classes": NUM_CLASSES,
            "input_hw": [64, 96],
            "state_dict": model.state_dict(),
        },
        path,
    )
    return path


@pytest.mark.parametrize("hw", [(480, 640), (101, 77), (1000, 1500)])
def test_mask_has_the_frame_size(weights: Path, hw: tuple[int, int]) -> None:
    frame = np.random.default_rng(0).integers(0, 256, (*hw, 3), dtype=np.uint8)
    mask = Segmenter(weights, threads=1)(frame)
    assert mask.shape == hw and mask.dtype == np.uint8 and int(mask.max()) < NUM_CLASSES


def test_onnx_runtime_matches_torch(weights: Path, tmp_path: Path) -> None:
    onnx_path = tmp_path / "canh.onnx"
    export_onnx(weights, onnx_path)
    torch_seg = Segmenter(weights, "torch", threads=1)
    onnx_seg = Segmenter(onnx_path, "onnx", threads=1)
    assert onnx_seg.info == torch_seg.info
    frame = np.random.default_rng(1).integers(0, 256, (240, 320, 3), dtype=np.uint8)
    x = torch_seg.preprocess(frame)
    a, b = torch_seg.logits(x), onnx_seg.logits(x)
    assert float(np.abs(a).max()) > 0.1  # real logits, not a near-zero output
    assert float(np.abs(a - b).max()) <= ONNX_TOLERANCE
    assert np.mean(torch_seg(frame) == onnx_seg(frame)) > 0.999


def test_missing_or_foreign_files_raise_model_error(tmp_path: Path) -> None:
    with pytest.raises(ModelError, match="no such file"):
        Segmenter(tmp_path / "absent.pt")
    junk = tmp_path / "junk.pt"
    junk.write_bytes(b"not a model")
    with pytest.raises(ModelError) as info:
        Segmenter(junk)
    assert info.value.path == str(junk)
    with pytest.raises(ModelError, match="export onnx"):
        Segmenter(tmp_path / "absent.pt", "onnx")


def test_thread_count_is_validated(weights: Path) -> None:
    with pytest.raises(ConfigError) as info:
        Segmenter(weights, threads=0)
    assert info.value.field == "threads"
