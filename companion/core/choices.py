"""The names a mission or a setting chooses from: one definition of each list.

Each list is a ``Literal`` type (what mypy checks) and the tuple of its values
(what a validator, a command line's ``choices`` and the mission schema's ``enum``
read), the tuple taken from the type. The mission schema (``mission/``), the
application's settings (:mod:`companion.runtime.config`), the planner, the cost
profiles and the segmenter import them from here: the core is the one layer all
of them may import.

Three lists of actions look alike and differ on purpose, so each says which it
is: :data:`END_ACTIONS` (once the goal is reached), :data:`LINK_LOST_ACTIONS`
(once MAVLink is back after a loss) and :data:`LOW_BATTERY_ACTIONS` (at the
low-battery level: no hold, the vehicle must come down).
"""

from __future__ import annotations

from typing import Literal, get_args

PlannerKind = Literal["dwa", "semantic-dwa", "hierarchical"]
"""``dwa`` (the classic local planner), ``semantic-dwa`` (with the semantic critics),
``hierarchical`` (a global path over the cost map, followed by the semantic DWA)."""
PLANNER_KINDS: tuple[PlannerKind, ...] = get_args(PlannerKind)

CostProfileName = Literal["default", "baxall", "singapore", "paper-literal"]
"""The class-cost tables of :data:`companion.planning.costs.PROFILES`."""
COST_PROFILES: tuple[CostProfileName, ...] = get_args(CostProfileName)

EndAction = Literal["land", "rtl", "hold"]
"""What the vehicle does once a mission's goal is reached."""
END_ACTIONS: tuple[EndAction, ...] = get_args(EndAction)

LinkLostAction = Literal["hold", "rtl", "land"]
"""What the vehicle is told once MAVLink is back after a loss (``hold`` aborts the
mission); what the runner can really command."""
LINK_LOST_ACTIONS: tuple[LinkLostAction, ...] = get_args(LinkLostAction)

LowBatteryAction = Literal["rtl", "land"]
"""What the vehicle is told at the low-battery level (return to launch, or land
where it is)."""
LOW_BATTERY_ACTIONS: tuple[LowBatteryAction, ...] = get_args(LowBatteryAction)

SegmentationBackend = Literal["onnx", "torch"]
"""``onnx`` (ONNX Runtime: what runs on a companion board) or ``torch``."""
SEGMENTATION_BACKENDS: tuple[SegmentationBackend, ...] = get_args(SegmentationBackend)

GateKind = Literal["learned", "always"]
"""The application's keyframe gate: ``learned`` (the gate's weights) or ``always``
(segment every frame). The evaluation compares more (``simtools.evaluation``)."""
GATE_KINDS: tuple[GateKind, ...] = get_args(GateKind)

UnseenCost = Literal["seen-mean", "prior"]
"""How the map prices never-seen ground (``costmap.unseen_cost``): ``seen-mean`` the
running mean of what has been seen on this site, ``prior`` a flat base rate."""
UNSEEN_COSTS: tuple[UnseenCost, ...] = get_args(UnseenCost)

__all__ = [
    "COST_PROFILES",
    "END_ACTIONS",
    "GATE_KINDS",
    "LINK_LOST_ACTIONS",
    "LOW_BATTERY_ACTIONS",
    "PLANNER_KINDS",
    "SEGMENTATION_BACKENDS",
    "UNSEEN_COSTS",
    "CostProfileName",
    "EndAction",
    "GateKind",
    "LinkLostAction",
    "LowBatteryAction",
    "PlannerKind",
    "SegmentationBackend",
    "UnseenCost",
]
