"""PX4's multicopter position controller, the mock's own copy (``mc_pos_control``).

Transcribed from PX4-Autopilot a70a558 (v1.16),
``src/modules/mc_pos_control/PositionControl/PositionControl.cpp`` (each method cites its
function), with the module glue of ``MulticopterPositionControl.cpp`` around it: the loop's
dt clamp and the velocity derivative. The client has a position controller of its own (its
"PX4 baseline" law); the mock must not share it, or a mistake there would be reproduced
by the witness that should catch it (issue 25). tests/unit/test_px4_golden.py checks this
module against PX4's C++ output.

NED, m, m/s, m/s^2; thrust normalised, a thrust vector's z is negative in flight.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

from .px4_math import (
    CONSTANTS_ONE_G,
    NAN,
    Quat,
    Vec3,
    add_if_not_nan,
    constrain_xy,
    limit_tilt,
    px4_constrain,
    px4_max,
    px4_min,
    thrust_to_attitude,
)

#: PositionControl.hpp ``HOVER_THRUST_MIN`` / ``HOVER_THRUST_MAX``
HOVER_THRUST_MIN = 0.05
HOVER_THRUST_MAX = 0.9
#: MulticopterPositionControl::Run: the loop's dt is constrained to [2 ms, 40 ms]
DT_MIN_S, DT_MAX_S = 0.002, 0.04

NAN3: Vec3 = (NAN, NAN, NAN)


_finite = math.isfinite      # PX4_ISFINITE


def _f3(v: Sequence[float] | None) -> Vec3:
    return NAN3 if v is None else (float(v[0]), float(v[1]), float(v[2]))


def setpoint_valid(p_sp: Sequence[float], v_sp: Sequence[float], a_sp: Sequence[float]
                   ) -> bool:
    """The setpoint half of ``PositionControl::_inputValid``: every axis x, y, z has some
    finite setpoint, and x and y come in pairs for position, velocity and acceleration."""
    f = _finite
    return ((f(p_sp[0]) or f(v_sp[0]) or f(a_sp[0]))
            and (f(p_sp[1]) or f(v_sp[1]) or f(a_sp[1]))
            and (f(p_sp[2]) or f(v_sp[2]) or f(a_sp[2]))
            and f(p_sp[0]) == f(p_sp[1]) and f(v_sp[0]) == f(v_sp[1])
            and f(a_sp[0]) == f(a_sp[1]))


class PositionControl:
    """PX4 ``PositionControl``: P position, PID velocity, acceleration to thrust."""

    def __init__(self) -> None:
        self.gain_pos_p: Vec3 = (0.0, 0.0, 0.0)
        self.gain_vel_p: Vec3 = (0.0, 0.0, 0.0)
        self.gain_vel_i: Vec3 = (0.0, 0.0, 0.0)
        self.gain_vel_d: Vec3 = (0.0, 0.0, 0.0)
        self.lim_vel_horizontal = 0.0
        self.lim_vel_up = 0.0
        self.lim_vel_down = 0.0
        self.lim_thr_min = 0.0
        self.lim_thr_max = 0.0
        self.lim_thr_xy_margin = 0.0
        self.lim_tilt = 0.0
        self.hover_thrust = 0.0
        self.decouple = True
        # PositionControl.hpp: states and setpoints are matrix::Vector3f and float{}
        # members, zero until set (so updateHoverThrust before the first step sees a_z = 0)
        zero: Vec3 = (0.0, 0.0, 0.0)
        self.pos, self.vel, self.vel_dot, self.yaw = zero, zero, zero, 0.0
        self.pos_sp, self.vel_sp, self.acc_sp, self.thr_sp = zero, zero, zero, zero
        self.yaw_sp = 0.0
        self.yawspeed_sp = 0.0
        self.vel_int: Vec3 = zero

    # -------------------------------------------------------------- setters (.hpp/.cpp)

    def set_position_gains(self, p: Vec3) -> None:
        self.gain_pos_p = p

    def set_velocity_gains(self, p: Vec3, i: Vec3, d: Vec3) -> None:
        self.gain_vel_p, self.gain_vel_i, self.gain_vel_d = p, i, d

    def set_velocity_limits(self, horizontal: float, up: float, down: float) -> None:
        self.lim_vel_horizontal, self.lim_vel_up, self.lim_vel_down = horizontal, up, down

    def set_thrust_limits(self, lo: float, hi: float) -> None:
        """``setThrustLimits``: the minimum is at least 1e-3 ("10e-4f"), so the thrust
        vector always keeps a direction to infer the attitude from."""
        self.lim_thr_min = px4_max(lo, 10e-4)
        self.lim_thr_max = hi

    def set_horizontal_thrust_margin(self, margin: float) -> None:
        self.lim_thr_xy_margin = margin

    def set_tilt_limit(self, tilt_rad: float) -> None:
        self.lim_tilt = tilt_rad

    def set_hover_thrust(self, hover: float) -> None:
        """``setHoverThrust``: constrained to [HOVER_THRUST_MIN, HOVER_THRUST_MAX]."""
        self.hover_thrust = px4_constrain(hover, HOVER_THRUST_MIN, HOVER_THRUST_MAX)

    def update_hover_thrust(self, hover_new: float) -> None:
        """``updateHoverThrust``: keep the thrust continuous by moving the vertical integral,
        ``I_z += (a_z - g) T_old / T_new + g - a_z``."""
        old = self.hover_thrust
        self.set_hover_thrust(hover_new)
        g = CONSTANTS_ONE_G
        ix, iy, iz = self.vel_int
        self.vel_int = (ix, iy, iz + ((self.acc_sp[2] - g) * old / self.hover_thrust
                                      + g - self.acc_sp[2]))

    def decouple_horizontal_and_vertical_acceleration(self, on: bool) -> None:
        self.decouple = on

    def set_state(self, position: Vec3, velocity: Vec3, acceleration: Vec3, yaw: float
                  ) -> None:
        """``setState`` (``acceleration`` is the velocity derivative for the D term)."""
        self.pos, self.vel, self.vel_dot, self.yaw = position, velocity, acceleration, yaw

    def set_input_setpoint(self, position: Vec3, velocity: Vec3, acceleration: Vec3,
                           yaw: float, yawspeed: float = NAN) -> None:
        """``setInputSetpoint`` from a ``trajectory_setpoint`` (NaN: not controlled)."""
        self.pos_sp, self.vel_sp, self.acc_sp = position, velocity, acceleration
        self.yaw_sp, self.yawspeed_sp = yaw, yawspeed

    def reset_integral(self) -> None:
        self.vel_int = (0.0, 0.0, 0.0)

    # -------------------------------------------------------------- the step

    def update(self, dt: float) -> bool:
        """``PositionControl::update``: valid input and finite acceleration and thrust."""
        valid = self.input_valid()
        if valid:
            self._position_control()
            self._velocity_control(dt)
            self.yawspeed_sp = self.yawspeed_sp if _finite(self.yawspeed_sp) else 0.0
            self.yaw_sp = self.yaw_sp if _finite(self.yaw_sp) else self.yaw
        a, t, f = self.acc_sp, self.thr_sp, _finite
        return valid and f(a[0]) and f(a[1]) and f(a[2]) and f(t[0]) and f(t[1]) and f(t[2])

    def input_valid(self) -> bool:
        """``PositionControl::_inputValid``: every axis has some setpoint, x and y come in
        pairs, and a controlled state has a finite estimate (position for a position
        setpoint; velocity and its derivative for a velocity setpoint)."""
        ps, vs = self.pos_sp, self.vel_sp
        valid = setpoint_valid(ps, vs, self.acc_sp)
        for i in range(3):
            if _finite(ps[i]):
                valid = valid and _finite(self.pos[i])
            if _finite(vs[i]):
                valid = valid and _finite(self.vel[i]) and _finite(self.vel_dot[i])
        return valid

    def _position_control(self) -> None:
        """``PositionControl::_positionControl``."""
        k = self.gain_pos_p
        vp = tuple((self.pos_sp[i] - self.pos[i]) * k[i] for i in range(3))
        vs = tuple(add_if_not_nan(self.vel_sp[i], vp[i]) for i in range(3))
        vp0 = tuple(0.0 if not _finite(x) else x for x in vp)    # setZeroIfNanVector3
        vx, vy = constrain_xy((vp0[0], vp0[1]), (vs[0] - vp0[0], vs[1] - vp0[1]),
                              self.lim_vel_horizontal)
        self.vel_sp = (vx, vy, px4_constrain(vs[2], -self.lim_vel_up, self.lim_vel_down))

    def _velocity_control(self, dt: float) -> None:
        """``PositionControl::_velocityControl``: PID, then saturation and anti-windup."""
        g = CONSTANTS_ONE_G
        ix, iy, iz = self.vel_int
        iz = px4_constrain(iz, -g, g)
        self.vel_int = (ix, iy, iz)
        e = [self.vel_sp[i] - self.vel[i] for i in range(3)]
        kp, kd = self.gain_vel_p, self.gain_vel_d
        acc_v = [e[i] * kp[i] + self.vel_int[i] - self.vel_dot[i] * kd[i] for i in range(3)]
        a = self.acc_sp
        self.acc_sp = (add_if_not_nan(a[0], acc_v[0]), add_if_not_nan(a[1], acc_v[1]),
                       add_if_not_nan(a[2], acc_v[2]))
        self._acceleration_control()
        tx, ty, tz = self.thr_sp
        # vertical anti-windup
        if (tz >= -self.lim_thr_min and e[2] >= 0.0) or (tz <= -self.lim_thr_max
                                                          and e[2] <= 0.0):
            e[2] = 0.0
        # vertical priority, keeping a horizontal margin
        xy_norm = math.sqrt(tx * tx + ty * ty)
        t_max_sq = self.lim_thr_max * self.lim_thr_max
        allocated_xy = px4_min(xy_norm, self.lim_thr_xy_margin)
        tz_max_sq = t_max_sq - allocated_xy * allocated_xy
        tz = px4_max(tz, -math.sqrt(tz_max_sq) if tz_max_sq >= 0.0 else NAN)
        t_max_xy_sq = t_max_sq - tz * tz
        t_max_xy = math.sqrt(t_max_xy_sq) if t_max_xy_sq > 0.0 else 0.0
        if xy_norm > t_max_xy:
            tx, ty = tx / xy_norm * t_max_xy, ty / xy_norm * t_max_xy
        self.thr_sp = (tx, ty, tz)
        # horizontal tracking anti-windup (Rundqwist 1990)
        px = tx * (g / self.hover_thrust)
        py = ty * (g / self.hover_thrust)
        arw = 2.0 / kp[0]
        ax, ay = self.acc_sp[0], self.acc_sp[1]
        lx, ly = (px, py) if ax * ax + ay * ay > px * px + py * py else (ax, ay)
        e[0] = e[0] - arw * (ax - lx)
        e[1] = e[1] - arw * (ay - ly)
        e = [0.0 if not _finite(x) else x for x in e]              # setZeroIfNanVector3
        ki = self.gain_vel_i
        vi = self.vel_int
        self.vel_int = (vi[0] + e[0] * ki[0] * dt, vi[1] + e[1] * ki[1] * dt,
                        vi[2] + e[2] * ki[2] * dt)

    def _acceleration_control(self) -> None:
        """``PositionControl::_accelerationControl``."""
        g = CONSTANTS_ONE_G
        a = self.acc_sp
        z_sf = -g if self.decouple else -g + a[2]
        bx, by, bz = -a[0], -a[1], -z_sf
        n = math.sqrt(bx * bx + by * by + bz * bz)
        body_z = limit_tilt((bx / n, by / n, bz / n), (0.0, 0.0, 1.0), self.lim_tilt)
        thrust_ned_z = a[2] * (self.hover_thrust / g) - self.hover_thrust
        cos_ned_body = body_z[2]
        collective = px4_min(thrust_ned_z / cos_ned_body if cos_ned_body != 0.0 else NAN,
                             -self.lim_thr_min)
        self.thr_sp = (body_z[0] * collective, body_z[1] * collective, body_z[2] * collective)

    # -------------------------------------------------------------- outputs

    def attitude_setpoint(self) -> tuple[Quat, float]:
        """``getAttitudeSetpoint``: (``q_d``, ``thrust_body[2]``) from thrust and yaw."""
        return thrust_to_attitude(self.thr_sp, self.yaw_sp)


class VelocityDerivative:
    """The velocity derivative the module gives ``setState`` (per axis, controllib
    ``BlockDerivative`` with its ``BlockLowPass`` at ``MPC_VELD_LP``, as
    ``MulticopterPositionControl`` v1.14/v1.15 does): ``b = 2 pi f dt``,
    ``alpha = b / (1 + b)``, ``out = alpha raw + (1 - alpha) out_prev``; 0 on the first
    step. (PX4 a70a558 filters the velocity first and uses an ``AlphaFilter``; the
    golden data and the mock follow the path described here.)"""

    def __init__(self) -> None:
        self.initialized = False
        self.u_prev: Vec3 = NAN3
        self.state: Vec3 = NAN3

    def reset(self) -> None:
        self.initialized = False
        self.state = NAN3

    def update(self, velocity: Vec3, dt: float, cutoff_hz: float) -> Vec3:
        b = 2.0 * math.pi * cutoff_hz * dt
        alpha = b / (1.0 + b)
        if self.initialized:
            raw = tuple((velocity[i] - self.u_prev[i]) / dt for i in range(3))
        else:
            raw = (0.0, 0.0, 0.0)
        st = tuple(r if not _finite(s) else s for s, r in zip(self.state, raw, strict=True))
        new = tuple(alpha * raw[i] + (1.0 - alpha) * st[i] for i in range(3))
        self.state = (new[0], new[1], new[2])
        out = self.state if self.initialized else (0.0, 0.0, 0.0)
        self.initialized = True
        self.u_prev = velocity
        return out


def clamp_dt(dt: float) -> float:
    """MulticopterPositionControl::Run: ``constrain(dt, 0.002, 0.04)``."""
    return px4_constrain(dt, DT_MIN_S, DT_MAX_S)


@dataclass(frozen=True)
class PositionParams:
    """The ``MPC_*`` parameters the controller takes (as MulticopterPositionControl
    passes them; ``tilt_max_rad`` is ``radians(MPC_TILTMAX_AIR)``)."""

    xy_p: float             # MPC_XY_P, 1/s
    z_p: float              # MPC_Z_P, 1/s
    xy_vel_p: float         # MPC_XY_VEL_P_ACC, 1/s
    xy_vel_i: float         # MPC_XY_VEL_I_ACC, 1/s^2
    xy_vel_d: float         # MPC_XY_VEL_D_ACC, -
    z_vel_p: float          # MPC_Z_VEL_P_ACC
    z_vel_i: float          # MPC_Z_VEL_I_ACC
    z_vel_d: float          # MPC_Z_VEL_D_ACC
    xy_vel_max: float       # MPC_XY_VEL_MAX, m/s
    z_vel_max_up: float     # MPC_Z_VEL_MAX_UP, m/s
    z_vel_max_dn: float     # MPC_Z_VEL_MAX_DN, m/s
    tilt_max_rad: float     # radians(MPC_TILTMAX_AIR)
    thr_min: float          # MPC_THR_MIN
    thr_max: float          # MPC_THR_MAX
    thr_hover: float        # MPC_THR_HOVER
    thr_xy_margin: float    # MPC_THR_XY_MARG
    veld_lp_hz: float       # MPC_VELD_LP, Hz
    acc_decouple: bool      # MPC_ACC_DECOUPLE


    def __post_init__(self) -> None:
        """The ranges the mock accepts (an inconsistent set is refused by the vehicle,
        which keeps its last good one): gains and limits finite and >= 0,
        ``MPC_XY_VEL_P_ACC`` > 0 (it scales the anti-windup), a tilt limit in (0, 89] deg,
        ``0 <= MPC_THR_MIN < MPC_THR_MAX <= 1`` and ``0 < MPC_THR_HOVER < 1``."""
        for name in ("xy_p", "z_p", "xy_vel_p", "xy_vel_i", "xy_vel_d", "z_vel_p", "z_vel_i",
                     "z_vel_d", "xy_vel_max", "z_vel_max_up", "z_vel_max_dn", "thr_min",
                     "thr_xy_margin", "veld_lp_hz"):
            value = getattr(self, name)
            if not (math.isfinite(value) and value >= 0.0):
                raise ValueError(f"{name} must be finite and >= 0, got {value}")
        if not self.xy_vel_p > 0.0:
            raise ValueError("xy_vel_p (MPC_XY_VEL_P_ACC) must be > 0")
        if not 0.0 < self.tilt_max_rad <= math.radians(89.0):
            raise ValueError("tilt_max_rad must be in (0, 89 deg]")
        if not 0.0 <= self.thr_min < self.thr_max <= 1.0:
            raise ValueError("need 0 <= thr_min < thr_max <= 1")
        if not 0.0 < self.thr_hover < 1.0:
            raise ValueError(f"thr_hover must be in (0, 1), got {self.thr_hover}")


def configure(ctl: PositionControl, p: PositionParams) -> None:
    """MulticopterPositionControl::parameters_update: the setters (hover thrust aside)."""
    ctl.set_position_gains((p.xy_p, p.xy_p, p.z_p))
    ctl.set_velocity_gains((p.xy_vel_p, p.xy_vel_p, p.z_vel_p),
                           (p.xy_vel_i, p.xy_vel_i, p.z_vel_i),
                           (p.xy_vel_d, p.xy_vel_d, p.z_vel_d))
    ctl.set_velocity_limits(p.xy_vel_max, p.z_vel_max_up, p.z_vel_max_dn)
    ctl.set_tilt_limit(p.tilt_max_rad)
    ctl.set_thrust_limits(p.thr_min, p.thr_max)
    ctl.set_horizontal_thrust_margin(p.thr_xy_margin)
    ctl.decouple_horizontal_and_vertical_acceleration(p.acc_decouple)


#: MulticopterPositionControl.cpp parameter defaults (mc_pos_control_params.c / *.yaml)
DEFAULT_PARAMS = PositionParams(
    xy_p=0.95, z_p=1.0, xy_vel_p=1.8, xy_vel_i=0.4, xy_vel_d=0.2, z_vel_p=4.0, z_vel_i=2.0,
    z_vel_d=0.0, xy_vel_max=12.0, z_vel_max_up=3.0, z_vel_max_dn=1.5,
    tilt_max_rad=math.radians(45.0), thr_min=0.12, thr_max=1.0, thr_hover=0.5,
    thr_xy_margin=0.3, veld_lp_hz=5.0, acc_decouple=True)


@dataclass(frozen=True)
class PositionOutput:
    """One step of the module, as the rest of the mock reads it (NED, normalised)."""

    a_ned: Vec3             # acceleration setpoint, m/s^2
    q_d: Quat               # attitude setpoint (w, x, y, z), FRD -> NED
    thrust_norm: float      # collective normalised thrust, -thrust_body[2]
    v_sp: Vec3              # constrained velocity setpoint, m/s (NaN: none)
    yaw_sp: float           # yaw commanded, rad
    valid: bool             # PositionControl::update returned true


class PositionModule:
    """``MulticopterPositionControl::Run`` around :class:`PositionControl`, as the mock's
    modes use it: the dt clamp, the velocity derivative, the limits that change around
    takeoff (``thr_min``, ``tilt_max_rad``, ``vel_max_up``, ``vel_max_dn`` per step), the
    hover-thrust update. When ``update`` fails (an invalid setpoint or estimate) the mock
    commands level hover thrust at the current yaw and leaves the integral alone: its
    stand-in for the module's ``failsafe`` setpoint, which its modes never reach because
    the setpoints are checked on arrival (:mod:`sitl_mock.setpoints`)."""

    def __init__(self, params: PositionParams = DEFAULT_PARAMS) -> None:
        self.ctl = PositionControl()
        self.deriv = VelocityDerivative()
        self.last: PositionOutput | None = None
        self._params = params
        self.params = params

    @property
    def params(self) -> PositionParams:
        return self._params

    @params.setter
    def params(self, p: PositionParams) -> None:
        self._params = p
        configure(self.ctl, p)
        self.ctl.set_hover_thrust(p.thr_hover)

    def reset(self) -> None:
        """``PositionControl::resetIntegral``."""
        self.ctl.reset_integral()

    def set_hover_thrust(self, thr_hover: float) -> None:
        """A new ``MPC_THR_HOVER``: ``updateHoverThrust`` (the thrust stays continuous)."""
        self.ctl.update_hover_thrust(thr_hover)

    def update(self, dt: float, p: Sequence[float], v: Sequence[float],
               p_sp: Sequence[float] | None, v_sp: Sequence[float] | None,
               a_sp: Sequence[float] | None, yaw_sp: float = NAN, *, yaw: float = NAN,
               thr_min: float | None = None, tilt_max_rad: float | None = None,
               vel_max_up: float | None = None, vel_max_dn: float | None = None
               ) -> PositionOutput:
        """One loop: estimate ``p``, ``v`` (NED, m, m/s) and heading ``yaw`` (rad); a
        ``trajectory_setpoint`` (NaN or None: not set)."""
        pr = self._params
        ctl = self.ctl
        dt = clamp_dt(float(dt))
        ctl.set_thrust_limits(pr.thr_min if thr_min is None else thr_min, pr.thr_max)
        ctl.set_tilt_limit(pr.tilt_max_rad if tilt_max_rad is None else tilt_max_rad)
        ctl.set_velocity_limits(pr.xy_vel_max,
                                pr.z_vel_max_up if vel_max_up is None else vel_max_up,
                                pr.z_vel_max_dn if vel_max_dn is None else vel_max_dn)
        vel = _f3(v)
        vel_dot = self.deriv.update(vel, dt, pr.veld_lp_hz)
        ctl.set_state(_f3(p), vel, vel_dot, yaw)
        ctl.set_input_setpoint(_f3(p_sp), _f3(v_sp), _f3(a_sp), float(yaw_sp))
        if ctl.update(dt):
            q_d, tz = ctl.attitude_setpoint()
            out = PositionOutput(ctl.acc_sp, q_d, -tz, ctl.vel_sp, ctl.yaw_sp, True)
        else:
            hold = yaw if math.isfinite(yaw) else 0.0
            hover = ctl.hover_thrust
            q_d, tz = thrust_to_attitude((0.0, 0.0, -hover), hold)
            out = PositionOutput((0.0, 0.0, 0.0), q_d, -tz, NAN3, hold, False)
        self.last = out
        return out
