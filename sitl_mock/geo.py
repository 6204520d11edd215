"""The mock's geometry: PX4's local map projection and the attitude conversions it uses.

* :func:`project` / :func:`reproject`: PX4's azimuthal equidistant ``MapProjection``
  (src/lib/geo/geo.cpp, ``MapProjection::project`` and ``MapProjection::reproject``) about
  the estimator's origin, on a sphere of ``CONSTANTS_RADIUS_OF_EARTH`` (geo.h). The mock's
  own copy: the client has its geodesy for missions, and the two must not share it.
* ZYX Euler angles and vector rotation by a unit quaternion (w, x, y, z), ``q_ned_frd``.
* :func:`parse_angle`: the home's latitude or longitude as the command line gives it
  (decimal degrees or degrees, minutes, seconds and a hemisphere letter).
"""

from __future__ import annotations

import math
import re
from collections.abc import Sequence

#: PX4 ``CONSTANTS_RADIUS_OF_EARTH`` (src/lib/geo/geo.h), m
CONSTANTS_RADIUS_OF_EARTH = 6_371_000.0


def project(lat_deg: float, lon_deg: float, lat0_deg: float, lon0_deg: float
            ) -> tuple[float, float]:
    """(north_m, east_m) of (lat, lon) about the origin (lat0, lon0): ``project``."""
    ref_lat, ref_lon = math.radians(lat0_deg), math.radians(lon0_deg)
    lat, lon = math.radians(lat_deg), math.radians(lon_deg)
    ref_sin, ref_cos = math.sin(ref_lat), math.cos(ref_lat)
    sin_lat, cos_lat = math.sin(lat), math.cos(lat)
    cos_d_lon = math.cos(lon - ref_lon)
    arg = max(-1.0, min(1.0, ref_sin * sin_lat + ref_cos * cos_lat * cos_d_lon))
    c = math.acos(arg)
    k = c / math.sin(c) if abs(c) > 0.0 else 1.0
    x = k * (ref_cos * sin_lat - ref_sin * cos_lat * cos_d_lon) * CONSTANTS_RADIUS_OF_EARTH
    y = k * cos_lat * math.sin(lon - ref_lon) * CONSTANTS_RADIUS_OF_EARTH
    return x, y


def reproject(north_m: float, east_m: float, lat0_deg: float, lon0_deg: float
              ) -> tuple[float, float]:
    """(lat_deg, lon_deg) of a local point: ``reproject``. The longitude is wrapped to
    [-180, 180) (PX4 leaves that to the consumer; the mock's GPS needs a valid lon_e7)."""
    ref_lat, ref_lon = math.radians(lat0_deg), math.radians(lon0_deg)
    x_rad = north_m / CONSTANTS_RADIUS_OF_EARTH
    y_rad = east_m / CONSTANTS_RADIUS_OF_EARTH
    c = math.hypot(x_rad, y_rad)
    if abs(c) > 0.0:
        sin_c, cos_c = math.sin(c), math.cos(c)
        lat = math.asin(cos_c * math.sin(ref_lat) + (x_rad * sin_c * math.cos(ref_lat)) / c)
        lon = ref_lon + math.atan2(y_rad * sin_c, c * math.cos(ref_lat) * cos_c
                                   - x_rad * math.sin(ref_lat) * sin_c)
    else:
        lat, lon = ref_lat, ref_lon
    lon_deg = (math.degrees(lon) + 180.0) % 360.0 - 180.0
    return math.degrees(lat), lon_deg


def euler_to_quat(roll: float, pitch: float, yaw: float) -> tuple[float, float, float, float]:
    """``q_ned_frd`` (w, x, y, z) of the ZYX Euler angles (rad)."""
    cr, sr = math.cos(roll / 2), math.sin(roll / 2)
    cp, sp = math.cos(pitch / 2), math.sin(pitch / 2)
    cy, sy = math.cos(yaw / 2), math.sin(yaw / 2)
    return (cr * cp * cy + sr * sp * sy, sr * cp * cy - cr * sp * sy,
            cr * sp * cy + sr * cp * sy, cr * cp * sy - sr * sp * cy)


