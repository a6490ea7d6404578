"""The errors of a mission document: where (a field path) and why."""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass


class MissionError(ValueError):
    """A mission file that cannot be flown. ``field`` names where, ``reason`` why."""

    def __init__(self, field: str, reason: str) -> None:
        super().__init__(f"{field}: {reason}")
        self.field = field
        self.reason = reason


@dataclass(frozen=True)
class FieldError:
    """One problem of a document: ``path`` like ``goal.north_m``, ``no_fly[0]``,
    ``waypoints[2][1]``, or ``<document>`` for the document as a whole."""

    path: str
    reason: str


class MissionRejected(MissionError):
    """A refused document with every problem found (``errors``); ``field`` and
    ``reason`` are the first one's."""

    def __init__(self, errors: Sequence[FieldError]) -> None:
        errs = tuple(errors) or (FieldError("<document>", "rejected"),)
        super().__init__(errs[0].path, errs[0].reason)
        self.errors: tuple[FieldError, ...] = errs
        self.args = ("; ".join(f"{e.path}: {e.reason}" for e in errs),)


def reject(path: str, reason: str) -> MissionRejected:
    """A refusal with one error."""
    return MissionRejected((FieldError(path, reason),))


__all__ = ["FieldError", "MissionError", "MissionRejected", "reject"]
