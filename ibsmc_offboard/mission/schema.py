"""A mission file's schema: its keys, the ranges of its numbers, and the validated value
types (:class:`Mission`, :class:`Waypoint`, :class:`MissionLimits`) the loader builds.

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
from dataclasses import dataclass, field
from typing import Literal

from ..errors import MissionError
from ..trajectory import (
    PX4_MPC_ACC_HOR_M_S2,
    PX4_MPC_JERK_AUTO_M_S3,
    PX4_MPC_YAWRAUTO_MAX_DEG_S,
    MotionLimits,
    YawMode,
)
from ..yamlio import Document, KeyPath, format_keypath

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

#: Tolerance of the geofence and height checks (m).
FENCE_TOL_M = 1e-6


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
