"""Offboard start: the first setpoint, then MAVSDK's own re-sends of it, then the mode."""

from __future__ import annotations

import time
from collections.abc import Awaitable
from typing import Any, cast

from companion.runtime.autopilot import Autopilot, BodyVelocity, Flavour


class _Offboard:
    def __init__(self) -> None:
        self.sent_s: list[float] = []
        self.started_s: float | None = None

    async def set_velocity_body(self, _setpoint: object) -> None:
        self.sent_s.append(time.monotonic())

    async def start(self) -> None:
        self.started_s = time.monotonic()


class _Link:
    def __init__(self) -> None:
        self.offboard = _Offboard()
        self.offboard_started = False

    async def call(self, _what: str, step: Awaitable[Any]) -> Any:
        return await step


async def test_offboard_is_asked_for_after_ten_of_mavsdks_re_sends_of_the_first_setpoint() -> None:
    # MAVSDK re-sends the last setpoint at 20 Hz and gives up about 3 s after the first
    # unless start() follows (../shared/notes/mavlink-facts.md); on a link losing 20 %
    # of its packets one setpoint alone misses PX4 one time in five, ten all but never.
    link = _Link()
    autopilot = Autopilot(cast(Any, link), Flavour.PX4)
    await autopilot.start_offboard(BodyVelocity(0.0, 0.0, 0.0, 0.0))
    started_s = link.offboard.started_s
    assert started_s is not None and len(link.offboard.sent_s) == 1
    assert 10 / 20.0 <= started_s - link.offboard.sent_s[0] < 3.0
    assert autopilot.offboard_active and link.offboard_started
