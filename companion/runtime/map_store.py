"""Where a flight's maps come from and go: the prior file, the final map next to the log,
the site's map in the maps directory.

* The prior: ``--site-map FILE`` when given, else the site's map
  ``<maps-dir>/<site>.npz`` when there is one (the site: the mission's
  ``site_map`` name, else its name as a site name: :attr:`mission.model.Mission.site`).
  A mission naming a site on a companion without a maps directory is refused
  (:func:`check_site`): it asked for a prior that cannot be had.
* After the mission (:func:`keep_maps`): what the flight's camera added (its priors
  taken out) goes next to the flight log as ``<log stem>.<mission id>.map.npz``
  (``.2``, ``.3``... before ``.map.npz`` when that exists: a service flies many
  missions into one log), and is merged into the site's map
  (:func:`companion.mapping.site_prior.merge`).

Only names made here reach the file system: the site name is checked by the
mission's schema and again here, so an upload cannot name another file.
"""

from __future__ import annotations

import re
from dataclasses import dataclass
from pathlib import Path

from companion.errors import ConfigError
from companion.mapping.site_map import SiteMap, load_site_map, save_site_map
from companion.mapping.site_prior import merge
from mission.model import SITE_NAME_PATTERN, Mission, site_key


def check_site(mission: Mission, maps_dir: Path | None) -> None:
    """Refuse a mission that names a site when no maps directory is kept."""
    if mission.site_map is not None and maps_dir is None:
        raise ConfigError(
            "mission.site_map",
            f"names site {mission.site_map!r}, but this companion keeps no site maps (--maps-dir)",
        )


def site_map_path(maps_dir: Path, site: str) -> Path:
    """``<maps_dir>/<site>.npz``; ``site`` must be a site name (never a path)."""
    if not re.match(SITE_NAME_PATTERN, site):
        raise ConfigError("mission.site_map", f"{site!r} is not a site name")
    return maps_dir / f"{site}.npz"


def prior_path(mission: Mission, site_map: Path | None, maps_dir: Path | None) -> Path | None:
    """The saved map a flight starts from: ``site_map`` (``--site-map``), else the site's
    map when it exists; None: no saved prior."""
    if site_map is not None:
        return site_map
    if maps_dir is None:
        return None
    path = site_map_path(maps_dir, mission.site)
    return path if path.is_file() else None


def final_map_path(log_path: Path, mission_id: str) -> Path:
    """A new file next to the log for this flight's map (never one that exists)."""
    stem = f"{log_path.stem}.{site_key(mission_id)}"
    path = log_path.with_name(f"{stem}.map.npz")
    k = 2
    while path.exists():
        path = log_path.with_name(f"{stem}.{k}.map.npz")
        k += 1
    return path


@dataclass(frozen=True)
class Kept:
    """Where a flight's map went: the file next to the log and the site's map (None:
    not written), and why the site's map could not be read (None: it could)."""

    final: Path | None
    site: Path | None
    unreadable_site: str | None = None


def keep_maps(
    flight: SiteMap, mission: Mission, log_path: Path | None, maps_dir: Path | None
) -> Kept:
    """Write the flight's map next to the log and merge it into the site's (blocking
    file I/O: run it off the event loop). A site map that cannot be read is replaced
    by the flight's, and the reason returned."""
    final = None
    if log_path is not None:
        final = final_map_path(log_path, mission.mission_id)
        save_site_map(final, flight)
    if maps_dir is None:
        return Kept(final, None)
    maps_dir.mkdir(parents=True, exist_ok=True)
    path = site_map_path(maps_dir, mission.site)
    old, why = None, None
    if path.is_file():
        try:
            old = load_site_map(path)
        except ConfigError as exc:
            why = str(exc)
    save_site_map(path, merge(old, flight))
    return Kept(final, path, why)


__all__ = ["Kept", "check_site", "final_map_path", "keep_maps", "prior_path", "site_map_path"]
