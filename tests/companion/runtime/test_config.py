"""AppConfig / FailsafeConfig / CameraConfig: defaults, from_mapping, load, units."""

from __future__ import annotations

import dataclasses
import math
from pathlib import Path
from typing import Any

import pytest

from companion.errors import ConfigError
from companion.runtime.config import (
    WEIGHTS_DIR,
    AppConfig,
    CameraConfig,
    FailsafeConfig,
)

# ------------------------------------------------------------------ defaults


def test_failsafe_defaults() -> None:
    fs = FailsafeConfig()
    assert fs.command_ttl_s == 0.3
    assert fs.hold_after_s == 2.0
    assert fs.camera_zero_after_s == 1.0
    assert fs.camera_end_after_s == 10.0
    assert fs.link_wait_s == 30.0
    assert fs.low_battery_pct == 20.0
    assert fs.no_admissible_hold_s == 5.0


def test_app_defaults() -> None:
    cfg = AppConfig()
    assert cfg.setpoint_rate_hz == 20.0
    assert cfg.planner_rate_hz == 10.0
    assert cfg.segmentation_weights == WEIGHTS_DIR / "canh-sdd.onnx"
    assert cfg.segmentation_backend == "onnx"
    assert cfg.segmentation_threads == 2
    assert cfg.gate == "learned"
    assert cfg.gate_weights == WEIGHTS_DIR / "gate.json"
    assert cfg.map_resolution_m == 1.0
    assert cfg.map_margin_m == 15.0
    assert cfg.altitude_gain_per_s == 0.8
    assert cfg.max_climb_m_s == 1.5
    assert cfg.costmap_interval_s == 1.0
    assert cfg.failsafe == FailsafeConfig()
    assert cfg.camera == CameraConfig()
    assert (WEIGHTS_DIR / "gate.json").exists()


def test_defaults_are_not_shared_between_instances() -> None:
    a, b = AppConfig(), AppConfig()
    assert a.failsafe == b.failsafe
    assert dataclasses.replace(a, failsafe=FailsafeConfig(command_ttl_s=0.5)).failsafe != b.failsafe


def test_empty_mapping_gives_the_defaults() -> None:
    assert AppConfig.from_mapping({}) == AppConfig()


# ------------------------------------------------------------------ from_mapping


def test_from_mapping_sets_values_and_nested_sections() -> None:
    cfg = AppConfig.from_mapping(
        {
            "planner_rate_hz": 5,  # an int where a float is expected is fine
            "gate": "always",
            "segmentation_threads": 1,
            "segmentation_weights": "/tmp/x.onnx",
            "failsafe": {"command_ttl_s": 0.5, "hold_after_s": 3},
            "camera": {"hfov_deg": 90, "width_px": 320},
        }
    )
    assert cfg.planner_rate_hz == 5.0 and isinstance(cfg.planner_rate_hz, float)
    assert cfg.gate == "always"
    assert cfg.segmentation_threads == 1
    assert cfg.segmentation_weights == Path("/tmp/x.onnx")
    assert cfg.failsafe.command_ttl_s == 0.5
    assert cfg.failsafe.hold_after_s == 3.0
    assert cfg.failsafe.camera_zero_after_s == 1.0  # untouched: default
    assert cfg.camera.hfov_deg == 90.0
    assert cfg.camera.width_px == 320
    assert cfg.camera.height_px == 480


@pytest.mark.parametrize(
    ("data", "field"),
    [
        ({"setpoint_rate": 20.0}, "config.setpoint_rate"),
        ({"failsafe": {"comand_ttl_s": 0.5}}, "config.failsafe.comand_ttl_s"),
        ({"camera": {"hfov": 70.0}}, "config.camera.hfov"),
        ({"gate": "always", "zzz": 1, "aaa": 2}, "config.aaa"),  # the first, sorted
    ],
)
def test_unknown_keys_are_refused_with_their_path(data: dict[str, Any], field: str) -> None:
    with pytest.raises(ConfigError) as info:
        AppConfig.from_mapping(data)
    assert info.value.field == field
    assert "unknown" in info.value.reason


