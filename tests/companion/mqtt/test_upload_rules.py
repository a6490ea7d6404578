"""Every rule that can refuse a mission at its start refuses it at its upload: the
mission's failsafe settings over the vehicle's (``check_mission``), each case
checked against the start's own set-up (``mission_app_config``, what the
Application builds its settings with) so that the two cannot drift apart."""

from __future__ import annotations

import pytest

from companion.errors import ConfigError
from companion.mqtt.control import MissionControl
from companion.runtime.app import mission_app_config
from companion.runtime.config import AppConfig, FailsafeConfig
from mission.model import parse_mission_payload

DEFAULTS = AppConfig()  # camera_zero_after_s 1 s
QUICK_ZERO = AppConfig(failsafe=FailsafeConfig(camera_zero_after_s=0.2))


def mission_with(failsafe: str) -> bytes:
    return f"name: rules\ngoal: [20, 0]\nfailsafe: {failsafe}\n".encode()


# (the mission's failsafe mapping, the vehicle's settings, the path refused or None).
# Hand-worked: camera_end_after_s must be longer than the vehicle's camera_zero_after_s
# (1 s by default, 0.2 s in QUICK_ZERO); a start needs the battery more than 5 % above
# low_battery_pct, and no battery is above 100 %, so the level must stay below 95.
CASES = [
    ("{camera_end_after_s: 0.5}", DEFAULTS, "failsafe.camera_end_after_s"),
    ("{camera_end_after_s: 1.0}", DEFAULTS, "failsafe.camera_end_after_s"),
    ("{camera_end_after_s: 1.5}", DEFAULTS, None),
    ("{camera_end_after_s: 0.5}", QUICK_ZERO, None),
    ("{camera_end_after_s: 0.2}", QUICK_ZERO, "failsafe.camera_end_after_s"),
    ("{low_battery_pct: 95}", DEFAULTS, "failsafe.low_battery_pct"),
    ("{low_battery_pct: 99.5}", DEFAULTS, "failsafe.low_battery_pct"),
    ("{low_battery_pct: 94.5}", DEFAULTS, None),
]


@pytest.mark.parametrize(("failsafe", "config", "refused"), CASES)
async def test_an_upload_is_refused_for_what_its_start_would_refuse(
    failsafe: str, config: AppConfig, refused: str | None
) -> None:
    payload = mission_with(failsafe)
    mission = parse_mission_payload(payload)  # the document alone is valid
    try:
        mission_app_config(config, mission)
        at_start = None
    except ConfigError as exc:
        at_start = exc.field
    assert at_start == refused  # the start's own set-up, as the case says

    control = MissionControl(config)
    ack = await control.upload(payload)
    if refused is None:
        assert ack.accepted, ack
        assert control.loaded is not None and control.loaded.mission_id == "rules"
    else:
        assert not ack.accepted
        assert [e.path for e in ack.errors] == [refused], ack
        assert control.loaded is None  # a refused upload changes nothing


async def test_the_refusal_says_the_vehicles_own_setting() -> None:
    ack = await MissionControl(QUICK_ZERO).upload(mission_with("{camera_end_after_s: 0.1}"))
    assert not ack.accepted
    assert ack.errors[0].reason == "must be longer than camera_zero_after_s (0.2 s)"
