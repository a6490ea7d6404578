"""The keyframe gate: the paper's structure and its numpy form."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import torch

from companion.perception.gate import GateConfig, GateWeights, gate_features, pooled_patches
from companion.perception.gate_torch import KeyframeGate


def test_torch_gate_is_patch_gap_then_fc_then_sigmoid() -> None:
    torch.manual_seed(0)
    gate = KeyframeGate(GateConfig((2, 3), reference=False))
    frames = torch.rand(1, 3, 4, 6)
    # Patches of 2x2: GAP each, flatten in (row, col, channel) order, FC, sigmoid.
    pooled = frames.reshape(1, 3, 2, 2, 3, 2).mean(dim=(3, 5)).permute(0, 2, 3, 1).reshape(1, -1)
    expected = torch.sigmoid(pooled @ gate.fc.weight.T + gate.fc.bias).squeeze(1)
    assert torch.allclose(gate(frames), expected, atol=1e-6)


def test_numpy_gate_matches_the_torch_gate() -> None:
    torch.manual_seed(1)
    config = GateConfig((6, 8), reference=True)
    gate = KeyframeGate(config)
    rng = np.random.default_rng(0)
    frame = rng.integers(0, 256, (480, 640, 3), dtype=np.uint8)
    key = rng.integers(0, 256, (480, 640, 3), dtype=np.uint8)
    weights = GateWeights(
        config, gate.fc.weight.detach().numpy().reshape(-1), float(gate.fc.bias.detach()[0])
    )
    _, key_pooled = weights.decide(key, None)
    p_numpy, _ = weights.decide(frame, key_pooled)
    to_t = lambda a: torch.from_numpy(a).permute(2, 0, 1)[None].float() / 255.0  # noqa: E731
    with torch.no_grad():
        p_torch = float(gate(to_t(frame), to_t(key)))
    assert abs(p_numpy - p_torch) < 1e-5  # exact block sums when the frame divides evenly


def test_uneven_frames_pool_by_area_resampling() -> None:
    # 101x131 does not divide into 6x8 patches: OpenCV's area averages, rounded to grey levels.
    frame = np.random.default_rng(2).integers(0, 256, (101, 131, 3), dtype=np.uint8)
    pooled = pooled_patches(frame, (6, 8))
    assert pooled.shape == (6 * 8 * 3,)
    even = np.random.default_rng(3).integers(0, 256, (96, 128, 3), dtype=np.uint8)
    exact = even.reshape(6, 16, 8, 16, 3).mean(axis=(1, 3)).reshape(-1) / 255.0
    assert np.allclose(pooled_patches(even, (6, 8)), exact, atol=1e-6)


def test_even_frames_pool_to_exact_patch_means_also_from_views() -> None:
    rng = np.random.default_rng(4)
    big = rng.integers(0, 256, (500, 700, 3), dtype=np.uint8)
    frame = big[10:490, 30:670]  # a 480x640 view that is not contiguous
    exact = frame.astype(np.float64).reshape(6, 80, 8, 80, 3).mean(axis=(1, 3)).reshape(-1)
    assert np.abs(pooled_patches(frame, (6, 8)) - exact / 255.0).max() < 1e-6
    white = np.full((480, 640, 3), 255, np.uint8)
    assert np.array_equal(pooled_patches(white, (6, 8)), np.ones(144, np.float32))


def test_gate_weights_round_trip(tmp_path: Path) -> None:
    config = GateConfig()
    weights = GateWeights(config, np.linspace(-1, 1, config.features, dtype=np.float32), 0.25, 0.4)
    weights.save(tmp_path / "gate.json", {"note": "test"})
    loaded = GateWeights.load(tmp_path / "gate.json")
    assert loaded.threshold == 0.4 and loaded.bias == 0.25
    assert np.allclose(loaded.weight, weights.weight, atol=1e-6)
    features = gate_features(
        pooled_patches(np.zeros((48, 64, 3), np.uint8), config.grid_hw), None, config
    )
    assert features.shape == (config.features,)
