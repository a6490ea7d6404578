"""Keyframe-gate decision time on a 640x480 frame, one thread, against a NumPy baseline.

The gate pools patches with one OpenCV column sum per patch row and a 0/1
matrix (exact block sums); the baseline pools the same patches with a NumPy
reshape-and-mean (what the paper's equation reads as).
Also prints the shipped gate's held-out scores from its metadata.

    .venv/bin/python bench/bench_gate.py
"""

from __future__ import annotations

import json
import statistics
import time
from pathlib import Path

import cv2
import numpy as np

from companion.perception.gate import GateWeights, gate_features

GATE = Path(__file__).resolve().parents[1] / "companion" / "data" / "weights" / "gate.json"


def median_ms(fn, runs: int = 3000) -> float:  # type: ignore[no-untyped-def]
    times = []
    for _ in range(runs):
        t0 = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t0)
    return statistics.median(times[200:]) * 1000.0


def main() -> None:
    cv2.setNumThreads(1)
    weights = GateWeights.load(GATE)
    rng = np.random.default_rng(0)
    frame = rng.integers(0, 256, (480, 640, 3), dtype=np.uint8)
    _, key = weights.decide(rng.integers(0, 256, (480, 640, 3), dtype=np.uint8), None)
    rows, cols = weights.config.grid_hw

    def baseline() -> float:
        pooled = frame.reshape(rows, 480 // rows, cols, 640 // cols, 3).mean(axis=(1, 3))
        x = gate_features(pooled.reshape(-1).astype(np.float32) / 255.0, key, weights.config)
        return float(weights.probability(x))

    gate_ms = median_ms(lambda: weights.decide(frame, key))
    base_ms = median_ms(baseline, 500)
    meta = json.loads(GATE.read_text())["meta"]
    held = meta["results"][meta["chosen"]]["held_out"]
    print(
        f"gate: {gate_ms:.4f} ms a frame (target <= 0.2 ms); numpy pooling baseline "
        f"{base_ms:.4f} ms; ratio {base_ms / gate_ms:.1f}x"
    )
    print(
        f"shipped gate ({meta['chosen']}), held-out flights: accuracy={held['accuracy']:.3f} "
        f"TPR={held['true_positive_rate']:.3f} (paper: 0.72 / 0.83)"
    )


if __name__ == "__main__":
    main()
