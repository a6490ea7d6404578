"""``mission watch``: the vehicle's telemetry and events, one line each, as they come.

Telemetry lines (``companion/<id>/telemetry``) start with the mission's phase;
event lines (``companion/<id>/events``: transitions with their reasons,
failsafes, warnings, notices) start with ``event``. With ``--until-end`` the
watcher follows one mission (``--mission-id``, else the next one seen flying or
starting) and exits when it ends (its last transition; for a watcher begun after
its transitions, its telemetry's ``done`` / ``aborted``), with its outcome as the
exit code:

* 0: it ended ``done``;
* 4: it ended ``aborted`` (a failsafe, an abort, a replacement), or was aborted
  while it was being started;
* 1: the vehicle refused to start it (``not started``: a setting it cannot fly);
* 3: the vehicle went offline while it was followed (its retained status), or
  the broker could not be reached.

Without ``--until-end`` it runs until Ctrl-C or ``--count`` telemetry messages (0).
"""

from __future__ import annotations

import argparse
import json
import sys
from dataclasses import dataclass
from typing import Any

from companion.exit_codes import EXIT_ABORTED
from companion.mqtt.messages import Topics
from companion.mqtt.operator import (
    EXIT_OK,
    EXIT_REFUSED,
    EXIT_TIMEOUT,
    add_connection_options,
    connect,
    run_handler,
)

END_EXIT_CODES = {"done": EXIT_OK, "aborted": EXIT_ABORTED}
"""Exit code by the ``to_state`` of a mission's last transition."""
NOT_FLOWN_EXIT_CODES = {"not_started": EXIT_REFUSED, "not_flown": EXIT_ABORTED}
"""Exit code by an event's ``data.mission_end``: the service's word that a started
mission was never flown (``companion.mqtt.service``)."""


def telemetry_line(t: dict[str, Any]) -> str:
    """One telemetry message as a line (``-`` for a value the vehicle did not give)."""

    def f(value: Any, fmt: str = ".1f") -> str:
        return "-" if value is None else format(value, fmt)

    progress = t.get("progress") or {}
    down = t.get("down_m")
    return (
        f"{t.get('mission_state')} {t.get('mission_id') or '-'} "
        f"ned=({f(t.get('north_m'))}, {f(t.get('east_m'))}) "
        f"alt_m={f(None if down is None else -down)} yaw_deg={f(t.get('yaw_deg'), '.0f')} "
        f"mode={t.get('flight_mode')} armed={t.get('armed')} "
        f"battery_pct={f(t.get('battery_pct'), '.0f')} link={t.get('link')} "
        f"goal_m={f(progress.get('distance_to_goal_m'))} "
        f"targets={progress.get('targets_done')}/{progress.get('targets_total')} "
        f"keyframes_per_s={f(t.get('keyframe_rate_per_s'))} "
        f"cost={f(t.get('cost_under_vehicle'), '.2f')}"
    )


def event_line(e: dict[str, Any]) -> str:
    """One event as a line: ``event SEVERITY KIND MISSION: MESSAGE`` (a transition's
    message is ``from -> to: reason``)."""
    return (
        f"event {e.get('severity')} {e.get('kind')} {e.get('mission_id') or '-'}: "
        f"{e.get('message')}"
    )


@dataclass
class Follower:
    """Which mission ``--until-end`` follows, and whether it has ended.

    ``mission_id``: the followed mission; None until one is seen flying (telemetry
    in a phase other than ``idle``) or named by a transition or a not-flown event.
    ``saw_transition``: one of its transitions came; until then (a watcher started
    after the mission's end) its telemetry's ``done`` / ``aborted`` ends it too.
    """

    mission_id: str | None = None
    saw_transition: bool = False

    def telemetry(self, t: dict[str, Any]) -> int | None:
        """The exit code when ``t`` shows the followed mission ended and no transition
        of it was seen (they passed before this watcher began), else None."""
        state, mission_id = t.get("mission_state"), t.get("mission_id")
        if not isinstance(mission_id, str):
            return None
        if self.mission_id is None and state not in (None, "idle"):
            self.mission_id = mission_id
        if mission_id != self.mission_id or self.saw_transition:
            return None
        return END_EXIT_CODES.get(str(state))

    def event(self, e: dict[str, Any]) -> int | None:
        """The exit code when ``e`` ends the followed mission, else None."""
        mission_id = e.get("mission_id")
        data = e.get("data")
        data = data if isinstance(data, dict) else {}
        transition = e.get("kind") == "transition"
        if not isinstance(mission_id, str) or not (transition or "mission_end" in data):
            return None
        if self.mission_id is None:
            self.mission_id = mission_id
        if mission_id != self.mission_id:
            return None
        if transition:
            self.saw_transition = True
            return END_EXIT_CODES.get(str(data.get("to_state")))
        return NOT_FLOWN_EXIT_CODES.get(str(data.get("mission_end")))


def _object(payload: Any, topic: str) -> dict[str, Any] | None:
    try:
        data = json.loads(payload)
    except (TypeError, UnicodeDecodeError, json.JSONDecodeError, RecursionError):
        data = None
    if not isinstance(data, dict):
        print(f"mission: ignored a message on {topic}: not a JSON object", file=sys.stderr)
        return None
    return data


async def _watch(args: argparse.Namespace) -> int:
    topics = Topics(args.vehicle)
    follower = Follower(args.mission_id)
    seen = 0
    async with connect(args) as mqtt:
        await mqtt.subscribe(topics.events, qos=1)
        await mqtt.subscribe(topics.status, qos=1)
        await mqtt.subscribe(topics.telemetry, qos=0)
        async for message in mqtt.messages:
            topic = str(message.topic)
            data = _object(message.payload, topic)
            if data is None:
                continue
            code: int | None = None
            if topic == topics.telemetry:
                print(telemetry_line(data), flush=True)
                code = follower.telemetry(data)
                seen += 1
            elif topic == topics.events:
                print(event_line(data), flush=True)
                code = follower.event(data)
            elif (
                args.until_end
                and follower.mission_id is not None
                and data.get("state") == "offline"
            ):
                print(
                    f"mission: vehicle {args.vehicle} went offline while mission "
                    f"{follower.mission_id} was followed",
                    file=sys.stderr,
                )
                return EXIT_TIMEOUT
            if args.until_end and code is not None:
                print(f"mission {follower.mission_id} ended: exit {code}", flush=True)
                return code
            if args.count is not None and seen >= args.count:
                break
    return EXIT_OK


def add_watch_command(sub: Any) -> None:
    """Register ``watch``; it sets ``handler``."""
    watch = sub.add_parser(
        "watch", help="one line per telemetry message and per event (transitions, failsafes)"
    )
    watch.add_argument("--count", type=int, default=None, help="stop after N telemetry messages")
    watch.add_argument(
        "--until-end",
        action="store_true",
        help="exit when the followed mission ends: 0 done, 4 aborted, 1 not started, "
        "3 the vehicle went offline",
    )
    watch.add_argument(
        "--mission-id", default=None, help="the mission to follow (default: the next one flying)"
    )
    add_connection_options(watch)
    watch.set_defaults(handler=run_handler(_watch))


__all__ = [
    "END_EXIT_CODES",
    "EXIT_ABORTED",
    "Follower",
    "add_watch_command",
    "event_line",
    "telemetry_line",
]
