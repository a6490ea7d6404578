"""Mission control: what an upload or a command does to the loaded and flying mission.

One mission may be *loaded* (accepted, waiting for ``start``) and one *flying*
(a :class:`FlightHandle`, the runtime's Application, serving it). Rules:

* an upload is validated in a worker thread before anything changes: the
  document, and then the mission against this vehicle's settings
  (:func:`check_mission`: every rule the start would refuse it by); a refused one
  changes nothing;
* the same mission id and digest as the loaded or flying mission is a
  duplicate: acknowledged ``duplicate: true``, nothing changes;
* while a mission flies, an upload without ``replace: true`` is refused (path
  ``replace``); with it, the flying mission is ended with a hold and the new one
  is flown from the air (``takeover``: offboard again where the vehicle holds,
  no arming, no takeoff). Refused while a landing or a return is under way;
* ``start`` flies the loaded mission; ``abort`` / ``rtl`` / ``land`` / ``pause`` /
  ``resume`` act on the flying one (:meth:`FlightHandle.command`);
* between ``start`` and the first setpoint a mission is *starting* (a global-frame
  one is placed about the EKF origin first, up to 10 s): a second ``start`` is
  refused, ``abort`` is accepted and the mission is then never flown, the other
  commands are refused.
"""

from __future__ import annotations

import asyncio
import logging
from collections.abc import Callable
from dataclasses import dataclass
from typing import Protocol

from companion.errors import ConfigError
from companion.mqtt.messages import (
    CommandAck,
    CommandRequest,
    FieldErrorInfo,
    MissionAck,
)
from companion.runtime.config import AppConfig
from companion.runtime.run_types import Progress
from mission.errors import FieldError
from mission.model import Mission, MissionRejected, mission_digest, parse_mission_payload

log = logging.getLogger(__name__)


class FlightHandle(Protocol):
    """What mission control needs of a flying mission (the Application)."""

    @property
    def mission(self) -> Mission: ...

    def mission_state(self) -> str:
        """The runner's phase, or ``paused``."""
        ...

    @property
    def keyframes(self) -> int:
        """Keyframes segmented so far."""
        ...

    def progress(self) -> Progress: ...

    def cost_under(self, north_m: float, east_m: float) -> float | None:
        """Cost 0..1 of the newest planning map there; None without a map or off it."""
        ...

    def command(self, name: str, reason: str) -> str | None:
        """Carry out ``name`` (abort, rtl, land, pause, resume, replace); None when
        done or requested, else why it was refused."""
        ...


@dataclass(frozen=True)
class Loaded:
    """An accepted mission and its digest."""

    mission: Mission
    digest: str

    @property
    def mission_id(self) -> str:
        return str(self.mission.mission_id)


@dataclass(frozen=True)
class Start:
    """What the missions task flies next; ``takeover``: the vehicle is in the air
    under this companion (a replaced mission, or one that ended holding)."""

    loaded: Loaded
    takeover: bool


def check_mission(mission: Mission, config: AppConfig) -> None:
    """Refuse ``mission`` now for what would refuse it at its start on a vehicle with
    ``config``: its failsafe settings over the vehicle's (a ``camera_end_after_s`` not
    longer than the vehicle's ``camera_zero_after_s``; a ``low_battery_pct`` no start
    could clear).

    Not checked here, because the upload cannot know them: where a global-frame
    mission's points fall about the EKF origin (within 20 km, when it is placed),
    and the battery's charge at the start.

    Raises:
        MissionRejected: each error at the document's path (``failsafe.<name>``).
    """
    try:
        config.failsafe.with_overrides(mission.failsafe.overrides())
    except ConfigError as exc:
        raise MissionRejected((FieldError(exc.field, exc.reason),)) from None


def _validated(payload: bytes, config: AppConfig) -> Mission:
    mission = parse_mission_payload(payload)
    check_mission(mission, config)
    return mission


