"""A :class:`~.schema.Mission` written back as mission YAML (``type: mission``,
``version: 1``) that :func:`~.load.load_mission` reads as the same mission: how
``ibsmc-fly --export-mission`` turns a QGroundControl plan into a YAML mission to edit.

Numbers are written with ``repr`` (shortest round-trip), so positions survive to the bit.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import yaml

from ..fileio import make_parent
from .schema import Mission


def mission_dict(mission: Mission) -> dict[str, Any]:
    """The mission as the YAML mapping the loader reads."""
    lim = mission.limits
    wps: list[dict[str, Any]] = []
    for w in mission.waypoints:
        d: dict[str, Any] = {"name": w.name}
        if w.kind == "geodetic":
            d.update(lat_deg=w.lat_deg, lon_deg=w.lon_deg)
        else:
            d.update(north_m=w.north_m, east_m=w.east_m)
        d.update(height_m=w.height_m, speed_m_s=w.speed_m_s, hold_s=w.hold_s,
                 blend_radius_m=w.blend_radius_m)
        if mission.yaw_mode == "waypoint" and w.yaw_deg is not None:
            d["yaw_deg"] = w.yaw_deg
        wps.append(d)
    out: dict[str, Any] = {"type": "mission", "version": 1, "name": mission.name}
    if mission.description:
        out["description"] = mission.description
    out["yaw_mode"] = mission.yaw_mode
    if mission.yaw_mode == "fixed":
        out["yaw_deg"] = mission.yaw_deg
    out["takeoff"] = {"height_m": mission.takeoff_height_m,
                      "climb_speed_m_s": mission.climb_speed_m_s,
                      "hold_s": mission.takeoff_hold_s}
    out["land"] = {"descent_speed_m_s": mission.descent_speed_m_s}
    out["limits"] = {k: getattr(lim, k) for k in (
        "geofence_radius_m", "max_height_m", "min_height_m", "max_speed_m_s", "max_climb_m_s",
        "max_descent_m_s", "max_accel_m_s2", "max_jerk_m_s3", "max_tilt_deg",
        "max_yaw_rate_deg_s")}
    out["waypoints"] = wps
    return out


def mission_yaml(mission: Mission) -> str:
    """The mission as YAML text (a comment line naming where it came from)."""
    head = f"# written by ibsmc-fly --export-mission from {mission.source}\n"
    return head + yaml.safe_dump(mission_dict(mission), sort_keys=False,
                                 allow_unicode=True, width=100)


def write_mission_yaml(mission: Mission, out: str | Path) -> None:
    make_parent(out).write_text(mission_yaml(mission), encoding="utf-8")
