"""The operator's side of missions over MQTT: ``mission upload|start|...|status``.

Every request goes out with an MQTT5 ResponseTopic ``companion/<id>/reply/<uuid>``
and CorrelationData, and the answer is the message on that topic with the same
correlation. Exit codes: 0 accepted (``upload --start``: the start acked too),
1 refused, 2 the mission file is invalid (checked here before anything is
sent), 3 no answer within ``--timeout-s`` (or the broker unreachable).

Credentials: ``--username``; the password from ``COMPANION_MQTT_PASSWORD`` or
``--password-file`` (never on the command line); ``--ca FILE`` for mqtts://.

``mission watch`` is :mod:`companion.mqtt.watch`; the ``mission`` command itself
(these, ``watch``, ``validate`` and ``schema``) is :mod:`companion.mqtt.operator_cli`.
aiomqtt and paho are imported when a command runs, so that ``mission validate``
starts without them.
"""

from __future__ import annotations

import argparse
import asyncio
import json
import os
import sys
import uuid
from collections.abc import AsyncIterator
from contextlib import asynccontextmanager
from pathlib import Path
from typing import Any

from companion.mqtt.messages import COMMANDS, Topics
from mission.document import read_mission_document
from mission.model import MissionRejected, parse_mission_payload

EXIT_OK, EXIT_REFUSED, EXIT_INVALID, EXIT_TIMEOUT = 0, 1, 2, 3
DEFAULT_BROKER = "mqtt://127.0.0.1:1883"


def _password(args: argparse.Namespace) -> str | None:
    if args.password_file is not None:
        return Path(args.password_file).read_text(encoding="utf-8").strip()
    return os.environ.get("COMPANION_MQTT_PASSWORD") or None


@asynccontextmanager
async def connect(args: argparse.Namespace) -> AsyncIterator[Any]:
    """An aiomqtt client for the connection options of ``args`` (MQTT v5)."""
    import aiomqtt

    from companion.mqtt.bridge import client_options
    from companion.runtime.config import MqttConfig

    config = MqttConfig(
        broker_url=args.broker,
        vehicle_id=args.vehicle,
        username=args.username or os.environ.get("COMPANION_MQTT_USERNAME") or None,
        password=_password(args),
        ca_file=args.ca,
    )
    async with aiomqtt.Client(
        identifier=f"operator-{uuid.uuid4().hex[:12]}",
        **client_options(config),  # type: ignore[arg-type]
    ) as client:
        yield client


async def request(client: Any, topic: str, body: bytes, timeout_s: float) -> dict[str, Any]:
    """Publish ``body`` with a response topic and correlation data; the answer's JSON.
    TimeoutError when none comes within ``timeout_s``."""
    from paho.mqtt.packettypes import PacketTypes
    from paho.mqtt.properties import Properties

    vehicle_id = topic.split("/")[1]
    token = uuid.uuid4().hex
    reply = Topics(vehicle_id).reply(token)
    correlation = token.encode()
    await client.subscribe(reply, qos=1)
    props = Properties(PacketTypes.PUBLISH)  # type: ignore[no-untyped-call]
    props.ResponseTopic = reply
    props.CorrelationData = correlation
    await client.publish(topic, body, qos=1, properties=props)
    async with asyncio.timeout(timeout_s):
        async for message in client.messages:
            got = getattr(message.properties, "CorrelationData", None)
            if str(message.topic) == reply and got == correlation:
                answer: dict[str, Any] = json.loads(message.payload)
                return answer
    raise TimeoutError  # the iterator ended: the connection closed


def _print(answer: dict[str, Any]) -> None:
    print(json.dumps(answer, sort_keys=True), flush=True)


async def _upload(args: argparse.Namespace) -> int:
    try:
        payload = await asyncio.to_thread(Path(args.file).read_bytes)
    except OSError as exc:
        print(f"mission: {args.file}: {exc}", file=sys.stderr)
        return EXIT_INVALID
    try:
        # The file's own bytes through the strict reader first: what the vehicle
        # would refuse (a duplicate key, an alias, a bad field) stops here.
        mission = parse_mission_payload(payload)
        if args.replace:
            # replace: true set in the document the same strict reader returns (no
            # loose YAML re-read on this machine), sent as JSON and checked again.
            data = read_mission_document(payload)
            data["replace"] = True
            payload = json.dumps(data, allow_nan=False).encode()
            mission = parse_mission_payload(payload)
    except MissionRejected as exc:
        for error in exc.errors:
            print(f"mission: {args.file}: INVALID: {error.path}: {error.reason}", file=sys.stderr)
        return EXIT_INVALID
    except ValueError as exc:  # a non-finite number that the checks let through
        print(f"mission: {args.file}: INVALID: not sendable as JSON: {exc}", file=sys.stderr)
        return EXIT_INVALID
    topics = Topics(args.vehicle)
    async with connect(args) as mqtt:
        ack = await request(mqtt, topics.upload, payload, args.timeout_s)
        _print(ack)
        if not ack.get("accepted"):
            return EXIT_REFUSED
        if not args.start:
            return EXIT_OK
        body = json.dumps({"command": "start", "mission_id": str(mission.mission_id)}).encode()
        started = await request(mqtt, topics.command, body, args.timeout_s)
        _print(started)
        return EXIT_OK if started.get("accepted") else EXIT_REFUSED


