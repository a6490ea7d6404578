"""The application's settings: defaults for every failsafe, loadable from YAML.

``companion run --config FILE`` reads a YAML mapping whose keys are the fields
of :class:`AppConfig` (nested ``failsafe:`` and ``camera:`` mappings for the
other two classes). Unknown keys are errors: a typo must not silently fall
back to a default. Every error names the field and the reason.
"""

from __future__ import annotations

import dataclasses
import math
import re
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any
from urllib.parse import urlsplit

import yaml

from companion.core.camera_model import CameraModel
from companion.core.choices import (
    GATE_KINDS,
    LINK_LOST_ACTIONS,
    LOW_BATTERY_ACTIONS,
    SEGMENTATION_BACKENDS,
    GateKind,
    LinkLostAction,
    LowBatteryAction,
    SegmentationBackend,
)
from companion.errors import ConfigError

WEIGHTS_DIR = Path(__file__).resolve().parent.parent / "data" / "weights"


def _positive(owner: object, *names: str) -> None:
    prefix = type(owner).__name__.removesuffix("Config").lower() or "config"
    for name in names:
        value = getattr(owner, name)
        if not (isinstance(value, int | float) and math.isfinite(value) and value > 0):
            raise ConfigError(f"{prefix}.{name}", f"must be a finite number > 0, got {value!r}")


