"""Segmenter: any frame size, torch and ONNX Runtime agree, errors name the file."""

from __future__ import annotations

import time
from pathlib import Path

import numpy as np
import pytest
import torch

from companion.core.taxonomy import NUM_CLASSES
from companion.errors import ConfigError, ModelError
from companion.perception.models import REGISTRY, build
from companion.perception.segmenter import ONNX_TOLERANCE, Segmenter
from companion.perception.weights import export_onnx


def save_untrained(arch: str, path: Path, input_hw: tuple[int, int]) -> Path:
    torch.manual_seed(0)
    model = build(arch, NUM_CLASSES)
    # Move the BatchNorm statistics off their initial values so that the test sees real logits.
    model.train()
    with torch.no_grad():
        for _ in range(3):
            model(torch.randn(4, 3, *input_hw) * 2.0)
    torch.save(
        {
            "arch": arch,
            "num_classes": NUM_CLASSES,
            "input_hw": list(input_hw),
            "state_dict": model.state_dict(),
        },
        path,
    )
    return path


@pytest.fixture(scope="module")
def weights(tmp_path_factory: pytest.TempPathFactory) -> Path:
    return save_untrained("canh", tmp_path_factory.mktemp("w") / "canh.pt", (64, 96))


@pytest.fixture(scope="module")
def onnx_weights(weights: Path) -> Path:
    path = weights.with_suffix(".onnx")
    export_onnx(weights, path)
    return path


@pytest.mark.parametrize("hw", [(480, 640), (101, 77), (1000, 1500)])
def test_mask_has_the_frame_size(weights: Path, hw: tuple[int, int]) -> None:
    frame = np.random.default_rng(0).integers(0, 256, (*hw, 3), dtype=np.uint8)
    mask = Segmenter(weights, threads=1)(frame)
    assert mask.shape == hw and mask.dtype == np.uint8 and int(mask.max()) < NUM_CLASSES


def test_onnx_runtime_matches_torch(weights: Path, onnx_weights: Path) -> None:
    torch_seg = Segmenter(weights, "torch", threads=1)
    onnx_seg = Segmenter(onnx_weights, "onnx", threads=1)
    assert onnx_seg.info == torch_seg.info
    frame = np.random.default_rng(1).integers(0, 256, (240, 320, 3), dtype=np.uint8)
    x = torch_seg.preprocess(frame)
    a, b = torch_seg.logits(x), onnx_seg.logits(x)
    assert float(np.abs(a).max()) > 0.1  # real logits, not a near-zero output
    assert float(np.abs(a - b).max()) <= ONNX_TOLERANCE
    assert np.mean(torch_seg(frame) == onnx_seg(frame)) > 0.999


def test_onnx_pool_threads_sleep_between_inferences(onnx_weights: Path) -> None:
    # Spinning pool threads took a 2-core machine's CPU from the setpoint stream
    # (largest setpoint gap at the vehicle 87-127 ms in 3 of 5 loaded runs with spinning,
    # 59-83 ms in 6 of 6 without).
    segmenter = Segmenter(onnx_weights, "onnx", threads=2)
    options = segmenter._session.get_session_options()
    assert options.get_session_config_entry("session.intra_op.allow_spinning") == "0"
    assert options.intra_op_num_threads == 2
    # ONNX Runtime takes any key silently, so also what it does: the process's CPU
    # time while it sleeps between frames. Spinning threads burn most of that idle
    # time (about 30 ms of each 50 ms here); sleeping ones almost none. Load on the
    # machine can only lower the figure, never raise it.
    x = segmenter.preprocess(np.zeros((240, 320, 3), np.uint8))
    idle_s, cpu_s = 0.0, 0.0
    for _ in range(10):
        segmenter.logits(x)
        c0, t0 = time.process_time(), time.perf_counter()
        time.sleep(0.05)
        cpu_s += time.process_time() - c0
        idle_s += time.perf_counter() - t0
    assert cpu_s < 0.2 * idle_s, (cpu_s, idle_s)


@pytest.mark.slow
@pytest.mark.parametrize("arch", sorted(REGISTRY))
def test_every_network_exports_to_onnx_within_tolerance(arch: str, tmp_path: Path) -> None:
    # 128x192: PSPNet's pooling bins (1, 2, 4, 8) divide its stride-8 grid of 16x24.
    pt = save_untrained(arch, tmp_path / f"{arch}.pt", (128, 192))
    export_onnx(pt, tmp_path / f"{arch}.onnx")
    torch_seg, onnx_seg = Segmenter(pt, "torch", 1), Segmenter(tmp_path / f"{arch}.onnx", "onnx", 1)
    x = torch_seg.preprocess(np.random.default_rng(2).integers(0, 256, (200, 300, 3), np.uint8))
    a, b = torch_seg.logits(x), onnx_seg.logits(x)
    assert float(np.abs(a).max()) > 0.1
    assert float(np.abs(a - b).max()) <= ONNX_TOLERANCE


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
