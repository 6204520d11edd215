"""From a desired acceleration to attitude and collective thrust (docs/math.md §3; eqs 11-13,
27-29).

The body thrust axis must point along the specific force the acceleration needs:

* z-up (the paper's, thrust ``+T`` along body z): ``T R e3 = m (a + g e3)``; eqs 27-29
  give roll and pitch for the commanded yaw and ``T = m (a + g e3) . u`` with ``u = R e3``
  the *current* body z axis (the thrust is the projection of the needed force on it).
* NED/FRD (thrust along ``-z_body``): ``T R e3 = m (g e3 - a)``; with
  ``b = (g e3 - a) / |g e3 - a|``: ``phi_d = asin(b_x spsi - b_y cpsi)``,
  ``theta_d = atan2(b_x cpsi + b_y spsi, b_z)``, ``T = m (g e3 - a) . (R e3)``.

Limits, in PX4's order (``PositionControl::_accelerationControl``): the tilt of the thrust
axis is limited first, keeping the vertical component of the needed force (altitude has
priority, as PX4 does); then the thrust is normalised through the hover thrust,
``thrust_norm = T / (m g) * hover_thrust`` (PX4 maps acceleration to thrust linearly
through ``MPC_THR_HOVER``), and clamped to ``[MPC_THR_MIN, MPC_THR_MAX]``: the vertical
part first, the horizontal within what is left (``PositionControl::_velocityControl``:
``thrust_max_xy = sqrt(thr_max^2 - thr_z^2)``).
``saturated`` says a limit was hit; ``a_achieved`` is the acceleration the limited
command gives at the current attitude (``g e3 - T/m R e3`` in NED), for anti-windup.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from ..frames import euler_to_quat, wrap_pi

FloatArray = NDArray[np.float64]
Vec = Sequence[float] | FloatArray

__all__ = ["AttitudeThrust", "allocate_ned", "allocate_zup"]


@dataclass(frozen=True)
class AttitudeThrust:
    q_d: tuple[float, float, float, float]   # desired attitude (w, x, y, z), body -> world
    roll_d: float                            # rad
    pitch_d: float                           # rad
    yaw_d: float                             # rad, wrapped to (-pi, pi]
    thrust_n: float                          # collective thrust after the limits, N
    thrust_norm: float                       # 0..1 for SET_ATTITUDE_TARGET (NED); NaN in z-up
                                             # unless a maximum thrust is given
    saturated: bool                          # tilt or thrust limit hit (drives anti-windup)
    a_achieved: FloatArray                   # acceleration the limited command gives (world)
    tilt_limited: bool = False
    thrust_limited: bool = False


def _body_z(R: FloatArray | None) -> tuple[float, float, float] | None:
    if R is None:
        return None
    col = np.asarray(R, dtype=float)[:, 2].tolist()
    return (col[0], col[1], col[2])


def _limit_tilt(bx: float, by: float, bz: float, tilt_max: float
                ) -> tuple[float, float, float, bool]:
    """Rotate the unit thrust axis b toward vertical so its tilt is at most ``tilt_max``."""
    cmax = math.cos(tilt_max)
    if bz >= cmax:
        return bx, by, bz, False
    h = math.hypot(bx, by)
    if h > 1e-12:
        hx, hy = bx / h, by / h
    else:  # pointing straight down: no azimuth to keep, tilt toward +x
        hx, hy = 1.0, 0.0
    smax = math.sin(tilt_max)
    return smax * hx, smax * hy, cmax, True


def allocate_ned(a_ned: Vec, yaw_d: float, R_ned_frd: FloatArray | None, mass_kg: float,
                 g: float, hover_thrust_norm: float, tilt_max_rad: float | None = None,
                 thrust_min_norm: float = 0.0, thrust_max_norm: float = 1.0,
                 prioritise_vertical: bool = True, thrust_xy_margin_norm: float = 0.0
                 ) -> AttitudeThrust:
    """docs/math.md §3 in NED/FRD: desired acceleration (m/s^2, gravity excluded) -> attitude +
    thrust.

    ``R_ned_frd`` is the current attitude; the thrust is the projection of the needed force
    on its body z axis. ``None`` means "assume the desired attitude is reached" (thrust =
    the force's magnitude). ``hover_thrust_norm`` in (0, 1] is PX4's ``MPC_THR_HOVER``.
    ``prioritise_vertical``: a force above the thrust limit keeps its vertical part and
    gives up horizontal, as PX4's position control does (else: its direction is kept and
    its magnitude clamped, altitude lost with the rest), keeping
    ``thrust_xy_margin_norm`` (PX4's ``MPC_THR_XY_MARG``, normalised thrust) of it for the
    horizontal: the vertical gets at most ``sqrt(thr_max^2 - min(thr_xy, margin)^2)``.
    """
    if not hover_thrust_norm > 0:
        raise ValueError("hover_thrust_norm must be > 0")
    if isinstance(a_ned, np.ndarray):
        ax, ay, az = a_ned.tolist()
    else:
        ax, ay, az = (float(a) for a in a_ned)
    # Needed specific force direction: thrust along -z_body, so body z = (g e3 - a)/|.|
    fx, fy, fz = -ax, -ay, g - az
    n = math.sqrt(fx * fx + fy * fy + fz * fz)
    if n > 1e-9:
        bx, by, bz = fx / n, fy / n, fz / n
    else:  # free fall commanded: keep level, zero thrust
        bx, by, bz = 0.0, 0.0, 1.0
    tilt_limited = False
    if tilt_max_rad is not None:
        bx, by, bz, tilt_limited = _limit_tilt(bx, by, bz, tilt_max_rad)
        if tilt_limited:
            # keep the vertical component of the needed force (PX4: altitude first)
            n = max(fz, 0.0) / bz
            fx, fy, fz = bx * n, by * n, bz * n
    xy_limited = False
    fz_max = thrust_max_norm * g / hover_thrust_norm
    if prioritise_vertical and fz > 0.0 and fx * fx + fy * fy + fz * fz > fz_max * fz_max:
        # PX4 PositionControl::_velocityControl (src/modules/mc_pos_control/
        # PositionControl/PositionControl.cpp, "Prioritize vertical control while keeping
        # a horizontal margin"): above the maximum thrust the vertical part is saturated
        # first, to sqrt(thr_max^2 - min(thr_xy, MPC_THR_XY_MARG)^2), then the horizontal
        # is cut to what is left, thrust_max_xy = sqrt(thr_max^2 - thr_z^2), keeping its
        # direction; in specific force (m/s^2) through the hover thrust, as
        # PositionControl::_accelerationControl scales acceleration to thrust (thrust =
        # a * MPC_THR_HOVER / g)
        # The margin kept is at most what the tilt limit lets the maximum thrust lean by
        # (fz_max sin(tilt_max)): the vertical's cut must not tilt the thrust past the
        # limit. PX4 does not bound it so (its tilt can pass MPC_TILTMAX_LND near the
        # ground by up to asin(MPC_THR_XY_MARG / MPC_THR_MAX), 17.5 deg by default); the
        # tilt limit here is the envelope every setpoint is held to.
        h = math.hypot(fx, fy)
        kept = min(h, thrust_xy_margin_norm * g / hover_thrust_norm)
        if tilt_max_rad is not None:
            kept = min(kept, fz_max * math.sin(tilt_max_rad))
        fz = min(fz, math.sqrt(max(fz_max * fz_max - kept * kept, 0.0)))
        h_max = math.sqrt(max(fz_max * fz_max - fz * fz, 0.0))
        if h > h_max:
            fx, fy = (fx * h_max / h, fy * h_max / h) if h > 1e-12 else (0.0, 0.0)
        xy_limited = True
        n = math.sqrt(fx * fx + fy * fy + fz * fz)
        bx, by, bz = fx / n, fy / n, fz / n
    yaw = wrap_pi(yaw_d)
    cy, sy = math.cos(yaw), math.sin(yaw)
    roll = math.asin(max(-1.0, min(1.0, bx * sy - by * cy)))
    pitch = math.atan2(bx * cy + by * sy, bz)
    u = _body_z(R_ned_frd)
    if u is None:
        u = (bx, by, bz)
    t_n = mass_kg * (fx * u[0] + fy * u[1] + fz * u[2])
    weight = mass_kg * g
    norm = t_n / weight * hover_thrust_norm
    clamped = min(thrust_max_norm, max(thrust_min_norm, norm))
    thrust_limited = clamped != norm or xy_limited
    t_n = clamped / hover_thrust_norm * weight
    k = t_n / mass_kg
    a_ach = np.array((-k * u[0], -k * u[1], g - k * u[2]))
    return AttitudeThrust(q_d=euler_to_quat(roll, pitch, yaw), roll_d=roll, pitch_d=pitch,
                          yaw_d=yaw, thrust_n=t_n, thrust_norm=clamped,
                          saturated=tilt_limited or thrust_limited, a_achieved=a_ach,
                          tilt_limited=tilt_limited, thrust_limited=thrust_limited)


def allocate_zup(a_zup: Vec, yaw_d: float, R_world_body: FloatArray | None, mass_kg: float,
                 g: float, tilt_max_rad: float | None = None,
                 thrust_min_n: float | None = None, thrust_max_n: float | None = None
                 ) -> AttitudeThrust:
    """Eqs 27-29 in the paper's z-up frame (the replication); no limits by default.

    phi_d   = asin((ax spsi - ay cpsi) / (sgn(az + g) |a + g e3|))   (eq 27)
    theta_d = atan((ax cpsi + ay spsi) / (az + g))                    (eq 28, atan as printed)
    T       = m (ax ux + ay uy + (az + g) uz)                         (eq 29, u = current
                                                                       body z axis)

    For ``az + g > 0`` (all but the hardest decelerations) this is eq 27 as printed. With
    ``az + g < 0`` eq 28's atan keeps the body upright (cos theta > 0), so the force
    ``m (a + g e3)`` points along *minus* the body z axis and ``T R e3 = m (a + g e3)``
    (docs/math.md §3, which eqs 27-29 follow from) holds only with ``T = -m |a + g e3|``; eq 27's
    square root then takes that sign, or the roll command would point the wrong way.
    T is then negative: an ideal actuator delivers it, rotors deliver nothing.
    ``thrust_norm`` is ``T / thrust_max_n`` when a maximum is given, else NaN.
    """
    if isinstance(a_zup, np.ndarray):
        ax, ay, az = a_zup.tolist()
    else:
        ax, ay, az = (float(a) for a in a_zup)
    fx, fy, fz = ax, ay, az + g
    tilt_limited = False
    if tilt_max_rad is not None:
        n = math.sqrt(fx * fx + fy * fy + fz * fz)
        if n > 1e-9:
            bx, by, bz, tilt_limited = _limit_tilt(fx / n, fy / n, fz / n, tilt_max_rad)
            if tilt_limited:
                m = max(fz, 0.0) / bz
                fx, fy, fz = bx * m, by * m, bz * m
    yaw = wrap_pi(yaw_d)
    cy, sy = math.cos(yaw), math.sin(yaw)
    n = math.sqrt(fx * fx + fy * fy + fz * fz)
    if fz < 0:
        n = -n  # the sign of T that keeps eqs 27-29 consistent (see the docstring)
    roll = math.asin(max(-1.0, min(1.0, (fx * sy - fy * cy) / n))) if abs(n) > 1e-9 else 0.0
    num = fx * cy + fy * sy
    # atan(num / fz) of eq 28, written to survive fz = 0
    pitch = math.atan2(num if fz >= 0 else -num, abs(fz))
    u = _body_z(R_world_body)
    if u is None:
        R_d_e3 = (math.cos(roll) * math.sin(pitch) * cy + math.sin(roll) * sy,
                  math.cos(roll) * math.sin(pitch) * sy - math.sin(roll) * cy,
                  math.cos(roll) * math.cos(pitch))
        u = R_d_e3
    t_n = mass_kg * (fx * u[0] + fy * u[1] + fz * u[2])
    t_lim = t_n
    if thrust_min_n is not None:
        t_lim = max(thrust_min_n, t_lim)
    if thrust_max_n is not None:
        t_lim = min(thrust_max_n, t_lim)
    thrust_limited = t_lim != t_n
    k = t_lim / mass_kg
    a_ach = np.array((k * u[0], k * u[1], k * u[2] - g))
    norm = t_lim / thrust_max_n if thrust_max_n else float("nan")
    return AttitudeThrust(q_d=euler_to_quat(roll, pitch, yaw), roll_d=roll, pitch_d=pitch,
                          yaw_d=yaw, thrust_n=t_lim, thrust_norm=norm,
                          saturated=tilt_limited or thrust_limited, a_achieved=a_ach,
                          tilt_limited=tilt_limited, thrust_limited=thrust_limited)
