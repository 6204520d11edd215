"""PX4's matrix-library and ControlMath helpers, transcribed for the mock (plain floats).

Written from PX4-Autopilot's sources (a70a558, just after v1.16), not from the client:

* ``src/lib/matrix/matrix/Quaternion.hpp``: the Hamilton product, ``inversed``,
  ``canonical``, ``dcm_z``, ``Quaternion(const Dcm&)`` and ``Quaternion(src, dst)``;
* ``src/modules/mc_pos_control/PositionControl/ControlMath.cpp``: ``constrainXY``,
  ``limitTilt``, ``bodyzToAttitude``, ``thrustToAttitude``, ``addIfNotNan``.

The branches, thresholds and the order of operations follow PX4 line by line, so that the
mock agrees with PX4's double build to round-off (tests/unit/test_px4_golden.py checks it
against PX4's own output, tests/data/px4_golden/). PX4's ``math::min``/``max``/``constrain``
are ``(a < b) ? a : b`` and so on: with a NaN they return what the comparison picks,
unlike Python's ``min``; :func:`px4_min` and friends keep PX4's rule.
"""

from __future__ import annotations

import math

Vec2 = tuple[float, float]
Vec3 = tuple[float, float, float]
Quat = tuple[float, float, float, float]

#: ``FLT_EPSILON`` of ``<float.h>``: PX4's thresholds keep the float value in every build
FLT_EPSILON = 1.1920929e-07
#: ``CONSTANTS_ONE_G`` (PX4 src/lib/geo/geo.h), m/s^2
CONSTANTS_ONE_G = 9.80665
NAN = float("nan")


def px4_min(a: float, b: float) -> float:
    """PX4 ``math::min`` (src/lib/mathlib/math/Limits.hpp): ``(a < b) ? a : b``."""
    return a if a < b else b


def px4_max(a: float, b: float) -> float:
    """PX4 ``math::max``: ``(a > b) ? a : b``."""
    return a if a > b else b


def px4_constrain(x: float, lo: float, hi: float) -> float:
    """PX4 ``math::constrain``: ``(x < lo) ? lo : ((x > hi) ? hi : x)`` (NaN passes)."""
    return lo if x < lo else (hi if x > hi else x)


def acos_nan(x: float) -> float:
    """``acosf``: NaN outside [-1, 1] (Python's ``math.acos`` raises there)."""
    return math.acos(x) if -1.0 <= x <= 1.0 else NAN


def asin_nan(x: float) -> float:
    return math.asin(x) if -1.0 <= x <= 1.0 else NAN


# ------------------------------------------------------------------ quaternions (matrix lib)

def q_mul(p: Quat, q: Quat) -> Quat:
    """Quaternion.hpp ``operator*``: the Hamilton product p q."""
    return (p[0] * q[0] - p[1] * q[1] - p[2] * q[2] - p[3] * q[3],
            p[0] * q[1] + p[1] * q[0] + p[2] * q[3] - p[3] * q[2],
            p[0] * q[2] - p[1] * q[3] + p[2] * q[0] + p[3] * q[1],
            p[0] * q[3] + p[1] * q[2] - p[2] * q[1] + p[3] * q[0])


def q_inversed(q: Quat) -> Quat:
    """Quaternion.hpp ``inversed``: conjugate over the squared norm."""
    n2 = q[0] * q[0] + q[1] * q[1] + q[2] * q[2] + q[3] * q[3]
    return (q[0] / n2, -q[1] / n2, -q[2] / n2, -q[3] / n2)


def q_normalized(q: Quat) -> Quat:
    """Vector.hpp ``normalize``: divide by the norm."""
    n = math.sqrt(q[0] * q[0] + q[1] * q[1] + q[2] * q[2] + q[3] * q[3])
    return (q[0] / n, q[1] / n, q[2] / n, q[3] / n)


def q_canonical(q: Quat) -> Quat:
    """Quaternion.hpp ``canonical``: times the sign of the first component whose magnitude
    exceeds ``FLT_EPSILON`` (w, x, y, z in that order); unchanged if none does."""
    for c in q:
        if abs(c) > FLT_EPSILON:
            s = c / abs(c)
            return (q[0] * s, q[1] * s, q[2] * s, q[3] * s)
    return q


