"""The ``mqtt`` section of the application settings and ``companion run``'s broker options."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import pytest

from companion.errors import ConfigError
from companion.runtime.config import AppConfig, MqttConfig


def test_a_broker_url_gives_host_port_and_tls() -> None:
    assert MqttConfig("mqtt://10.0.0.2", "uav1").endpoint() == ("10.0.0.2", 1883, False)
    assert MqttConfig("mqtts://b.local:9000", "uav1").endpoint() == ("b.local", 9000, True)


@pytest.mark.parametrize(
    ("kwargs", "field", "reason"),
    [
        ({"broker_url": "http://x:1", "vehicle_id": "a"}, "mqtt.broker_url", "expected mqtt://"),
        ({"broker_url": "mqtt://x:99999", "vehicle_id": "a"}, "mqtt.broker_url", "bad port"),
        ({"broker_url": "mqtt://x"}, "mqtt.vehicle_id", "required with a broker"),
        ({"vehicle_id": "a/b"}, "mqtt.vehicle_id", "letters, digits"),
        ({"vehicle_id": "+"}, "mqtt.vehicle_id", "letters, digits"),
        ({"telemetry_rate_hz": 1.0}, "mqtt.telemetry_rate_hz", ">= 2 Hz"),
        ({"reconnect_min_s": 2.0, "reconnect_max_s": 1.0}, "mqtt.reconnect_max_s", ">="),
    ],
)
def test_bad_mqtt_settings_name_the_field(
    kwargs: dict[str, object], field: str, reason: str
) -> None:
    with pytest.raises(ConfigError) as err:
        MqttConfig(**kwargs)  # type: ignore[arg-type]
    assert err.value.field == field and reason in err.value.reason


def test_credentials_come_from_the_environment_over_the_file(tmp_path: Path) -> None:
    path = tmp_path / "config.yaml"
    path.write_text(
        "mqtt:\n  broker_url: mqtts://b:8883\n  vehicle_id: uav1\n  username: file-user\n"
        f"  password: file-pass\n  ca_file: {tmp_path / 'ca.pem'}\n"
    )
    mqtt = AppConfig.load(path).mqtt
    assert (mqtt.username, mqtt.password, mqtt.ca_file) == (
        "file-user",
        "file-pass",
        tmp_path / "ca.pem",
    )
    env = {"COMPANION_MQTT_USERNAME": "env-user", "COMPANION_MQTT_PASSWORD": "env-pass"}
    assert (mqtt.with_environment(env).username, mqtt.with_environment(env).password) == (
        "env-user",
        "env-pass",
    )
    assert mqtt.with_environment({}) == mqtt


def test_the_mqtt_section_rejects_unknown_keys_and_wrong_types(tmp_path: Path) -> None:
    path = tmp_path / "config.yaml"
    path.write_text("mqtt:\n  broker: mqtt://b\n")
    with pytest.raises(ConfigError) as err:
        AppConfig.load(path)
    assert err.value.field == "config.yaml.mqtt.broker" and err.value.reason == "unknown key"
    path.write_text("mqtt:\n  vehicle_id: 7\n")
    with pytest.raises(ConfigError) as err:
        AppConfig.load(path)
    assert err.value.field == "config.yaml.mqtt.vehicle_id"


def run_cli(*args: str) -> subprocess.CompletedProcess[str]:
    return subprocess.run(
        [sys.executable, "-m", "companion", "run", "--connect", "udpin://127.0.0.1:9", *args],
        capture_output=True,
        text=True,
        timeout=60,
    )


def test_run_needs_a_mission_or_a_broker_and_a_good_broker_url() -> None:
    done = run_cli("--camera", "0")
    assert done.returncode == 2 and "--mission is required without --broker" in done.stderr
    done = run_cli("--camera", "0", "--broker", "tcp://x:1", "--vehicle-id", "a")
    assert done.returncode == 1 and "mqtt.broker_url" in done.stderr, done.stderr
    done = run_cli("--camera", "0", "--broker", "mqtt://127.0.0.1:1")
    assert done.returncode == 1 and "mqtt.vehicle_id" in done.stderr, done.stderr
