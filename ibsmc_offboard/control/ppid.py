"""PX4's multicopter position controller (``mc_pos_control``): the P-PID cascade.

A line-by-line reading of PX4's ``PositionControl`` (v1.14-v1.16, PositionControl.cpp), used
twice:
by the mock autopilot for its own modes (Hold, Takeoff, Land, RTL, Position, offboard
position/velocity/acceleration setpoints) and by the flight side as the "PX4 baseline" the
paper's IB-SMC replaced. One implementation, so the two cannot drift apart.

The cascade (NED, m, m/s, m/s^2; thrust normalised, negative z is up):

1. position P: ``v_sp = K_pos (p_sp - p) + v_ff``; NaN terms are skipped (PX4's
   ``addIfNotNan``); horizontal speed limited with ``constrainXY`` (the P part has
   priority), vertical to ``[-MPC_Z_VEL_MAX_UP, MPC_Z_VEL_MAX_DN]``;
2. velocity PID: ``a_sp = a_ff + K_p (v_sp - v) + I - K_d v_dot`` (D on the measured,
   low-passed velocity derivative, ``MPC_VELD_LP``), ``I_z`` clamped to +-g;
3. acceleration to thrust: ``body_z = normalize(-a_x, -a_y, g)`` (``MPC_ACC_DECOUPLE`` = 1),
   tilt-limited to ``MPC_TILTMAX_AIR``; ``thr_z = a_z T_h / g - T_h``;
   ``collective = min(thr_z / cos(tilt), -T_min)``; ``thr_sp = body_z collective``;
4. saturation, vertical first, keeping ``MPC_THR_XY_MARG`` for the horizontal;
5. anti-windup: vertical by clamping the error at the thrust limits, horizontal by
   tracking (Rundqwist 1990) with gain ``2 / K_p``; then ``I += K_i e dt``;
6. attitude: ``ControlMath::thrustToAttitude`` builds ``q_d`` from ``-thr_sp`` and the yaw
   setpoint, and the collective normalised thrust is ``|thr_sp|``.

Gravity is PX4's own ``CONSTANTS_ONE_G`` (9.80665 m/s^2, ``geo.h``) by default: this is the
autopilot's arithmetic, not the plant's. Pure code on plain floats (it runs at 100 Hz in
the mock): the state is an explicit frozen :class:`PX4PosState`; :func:`position_control`
is the pure step and :class:`PX4PositionControl` a thin holder of the state.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, field, replace

import numpy as np

from ..frames import matrix_to_quat

__all__ = [
    "CONSTANTS_ONE_G",
    "PX4PosOutput",
    "PX4PosParams",
    "PX4PosState",
    "PX4PositionControl",
    "bodyz_to_attitude",
    "constrain_xy",
    "limit_tilt",
    "position_control",
    "setpoint_valid",
    "thrust_to_attitude",
]

CONSTANTS_ONE_G = 9.80665  # PX4 src/lib/geo/geo.h
NAN = float("nan")

Vec3 = tuple[float, float, float]
Quat = tuple[float, float, float, float]


@dataclass(frozen=True)
class PX4PosParams:
    """PX4's ``MPC_*`` parameters the cascade uses; defaults: PX4's (mc_pos_control/*_params.c)."""

    xy_p: float = 0.95              # MPC_XY_P, 1/s
    z_p: float = 1.0                # MPC_Z_P, 1/s
    xy_vel_p: float = 1.8           # MPC_XY_VEL_P_ACC, 1/s
    xy_vel_i: float = 0.4           # MPC_XY_VEL_I_ACC, 1/s^2
    xy_vel_d: float = 0.2           # MPC_XY_VEL_D_ACC, -
    z_vel_p: float = 4.0            # MPC_Z_VEL_P_ACC, 1/s
    z_vel_i: float = 2.0            # MPC_Z_VEL_I_ACC, 1/s^2
    z_vel_d: float = 0.0            # MPC_Z_VEL_D_ACC, -
    xy_vel_max: float = 12.0        # MPC_XY_VEL_MAX, m/s
    z_vel_max_up: float = 3.0       # MPC_Z_VEL_MAX_UP, m/s
    z_vel_max_dn: float = 1.5       # MPC_Z_VEL_MAX_DN, m/s
    tilt_max_deg: float = 45.0      # MPC_TILTMAX_AIR, deg
    thr_min: float = 0.12           # MPC_THR_MIN, normalised
    thr_max: float = 1.0            # MPC_THR_MAX, normalised
    thr_hover: float = 0.5          # MPC_THR_HOVER, normalised
    thr_xy_margin: float = 0.3      # MPC_THR_XY_MARG, normalised
    veld_lp_hz: float = 5.0         # MPC_VELD_LP, Hz (velocity-derivative low-pass)
    acc_decouple: bool = True       # MPC_ACC_DECOUPLE = 1 (v1.15+; v1.14 behaves as 1)
    gravity_m_s2: float = CONSTANTS_ONE_G

    def __post_init__(self) -> None:
        for name in ("xy_p", "z_p", "xy_vel_p", "xy_vel_i", "xy_vel_d", "z_vel_p", "z_vel_i",
                     "z_vel_d", "xy_vel_max", "z_vel_max_up", "z_vel_max_dn", "thr_min",
                     "thr_xy_margin", "veld_lp_hz"):
            value = getattr(self, name)
            if not (math.isfinite(value) and value >= 0.0):
                raise ValueError(f"{name} must be finite and >= 0, got {value}")
        if not self.xy_vel_p > 0.0:
            raise ValueError("xy_vel_p (MPC_XY_VEL_P_ACC) must be > 0: it scales anti-windup")
        if not 0.0 < self.tilt_max_deg <= 89.0:
            raise ValueError("tilt_max_deg must be in (0, 89] (PX4 caps MPC_TILTMAX_AIR at 89)")
        if not 0.0 <= self.thr_min < self.thr_max <= 1.0:
            raise ValueError("need 0 <= thr_min < thr_max <= 1")
        if not 0.0 < self.thr_hover < 1.0:
            raise ValueError(f"thr_hover must be in (0, 1), got {self.thr_hover}")
        if not (math.isfinite(self.gravity_m_s2) and self.gravity_m_s2 > 0.0):
            raise ValueError("gravity_m_s2 must be > 0")

    @property
    def tilt_max_rad(self) -> float:
        return math.radians(self.tilt_max_deg)


@dataclass(frozen=True)
class PX4PosState:
    """The cascade's memory: velocity integral and the velocity-derivative filter."""

    vel_int: Vec3 = (0.0, 0.0, 0.0)      # integral of the velocity error times K_i, m/s^2
    vel_prev: Vec3 | None = None         # last velocity seen, m/s (None before the first)
    vel_dot: Vec3 = (0.0, 0.0, 0.0)      # low-passed velocity derivative, m/s^2


@dataclass(frozen=True)
class PX4PosOutput:
    """One step's result; NED, normalised thrust."""

    a_ned: Vec3                 # acceleration setpoint after the velocity PID, m/s^2
    thrust_ned: Vec3            # normalised thrust vector setpoint (z < 0 is up)
    q_d: Quat                   # desired attitude (w, x, y, z), body FRD -> NED
    thrust_norm: float          # collective normalised thrust |thrust_ned|, 0..1
    v_sp: Vec3                  # velocity setpoint after the position P and limits (NaN: none)
    yaw_sp: float               # yaw actually commanded, rad
    valid: bool                 # the setpoint was usable (PositionControl::_inputValid)
    saturated_xy: bool = False  # horizontal thrust was limited
    saturated_z: bool = False   # vertical thrust at a limit


def _isnan(x: float) -> bool:
    return x != x


def _add_if_not_nan(sp: float, add: float) -> float:
    """PX4 ``ControlMath::addIfNotNan``: a NaN setpoint takes the addition; NaN adds nothing."""
    if _isnan(sp):
        return add
    if _isnan(add):
        return sp
    return sp + add


def constrain_xy(v0: tuple[float, float], v1: tuple[float, float], max_norm: float
                 ) -> tuple[float, float]:
    """PX4 ``ControlMath::constrainXY``: limit ``|v0 + v1|`` to ``max_norm``, v0 first."""
    sx, sy = v0[0] + v1[0], v0[1] + v1[1]
    if math.hypot(sx, sy) <= max_norm:
        return (sx, sy)
    n0 = math.hypot(v0[0], v0[1])
    if n0 >= max_norm:
        return (v0[0] / n0 * max_norm, v0[1] / n0 * max_norm)
    if math.hypot(v1[0] - v0[0], v1[1] - v0[1]) < 0.001:
        return (v0[0] / n0 * max_norm, v0[1] / n0 * max_norm) if n0 > 0 else (0.0, 0.0)
    n1 = math.hypot(v1[0], v1[1])
    if n0 < 0.001:
        return (v1[0] / n1 * max_norm, v1[1] / n1 * max_norm)
    ux, uy = v1[0] / n1, v1[1] / n1
    m = ux * v0[0] + uy * v0[1]
    c = v0[0] * v0[0] + v0[1] * v0[1] - max_norm * max_norm
    s = -m + math.sqrt(m * m - c)
    return (v0[0] + ux * s, v0[1] + uy * s)


def limit_tilt(body_z: Vec3, max_angle_rad: float) -> Vec3:
    """PX4 ``ControlMath::limitTilt`` about the world z axis (0, 0, 1)."""
    bx, by, bz = body_z
    dot = max(-1.0, min(1.0, bz))
    angle = min(math.acos(dot), max_angle_rad)
    rx, ry = bx, by  # rejection of body_z from e_z (its z part is zero)
    n2 = rx * rx + ry * ry
    if n2 < 1.1920929e-07:  # FLT_EPSILON: exactly parallel
        rx, ry, n2 = 1.0, 0.0, 1.0
    n = math.sqrt(n2)
    s = math.sin(angle)
    return (s * rx / n, s * ry / n, math.cos(angle))


def bodyz_to_attitude(body_z: Vec3, yaw_sp: float) -> Quat:
    """PX4 ``ControlMath::bodyzToAttitude``: the attitude whose body z axis is ``body_z``."""
    zx, zy, zz = body_z
    n2 = zx * zx + zy * zy + zz * zz
    if n2 < 1.1920929e-07:
        zx, zy, zz, n2 = 0.0, 0.0, 1.0, 1.0
    n = math.sqrt(n2)
    zx, zy, zz = zx / n, zy / n, zz / n
    ycx, ycy = -math.sin(yaw_sp), math.cos(yaw_sp)      # y_C, yaw direction rotated by 90 deg
    # body_x = y_C x body_z
    xx = ycy * zz
    xy = -ycx * zz
    xz = ycx * zy - ycy * zx
    if zz < 0.0:  # keep the nose forward when upside down
        xx, xy, xz = -xx, -xy, -xz
    if abs(zz) < 1e-6:
        xx, xy, xz = 0.0, 0.0, 1.0
    nx = math.sqrt(xx * xx + xy * xy + xz * xz)
    xx, xy, xz = xx / nx, xy / nx, xz / nx
    # body_y = body_z x body_x
    yx = zy * xz - zz * xy
    yy = zz * xx - zx * xz
    yz = zx * xy - zy * xx
    return matrix_to_quat(np.array(((xx, yx, zx), (xy, yy, zy), (xz, yz, zz))))


def thrust_to_attitude(thrust_ned: Vec3, yaw_sp: float) -> tuple[Quat, float]:
    """PX4 ``ControlMath::thrustToAttitude``: (q_d, collective normalised thrust)."""
    tx, ty, tz = thrust_ned
    q = bodyz_to_attitude((-tx, -ty, -tz), yaw_sp)
    return q, math.sqrt(tx * tx + ty * ty + tz * tz)


def setpoint_valid(p_sp: Sequence[float], v_sp: Sequence[float], a_sp: Sequence[float]
                   ) -> bool:
    """PX4 ``PositionControl::_inputValid`` on the setpoint alone (estimates assumed valid).

    Every axis needs a position, velocity or acceleration setpoint, and x and y must come
    as pairs for each of the three.
    """
    for i in range(3):
        if _isnan(p_sp[i]) and _isnan(v_sp[i]) and _isnan(a_sp[i]):
            return False
    return all(_isnan(vec[0]) == _isnan(vec[1]) for vec in (p_sp, v_sp, a_sp))


def _f3(v: Sequence[float] | None) -> Vec3:
    if v is None:
        return (NAN, NAN, NAN)
    return (float(v[0]), float(v[1]), float(v[2]))


def position_control(params: PX4PosParams, state: PX4PosState, dt: float,
                     p: Sequence[float], v: Sequence[float],
                     p_sp: Sequence[float] | None, v_sp: Sequence[float] | None,
                     a_sp: Sequence[float] | None, yaw_sp: float = NAN, *,
                     yaw: float = NAN, thr_min: float | None = None,
                     tilt_max_rad: float | None = None, vel_max_up: float | None = None,
                     vel_max_dn: float | None = None, thr_hover: float | None = None
                     ) -> tuple[PX4PosOutput, PX4PosState]:
    """One PX4 ``PositionControl::update`` (pure); returns the output and the next state.

    ``p``, ``v``: estimate (NED, m, m/s). ``p_sp``, ``v_sp``, ``a_sp``: PX4's
    ``trajectory_setpoint`` (NED; NaN components or None mean "not set"). ``yaw_sp`` (rad),
    NaN holds ``yaw`` (the current heading; 0 if that is NaN too). ``dt`` (s) is clamped to
    PX4's 2-40 ms. The keyword limits override the parameters for this step, as
    ``mc_pos_control`` does around takeoff (``thr_min`` 0 before flight, the tilt limit
    ``MPC_TILTMAX_LND``, the takeoff ramp on the climb speed).
    An invalid setpoint (``valid=False``) leaves the state unchanged and commands zero
    acceleration at hover thrust, level; the caller decides what PX4's failsafe would do.
    """
    g = params.gravity_m_s2
    dt = min(0.04, max(0.002, float(dt)))
    px, py, pz = _f3(p)
    vx, vy, vz = _f3(v)
    psx, psy, psz = _f3(p_sp)
    vfx, vfy, vfz = _f3(v_sp)
    afx, afy, afz = _f3(a_sp)
    yaw_cmd = float(yaw_sp) if not _isnan(float(yaw_sp)) else (yaw if not _isnan(yaw) else 0.0)
    t_min = params.thr_min if thr_min is None else float(thr_min)
    t_max = params.thr_max
    t_hover = params.thr_hover if thr_hover is None else float(thr_hover)
    tilt_max = params.tilt_max_rad if tilt_max_rad is None else float(tilt_max_rad)
    lim_up = params.z_vel_max_up if vel_max_up is None else float(vel_max_up)
    lim_dn = params.z_vel_max_dn if vel_max_dn is None else float(vel_max_dn)

    # velocity derivative for the D term: finite difference, first-order low-pass
    if state.vel_prev is None or _isnan(vx) or _isnan(vz):
        vel_dot = (0.0, 0.0, 0.0)
    else:
        alpha = dt / (dt + 1.0 / (2.0 * math.pi * params.veld_lp_hz)) \
            if params.veld_lp_hz > 0 else 1.0
        d = ((vx - state.vel_prev[0]) / dt, (vy - state.vel_prev[1]) / dt,
             (vz - state.vel_prev[2]) / dt)
        od = state.vel_dot
        vel_dot = (od[0] + alpha * (d[0] - od[0]), od[1] + alpha * (d[1] - od[1]),
                   od[2] + alpha * (d[2] - od[2]))
    vel_prev = (vx, vy, vz) if not (_isnan(vx) or _isnan(vz)) else state.vel_prev

    if not (setpoint_valid((psx, psy, psz), (vfx, vfy, vfz), (afx, afy, afz))
            and all(math.isfinite(x) for x in (px, py, pz, vx, vy, vz))):
        q_level, _ = thrust_to_attitude((0.0, 0.0, -t_hover), yaw_cmd)
        out = PX4PosOutput(a_ned=(0.0, 0.0, 0.0), thrust_ned=(0.0, 0.0, -t_hover), q_d=q_level,
                           thrust_norm=t_hover, v_sp=(NAN, NAN, NAN), yaw_sp=yaw_cmd,
                           valid=False)
        return out, replace(state, vel_prev=vel_prev, vel_dot=vel_dot)

    # 1. position P (PositionControl::_positionControl)
    kp = (params.xy_p, params.xy_p, params.z_p)
    vpx, vpy, vpz = (psx - px) * kp[0], (psy - py) * kp[1], (psz - pz) * kp[2]
    vsx = _add_if_not_nan(vfx, vpx)
    vsy = _add_if_not_nan(vfy, vpy)
    vsz = _add_if_not_nan(vfz, vpz)
    vpx0 = 0.0 if _isnan(vpx) else vpx
    vpy0 = 0.0 if _isnan(vpy) else vpy
    vsx, vsy = constrain_xy((vpx0, vpy0), (vsx - vpx0, vsy - vpy0), params.xy_vel_max)
    if not _isnan(vsz):
        vsz = min(lim_dn, max(-lim_up, vsz))

    # 2. velocity PID (PositionControl::_velocityControl)
    ix, iy, iz = state.vel_int
    iz = min(g, max(-g, iz))
    ex, ey, ez = vsx - vx, vsy - vy, vsz - vz
    kvp = (params.xy_vel_p, params.xy_vel_p, params.z_vel_p)
    kvi = (params.xy_vel_i, params.xy_vel_i, params.z_vel_i)
    kvd = (params.xy_vel_d, params.xy_vel_d, params.z_vel_d)
    asx = _add_if_not_nan(afx, ex * kvp[0] + ix - vel_dot[0] * kvd[0])
    asy = _add_if_not_nan(afy, ey * kvp[1] + iy - vel_dot[1] * kvd[1])
    asz = _add_if_not_nan(afz, ez * kvp[2] + iz - vel_dot[2] * kvd[2])

    # 3. acceleration to thrust (PositionControl::_accelerationControl)
    z_sf = -g if params.acc_decouple else -g + asz
    bx, by, bz = -asx, -asy, -z_sf
    bn = math.sqrt(bx * bx + by * by + bz * bz)
    body_z = limit_tilt((bx / bn, by / bn, bz / bn), tilt_max)
    thrust_ned_z = asz * (t_hover / g) - t_hover
    cos_ned_body = body_z[2]
    collective = min(thrust_ned_z / cos_ned_body, -t_min)
    thx, thy, thz = body_z[0] * collective, body_z[1] * collective, body_z[2] * collective

    # vertical anti-windup
    sat_z = thz >= -t_min or thz <= -t_max
    if (thz >= -t_min and ez >= 0.0) or (thz <= -t_max and ez <= 0.0):
        ez = 0.0

    # 4. saturation: vertical first, keeping a horizontal margin
    thr_xy = math.hypot(thx, thy)
    allocated_xy = min(thr_xy, params.thr_xy_margin)
    thz = max(thz, -math.sqrt(max(0.0, t_max * t_max - allocated_xy * allocated_xy)))
    thr_max_xy_sq = t_max * t_max - thz * thz
    thr_max_xy = math.sqrt(thr_max_xy_sq) if thr_max_xy_sq > 0.0 else 0.0
    sat_xy = False
    if thr_xy > thr_max_xy:
        thx, thy = thx / thr_xy * thr_max_xy, thy / thr_xy * thr_max_xy
        sat_xy = True

    # 5. horizontal tracking anti-windup, then the integral
    apx, apy = thx * (g / t_hover), thy * (g / t_hover)
    arw = 2.0 / params.xy_vel_p
    if asx * asx + asy * asy > apx * apx + apy * apy:
        lim_x, lim_y = apx, apy
    else:
        lim_x, lim_y = asx, asy
    ex = ex - arw * (asx - lim_x)
    ey = ey - arw * (asy - lim_y)
    ex = 0.0 if _isnan(ex) else ex
    ey = 0.0 if _isnan(ey) else ey
    ez = 0.0 if _isnan(ez) else ez
    vel_int = (ix + ex * kvi[0] * dt, iy + ey * kvi[1] * dt, iz + ez * kvi[2] * dt)

    # 6. attitude setpoint
    q_d, thrust_norm = thrust_to_attitude((thx, thy, thz), yaw_cmd)
    out = PX4PosOutput(a_ned=(asx, asy, asz), thrust_ned=(thx, thy, thz), q_d=q_d,
                       thrust_norm=thrust_norm, v_sp=(vsx, vsy, vsz), yaw_sp=yaw_cmd,
                       valid=True, saturated_xy=sat_xy, saturated_z=sat_z)
    return out, PX4PosState(vel_int=vel_int, vel_prev=vel_prev, vel_dot=vel_dot)


@dataclass
class PX4PositionControl:
    """PX4's position controller with its state held for you (the contract's class).

    ``update(dt, p, v, p_sp, v_sp, a_sp, yaw_sp)`` -> ``(a_ned, q_d, thrust_norm)``; the
    full result of the last step is in :attr:`last`. :meth:`reset` clears the integrals
    (PX4 ``resetIntegral``), :attr:`state` can be saved and restored.
    """

    params: PX4PosParams = field(default_factory=PX4PosParams)
    state: PX4PosState = field(default_factory=PX4PosState)
    last: PX4PosOutput | None = None

    def update(self, dt: float, p: Sequence[float], v: Sequence[float],
               p_sp: Sequence[float] | None, v_sp: Sequence[float] | None,
               a_sp: Sequence[float] | None, yaw_sp: float = NAN, **limits: float
               ) -> tuple[Vec3, Quat, float]:
        """Step the cascade; see :func:`position_control` for units and ``limits``."""
        out, self.state = position_control(self.params, self.state, dt, p, v, p_sp, v_sp,
                                           a_sp, yaw_sp, **limits)
        self.last = out
        return out.a_ned, out.q_d, out.thrust_norm

    def reset(self) -> None:
        """Zero the velocity integral (PX4 ``PositionControl::resetIntegral``)."""
        self.state = replace(self.state, vel_int=(0.0, 0.0, 0.0))

    def set_hover_thrust(self, thr_hover: float) -> None:
        """Change ``MPC_THR_HOVER``, rescaling the z integral as PX4's ``updateHoverThrust``.

        ``I_z += (a_sp_z - g) T_old / T_new + g - a_sp_z`` keeps the thrust continuous.
        """
        old = self.params.thr_hover
        new = float(thr_hover)
        if new == old:
            return
        g = self.params.gravity_m_s2
        a_z = self.last.a_ned[2] if self.last is not None else 0.0
        ix, iy, iz = self.state.vel_int
        iz += (a_z - g) * old / new + g - a_z
        self.params = replace(self.params, thr_hover=new)
        self.state = replace(self.state, vel_int=(ix, iy, iz))
