"""Training: a short run lowers the loss, resumes from its checkpoint, and is scored."""

from __future__ import annotations

import dataclasses
import json
import math
from pathlib import Path

import pytest

from companion.core.camera_model import CameraModel
from companion.errors import ConfigError
from companion.perception.train import TrainConfig, camera_of_data, train
from sitl_mock.dataset import DatasetConfig, write_dataset

BAXALL = Path(__file__).resolve().parents[3] / "sitl_mock" / "worlds" / "baxall"


@pytest.fixture(scope="module")
def sim_data(tmp_path_factory: pytest.TempPathFactory) -> Path:
    out = tmp_path_factory.mktemp("sim")
    camera = CameraModel(96, 64, mount_pitch_rad=math.radians(TILT_DEG))
    write_dataset(BAXALL, out, DatasetConfig(frames=20, seed=2, camera=camera))
    return out


TILT_DEG = 25.0


def config(sim: Path, out: Path, epochs: int) -> TrainConfig:
    return TrainConfig(
        arch="canh",
        out=out,
        sim=(sim,),
        epochs=epochs,
        batch_size=6,
        lr=5e-3,
        input_hw=(64, 96),
        cache_hw=(64, 96),
        val_every=1,
        threads=1,
        cache_dir=out / "cache",
    )


@pytest.mark.slow
def test_short_run_lowers_the_loss_and_resumes(sim_data: Path, tmp_path: Path) -> None:
    logs: list[str] = []
    first = train(config(sim_data, tmp_path / "run", 2), logs.append)
    assert first["epochs_done"] == 2
    meta = train(config(sim_data, tmp_path / "run", 6), logs.append)
    assert any(line.startswith("resuming canh at epoch 2") for line in logs)
    losses = [h["loss"] for h in meta["history"]]
    assert len(losses) == 6
    assert losses[-1] < 0.8 * losses[0], losses
    saved = json.loads((tmp_path / "run" / "model.json").read_text())
    assert saved["best_epoch"] is not None and 0.0 < saved["val_miou_at_input_size"] <= 1.0
    assert (tmp_path / "run" / "model.pt").exists()
    assert (tmp_path / "run" / "confusion.png").exists()
    assert saved["split"].startswith("simulated") and saved["val_per_class_iou"]
    # The tilt the data was rendered at travels into the weights' metadata.
    assert saved["camera_mount_pitch_deg"] == TILT_DEG
    assert saved["data_cameras"][sim_data.name]["mount_pitch_deg"] == TILT_DEG


def _tiny(out: Path, tilt_deg: float) -> Path:
    camera = CameraModel(32, 24, mount_pitch_rad=math.radians(tilt_deg))
    write_dataset(BAXALL, out, DatasetConfig(frames=1, camera=camera))
    return out


def test_the_data_cameras_tilt_is_recorded_only_when_all_agree(tmp_path: Path) -> None:
    a, b, c = (_tiny(tmp_path / n, t) for n, t in (("a", 30.0), ("b", 30.0), ("c", 10.0)))
    cfg = TrainConfig(arch="canh", out=tmp_path / "run", sim=(a, b))
    cameras, tilt = camera_of_data(cfg)
    assert tilt == 30.0 and set(cameras) == {"a", "b"}
    assert camera_of_data(dataclasses.replace(cfg, sim=(a, c)))[1] is None
    (b / "dataset.json").unlink()  # rendered before the metadata existed: not known
    cameras, tilt = camera_of_data(cfg)
    assert tilt is None and cameras["b"] is None


def test_config_errors_name_the_field(tmp_path: Path) -> None:
    good = TrainConfig(arch="canh", out=tmp_path, sim=(tmp_path,))
    with pytest.raises(ValueError, match="arch"):
        dataclasses.replace(good, arch="resnet-1000")
    with pytest.raises(ValueError, match="epochs"):
        dataclasses.replace(good, epochs=0)
    with pytest.raises(ValueError, match="data"):
        TrainConfig(arch="canh", out=tmp_path)


@pytest.mark.parametrize(
    ("name", "value"),
    [
        ("lr", 0.0),
        ("lr", -1e-3),
        ("lr", float("nan")),
        ("lr", float("inf")),
        ("weight_decay", -1e-4),
        ("weight_decay", float("nan")),
    ],
)
def test_step_sizes_that_would_wreck_the_weights_are_refused(
    tmp_path: Path, name: str, value: float
) -> None:
    good = TrainConfig(arch="canh", out=tmp_path, sim=(tmp_path,))
    with pytest.raises(ConfigError) as caught:
        dataclasses.replace(good, **{name: value})
    assert caught.value.field == name
