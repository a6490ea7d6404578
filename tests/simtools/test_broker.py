"""The real mosquitto broker of :mod:`simtools.broker`, configured from the shipped
``systemd/mosquitto/`` files, with real aiomqtt clients (MQTT 5) on its own port."""

from __future__ import annotations

import asyncio
import re
import secrets
import socket
from collections.abc import AsyncIterator
from pathlib import Path

import aiomqtt
import pytest
from aiomqtt import ProtocolVersion
from paho.mqtt.reasoncodes import ReasonCode

from companion.errors import ConfigError
from simtools.broker import REPO_CONF, BrokerError, Mosquitto, _find, render_acl, render_config

pytestmark = pytest.mark.integration

UPLOAD = "companion/uav1/mission/upload"
VEHICLE_WRITES = ("telemetry", "status", "mission/ack", "command/ack", "events", "reply/op-1")
# Reason codes (MQTT 5, CONNACK): mosquitto 2.0.11 answers a bad password with 135;
# later 2.0 releases with 134.
NOT_AUTHORIZED = 135
BAD_USER_OR_PASSWORD = 134


def client(
    broker: Mosquitto,
    user: str | None = None,
    password: str | None = None,
    *,
    tls: bool | None = None,
    timeout_s: float = 3.0,
) -> aiomqtt.Client:
    use_tls = broker.tls if tls is None else tls
    return aiomqtt.Client(
        broker.host,
        broker.port,
        username=user,
        password=password,
        protocol=ProtocolVersion.V5,
        tls_context=broker.client_tls_context() if use_tls else None,
        timeout=timeout_s,
    )


async def collect(c: aiomqtt.Client, until: bytes, timeout_s: float) -> list[tuple[str, bytes]]:
    """Messages received up to and including the one whose payload is ``until``."""
    got: list[tuple[str, bytes]] = []
    async with asyncio.timeout(timeout_s):
        async for m in c.messages:
            assert isinstance(m.payload, bytes)
            got.append((m.topic.value, m.payload))
            if m.payload == until:
                return got
    raise AssertionError("unreachable")


async def nothing_within(c: aiomqtt.Client, timeout_s: float) -> list[tuple[str, bytes]]:
    """What arrives within ``timeout_s`` (the caller expects nothing)."""
    got: list[tuple[str, bytes]] = []
    try:
        async with asyncio.timeout(timeout_s):
            async for m in c.messages:
                assert isinstance(m.payload, bytes)
                got.append((m.topic.value, m.payload))
    except TimeoutError:
        pass
    return got


# ---- the plain broker (demo, bridge tests) ------------------------------------------


async def test_plain_broker_round_trip_kill_restart_on_the_same_port(tmp_path: Path) -> None:
    broker = Mosquitto(tmp_path / "mq")
    assert broker.url == f"mqtt://127.0.0.1:{broker.port}" and broker.ca_path is None
    async with broker:
        port = broker.port
        async with client(broker) as sub, client(broker) as pub:
            await sub.subscribe("companion/any/telemetry", qos=1)
            await pub.publish("companion/any/telemetry", b"one", qos=1)
            assert await collect(sub, b"one", 2.0) == [("companion/any/telemetry", b"one")]
            await pub.publish("companion/any/status", b"online", qos=1, retain=True)

            broker.kill()  # mid-flight: the clients see their connection drop
            assert not broker.running
            with pytest.raises(aiomqtt.MqttError):
                await pub.publish("companion/any/telemetry", b"lost", qos=1, timeout=1.0)

        await asyncio.to_thread(broker.start)
        assert broker.port == port and broker.running
        async with client(broker) as c:
            await c.publish("companion/any/status", b"online", qos=1, retain=True)
        # A clean stop saves the retained status (persistence in workdir).
        await asyncio.to_thread(broker.stop)
        with pytest.raises(OSError):
            socket.create_connection((broker.host, port), timeout=0.5).close()
        await asyncio.to_thread(broker.start)
        async with client(broker) as c:
            await c.subscribe("companion/any/status", qos=1)
            assert await collect(c, b"online", 2.0) == [("companion/any/status", b"online")]
    assert not broker.running
    # Every client was anonymous, and the shipped packet limit held.
    conf = (tmp_path / "mq" / "conf.d" / "companion.conf").read_text()
    assert "allow_anonymous true" in conf and "max_packet_size 1048576" in conf


def test_sync_context_manager_and_start_failure_names_the_reason(tmp_path: Path) -> None:
    with Mosquitto(tmp_path / "a") as first:
        assert first.running
        # Same port, already taken by the first: mosquitto's own error comes back.
        second = Mosquitto(tmp_path / "b", port=first.port)
        with pytest.raises(BrokerError, match="in use"):
            second.start()
        assert not second.running
    assert not first.running


# ---- TLS, users and the shipped ACL -------------------------------------------------


@pytest.fixture
async def secure(tmp_path: Path) -> AsyncIterator[tuple[Mosquitto, dict[str, str]]]:
    users = {u: secrets.token_hex(8) for u in ("uav1", "uav1-gcs", "uav2", "uav2-gcs")}
    async with Mosquitto(tmp_path / "mq", tls=True, users=users) as broker:
        yield broker, users


