"""The unchanged ``companion run`` flown against a real ArduCopter SITL, whole pipeline.

ArduCopter (``../shared/sitl/arducopter``, default parameters, speed-up 1) in
its own process; ``sitl-mock camera`` renders the world from the autopilot's
own LOCAL_POSITION_NED/ATTITUDE (its SERIAL1); the companion runs as a
process on SERIAL0 through a tap that notes every message both ways
(:mod:`simtools.arducopter_flight`). Everything asserted about the flight comes
from the autopilot's messages: armed, GUIDED, each target reached by its own
position, landed, disarmed; plus what the companion sent it (the stream
requests, the setpoint stream's largest gap) and the exit code.
"""

from __future__ import annotations

import asyncio
import itertools
import math
import signal
import time
from pathlib import Path

import pytest

from mission.model import Mission, load_mission
from simtools.arducopter import BINARY, GUIDED
from simtools.arducopter_flight import (
    FOLLOWER_STREAM_HZ,
    FlightFacts,
    Rig,
    flight_facts,
    rig,
    start_companion,
)
from simtools.broker import Mosquitto
from simtools.demo import operate_mission
from simtools.processes import stop_process

pytestmark = [
    pytest.mark.integration,
    pytest.mark.slow,
    pytest.mark.skipif(
        not BINARY.exists(),
        reason=f"no ArduCopter SITL at {BINARY} (the repository's ../shared/sitl/ is absent)",
    ),
]

FENCE = "{polygon: [[-8, -8], [-8, 40], [40, 40], [40, -8]], max_altitude_m: 30}"
GOAL_NE_M = (20.0, 15.0)
WAYPOINTS_NE_M = ((15.0, 0.0),)
FLIGHT_LIMIT_S = 240.0  # boot to disarm takes ~2 min; a battery failsafe would come at ~6
STUCK_S = 30.0  # armed in GUIDED and not 1 m from where it was this long ago: stuck

# Streams the companion must ask for (companion/link.py's list, by message id).
LOCAL_POSITION_NED, ATTITUDE, EXTENDED_SYS_STATE = 32, 30, 245


def mission_yaml(name: str, waypoints: tuple[tuple[float, float], ...] = ()) -> str:
    wps = ", ".join(f"[{n}, {e}]" for n, e in waypoints)
    return f"""
name: {name}
altitude_m: 15
cruise_m_s: 4
planner: hierarchical
cost_profile: baxall
waypoints: [{wps}]
goal: [{GOAL_NE_M[0]}, {GOAL_NE_M[1]}]
goal_tolerance_m: 2
geofence: {FENCE}
end_action: land
"""


def write_mission(
    tmp_path: Path, name: str, waypoints: tuple[tuple[float, float], ...] = ()
) -> Path:
    path = tmp_path / f"{name}.yaml"
    path.write_text(mission_yaml(name, waypoints), encoding="utf-8")
    return path


class Watch:
    """Cheap checks while the flight runs (the tap's thread shares this process's
    interpreter lock, so only the newest messages are read each time)."""

    def __init__(self, rig: Rig) -> None:
        self.tap = rig.tap
        self.positions: list[tuple[float, tuple[float, float, float]]] = []
        self.guided = self.armed_once = self.disarmed = False

    def poll(self) -> None:
        for m in self.tap.messages[-400:]:
            if m.to_vehicle or m.msg.get_srcSystem() != 1 or m.msg.get_srcComponent() != 1:
                continue
            if m.kind == "HEARTBEAT":
                armed = bool(m.msg.base_mode & 128)  # MAV_MODE_FLAG_SAFETY_ARMED
                self.armed_once |= armed
                self.guided |= armed and m.msg.custom_mode == GUIDED
                self.disarmed |= self.armed_once and not armed
        lpn = next(
            (m for m in reversed(self.tap.messages[-400:]) if m.kind == "LOCAL_POSITION_NED"), None
        )
        if lpn is not None and self.guided:
            self.positions.append((lpn.time_s, (lpn.msg.x, lpn.msg.y, lpn.msg.z)))

    def stuck_for_s(self) -> float:
        """How long the autopilot's position has stayed within 1 m of where it is now,
        armed in GUIDED (0 before GUIDED and after the disarm)."""
        if self.disarmed or not self.positions:
            return 0.0
        last_s, last = self.positions[-1]
        since = last_s
        for t, p in reversed(self.positions):
            if math.dist(p, last) > 1.0:
                break
            since = t
        return last_s - since


