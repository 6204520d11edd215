"""PX4's azimuthal equidistant projection (``MapProjection``) and DMS parsing (docs/math.md §8).

PX4 projects GPS onto its local NED frame about its own local origin on a sphere of radius
6 371 000 m (``CONSTANTS_RADIUS_OF_EARTH`` in PX4's ``geo.h``); waypoints must be projected
the same way, about the same origin, or the stadium's 40 m legs are off by ~0.4 %.
"""

from __future__ import annotations

import math
import re

EARTH_RADIUS_M = 6_371_000.0  # PX4 CONSTANTS_RADIUS_OF_EARTH (src/lib/geo/geo.h)


def geodetic_to_ned(lat_deg: float, lon_deg: float, alt_m: float,
                    lat0_deg: float, lon0_deg: float, alt0_m: float
                    ) -> tuple[float, float, float]:
    """(north_m, east_m, down_m) of a point about the reference (lat0, lon0, alt0).

    Horizontal: PX4's ``MapProjection::project``; vertical: ``z = -(alt - alt0)``.
    """
    north, east = project(lat_deg, lon_deg, lat0_deg, lon0_deg)
    return north, east, -(alt_m - alt0_m)


def project(lat_deg: float, lon_deg: float, lat0_deg: float, lon0_deg: float
            ) -> tuple[float, float]:
    """(north_m, east_m): azimuthal equidistant projection about (lat0, lon0)."""
    lat0 = math.radians(lat0_deg)
    lon0 = math.radians(lon0_deg)
    lat = math.radians(lat_deg)
    lon = math.radians(lon_deg)
    sin_lat0, cos_lat0 = math.sin(lat0), math.cos(lat0)
    sin_lat, cos_lat = math.sin(lat), math.cos(lat)
    cos_dlon = math.cos(lon - lon0)
    cos_c = max(-1.0, min(1.0, sin_lat0 * sin_lat + cos_lat0 * cos_lat * cos_dlon))
    c = math.acos(cos_c)
    k = c / math.sin(c) if abs(c) > 0.0 else 1.0
    north = k * (cos_lat0 * sin_lat - sin_lat0 * cos_lat * cos_dlon) * EARTH_RADIUS_M
    east = k * cos_lat * math.sin(lon - lon0) * EARTH_RADIUS_M
    return north, east


def reproject(north_m: float, east_m: float, lat0_deg: float, lon0_deg: float
              ) -> tuple[float, float]:
    """(lat_deg, lon_deg) of a local point: PX4's ``MapProjection::reproject``."""
    lat0 = math.radians(lat0_deg)
    lon0 = math.radians(lon0_deg)
    x_rad = north_m / EARTH_RADIUS_M
    y_rad = east_m / EARTH_RADIUS_M
    c = math.hypot(x_rad, y_rad)
    if abs(c) > 0.0:
        sin_c, cos_c = math.sin(c), math.cos(c)
        lat = math.asin(cos_c * math.sin(lat0) + (x_rad * sin_c * math.cos(lat0)) / c)
        lon = lon0 + math.atan2(y_rad * sin_c,
                                c * math.cos(lat0) * cos_c - x_rad * math.sin(lat0) * sin_c)
    else:
        lat, lon = lat0, lon0
    lon_deg = math.degrees(lon)
    lon_deg = (lon_deg + 180.0) % 360.0 - 180.0
    return math.degrees(lat), lon_deg


def origin_of(lat_deg: float, lon_deg: float, alt_m: float, north_m: float, east_m: float,
              down_m: float) -> tuple[float, float, float]:
    """The reference (lat0, lon0, alt0) about which the point (lat, lon, alt) projects to
    (north, east, down): the inverse of :func:`geodetic_to_ned` in its reference. Used to
    move HOME_POSITION back to the local origin by home's own local x, y, z (its lat/lon
    and its x, y come from the same estimate). Fixed-point iteration on PX4's
    projection: for points within kilometres each step gains about six digits."""
    lat0, lon0 = reproject(-north_m, -east_m, lat_deg, lon_deg)
    for _ in range(4):
        n, e = project(lat_deg, lon_deg, lat0, lon0)
        if abs(n - north_m) < 1e-6 and abs(e - east_m) < 1e-6:
            break
        lat0, lon0 = reproject(n - north_m, e - east_m, lat0, lon0)
    return lat0, lon0, alt_m + down_m


def ned_to_geodetic(north_m: float, east_m: float, down_m: float,
                    lat0_deg: float, lon0_deg: float, alt0_m: float
                    ) -> tuple[float, float, float]:
    lat, lon = reproject(north_m, east_m, lat0_deg, lon0_deg)
    return lat, lon, alt0_m - down_m


_DMS = re.compile(
    r"""^\s*(?P<deg>\d+(?:\.\d+)?)\s*(?:°|deg|d|\s)\s*
        (?:(?P<min>\d+(?:\.\d+)?)\s*(?:'|′|m|\s)\s*)?
        (?:(?P<sec>\d+(?:\.\d+)?)\s*(?:"|″|''|s)?\s*)?
        (?P<hem>[NSEWnsew])\s*$""",
    re.VERBOSE,
)


def parse_angle(value: object, axis: str) -> float:
    """Decimal degrees from a number or a DMS string like ``24°58'05.9"N``.

    ``axis`` is ``"lat"`` or ``"lon"``; it decides the allowed hemisphere letters and range.
    Raises ``ValueError`` with a one-line reason.
    """
    if isinstance(value, bool):
        raise ValueError(f"{axis} must be a number or a DMS string, got {value!r}")
    if isinstance(value, (int, float)):
        try:
            deg = float(value)
        except OverflowError:           # an integer of hundreds of digits
            raise ValueError(f"{axis} must be finite") from None
    elif isinstance(value, str):
        text = value.strip()
        try:
            deg = float(text)
        except ValueError:
            m = _DMS.match(text)
            if not m:
                raise ValueError(f"cannot read {axis} {value!r} (use decimal degrees or "
                                 "DMS like 24°58'05.9\"N)") from None
            d = float(m.group("deg"))
            mi = float(m.group("min") or 0.0)
            s = float(m.group("sec") or 0.0)
            if mi >= 60 or s >= 60:
                raise ValueError(f"{axis} {value!r}: minutes and seconds must be below 60"
                                 ) from None
            hem = m.group("hem").upper()
            allowed = "NS" if axis == "lat" else "EW"
            if hem not in allowed:
                raise ValueError(f"{axis} {value!r}: hemisphere must be one of "
                                 f"{'/'.join(allowed)}") from None
            deg = d + mi / 60.0 + s / 3600.0
            if hem in "SW":
                deg = -deg
    else:
        raise ValueError(f"{axis} must be a number or a DMS string, got {value!r}")
    if not math.isfinite(deg):
        raise ValueError(f"{axis} must be finite")
    limit = 90.0 if axis == "lat" else 180.0
    if not -limit <= deg <= limit:
        raise ValueError(f"{axis} {deg:g} is outside [-{limit:g}, {limit:g}] degrees")
    return deg
