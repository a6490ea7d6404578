"""Fault injection: what the mock does wrong on purpose.

A :class:`FaultPlan` is immutable. The running vehicle holds one and swaps it
whole (from the command line at start, or from Python at any time), so a test
never sees half of a change.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field


@dataclass(frozen=True)
class TimeWindow:
    """A span of vehicle time, seconds since the mock started. ``end_s`` may be inf."""

    start_s: float
    end_s: float = math.inf

    def __post_init__(self) -> None:
        if not (math.isfinite(self.start_s) and self.start_s >= 0):
            raise ValueError(f"TimeWindow.start_s: must be finite and >= 0, got {self.start_s}")
        if not self.end_s > self.start_s:
            raise ValueError(
                f"TimeWindow.end_s: must be after start_s ({self.start_s}), got {self.end_s}"
            )

    def contains(self, t_s: float) -> bool:
        return self.start_s <= t_s < self.end_s

    @classmethod
    def parse(cls, text: str) -> TimeWindow:
        """``START:DURATION`` in seconds, or ``START:`` for open-ended."""
        start_text, _, duration_text = text.partition(":")
        try:
            start = float(start_text)
            end = start + float(duration_text) if duration_text else math.inf
        except ValueError as exc:
            raise ValueError(f"time window {text!r}: expected START:DURATION in seconds") from exc
        return cls(start, end)


_MAX_MESSAGE_ID = 0xFFFFFF  # MAVLink 2 message ids are 24 bits


def _in_any(windows: tuple[TimeWindow, ...], t_s: float) -> bool:
    return any(w.contains(t_s) for w in windows)


@dataclass(frozen=True)
class FaultPlan:
    """Faults applied to every link of the vehicle.

    Attributes:
        packet_loss: probability in [0, 1) that any one packet, either way, is lost.
        latency_s: delay added to every packet, either way, seconds.
        jitter_s: a further delay drawn uniformly from [0, jitter_s) for each packet,
            seconds; packets may then arrive out of order, as on a real radio link.
        link_cuts: windows in which nothing passes either way.
        heartbeat_outages: windows in which no HEARTBEAT is sent (all else is).
        refused_commands: MAV_CMD ids answered with MAV_RESULT_DENIED.
        ignored_commands: MAV_CMD ids received but never answered.
        silenced_messages: MAVLink message ids never sent on any link, not even
            when a client asks for them (SET_MESSAGE_INTERVAL, REQUEST_MESSAGE,
            REQUEST_DATA_STREAM are still accepted): a stream that never arrives.
            Stored sorted and without repeats.
        seed: seed of the loss draw, so lossy runs repeat.
    """

    packet_loss: float = 0.0
    latency_s: float = 0.0
    jitter_s: float = 0.0
    link_cuts: tuple[TimeWindow, ...] = ()
    heartbeat_outages: tuple[TimeWindow, ...] = ()
    refused_commands: frozenset[int] = field(default_factory=frozenset)
    ignored_commands: frozenset[int] = field(default_factory=frozenset)
    silenced_messages: tuple[int, ...] = ()
    seed: int = 0

    def __post_init__(self) -> None:
        if not 0.0 <= self.packet_loss < 1.0:
            raise ValueError(f"FaultPlan.packet_loss: must be in [0, 1), got {self.packet_loss}")
        if not (math.isfinite(self.latency_s) and self.latency_s >= 0.0):
            raise ValueError(f"FaultPlan.latency_s: must be finite and >= 0, got {self.latency_s}")
        if not (math.isfinite(self.jitter_s) and self.jitter_s >= 0.0):
            raise ValueError(f"FaultPlan.jitter_s: must be finite and >= 0, got {self.jitter_s}")
        overlap = self.refused_commands & self.ignored_commands
        if overlap:
            raise ValueError(f"FaultPlan: commands {sorted(overlap)} are both refused and ignored")
        bad = [m for m in self.silenced_messages if not 0 <= m <= _MAX_MESSAGE_ID]
        if bad:
            raise ValueError(
                f"FaultPlan.silenced_messages: {bad} are not MAVLink message ids "
                f"(0..{_MAX_MESSAGE_ID})"
            )
        object.__setattr__(self, "silenced_messages", tuple(sorted(set(self.silenced_messages))))

    def delay_s(self, draw: float) -> float:
        """The delay of one packet, seconds, for ``draw`` uniform in [0, 1)."""
        return self.latency_s + draw * self.jitter_s

    def link_cut(self, t_s: float) -> bool:
        return _in_any(self.link_cuts, t_s)

    def heartbeat_stopped(self, t_s: float) -> bool:
        return _in_any(self.heartbeat_outages, t_s)

    def silenced(self, msg_id: int) -> bool:
        """Whether message ``msg_id`` is never to be sent."""
        return msg_id in self.silenced_messages


def close_windows(windows: tuple[TimeWindow, ...], t_s: float) -> tuple[TimeWindow, ...]:
    """The windows with any still open at ``t_s`` ended there (empty ones dropped)."""
    out: list[TimeWindow] = []
    for w in windows:
        if w.start_s >= t_s:
            continue
        out.append(TimeWindow(w.start_s, min(w.end_s, t_s)) if w.end_s > t_s else w)
    return tuple(out)
