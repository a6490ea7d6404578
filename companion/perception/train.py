"""Resumable segmentation training with fixed seeds.

``out/checkpoint.pt`` is written after every epoch (atomically); running the same
command again resumes from it. Each epoch draws its shuffling and augmentation
from ``(seed, epoch)``, so a resumed run sees the same batches as an unbroken one.
``out/model.pt`` holds the weights with the best validation mIoU and
``out/model.json`` their metadata.
"""

from __future__ import annotations

import json
import math
import sys
import time
from collections.abc import Callable
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import torch

from companion.core.reliability import DEFAULT_UNRELIABLE
from companion.core.taxonomy import NAMES, NUM_CLASSES
from companion.errors import ConfigError
from companion.perception import data as pdata
from companion.perception.losses import combined_loss, segmentation_loss
from companion.perception.metrics import confusion, confusion_png, scores
from companion.perception.models import REGISTRY, build


@dataclass(frozen=True)
class TrainConfig:
    """What to train on and how.

    Sizes are (height, width) pixels; ``max_minutes`` None means no limit.
    """

    arch: str
    out: Path
    sdd: Path | None = None
    train_ids: Path | None = None
    val_ids: Path | None = None
    sim: tuple[Path, ...] = ()
    epochs: int = 40
    batch_size: int = 8
    lr: float = 3e-3
    weight_decay: float = 1e-4
    input_hw: tuple[int, int] = (256, 384)
    cache_hw: tuple[int, int] = (384, 576)
    aux_lambda: float = 0.7
    seed: int = 0
    threads: int = 2
    val_every: int = 2
    max_minutes: float | None = None
    cache_dir: Path | None = None
    augment: pdata.AugmentConfig = field(default_factory=pdata.AugmentConfig)

    def __post_init__(self) -> None:
        if self.arch not in REGISTRY:
            raise ConfigError("arch", f"unknown {self.arch!r}; known: {', '.join(REGISTRY)}")
        if self.sdd is None and not self.sim:
            raise ConfigError("data", "give --sdd and/or --sim")
        if self.sdd is not None and (self.train_ids is None or self.val_ids is None):
            raise ConfigError("train_ids", "SDD training needs train and val ID lists")
        for name in ("epochs", "batch_size", "threads", "val_every"):
            if getattr(self, name) < 1:
                raise ConfigError(name, "must be >= 1")
        if not 0.0 <= self.aux_lambda <= 1.0:
            raise ConfigError("aux_lambda", "must be in [0, 1]")
        # A NaN or infinite step size turns every weight NaN on the first update.
        if not (math.isfinite(self.lr) and self.lr > 0.0):
            raise ConfigError("lr", f"must be finite and > 0, got {self.lr}")
        if not (math.isfinite(self.weight_decay) and self.weight_decay >= 0.0):
            raise ConfigError("weight_decay", f"must be finite and >= 0, got {self.weight_decay}")

    def as_json(self) -> dict[str, Any]:
        out: dict[str, Any] = json.loads(json.dumps(asdict(self), default=str))
        return out


@dataclass(frozen=True)
class EpochResult:
    epoch: int
    loss: float
    seconds: float
    val_miou: float | None


def _sim_split(root: Path) -> tuple[tuple[str, ...], tuple[str, ...]]:
    """Every tenth simulated frame is held out for validation."""
    ids = pdata.list_ids(root)
    if len(ids) < 10:
        raise ConfigError("sim", f"{root}: needs at least 10 frames, has {len(ids)}")
    return tuple(i for k, i in enumerate(ids) if k % 10 != 9), tuple(
        i for k, i in enumerate(ids) if k % 10 == 9
    )


def load_data(config: TrainConfig) -> tuple[pdata.Split, pdata.Split]:
    train_parts, val_parts = [], []
    if config.sdd is not None:
        assert config.train_ids is not None and config.val_ids is not None
        train_parts.append(
            pdata.load_split(
                config.sdd, pdata.read_ids(config.train_ids), config.cache_hw, config.cache_dir
            )
        )
        val_parts.append(
            pdata.load_split(
                config.sdd, pdata.read_ids(config.val_ids), config.input_hw, config.cache_dir
            )
        )
    for root in config.sim:
        train_ids, val_ids = _sim_split(root)
        train_parts.append(pdata.load_split(root, train_ids, config.cache_hw, config.cache_dir))
        if config.sdd is None:
            val_parts.append(pdata.load_split(root, val_ids, config.input_hw, config.cache_dir))
    return pdata.concat(train_parts), pdata.concat(val_parts)