def q_dcm_z(q: Quat) -> Vec3:
    """Quaternion.hpp ``dcm_z``: third column of the rotation matrix of q (as written
    there, ``a^2 - b^2 - c^2 + d^2`` on z, which does not assume |q| = 1)."""
    a, b, c, d = q
    return (2.0 * (a * c + b * d), 2.0 * (c * d - a * b), a * a - b * b - c * c + d * d)


def q_from_dcm(r: tuple[Vec3, Vec3, Vec3]) -> Quat:
    """Quaternion.hpp ``Quaternion(const Dcm&)``: trace branch when the trace is positive,
    else the branch of the largest diagonal element (whose component is positive; w may be
    negative). Neither the matrix nor the result is normalised. ``r[i][j]`` is R(i, j)."""
    t = r[0][0] + r[1][1] + r[2][2]
    if t > 0.0:
        t = math.sqrt(1.0 + t)
        w = 0.5 * t
        t = 0.5 / t
        return (w, (r[2][1] - r[1][2]) * t, (r[0][2] - r[2][0]) * t, (r[1][0] - r[0][1]) * t)
    if r[0][0] > r[1][1] and r[0][0] > r[2][2]:
        t = math.sqrt(1.0 + r[0][0] - r[1][1] - r[2][2])
        x = 0.5 * t
        t = 0.5 / t
        return ((r[2][1] - r[1][2]) * t, x, (r[1][0] + r[0][1]) * t, (r[0][2] + r[2][0]) * t)
    if r[1][1] > r[2][2]:
        t = math.sqrt(1.0 - r[0][0] + r[1][1] - r[2][2])
        y = 0.5 * t
        t = 0.5 / t
        return ((r[0][2] - r[2][0]) * t, (r[1][0] + r[0][1]) * t, y, (r[2][1] + r[1][2]) * t)
    t = math.sqrt(1.0 - r[0][0] - r[1][1] + r[2][2])
    z = 0.5 * t
    t = 0.5 / t
    return ((r[1][0] - r[0][1]) * t, (r[0][2] + r[2][0]) * t, (r[2][1] + r[1][2]) * t, z)


def cross(a: Vec3, b: Vec3) -> Vec3:
    return (a[1] * b[2] - a[2] * b[1], a[2] * b[0] - a[0] * b[2], a[0] * b[1] - a[1] * b[0])


def dot(a: Vec3, b: Vec3) -> float:
    return a[0] * b[0] + a[1] * b[1] + a[2] * b[2]


def q_between(src: Vec3, dst: Vec3, eps: float = 1e-5) -> Quat:
    """Quaternion.hpp ``Quaternion(src, dst, eps)``: the shortest rotation taking src onto
    dst; for opposite vectors (|src x dst| < eps, src . dst < 0) a half turn about src x
    (the axis of src's smallest component)."""
    cr = cross(src, dst)
    dt = dot(src, dst)
    if math.sqrt(dot(cr, cr)) < eps and dt < 0.0:
        ax, ay, az = abs(src[0]), abs(src[1]), abs(src[2])
        if ax < ay:
            axis = (1.0, 0.0, 0.0) if ax < az else (0.0, 0.0, 1.0)
        else:
            axis = (0.0, 1.0, 0.0) if ay < az else (0.0, 0.0, 1.0)
        w = 0.0
        cr = cross(src, axis)
    else:
        w = dt + math.sqrt(dot(src, src) * dot(dst, dst))
    return q_normalized((w, cr[0], cr[1], cr[2]))


# ------------------------------------------------------------------ ControlMath.cpp

def add_if_not_nan(setpoint: float, addition: float) -> float:
    """ControlMath ``addIfNotNan``: both finite: the sum; setpoint NaN: the addition;
    addition NaN: the setpoint."""
    if math.isfinite(setpoint) and math.isfinite(addition):
        return setpoint + addition
    if not math.isfinite(setpoint):
        return addition
    return setpoint


def _norm2(x: float, y: float) -> float:
    return math.sqrt(x * x + y * y)


