"""Every place that builds a camera carries the configured mount tilt (issue 21, point 2)."""

from __future__ import annotations

import math
from pathlib import Path
from typing import Any

import pytest

import simtools.evaluation.lockstep as lockstep
from companion.core.camera_model import DEFAULT_MOUNT_PITCH_DEG, CameraModel
from companion.perception.gate import GateWeights
from companion.runtime.config import WEIGHTS_DIR, AppConfig, CameraConfig
from simtools.arducopter_flight import companion_config
from simtools.demo import mock_camera_args
from simtools.evaluation.lockstep import FlightSetup, Models
from simtools.evaluation.suite import load_models
from sitl_mock.cli import build_parser, config_from_args, follow_config_from_args
from tests.worlds import flat_world

TILTED = CameraConfig(mount_pitch_deg=33.0)
BAXALL = Path(__file__).resolve().parents[2] / "sitl_mock" / "worlds" / "baxall"


def test_the_default_tilt_is_the_one_definition_everywhere() -> None:
    assert CameraModel().mount_pitch_rad == pytest.approx(math.radians(DEFAULT_MOUNT_PITCH_DEG))
    assert CameraConfig().mount_pitch_deg == pytest.approx(DEFAULT_MOUNT_PITCH_DEG)
    assert AppConfig().camera.model().mount_pitch_rad == pytest.approx(
        math.radians(DEFAULT_MOUNT_PITCH_DEG)
    )
    # The evaluation flies the app's camera.
    assert load_models().camera == AppConfig().camera.model()


def test_the_mock_renders_the_camera_the_companion_is_set_for() -> None:
    # What the demo and the ArduCopter rig pass to `sitl-mock run` / `sitl-mock camera`.
    extra = list(mock_camera_args(TILTED))
    run = build_parser().parse_args(
        [
            "run",
            "--link",
            "udpout:127.0.0.1:9",
            "--world",
            str(BAXALL),
            "--camera-port",
            "0",
            *extra,
        ]
    )
    served = config_from_args(run).camera
    assert served is not None and served.camera == TILTED.model()
    follow = build_parser().parse_args(
        ["camera", "--world", "w", "--connect", "udpin:127.0.0.1:1", *extra]
    )
    assert follow_config_from_args(follow).camera.camera == TILTED.model()
    # Without the option, both render the default camera's tilt.
    plain = build_parser().parse_args(["camera", "--world", "w", "--connect", "udpin:x:1"])
    assert follow_config_from_args(plain).camera.camera.mount_pitch_rad == pytest.approx(
        math.radians(DEFAULT_MOUNT_PITCH_DEG)
    )
    default_run = config_from_args(
        build_parser().parse_args(
            ["run", "--link", "udpout:127.0.0.1:9", "--world", str(BAXALL), "--camera-port", "0"]
        )
    )
    assert default_run.camera is not None
    assert default_run.camera.camera.mount_pitch_rad == pytest.approx(
        math.radians(DEFAULT_MOUNT_PITCH_DEG)
    )


def test_the_arducopter_rigs_companion_config_carries_the_tilt(tmp_path: Path) -> None:
    path = companion_config(tmp_path / "c.yaml", TILTED)
    assert AppConfig.load(path).camera.model() == TILTED.model()


def test_a_lockstep_flight_renders_and_drifts_with_the_models_camera(
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    seen: list[CameraModel] = []
    real_render, real_drift = lockstep.render, lockstep.mock_drift

    def render(world: Any, pose: Any, camera: CameraModel, *a: Any, **kw: Any) -> Any:
        seen.append(camera)
        return real_render(world, pose, camera, *a, **kw)

    def drift(placement: Any, camera: CameraModel, *a: Any) -> Any:
        seen.append(camera)
        return real_drift(placement, camera, *a)

    monkeypatch.setattr(lockstep, "render", render)

    def no_network(_: Any) -> Any:
        raise AssertionError("oracle flight")

    camera = TILTED.model()
    models = Models(no_network, GateWeights.load(WEIGHTS_DIR / "gate.json"), camera)
    setup = FlightSetup((10.0, 10.0), (40.0, 40.0), segmentation="oracle", max_time_s=1.0)
    lockstep.fly(flat_world(), setup, models, drift)
    assert len(seen) >= 2 and all(c == camera for c in seen)
