"""What one ``companion run`` takes (:class:`RunOptions`) and gives back (:class:`RunResult`).

A leaf of the runtime: the task graph (:mod:`companion.runtime.app`), the MQTT
service (:mod:`companion.mqtt.service`) and the process entry
(:mod:`companion.entry`) all name these types.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

from companion.runtime.config import AppConfig
from mission.model import Mission


@dataclass(frozen=True)
class RunOptions:
    """What one ``companion run`` flies.

    Attributes:
        connect_url: MAVSDK URL of the autopilot.
        camera_source: what OpenCV opens, or an MJPEG URL.
        mission: the validated mission; None flies only what arrives over MQTT
            (``config.mqtt.broker_url`` must then be set).
        config: application settings.
        world: a site map used as the prior for unseen cells (its true labels) and
            for obstacles (its building heights); None starts from the prior cost.
        site_map: a saved map (``.npz``, :mod:`companion.mapping.site_map`) to start
            from as the prior (``--site-map``); None: the site's map in ``maps_dir``
            when there is one.
        maps_dir: where one map per site is kept (``<site>.npz``), read before and
            merged into after each mission; None: no site maps.
        log_path: the MCAP flight log; None writes none.
        link_stream_timeout_s: how long the link waits for each telemetry stream.
    """

    connect_url: str
    camera_source: str
    mission: Mission | None
    config: AppConfig = field(default_factory=AppConfig)
    world: Path | None = None
    log_path: Path | None = None
    site_map: Path | None = None
    maps_dir: Path | None = None
    link_stream_timeout_s: float = 60.0


@dataclass(frozen=True)
class RunResult:
    """What the run did. Distances metres, times milliseconds where named so."""

    mission_state: str
    reached: bool
    flight_m: float
    frames: int
    keyframes: int
    perception_ms_p50: float | None
    setpoint_gap_ms_max: float | None
    frames_dropped: int
    events: tuple[str, ...]

    @classmethod
    def idle(cls) -> RunResult:
        """The result of a service that flew no mission."""
        return cls("idle", False, 0.0, 0, 0, None, None, 0, ())

    def line(self) -> str:
        """The last line ``companion run`` prints."""

        def opt(x: float | None) -> str:
            return "nan" if x is None else f"{x:.1f}"

        return (
            f"mission={self.mission_state} reached={str(self.reached).lower()} "
            f"flight_m={self.flight_m:.1f} keyframes={self.keyframes}/{self.frames} "
            f"perception_ms_p50={opt(self.perception_ms_p50)} "
            f"setpoint_gap_ms_max={opt(self.setpoint_gap_ms_max)}"
        )


__all__ = ["RunOptions", "RunResult"]


@dataclass(frozen=True)
class Progress:
    """How far the flying mission is. None: no mission flying (or no pose yet)."""

    distance_to_goal_m: float | None
    distance_to_target_m: float | None
    targets_done: int
    targets_total: int