async def test_tls_operator_upload_reaches_its_vehicle_and_back(
    secure: tuple[Mosquitto, dict[str, str]],
) -> None:
    broker, pw = secure
    assert broker.url == f"mqtts://127.0.0.1:{broker.port}"
    assert broker.ca_path is not None and broker.ca_path.is_file()
    async with (
        client(broker, "uav1", pw["uav1"]) as vehicle,
        client(broker, "uav1-gcs", pw["uav1-gcs"]) as operator,
    ):
        await vehicle.subscribe(UPLOAD, qos=1)
        await vehicle.subscribe("companion/uav1/command", qos=1)
        await operator.subscribe("companion/uav1/#", qos=1)
        await operator.publish(UPLOAD, b"mission-yaml", qos=1)
        await operator.publish("companion/uav1/command", b"hold", qos=1)
        got = await collect(vehicle, b"hold", 2.0)
        assert got == [(UPLOAD, b"mission-yaml"), ("companion/uav1/command", b"hold")]
        # The operator reads everything of its vehicle: the vehicle's own topics.
        seen = await collect(operator, b"hold", 2.0)  # its own upload and command too
        for sub in VEHICLE_WRITES:
            await vehicle.publish(f"companion/uav1/{sub}", sub.encode(), qos=1)
        seen += await collect(operator, VEHICLE_WRITES[-1].encode(), 2.0)
        assert [t for t, _ in seen] == [UPLOAD, "companion/uav1/command"] + [
            f"companion/uav1/{s}" for s in VEHICLE_WRITES
        ]


async def test_wrong_password_and_anonymous_are_refused_at_connect(
    secure: tuple[Mosquitto, dict[str, str]],
) -> None:
    broker, pw = secure
    with pytest.raises(aiomqtt.MqttCodeError) as wrong:
        async with client(broker, "uav1-gcs", pw["uav1-gcs"] + "x"):
            pass
    assert isinstance(wrong.value.rc, ReasonCode)
    assert wrong.value.rc.value in (NOT_AUTHORIZED, BAD_USER_OR_PASSWORD), wrong.value
    with pytest.raises(aiomqtt.MqttCodeError) as anonymous:
        async with client(broker):
            pass
    assert isinstance(anonymous.value.rc, ReasonCode)
    assert anonymous.value.rc.value in (NOT_AUTHORIZED, BAD_USER_OR_PASSWORD), anonymous.value
    assert broker.log_text().count("disconnected, not authorised") == 2
    async with client(broker, "uav1-gcs", pw["uav1-gcs"]):
        pass  # the right password, same broker: accepted


async def test_other_vehicles_users_cannot_reach_this_vehicle(
    secure: tuple[Mosquitto, dict[str, str]],
) -> None:
    broker, pw = secure
    async with (
        client(broker, "uav1", pw["uav1"]) as vehicle,
        client(broker, "uav1-gcs", pw["uav1-gcs"]) as operator,
        client(broker, "uav2", pw["uav2"]) as other_vehicle,
        client(broker, "uav2-gcs", pw["uav2-gcs"]) as other_operator,
    ):
        await vehicle.subscribe("companion/uav1/#", qos=1)  # delivery is what the ACL filters
        await other_operator.subscribe("companion/uav1/#", qos=1)
        await other_vehicle.subscribe("companion/uav1/#", qos=1)
        await operator.subscribe("companion/uav1/#", qos=1)
        # Each awaited (PUBACK) before the control message, so the broker has
        # handled them first: were they let through, they would arrive first.
        for intruder in (other_operator, other_vehicle):
            await intruder.publish(UPLOAD, b"intruder-upload", qos=1)
            await intruder.publish("companion/uav1/command", b"intruder-command", qos=1)
            await intruder.publish("companion/uav1/status", b"intruder-status", qos=1)
        # The vehicle may not forge operator traffic, the operator not vehicle traffic.
        await vehicle.publish("companion/uav1/command", b"self-command", qos=1)
        await operator.publish("companion/uav1/telemetry", b"forged-telemetry", qos=1)
        await operator.publish(UPLOAD, b"control", qos=1)
        assert await collect(vehicle, b"control", 2.0) == [(UPLOAD, b"control")]
        await vehicle.publish("companion/uav1/telemetry", b"vehicle-telemetry", qos=1)
        assert await collect(operator, b"vehicle-telemetry", 2.0) == [
            (UPLOAD, b"control"),
            ("companion/uav1/telemetry", b"vehicle-telemetry"),
        ]
        # The other vehicle's users read nothing of uav1, though they subscribed.
        assert await nothing_within(other_operator, 0.3) == []
        assert await nothing_within(other_vehicle, 0.05) == []


async def test_plain_tcp_to_the_tls_port_fails(secure: tuple[Mosquitto, dict[str, str]]) -> None:
    broker, pw = secure
    with pytest.raises(aiomqtt.MqttError):
        async with client(broker, "uav1", pw["uav1"], tls=False, timeout_s=1.0):
            pass
    assert "New client connected" not in broker.log_text()
    async with client(broker, "uav1", pw["uav1"]):  # the same user over TLS
        pass
    assert "New client connected" in broker.log_text()


