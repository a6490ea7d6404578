"""Mission control without a broker: a mission that is starting (handed to the
missions task, being placed: up to 10 s for a global-frame one) cannot be started
twice, and an abort in that window keeps it from flying."""

from __future__ import annotations

from companion.mqtt.control import MissionControl
from companion.mqtt.messages import CommandRequest

MISSION = b"""
name: control-test
id: m-1
altitude_m: 15
cruise_m_s: 4
goal: [20, 0]
goal_tolerance_m: 3
geofence: {polygon: [[-50, -50], [-50, 50], [50, 50], [50, -50]], max_altitude_m: 40}
"""


async def loaded_control() -> MissionControl:
    control = MissionControl()
    ack = await control.upload(MISSION)
    assert ack.accepted, ack
    return control


async def test_a_second_start_is_refused_while_the_first_is_queued_or_placed() -> None:
    control = await loaded_control()
    first = control.command(CommandRequest("start", "m-1"))
    assert first.accepted, first
    queued = control.command(CommandRequest("start", "m-1"))
    assert not queued.accepted and "already starting" in queued.reason
    start = await control.next_start()  # the missions task places it now
    placing = control.command(CommandRequest("start", "m-1"))
    assert not placing.accepted and "already starting" in placing.reason, placing
    assert not control.command(CommandRequest("pause")).accepted
    assert control.placed() is None  # no abort meanwhile: it flies
    assert start.loaded.mission_id == "m-1"


async def test_an_abort_while_placing_keeps_the_mission_from_flying() -> None:
    control = await loaded_control()
    assert control.command(CommandRequest("start")).accepted
    await control.next_start()
    wrong = control.command(CommandRequest("abort", "other"))
    assert not wrong.accepted
    abort = control.command(CommandRequest("abort", "m-1"))
    assert abort.accepted and "will not be flown" in abort.reason, abort
    reason = control.placed()
    assert reason is not None and "abort" in reason
    control.ended(airborne=False)
    # Back to a clean state: the next start is taken again.
    assert control.command(CommandRequest("start")).accepted


async def test_an_abort_before_the_hand_over_drops_the_start() -> None:
    control = await loaded_control()
    assert control.command(CommandRequest("start")).accepted
    assert control.command(CommandRequest("abort")).accepted
    # Nothing queued any more: the missions task would keep waiting.
    assert control.command(CommandRequest("start")).accepted
