"""The fault matrix's rows flown against the mock (PX4 flavour unless a row says so).

The mission (:data:`simtools.faults.rig.MISSION_YAML`): 40 m north at 10 m and
4 m/s, landing at the goal; about 8 s of take-off and 10 s of transit. "Transit"
faults are injected once the vehicle's true position is 12 m north, in OFFBOARD.
"""

from __future__ import annotations

import signal

from simtools.faults.actions import (
    broker_down,
    camera_dead,
    camera_mode,
    camera_restart,
    crash_and_restart,
    cut_link,
    drop_heartbeats,
    pilot_mode,
    send_signal,
)
from simtools.faults.observe import Observation, fmt_s
from simtools.faults.rig import MockSetup, in_takeoff, in_transit
from simtools.faults.scenario import Scenario

HOLD_MODES = ("AUTO.LOITER", "POSCTL", "LOITER", "BRAKE")


def done(obs: Observation) -> bool:
    """The mission as without a fault: done, exit 0, at the goal, landed, no crash."""
    return (
        obs.exit_codes[:1] == (0,)
        and obs.outcome() == "done"
        and obs.reached_goal()
        and obs.landed_disarmed()
        and not obs.crashed()
    )


def aborted(obs: Observation) -> bool:
    """Ended early by a failsafe: exit 4, no crash."""
    return obs.exit_codes[:1] == (4,) and obs.outcome() == "aborted" and not obs.crashed()


def safe_end(obs: Observation) -> bool:
    """The vehicle ended on the ground disarmed, or holding / returning (not flown on)."""
    end = obs.end()
    return end is not None and (
        obs.landed_disarmed() or end.mode in (*HOLD_MODES, "AUTO.RTL", "AUTO.LAND", "RTL", "LAND")
    )


def end_mode(obs: Observation) -> str | None:
    end = obs.end()
    return None if end is None else end.mode


def done_or_aborted_safely(obs: Observation) -> bool:
    return (done(obs) or aborted(obs)) and safe_end(obs)


def held(obs: Observation) -> bool:
    """Aborted, the vehicle stopped and holding at the end, nothing moving sent after."""
    end = obs.end()
    return (
        aborted(obs) and end is not None and end.mode in HOLD_MODES and obs.stopped_s() is not None
    )


def stop_figures(obs: Observation) -> str:
    return (
        f"mode changed {fmt_s(obs.mode_change_s())} after the fault, first zero setpoint "
        f"{fmt_s(obs.first_zero_setpoint_s())} after, moving setpoints after +1 s: "
        f"{obs.moving_setpoints_after(1.0)}"
    )


def gap_figures(obs: Observation) -> str:
    return f"largest setpoint gap at the vehicle {1000 * obs.largest_setpoint_gap_s():.0f} ms"


def _loss(pct: int, check: object, expected: str, ci: bool = False) -> Scenario:
    return Scenario(
        f"loss-{pct}",
        f"{pct} % of MAVLink packets lost, each way, the whole flight (mock FaultPlan)",
        expected,
        check,  # type: ignore[arg-type]
        setup=MockSetup(mock_args=("--packet-loss", f"{pct / 100}", "--seed", "1")),
        measure=gap_figures,
        ci=ci,
    )


def _latency(ms: int, jitter_ms: int, check: object, expected: str) -> Scenario:
    return Scenario(
        f"latency-{ms}-jitter-{jitter_ms}",
        f"{ms} ms plus 0-{jitter_ms} ms jitter per packet, each way, the whole flight",
        expected,
        check,  # type: ignore[arg-type]
        setup=MockSetup(mock_args=("--latency-ms", f"{ms}", "--jitter-ms", f"{jitter_ms}")),
        measure=gap_figures,
    )


def _cut(phase: str, seconds: int, check: object, expected: str, ci: bool = False) -> Scenario:
    trigger = in_takeoff() if phase == "takeoff" else in_transit()
    return Scenario(
        f"cut-{seconds}s-{phase}",
        f"MAVLink cut both ways for {seconds} s in the {phase} (relay)",
        expected,
        check,  # type: ignore[arg-type]
        trigger=trigger,
        action=cut_link(float(seconds)),
        measure=stop_figures,
        ci=ci,
    )


