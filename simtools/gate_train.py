"""Training data and training for the keyframe gate, from flights over the default worlds.

Each flight: a random start, altitude 20-40 m, speed 2-6 m/s, a heading that
wanders (turning back at the world's edge), a frame every ``frame_interval_s``.
Frames are rendered with camera effects; their labels come from
:func:`companion.mapping.keyframe_label.keyframe_label` with the frame's true classes,
following the oracle policy (the map holds exactly the frames labelled "yes").
Every fourth flight is held out for the reported scores.
"""

from __future__ import annotations

import math
import statistics
import time
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import cv2
import numpy as np
import numpy.typing as npt
import torch

from companion.core.camera_model import DEFAULT_MOUNT_PITCH_DEG, CameraModel, Pose
from companion.core.grid import GridSpec
from companion.mapping.config import CostMapConfig
from companion.mapping.costs import PROFILES, get_profile
from companion.mapping.fusion import empty_costmap
from companion.mapping.keyframe_label import LabelRule, keyframe_label
from companion.perception.gate import GateConfig, GateWeights, gate_features, pooled_patches


@dataclass(frozen=True)
class GateDataConfig:
    flights_per_world: int = 48
    frames_per_flight: int = 40
    frame_interval_s: float = 0.5
    altitude_m: tuple[float, float] = (20.0, 40.0)
    speed_m_s: tuple[float, float] = (2.0, 6.0)
    seed: int = 0
    rule: LabelRule = field(default_factory=LabelRule)
    mount_pitch_deg: float = DEFAULT_MOUNT_PITCH_DEG
    """The rendering camera's mount tilt, degrees (the app's camera's by default; the
    shipped gate's data recorded 0: it was trained looking straight down)."""


@dataclass(frozen=True)
class GateSample:
    """Pooled patches of a frame and of the keyframe before it (None: none yet)."""

    flight: int
    pooled: npt.NDArray[np.float32]
    keyframe_pooled: npt.NDArray[np.float32] | None
    label: bool


def fly_world(
    world_dir: Path,
    config: GateDataConfig,
    flight_offset: int = 0,
    grid_hw: tuple[int, int] = (6, 8),
    only_held_out: bool = False,
) -> list[GateSample]:
    """Labelled frames from ``config.flights_per_world`` flights over one world
    (``only_held_out``: just the flights that training leaves out)."""
    from companion.core.sitemap import load_world
    from sitl_mock.render import CameraEffects, render

    world = load_world(world_dir)
    profile = get_profile(world.preset if world.preset in PROFILES else "default")
    camera = CameraModel(640, 480, mount_pitch_rad=math.radians(config.mount_pitch_deg))
    cm_config = CostMapConfig(half_life_s=None)
    grid = GridSpec.covering(0.0, 0.0, world.size_north_m, world.size_east_m, 1.0)
    samples: list[GateSample] = []
    for f in range(config.flights_per_world):
        if only_held_out and not is_held_out(flight_offset + f):
            continue
        rng = np.random.default_rng([config.seed, flight_offset + f])
        alt = float(rng.uniform(*config.altitude_m))
        margin = 10.0
        north = float(rng.uniform(margin, world.size_north_m - margin))
        east = float(rng.uniform(margin, world.size_east_m - margin))
        heading = float(rng.uniform(-math.pi, math.pi))
        speed = float(rng.uniform(*config.speed_m_s))
        cmap = empty_costmap(grid)
        keyframe: npt.NDArray[np.float32] | None = None
        for k in range(config.frames_per_flight):
            t = k * config.frame_interval_s
            pose = Pose(north, east, -alt, 0.0, 0.0, heading)
            velocity = (speed * math.cos(heading), speed * math.sin(heading))
            frame = render(
                world,
                pose,
                camera,
                CameraEffects(),
                velocity,
                config.seed,
                (flight_offset + f) * 1000 + k,
            )
            pooled = pooled_patches(np.ascontiguousarray(frame.rgb[..., ::-1]), grid_hw)
            label, cmap = keyframe_label(
                cmap, frame.labels, pose, camera, profile, cm_config, t, config.rule
            )
            samples.append(GateSample(flight_offset + f, pooled, keyframe, label))
            if label:
                keyframe = pooled
            heading += float(rng.normal(0.0, 0.25))
            north += velocity[0] * config.frame_interval_s
            east += velocity[1] * config.frame_interval_s
            if not (
                margin < north < world.size_north_m - margin
                and margin < east < world.size_east_m - margin
            ):
                heading += math.pi  # turn back at the edge
                north = min(max(north, margin), world.size_north_m - margin)
                east = min(max(east, margin), world.size_east_m - margin)
    return samples


def is_held_out(flight: int) -> bool:
    return flight % 4 == 3


@dataclass(frozen=True)
class GateScores:
    accuracy: float
    true_positive_rate: float
    true_negative_rate: float
    yes_share: float
    frames: int


def score(pred: npt.NDArray[np.bool_], truth: npt.NDArray[np.bool_]) -> GateScores:
    pos, neg = truth.sum(), (~truth).sum()
    return GateScores(
        float((pred == truth).mean()),
        float((pred & truth).sum() / max(pos, 1)),
        float((~pred & ~truth).sum() / max(neg, 1)),
        float(truth.mean()),
        len(truth),
    )