class MissionControl:
    """The loaded and the flying mission; the missions task takes :meth:`next_start`.

    ``config``: the settings the missions will fly with (uploads are checked against
    them); None: the defaults.
    """

    def __init__(self, config: AppConfig | None = None) -> None:
        self.config = config if config is not None else AppConfig()
        self.loaded: Loaded | None = None
        self.flying: Loaded | None = None
        self.flight: FlightHandle | None = None
        self._start: Start | None = None
        self._wake = asyncio.Event()
        self._replace_pending = False
        # Handed to the missions task and not flying yet (being placed); and why an
        # abort came in meanwhile (the mission is then not flown).
        self.starting: Loaded | None = None
        self._abort_starting: str | None = None
        # Set when the last mission ended with the vehicle still in the air (hold).
        self.airborne = False
        self.listeners: list[Callable[[], None]] = []

    # --------------------------------------------------------------- state
    def state(self) -> str:
        """``flying`` / ``paused`` / ``loaded`` / ``idle`` (the retained status)."""
        if self.flight is not None:
            return "paused" if self.flight.mission_state() == "paused" else "flying"
        return "loaded" if self.loaded is not None else "idle"

    def mission_state(self) -> str:
        """The flying mission's phase, or ``idle``."""
        return "idle" if self.flight is None else self.flight.mission_state()

    def current(self) -> Loaded | None:
        """The mission telemetry names: the flying one, else the loaded one."""
        return self.flying or self.loaded

    def progress(self) -> Progress:
        if self.flight is None:
            total = 0 if self.loaded is None else len(self.loaded.mission.targets)
            return Progress(None, None, 0, total)
        return self.flight.progress()

    def _changed(self) -> None:
        for listener in self.listeners:
            listener()

    # --------------------------------------------------------------- requests
    async def upload(self, payload: bytes) -> MissionAck:
        """Validate (in a thread) and load, replace or refuse; never raises for bad input."""
        try:
            mission = await asyncio.to_thread(_validated, payload, self.config)
        except MissionRejected as exc:
            errors = tuple(FieldErrorInfo(str(e.path), str(e.reason)) for e in exc.errors)
            return MissionAck(False, None, None, errors)
        except Exception as exc:  # a validator bug must not take the service down
            log.exception("mission upload: validation failed unexpectedly")
            reason = f"not validated: {exc.__class__.__name__}: {exc}"
            return MissionAck(False, None, None, (FieldErrorInfo("", reason),))
        loaded = Loaded(mission, mission_digest(mission))
        for same in (self.flying, self.loaded):
            if same is not None and (same.mission_id, same.digest) == (
                loaded.mission_id,
                loaded.digest,
            ):
                return MissionAck(True, loaded.mission_id, loaded.digest, duplicate=True)
        if self.flight is not None:
            flying_id = self.flying.mission_id if self.flying else "?"
            if not mission.replace:
                reason = f"mission {flying_id} is flying; set replace: true to replace it"
                return self._refused(loaded, "replace", reason)
            refusal = self.flight.command("replace", f"replaced by mission {loaded.mission_id}")
            if refusal is not None:
                return self._refused(loaded, "replace", refusal)
            self.loaded = loaded
            self._replace_pending = True
            self._changed()
            return MissionAck(True, loaded.mission_id, loaded.digest, replaced=True)
        replaced = self.loaded is not None
        self.loaded = loaded
        self._changed()
        return MissionAck(True, loaded.mission_id, loaded.digest, replaced=replaced)

    @staticmethod
    def _refused(loaded: Loaded, path: str, reason: str) -> MissionAck:
        return MissionAck(False, loaded.mission_id, loaded.digest, (FieldErrorInfo(path, reason),))

    def command(self, request: CommandRequest) -> CommandAck:
        """Carry out or refuse one command; the reason says which and why."""

        def ack(accepted: bool, reason: str) -> CommandAck:
            return CommandAck(request.command, accepted, reason, request.id)

        name = request.command
        if name == "start":
            if self.flight is not None:
                return ack(False, "a mission is already flying")
            starting = self.starting or (None if self._start is None else self._start.loaded)
            if starting is not None:
                return ack(False, f"mission {starting.mission_id} is already starting")
            if self.loaded is None:
                return ack(False, "no mission loaded: upload one first")
            if request.mission_id is not None and request.mission_id != self.loaded.mission_id:
                return ack(
                    False,
                    f"mission_id {request.mission_id} is not the loaded mission "
                    f"({self.loaded.mission_id})",
                )
            self.start(self.loaded)
            return ack(True, f"starting mission {self.loaded.mission_id}")
        if self.flight is None and (self.starting is not None or self._start is not None):
            queued = self.starting or (None if self._start is None else self._start.loaded)
            assert queued is not None
            if request.mission_id is not None and request.mission_id != queued.mission_id:
                return ack(
                    False,
                    f"mission_id {request.mission_id} is not the starting mission "
                    f"({queued.mission_id})",
                )
            if name != "abort":
                return ack(False, f"mission {queued.mission_id} is starting: only abort")
            if self._start is not None:  # not handed over yet: simply dropped
                self._start = None
            else:
                self._abort_starting = "abort commanded over MQTT while starting"
            self._changed()
            return ack(True, f"abort: mission {queued.mission_id} will not be flown")
        if self.flight is None or self.flying is None:
            return ack(False, "no mission is flying")
        if request.mission_id is not None and request.mission_id != self.flying.mission_id:
            return ack(
                False,
                f"mission_id {request.mission_id} is not the flying mission "
                f"({self.flying.mission_id})",
            )
        refusal = self.flight.command(name, f"{name} commanded over MQTT")
        self._changed()
        if refusal is not None:
            return ack(False, refusal)
        return ack(True, f"{name}: requested of mission {self.flying.mission_id}")

    def start(self, loaded: Loaded) -> None:
        """Queue ``loaded`` for the missions task (``start``, or ``--mission`` at boot)."""
        self.loaded = loaded
        self._start = Start(loaded, takeover=self.airborne)
        self._wake.set()

    # --------------------------------------------------------------- the missions task
    async def next_start(self) -> Start:
        """Wait for a ``start`` (or a replacement) and hand its mission over."""
        while self._start is None:
            self._wake.clear()
            await self._wake.wait()
        start, self._start = self._start, None
        self.starting, self._abort_starting = start.loaded, None
        return start

    def placed(self) -> str | None:
        """The missions task is done preparing the starting mission (flown next or
        failed); returns why it must not be flown (an abort meanwhile), else None."""
        reason, self.starting, self._abort_starting = self._abort_starting, None, None
        return reason

    def flying_now(self, start: Start, flight: FlightHandle) -> None:
        """The missions task began flying ``start``."""
        self.flying, self.flight = start.loaded, flight
        if self.loaded == start.loaded:
            self.loaded = None
        self._changed()

    def ended(self, airborne: bool) -> None:
        """The flying mission ended; ``airborne``: the vehicle is still armed in the air.
        A replacement accepted meanwhile is started at once, from the air."""
        self.flying, self.flight = None, None
        self.airborne = airborne
        if self._replace_pending and self.loaded is not None:
            self._replace_pending = False
            self.start(self.loaded)
        self._changed()


__all__ = ["FlightHandle", "Loaded", "MissionControl", "Start", "check_mission"]
