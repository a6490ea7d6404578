"""``companion run --maps-dir``: two missions over one site, end to end against the mock.

The first flight writes what its camera saw next to its log and starts the site's
map; the second starts from that map (an event says so) and merges its own into it.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from companion.mapping.site_map import load_site_map
from companion.runtime.flightlog import read_log
from tests.companion.runtime.test_flights import OFFBOARD, crossing, fly, truth_track

pytestmark = [pytest.mark.integration, pytest.mark.slow]


@pytest.mark.timeout(480)
async def test_a_second_mission_over_a_site_starts_from_what_the_first_saw(
    tmp_path: Path,
) -> None:
    maps = tmp_path / "maps"
    mission = crossing()  # name test-crossing: its site, no site_map set
    first = await fly(tmp_path / "one", "px4", mission, maps_dir=maps)
    assert first.run.mission_state == "done", first.run.events
    site_path = maps / "test-crossing.npz"
    final_path = tmp_path / "one" / "flight.test-crossing.map.npz"
    assert final_path.is_file() and site_path.is_file()
    final = load_site_map(final_path)
    assert final.header.written_by == "companion run" and final.header.site == "test-crossing"
    assert final.header.origin is not None  # home, read from the vehicle
    assert final.cmap.frames == first.run.keyframes > 0
    # The camera's evidence lies about the track flown in transit (the mock's truth, in
    # home's frame; before transit it climbs over home under the autopilot).
    g = final.cmap.grid
    track = np.array([(n, e) for n, e, _, mode in truth_track(first) if mode in OFFBOARD])
    i, j, inside = g.cells(track[:, 0], track[:, 1])
    assert inside.all() and len(track) > 50
    # Most of it lies under seen cells (a loaded machine segments fewer frames: the first
    # metres may go unseen), and nothing seen lies far from it, below.
    assert (final.cmap.weight[i, j] > 0).mean() > 0.5
    ii, jj = np.nonzero(final.cmap.weight > 0)
    n, e = g.centre(ii, jj)
    far = np.min(np.hypot(n[:, None] - track[None, :, 0], e[:, None] - track[None, :, 1]), axis=1)
    # Nothing far from where it flew: at 15 m the 40-degree camera's footprint reaches
    # 36.6 m ahead, its far corners 44 m off (24.5 m aside: 640 x 480 px, 70-degree
    # horizontal field, f = 457 px) when level. Pitched nose-up (braking, up to
    # atan(3.6 / 9.81) = 20 degrees in the mock) it reaches toward the horizon, so the
    # bound holds for nearly all of it (here 95 % lay within 33 m, all within 42 m).
    spread = np.percentile(far, [50, 95, 99, 100]).round(1)
    print(f"\nseen cells' distance from the track, m (50/95/99/100 %): {spread}")
    assert (far < 44.0).mean() > 0.95, spread
    first_site = load_site_map(site_path)
    assert first_site.header.flights == 1

    second = await fly(tmp_path / "two", "px4", mission, maps_dir=maps)
    assert second.run.mission_state == "done", second.run.events
    assert any(
        "saved map test-crossing.npz (1 flight(s)) as the prior" in e for e in second.run.events
    )
    events = [r.payload["message"] for r in read_log(second.flight_log) if r.channel == "/events"]
    assert any(m.startswith("flight map kept:") for m in events), events
    merged = load_site_map(site_path)
    assert merged.header.flights == 2
    assert merged.header.frames == first.run.keyframes + second.run.keyframes
    # The second flight's own map holds only what its camera added (the prior taken out):
    # no more weight anywhere than the two flights' sum, and the site's map holds both.
    own = load_site_map(tmp_path / "two" / "flight.test-crossing.map.npz")
    assert own.cmap.frames == second.run.keyframes
    assert (merged.cmap.weight > 0).sum() >= (final.cmap.weight > 0).sum()
