"""The application's settings: defaults for every failsafe, loadable from YAML.

``companion run --config FILE`` reads a YAML mapping whose keys are the fields
of :class:`AppConfig` (nested ``failsafe:`` and ``camera:`` mappings for the
other two classes). Unknown keys are errors: a typo must not silently fall
back to a default. Every error names the field and the reason.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Literal

import yaml

from companion.core.camera_model import CameraModel
from companion.errors import ConfigError

WEIGHTS_DIR = Path(__file__).resolve().parent.parent / "data" / "weights"


def _positive(owner: object, *names: str) -> None:
    prefix = type(owner).__name__.removesuffix("Config").lower() or "config"
    for name in names:
        value = getattr(owner, name)
        if not (isinstance(value, int | float) and math.isfinite(value) and value > 0):
            raise ConfigError(f"{prefix}.{name}", f"must be a finite number > 0, got {value!r}")


@dataclass(frozen=True)
class FailsafeConfig:
    """What the companion does when something stops; every time in seconds.

    Attributes:
        command_ttl_s: a planner command older than this is replaced by zero velocity.
        hold_after_s: with no fresh planner command for this long: HOLD (PX4) /
            BRAKE then LOITER (ArduPilot), and the mission aborts.
        camera_zero_after_s: no new camera frame for this long: zero velocity.
        camera_end_after_s: no new frame for this long: the mission's end action.
        link_wait_s: after a MAVLink loss, how long to wait for the link to come
            back before giving up (the autopilot's own GCS/offboard-loss failsafe
            acts meanwhile); once back, the vehicle is told to hold.
        low_battery_pct: at or below this remaining charge: return to launch.
        no_admissible_hold_s: no admissible trajectory for this long: hold and report.
    """

    command_ttl_s: float = 0.3
    hold_after_s: float = 2.0
    camera_zero_after_s: float = 1.0
    camera_end_after_s: float = 10.0
    link_wait_s: float = 30.0
    low_battery_pct: float = 20.0
    no_admissible_hold_s: float = 5.0

    def __post_init__(self) -> None:
        _positive(
            self,
            "command_ttl_s",
            "hold_after_s",
            "camera_zero_after_s",
            "camera_end_after_s",
            "link_wait_s",
            "no_admissible_hold_s",
        )
        if self.hold_after_s <= self.command_ttl_s:
            raise ConfigError("failsafe.hold_after_s", "must be longer than command_ttl_s")
        if self.camera_end_after_s <= self.camera_zero_after_s:
            raise ConfigError(
                "failsafe.camera_end_after_s", "must be longer than camera_zero_after_s"
            )
        if not 0.0 <= self.low_battery_pct < 100.0:
            raise ConfigError("failsafe.low_battery_pct", "must be in [0, 100)")


_CAMERA = CameraModel()  # the one default camera (the mock renders the same one)


@dataclass(frozen=True)
class CameraConfig:
    """The camera's intrinsics and mount; angles in degrees here (converted once, below)."""

    width_px: int = _CAMERA.width_px
    height_px: int = _CAMERA.height_px
    hfov_deg: float = math.degrees(_CAMERA.hfov_rad)
    mount_pitch_deg: float = math.degrees(_CAMERA.mount_pitch_rad)

    def model(self) -> CameraModel:
        """The geometry in radians (the one boundary where degrees become radians)."""
        return CameraModel(
            self.width_px,
            self.height_px,
            math.radians(self.hfov_deg),
            math.radians(self.mount_pitch_deg),
        )


