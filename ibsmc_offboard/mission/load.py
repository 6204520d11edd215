"""Mission files read and validated: :func:`load_mission` and :func:`parse_mission` turn
``type: mission`` YAML (the schema: :mod:`.schema`) into a :class:`~.schema.Mission`, or
raise one :class:`MissionError` naming ``file:line: key``. The values are read with
:mod:`~ibsmc_offboard.yamlio`'s validators, the same for missions and configs; a mission
the limits cannot fly is refused here too, by planning it once (:func:`.placement.preflight`).
"""

from __future__ import annotations

import math
from pathlib import Path
from typing import Any

from ..errors import MissionError
from ..geodesy import parse_angle, project
from ..trajectory import (
    PX4_MPC_ACC_HOR_M_S2,
    PX4_MPC_JERK_AUTO_M_S3,
    PX4_MPC_LAND_SPEED_M_S,
    PX4_MPC_TKO_SPEED_M_S,
    PX4_MPC_YAWRAUTO_MAX_DEG_S,
    STANDARD_GRAVITY_M_S2,
    YAW_MODES,
)
from ..yamlio import (
    Document,
    KeyPath,
    check_header,
    get_ranged,
    get_section,
    get_text,
    parse_text,
    read_text_file,
    reject_unknown,
)
from . import qgc
from .placement import preflight
from .schema import (
    _LAND_KEYS,
    _LIMIT_KEYS,
    _TAKEOFF_KEYS,
    _TOP_KEYS,
    _WAYPOINT_KEYS,
    DEFAULT_BLEND_RADIUS_M,
    DEFAULT_MIN_HEIGHT_M,
    DEFAULT_TAKEOFF_HOLD_S,
    FENCE_TOL_M,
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


def _number(doc: Document, mapping: dict[str, Any], key: str, keypath: KeyPath = (), *,
            default: float | None = None, minimum: float | None = None,
            maximum: float | None = None, strict_min: bool = False) -> float:
    """The shared number rule (:func:`~ibsmc_offboard.yamlio.get_ranged`), in the mission's
    :data:`~.schema.RANGES`."""
    return get_ranged(doc, mapping, key, RANGES, keypath, default=default, minimum=minimum,
                      maximum=maximum, strict_min=strict_min)


def load_mission(path: str | Path) -> Mission:
    """Read and validate a mission file (YAML, or a QGroundControl ``.plan`` / ``QGC WPL``
    file: :mod:`.qgc`); every fault is one :class:`MissionError`."""
    return parse_mission(read_text_file(path, MissionError), str(path))


def parse_mission(text: str, path: str = "<mission>") -> Mission:
    """Validate a mission given as text (``path`` names it in errors)."""
    if qgc.is_qgc(path, text):
        doc, src = qgc.parse_qgc(text, path)
        try:
            mission = _mission_from_document(doc)
            preflight(mission)
        except MissionError as exc:
            raise qgc.relabel(src, exc) from None
        return mission
    doc = parse_text(text, path, error_type=MissionError)   # duplicate keys refused there
    check_header(doc, "mission", (1,))
    mission = _mission_from_document(doc)
    preflight(mission)
    return mission


def _limits(doc: Document) -> MissionLimits:
    sec = get_section(doc, "limits", _LIMIT_KEYS, required=True)
    kp: KeyPath = ("limits",)
    radius = _number(doc, sec, "geofence_radius_m", kp, minimum=0, strict_min=True)
    max_h = _number(doc, sec, "max_height_m", kp, minimum=0, strict_min=True)
    min_h = _number(doc, sec, "min_height_m", kp, default=DEFAULT_MIN_HEIGHT_M, minimum=0)
    if min_h >= max_h:
        raise doc.error((*kp, "min_height_m"),
                   f"must be below limits.max_height_m ({min_h:g} >= {max_h:g})")
    tilt = _number(doc, sec, "max_tilt_deg", kp, default=PX4_MPC_TILTMAX_AIR_DEG, minimum=0,
                   strict_min=True, maximum=PX4_TILT_HARD_CAP_DEG)
    accel = _number(doc, sec, "max_accel_m_s2", kp, default=PX4_MPC_ACC_HOR_M_S2, minimum=0,
                    strict_min=True)
    # Any acceleration of magnitude a needs at most asin(a/g) of tilt (horizontal and
    # downward at once); the trajectory keeps |a| <= max_accel, so this bounds the tilt.
    g = STANDARD_GRAVITY_M_S2
    if accel >= g:
        raise doc.error((*kp, "max_accel_m_s2"),
                   f"{accel:g} m/s^2 is not below g = {g} m/s^2: the vehicle could not "
                   "accelerate downward that fast")
    worst_tilt = math.degrees(math.asin(accel / g))
    if worst_tilt > tilt:
        raise doc.error((*kp, "max_accel_m_s2"),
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
        raise doc.error((*keypath, key), f"{what} height {h:g} m is above "
                   f"limits.max_height_m {limits.max_height_m:g}")
    if h < limits.min_height_m:
        raise doc.error((*keypath, key), f"{what} height {h:g} m is below "
                   f"limits.min_height_m {limits.min_height_m:g}")
    return h


def _speed(doc: Document, mapping: dict[str, Any], key: str, keypath: KeyPath,
           default: float, limit: float, limit_name: str) -> float:
    v = _number(doc, mapping, key, keypath, default=default, minimum=0, strict_min=True)
    if v > limit:
        raise doc.error((*keypath, key), f"{v:g} m/s is above limits.{limit_name} {limit:g}")
    return v


def _mission_from_document(doc: Document) -> Mission:
    d = doc.data
    reject_unknown(doc, d, _TOP_KEYS)
    name = get_text(doc, d, "name", (), default=Path(doc.path).stem or "mission")
    description = d.get("description", "")
    if not isinstance(description, str):
        raise doc.error(("description",), "must be a string")
    limits = _limits(doc)

    cruise = _speed(doc, d, "speed_m_s", (), min(PX4_MPC_XY_CRUISE_M_S, limits.max_speed_m_s),
                    limits.max_speed_m_s, "max_speed_m_s")
    blend = _number(doc, d, "blend_radius_m", (), default=DEFAULT_BLEND_RADIUS_M, minimum=0)
    yaw_mode = d.get("yaw_mode", "track")
    if yaw_mode not in YAW_MODES:
        raise doc.error(("yaw_mode",), f"must be one of {', '.join(YAW_MODES)}, "
                   f"got {yaw_mode!r}")
    if "yaw_deg" in d and yaw_mode != "fixed":
        raise doc.error(("yaw_deg",), f"a mission yaw_deg needs yaw_mode: fixed "
                   f"(yaw_mode is {yaw_mode})")
    yaw_deg = _number(doc, d, "yaw_deg", (), default=0.0) if yaw_mode == "fixed" else 0.0
    if yaw_mode == "fixed" and "yaw_deg" not in d:
        raise doc.error(("yaw_mode",), "yaw_mode: fixed needs a mission yaw_deg")

    waypoints = _waypoints(doc, limits, cruise, blend, yaw_mode)

    tk = get_section(doc, "takeoff", _TAKEOFF_KEYS)
    if "height_m" in tk:
        takeoff_h = _height(doc, limits, tk, "height_m", ("takeoff",), "takeoff")
    else:
        takeoff_h = waypoints[0].height_m
    climb = _speed(doc, tk, "climb_speed_m_s", ("takeoff",),
                   min(PX4_MPC_TKO_SPEED_M_S, limits.max_climb_m_s), limits.max_climb_m_s,
                   "max_climb_m_s")
    takeoff_hold = _number(doc, tk, "hold_s", ("takeoff",), default=DEFAULT_TAKEOFF_HOLD_S,
                           minimum=0)
    ld = get_section(doc, "land", _LAND_KEYS)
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
        raise doc.error(("waypoints",), "missing required list of waypoints")
    items = doc.data["waypoints"]
    if not isinstance(items, list):
        raise doc.error(("waypoints",), "must be a list of waypoints (lines starting '- ')")
    if not items:
        raise doc.error(("waypoints",), "the mission has no waypoints")
    if len(items) > MAX_WAYPOINTS:
        raise doc.error(("waypoints",), f"{len(items)} waypoints, above the bound of "
                   f"{MAX_WAYPOINTS} for one mission")
    out: list[Waypoint] = []
    names: dict[str, int] = {}
    first_kind: WaypointKind | None = None
    holds = 0.0
    for i, item in enumerate(items):
        kp: KeyPath = ("waypoints", i)
        if not isinstance(item, dict):
            raise doc.error(kp, "must be a mapping (name, lat_deg/lon_deg or "
                       "north_m/east_m, height_m, ...)")
        reject_unknown(doc, item, _WAYPOINT_KEYS, kp)
        name = get_text(doc, item, "name", kp, default=f"WP{i + 1}")
        if name in names:
            raise doc.error((*kp, "name"), f"duplicate waypoint name {name!r} (first is "
                       f"waypoints[{names[name]}])")
        names[name] = i
        geo = "lat_deg" in item or "lon_deg" in item
        local = "north_m" in item or "east_m" in item
        if geo and local:
            raise doc.error(kp, "give lat_deg/lon_deg or north_m/east_m, not both")
        if not geo and not local:
            raise doc.error(kp, "missing position: lat_deg and lon_deg, or north_m and east_m")
        kind: WaypointKind = "geodetic" if geo else "local"
        if first_kind is None:
            first_kind = kind
        elif kind != first_kind:
            raise doc.error(kp, f"a {kind} waypoint in a mission whose first waypoint is "
                       f"{first_kind}: use one kind throughout")
        lat = lon = north = east = None
        if geo:
            for key, axis in (("lat_deg", "lat"), ("lon_deg", "lon")):
                if key not in item:
                    raise doc.error((*kp, key), "missing required value")
                try:
                    value = parse_angle(item[key], axis)
                except ValueError as exc:
                    raise doc.error((*kp, key), str(exc)) from None
                if axis == "lat":
                    lat = value
                else:
                    lon = value
            if "down_m" in item:
                raise doc.error((*kp, "down_m"), "geodetic waypoints take height_m "
                           "(above the vehicle's local origin), not down_m")
            height = _height(doc, limits, item, "height_m", kp, f"waypoint {name!r}")
        else:
            north = _number(doc, item, "north_m", kp)
            east = _number(doc, item, "east_m", kp)
            if ("down_m" in item) == ("height_m" in item):
                raise doc.error(kp, "give exactly one of down_m and height_m")
            if "down_m" in item:
                down = _number(doc, item, "down_m", kp)
                height = -down
                _check_height(doc, limits, height, (*kp, "down_m"), f"waypoint {name!r}")
            else:
                height = _height(doc, limits, item, "height_m", kp, f"waypoint {name!r}")
            dist = math.hypot(north, east)
            if dist > limits.geofence_radius_m:
                raise doc.error(kp, f"waypoint {name!r} is {dist:.1f} m from the origin, "
                           f"outside limits.geofence_radius_m {limits.geofence_radius_m:g}")
        speed = _speed(doc, item, "speed_m_s", kp, cruise, limits.max_speed_m_s,
                       "max_speed_m_s")
        hold = _number(doc, item, "hold_s", kp, default=0.0, minimum=0)
        holds += hold
        if holds > MAX_PLAN_DURATION_S:
            raise doc.error((*kp, "hold_s"), f"the holds add up to {holds:g} s, above the "
                       f"bound of {MAX_PLAN_DURATION_S:g} s for one flight")
        radius = _number(doc, item, "blend_radius_m", kp, default=blend, minimum=0)
        yaw: float | None = None
        if "yaw_deg" in item:
            if yaw_mode != "waypoint":
                raise doc.error((*kp, "yaw_deg"), f"a waypoint yaw_deg needs yaw_mode: "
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
        raise doc.error(keypath, f"{what} height {height:g} m is above "
                   f"limits.max_height_m {limits.max_height_m:g}")
    if height < limits.min_height_m:
        raise doc.error(keypath, f"{what} height {height:g} m is below "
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
            if dist > diameter + FENCE_TOL_M:
                raise doc.error(("waypoints", i),
                           f"waypoint {a.name!r} is {dist:.1f} m from {b.name!r}: no origin "
                           f"puts both inside limits.geofence_radius_m "
                           f"{limits.geofence_radius_m:g}")