def test_the_where_prefix_names_the_file() -> None:
    with pytest.raises(ConfigError) as info:
        AppConfig.from_mapping({"failsafe": {"comand_ttl_s": 0.5}}, where="app.yaml")
    assert info.value.field == "app.yaml.failsafe.comand_ttl_s"


@pytest.mark.parametrize(
    ("data", "field", "expected"),
    [
        ({"setpoint_rate_hz": "20"}, "config.setpoint_rate_hz", "float"),
        ({"setpoint_rate_hz": True}, "config.setpoint_rate_hz", "float"),
        ({"segmentation_threads": 2.0}, "config.segmentation_threads", "int"),
        ({"segmentation_threads": "2"}, "config.segmentation_threads", "int"),
        ({"gate": 1}, "config.gate", "str"),
        ({"failsafe": {"command_ttl_s": "0.3"}}, "config.failsafe.command_ttl_s", "float"),
        ({"failsafe": {"command_ttl_s": None}}, "config.failsafe.command_ttl_s", "float"),
        ({"camera": {"width_px": 640.0}}, "config.camera.width_px", "int"),
    ],
)
def test_wrong_types_are_refused(data: dict[str, Any], field: str, expected: str) -> None:
    with pytest.raises(ConfigError) as info:
        AppConfig.from_mapping(data)
    assert info.value.field == field
    assert f"expected {expected}" in info.value.reason


@pytest.mark.parametrize("data", [[1, 2], "text", 3, None])
def test_a_document_that_is_not_a_mapping_is_refused(data: Any) -> None:
    with pytest.raises(ConfigError) as info:
        AppConfig.from_mapping(data)
    assert info.value.field == "config"


def test_a_section_that_is_not_a_mapping_is_refused() -> None:
    with pytest.raises(ConfigError) as info:
        AppConfig.from_mapping({"failsafe": [0.3]})
    assert info.value.field == "config.failsafe"


@pytest.mark.parametrize(
    ("data", "field"),
    [
        ({"gate": "sometimes"}, "gate"),
        ({"segmentation_backend": "tflite"}, "segmentation_backend"),
        ({"setpoint_rate_hz": 4.0}, "setpoint_rate_hz"),
        ({"segmentation_threads": 0}, "segmentation_threads"),
        ({"planner_rate_hz": 0}, "planner_rate_hz"),
        ({"map_margin_m": -1.0}, "map_margin_m"),
        ({"failsafe": {"link_wait_s": -1.0}}, "link_wait_s"),
        ({"failsafe": {"command_ttl_s": math.inf}}, "command_ttl_s"),
        ({"failsafe": {"low_battery_pct": 100.0}}, "low_battery_pct"),
    ],
)
def test_out_of_range_values_name_their_field(data: dict[str, Any], field: str) -> None:
    with pytest.raises(ConfigError) as info:
        AppConfig.from_mapping(data)
    assert info.value.field.endswith("." + field)


# ------------------------------------------------------------------ failsafe rules


@pytest.mark.parametrize(("ttl_s", "hold_s"), [(0.3, 0.3), (0.5, 0.4), (2.0, 1.0)])
def test_hold_after_must_exceed_the_command_ttl(ttl_s: float, hold_s: float) -> None:
    with pytest.raises(ConfigError) as info:
        FailsafeConfig(command_ttl_s=ttl_s, hold_after_s=hold_s)
    assert info.value.field == "failsafe.hold_after_s"
    with pytest.raises(ConfigError) as info:
        AppConfig.from_mapping({"failsafe": {"command_ttl_s": ttl_s, "hold_after_s": hold_s}})
    assert info.value.field.endswith("hold_after_s")


def test_hold_after_just_above_the_ttl_is_accepted() -> None:
    fs = FailsafeConfig(command_ttl_s=0.3, hold_after_s=0.31)
    assert fs.hold_after_s > fs.command_ttl_s