def quat_to_euler(q: Sequence[float]) -> tuple[float, float, float]:
    """(roll, pitch, yaw) in rad of a quaternion (w, x, y, z), normalised first."""
    n = math.sqrt(sum(c * c for c in q))
    if not n > 0 or not math.isfinite(n):
        raise ValueError("quaternion has zero or non-finite norm")
    w, x, y, z = q[0] / n, q[1] / n, q[2] / n, q[3] / n
    roll = math.atan2(2 * (w * x + y * z), 1 - 2 * (x * x + y * y))
    pitch = math.asin(max(-1.0, min(1.0, 2 * (w * y - z * x))))
    yaw = math.atan2(2 * (w * z + x * y), 1 - 2 * (y * y + z * z))
    return roll, pitch, yaw


def quat_rotate_inverse(q_ned_frd: Sequence[float], v_ned: Sequence[float]
                        ) -> tuple[float, float, float]:
    """``v_frd = R_ned_frd^T v_ned`` for a unit ``q_ned_frd`` (not normalised here: this
    runs at the physics rate)."""
    qw, qx, qy, qz = q_ned_frd
    vx, vy, vz = v_ned
    return ((1 - 2 * (qy * qy + qz * qz)) * vx + 2 * (qx * qy + qw * qz) * vy
            + 2 * (qx * qz - qw * qy) * vz,
            2 * (qx * qy - qw * qz) * vx + (1 - 2 * (qx * qx + qz * qz)) * vy
            + 2 * (qy * qz + qw * qx) * vz,
            2 * (qx * qz + qw * qy) * vx + 2 * (qy * qz - qw * qx) * vy
            + (1 - 2 * (qx * qx + qy * qy)) * vz)


_DMS = re.compile(r"""^(?P<d>\d+(?:\.\d+)?)\s*(?:°|deg|d|\s)\s*
                      (?:(?P<m>\d+(?:\.\d+)?)\s*(?:'|′|m|\s)\s*)?
                      (?:(?P<s>\d+(?:\.\d+)?)\s*(?:"|″|''|s)?\s*)?
                      (?P<h>[NSEWnsew])$""", re.VERBOSE)


def parse_angle(text: str, axis: str) -> float:
    """Degrees of a latitude (``axis`` "lat", within +-90) or longitude ("lon", +-180)
    written as decimal degrees (``24.968``) or DMS with its hemisphere (``24°58'05.9"N``,
    ``121 11 25.2 E``); ValueError with a one-line reason otherwise."""
    t = text.strip()
    try:
        deg = float(t)
    except ValueError:
        m = _DMS.match(t)
        if m is None:
            raise ValueError(f"cannot read {axis} {text!r} (decimal degrees, or DMS like "
                             "24°58'05.9\"N)") from None
        minutes, seconds = float(m["m"] or 0.0), float(m["s"] or 0.0)
        if minutes >= 60.0 or seconds >= 60.0:
            raise ValueError(f"{axis} {text!r}: minutes and seconds must be below 60") \
                from None
        hem = m["h"].upper()
        if hem not in ("NS" if axis == "lat" else "EW"):
            raise ValueError(f"{axis} {text!r}: the hemisphere must be "
                             f"{'N or S' if axis == 'lat' else 'E or W'}") from None
        deg = float(m["d"]) + minutes / 60.0 + seconds / 3600.0
        if hem in "SW":
            deg = -deg
    limit = 90.0 if axis == "lat" else 180.0
    if not math.isfinite(deg):
        raise ValueError(f"{axis} must be finite, got {text!r}")
    if not -limit <= deg <= limit:
        raise ValueError(f"{axis} {deg:g} is outside -{limit:g}..{limit:g} degrees")
    return deg