def constrain_xy(v0: Vec2, v1: Vec2, max_norm: float) -> Vec2:
    """ControlMath ``constrainXY``: ``v0 + v1`` limited to norm ``max_norm``, v0 first.

    As PX4, ``normalized()`` divides by the norm without a guard (a zero or NaN vector
    gives NaN)."""
    sx, sy = v0[0] + v1[0], v0[1] + v1[1]
    n0 = _norm2(v0[0], v0[1])
    if _norm2(sx, sy) <= max_norm:
        return (sx, sy)
    if n0 >= max_norm:
        return (_div(v0[0], n0) * max_norm, _div(v0[1], n0) * max_norm)
    if abs(_norm2(v1[0] - v0[0], v1[1] - v0[1])) < 0.001:
        return (_div(v0[0], n0) * max_norm, _div(v0[1], n0) * max_norm)
    n1 = _norm2(v1[0], v1[1])
    if n0 < 0.001:
        return (_div(v1[0], n1) * max_norm, _div(v1[1], n1) * max_norm)
    ux, uy = _div(v1[0], n1), _div(v1[1], n1)
    m = ux * v0[0] + uy * v0[1]
    c = (v0[0] * v0[0] + v0[1] * v0[1]) - max_norm * max_norm
    s = -m + math.sqrt(m * m - c)
    return (v0[0] + ux * s, v0[1] + uy * s)


def _div(a: float, b: float) -> float:
    """IEEE division as C does it (0/0 and x/0 give NaN/inf instead of raising)."""
    if b == 0.0:
        if a == 0.0 or a != a:
            return NAN
        return math.copysign(math.inf, a) * math.copysign(1.0, b)
    return a / b


def limit_tilt(body_unit: Vec3, world_unit: Vec3, max_angle: float) -> Vec3:
    """ControlMath ``limitTilt``: tilt of ``body_unit`` from ``world_unit`` at most
    ``max_angle`` (rad). A rejection below ``FLT_EPSILON`` (squared) gets only its x set to
    1 (y kept), as PX4 does."""
    d = dot(body_unit, world_unit)
    angle = px4_min(acos_nan(d), max_angle)
    rx = body_unit[0] - d * world_unit[0]
    ry = body_unit[1] - d * world_unit[1]
    rz = body_unit[2] - d * world_unit[2]
    if rx * rx + ry * ry + rz * rz < FLT_EPSILON:
        rx = 1.0
    n = math.sqrt(rx * rx + ry * ry + rz * rz)
    c, s = math.cos(angle), math.sin(angle)
    return (c * world_unit[0] + s * (rx / n), c * world_unit[1] + s * (ry / n),
            c * world_unit[2] + s * (rz / n))


def bodyz_to_attitude(body_z: Vec3, yaw_sp: float) -> Quat:
    """ControlMath ``bodyzToAttitude``: ``q_d`` whose body z axis is ``body_z`` (NED) and
    whose nose points to ``yaw_sp`` (rad)."""
    zx, zy, zz = body_z
    if zx * zx + zy * zy + zz * zz < FLT_EPSILON:
        zz = 1.0        # zero vector: only z is set, x and y are kept (PX4)
    n = math.sqrt(zx * zx + zy * zy + zz * zz)
    zx, zy, zz = zx / n, zy / n, zz / n
    y_c = (-math.sin(yaw_sp), math.cos(yaw_sp), 0.0)
    bx = cross(y_c, (zx, zy, zz))
    if zz < 0.0:        # keep the nose to the front while upside down
        bx = (-bx[0], -bx[1], -bx[2])
    if abs(zz) < 0.000001:
        bx = (0.0, 0.0, 1.0)    # thrust in the xy plane: yaw is not used
    nx = math.sqrt(dot(bx, bx))
    bx = (bx[0] / nx, bx[1] / nx, bx[2] / nx)
    by = cross((zx, zy, zz), bx)
    r = ((bx[0], by[0], zx), (bx[1], by[1], zy), (bx[2], by[2], zz))
    return q_from_dcm(r)


def thrust_to_attitude(thr_sp: Vec3, yaw_sp: float) -> tuple[Quat, float]:
    """ControlMath ``thrustToAttitude``: (``q_d``, ``thrust_body[2]`` = -|thr_sp|)."""
    q = bodyz_to_attitude((-thr_sp[0], -thr_sp[1], -thr_sp[2]), yaw_sp)
    return q, -math.sqrt(dot(thr_sp, thr_sp))
