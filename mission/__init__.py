"""Mission files: parse, validate, describe."""

from mission.model import Geofence, Mission, MissionError, PointNE, load_mission, parse_mission

__all__ = ["Geofence", "Mission", "MissionError", "PointNE", "load_mission", "parse_mission"]