async def _command(args: argparse.Namespace) -> int:
    body: dict[str, Any] = {"command": args.command, "id": uuid.uuid4().hex[:8]}
    if args.mission_id is not None:
        body["mission_id"] = args.mission_id
    async with connect(args) as mqtt:
        ack = await request(
            mqtt, Topics(args.vehicle).command, json.dumps(body).encode(), args.timeout_s
        )
    _print(ack)
    return EXIT_OK if ack.get("accepted") else EXIT_REFUSED


async def _status(args: argparse.Namespace) -> int:
    topic = Topics(args.vehicle).status
    async with connect(args) as mqtt:
        await mqtt.subscribe(topic, qos=1)
        async with asyncio.timeout(args.timeout_s):
            async for message in mqtt.messages:
                if str(message.topic) == topic:
                    _print(json.loads(message.payload))
                    return EXIT_OK
    return EXIT_TIMEOUT


def run_handler(handler: Any) -> Any:
    """``handler(args)`` run to its exit code; a timeout or a broker error is exit 3."""

    def run(args: argparse.Namespace) -> int:
        import aiomqtt

        try:
            return int(asyncio.run(handler(args)))
        except TimeoutError:
            print(
                f"mission: no answer within {args.timeout_s:.0f} s (is the vehicle online? "
                "the broker may also have refused the publish: check this user's ACL)",
                file=sys.stderr,
            )
            return EXIT_TIMEOUT
        except aiomqtt.MqttError as exc:
            print(f"mission: broker {args.broker}: {exc}", file=sys.stderr)
            return EXIT_TIMEOUT
        except KeyboardInterrupt:
            return EXIT_OK

    return run


def add_connection_options(parser: argparse.ArgumentParser) -> None:
    """The broker, vehicle, credentials and --timeout-s options of every command."""
    parser.add_argument("--vehicle", required=True, help="the vehicle id (companion/<id>/...)")
    parser.add_argument(
        "--broker",
        default=os.environ.get("COMPANION_MQTT_BROKER", DEFAULT_BROKER),
        help=f"mqtt://HOST[:PORT] or mqtts://... (default $COMPANION_MQTT_BROKER or "
        f"{DEFAULT_BROKER})",
    )
    parser.add_argument("--username", default=None)
    parser.add_argument(
        "--password-file",
        type=Path,
        default=None,
        help="a file holding the password (else $COMPANION_MQTT_PASSWORD)",
    )
    parser.add_argument("--ca", type=Path, default=None, help="CA certificate (mqtts)")
    parser.add_argument("--timeout-s", type=float, default=10.0, help="wait for an answer")


def add_operator_commands(sub: Any) -> None:
    """Register ``upload``, the commands and ``status``; each sets ``handler``."""
    upload = sub.add_parser("upload", help="validate, upload over MQTT and wait for the ack")
    upload.add_argument("file", type=Path)
    upload.add_argument("--start", action="store_true", help="then start it")
    upload.add_argument("--replace", action="store_true", help="replace a flying mission")
    add_connection_options(upload)
    upload.set_defaults(handler=run_handler(_upload))
    for name in COMMANDS:
        command = sub.add_parser(name, help=f"send {name} and wait for its ack")
        command.add_argument("--mission-id", default=None, help="checked by the vehicle")
        add_connection_options(command)
        command.set_defaults(handler=run_handler(_command), command=name)
    status = sub.add_parser("status", help="print the vehicle's retained status")
    add_connection_options(status)
    status.set_defaults(handler=run_handler(_status))


__all__ = [
    "DEFAULT_BROKER",
    "EXIT_INVALID",
    "EXIT_OK",
    "EXIT_REFUSED",
    "EXIT_TIMEOUT",
    "add_connection_options",
    "add_operator_commands",
    "connect",
    "request",
    "run_handler",
]
