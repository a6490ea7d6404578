"""Stand-ins shared by the runtime's tests: an Application built without a vehicle, and
a planner command."""

from __future__ import annotations

import math
from typing import Any, cast

from companion.runtime.app import Application
from companion.runtime.config import AppConfig
from companion.runtime.run_types import RunOptions
from companion.runtime.steps import Command
from mission.model import parse_mission

MISSION_YAML = """
name: setpoint-policy
altitude_m: 15.0
cruise_m_s: 3.0
planner: semantic-dwa
cost_profile: default
goal: {north_m: 30.0, east_m: 20.0}
end_action: hold
"""


def make_app(config: AppConfig) -> Application:
    """An Application with stand-ins for everything setpoint_for does not touch."""
    mission = parse_mission(MISSION_YAML)
    options = RunOptions("udpin://127.0.0.1:1", "unused-camera", mission, config)
    nothing = cast(Any, None)
    return Application(options, nothing, nothing, nothing, nothing, None, None)


def command(forward_m_s: float, yaw_deg_s: float, issued_s: float) -> Command:
    return Command(forward_m_s, math.radians(yaw_deg_s), issued_s, admissible=True)