def camera_of_data(config: TrainConfig) -> tuple[dict[str, Any], float | None]:
    """Each simulated folder's camera (from its ``dataset.json``; None where it has
    none) and the one mount tilt, degrees, they share (None: SDD data, a folder
    without metadata, or folders at different tilts)."""
    cameras: dict[str, Any] = {}
    for root in config.sim:
        meta = pdata.sim_metadata(root)
        cameras[root.name] = None if meta is None else meta.get("camera")
    tilts = {None if cam is None else cam.get("mount_pitch_deg") for cam in cameras.values()}
    tilt = tilts.pop() if len(tilts) == 1 and config.sdd is None else None
    return cameras, None if tilt is None else float(tilt)


def evaluate_split(model: torch.nn.Module, split: pdata.Split, batch_size: int = 4) -> np.ndarray:
    """Confusion matrix of ``model`` on a split, at the split's own size."""
    model.eval()
    cm = np.zeros((NUM_CLASSES, NUM_CLASSES), np.int64)
    with torch.inference_mode():
        for start in range(0, len(split.ids), batch_size):
            x = torch.from_numpy(pdata.normalise(split.images[start : start + batch_size]))
            pred = model(x).argmax(1).numpy()
            cm += confusion(split.labels[start : start + batch_size], pred)
    return cm


def cost_groups() -> dict[str, frozenset[int]]:
    """The groups the cost map cares about: the paper's unreliable classes."""
    return {"unreliable": DEFAULT_UNRELIABLE}


def _progress(epoch: int, epochs: int, step: int, steps: int, loss: float, rate_s: float) -> None:
    if not sys.stderr.isatty():
        return
    done = int(30 * step / steps)
    sys.stderr.write(
        f"\repoch {epoch + 1}/{epochs} [{'#' * done}{'.' * (30 - done)}] {step}/{steps} "
        f"loss={loss:.3f} {rate_s:.2f} s/it"
    )
    sys.stderr.flush()


def _save_atomic(obj: Any, path: Path) -> None:
    tmp = path.with_suffix(path.suffix + ".tmp")
    torch.save(obj, tmp)
    tmp.replace(path)