def train_gate(
    samples: list[GateSample],
    config: GateConfig,
    steps: int = 1500,
    seed: int = 0,
    target_tpr: float = 0.83,
) -> tuple[GateWeights, GateScores, GateScores]:
    """Logistic regression of the FC layer on the training flights; scores on train and held out.

    The decision threshold is set on the training flights so that they keep
    ``target_tpr`` of their keyframes (a missed keyframe costs the planner more
    than an extra segmentation).
    """
    x = np.stack([gate_features(s.pooled, s.keyframe_pooled, config) for s in samples])
    y = np.array([s.label for s in samples])
    held = np.array([is_held_out(s.flight) for s in samples])
    torch.manual_seed(seed)
    fc = torch.nn.Linear(config.features, 1)
    xt, yt = torch.from_numpy(x[~held]), torch.from_numpy(y[~held].astype(np.float32))
    pos = float(yt.sum())
    pos_weight = torch.tensor([(len(yt) - pos) / max(pos, 1.0)])
    optimiser = torch.optim.AdamW(fc.parameters(), lr=0.01, weight_decay=1e-2)
    for _ in range(steps):
        loss = torch.nn.functional.binary_cross_entropy_with_logits(
            fc(xt).squeeze(1), yt, pos_weight=pos_weight
        )
        optimiser.zero_grad()
        loss.backward()  # type: ignore[no-untyped-call]
        optimiser.step()
    weight = fc.weight.detach().numpy().reshape(-1).astype(np.float32)
    bias = float(fc.bias.detach()[0])
    z = x @ weight + bias
    train_pos = np.sort(z[~held][y[~held]])
    z_threshold = (
        float(train_pos[int((1.0 - target_tpr) * len(train_pos))]) if len(train_pos) else 0.0
    )
    weights = GateWeights(config, weight, bias, float(1.0 / (1.0 + np.exp(-z_threshold))))
    pred = z >= z_threshold
    return weights, score(pred[~held], y[~held]), score(pred[held], y[held])


def gate_latency_ms(weights: GateWeights, runs: int = 2000) -> float:
    """Median time of one decision on a 640x480 frame (pooling + FC + sigmoid), one thread."""
    rng = np.random.default_rng(0)
    frame = rng.integers(0, 255, (480, 640, 3), dtype=np.uint8)
    _, key = weights.decide(rng.integers(0, 255, (480, 640, 3), dtype=np.uint8), None)
    cv2.setNumThreads(1)
    times = []
    for _ in range(runs):
        t0 = time.perf_counter()
        weights.decide(frame, key)
        times.append(time.perf_counter() - t0)
    return statistics.median(times[100:]) * 1000.0


def run(
    worlds: list[Path],
    out: Path,
    data: GateDataConfig,
    log: Any = print,
    command: str | None = None,
    steps: int = 1500,
) -> dict[str, Any]:
    """Make the data, train the gate with and without the reference input, and save the one
    that scores better on the training flights."""
    t0 = time.monotonic()
    samples: list[GateSample] = []
    for w, world in enumerate(worlds):
        samples += fly_world(world, data, flight_offset=w * 1000)
    log(
        f"{len(samples)} frames, {sum(s.label for s in samples)} keyframes "
        f"({time.monotonic() - t0:.0f} s)"
    )
    results: dict[str, Any] = {}
    best: tuple[float, GateWeights] | None = None
    for reference in (False, True):
        config = GateConfig(reference=reference)
        weights, train_scores, held_scores = train_gate(samples, config, steps, data.seed)
        name = "with-reference" if reference else "paper-input"
        results[name] = {"train": asdict(train_scores), "held_out": asdict(held_scores)}
        log(
            f"{name}: held-out accuracy={held_scores.accuracy:.3f} "
            f"TPR={held_scores.true_positive_rate:.3f} TNR={held_scores.true_negative_rate:.3f} "
            f"(yes share {held_scores.yes_share:.2f}, {held_scores.frames} frames)"
        )
        # Chosen on the training flights: the held-out flights only report.
        if best is None or train_scores.accuracy > best[0]:
            best = (train_scores.accuracy, weights)
    assert best is not None
    latency = gate_latency_ms(best[1])
    meta: dict[str, object] = {
        "data": [str(w.name) for w in worlds],
        "data_config": asdict(data),
        "split": "flights with index % 4 == 3 held out",
        "training": f"logistic regression of the FC layer, {steps} full-batch AdamW steps",
        "command": command,
        "results": results,
        "chosen": "with-reference" if best[1].config.reference else "paper-input",
        "latency_ms_640x480": round(latency, 4),
        "wall_s": round(time.monotonic() - t0, 1),
    }
    out.parent.mkdir(parents=True, exist_ok=True)
    best[1].save(out, meta)
    log(f"gate latency {latency:.4f} ms a frame at 640x480; wrote {out}")
    return meta


def evaluate(weights: GateWeights, worlds: list[Path], data: GateDataConfig) -> GateScores:
    """Scores of ``weights`` on the held-out flights over ``worlds`` (made afresh)."""
    samples: list[GateSample] = []
    for w, world in enumerate(worlds):
        samples += fly_world(world, data, w * 1000, weights.config.grid_hw, only_held_out=True)
    x = np.stack([gate_features(s.pooled, s.keyframe_pooled, weights.config) for s in samples])
    return score(weights.probability(x) >= weights.threshold, np.array([s.label for s in samples]))
