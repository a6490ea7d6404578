"""What the application makes of the mission's own settings: planner weights, cost
overrides, failsafe settings, and a global-frame mission placed about the EKF origin."""

from __future__ import annotations

import asyncio
import math
from dataclasses import replace
from pathlib import Path
from typing import Any, cast

import pytest

from companion.core.taxonomy import INDEX
from companion.entry import local_mission
from companion.errors import ConfigError
from companion.link import LinkConfig, VehicleLink
from companion.mapping.costs import get_profile
from companion.planning.critic_weights import objective_weights
from companion.planning.global_planner import GlobalConfig
from companion.runtime.app import Application
from companion.runtime.config import AppConfig, FailsafeConfig
from companion.runtime.mission_setup import mission_app_config, mission_profile, planner_config
from companion.runtime.run_types import RunOptions
from companion.runtime.telemetry import VehicleTelemetry
from mission.model import load_mission, parse_mission

ROOT = Path(__file__).resolve().parents[3]
EXAMPLES = ROOT / "mission" / "examples"


def test_planner_weights_override_only_what_they_set() -> None:
    m = parse_mission(
        "name: w\ngoal: [10, 10]\ncruise_m_s: 5\n"
        "planner_weights: {heading: 3.5, discount_per_s: 0.1}\n"
    )
    cfg = planner_config(m)
    base = objective_weights("progress", 5.0, GlobalConfig().cost_weight)
    assert cfg.dwa.weights == replace(base, heading=3.5)
    assert cfg.local.critic_weights.exposure == base.exposure == 100.0  # k 20 x 5 m/s
    assert cfg.dwa.discount_per_s == 0.1
    plain = planner_config(parse_mission("name: w\ngoal: [10, 10]\ncruise_m_s: 5\n"))
    assert plain.dwa.weights is None and plain.dwa.discount_per_s == 0.2
    assert plain.local.critic_weights == base


def test_cost_overrides_change_only_their_classes() -> None:
    m = parse_mission(
        "name: c\ngoal: [10, 10]\ncost_profile: baxall\ncost_overrides: {grass: 0.6, car: 0.2}\n"
    )
    profile, base = mission_profile(m), get_profile("baxall")
    changed = {i for i in range(len(base.costs)) if profile.costs[i] != base.costs[i]}
    assert changed == {INDEX["grass"], INDEX["car"]}
    assert (profile.costs[INDEX["grass"]], profile.costs[INDEX["car"]]) == (0.6, 0.2)
    assert profile.shadow_classes == base.shadow_classes and not profile.costs.flags.writeable
    assert mission_profile(parse_mission("name: c\ngoal: [1, 1]\n")) is get_profile("default")


def test_failsafe_settings_go_over_the_applications() -> None:
    config = AppConfig(failsafe=FailsafeConfig(link_wait_s=12.0, low_battery_pct=15.0))
    m = parse_mission(
        "name: f\ngoal: [1, 1]\nfailsafe: {low_battery_pct: 35, camera_end_after_s: 20}\n"
    )
    fs = mission_app_config(config, m).failsafe
    assert (fs.low_battery_pct, fs.camera_end_after_s, fs.link_wait_s) == (35.0, 20.0, 12.0)
    assert mission_app_config(config, parse_mission("name: f\ngoal: [1, 1]\n")) is config
    # The combination must still be a valid FailsafeConfig: named by its field.
    short = parse_mission("name: f\ngoal: [1, 1]\nfailsafe: {camera_end_after_s: 0.5}\n")
    with pytest.raises(ConfigError) as info:
        mission_app_config(config, short)
    assert info.value.field == "failsafe.camera_end_after_s"


def _app(mission_text: str) -> Application:
    options = RunOptions("udpin://127.0.0.1:1", "unused-camera", parse_mission(mission_text))
    nothing = cast(Any, None)
    return Application(options, nothing, nothing, nothing, nothing, None, None)


def test_the_application_flies_the_missions_settings() -> None:
    app = _app(
        "name: a\ngoal: [10, 10]\ncost_overrides: {water: 0.3}\nfailsafe: {low_battery_pct: 40}\n"
    )
    assert app.config.failsafe.low_battery_pct == 40.0
    assert app.profile.costs[INDEX["water"]] == 0.3


