"""The mission as a state machine: every transition logged with its reason.

::

    preflight -> arm -> takeoff -> offboard -> transit -> end_action -> done
         \\_________\\_________\\__________\\_________\\____________-> aborted

* preflight: health OK, home position known, the autopilot's own failsafe
  parameters read and logged (PX4 COM_OF_LOSS_T, COM_OBL_RC_ACT; ArduPilot
  GUID_TIMEOUT, FS_GCS_ENABLE).
* transit: the planner flies each waypoint, then the goal; the setpoint task
  sends what it decides.
* Failsafes arrive as requests from the watchdogs and the setpoint task
  (:meth:`MissionRunner.request_hold` and friends); the first one wins, and
  the mission ends ``aborted`` with the vehicle holding, returning or doing
  the mission's end action, as each failsafe prescribes.
"""

from __future__ import annotations

import asyncio
import logging
import math
import time
from typing import Any

from companion.errors import CompanionError
from companion.planning.planner import goal_reached
from companion.runtime.autopilot import BodyVelocity
from companion.runtime.config import START_BATTERY_MARGIN_PCT, FailsafeConfig
from companion.runtime.mission_types import Interrupt, MissionHost, Phase
from mission.model import Mission

# How long the armed flag is read before a mission starts on the ground: more than
# a heartbeat period (1 s), so that a vehicle already armed cannot read as disarmed.
ARMED_CHECK_S = 2.0

log = logging.getLogger(__name__)


class _Interrupted(Exception):
    def __init__(self, interrupt: Interrupt) -> None:
        super().__init__(interrupt.reason)
        self.interrupt = interrupt


