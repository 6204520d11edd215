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

Schema, version 1 (defaults in brackets; PX4 names are its parameter defaults)::

    type: mission                 required
    version: 1                    required
    name: text                    [file stem]
    description: text             [""]
    speed_m_s: m/s > 0            [min(5 = MPC_XY_CRUISE, limits.max_speed_m_s)] leg speed
    blend_radius_m: m >= 0        [1.0] corners cut at most this far from a waypoint; 0 stops
    yaw_mode: fixed|track|waypoint  [track] nose fixed / along each leg / per waypoint
    yaw_deg: deg                  required with yaw_mode fixed, refused otherwise
    takeoff:
      height_m: m                 [first waypoint's height] above the local origin
      climb_speed_m_s: m/s > 0    [min(1.5 = MPC_TKO_SPEED, limits.max_climb_m_s)]
      hold_s: s >= 0              [1.0] hover at the takeoff height
    land:
      descent_speed_m_s: m/s > 0  [min(0.7 = MPC_LAND_SPEED, limits.max_descent_m_s)]
    limits:                       required section
      geofence_radius_m: m > 0    required; horizontal distance from the local origin
      max_height_m: m > 0         required; above the local origin
      min_height_m: m >= 0        [1.0] lowest waypoint / takeoff height accepted
      max_speed_m_s: m/s > 0      [12 = MPC_XY_VEL_MAX] largest leg speed accepted
      max_climb_m_s: m/s > 0      [3 = MPC_Z_VEL_MAX_UP] climb speed and legs' upward speed
      max_descent_m_s: m/s > 0    [1.5 = MPC_Z_VEL_MAX_DN] descent and legs' downward speed
      max_accel_m_s2: m/s^2 > 0   [3 = MPC_ACC_HOR]; asin(a/g) must not exceed max_tilt_deg
      max_jerk_m_s3: m/s^3 > 0    [4 = MPC_JERK_AUTO]
      max_tilt_deg: deg (0, 89]   [45 = MPC_TILTMAX_AIR]
      max_yaw_rate_deg_s: deg/s   [45 = MPC_YAWRAUTO_MAX]
    waypoints:                    required, at least one, one kind throughout
      - name: text                [WP<n>], unique
        lat_deg, lon_deg: deg     geodetic: decimal or DMS ("24°58'05.9\"N"), with height_m
        north_m, east_m: m        local, about the origin, with down_m or height_m
        height_m: m | down_m: m   above the origin (down_m = -height_m, local only)
        speed_m_s: m/s            [mission speed_m_s] speed of the leg arriving here
        hold_s: s >= 0            [0] hover here (a stop)
        blend_radius_m: m >= 0    [mission blend_radius_m]
        yaw_deg: deg              only with yaw_mode waypoint; kept from here on
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Literal

import numpy as np

from .data import MISSIONS_DIR as MISSIONS_DIR  # the packaged missions, re-exported
from .errors import MissionError
from .geodesy import parse_angle, project
from .trajectory import (
    PX4_MPC_ACC_HOR_M_S2,
    PX4_MPC_JERK_AUTO_M_S3,
    PX4_MPC_LAND_SPEED_M_S,
    PX4_MPC_TKO_SPEED_M_S,
    PX4_MPC_YAWRAUTO_MAX_DEG_S,
    STANDARD_GRAVITY_M_S2,
    YAW_MODES,
    MotionLimits,
    WaypointTrajectory,
    YawMode,
)
from .yamlio import (
    Document,
    KeyPath,
    check_header,
    format_keypath,
    get_number,
    parse_text,
    read_text_file,
    reject_unknown,
)

# Defaults taken from PX4's multicopter position-control parameters
# (PX4 src/modules/mc_pos_control/*_params.c); a mission states its own where it matters.
PX4_MPC_XY_CRUISE_M_S = 5.0       # MPC_XY_CRUISE: default cruise speed in auto modes
PX4_MPC_XY_VEL_MAX_M_S = 12.0     # MPC_XY_VEL_MAX
PX4_MPC_Z_VEL_MAX_UP_M_S = 3.0    # MPC_Z_VEL_MAX_UP
PX4_MPC_Z_VEL_MAX_DN_M_S = 1.5    # MPC_Z_VEL_MAX_DN
PX4_MPC_TILTMAX_AIR_DEG = 45.0    # MPC_TILTMAX_AIR
PX4_TILT_HARD_CAP_DEG = 89.0      # MPC_TILTMAX_AIR is hard-capped at 89 deg
DEFAULT_BLEND_RADIUS_M = 1.0      # project default: corners cut by at most 1 m
DEFAULT_TAKEOFF_HOLD_S = 1.0      # project default: settle 1 s at the takeoff height
DEFAULT_MIN_HEIGHT_M = 1.0        # project default: no leg flown lower than 1 m

WaypointKind = Literal["geodetic", "local"]

_TOP_KEYS = {"type", "version", "name", "description", "speed_m_s", "blend_radius_m",
             "yaw_mode", "yaw_deg", "takeoff", "land", "limits", "waypoints"}
_TAKEOFF_KEYS = {"height_m", "climb_speed_m_s", "hold_s"}
_LAND_KEYS = {"descent_speed_m_s"}
_LIMIT_KEYS = {"max_speed_m_s", "max_climb_m_s", "max_descent_m_s", "max_accel_m_s2",
               "max_jerk_m_s3", "max_tilt_deg", "max_yaw_rate_deg_s", "geofence_radius_m",
               "max_height_m", "min_height_m"}
_WAYPOINT_KEYS = {"name", "lat_deg", "lon_deg", "north_m", "east_m", "down_m", "height_m",
                  "speed_m_s", "hold_s", "blend_radius_m", "yaw_deg"}

#: Every number a mission may hold, by key: (lowest, highest, unit). A value outside is
#: refused naming the key (a 1e-300 m/s speed would plan a flight of 1e300 s, a 1e300 s
#: hold overflow the planner). The PX4 parameter whose range a bound follows is named;
#: docs/inputs.md lists the same table (a test holds the two together).
RANGES: dict[str, tuple[float, float, str]] = {
    "speed_m_s": (0.1, 20.0, "m/s"),            # MPC_XY_VEL_MAX max 20
    "blend_radius_m": (0.0, 1000.0, "m"),
    "yaw_deg": (-360.0, 360.0, "deg"),
    "north_m": (-10000.0, 10000.0, "m"),        # the positions ibsmc-fly takes as plausible
    "east_m": (-10000.0, 10000.0, "m"),
    "down_m": (-10000.0, 10000.0, "m"),
    "height_m": (-10000.0, 10000.0, "m"),
    "hold_s": (0.0, 3600.0, "s"),
    "climb_speed_m_s": (0.1, 8.0, "m/s"),       # MPC_Z_VEL_MAX_UP max 8
    "descent_speed_m_s": (0.1, 4.0, "m/s"),     # MPC_Z_VEL_MAX_DN max 4
    "geofence_radius_m": (1.0, 10000.0, "m"),
    "max_height_m": (0.5, 10000.0, "m"),
    "min_height_m": (0.0, 10000.0, "m"),
    "max_speed_m_s": (0.1, 20.0, "m/s"),        # MPC_XY_VEL_MAX 0..20
    "max_climb_m_s": (0.1, 8.0, "m/s"),         # MPC_Z_VEL_MAX_UP 0.5..8
    "max_descent_m_s": (0.1, 4.0, "m/s"),       # MPC_Z_VEL_MAX_DN 0.5..4
    "max_accel_m_s2": (0.1, 15.0, "m/s^2"),     # MPC_ACC_HOR 2..15 (and below g)
    "max_jerk_m_s3": (0.1, 80.0, "m/s^3"),      # MPC_JERK_AUTO 1..80 (slower allowed)
    "max_tilt_deg": (1.0, 89.0, "deg"),         # MPC_TILTMAX_AIR 20..89
    "max_yaw_rate_deg_s": (5.0, 360.0, "deg/s"),  # MPC_YAWRAUTO_MAX 5..360
}
#: A mission holds at most this many waypoints (the stadium has 5).
MAX_WAYPOINTS = 1000
#: A plan (takeoff to touchdown, holds included) lasts at most this long (4 h; a soak of
#: 60 stadium laps plans 1.35 h).
MAX_PLAN_DURATION_S = 4 * 3600.0

_FENCE_TOL_M = 1e-6


@dataclass(frozen=True)
class MissionLimits:
    """What every flight of the mission must keep (SI units, degrees where named)."""

    geofence_radius_m: float           # horizontal distance from the vehicle's origin
    max_height_m: float                # height above the vehicle's origin
    min_height_m: float = DEFAULT_MIN_HEIGHT_M
    max_speed_m_s: float = PX4_MPC_XY_VEL_MAX_M_S
    max_climb_m_s: float = PX4_MPC_Z_VEL_MAX_UP_M_S
    max_descent_m_s: float = PX4_MPC_Z_VEL_MAX_DN_M_S
    max_accel_m_s2: float = PX4_MPC_ACC_HOR_M_S2
    max_jerk_m_s3: float = PX4_MPC_JERK_AUTO_M_S3
    max_tilt_deg: float = PX4_MPC_TILTMAX_AIR_DEG
    max_yaw_rate_deg_s: float = PX4_MPC_YAWRAUTO_MAX_DEG_S

    def motion(self) -> MotionLimits:
        return MotionLimits(self.max_accel_m_s2, self.max_jerk_m_s3,
                            math.radians(self.max_yaw_rate_deg_s))


@dataclass(frozen=True)
class Waypoint:
    """One waypoint: geodetic (lat/lon, deg) or local (north/east, m); height above the
    vehicle's local origin (m). ``speed_m_s`` is the leg arriving here."""

    name: str
    kind: WaypointKind
    height_m: float
    speed_m_s: float
    hold_s: float = 0.0
    blend_radius_m: float = DEFAULT_BLEND_RADIUS_M
    yaw_deg: float | None = None
    lat_deg: float | None = None
    lon_deg: float | None = None
    north_m: float | None = None
    east_m: float | None = None
    line: int | None = None            # where it stands in its file


@dataclass(frozen=True)
class Mission:
    """A validated mission (see :func:`load_mission`)."""

    name: str
    kind: WaypointKind
    waypoints: list[Waypoint]
    limits: MissionLimits
    takeoff_height_m: float
    climb_speed_m_s: float
    takeoff_hold_s: float
    descent_speed_m_s: float
    yaw_mode: YawMode = "track"
    yaw_deg: float = 0.0               # fixed mode only
    description: str = ""
    source: str = "<mission>"
    document: Document | None = field(default=None, compare=False, repr=False)

    def error(self, keypath: KeyPath, message: str) -> MissionError:
        """A :class:`MissionError` naming this mission's file, the key's line and the key."""
        line = self.document.line_of(keypath) if self.document is not None else None
        return MissionError(message, file=self.source, line=line if line else 1,
                            key=format_keypath(keypath))


@dataclass(frozen=True)
class Plan:
    """A mission placed in the vehicle's local NED frame, with its whole reference."""

    mission: Mission
    origin_lat_deg: float
    origin_lon_deg: float
    origin_alt_m: float
    start_ned: tuple[float, float, float]
    waypoints_ned: list[tuple[str, float, float, float]]
    trajectory: WaypointTrajectory
    duration_s: float
    peak_speed_m_s: float
    peak_accel_m_s2: float
    peak_jerk_m_s3: float
    peak_tilt_deg: float
    peak_yaw_rate_deg_s: float
    max_distance_m: float              # largest horizontal distance from the origin
    max_height_m: float                # largest height above the origin

    def to_json_dict(self) -> dict[str, Any]:
        """The dry-run summary (``ibsmc-fly --dry-run``): plain JSON types only."""
        return {
            "waypoints": [{"name": name, "north_m": round(n, 4), "east_m": round(e, 4),
                           "down_m": round(d, 4)} for name, n, e, d in self.waypoints_ned],
            "duration_s": round(self.duration_s, 3),
            "peak_speed_m_s": round(self.peak_speed_m_s, 4),
            "peak_accel_m_s2": round(self.peak_accel_m_s2, 4),
            "peak_tilt_deg": round(self.peak_tilt_deg, 3),
            "peak_jerk_m_s3": round(self.peak_jerk_m_s3, 4),
            "peak_yaw_rate_deg_s": round(self.peak_yaw_rate_deg_s, 3),
            "max_distance_m": round(self.max_distance_m, 3),
            "max_height_m": round(self.max_height_m, 3),
            "mission": self.mission.name,
            "source": self.mission.source,
            "origin": {"lat_deg": self.origin_lat_deg, "lon_deg": self.origin_lon_deg,
                       "alt_m": self.origin_alt_m},
            "start": {"north_m": round(self.start_ned[0], 4),
                      "east_m": round(self.start_ned[1], 4),
                      "down_m": round(self.start_ned[2], 4)},
            "phases": [{"phase": ph, "waypoint_index": idx, "start_s": round(t0, 3),
                        "end_s": round(t1, 3)}
                       for ph, idx, t0, t1 in self.trajectory.phase_intervals()],
        }


# ---------------------------------------------------------------------------------------
# Loading


def load_mission(path: str | Path) -> Mission:
    """Read and validate a mission file; every fault is one :class:`MissionError`."""
    return parse_mission(read_text_file(path, MissionError), str(path))


def parse_mission(text: str, path: str = "<mission>") -> Mission:
    """Validate mission YAML given as text (``path`` names it in errors)."""
    doc = parse_text(text, path, error_type=MissionError)   # duplicate keys refused there
    version = doc.data.get("version")
    if isinstance(version, bool):
        raise doc.error(("version",), f"must be an integer, got {version!r}")
    check_header(doc, "mission", (1,))
    mission = _mission_from_document(doc)
    _preflight(mission)
    return mission


def _err(doc: Document, keypath: KeyPath, message: str) -> MissionError:
    line = doc.line_of(keypath)
    return MissionError(message, file=doc.path, line=line if line else 1,
                        key=format_keypath(keypath))


def _section(doc: Document, key: str, allowed: set[str], required: bool = False
             ) -> dict[str, Any]:
    if key not in doc.data:
        if required:
            raise _err(doc, (key,), f"missing required section (keys: "
                       f"{', '.join(sorted(allowed))})")
        return {}
    value = doc.data[key]
    if value is None:
        value = {}
    if not isinstance(value, dict):
        raise _err(doc, (key,), "must be a mapping (key: value lines)")
    reject_unknown(doc, value, allowed, (key,))
    return value


def _number(doc: Document, mapping: dict[str, Any], key: str, keypath: KeyPath = (), *,
            default: float | None = None, minimum: float | None = None,
            maximum: float | None = None, strict_min: bool = False) -> float:
    if key not in mapping and default is None:
        raise _err(doc, (*keypath, key), "missing required value")
    v = get_number(doc, mapping, key, keypath, default=default, minimum=minimum,
                   maximum=maximum, strict_min=strict_min)
    lo, hi, unit = RANGES[key]
    if not lo <= v <= hi:
        raise _err(doc, (*keypath, key), f"{v:g} {unit} is outside the range "
                   f"{lo:g}..{hi:g} {unit} of {key}")
    return v


def _text(doc: Document, mapping: dict[str, Any], key: str, keypath: KeyPath,
          default: str) -> str:
    value = mapping.get(key, default)
    if not isinstance(value, str) or not value.strip():
        raise _err(doc, (*keypath, key), f"must be a non-empty string, got {value!r}")
    return value.strip()


def _limits(doc: Document) -> MissionLimits:
    sec = _section(doc, "limits", _LIMIT_KEYS, required=True)
    kp: KeyPath = ("limits",)
    radius = _number(doc, sec, "geofence_radius_m", kp, minimum=0, strict_min=True)
    max_h = _number(doc, sec, "max_height_m", kp, minimum=0, strict_min=True)
    min_h = _number(doc, sec, "min_height_m", kp, default=DEFAULT_MIN_HEIGHT_M, minimum=0)
    if min_h >= max_h:
        raise _err(doc, (*kp, "min_height_m"),
                   f"must be below limits.max_height_m ({min_h:g} >= {max_h:g})")
    tilt = _number(doc, sec, "max_tilt_deg", kp, default=PX4_MPC_TILTMAX_AIR_DEG, minimum=0,
                   strict_min=True, maximum=PX4_TILT_HARD_CAP_DEG)
    accel = _number(doc, sec, "max_accel_m_s2", kp, default=PX4_MPC_ACC_HOR_M_S2, minimum=0,
                    strict_min=True)
    # Any acceleration of magnitude a needs at most asin(a/g) of tilt (horizontal and
    # downward at once); the trajectory keeps |a| <= max_accel, so this bounds the tilt.
    g = STANDARD_GRAVITY_M_S2
    if accel >= g:
        raise _err(doc, (*kp, "max_accel_m_s2"),
                   f"{accel:g} m/s^2 is not below g = {g} m/s^2: the vehicle could not "
                   "accelerate downward that fast")
    worst_tilt = math.degrees(math.asin(accel / g))
    if worst_tilt > tilt:
        raise _err(doc, (*kp, "max_accel_m_s2"),
                   f"{accel:g} m/s^2 needs up to {worst_tilt:.1f} deg of tilt "
                   f"(asin(a/g)), above limits.max_tilt_deg {tilt:g}")
    return MissionLimits(
        geofence_radius_m=radius,
        max_height_m=max_h,
        min_height_m=min_h,
        max_speed_m_s=_number(doc, sec, "max_speed_m_s", kp, default=PX4_MPC_XY_VEL_MAX_M_S,
                              minimum=0, strict_min=True),
        max_climb_m_s=_number(doc, sec, "max_climb_m_s", kp,
                              default=PX4_MPC_Z_VEL_MAX_UP_M_S, minimum=0, strict_min=True),
        max_descent_m_s=_number(doc, sec, "max_descent_m_s", kp,
                                default=PX4_MPC_Z_VEL_MAX_DN_M_S, minimum=0,
                                strict_min=True),
        max_accel_m_s2=accel,
        max_jerk_m_s3=_number(doc, sec, "max_jerk_m_s3", kp, default=PX4_MPC_JERK_AUTO_M_S3,
                              minimum=0, strict_min=True),
        max_tilt_deg=tilt,
        max_yaw_rate_deg_s=_number(doc, sec, "max_yaw_rate_deg_s", kp,
                                   default=PX4_MPC_YAWRAUTO_MAX_DEG_S, minimum=0,
                                   strict_min=True),
    )


def _height(doc: Document, limits: MissionLimits, mapping: dict[str, Any], key: str,
            keypath: KeyPath, what: str) -> float:
    h = _number(doc, mapping, key, keypath)
    if h > limits.max_height_m:
        raise _err(doc, (*keypath, key), f"{what} height {h:g} m is above "
                   f"limits.max_height_m {limits.max_height_m:g}")
    if h < limits.min_height_m:
        raise _err(doc, (*keypath, key), f"{what} height {h:g} m is below "
                   f"limits.min_height_m {limits.min_height_m:g}")
    return h


def _speed(doc: Document, mapping: dict[str, Any], key: str, keypath: KeyPath,
           default: float, limit: float, limit_name: str) -> float:
    v = _number(doc, mapping, key, keypath, default=default, minimum=0, strict_min=True)
    if v > limit:
        raise _err(doc, (*keypath, key), f"{v:g} m/s is above limits.{limit_name} {limit:g}")
    return v


def _mission_from_document(doc: Document) -> Mission:
    d = doc.data
    reject_unknown(doc, d, _TOP_KEYS)
    name = _text(doc, d, "name", (), Path(doc.path).stem or "mission")
    description = d.get("description", "")
    if not isinstance(description, str):
        raise _err(doc, ("description",), "must be a string")
    limits = _limits(doc)

    cruise = _speed(doc, d, "speed_m_s", (), min(PX4_MPC_XY_CRUISE_M_S, limits.max_speed_m_s),
                    limits.max_speed_m_s, "max_speed_m_s")
    blend = _number(doc, d, "blend_radius_m", (), default=DEFAULT_BLEND_RADIUS_M, minimum=0)
    yaw_mode = d.get("yaw_mode", "track")
    if yaw_mode not in YAW_MODES:
        raise _err(doc, ("yaw_mode",), f"must be one of {', '.join(YAW_MODES)}, "
                   f"got {yaw_mode!r}")
    if "yaw_deg" in d and yaw_mode != "fixed":
        raise _err(doc, ("yaw_deg",), f"a mission yaw_deg needs yaw_mode: fixed "
                   f"(yaw_mode is {yaw_mode})")
    yaw_deg = _number(doc, d, "yaw_deg", (), default=0.0) if yaw_mode == "fixed" else 0.0
    if yaw_mode == "fixed" and "yaw_deg" not in d:
        raise _err(doc, ("yaw_mode",), "yaw_mode: fixed needs a mission yaw_deg")

    waypoints = _waypoints(doc, limits, cruise, blend, yaw_mode)

    tk = _section(doc, "takeoff", _TAKEOFF_KEYS)
    if "height_m" in tk:
        takeoff_h = _height(doc, limits, tk, "height_m", ("takeoff",), "takeoff")
    else:
        takeoff_h = waypoints[0].height_m
    climb = _speed(doc, tk, "climb_speed_m_s", ("takeoff",),
                   min(PX4_MPC_TKO_SPEED_M_S, limits.max_climb_m_s), limits.max_climb_m_s,
                   "max_climb_m_s")
    takeoff_hold = _number(doc, tk, "hold_s", ("takeoff",), default=DEFAULT_TAKEOFF_HOLD_S,
                           minimum=0)
    ld = _section(doc, "land", _LAND_KEYS)
    descent = _speed(doc, ld, "descent_speed_m_s", ("land",),
                     min(PX4_MPC_LAND_SPEED_M_S, limits.max_descent_m_s),
                     limits.max_descent_m_s, "max_descent_m_s")
    return Mission(name=name, kind=waypoints[0].kind, waypoints=waypoints, limits=limits,
                   takeoff_height_m=takeoff_h, climb_speed_m_s=climb,
                   takeoff_hold_s=takeoff_hold, descent_speed_m_s=descent,
                   yaw_mode=yaw_mode, yaw_deg=yaw_deg, description=description,
                   source=doc.path, document=doc)


def _waypoints(doc: Document, limits: MissionLimits, cruise: float, blend: float,
               yaw_mode: str) -> list[Waypoint]:
    if "waypoints" not in doc.data:
        raise _err(doc, ("waypoints",), "missing required list of waypoints")
    items = doc.data["waypoints"]
    if not isinstance(items, list):
        raise _err(doc, ("waypoints",), "must be a list of waypoints (lines starting '- ')")
    if not items:
        raise _err(doc, ("waypoints",), "the mission has no waypoints")
    if len(items) > MAX_WAYPOINTS:
        raise _err(doc, ("waypoints",), f"{len(items)} waypoints, above the bound of "
                   f"{MAX_WAYPOINTS} for one mission")
    out: list[Waypoint] = []
    names: dict[str, int] = {}
    first_kind: WaypointKind | None = None
    holds = 0.0
    for i, item in enumerate(items):
        kp: KeyPath = ("waypoints", i)
        if not isinstance(item, dict):
            raise _err(doc, kp, "must be a mapping (name, lat_deg/lon_deg or "
                       "north_m/east_m, height_m, ...)")
        reject_unknown(doc, item, _WAYPOINT_KEYS, kp)
        name = _text(doc, item, "name", kp, f"WP{i + 1}")
        if name in names:
            raise _err(doc, (*kp, "name"), f"duplicate waypoint name {name!r} (first is "
                       f"waypoints[{names[name]}])")
        names[name] = i
        geo = "lat_deg" in item or "lon_deg" in item
        local = "north_m" in item or "east_m" in item
        if geo and local:
            raise _err(doc, kp, "give lat_deg/lon_deg or north_m/east_m, not both")
        if not geo and not local:
            raise _err(doc, kp, "missing position: lat_deg and lon_deg, or north_m and east_m")
        kind: WaypointKind = "geodetic" if geo else "local"
        if first_kind is None:
            first_kind = kind
        elif kind != first_kind:
            raise _err(doc, kp, f"a {kind} waypoint in a mission whose first waypoint is "
                       f"{first_kind}: use one kind throughout")
        lat = lon = north = east = None
        if geo:
            for key, axis in (("lat_deg", "lat"), ("lon_deg", "lon")):
                if key not in item:
                    raise _err(doc, (*kp, key), "missing required value")
                try:
                    value = parse_angle(item[key], axis)
                except ValueError as exc:
                    raise _err(doc, (*kp, key), str(exc)) from None
                if axis == "lat":
                    lat = value
                else:
                    lon = value
            if "down_m" in item:
                raise _err(doc, (*kp, "down_m"), "geodetic waypoints take height_m "
                           "(above the vehicle's local origin), not down_m")
            height = _height(doc, limits, item, "height_m", kp, f"waypoint {name!r}")
        else:
            north = _number(doc, item, "north_m", kp)
            east = _number(doc, item, "east_m", kp)
            if ("down_m" in item) == ("height_m" in item):
                raise _err(doc, kp, "give exactly one of down_m and height_m")
            if "down_m" in item:
                down = _number(doc, item, "down_m", kp)
                height = -down
                _check_height(doc, limits, height, (*kp, "down_m"), f"waypoint {name!r}")
            else:
                height = _height(doc, limits, item, "height_m", kp, f"waypoint {name!r}")
            dist = math.hypot(north, east)
            if dist > limits.geofence_radius_m:
                raise _err(doc, kp, f"waypoint {name!r} is {dist:.1f} m from the origin, "
                           f"outside limits.geofence_radius_m {limits.geofence_radius_m:g}")
        speed = _speed(doc, item, "speed_m_s", kp, cruise, limits.max_speed_m_s,
                       "max_speed_m_s")
        hold = _number(doc, item, "hold_s", kp, default=0.0, minimum=0)
        holds += hold
        if holds > MAX_PLAN_DURATION_S:
            raise _err(doc, (*kp, "hold_s"), f"the holds add up to {holds:g} s, above the "
                       f"bound of {MAX_PLAN_DURATION_S:g} s for one flight")
        radius = _number(doc, item, "blend_radius_m", kp, default=blend, minimum=0)
        yaw: float | None = None
        if "yaw_deg" in item:
            if yaw_mode != "waypoint":
                raise _err(doc, (*kp, "yaw_deg"), f"a waypoint yaw_deg needs yaw_mode: "
                           f"waypoint (yaw_mode is {yaw_mode})")
            yaw = _number(doc, item, "yaw_deg", kp)
        out.append(Waypoint(name=name, kind=kind, height_m=height, speed_m_s=speed,
                            hold_s=hold, blend_radius_m=radius, yaw_deg=yaw, lat_deg=lat,
                            lon_deg=lon, north_m=north, east_m=east, line=doc.line_of(kp)))
    if first_kind == "geodetic":
        _check_spread(doc, limits, out)
    return out


def _check_height(doc: Document, limits: MissionLimits, height: float, keypath: KeyPath,
                  what: str) -> None:
    if height > limits.max_height_m:
        raise _err(doc, keypath, f"{what} height {height:g} m is above "
                   f"limits.max_height_m {limits.max_height_m:g}")
    if height < limits.min_height_m:
        raise _err(doc, keypath, f"{what} height {height:g} m is below "
                   f"limits.min_height_m {limits.min_height_m:g}")


def _check_spread(doc: Document, limits: MissionLimits, wps: list[Waypoint]) -> None:
    """No origin can hold two waypoints more than a fence diameter apart."""
    diameter = 2.0 * limits.geofence_radius_m
    for i, a in enumerate(wps):
        for j in range(i):
            b = wps[j]
            assert a.lat_deg is not None and a.lon_deg is not None
            assert b.lat_deg is not None and b.lon_deg is not None
            n, e = project(a.lat_deg, a.lon_deg, b.lat_deg, b.lon_deg)
            dist = math.hypot(n, e)
            if dist > diameter + _FENCE_TOL_M:
                raise _err(doc, ("waypoints", i),
                           f"waypoint {a.name!r} is {dist:.1f} m from {b.name!r}: no origin "
                           f"puts both inside limits.geofence_radius_m "
                           f"{limits.geofence_radius_m:g}")


# ---------------------------------------------------------------------------------------
# Planning


def plan(mission: Mission, origin_lat_deg: float, origin_lon_deg: float, origin_alt_m: float,
         start_ned: Sequence[float] | None = None, *,
         start_yaw_rad: float | None = None,
         gravity_m_s2: float = STANDARD_GRAVITY_M_S2) -> Plan:
    """Place ``mission`` about the vehicle's local origin and build the flight's reference.

    ``origin_*``: the vehicle's own local origin (GPS_GLOBAL_ORIGIN, else HOME_POSITION;
    docs/math.md §8), deg and m AMSL. Geodetic waypoints are projected with PX4's projection
    (:func:`geodesy.project`) about it; heights are above it (down = -height_m); local
    waypoints are used as they are. ``start_ned``: where the vehicle sits (m, NED;
    default the origin); the takeoff climbs from there and the landing descends to its
    level. ``start_yaw_rad``: the vehicle's yaw (default: the first yaw target).
    Raises :class:`MissionError` (naming the file, line and key) when the flight would
    leave the geofence or break a limit.
    """
    for value, name, limit in ((origin_lat_deg, "origin_lat_deg", 90.0),
                               (origin_lon_deg, "origin_lon_deg", 180.0)):
        if not (math.isfinite(value) and -limit <= value <= limit):
            raise ValueError(f"{name} must be finite and within +-{limit:g}, got {value}")
    if not math.isfinite(origin_alt_m):
        raise ValueError(f"origin_alt_m must be finite, got {origin_alt_m}")
    start = (0.0, 0.0, 0.0) if start_ned is None else tuple(float(x) for x in start_ned)
    if len(start) != 3 or not all(math.isfinite(x) for x in start):
        raise ValueError(f"start_ned must be three finite numbers, got {start_ned!r}")
    start3 = (start[0], start[1], start[2])
    points = _project_waypoints(mission, origin_lat_deg, origin_lon_deg)
    return _plan_points(mission, points, start3, (origin_lat_deg, origin_lon_deg, origin_alt_m),
                        start_yaw_rad=start_yaw_rad, gravity_m_s2=gravity_m_s2,
                        horizontal_fence=True)


def _project_waypoints(mission: Mission, lat0: float, lon0: float
                       ) -> list[tuple[str, float, float, float]]:
    out = []
    for wp in mission.waypoints:
        if wp.kind == "geodetic":
            assert wp.lat_deg is not None and wp.lon_deg is not None
            n, e = project(wp.lat_deg, wp.lon_deg, lat0, lon0)
        else:
            assert wp.north_m is not None and wp.east_m is not None
            n, e = wp.north_m, wp.east_m
        out.append((wp.name, n, e, -wp.height_m))
    return out


def _preflight(mission: Mission) -> None:
    """Plan once at load time so a mission the limits cannot fly fails before any vehicle.

    Local missions are checked in full about the origin. Geodetic ones are placed about
    their first waypoint, with the vehicle below it; the horizontal geofence, which
    depends on the vehicle's origin, is checked again by :func:`plan`.
    """
    wp0 = mission.waypoints[0]
    if mission.kind == "geodetic":
        assert wp0.lat_deg is not None and wp0.lon_deg is not None
        lat0, lon0 = wp0.lat_deg, wp0.lon_deg
    else:
        lat0 = lon0 = 0.0
    points = _project_waypoints(mission, lat0, lon0)
    _plan_points(mission, points, (0.0, 0.0, 0.0), (lat0, lon0, 0.0), start_yaw_rad=None,
                 gravity_m_s2=STANDARD_GRAVITY_M_S2,
                 horizontal_fence=mission.kind == "local")


def _speed_key(mission: Mission, i: int) -> KeyPath:
    doc = mission.document
    if doc is not None:
        items = doc.data.get("waypoints")
        if isinstance(items, list) and i < len(items) and isinstance(items[i], dict) \
                and "speed_m_s" in items[i]:
            return ("waypoints", i, "speed_m_s")
    return ("waypoints", i)


def _plan_points(mission: Mission, points: list[tuple[str, float, float, float]],
                 start: tuple[float, float, float], origin: tuple[float, float, float], *,
                 start_yaw_rad: float | None, gravity_m_s2: float,
                 horizontal_fence: bool) -> Plan:
    lim = mission.limits
    fence = lim.geofence_radius_m
    # Waypoints against the geofence (horizontal about the origin; height).
    for i, (name, n, e, d) in enumerate(points):
        dist = math.hypot(n, e)
        if horizontal_fence and dist > fence + _FENCE_TOL_M:
            raise mission.error(("waypoints", i), f"waypoint {name!r} is {dist:.1f} m from "
                                f"the vehicle's origin, outside limits.geofence_radius_m "
                                f"{fence:g}")
        if -d > lim.max_height_m + _FENCE_TOL_M:
            raise mission.error(("waypoints", i), f"waypoint {name!r} height {-d:g} m is "
                                f"above limits.max_height_m {lim.max_height_m:g}")
    if horizontal_fence and math.hypot(start[0], start[1]) > fence + _FENCE_TOL_M:
        raise mission.error(("limits", "geofence_radius_m"),
                            f"the vehicle starts {math.hypot(start[0], start[1]):.1f} m from "
                            f"its origin, outside the geofence ({fence:g} m)")
    top_down = -mission.takeoff_height_m
    if start[2] < top_down - _FENCE_TOL_M:
        raise mission.error(("takeoff", "height_m") if _has(mission, "takeoff", "height_m")
                            else ("waypoints", 0),
                            f"the vehicle starts {-start[2]:.2f} m above its origin, higher "
                            f"than the takeoff height {mission.takeoff_height_m:g} m")
    if points[-1][3] > start[2] - _FENCE_TOL_M:
        raise mission.error(("waypoints", len(points) - 1),
                            f"the last waypoint is not above the ground level of the start "
                            f"({-start[2]:g} m above the origin)")
    # Each leg's vertical speed against the climb and descent limits.
    prev = np.array([start[0], start[1], top_down])
    for i, wp in enumerate(mission.waypoints):
        here = np.array(points[i][1:])
        delta = here - prev
        length = float(np.linalg.norm(delta))
        if length > 1e-9:
            vz = wp.speed_m_s * float(delta[2]) / length     # + is down
            if -vz > lim.max_climb_m_s + 1e-9:
                raise mission.error(_speed_key(mission, i),
                                    f"the leg to {wp.name!r} climbs at {-vz:.2f} m/s at "
                                    f"speed_m_s {wp.speed_m_s:g}, above limits.max_climb_m_s "
                                    f"{lim.max_climb_m_s:g}")
            if vz > lim.max_descent_m_s + 1e-9:
                raise mission.error(_speed_key(mission, i),
                                    f"the leg to {wp.name!r} descends at {vz:.2f} m/s at "
                                    f"speed_m_s {wp.speed_m_s:g}, above "
                                    f"limits.max_descent_m_s {lim.max_descent_m_s:g}")
        prev = here

    yaw_rad: float | list[float | None] | None
    if mission.yaw_mode == "fixed":
        yaw_rad = math.radians(mission.yaw_deg)
    elif mission.yaw_mode == "waypoint":
        yaw_rad = [None if wp.yaw_deg is None else math.radians(wp.yaw_deg)
                   for wp in mission.waypoints]
    else:
        yaw_rad = None
    traj = WaypointTrajectory(
        [(n, e, d) for _, n, e, d in points],
        [wp.speed_m_s for wp in mission.waypoints],
        [wp.hold_s for wp in mission.waypoints],
        blend_radius_m=[wp.blend_radius_m for wp in mission.waypoints],
        limits=lim.motion(),
        yaw_mode=mission.yaw_mode,
        yaw_rad=yaw_rad,
        start_yaw_rad=start_yaw_rad,
        takeoff_from_ned=start,
        takeoff_down_m=top_down,
        climb_speed_m_s=mission.climb_speed_m_s,
        takeoff_hold_s=mission.takeoff_hold_s,
        land_down_m=start[2],
        descent_speed_m_s=mission.descent_speed_m_s,
    )
    if not traj.duration_s <= MAX_PLAN_DURATION_S:
        raise mission.error(("waypoints",), f"the plan lasts {traj.duration_s:.0f} s, above "
                            f"the bound of {MAX_PLAN_DURATION_S:g} s for one flight (fewer "
                            "waypoints or laps, shorter holds, faster legs)")
    # The planned path itself (blends included) against the geofence.
    max_dist, max_height = _check_path(mission, traj, horizontal_fence)
    peak_tilt = traj.peak_tilt_deg(gravity_m_s2)
    if peak_tilt > lim.max_tilt_deg + 1e-9:
        raise mission.error(("limits", "max_tilt_deg"),
                            f"the plan needs {peak_tilt:.1f} deg of tilt, above "
                            f"limits.max_tilt_deg {lim.max_tilt_deg:g}")
    return Plan(
        mission=mission,
        origin_lat_deg=origin[0], origin_lon_deg=origin[1], origin_alt_m=origin[2],
        start_ned=start,
        waypoints_ned=list(points),
        trajectory=traj,
        duration_s=traj.duration_s,
        peak_speed_m_s=traj.peak_speed(),
        peak_accel_m_s2=traj.peak_accel(),
        peak_jerk_m_s3=traj.peak_jerk(),
        peak_tilt_deg=peak_tilt,
        peak_yaw_rate_deg_s=math.degrees(traj.peak_yaw_rate()),
        max_distance_m=max_dist,
        max_height_m=max_height,
    )


def _has(mission: Mission, section: str, key: str) -> bool:
    doc = mission.document
    if doc is None:
        return False
    sec = doc.data.get(section)
    return isinstance(sec, dict) and key in sec


def _check_path(mission: Mission, traj: WaypointTrajectory, horizontal_fence: bool
                ) -> tuple[float, float]:
    """Sample every piece of the path (ends and interior) against the geofence.

    The blends lie inside the waypoints' convex hull by construction, so this is a second,
    independent check of the planner rather than the only one.
    """
    lim = mission.limits
    times = traj.piece_times()
    ts: list[float] = []
    for t0, t1 in zip(times[:-1], times[1:], strict=True):
        ts.extend(t0 + (t1 - t0) * f for f in (0.0, 0.25, 0.5, 0.75))
    ts.append(traj.duration_s)
    max_dist = 0.0
    max_height = 0.0
    for t in ts:
        s = traj.sample(t)
        dist = math.hypot(float(s.p[0]), float(s.p[1]))
        height = -float(s.p[2])
        max_dist = max(max_dist, dist)
        max_height = max(max_height, height)
        i = min(max(s.waypoint_index, 0), len(mission.waypoints) - 1)
        name = mission.waypoints[i].name
        if horizontal_fence and dist > lim.geofence_radius_m + _FENCE_TOL_M:
            raise mission.error(("waypoints", i),
                                f"the planned path toward {name!r} ({s.phase}, t = {t:.1f} s) "
                                f"is {dist:.1f} m from the origin, outside "
                                f"limits.geofence_radius_m {lim.geofence_radius_m:g}")
        if height > lim.max_height_m + _FENCE_TOL_M:
            raise mission.error(("waypoints", i),
                                f"the planned path toward {name!r} ({s.phase}, t = {t:.1f} s) "
                                f"reaches {height:.1f} m, above limits.max_height_m "
                                f"{lim.max_height_m:g}")
    return max_dist, max_height
