"""What a scenario does to a running :class:`~simtools.faults.rig.MockRig`.

Each function returns an :data:`~simtools.faults.rig.Action`; an action returns at
once (what must go on later, such as a broker that comes back, is spawned beside
the flight).
"""

from __future__ import annotations

import asyncio
import signal

from pymavlink.dialects.v20 import ardupilotmega as mavlink

from simtools.faults.camera import CameraMode
from simtools.faults.rig import Action, MockRig

HEARTBEAT_ID = 0
# systemd/companion.service: Restart=on-failure, RestartSec=3.
RESTART_SEC_S = 3.0


def cut_link(duration_s: float) -> Action:
    async def act(rig: MockRig) -> None:
        rig.relay.cut(duration_s)

    return act


def drop_heartbeats(duration_s: float) -> Action:
    async def act(rig: MockRig) -> None:
        rig.relay.drop(frozenset({HEARTBEAT_ID}), duration_s)

    return act


def pilot_mode(main_mode: int, sub_mode: int = 0) -> Action:
    """A ground station on the same link (system 255) switches the PX4 vehicle to
    ``main_mode``/``sub_mode`` with DO_SET_MODE, as a pilot taking over does."""

    async def act(rig: MockRig) -> None:
        mav = mavlink.MAVLink(None, srcSystem=255, srcComponent=190)
        msg = mavlink.MAVLink_command_long_message(
            1,
            1,
            mavlink.MAV_CMD_DO_SET_MODE,
            0,
            float(mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED),
            float(main_mode),
            float(sub_mode),
            0,
            0,
            0,
            0,
        )
        rig.relay.send_to_vehicle(bytes(msg.pack(mav)))

    return act


def send_signal(sig: signal.Signals) -> Action:
    async def act(rig: MockRig) -> None:
        rig.signal_companion(sig)

    return act


def crash_and_restart(sig: signal.Signals = signal.SIGKILL) -> Action:
    """What systemd does with Restart=on-failure: the process dies; RestartSec later
    the same command line starts again, against the same (armed, flying) vehicle."""

    async def act(rig: MockRig) -> None:
        rig.signal_companion(sig)
        await rig.companions[-1].wait()
        await asyncio.sleep(RESTART_SEC_S)
        await rig.start_companion()
        rig.notes["restarted"] = "yes"

    return act


def camera_mode(mode: CameraMode) -> Action:
    async def act(rig: MockRig) -> None:
        assert rig.camera is not None
        rig.camera.set_mode(mode)

    return act


def camera_restart(down_s: float) -> Action:
    async def act(rig: MockRig) -> None:
        camera = rig.camera
        assert camera is not None
        rig.spawn(asyncio.to_thread(camera.restart, down_s), "camera-restart")

    return act


def camera_dead() -> Action:
    async def act(rig: MockRig) -> None:
        assert rig.camera is not None
        await asyncio.to_thread(rig.camera.kill)

    return act


def broker_down(back_after_s: float | None) -> Action:
    """SIGKILL the broker; start it again on the same port after ``back_after_s``
    (None: never)."""

    async def act(rig: MockRig) -> None:
        broker = rig.broker
        assert broker is not None
        await asyncio.to_thread(broker.kill)
        if back_after_s is None:
            return

        async def back() -> None:
            await asyncio.sleep(back_after_s)
            await asyncio.to_thread(broker.start)
            rig.notes["broker_back"] = "yes"

        rig.spawn(back(), "broker-back")

    return act


__all__ = [
    "RESTART_SEC_S",
    "broker_down",
    "camera_dead",
    "camera_mode",
    "camera_restart",
    "crash_and_restart",
    "cut_link",
    "drop_heartbeats",
    "pilot_mode",
    "send_signal",
]
