"""``companion report``: a flight log (:mod:`companion.runtime.flightlog`) as a picture
and a summary.

``companion report LOG --out DIR [--world DIR] [--world-home N,E]`` writes

* ``DIR/report.png``: the trajectory over the final cost map; with ``--world``,
  the trajectory over the world's true labels (unreliable ground outlined,
  segments that end on it drawn red); speed and the cost under the vehicle
  over time, with the mission's transitions marked.
* ``DIR/summary.md``: the figures of :class:`FlightSummary`, the mission
  transitions and the events.

Frames: positions are NED metres from home as the log has them (the
vehicle's estimate). With ``--world``, home sits at world metres
``--world-home`` (north, east; default the world's centre, as the mock
places it), the world frame having x north, y east and its origin at the
images' south-west corner.
"""

from companion.report.command import add_report_parser, write_report
from companion.report.drawing import PANEL_H_PX, PANEL_W_PX, render_report
from companion.report.summary import (
    CostSnapshot,
    Event,
    FlightSummary,
    Track,
    Transition,
    format_summary,
    summarise,
    unreliable_ends,
    world_home,
)

__all__ = [
    "PANEL_H_PX",
    "PANEL_W_PX",
    "CostSnapshot",
    "Event",
    "FlightSummary",
    "Track",
    "Transition",
    "add_report_parser",
    "format_summary",
    "render_report",
    "summarise",
    "unreliable_ends",
    "world_home",
    "write_report",
]