async def test_ten_megabyte_publish_is_refused_by_the_broker(
    secure: tuple[Mosquitto, dict[str, str]],
) -> None:
    broker, pw = secure
    async with client(broker, "uav1", pw["uav1"]) as vehicle:
        await vehicle.subscribe(UPLOAD, qos=1)
        big = b"m" * 10_000_000
        # paho does not enforce the broker's advertised limit: the broker cuts the
        # publisher off, which the publish sees as a lost connection or no answer.
        with pytest.raises(aiomqtt.MqttError):
            async with client(broker, "uav1-gcs", pw["uav1-gcs"]) as operator:
                await operator.publish(UPLOAD, big, qos=1, timeout=1.0)
                await operator.publish(UPLOAD, b"same-connection", qos=1, timeout=1.0)
        assert "disconnected due to oversize packet" in broker.log_text()
        async with client(broker, "uav1-gcs", pw["uav1-gcs"]) as operator:
            await operator.publish(UPLOAD, b"x" * 1000, qos=1)  # a small one passes
            await operator.publish(UPLOAD, b"control", qos=1)
        got = await collect(vehicle, b"control", 2.0)
        assert [len(p) for _, p in got] == [1000, len(b"control")]


async def test_an_added_vehicle_from_render_acl(tmp_path: Path) -> None:
    """Adding a vehicle as the README says (a copied operator block, two users)."""
    acl = tmp_path / "acl"
    acl.write_text(render_acl(["bravo"]))
    users = {u: secrets.token_hex(8) for u in ("bravo", "bravo-gcs", "uav1-gcs")}
    async with Mosquitto(tmp_path / "mq", tls=True, users=users, acl=acl) as broker:
        topic = "companion/bravo/mission/upload"
        async with (
            client(broker, "bravo", users["bravo"]) as vehicle,
            client(broker, "uav1-gcs", users["uav1-gcs"]) as stranger,
            client(broker, "bravo-gcs", users["bravo-gcs"]) as operator,
        ):
            await vehicle.subscribe(topic, qos=1)
            await stranger.publish(topic, b"stranger", qos=1)  # uav1-gcs: no block here
            await operator.publish(topic, b"control", qos=1)
            assert await collect(vehicle, b"control", 2.0) == [(topic, b"control")]


# ---- the rendering itself (no broker) -----------------------------------------------


def test_render_config_replaces_every_path_and_keeps_the_rest() -> None:
    text = REPO_CONF.read_text()
    files = (Path("/w/ca.pem"), Path("/w/server.pem"), Path("/w/server.key"))
    out = render_config(
        text, port=1234, tls_files=files, password_file=Path("/w/pw"), acl_file=Path("/w/acl")
    )
    assert "/etc/mosquitto" not in re.sub(r"(?m)^#.*$", "", out)
    assert re.search(r"(?m)^listener 1234 127\.0\.0\.1$", out)
    assert re.search(r"(?m)^allow_anonymous false$", out)
    plain = render_config(text, port=1, tls_files=None, password_file=None, acl_file=None)
    assert not re.search(
        r"(?m)^(cafile|certfile|keyfile|tls_version|password_file|acl_file)", plain
    )
    for kept in ("persistence true", "max_packet_size 1048576"):
        assert re.search(rf"(?m)^{kept}$", out) and re.search(rf"(?m)^{kept}$", plain)
    with pytest.raises(ConfigError, match="acl_file"):
        render_config(
            re.sub(r"(?m)^acl_file.*$", "", text),
            port=1,
            tls_files=None,
            password_file=None,
            acl_file=None,
        )


def test_render_acl_and_bad_ids() -> None:
    out = render_acl(["alpha", "uav10"])
    assert "user alpha-gcs\ntopic write companion/alpha/mission/upload" in out
    assert "topic read companion/uav10/#" in out and "companion/uav1/" not in out
    assert "pattern read companion/%u/mission/upload" in out
    for bad in ("", "a/b", "x-gcs", "a b"):
        with pytest.raises(ConfigError, match="vehicle_id"):
            render_acl([bad])


def test_missing_tool_names_setup_sh() -> None:
    with pytest.raises(BrokerError, match=r"scripts/setup\.sh"):
        _find("mosquitto-definitely-not-installed")


# ---- the demo's broker --------------------------------------------------------------


async def test_demo_starts_a_local_broker_unless_given_one() -> None:
    from simtools.demo import demo_broker

    async with demo_broker(None) as (url, broker):
        assert broker is not None and broker.running and url == broker.url
        assert url.startswith("mqtt://127.0.0.1:")
        workdir = broker.workdir
        async with client(broker) as c:  # anonymous, as the plain broker allows
            await c.subscribe("companion/demo/status", qos=1)
            await c.publish("companion/demo/status", b"online", qos=1)
            assert await collect(c, b"online", 2.0) == [("companion/demo/status", b"online")]
    assert not broker.running and not workdir.exists()
    async with demo_broker("mqtts://broker.example:8883") as (url, none):
        assert (url, none) == ("mqtts://broker.example:8883", None)