class MissionRunner:
    """Owns the mission's lifetime; :meth:`run` returns when the mission has ended.

    ``takeover``: the vehicle is in the air under this companion (a mission replaced
    in flight): the runner takes over from the air instead of arming."""

    def __init__(
        self, host: MissionHost, mission: Mission, failsafe: FailsafeConfig, takeover: bool
    ) -> None:
        self.host = host
        self.mission = mission
        self.failsafe = failsafe
        self.takeover = takeover
        # pause: zero velocity in transit, offboard kept, until resume (the MQTT command).
        self.paused = False
        self.phase = Phase.PREFLIGHT
        self.reached = False
        self.target_ne_m: tuple[float, float] | None = None
        self.targets_done = 0
        self.transit_since_s: float | None = None
        self._interrupt: Interrupt | None = None
        self._handling: Interrupt | None = None
        self._end_action_started: str | None = None
        self._wake = asyncio.Event()
        self.failsafe_params: dict[str, Any] = {}

    def state(self) -> str:
        """The phase, or ``paused`` while a pause holds the vehicle in transit."""
        if self.paused and self.phase is Phase.TRANSIT:
            return "paused"
        return self.phase.value

    @property
    def flying_transit(self) -> bool:
        """In transit and not paused: the planner's commands are flown."""
        return self.phase is Phase.TRANSIT and not self.paused

    def seconds_in_transit(self, now_s: float) -> float | None:
        """Local seconds since transit began; None outside transit."""
        if self.phase is not Phase.TRANSIT or self.transit_since_s is None:
            return None
        return now_s - self.transit_since_s

    # ------------------------------------------------------------ requests
    def _request(self, interrupt: Interrupt) -> None:
        if self.phase in (Phase.DONE, Phase.ABORTED):
            return
        if self._landing():
            # A landing or a return to launch is under way: it must not be turned
            # into a hover, and nothing ranks above it.
            return
        pending = self._interrupt
        floor = self._handling.rank if self._handling is not None else -1
        if interrupt.rank <= floor or (pending is not None and interrupt.rank <= pending.rank):
            return  # already handled, or a request that ranks higher is pending
        self.host.event(interrupt.kind, "critical", interrupt.reason)
        self._interrupt = interrupt
        self._wake.set()

    def _landing(self) -> bool:
        return self.phase is Phase.END_ACTION and self._end_action_started in ("land", "rtl")

    def request_hold(self, kind: str, reason: str) -> None:
        """Hold where it is and abort the mission."""
        self._request(Interrupt("hold", kind, reason))

    def request_end(self, kind: str, reason: str, end_action: str | None = None) -> None:
        """Hold, then the mission's end action (or ``end_action`` when given)."""
        self._request(Interrupt("end", kind, reason, end_action))

    def request_rtl(self, reason: str, kind: str = "low battery") -> None:
        """Return to launch now (the MQTT ``rtl`` command); ranks above everything."""
        self._request(Interrupt("rtl", kind, reason))

    def request_low_battery(self, reason: str) -> None:
        """The failsafe's ``low_battery_action`` (rtl or land), ranked as a return."""
        action = self.failsafe.low_battery_action
        self._request(Interrupt("rtl", "low battery", f"{reason}: {action}", action))

    @property
    def landing(self) -> bool:
        """A landing or a return to launch is under way (nothing may turn it into a hover)."""
        return self._landing()

    def request_release(self, kind: str, reason: str) -> None:
        """The vehicle left offboard by someone else's hand: end the mission, command
        nothing more (no hold: it would override the autopilot's or the pilot's mode)."""
        self._request(Interrupt("release", kind, reason))

    def request_abort(self, reason: str) -> None:
        self._request(Interrupt("abort", "abort", reason))

    def notify_link_lost(self) -> None:
        """Commanding stops (the setpoint task sees the link state); the mission waits
        for the link, then holds (see :meth:`_handle`)."""
        self._request(Interrupt("link_lost", "link lost", "MAVLink lost: commanding stopped"))

    def command(self, name: str, reason: str) -> str | None:
        """An operator's command (MQTT): None when carried out or requested, else why not.

        abort -> hold and abort; rtl -> return to launch; land -> hold, then land;
        pause -> zero velocity in transit (offboard kept) until resume; replace -> hold
        and abort, for a mission that takes over from the air.
        """
        phase = self.phase
        if phase in (Phase.DONE, Phase.ABORTED):
            return f"the mission has ended ({phase.value})"
        if name == "pause":
            if phase is not Phase.TRANSIT:
                return f"pause acts in transit only (now {phase.value})"
            self.paused = True
            self.host.event("pause", "info", reason)
        elif name == "resume":
            if not self.paused:
                return "not paused"
            self.paused = False
            self.host.event("resume", "info", reason)
        elif name == "abort":
            self.request_abort(reason)
        elif name == "rtl":
            self.request_rtl(reason, kind="rtl command")
        elif name == "land":
            self.request_end("land command", reason, end_action="land")
        elif name == "replace":
            if self.landing:
                return "a landing or a return to launch is under way"
            if not phase.flying and phase is not Phase.PREFLIGHT and phase is not Phase.ARM:
                return f"cannot replace in phase {phase.value}"
            self.request_hold("replaced", reason)
        else:
            return f"unknown command {name!r}"
        return None

    # ------------------------------------------------------------ the machine
    def _to(self, phase: Phase, reason: str) -> None:
        if phase is self.phase or self.phase in (Phase.DONE, Phase.ABORTED):
            return
        log.info("mission: %s -> %s (%s)", self.phase.value, phase.value, reason)
        self.host.record(
            "/mission",
            {
                "time_s": self.host.vehicle_now_s(),
                "from_state": self.phase.value,
                "to_state": phase.value,
                "reason": reason,
            },
        )
        self.phase = phase

    def _check(self) -> None:
        if self._interrupt is not None:
            raise _Interrupted(self._interrupt)

    async def _step(self, what: str, coro: Any, timeout_s: float) -> Any:
        """Await one step under a deadline, unless a failsafe interrupts it first."""
        self._check()
        # Both tasks live only inside this call: each is awaited before it returns.
        task = asyncio.create_task(coro, name=f"mission: {what}")
        waker = asyncio.create_task(self._wake.wait(), name=f"mission: {what} (failsafe)")
        try:
            async with asyncio.timeout(timeout_s):
                await asyncio.wait([task, waker], return_when=asyncio.FIRST_COMPLETED)
        except TimeoutError:
            raise CompanionError(f"{what}: not done within {timeout_s:.0f} s") from None
        finally:
            for t in (task, waker):
                if not t.done():
                    t.cancel()
            await asyncio.wait([task, waker])
        self._check()
        return task.result()

    async def _until(self, what: str, ok: Any, timeout_s: float, poll_s: float = 0.1) -> None:
        async def poll() -> None:
            while not await ok():  # noqa: ASYNC110 - MAVSDK values are polled (see link.py)
                await asyncio.sleep(poll_s)

        await self._step(what, poll(), timeout_s)

    async def run(self) -> None:
        """The mission from preflight to its end. Never raises for a failsafe; other
        errors end it ``aborted`` through the hold path, then propagate."""
        try:
            await self._fly()
        except _Interrupted as exc:
            await self._handle(exc.interrupt)
        except asyncio.CancelledError:
            await self._safe_hold("cancelled")
            self._to(Phase.ABORTED, "cancelled")
            raise
        except Exception as exc:
            self.host.event("error", "critical", f"{exc.__class__.__name__}: {exc}")
            await self._safe_hold(str(exc))
            self._to(Phase.ABORTED, str(exc))
            raise

    async def _fly(self) -> None:
        host, autopilot = self.host, self.host.autopilot

        async def stamped() -> bool:
            # The first stamped telemetry fixes the vehicle clock every log entry uses.
            return host.clock.offset_s is not None and host.poses.latest() is not None

        await self._until("first position and attitude", stamped, 30.0)
        if self.takeover and await autopilot.armed():
            await self._take_over()
        else:
            await self._start_on_the_ground()
        self.transit_since_s = time.monotonic()
        self._to(Phase.TRANSIT, f"{autopilot.flavour.value} offboard control active")
        for i, target in enumerate(self.mission.targets):
            self.target_ne_m = (target.north_m, target.east_m)
            last = i == len(self.mission.targets) - 1
            name = "goal" if last else f"waypoint {i}"

            async def arrived(t: tuple[float, float] = self.target_ne_m, last: bool = last) -> bool:
                pose = host.poses.latest()
                if pose is None:
                    return False
                p = pose.pose_ned
                distance_m = math.hypot(p.north_m - t[0], p.east_m - t[1])
                tolerance_m = self.mission.goal_tolerance_m
                if not last:
                    return distance_m < tolerance_m  # a waypoint hands over at once
                return goal_reached(distance_m, tolerance_m, math.hypot(pose.vn_m_s, pose.ve_m_s))

            await self._until(f"reach {name}", arrived, 1800.0)
            self.targets_done = i + 1
            host.event("transit", "info", f"reached {name} ({target.north_m}, {target.east_m})")
        self.reached = True
        self._to(Phase.END_ACTION, "goal reached")
        await self._end_action(self.mission.end_action, wait=True)
        self._to(Phase.DONE, f"end action {self.mission.end_action} done")

    async def _take_over(self) -> None:
        """A mission that replaced the one this companion was flying: the vehicle is in
        the air (holding, armed); offboard again from where it is, no arming, no takeoff."""
        host, autopilot = self.host, self.host.autopilot

        async def seeing() -> bool:
            return host.frames_seen > 0

        await self._until("first camera frame through perception", seeing, 30.0)
        self._to(Phase.OFFBOARD, "taking over in the air (mission replaced)")
        await self._step("offboard", autopilot.start_offboard(BodyVelocity(0, 0, 0, 0)), 15.0)

    async def _start_on_the_ground(self) -> None:
        """Preflight, arm, takeoff, offboard."""
        host, autopilot = self.host, self.host.autopilot

        async def healthy() -> bool:
            return await autopilot.healthy()

        await self._until("health OK", healthy, 90.0, 0.25)
        # A restarted companion must never take over a flight in progress. MAVSDK's
        # armed flag reads False until a HEARTBEAT has reached its telemetry plugin,
        # which may be up to a heartbeat period (1 s) after the health checks pass:
        # a restart 3 s after a crash took a PX4 vehicle in the air back into
        # OFFBOARD and flew the mission again (the fault matrix's crash-restart row).
        deadline_s = time.monotonic() + ARMED_CHECK_S
        while True:
            if await autopilot.armed():
                raise CompanionError("the vehicle is already armed: not taking over a flight")
            if time.monotonic() >= deadline_s:
                break
            await asyncio.sleep(0.25)

        async def seeing() -> bool:
            return host.frames_seen > 0

        await self._until("first camera frame through perception", seeing, 30.0)
        low = self.failsafe.low_battery_pct
        if host.battery_pct is not None and host.battery_pct <= low + START_BATTERY_MARGIN_PCT:
            raise CompanionError(f"battery at {host.battery_pct:.0f} %: too low to start")
        home = await self._step("home position", autopilot.home(), 10.0)
        self.failsafe_params = await self._step(
            "failsafe parameters", autopilot.failsafe_parameters(), 30.0
        )
        host.event(
            "preflight",
            "info",
            f"{autopilot.flavour.value}: home {home.latitude_deg:.6f}, {home.longitude_deg:.6f}; "
            + ", ".join(f"{k}={v}" for k, v in self.failsafe_params.items()),
        )
        self._to(Phase.ARM, "preflight passed")
        await self._step("arm", autopilot.arm(), 15.0)
        self._to(Phase.TAKEOFF, "armed")
        await self._step("takeoff", autopilot.takeoff(self.mission.altitude_m), 15.0)

        async def at_altitude() -> bool:
            pose = host.poses.latest()
            return pose is not None and -pose.pose_ned.down_m > self.mission.altitude_m - 0.7

        await self._until("takeoff altitude", at_altitude, 90.0)
        self._to(Phase.OFFBOARD, "at altitude")
        await self._step("offboard", autopilot.start_offboard(BodyVelocity(0, 0, 0, 0)), 15.0)

    async def _end_action(self, action: str, wait: bool) -> None:
        autopilot = self.host.autopilot
        self._end_action_started = action
        await autopilot.end_action(action)
        if action == "land" and wait:

            async def disarmed() -> bool:
                return not await autopilot.armed()

            await self._until("landing", disarmed, 180.0, 0.25)

    async def _safe_hold(self, reason: str) -> None:
        """Hold, never raising: the way out of every error."""
        if not self.phase.flying:
            return
        try:
            async with asyncio.timeout(10.0):
                await asyncio.shield(self.host.autopilot.hold(reason))
        except Exception as exc:
            log.error("hold failed: %r", exc)

    async def _handle(self, interrupt: Interrupt) -> None:
        """Carry out a failsafe, then any higher-ranked one that came meanwhile; the
        mission ends ``aborted``."""
        self._to(Phase.FAILSAFE, f"{interrupt.kind}: {interrupt.reason}")
        current: Interrupt | None = interrupt
        while current is not None:
            self._interrupt = None
            self._handling = current
            await self._act(current)
            current = self._interrupt
        self._to(Phase.ABORTED, f"{interrupt.kind}: {interrupt.reason}")

    async def _act(self, interrupt: Interrupt) -> None:
        action, reason = interrupt.action, f"{interrupt.kind}: {interrupt.reason}"
        if action == "link_lost":
            self._to(Phase.LINK_LOST, reason)
            wait_s = self.failsafe.link_wait_s
            deadline = time.monotonic() + wait_s
            while not self.host.connected and time.monotonic() < deadline:  # noqa: ASYNC110 - a 2 Hz poll sets it
                await asyncio.sleep(0.1)
            if not self.host.connected:
                self.host.event("link lost", "critical", f"no link for {wait_s:.0f} s: giving up")
                return
            after = self.failsafe.link_lost_action
            self.host.event("link back", "warning", f"MAVLink back: {after}")
            if after == "hold":
                await self._safe_hold(reason)
            else:
                await self._return_or_land(after, reason)
        elif action in ("hold", "abort"):
            await self._safe_hold(reason)
        elif action == "end":
            await self._safe_hold(reason)
            self._to(Phase.END_ACTION, reason)
            try:
                await self._end_action(interrupt.end_action or self.mission.end_action, wait=False)
            except Exception as exc:
                self.host.event("error", "critical", f"end action failed: {exc!r}")
        elif action == "release":
            self.host.autopilot.release(reason)
        elif action == "rtl":  # a return, or the low-battery action (land)
            await self._return_or_land(interrupt.end_action or "rtl", reason)

    async def _return_or_land(self, what: str, reason: str) -> None:
        """``rtl`` or ``land`` now; a hold when the autopilot refuses it."""
        try:
            self._end_action_started = what
            self._to(Phase.END_ACTION, reason)
            await self.host.autopilot.end_action(what)
        except Exception as exc:
            self.host.event("error", "critical", f"{what.upper()} failed: {exc!r}; holding")
            await self._safe_hold(reason)


__all__ = ["Interrupt", "MissionHost", "MissionRunner", "Phase"]