def _camera(name: str, injected: str, action: object, check: object, expected: str) -> Scenario:
    return Scenario(
        name,
        injected,
        expected,
        check,  # type: ignore[arg-type]
        # The companion may exit as soon as it commands LAND: from 10 m at PX4's
        # MPC_LAND_SPEED (0.7 m/s) the landing takes 14.3 s, then COM_DISARM_LAND 2 s.
        setup=MockSetup(after_s=20.0),
        trigger=in_transit(),
        action=action,  # type: ignore[arg-type]
        measure=stop_figures,
    )


def _inside(step: str) -> Scenario:
    return Scenario(
        f"exception-in-{step.removesuffix('_step')}",
        f"RuntimeError raised by steps.{step} from the transit on (north of 12 m)",
        "the error ends the flight through the failsafe path: the vehicle is told to "
        "hold; the process exits 1 (an error) with the traceback logged, never by a signal",
        lambda o: o.exit_codes[:1] == (1,) and safe_end(o) and o.stopped_s() is not None,
        setup=MockSetup(inject={"raise_in": step, "north_m": 12.0}),
        # The fault's time is taken 2 m short of where the companion raises (its
        # estimate of north 12 m): at 12 m of truth both, the hold came first once and
        # the vehicle never reached the trigger in OFFBOARD.
        trigger=in_transit(north_m=10.0),
        action=_noop,
        measure=stop_figures,
    )


async def _noop(_rig: object) -> None:
    """The fault is planted in the companion; the trigger only marks its moment."""