async def watch(rig: Rig, proc: asyncio.subprocess.Process) -> None:
    """Wait for the companion to exit; fail if the flight takes over FLIGHT_LIMIT_S or
    stays put in GUIDED for STUCK_S (the companion is then stopped)."""
    start = time.monotonic()
    w = Watch(rig)
    while proc.returncode is None:
        w.poll()
        now = time.monotonic()
        stuck = w.stuck_for_s()
        if now - start > FLIGHT_LIMIT_S or stuck > STUCK_S:
            await stop(proc)
            where = w.positions[-1] if w.positions else None
            pytest.fail(
                f"flight stopped after {now - start:.0f} s (stayed put {stuck:.0f} s at "
                f"{where}); companion log: {(rig.workdir / 'companion.log').read_text()[-3000:]}"
            )
        await asyncio.sleep(1.0)


async def stop(proc: asyncio.subprocess.Process) -> int:
    return await stop_process(proc, signal.SIGTERM, 30.0)


def check_flight(facts: FlightFacts, mission: Mission, workdir: Path) -> str:
    """Every assertion on the autopilot's side; returns a one-line summary. The setpoint
    arrival times go to ``workdir/setpoints.txt`` first (to read a gap's cause)."""
    t0 = facts.guided_s or 0.0
    (workdir / "setpoints.txt").write_text(
        "".join(f"{t - t0:.4f}\n" for t in facts.setpoint_times_s), encoding="utf-8"
    )
    # The companion asked for its streams on its own link (ArduCopter sends none unasked).
    asked = (facts.interval_requests, facts.data_stream_requests)
    assert {LOCAL_POSITION_NED, ATTITUDE, EXTENDED_SYS_STATE} <= facts.interval_requests, asked
    assert facts.armed_s is not None, "never armed"
    assert facts.guided_s is not None and facts.guided_s >= facts.armed_s, "never GUIDED armed"
    targets = [(p.north_m, p.east_m) for p in (*mission.waypoints, mission.goal)]
    reached = facts.reached_s(targets, mission.goal_tolerance_m)
    assert all(t is not None for t in reached), (targets, reached, facts.track[-1:])
    assert facts.in_air_s is not None and facts.landed_s is not None, "never landed after flying"
    assert facts.disarmed_s is not None and facts.disarmed_s > facts.in_air_s, "never disarmed"
    end = facts.track[-1]
    # Landed at the goal, on the ground (LOCAL_POSITION_NED's down within 0.5 m of home's).
    assert math.hypot(end.north_m - targets[-1][0], end.east_m - targets[-1][1]) < 3.0, end
    assert abs(end.down_m) < 0.5, end
    # The companion's link kept the companion's rate (20 Hz), not the follower's 40 Hz
    # asked for on SERIAL1: the follower leaves the companion's link alone.
    rate_hz = facts.position_rate_hz(facts.guided_s, facts.landed_s)
    assert 10.0 < rate_hz < 0.75 * FOLLOWER_STREAM_HZ, f"LOCAL_POSITION_NED at {rate_hz:.1f} Hz"
    gap_s = facts.largest_setpoint_gap_s()
    first_sp, last_sp = facts.setpoint_times_s[0], facts.setpoint_times_s[-1]
    summary = (
        f"armed->disarmed {facts.disarmed_s - facts.armed_s:.1f} s, "
        f"goal at +{reached[-1] - facts.armed_s:.1f} s, "  # type: ignore[operator]
        f"on the ground at +{facts.landed_s - facts.armed_s:.1f} s, "
        f"{len(facts.setpoint_times_s)} setpoints over {last_sp - first_sp:.1f} s, "
        f"largest gap {1000 * gap_s:.1f} ms, LOCAL_POSITION_NED {rate_hz:.1f} Hz"
    )
    print(f"flight facts: {summary}")
    assert len(facts.setpoint_times_s) > 200
    assert gap_s < 0.1, where_gaps(facts)
    return summary


