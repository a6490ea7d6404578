"""Companion computer that keeps a UAV out of places where its localisation fails."""

from companion.errors import CompanionError, ConfigError, LinkError, ModelError, VehicleRefused

__all__ = ["CompanionError", "ConfigError", "LinkError", "ModelError", "VehicleRefused"]
__version__ = "0.1.0"