def train(
    config: TrainConfig, log: Callable[[str], None] = print, command: str | None = None
) -> dict[str, Any]:
    """Train (or resume) and return the metadata written to ``out/model.json``.

    ``command``: how this run was started, recorded in the metadata (None: not known).
    """
    torch.set_num_threads(config.threads)
    config.out.mkdir(parents=True, exist_ok=True)
    train_split, val_split = load_data(config)
    weights = torch.from_numpy(pdata.class_weights(pdata.class_frequencies(train_split.labels)))
    torch.manual_seed(config.seed)
    model = build(config.arch, NUM_CLASSES)
    optimiser = torch.optim.AdamW(
        model.parameters(), lr=config.lr, weight_decay=config.weight_decay
    )
    steps_per_epoch = len(train_split.ids) // config.batch_size
    if steps_per_epoch == 0:
        raise ConfigError("batch_size", f"larger than the {len(train_split.ids)} training images")
    total_steps = steps_per_epoch * config.epochs
    checkpoint_path = config.out / "checkpoint.pt"
    state: dict[str, Any] = {"epoch": 0, "best_miou": -1.0, "history": [], "wall_s": 0.0}
    if checkpoint_path.exists():
        saved = torch.load(checkpoint_path, map_location="cpu", weights_only=False)
        if saved["config"]["arch"] != config.arch:
            raise ConfigError(
                "out", f"{config.out} holds a {saved['config']['arch']} run, not {config.arch}"
            )
        model.load_state_dict(saved["model"])
        optimiser.load_state_dict(saved["optimiser"])
        state = saved["state"]
        log(
            f"resuming {config.arch} at epoch {state['epoch']} (best mIoU {state['best_miou']:.4f})"
        )
    started = time.monotonic()
    for epoch in range(state["epoch"], config.epochs):
        if (
            config.max_minutes is not None
            and (time.monotonic() - started) / 60 > config.max_minutes
        ):
            log(f"stopping after {config.max_minutes} min; run again to resume at epoch {epoch}")
            break
        model.train()
        torch.manual_seed(config.seed * 100_003 + epoch)
        rng = np.random.default_rng([config.seed, epoch])
        t0 = time.monotonic()
        losses = []
        for step, (x_np, y_np) in enumerate(
            pdata.batches(train_split, config.batch_size, config.input_hw, rng, config.augment)
        ):
            global_step = epoch * steps_per_epoch + step
            lr = config.lr * (1.0 - global_step / total_steps) ** 0.9
            for group in optimiser.param_groups:
                group["lr"] = lr
            x, y = torch.from_numpy(x_np), torch.from_numpy(y_np)
            out = model(x)
            if isinstance(out, tuple):
                loss = combined_loss(
                    segmentation_loss(out[0], y, weights),
                    segmentation_loss(out[1], y, weights),
                    config.aux_lambda,
                )
            else:
                loss = segmentation_loss(out, y, weights)
            optimiser.zero_grad(set_to_none=True)
            loss.backward()  # type: ignore[no-untyped-call]
            optimiser.step()
            losses.append(float(loss.detach()))
            if not math.isfinite(losses[-1]):
                raise RuntimeError(f"loss became {losses[-1]} at epoch {epoch + 1} step {step}")
            _progress(
                epoch,
                config.epochs,
                step + 1,
                steps_per_epoch,
                float(np.mean(losses)),
                (time.monotonic() - t0) / (step + 1),
            )
        seconds = time.monotonic() - t0
        val_miou = None
        if (epoch + 1) % config.val_every == 0 or epoch + 1 == config.epochs:
            val_miou = scores(evaluate_split(model, val_split), cost_groups()).miou
            if val_miou > state["best_miou"]:
                state["best_miou"] = val_miou
                state["best_epoch"] = epoch + 1
                _save_atomic(
                    {
                        "arch": config.arch,
                        "num_classes": NUM_CLASSES,
                        "input_hw": list(config.input_hw),
                        "state_dict": model.state_dict(),
                    },
                    config.out / "model.pt",
                )
        result = EpochResult(epoch + 1, float(np.mean(losses)), seconds, val_miou)
        state["history"].append(asdict(result))
        state["epoch"] = epoch + 1
        state["wall_s"] += seconds
        _save_atomic(
            {
                "config": config.as_json(),
                "model": model.state_dict(),
                "optimiser": optimiser.state_dict(),
                "state": state,
            },
            checkpoint_path,
        )
        if sys.stderr.isatty():
            sys.stderr.write("\n")
        val_text = "" if val_miou is None else f" val_mIoU={val_miou:.4f}"
        log(f"epoch {epoch + 1}/{config.epochs} loss={result.loss:.4f} {seconds:.0f}s{val_text}")
    best_path = config.out / "model.pt"
    if best_path.exists():
        best = torch.load(best_path, map_location="cpu", weights_only=True)
        model.load_state_dict(best["state_dict"])
        best_cm = evaluate_split(model, val_split)
        best_scores = scores(best_cm, cost_groups())
        confusion_png(best_cm, str(config.out / "confusion.png"))
        per_class = {
            NAMES[c]: round(float(v), 4) for c, v in enumerate(best_scores.iou) if np.isfinite(v)
        }
        group_iou = {k: round(v, 4) for k, v in best_scores.group_iou.items()}
    else:
        per_class, group_iou = {}, {}
    data = ([f"SDD ({config.sdd.name})"] if config.sdd else []) + [
        f"sim ({p.name})" for p in config.sim
    ]
    split = (
        f"train {config.train_ids.name}, val {config.val_ids.name}"
        if config.sdd and config.train_ids and config.val_ids
        else "simulated: every tenth frame held out for validation"
    )
    cameras, tilt = camera_of_data(config)
    meta = {
        "arch": config.arch,
        "data": data,
        "split": split,
        "camera_mount_pitch_deg": tilt,
        "data_cameras": cameras,
        "command": command,
        "val_per_class_iou": per_class,
        "val_group_iou": group_iou,
        "description": REGISTRY[config.arch].description,
        "config": config.as_json(),
        "train_images": len(train_split.ids),
        "val_images": len(val_split.ids),
        "epochs_done": state["epoch"],
        "best_epoch": state.get("best_epoch"),
        "val_miou_at_input_size": state["best_miou"],
        "train_wall_s": round(state["wall_s"], 1),
        "parameters": sum(p.numel() for p in model.parameters()),
        "history": state["history"],
        "torch": torch.__version__,
    }
    (config.out / "model.json").write_text(json.dumps(meta, indent=2) + "\n")
    return meta