ROWS: tuple[Scenario, ...] = (
    Scenario(
        "baseline",
        "nothing",
        "done, exit 0, goal reached, landed and disarmed",
        done,
        measure=gap_figures,
    ),
    _loss(5, done, "done, exit 0 (MAVSDK re-sends commands; setpoints stream at 20 Hz)"),
    _loss(20, done, "done, exit 0"),
    _loss(
        50,
        done_or_aborted_safely,
        "no crash: done (exit 0) or ended by a failsafe (exit 4), the vehicle landed or holding",
    ),
    _latency(100, 50, done, "done, exit 0"),
    _latency(
        500,
        200,
        done_or_aborted_safely,
        "no crash: done (exit 0) or ended by a failsafe (exit 4), the vehicle landed or holding",
    ),
    _cut("takeoff", 2, done, "shorter than the 3 s link-loss threshold: done, exit 0"),
    _cut(
        "takeoff",
        10,
        held,
        "link lost; the take-off finishes on the autopilot; once back: hold, exit 4",
    ),
    _cut(
        "transit",
        2,
        lambda o: aborted(o) and safe_end(o) and o.stopped_s() is not None,
        "no setpoint for 2 s: the autopilot's offboard-loss failsafe (COM_OF_LOSS_T 1 s) "
        "switches to Position and stops the vehicle; no pose either, so perception "
        "stalls; the companion aborts (a hold, or a release if it sees the mode first), "
        "exit 4",
    ),
    _cut(
        "transit",
        10,
        lambda o: held(o) and o.log_has("link lost") and o.moving_setpoints_after(0.0) == 0,
        "link lost: no moving setpoint reaches the vehicle again; the autopilot stops it; "
        "once back: hold, exit 4",
    ),
    Scenario(
        "heartbeat-loss-transit",
        "the vehicle's HEARTBEAT held back for 6 s in the transit, all else flowing",
        "after 3 s without heartbeats the link counts as lost: zero velocity, then hold "
        "once it is back, exit 4",
        lambda o: held(o) and o.log_has("link lost"),
        trigger=in_transit(),
        action=drop_heartbeats(6.0),
        measure=stop_figures,
    ),
    Scenario(
        "pilot-takeover-transit",
        "a ground station on the link switches the vehicle to POSCTL (DO_SET_MODE) in "
        "the transit, as a pilot taking over",
        "the companion sees the vehicle out of offboard for 2 s and releases it: no hold, "
        "no command, exit 4; the vehicle stays in POSCTL where the pilot put it",
        lambda o: aborted(o) and o.log_has("autopilot took over") and end_mode(o) == "POSCTL",
        trigger=in_transit(),
        action=pilot_mode(3),  # PX4 main mode 3: POSCTL
        measure=stop_figures,
        ci=True,
    ),
    Scenario(
        "arm-refused",
        "ARM (MAV_CMD 400) answered DENIED",
        "never armed, never airborne; the mission aborts before take-off, exit 4",
        lambda o: aborted(o) and not o.ever_armed(),
        setup=MockSetup(mock_args=("--refuse", "400")),
        ci=True,
    ),
    Scenario(
        "offboard-refused",
        "DO_SET_MODE (MAV_CMD 176) answered DENIED: OFFBOARD refused after take-off",
        "no transit (stays within 2 m of home); the mission aborts, exit 4; the vehicle "
        "is left holding or landing, not flown",
        lambda o: aborted(o) and safe_end(o) and max(abs(r.north_m) for r in o.rows) < 2.0,
        setup=MockSetup(mock_args=("--refuse", "176")),
    ),
    Scenario(
        "takeoff-unanswered",
        "NAV_TAKEOFF (MAV_CMD 22) never answered",
        "MAVSDK times out; never airborne; the mission aborts, exit 4",
        lambda o: aborted(o) and o.max_altitude_m() < 1.0,
        setup=MockSetup(mock_args=("--ignore", "22")),
    ),
    Scenario(
        "guided-refused-ardupilot",
        "ArduPilot flavour: DO_SET_MODE answered DENIED (GUIDED refused)",
        "never airborne (ArduCopter takes off in GUIDED only); the mission aborts, exit 4",
        lambda o: aborted(o) and o.max_altitude_m() < 1.0,
        setup=MockSetup(flavour="ardupilot", mock_args=("--refuse", "176")),
    ),
    Scenario(
        "sigkill-transit",
        "the companion killed with SIGKILL in the transit",
        "the autopilot's own offboard-loss failsafe (COM_OF_LOSS_T 1 s, then Position) "
        "stops the vehicle within 3 s, less than 8 m further on",
        lambda o: (
            o.exit_codes[:1] == (-9,) and (o.stopped_s() or 99.0) < 3.0 and o.flown_after_m() < 8.0
        ),
        setup=MockSetup(after_s=10.0),
        trigger=in_transit(),
        action=send_signal(signal.SIGKILL),
        measure=stop_figures,
    ),
    Scenario(
        "sigterm-transit",
        "SIGTERM (systemd stop) in the transit",
        "the failsafe path: hold within 1 s, exit 4 (never by the signal)",
        lambda o: held(o) and (o.mode_change_s() or 99.0) < 1.0,
        trigger=in_transit(),
        action=send_signal(signal.SIGTERM),
        measure=stop_figures,
        ci=True,
    ),
    Scenario(
        "crash-restart-armed",
        "SIGKILL in the transit, then the same command line again 3 s later "
        "(systemd Restart=on-failure, RestartSec=3), the vehicle still armed in the air",
        "the restarted companion does not fly the mission again from preflight over a "
        "vehicle in the air: it leaves it holding (or lands it) and exits without a crash",
        lambda o: (
            len(o.exit_codes) == 2
            and o.exit_codes[1] is not None
            and o.exit_codes[1] >= 0
            and safe_end(o)
            and not o.reached_goal()
        ),
        setup=MockSetup(after_s=5.0, limit_s=150.0),
        trigger=in_transit(),
        action=crash_and_restart(),
        measure=lambda o: (
            stop_figures(o)
            + "; restarted companion: "
            + (o.logs[1].splitlines()[-1][:160] if len(o.logs) > 1 and o.logs[1] else "no log")
        ),
    ),
    _camera(
        "camera-dead-transit",
        "the camera stream closed for good in the transit",
        camera_dead(),
        lambda o: aborted(o) and o.landed_disarmed() and (o.first_zero_setpoint_s() or 99) < 1.5,
        "zero velocity within 1.1 s (camera_zero_after_s 1 s), the end action (land) after "
        "10 s without frames, exit 4",
    ),
    _camera(
        "camera-freeze-transit",
        "the camera's picture frozen (one JPEG again and again, headers still advancing)",
        camera_mode("freeze"),
        done,
        "not detected (a frozen picture with fresh stamps is a still scene): done on the "
        "map it has, exit 0",
    ),
    _camera(
        "camera-black-transit",
        "every frame black from the transit on",
        camera_mode("black"),
        done_or_aborted_safely,
        "no crash; black ground is segmented as whatever it looks like: done (exit 0) or a "
        "failsafe (exit 4), the vehicle landed or holding",
    ),
    _camera(
        "camera-garbage-transit",
        "every JPEG replaced by random bytes of its length (parts still well framed)",
        camera_mode("garbage"),
        lambda o: aborted(o) and o.landed_disarmed() and (o.first_zero_setpoint_s() or 99) < 1.5,
        "every part undecodable and dropped: as a dead camera, zero velocity within 1.1 s, "
        "land after 10 s, exit 4",
    ),
    _camera(
        "camera-restart-transit",
        "the camera stream closed and refused for 2 s, then served again",
        camera_restart(2.0),
        done,
        "zero velocity while no frames come (> 1 s), the source reopened, then done, exit 0",
    ),
    _inside("perception_step"),
    _inside("planner_step"),
    Scenario(
        "broker-restart-transit",
        "service mode (mission over MQTT): the broker SIGKILLed in the transit, back 3 s later",
        "the flight goes on to the goal and lands (the broker is not flight-critical); the "
        "service stays up and exits 0 on SIGTERM",
        lambda o: o.reached_goal() and o.landed_disarmed() and o.exit_codes == (0,),
        setup=MockSetup(service=True),
        trigger=in_transit(),
        action=broker_down(3.0),
    ),
    Scenario(
        "broker-loss-transit",
        "service mode: the broker SIGKILLed in the transit, never back",
        "the flight goes on to the goal and lands; the service exits 0 on SIGTERM",
        lambda o: o.reached_goal() and o.landed_disarmed() and o.exit_codes == (0,),
        setup=MockSetup(service=True),
        trigger=in_transit(),
        action=broker_down(None),
    ),
    Scenario(
        "log-disk-full-enospc",
        "the flight log on a 64 KiB tmpfs: ENOSPC once it fills (a full disk), mid-flight",
        "the flight is not put at risk by its log: done or a failsafe ending (exit 0/4/1, "
        "never a signal), the vehicle landed or holding, the error reported",
        lambda o: not o.crashed() and safe_end(o) and o.exit_codes[0] in (0, 1, 4),
        setup=MockSetup(tmpfs_bytes=64 * 1024),
    ),
    Scenario(
        "log-file-size-efbig",
        "RLIMIT_FSIZE 64 KiB on the companion: EFBIG once the log passes it, mid-flight",
        "as a full disk: done or a failsafe ending, never a signal, the vehicle safe",
        lambda o: not o.crashed() and safe_end(o) and o.exit_codes[0] in (0, 1, 4),
        setup=MockSetup(inject={"file_size_limit_bytes": 64 * 1024}),
    ),
    Scenario(
        "log-dev-full",
        "--log /dev/full: every write fails with ENOSPC from the start",
        "refused before arming or flown without a log; never a signal, never armed and left",
        lambda o: not o.crashed() and safe_end(o),
        setup=MockSetup(log_path="/dev/full"),
    ),
    Scenario(
        "clock-jump-forward",
        "the wall clock (time.time) jumps +1 h in the transit (NTP step on a board without RTC)",
        "no effect on the flight (it runs on monotonic and vehicle time): done, exit 0",
        done,
        setup=MockSetup(inject={"clock_jump_s": 3600.0, "north_m": 12.0}),
        trigger=in_transit(),
        action=_noop,
    ),
    Scenario(
        "clock-jump-back",
        "the wall clock jumps -1 h in the transit",
        "no effect on the flight: done, exit 0",
        done,
        setup=MockSetup(inject={"clock_jump_s": -3600.0, "north_m": 12.0}),
        trigger=in_transit(),
        action=_noop,
    ),
    Scenario(
        "low-battery-transit",
        "a 60 mAh battery (BAT1_CAPACITY=60): it falls through 20 % in the transit",
        "the low-battery failsafe: RTL (AUTO.RTL), exit 4, the goal not reached",
        lambda o: aborted(o) and "AUTO.RTL" in o.modes() and o.log_has("low battery"),
        setup=MockSetup(mock_args=("--param", "BAT1_CAPACITY=60")),
    ),
    Scenario(
        "position-stream-silenced",
        "LOCAL_POSITION_NED never sent, even when asked for",
        "preflight refuses (no position): never armed, exit 4 or 1, no crash",
        lambda o: not o.ever_armed() and not o.crashed() and o.exit_codes[0] in (1, 4),
        setup=MockSetup(mock_args=("--silence", "LOCAL_POSITION_NED"), limit_s=90.0),
    ),
)

__all__ = ["ROWS"]
