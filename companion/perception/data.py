"""Segmentation data: the SDD folder layout, simulated renders, caching and augmentation.

Two layouts are read, both from a local folder the user points at (nothing is
downloaded):

* SDD: ``training_set/low_res_images/NNN.jpg`` and colour-coded
  ``training_set/gt/semantic/low_res_label_images/NNN.png``;
* simulated (``sitl-mock dataset``): ``images/NNN.jpg`` and class-index
  ``labels/NNN.png``.

Decoded, resized splits are cached as ``.npz`` under the cache folder because
decoding the 1500x1000 SDD images is most of an epoch's time on two cores.
"""

from __future__ import annotations

import hashlib
import json
import os
from collections.abc import Iterator, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import cv2
import numpy as np
import numpy.typing as npt

from companion.core.taxonomy import NUM_CLASSES, rgb_to_index
from companion.errors import ConfigError

# ImageNet statistics: the networks are trained from scratch, but these keep inputs near N(0, 1).
MEAN_RGB = np.array([0.485, 0.456, 0.406], dtype=np.float32)
STD_RGB = np.array([0.229, 0.224, 0.225], dtype=np.float32)

SDD_IMAGES = Path("training_set/low_res_images")
SDD_LABELS = Path("training_set/gt/semantic/low_res_label_images")


@dataclass(frozen=True)
class Split:
    """Images (N, H, W, 3) RGB uint8 and labels (N, H, W) class indices uint8."""

    ids: tuple[str, ...]
    images: npt.NDArray[np.uint8]
    labels: npt.NDArray[np.uint8]


def read_ids(path: Path) -> tuple[str, ...]:
    """IDs from a list file, one per line; blank lines and ``#`` comments skipped."""
    try:
        lines = path.read_text().splitlines()
    except OSError as exc:
        raise ConfigError("ids", f"{path}: {exc.strerror}") from exc
    ids = tuple(s for line in lines if (s := line.split("#")[0].strip()))
    if not ids:
        raise ConfigError("ids", f"{path}: no IDs")
    return ids


def layout_of(root: Path) -> str:
    """``"sdd"`` or ``"sim"``; ConfigError if ``root`` is neither."""
    if (root / SDD_IMAGES).is_dir():
        return "sdd"
    if (root / "images").is_dir() and (root / "labels").is_dir():
        return "sim"
    raise ConfigError(
        "data", f"{root}: expected {SDD_IMAGES}/ (SDD) or images/ and labels/ (sitl-mock dataset)"
    )


SIM_METADATA = "dataset.json"
"""What ``sitl-mock dataset`` records beside its frames (world, camera and its tilt, poses)."""


def sim_metadata(root: Path) -> dict[str, Any] | None:
    """The ``dataset.json`` of a ``sitl-mock dataset`` folder; None where it has none
    (SDD, or data rendered before the file was written)."""
    path = root / SIM_METADATA
    if not path.exists():
        return None
    try:
        raw = json.loads(path.read_text())
    except (OSError, ValueError) as exc:
        raise ConfigError("data", f"{path}: {exc}") from exc
    if not isinstance(raw, dict):
        raise ConfigError("data", f"{path}: expected an object")
    return raw


def list_ids(root: Path) -> tuple[str, ...]:
    """Every image ID in a data folder, sorted."""
    folder = root / (SDD_IMAGES if layout_of(root) == "sdd" else Path("images"))
    return tuple(sorted(p.stem for p in folder.glob("*.jpg")))


def pair_paths(root: Path, image_id: str, layout: str) -> tuple[Path, Path]:
    """The image and label files of one ID in a folder of ``layout`` (:func:`layout_of`)."""
    if layout == "sdd":
        return root / SDD_IMAGES / f"{image_id}.jpg", root / SDD_LABELS / f"{image_id}.png"
    return root / "images" / f"{image_id}.jpg", root / "labels" / f"{image_id}.png"


def read_pair(root: Path, image_id: str) -> tuple[npt.NDArray[np.uint8], npt.NDArray[np.uint8]]:
    """One image (H, W, 3 RGB) and its class-index mask (H, W) at full size."""
    layout = layout_of(root)
    image_path, label_path = pair_paths(root, image_id, layout)
    bgr = cv2.imread(str(image_path), cv2.IMREAD_COLOR)
    if bgr is None:
        raise ConfigError("data", f"{image_path}: missing or unreadable")
    if layout == "sdd":
        label_bgr = cv2.imread(str(label_path), cv2.IMREAD_COLOR)
        if label_bgr is None:
            raise ConfigError("data", f"{label_path}: missing or unreadable")
        label = rgb_to_index(np.ascontiguousarray(label_bgr[..., ::-1]))
    else:
        raw = cv2.imread(str(label_path), cv2.IMREAD_GRAYSCALE)
        if raw is None:
            raise ConfigError("data", f"{label_path}: missing or unreadable")
        label = np.where(raw < NUM_CLASSES, raw, 0).astype(np.uint8)
    if label.shape != bgr.shape[:2]:
        raise ConfigError("data", f"{label_path}: size {label.shape} differs from its image")
    return np.ascontiguousarray(bgr[..., ::-1]), label


def default_cache_dir() -> Path:
    base = os.environ.get("XDG_CACHE_HOME") or str(Path.home() / ".cache")
    return Path(base) / "semantic-companion"


