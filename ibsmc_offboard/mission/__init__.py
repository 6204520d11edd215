"""Versioned mission YAML -> validated :class:`Mission` -> :class:`Plan` in the vehicle's NED.

A mission file (``type: mission``, ``version: 1``) lists waypoints either geodetic
(``lat_deg``/``lon_deg`` in decimal degrees or as the paper writes them, ``24°58'05.9"N``,
plus ``height_m`` above the vehicle's local origin) or local (``north_m``, ``east_m`` and
``down_m`` or ``height_m``, about the local origin), with per-leg speeds, holds, blend
radii, a yaw mode, the takeoff and the landing, and the limits the flight must keep.

:func:`load_mission` rejects every bad input with one :class:`MissionError` naming
``file:line: key``: unknown or duplicate keys, wrong types, impossible values, waypoints
outside the geofence or above the height limit, legs the limits cannot fly, zero
waypoints, duplicate names. Checks that need the vehicle's origin (the horizontal
geofence of geodetic waypoints, the first leg from where the vehicle sits) run again in
:func:`plan`, which projects the waypoints with PX4's own projection about the vehicle's
own local origin (docs/math.md §8) and builds the whole flight's reference: takeoff, legs, descent.

The package in rooms: :mod:`.schema` (the keys, ranges and value types; its docstring is
the schema), :mod:`.load` (the loader, on :mod:`~ibsmc_offboard.yamlio`'s validators:
the same rules as the configs), :mod:`.placement` (the mission placed about the vehicle's
origin, planned and checked: :class:`Plan`). The names are re-exported here.
"""

from __future__ import annotations

from ..data import MISSIONS_DIR as MISSIONS_DIR  # the packaged missions, re-exported
from .load import load_mission, parse_mission
from .placement import Plan, plan, preflight
from .schema import (
    DEFAULT_BLEND_RADIUS_M,
    DEFAULT_MIN_HEIGHT_M,
    DEFAULT_TAKEOFF_HOLD_S,
    MAX_PLAN_DURATION_S,
    MAX_WAYPOINTS,
    PX4_MPC_TILTMAX_AIR_DEG,
    PX4_MPC_XY_CRUISE_M_S,
    PX4_MPC_XY_VEL_MAX_M_S,
    PX4_MPC_Z_VEL_MAX_DN_M_S,
    PX4_MPC_Z_VEL_MAX_UP_M_S,
    PX4_TILT_HARD_CAP_DEG,
    RANGES,
    Mission,
    MissionLimits,
    Waypoint,
    WaypointKind,
)

__all__ = [
    "DEFAULT_BLEND_RADIUS_M", "DEFAULT_MIN_HEIGHT_M", "DEFAULT_TAKEOFF_HOLD_S",
    "MAX_PLAN_DURATION_S", "MAX_WAYPOINTS", "MISSIONS_DIR", "PX4_MPC_TILTMAX_AIR_DEG",
    "PX4_MPC_XY_CRUISE_M_S", "PX4_MPC_XY_VEL_MAX_M_S", "PX4_MPC_Z_VEL_MAX_DN_M_S",
    "PX4_MPC_Z_VEL_MAX_UP_M_S", "PX4_TILT_HARD_CAP_DEG", "RANGES", "Mission", "MissionLimits",
    "Plan", "Waypoint", "WaypointKind", "load_mission", "parse_mission", "plan", "preflight",
]