START_BATTERY_MARGIN_PCT = 5.0
"""A mission starts only with the battery more than this above ``low_battery_pct``
(the runner's preflight): a level within this of 100 % would refuse every start."""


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
            acts meanwhile); once back, ``link_lost_action``.
        link_lost_action: what the vehicle is told once the link is back within
            ``link_wait_s``: ``hold`` (then the mission is aborted), ``rtl`` or
            ``land``. (While it is away nothing can be commanded: the autopilot's
            own failsafe acts.)
        low_battery_pct: at or below this remaining charge: ``low_battery_action``.
        low_battery_action: ``rtl`` (return to launch) or ``land`` (where it is).
        no_admissible_hold_s: no admissible trajectory for this long: hold and report.
    """

    command_ttl_s: float = 0.3
    hold_after_s: float = 2.0
    camera_zero_after_s: float = 1.0
    camera_end_after_s: float = 10.0
    link_wait_s: float = 30.0
    low_battery_pct: float = 20.0
    no_admissible_hold_s: float = 5.0
    link_lost_action: LinkLostAction = "hold"
    low_battery_action: LowBatteryAction = "rtl"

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
                "failsafe.camera_end_after_s",
                f"must be longer than camera_zero_after_s ({self.camera_zero_after_s:g} s)",
            )
        if not 0.0 <= self.low_battery_pct < 100.0 - START_BATTERY_MARGIN_PCT:
            raise ConfigError(
                "failsafe.low_battery_pct",
                f"must be in [0, {100.0 - START_BATTERY_MARGIN_PCT:g}): a mission starts only "
                f"with the battery more than {START_BATTERY_MARGIN_PCT:g} % above it",
            )
        if self.link_lost_action not in LINK_LOST_ACTIONS:
            raise ConfigError("failsafe.link_lost_action", f"one of {', '.join(LINK_LOST_ACTIONS)}")
        if self.low_battery_action not in LOW_BATTERY_ACTIONS:
            raise ConfigError(
                "failsafe.low_battery_action", f"one of {', '.join(LOW_BATTERY_ACTIONS)}"
            )

    def with_overrides(self, overrides: Mapping[str, float | str]) -> FailsafeConfig:
        """These settings with a mission's over them (``MissionFailsafe.overrides()``:
        field name -> value). ConfigError names the field (``failsafe.<name>``, the
        mission document's own path) when the two together break a rule above, e.g.
        a mission's ``camera_end_after_s`` not longer than this ``camera_zero_after_s``."""
        unknown = sorted(set(overrides) - {f.name for f in dataclasses.fields(self)})
        if unknown:
            raise ConfigError(f"failsafe.{unknown[0]}", "unknown key")
        return dataclasses.replace(self, **overrides)  # type: ignore[arg-type]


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


_MQTT_SCHEMES = {"mqtt": 1883, "mqtts": 8883}


@dataclass(frozen=True)
class MqttConfig:
    """The broker the companion takes missions from and publishes telemetry to.

    Attributes:
        broker_url: ``mqtt://HOST[:PORT]`` or ``mqtts://HOST[:PORT]`` (TLS); None: no
            MQTT (``companion run`` then needs ``--mission``).
        vehicle_id: the ``<id>`` of the topics ``companion/<id>/...``; letters, digits,
            ``-`` and ``_`` only.
        username, password: broker credentials; None connects without. Set them here
            or in ``COMPANION_MQTT_USERNAME`` / ``COMPANION_MQTT_PASSWORD`` (which win),
            never on the command line.
        ca_file: the CA certificate that signed the broker's (mqtts); None uses the
            system's trust store.
        telemetry_rate_hz: telemetry messages per second (at least 2).
        keepalive_s: MQTT keep-alive; the broker publishes the last will (``offline``)
            after 1.5 times this without a packet.
        publish_queue: outgoing messages held while the broker is slow or away; the
            oldest is dropped (and counted) when it is full.
        reconnect_min_s, reconnect_max_s: the reconnect back-off in seconds, doubling
            from the one to the other; the 2 s cap brings telemetry back within about
            2 s of a broker's restart, however long it was away.
    """

    broker_url: str | None = None
    vehicle_id: str | None = None
    username: str | None = None
    password: str | None = None
    ca_file: Path | None = None
    telemetry_rate_hz: float = 4.0
    keepalive_s: int = 10
    publish_queue: int = 256
    reconnect_min_s: float = 0.5
    reconnect_max_s: float = 2.0

    def __post_init__(self) -> None:
        _positive(self, "telemetry_rate_hz", "keepalive_s", "publish_queue", "reconnect_min_s")
        if self.telemetry_rate_hz < 2.0:
            raise ConfigError("mqtt.telemetry_rate_hz", "must be >= 2 Hz")
        if self.reconnect_max_s < self.reconnect_min_s:
            raise ConfigError("mqtt.reconnect_max_s", "must be >= reconnect_min_s")
        if self.broker_url is not None:
            self.endpoint()  # raises on a bad URL
            if self.vehicle_id is None:
                raise ConfigError("mqtt.vehicle_id", "required with a broker")
        if self.vehicle_id is not None and not re.fullmatch(
            r"[A-Za-z0-9_-]{1,64}", self.vehicle_id
        ):
            raise ConfigError(
                "mqtt.vehicle_id", f"{self.vehicle_id!r}: letters, digits, - and _ only (1-64)"
            )

    def endpoint(self) -> tuple[str, int, bool]:
        """(host, port, tls) of ``broker_url``; ConfigError for a URL that is not one."""
        url = urlsplit(self.broker_url or "")
        if url.scheme not in _MQTT_SCHEMES or not url.hostname:
            raise ConfigError(
                "mqtt.broker_url", f"{self.broker_url!r}: expected mqtt://HOST[:PORT] or mqtts://"
            )
        try:
            port = url.port or _MQTT_SCHEMES[url.scheme]
        except ValueError as exc:
            raise ConfigError("mqtt.broker_url", f"bad port: {exc}") from exc
        return url.hostname, port, url.scheme == "mqtts"

    def with_environment(self, env: Mapping[str, str]) -> MqttConfig:
        """Credentials from ``COMPANION_MQTT_USERNAME`` / ``COMPANION_MQTT_PASSWORD``."""
        return dataclasses.replace(
            self,
            username=env.get("COMPANION_MQTT_USERNAME") or self.username,
            password=env.get("COMPANION_MQTT_PASSWORD") or self.password,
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
        mqtt: the broker (missions and telemetry over MQTT); off by default.
    """

    setpoint_rate_hz: float = 20.0
    planner_rate_hz: float = 10.0
    segmentation_weights: Path = WEIGHTS_DIR / "canh-sdd.onnx"
    segmentation_backend: SegmentationBackend = "onnx"
    segmentation_threads: int = 2
    gate: GateKind = "learned"
    gate_weights: Path = WEIGHTS_DIR / "gate.json"
    map_resolution_m: float = 1.0
    map_margin_m: float = 15.0
    altitude_gain_per_s: float = 0.8
    max_climb_m_s: float = 1.5
    costmap_interval_s: float = 1.0
    failsafe: FailsafeConfig = field(default_factory=FailsafeConfig)
    camera: CameraConfig = field(default_factory=CameraConfig)
    mqtt: MqttConfig = field(default_factory=MqttConfig)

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
        if self.segmentation_backend not in SEGMENTATION_BACKENDS:
            raise ConfigError(
                "app.segmentation_backend", f"one of {', '.join(SEGMENTATION_BACKENDS)}"
            )
        if self.gate not in GATE_KINDS:
            raise ConfigError("app.gate", f"one of {', '.join(GATE_KINDS)}")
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


_NESTED: dict[str, type] = {
    "failsafe": FailsafeConfig,
    "camera": CameraConfig,
    "mqtt": MqttConfig,
}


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
        elif name in ("segmentation_weights", "gate_weights", "ca_file"):
            kwargs[name] = None if value is None else Path(str(value))
        elif getattr(cls(), name) is None:  # an optional string (the mqtt section)
            if value is not None and not isinstance(value, str):
                raise ConfigError(
                    f"{where}.{name}", f"expected a string, got {type(value).__name__}"
                )
            kwargs[name] = value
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