def test_camera_end_must_exceed_camera_zero() -> None:
    with pytest.raises(ConfigError) as info:
        FailsafeConfig(camera_zero_after_s=2.0, camera_end_after_s=2.0)
    assert info.value.field == "failsafe.camera_end_after_s"


def test_configs_are_frozen() -> None:
    cfg = AppConfig()
    with pytest.raises(dataclasses.FrozenInstanceError):
        cfg.gate = "always"  # type: ignore[misc]


# ------------------------------------------------------------------ load


def test_load_reads_a_yaml_file(tmp_path: Path) -> None:
    path = tmp_path / "app.yaml"
    path.write_text(
        "setpoint_rate_hz: 25\n"
        "gate: always\n"
        "failsafe:\n"
        "  command_ttl_s: 0.4\n"
        "  camera_zero_after_s: 1.5\n"
        "camera:\n"
        "  hfov_deg: 60\n"
        "  mount_pitch_deg: 10\n",
        encoding="utf-8",
    )
    cfg = AppConfig.load(path)
    assert cfg.setpoint_rate_hz == 25.0
    assert cfg.gate == "always"
    assert cfg.failsafe.command_ttl_s == 0.4
    assert cfg.failsafe.camera_zero_after_s == 1.5
    assert cfg.failsafe.hold_after_s == 2.0
    assert cfg.camera.model().hfov_rad == pytest.approx(math.radians(60.0))
    assert cfg.camera.model().mount_pitch_rad == pytest.approx(math.radians(10.0))


def test_load_of_an_empty_file_gives_the_defaults(tmp_path: Path) -> None:
    path = tmp_path / "empty.yaml"
    path.write_text("", encoding="utf-8")
    assert AppConfig.load(path) == AppConfig()


def test_load_names_the_file_in_errors(tmp_path: Path) -> None:
    path = tmp_path / "app.yaml"
    path.write_text("failsafe:\n  comand_ttl_s: 0.5\n", encoding="utf-8")
    with pytest.raises(ConfigError) as info:
        AppConfig.load(path)
    assert info.value.field == "app.yaml.failsafe.comand_ttl_s"


def test_load_of_a_missing_or_broken_file(tmp_path: Path) -> None:
    missing = tmp_path / "nope.yaml"
    with pytest.raises(ConfigError) as info:
        AppConfig.load(missing)
    assert info.value.field == str(missing)
    broken = tmp_path / "broken.yaml"
    broken.write_text("gate: [always\n", encoding="utf-8")
    with pytest.raises(ConfigError) as info:
        AppConfig.load(broken)
    assert info.value.field == str(broken)
    assert "cannot be read" in info.value.reason


# ------------------------------------------------------------------ camera units


def test_camera_model_converts_degrees_to_radians_once() -> None:
    cam = CameraConfig(width_px=320, height_px=240, hfov_deg=90.0, mount_pitch_deg=30.0)
    model = cam.model()
    assert model.width_px == 320 and model.height_px == 240
    assert model.hfov_rad == pytest.approx(math.pi / 2)
    assert model.mount_pitch_rad == pytest.approx(math.pi / 6)
    # 90 degrees HFOV: fx is half the width (tan 45 = 1); a double conversion would not be
    assert model.fx_px == pytest.approx(160.0)
    # calling it again converts the same degrees again, not the radians
    assert cam.model() == model
    assert cam.hfov_deg == 90.0


def test_default_camera_model_is_70_degrees() -> None:
    model = AppConfig().camera.model()
    assert model.hfov_rad == pytest.approx(math.radians(70.0))
    assert model.mount_pitch_rad == pytest.approx(math.radians(40.0))  # tilted forward


def test_camera_model_refuses_a_bad_field_of_view() -> None:
    with pytest.raises(ConfigError):
        CameraConfig(hfov_deg=175.0).model()
