"""A simulated multicopter autopilot (PX4 or ArduPilot copter) speaking MAVLink 2."""

from sitl_mock.autopilot import Autopilot, AutopilotConfig, Setpoint, StatusText
from sitl_mock.dynamics import KinematicLimits, MotionCommand, VehicleState
from sitl_mock.estimation import EstimateError, EstimationErrorModel, TruthLog, ZeroError
from sitl_mock.faults import FaultPlan, TimeWindow
from sitl_mock.links import LinkSpec
from sitl_mock.modes import Behaviour, Flavour, Mode
from sitl_mock.services import HandlerError, MavlinkServices
from sitl_mock.testing import (
    ClientEndpoint,
    HandlerCrashed,
    RunningMock,
    VehicleThread,
    mock_vehicle,
)
from sitl_mock.vehicle import MockVehicle, VehicleConfig

__all__ = [
    "Autopilot",
    "AutopilotConfig",
    "Behaviour",
    "ClientEndpoint",
    "EstimateError",
    "EstimationErrorModel",
    "FaultPlan",
    "Flavour",
    "HandlerCrashed",
    "HandlerError",
    "KinematicLimits",
    "LinkSpec",
    "MavlinkServices",
    "MockVehicle",
    "Mode",
    "MotionCommand",
    "RunningMock",
    "Setpoint",
    "StatusText",
    "TimeWindow",
    "TruthLog",
    "VehicleConfig",
    "VehicleState",
    "VehicleThread",
    "ZeroError",
    "mock_vehicle",
]