def where_gaps(facts: FlightFacts) -> str:
    """The largest setpoint gaps at the autopilot and when they fell (s after GUIDED)."""
    times = facts.setpoint_times_s
    gaps = sorted(((b - a, a) for a, b in itertools.pairwise(times)), reverse=True)[:5]
    t0 = facts.guided_s or times[0]
    return (
        "largest setpoint gaps at the autopilot: "
        + ", ".join(f"{1000 * g:.0f} ms at +{a - t0:.1f} s" for g, a in gaps)
        + f" (setpoints from +{times[0] - t0:.1f} to +{times[-1] - t0:.1f} s)"
    )


async def fly_one_mission(tmp_path: Path, mission_path: Path) -> tuple[int, FlightFacts, float]:
    started = time.monotonic()
    async with rig(tmp_path / "rig") as r:
        proc = await start_companion(r, "--mission", str(mission_path))
        try:
            await watch(r, proc)
        finally:
            code = await stop(proc)
        await asyncio.sleep(1.0)  # the autopilot's last heartbeats after the companion left
        facts = flight_facts(r.tap)
    return code, facts, time.monotonic() - started


# One-mission mode flies the waypoint mission (every target on the way to the goal,
# which covers a goal-only mission); the service flies a goal-only one over MQTT. Each
# SITL flight costs about 100 s of CI's 30 minutes, 43 s of it the autopilot's boot.
@pytest.mark.timeout(420)
async def test_one_mission_mode_flies_a_waypoint_mission_on_arducopter(tmp_path: Path) -> None:
    path = write_mission(tmp_path, "sitl-waypoints", WAYPOINTS_NE_M)
    code, facts, wall_s = await fly_one_mission(tmp_path, path)
    summary = check_flight(facts, load_mission(path), tmp_path / "rig")
    assert code == 0, (tmp_path / "rig" / "companion.log").read_text()[-3000:]
    print(f"one-mission waypoint flight: {wall_s:.0f} s wall, {summary}")


@pytest.mark.timeout(420)
async def test_a_mission_uploaded_over_mqtt_is_flown_on_arducopter(tmp_path: Path) -> None:
    vehicle = "uav-sitl"
    path = write_mission(tmp_path, "sitl-mqtt")
    started = time.monotonic()
    async with Mosquitto(tmp_path / "broker") as broker, rig(tmp_path / "rig") as r:
        proc = await start_companion(r, "--broker", broker.url, "--vehicle-id", vehicle)
        try:
            async with asyncio.TaskGroup() as tg:
                operator = tg.create_task(
                    operate_mission(broker.url, vehicle, path.read_bytes(), FLIGHT_LIMIT_S),
                    name="operator",
                )
                watcher = tg.create_task(watch(r, proc), name="watch")
                operator.add_done_callback(lambda _: watcher.cancel())
            log = operator.result()
            # The service goes back to idle after the landing; wait for the disarm.
            async with asyncio.timeout(60.0):
                while flight_facts(r.tap).disarmed_s is None:  # noqa: ASYNC110
                    await asyncio.sleep(0.5)
        finally:
            code = await stop(proc)
        await asyncio.sleep(1.0)
        facts = flight_facts(r.tap)
    wall_s = time.monotonic() - started
    assert log.ack.get("accepted") is True and log.start_ack.get("accepted") is True, log
    assert log.transitions[-1] == "done", log.transitions
    summary = check_flight(facts, load_mission(path), tmp_path / "rig")
    assert code == 0, (tmp_path / "rig" / "companion.log").read_text()[-3000:]
    print(f"service flight over MQTT: {wall_s:.0f} s wall, {summary}")
