"""The companion's exceptions: one flat set, each with structured attributes."""

from __future__ import annotations


class CompanionError(Exception):
    """Base of every error the companion raises on purpose."""


class ConfigError(CompanionError, ValueError):
    """Configuration that cannot be used. ``field`` names it, ``reason`` says why."""

    def __init__(self, field: str, reason: str) -> None:
        super().__init__(f"{field}: {reason}")
        self.field = field
        self.reason = reason


class LinkError(CompanionError):
    """The vehicle could not be reached or was lost. ``url`` is the link."""

    def __init__(self, url: str, reason: str) -> None:
        super().__init__(f"{url}: {reason}")
        self.url = url
        self.reason = reason


class VehicleRefused(CompanionError):
    """The autopilot refused a request. ``action`` is what was asked, ``result`` its answer."""

    def __init__(self, action: str, result: str) -> None:
        super().__init__(f"{action} refused: {result}")
        self.action = action
        self.result = result


class ModelError(CompanionError):
    """Model weights missing, corrupt or of the wrong shape. ``path`` is the file."""

    def __init__(self, path: str, reason: str) -> None:
        super().__init__(f"{path}: {reason}")
        self.path = path
        self.reason = reason