def test_the_application_refuses_an_unplaced_global_mission() -> None:
    with pytest.raises(ConfigError) as info:
        _app("name: g\nframe: global\ngoal: [51.57, -0.14]\n")
    assert info.value.field == "mission.frame"


@pytest.mark.integration
async def test_a_global_mission_is_placed_about_the_vehicles_ekf_origin() -> None:
    """Against the mock over the Baxall world with home at world (10, 10) m: the
    global example, placed from the vehicle's own telemetry, is the local one."""
    from sitl_mock import LinkSpec, VehicleConfig, mock_vehicle

    config = VehicleConfig(
        links=(LinkSpec("tcpin", "127.0.0.1", 0),),  # replaced by mock_vehicle's own
        world=ROOT / "sitl_mock" / "worlds" / "baxall",
        world_home_ne_m=(10.0, 10.0),
        drift=False,
    )
    glob = load_mission(EXAMPLES / "baxall-crossing-global.yaml")
    async with (
        mock_vehicle("px4", tcp_links=0, config=config) as mock,
        VehicleLink(LinkConfig(mock.endpoints[0].mavsdk_url, stream_timeout_s=20.0)) as link,
    ):
        vehicle = VehicleTelemetry(link)
        async with asyncio.TaskGroup() as tg:
            readers = [tg.create_task(coro, name=name) for name, coro in vehicle.tasks()]
            try:
                placed = await local_mission(glob, link, vehicle.poses, timeout_s=10.0)
            finally:
                for task in readers:
                    task.cancel()
    local = load_mission(EXAMPLES / "baxall-crossing.yaml")
    assert placed.frame == "local_ned"
    assert (
        math.hypot(placed.goal.north_m - local.goal.north_m, placed.goal.east_m - local.goal.east_m)
        < 0.05
    )
    assert placed.geofence is not None and local.geofence is not None
    for a, b in zip(placed.geofence.polygon, local.geofence.polygon, strict=True):
        assert math.hypot(a.north_m - b.north_m, a.east_m - b.east_m) < 0.05
    # A local mission is flown as it is, without waiting for anything.
    assert await local_mission(local, cast(Any, None), vehicle.poses) is local


class _RecordingAutopilot:
    """What the failsafe path commands, in order."""

    def __init__(self) -> None:
        self.calls: list[str] = []

    async def end_action(self, action: str) -> None:
        self.calls.append(action)

    async def hold(self, reason: str) -> None:
        self.calls.append("hold")


@pytest.mark.parametrize(
    ("failsafe", "expected"), [("", ["rtl"]), ("{low_battery_action: land}", ["land"])]
)
async def test_the_low_battery_action_is_the_missions(failsafe: str, expected: list[str]) -> None:
    text = "name: a\ngoal: [10, 10]\n" + (f"failsafe: {failsafe}\n" if failsafe else "")
    app = _app(text)
    autopilot = _RecordingAutopilot()
    app.autopilot = cast(Any, autopilot)
    app.runner.request_low_battery("battery at 12 %")
    interrupt = app.runner._interrupt
    assert interrupt is not None
    await app.runner._act(interrupt)
    assert autopilot.calls == expected
    assert app.runner.landing  # nothing may turn it into a hover now


@pytest.mark.parametrize("after", ["hold", "rtl", "land"])
async def test_the_link_lost_action_once_the_link_is_back(after: str) -> None:
    from companion.runtime.mission_runner import Phase

    app = _app(f"name: a\ngoal: [10, 10]\nfailsafe: {{link_lost_action: {after}}}\n")
    app.telemetry = VehicleTelemetry(cast(Any, None))
    app.telemetry.connected = True  # back at once
    autopilot = _RecordingAutopilot()
    app.autopilot = cast(Any, autopilot)
    app.runner.phase = Phase.TRANSIT
    app.runner.notify_link_lost()
    interrupt = app.runner._interrupt
    assert interrupt is not None
    await app.runner._act(interrupt)
    assert autopilot.calls == [after]


def test_failsafe_actions_are_checked() -> None:
    from mission.model import MissionRejected

    with pytest.raises(MissionRejected) as info:
        parse_mission("name: a\ngoal: [1, 1]\nfailsafe: {low_battery_action: hold}\n")
    assert "failsafe.low_battery_action" in [str(e.path) for e in info.value.errors]
    with pytest.raises(ConfigError) as bad:
        FailsafeConfig(link_lost_action="orbit")
    assert bad.value.field == "failsafe.link_lost_action"