@dataclass(frozen=True)
class AppConfig:
    """Settings of ``companion run``.

    Attributes:
        setpoint_rate_hz: velocity setpoints sent to the autopilot.
        planner_rate_hz: planning cycles.
        segmentation_weights: the network; with backend ``onnx`` the ``.onnx``
            file beside a ``.pt`` is used.
        segmentation_backend: ``onnx`` (the runtime) or ``torch`` (needs torch).
        segmentation_threads: intra-op threads of the back end.
        gate: ``learned`` (the keyframe gate) or ``always`` (segment every frame).
        gate_weights: the gate's JSON weights.
        map_resolution_m: cost-map cell size.
        map_margin_m: the map covers the mission's fence (or its targets) plus this.
        altitude_gain_per_s: vertical speed per metre of altitude error.
        max_climb_m_s: cap on that vertical speed.
        costmap_interval_s: how often a cost-map snapshot goes to the flight log.
    """

    setpoint_rate_hz: float = 20.0
    planner_rate_hz: float = 10.0
    segmentation_weights: Path = WEIGHTS_DIR / "canh-sdd.onnx"
    segmentation_backend: Literal["onnx", "torch"] = "onnx"
    segmentation_threads: int = 2
    gate: Literal["learned", "always"] = "learned"
    gate_weights: Path = WEIGHTS_DIR / "gate.json"
    map_resolution_m: float = 1.0
    map_margin_m: float = 15.0
    altitude_gain_per_s: float = 0.8
    max_climb_m_s: float = 1.5
    costmap_interval_s: float = 1.0
    failsafe: FailsafeConfig = field(default_factory=FailsafeConfig)
    camera: CameraConfig = field(default_factory=CameraConfig)

    def __post_init__(self) -> None:
        _positive(
            self,
            "setpoint_rate_hz",
            "planner_rate_hz",
            "map_resolution_m",
            "altitude_gain_per_s",
            "max_climb_m_s",
            "costmap_interval_s",
        )
        if self.map_margin_m < 0:
            raise ConfigError("app.map_margin_m", "must be >= 0")
        if self.segmentation_backend not in ("onnx", "torch"):
            raise ConfigError("app.segmentation_backend", "must be onnx or torch")
        if self.gate not in ("learned", "always"):
            raise ConfigError("app.gate", "must be learned or always")
        if self.segmentation_threads < 1:
            raise ConfigError("app.segmentation_threads", "must be >= 1")
        if self.setpoint_rate_hz < 5.0:
            # PX4 leaves OFFBOARD when setpoints come slower than 2 Hz; keep a margin.
            raise ConfigError("app.setpoint_rate_hz", "must be >= 5 Hz")

    @classmethod
    def from_mapping(cls, data: Any, where: str = "config") -> AppConfig:
        """Build from a parsed YAML mapping; ConfigError names the field at fault."""
        built: AppConfig = _build(cls, data, where)
        return built

    @classmethod
    def load(cls, path: Path) -> AppConfig:
        try:
            data = yaml.safe_load(path.read_text(encoding="utf-8"))
        except (OSError, UnicodeDecodeError, yaml.YAMLError) as exc:
            raise ConfigError(str(path), f"cannot be read: {exc}") from exc
        return cls.from_mapping(data or {}, where=path.name)


_NESTED: dict[str, type] = {"failsafe": FailsafeConfig, "camera": CameraConfig}


def _build(cls: type[Any], data: Any, where: str) -> Any:
    if not isinstance(data, dict):
        raise ConfigError(where, "must be a mapping")
    fields = {f.name: f for f in dataclasses.fields(cls)}
    unknown = sorted(set(data) - set(fields))
    if unknown:
        raise ConfigError(f"{where}.{unknown[0]}", "unknown key")
    kwargs: dict[str, Any] = {}
    for name, value in data.items():
        if name in _NESTED:
            kwargs[name] = _build(_NESTED[name], value, f"{where}.{name}")
        elif name in ("segmentation_weights", "gate_weights"):
            kwargs[name] = Path(str(value))
        else:
            default = getattr(cls(), name)
            if (
                isinstance(default, float)
                and isinstance(value, int)
                and not isinstance(value, bool)
            ):
                value = float(value)
            if type(value) is not type(default):
                raise ConfigError(
                    f"{where}.{name}",
                    f"expected {type(default).__name__}, got {type(value).__name__}",
                )
            kwargs[name] = value
    return cls(**kwargs)
