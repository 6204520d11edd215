"""A mission placed about the vehicle's own local origin and checked as a flight:
:func:`plan` projects the waypoints with PX4's own projection (docs/math.md §8), plans the
whole reference (takeoff, legs, descent) with
:func:`~ibsmc_offboard.trajectory.plan_waypoints`, and refuses, with one
:class:`MissionError` naming the file, line and key, a flight that would leave the
geofence or break a limit; :func:`preflight` does the same at load time, before any
vehicle (about the origin, or a geodetic mission's first waypoint).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from ..geodesy import project
from ..trajectory import STANDARD_GRAVITY_M_S2, WaypointTrajectory, plan_waypoints
from ..yamlio import KeyPath
from .schema import FENCE_TOL_M, MAX_PLAN_DURATION_S, Mission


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


def preflight(mission: Mission) -> None:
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
        if horizontal_fence and dist > fence + FENCE_TOL_M:
            raise mission.error(("waypoints", i), f"waypoint {name!r} is {dist:.1f} m from "
                                f"the vehicle's origin, outside limits.geofence_radius_m "
                                f"{fence:g}")
        if -d > lim.max_height_m + FENCE_TOL_M:
            raise mission.error(("waypoints", i), f"waypoint {name!r} height {-d:g} m is "
                                f"above limits.max_height_m {lim.max_height_m:g}")
    if horizontal_fence and math.hypot(start[0], start[1]) > fence + FENCE_TOL_M:
        raise mission.error(("limits", "geofence_radius_m"),
                            f"the vehicle starts {math.hypot(start[0], start[1]):.1f} m from "
                            f"its origin, outside the geofence ({fence:g} m)")
    top_down = -mission.takeoff_height_m
    if start[2] < top_down - FENCE_TOL_M:
        raise mission.error(("takeoff", "height_m") if _has(mission, "takeoff", "height_m")
                            else ("waypoints", 0),
                            f"the vehicle starts {-start[2]:.2f} m above its origin, higher "
                            f"than the takeoff height {mission.takeoff_height_m:g} m")
    if points[-1][3] > start[2] - FENCE_TOL_M:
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
    traj = plan_waypoints(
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
        if horizontal_fence and dist > lim.geofence_radius_m + FENCE_TOL_M:
            raise mission.error(("waypoints", i),
                                f"the planned path toward {name!r} ({s.phase}, t = {t:.1f} s) "
                                f"is {dist:.1f} m from the origin, outside "
                                f"limits.geofence_radius_m {lim.geofence_radius_m:g}")
        if height > lim.max_height_m + FENCE_TOL_M:
            raise mission.error(("waypoints", i),
                                f"the planned path toward {name!r} ({s.phase}, t = {t:.1f} s) "
                                f"reaches {height:.1f} m, above limits.max_height_m "
                                f"{lim.max_height_m:g}")
    return max_dist, max_height
