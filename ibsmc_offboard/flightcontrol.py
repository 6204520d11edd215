"""The offboard controllers as pure code: reference + state in, a checked setpoint out.

* :class:`IbsmcOffboardController`: the IB-SMC translational law (docs/math.md §4) in NED, the
  allocation to a quaternion and normalised thrust through the hover thrust (docs/math.md §3),
  conditional-integration anti-windup when the tilt or thrust limit is hit, and an online
  hover-thrust estimate (:class:`HoverThrustEstimator`).
* :func:`position_setpoint`: the same reference as a PX4 position setpoint
  (position, velocity and acceleration feed-forward) for the ``--controller px4`` baseline.
* :func:`check_attitude_setpoint` / :func:`check_position_setpoint`: every field of a
  setpoint against the envelope, before it may be sent. A setpoint that fails is never
  sent; the flight fails safe instead.

No clock, socket or logging here: time is the vehicle's, passed in as ``dt``.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Any, Protocol

import numpy as np

from .control.allocation import allocate_ned
from .control.ibsmc import (
    TranslationalState,
    conditional_integration_mask,
    translational_law,
)
from .frames import euler_to_quat, quat_to_euler, wrap_pi
from .paramtypes import Airframe, LoopGains
from .trajectory.base import PX4_MPC_YAWRAUTO_MAX_DEG_S

#: A body yaw rate this far from the reference's (rad/s), turning away from the
#: reference's heading (or past it), is a heading the rotors have lost (a yaw torque they
#: cannot cancel: a weak motor, the paper's d2): twice MPC_YAWRAUTO_MAX, the fastest a
#: reference here ever turns (trajectory/base.py). A vehicle turning fast *toward* its
#: heading (PX4's attitude loop closing a heading error at up to MC_YAWRATE_MAX) obeys.
#: Once countered, the runaway lasts until the rate is back within half of it.
YAW_RUNAWAY_RAD_S = 2.0 * math.radians(PX4_MPC_YAWRAUTO_MAX_DEG_S)
#: While the yaw runs away the yaw setpoint leads the vehicle's heading by this much
#: against the spin (rad): PX4's attitude loop then asks its most yaw rate against it on
#: every revolution (AttitudeControl: MC_YAW_P 2.8 x pi/2 = 4.4 rad/s, above
#: MC_YAWRATE_MAX 200 deg/s). A fixed heading, which the spinning vehicle passes once a
#: turn, has PX4 take the shorter way to it: half of each turn with the spin.
YAW_COUNTER_LEAD_RAD = math.pi / 2
#: MPC_THR_XY_MARG's default (multicopter_position_control_params.c: 0.3): the normalised
#: thrust kept for the horizontal when the vertical takes the thrust
MPC_THR_XY_MARG_DEFAULT = 0.3


Vec3 = tuple[float, float, float]
Quat = tuple[float, float, float, float]


class ReferenceSample(Protocol):
    """What the controllers need of a reference sample (read-only): a trajectory's
    ``Sample``, a hold's or a descent's (``flight.controllers.Reference`` is this one)."""

    @property
    def t(self) -> float: ...
    @property
    def p(self) -> Any: ...
    @property
    def v(self) -> Any: ...
    @property
    def a(self) -> Any: ...
    @property
    def yaw(self) -> float: ...
    @property
    def phase(self) -> str: ...
    @property
    def waypoint_index(self) -> int: ...


@dataclass(frozen=True)
class Envelope:
    """Limits every setpoint is checked against (SI; tilt in rad).

    ``thrust_min_norm`` applies in flight (PX4's MPC_THR_MIN); on the ground, before the
    takeoff and after touchdown, an idle thrust of 0 is allowed.
    """

    tilt_max_rad: float = math.radians(35.0)
    thrust_min_norm: float = 0.12        # MPC_THR_MIN default
    thrust_max_norm: float = 1.0         # MPC_THR_MAX default
    #: kept for the horizontal when the vertical takes the thrust (MPC_THR_XY_MARG;
    #: PositionControl::_velocityControl)
    thrust_xy_margin_norm: float = MPC_THR_XY_MARG_DEFAULT
    speed_max_m_s: float = 12.0          # MPC_XY_VEL_MAX default
    accel_max_m_s2: float = 10.0
    geofence_radius_m: float = math.inf  # horizontal, about the local origin
    height_max_m: float = math.inf       # above the local origin
    depth_max_m: float = 5.0             # a position setpoint may go this far below origin

    def __post_init__(self) -> None:
        if not 0 < self.tilt_max_rad < math.radians(89.0):
            raise ValueError("tilt_max_rad must be in (0, 89 deg)")
        if not 0 <= self.thrust_min_norm < self.thrust_max_norm <= 1.0:
            raise ValueError("need 0 <= thrust_min_norm < thrust_max_norm <= 1")
        if not 0 <= self.thrust_xy_margin_norm <= self.thrust_max_norm:
            raise ValueError("need 0 <= thrust_xy_margin_norm <= thrust_max_norm")


@dataclass(frozen=True)
class AttitudeSetpoint:
    """One SET_ATTITUDE_TARGET and what produced it (the flight log's columns)."""

    q_ned_frd: Quat
    thrust_norm: float
    roll_rad: float
    pitch_rad: float
    yaw_rad: float
    thrust_n: float
    a_cmd_ned: Vec3
    saturated: bool
    s2: Vec3
    chi: Vec3
    hover_thrust_norm: float
    idle: bool = False       # ground idle (thrust below MPC_THR_MIN allowed)
    #: the thrust limit (MPC_THR_MIN/MAX, or the horizontal cut to what MPC_THR_MAX
    #: leaves) among the limits hit; ``saturated`` alone may be the tilt limit
    thrust_limited: bool = False
    #: the yaw ran away (:data:`YAW_RUNAWAY_RAD_S`): the yaw setpoint counters the spin
    #: instead of holding the reference's heading
    yaw_countered: bool = False


@dataclass(frozen=True)
class PositionSetpoint:
    """One SET_POSITION_TARGET_LOCAL_NED: position, velocity, acceleration feed-forward."""

    p_ned: Vec3
    v_ned: Vec3
    a_ned: Vec3
    yaw_rad: float


def _v3(x: Any) -> Vec3:
    if isinstance(x, np.ndarray):
        a, b, c = x.tolist()
        return (float(a), float(b), float(c))
    return (float(x[0]), float(x[1]), float(x[2]))


def _finite(values: Sequence[float]) -> bool:
    return all(math.isfinite(v) for v in values)


def tilt_of_quat(q: Sequence[float]) -> float:
    """Angle (rad) between the body z axis and the world z axis."""
    w, x, y, z = q
    n = w * w + x * x + y * y + z * z
    c = 1.0 - 2.0 * (x * x + y * y) / n if n > 0 else 1.0
    return math.acos(max(-1.0, min(1.0, c)))


def check_attitude_setpoint(sp: AttitudeSetpoint, env: Envelope) -> str | None:
    """Why ``sp`` must not be sent, or None if every field is finite and in the envelope."""
    q = sp.q_ned_frd
    if not _finite(q):
        return "non-finite attitude quaternion"
    if not _finite((sp.thrust_norm,)):
        return "non-finite thrust"
    if abs(math.sqrt(sum(c * c for c in q)) - 1.0) > 1e-3:
        return "attitude quaternion is not unit"
    low = 0.0 if sp.idle else env.thrust_min_norm
    if not low - 1e-9 <= sp.thrust_norm <= env.thrust_max_norm + 1e-9:
        return f"thrust {sp.thrust_norm:.3f} outside [{low:.3f}, {env.thrust_max_norm:.3f}]"
    tilt = tilt_of_quat(q)
    if tilt > env.tilt_max_rad + math.radians(0.5):
        return (f"tilt {math.degrees(tilt):.1f} deg above the limit "
                f"{math.degrees(env.tilt_max_rad):.1f} deg")
    return None


def check_position_setpoint(sp: PositionSetpoint, env: Envelope) -> str | None:
    """Why ``sp`` must not be sent, or None."""
    if not (_finite(sp.p_ned) and _finite(sp.v_ned) and _finite(sp.a_ned)
            and math.isfinite(sp.yaw_rad)):
        return "non-finite position setpoint"
    n, e, d = sp.p_ned
    if math.hypot(n, e) > env.geofence_radius_m:
        return f"position setpoint {math.hypot(n, e):.1f} m from the origin, outside the fence"
    if -d > env.height_max_m:
        return f"position setpoint {-d:.1f} m high, above the height limit"
    if d > env.depth_max_m:
        return f"position setpoint {d:.1f} m below the origin"
    if math.sqrt(sum(c * c for c in sp.v_ned)) > env.speed_max_m_s:
        return "velocity setpoint above the speed limit"
    if math.sqrt(sum(c * c for c in sp.a_ned)) > env.accel_max_m_s2:
        return "acceleration setpoint above the limit"
    return None


# --------------------------------------------------------------------- hover thrust


@dataclass
class HoverThrustEstimator:
    """Online hover-thrust estimate: a slow, bounded filter on the thrust needed to hover.

    The vertical specific-force balance ``g - a_down = (g / h) u cos(tilt)`` relates the
    commanded normalised thrust ``u``, the measured vertical acceleration ``a_down``
    (differenced estimated velocity) and the true hover thrust ``h``:
    ``h = g u cos(tilt) / (g - a_down)``. The numerator and the denominator are each
    low-passed (time constant ``time_constant_s``) and the estimate is their ratio, so the
    noise of the differenced velocity averages out without the bias a ratio of noisy
    samples would have (the differences telescope over the filter's window). Only steady
    samples count (airborne, small tilt and reference acceleration, and no saturation for
    ``settle_s``: a saturated command's acceleration shows up a few samples later, and
    pairing it with the next unsaturated thrust would bias the ratio), and the estimate
    is kept within ``[lower, upper]``. The IB-SMC's integral absorbs what
    remains; the estimate moves the constant part of it into the feed-forward (PX4's
    MPC_USE_HTE does the same for its own controller).
    """

    value: float
    lower: float
    upper: float
    time_constant_s: float = 4.0
    max_tilt_rad: float = math.radians(25.0)
    max_ref_accel_m_s2: float = 1.0
    settle_s: float = 1.0
    updates: int = 0
    _quiet_s: float = field(default=0.0, repr=False)
    _num: float = field(default=math.nan, repr=False)
    _den: float = field(default=math.nan, repr=False)
    _vd_prev: float | None = field(default=None, repr=False)

    def __post_init__(self) -> None:
        if not 0 < self.lower <= self.value <= self.upper <= 1.0:
            raise ValueError("need 0 < lower <= value <= upper <= 1")

    @staticmethod
    def around(initial: float, thrust_min: float, thrust_max: float,
               fraction: float = 0.4) -> HoverThrustEstimator:
        """An estimator starting at ``initial`` (MPC_THR_HOVER), bounded to +-fraction."""
        lower = max(thrust_min, initial * (1.0 - fraction), 0.02)
        upper = min(thrust_max, initial * (1.0 + fraction))
        value = min(max(initial, lower), upper)
        return HoverThrustEstimator(value, lower, upper)

    def update(self, thrust_norm: float, tilt_rad: float, vd_m_s: float, dt: float,
               g: float, ref_accel_m_s2: float, saturated: bool, airborne: bool) -> float:
        """Feed one control sample; returns the (possibly updated) estimate."""
        vd_prev, self._vd_prev = self._vd_prev, vd_m_s
        if vd_prev is None or not airborne or saturated or not dt > 0:
            self._quiet_s = 0.0
            return self.value
        self._quiet_s += dt
        if self._quiet_s < self.settle_s:
            return self.value
        if tilt_rad > self.max_tilt_rad or ref_accel_m_s2 > self.max_ref_accel_m_s2:
            return self.value
        num = g * thrust_norm * math.cos(tilt_rad)
        den = g - (vd_m_s - vd_prev) / dt
        if not (math.isfinite(num) and math.isfinite(den)):
            return self.value
        if math.isnan(self._num):
            self._num, self._den = g * self.value, g
        k = min(1.0, dt / self.time_constant_s)
        self._num += k * (num - self._num)
        self._den += k * (den - self._den)
        if self._den > 0.3 * g:
            self.value = min(max(self._num / self._den, self.lower), self.upper)
        self.updates += 1
        return self.value


# ------------------------------------------------------------------------ IB-SMC


class IbsmcOffboardController:
    """IB-SMC position loop + allocation for PX4's attitude loop (explicit state).

    ``update`` is called on each fresh state sample with the vehicle-time ``dt`` since the
    previous one. The integral runs only while ``integrate`` (airborne) and not pushing
    further into a saturated limit (``next_state_conditional``); it is also clamped to
    ``chi_max_m_s`` per axis so a long ground phase or a stuck vehicle cannot wind it up.
    """

    def __init__(self, gains: LoopGains, airframe: Airframe, envelope: Envelope,
                 hover_thrust_norm: float, *, estimate_hover: bool = True,
                 chi_max_m_s: float = 5.0) -> None:
        self.gains = gains
        self.airframe = airframe
        self.envelope = envelope
        self.state = TranslationalState.zero()
        self.hover = HoverThrustEstimator.around(hover_thrust_norm, envelope.thrust_min_norm,
                                                 envelope.thrust_max_norm)
        self.estimate_hover = estimate_hover
        self.chi_max_m_s = chi_max_m_s
        #: the yaw setpoint counters a runaway (:data:`YAW_RUNAWAY_RAD_S`)
        self.yaw_countering = False

    @property
    def hover_thrust_norm(self) -> float:
        return self.hover.value

    def reset_integral(self) -> None:
        self.state = TranslationalState.zero()

    def update(self, ref: ReferenceSample, p_ned: Sequence[float], v_ned: Sequence[float],
               R_ned_frd: Any, tilt_rad: float, dt: float, *, integrate: bool,
               airborne: bool, tilt_max_rad: float | None = None,
               freeze_xy: bool = False, yaw_rate_rad_s: float = 0.0) -> AttitudeSetpoint:
        """One control step. ``tilt_max_rad`` tightens the envelope's tilt limit (near the
        ground: PX4's MPC_TILTMAX_LND); ``freeze_xy`` holds the north and east integrals
        (a position error on the ground is the estimate's, not a force to integrate).
        ``yaw_rate_rad_s``: the body's measured yaw rate; more than
        :data:`YAW_RUNAWAY_RAD_S` from the reference's and turning away from (or past) the
        reference's heading, the yaw setpoint counters the spin
        (:data:`YAW_COUNTER_LEAD_RAD` ahead of the heading against it) until the rate is
        back within half of that."""
        af, env = self.airframe, self.envelope
        out = translational_law(self.gains, self.state, ref.p, ref.v, ref.a, p_ned, v_ned,
                                dt, integrate=integrate)
        yaw_d = wrap_pi(float(ref.yaw))
        spin = yaw_rate_rad_s - float(getattr(ref, "yaw_rate", 0.0))
        countered = False
        if R_ned_frd is not None:
            heading = math.atan2(float(R_ned_frd[1][0]), float(R_ned_frd[0][0]))
            if self.yaw_countering:
                countered = abs(spin) > 0.5 * YAW_RUNAWAY_RAD_S
            else:
                away = spin * wrap_pi(yaw_d - heading) <= 0.0
                countered = away and abs(spin) > YAW_RUNAWAY_RAD_S
            if countered:
                yaw_d = wrap_pi(heading - math.copysign(YAW_COUNTER_LEAD_RAD, spin))
        self.yaw_countering = countered
        tilt_max = env.tilt_max_rad if tilt_max_rad is None \
            else min(env.tilt_max_rad, tilt_max_rad)
        at = allocate_ned(out.alpha4, yaw_d, R_ned_frd, af.mass_kg, af.gravity_m_s2,
                          self.hover.value, tilt_max_rad=tilt_max,
                          thrust_min_norm=env.thrust_min_norm,
                          thrust_max_norm=env.thrust_max_norm,
                          thrust_xy_margin_norm=env.thrust_xy_margin_norm)
        if integrate:
            # next_state_conditional, then the clamp, on plain floats (np.clip on a
            # 3-vector costs as much as the law itself)
            mask = conditional_integration_mask(bool(at.saturated), out.alpha4, at.a_achieved,
                                                out.ep)
            if freeze_xy:
                mask = (False, False, mask[2])
            lim = self.chi_max_m_s
            chi = [min(max(c + e * dt if keep else c, -lim), lim) for c, e, keep
                   in zip(self.state.chi.tolist(), out.ep.tolist(), mask, strict=True)]
            self.state = TranslationalState(np.array(chi))
        if self.estimate_hover:
            ax, ay, az = _v3(ref.a)
            self.hover.update(float(at.thrust_norm), tilt_rad, float(v_ned[2]), dt,
                              af.gravity_m_s2, math.sqrt(ax * ax + ay * ay + az * az),
                              bool(at.saturated), airborne)
        q = at.q_d
        return AttitudeSetpoint(
            q_ned_frd=(float(q[0]), float(q[1]), float(q[2]), float(q[3])),
            thrust_norm=float(at.thrust_norm),
            roll_rad=float(at.roll_d), pitch_rad=float(at.pitch_d), yaw_rad=float(at.yaw_d),
            thrust_n=float(at.thrust_n), a_cmd_ned=_v3(out.alpha4),
            saturated=bool(at.saturated), s2=_v3(out.S2), chi=_v3(self.state.chi),
            hover_thrust_norm=self.hover.value, thrust_limited=bool(at.thrust_limited),
            yaw_countered=countered)

    def idle(self, yaw_rad: float) -> AttitudeSetpoint:
        """Ground idle: level at ``yaw_rad``, zero thrust (before takeoff, after touchdown)."""
        yaw = wrap_pi(yaw_rad)
        return AttitudeSetpoint(
            q_ned_frd=euler_to_quat(0.0, 0.0, yaw), thrust_norm=0.0, roll_rad=0.0,
            pitch_rad=0.0, yaw_rad=yaw, thrust_n=0.0, a_cmd_ned=(0.0, 0.0, 0.0),
            saturated=False, s2=(0.0, 0.0, 0.0), chi=_v3(self.state.chi),
            hover_thrust_norm=self.hover.value, idle=True)


def position_setpoint(ref: ReferenceSample) -> PositionSetpoint:
    """The reference as PX4 position + velocity + acceleration feed-forward + yaw."""
    return PositionSetpoint(_v3(ref.p), _v3(ref.v), _v3(ref.a), wrap_pi(float(ref.yaw)))


def euler_of(q: Sequence[float]) -> Vec3:
    r, p, y = quat_to_euler(q)
    return (r, p, y)
