"""A row of the fault matrix: what is injected, what is expected, how it is judged.

A :class:`Scenario` is declarative: its name, the fault in words, the outcome
expected in words, where it runs (``mock`` or ``arducopter``), how it is set up
(:class:`~simtools.faults.rig.MockSetup`), when and what is injected (a trigger on
the vehicle's state and an action), ``check`` (the expected outcome as a predicate
on the :class:`~simtools.faults.observe.Observation`) and ``measure`` (the row's
own figures, beside the common :func:`~simtools.faults.observe.summary`).
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Literal

from simtools.faults.observe import Observation
from simtools.faults.rig import Action, MockSetup, Trigger

Autopilot = Literal["mock", "arducopter"]


def _nothing(_obs: Observation) -> str:
    return ""


@dataclass(frozen=True)
class Scenario:
    """One row (see the module). ``ci``: in the CI subset."""

    name: str
    injected: str
    expected: str
    check: Callable[[Observation], bool]
    autopilot: Autopilot = "mock"
    setup: MockSetup = field(default_factory=MockSetup)
    trigger: Trigger | None = None
    action: Action | None = None
    measure: Callable[[Observation], str] = _nothing
    ci: bool = False

    def __post_init__(self) -> None:
        if not self.name or " " in self.name:
            raise ValueError(f"Scenario.name: one word, got {self.name!r}")
        if self.trigger is not None and self.action is None:
            raise ValueError(f"Scenario {self.name}: a trigger without an action")


@dataclass(frozen=True)
class Verdict:
    """A scenario's measured outcome: passed (the check held), the figures."""

    scenario: Scenario
    passed: bool
    measured: str
    wall_s: float


__all__ = ["Autopilot", "Scenario", "Verdict"]