def load_split(
    root: Path, ids: Sequence[str], size_hw: tuple[int, int], cache_dir: Path | None = None
) -> Split:
    """Decode and resize (area for images, nearest for labels) every ID.

    The result is cached under ``cache_dir`` (None: :func:`default_cache_dir`),
    keyed by the folder, the IDs, the size, and each file's size and
    modification time, so that replacing an image or a label re-decodes the split.
    """
    height, width = size_hw
    digest = hashlib.sha1(f"{root.resolve()}|{','.join(ids)}|{height}x{width}|v2".encode())
    layout = layout_of(root)
    for image_id in ids:
        for path in pair_paths(root, image_id, layout):
            try:
                st = path.stat()
            except OSError:
                continue  # read_pair names the missing file below
            digest.update(f"|{st.st_size}:{st.st_mtime_ns}".encode())
    key = digest.hexdigest()[:16]
    cache = (cache_dir or default_cache_dir()) / f"split-{key}.npz"
    if cache.exists():
        with np.load(cache) as data:
            return Split(tuple(ids), data["images"], data["labels"])
    images = np.empty((len(ids), height, width, 3), np.uint8)
    labels = np.empty((len(ids), height, width), np.uint8)
    for i, image_id in enumerate(ids):
        image, label = read_pair(root, image_id)
        images[i] = cv2.resize(image, (width, height), interpolation=cv2.INTER_AREA)
        labels[i] = cv2.resize(label, (width, height), interpolation=cv2.INTER_NEAREST)
    cache.parent.mkdir(parents=True, exist_ok=True)
    tmp = cache.with_suffix(".tmp.npz")
    np.savez(tmp, images=images, labels=labels)
    tmp.replace(cache)
    return Split(tuple(ids), images, labels)


def concat(splits: Sequence[Split]) -> Split:
    """Several splits of the same image size as one."""
    return Split(
        tuple(i for s in splits for i in s.ids),
        np.concatenate([s.images for s in splits]),
        np.concatenate([s.labels for s in splits]),
    )


def class_frequencies(labels: npt.NDArray[np.uint8]) -> npt.NDArray[np.float64]:
    """Share of each class among labelled pixels (index 0, unlabeled, gets 0)."""
    counts = np.bincount(labels.reshape(-1), minlength=NUM_CLASSES)[:NUM_CLASSES].astype(np.float64)
    counts[0] = 0.0
    return np.asarray(counts / max(counts.sum(), 1.0), np.float64)


def class_weights(freq: npt.NDArray[np.float64], cap: float = 20.0) -> npt.NDArray[np.float32]:
    """ENet weights 1 / ln(1.02 + f), capped; absent classes and unlabeled get 0."""
    weights = np.where(freq > 0, 1.0 / np.log(1.02 + freq), 0.0)
    return np.minimum(weights, cap).astype(np.float32)


def normalise(images_rgb: npt.NDArray[np.uint8]) -> npt.NDArray[np.float32]:
    """(..., H, W, 3) uint8 RGB -> (..., 3, H, W) float32, ImageNet-normalised."""
    x = (images_rgb.astype(np.float32) / 255.0 - MEAN_RGB) / STD_RGB
    return np.ascontiguousarray(np.moveaxis(x, -1, -3))


@dataclass(frozen=True)
class AugmentConfig:
    """``min_scale``: smallest crop side as a share of the image; jitter as ± fractions."""

    min_scale: float = 0.5
    flip: bool = True
    brightness: float = 0.25
    contrast: float = 0.25
    saturation: float = 0.25


def augment(
    image: npt.NDArray[np.uint8],
    label: npt.NDArray[np.uint8],
    out_hw: tuple[int, int],
    rng: np.random.Generator,
    config: AugmentConfig,
) -> tuple[npt.NDArray[np.uint8], npt.NDArray[np.uint8]]:
    """Random crop (same aspect) resized to ``out_hw``, flips, colour jitter. Inputs untouched."""
    h, w = label.shape
    scale = rng.uniform(config.min_scale, 1.0)
    ch, cw = max(int(h * scale), 8), max(int(w * scale), 8)
    top, left = int(rng.integers(0, h - ch + 1)), int(rng.integers(0, w - cw + 1))
    size = (out_hw[1], out_hw[0])
    img = cv2.resize(image[top : top + ch, left : left + cw], size, interpolation=cv2.INTER_LINEAR)
    lab = cv2.resize(label[top : top + ch, left : left + cw], size, interpolation=cv2.INTER_NEAREST)
    if config.flip and rng.random() < 0.5:
        img, lab = img[:, ::-1], lab[:, ::-1]
    if config.flip and rng.random() < 0.5:
        img, lab = img[::-1], lab[::-1]
    x = img.astype(np.float32)
    x = x * (1.0 + rng.uniform(-config.brightness, config.brightness))
    mean = x.mean()
    x = (x - mean) * (1.0 + rng.uniform(-config.contrast, config.contrast)) + mean
    grey = x.mean(axis=2, keepdims=True)
    x = (x - grey) * (1.0 + rng.uniform(-config.saturation, config.saturation)) + grey
    return np.clip(x, 0, 255).astype(np.uint8), np.ascontiguousarray(lab)


def batches(
    split: Split,
    batch_size: int,
    out_hw: tuple[int, int],
    rng: np.random.Generator,
    config: AugmentConfig,
) -> Iterator[tuple[npt.NDArray[np.float32], npt.NDArray[np.int64]]]:
    """One epoch of shuffled, augmented batches; the last partial batch is dropped."""
    order = rng.permutation(len(split.ids))
    for start in range(0, len(order) - batch_size + 1, batch_size):
        pairs = [
            augment(split.images[i], split.labels[i], out_hw, rng, config)
            for i in order[start : start + batch_size]
        ]
        images = np.stack([p[0] for p in pairs])
        labels = np.stack([p[1] for p in pairs]).astype(np.int64)
        yield normalise(images), labels
