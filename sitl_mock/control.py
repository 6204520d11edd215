"""PX4's inner loops as the mock runs them: attitude P, rate PID, control allocation.

* :class:`AttitudeControl`: PX4 ``AttitudeControl::update`` (PX4 AttitudeControl.cpp): the reduced
  attitude (tilt first), the yaw part weighted by ``MC_YAW_WEIGHT``, the quaternion error
  ``e = 2 imag(canonical(q^-1 q_d))`` times ``[MC_ROLL_P, MC_PITCH_P, MC_YAW_P / yaw_w]``,
  the yaw-rate feed-forward about the world z axis, rates clamped to ``MC_*RATE_MAX``.
* :class:`RateControl`: PX4 ``RateControl::update`` (PX4 rate_control.cpp): ``tau = K (P e + I -
  D w_dot + FF w_sp)`` in PX4's normalised torque units, the integral with its
  ``i_factor``, ``MC_*R_INT_LIM`` clamp, frozen when landed and anti-windup from the
  allocator's saturation flags; yaw torque low-passed at ``MC_YAW_TQ_CUTOFF`` (v1.16).
* :class:`Allocator`: PX4's pseudo-inverse allocation normalised as
  ``ControlAllocationPseudoInverse::updateControlAllocationMatrixScale`` does (one scale
  for roll and pitch such that a full command saturates an actuator, yaw scaled by its
  largest entry, collective thrust -1 giving every motor 1), then
  ``ControlAllocationSequentialDesaturation`` with airmode off. Motor commands are
  normalised thrusts ``u`` in [0, 1]; rotor speed is ``Omega_max sqrt(u)`` so that thrust
  is linear in ``u`` (the ideal ``THR_MDL_FAC``) and collective thrust ``thrust_norm *
  max_thrust`` as PX4 feeds allocation (MulticopterRateControl.cpp).

Normalised torque maps to N m through the airframe: the allocator's scales say how many
N m one unit of PX4 torque is on this airframe (e.g. ``2 d F_max`` roll for an X frame),
so PX4's default gains act on the plant as they would on a PX4 vehicle of this geometry.
Plain floats throughout: this runs at 250 Hz in the mock's hot path.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np

from .airframe import Airframe
from .plant import effectiveness
from .px4_math import (
    FLT_EPSILON,
    acos_nan,
    asin_nan,
    px4_constrain,
    q_between,
    q_canonical,
    q_dcm_z,
    q_inversed,
    q_mul,
    q_normalized,
)

Vec3 = tuple[float, float, float]
Quat = tuple[float, float, float, float]


class AttitudeControl:
    """PX4's quaternion attitude P controller; gains from MC_* parameters (rad, rad/s).

    PX4 src/modules/mc_att_control/AttitudeControl/AttitudeControl.cpp/.hpp, function by
    function (``setProportionalGain``, ``setRateLimit``, ``setAttitudeSetpoint``,
    ``update``), with the matrix library's quaternion rules (:mod:`sitl_mock.px4_math`).
    """

    def __init__(self, roll_p: float = 6.5, pitch_p: float = 6.5, yaw_p: float = 2.8,
                 yaw_weight: float = 0.4, rate_max_deg: Vec3 = (220.0, 220.0, 200.0)) -> None:
        self.set_gains(roll_p, pitch_p, yaw_p, yaw_weight, rate_max_deg)

    def set_gains(self, roll_p: float, pitch_p: float, yaw_p: float, yaw_weight: float,
                  rate_max_deg: Vec3) -> None:
        """``setProportionalGain`` and ``setRateLimit(radians(MC_*RATE_MAX))``."""
        self.yaw_w = px4_constrain(yaw_weight, 0.0, 1.0)
        # the yaw gain compensates the yaw weighting, only above 1e-4 (setProportionalGain)
        self.gain = (roll_p, pitch_p, yaw_p / self.yaw_w if self.yaw_w > 1e-4 else yaw_p)
        self.rate_max = tuple(r * math.pi / 180.0 for r in rate_max_deg)

    def update(self, q: Quat, q_d: Quat, yawspeed_ff: float = float("nan")) -> Vec3:
        """Body rate setpoint (rad/s, FRD) for attitude ``q`` and setpoint ``q_d``.

        ``q_d`` is normalised first (``setAttitudeSetpoint``); ``q`` is used as given;
        ``yawspeed_ff`` (rad/s about the world z axis, NaN: none) is
        ``yaw_sp_move_rate``."""
        qd = q_normalized(q_d)
        e_z = q_dcm_z(q)
        e_z_d = q_dcm_z(qd)
        qd_red = q_between(e_z, e_z_d)
        if abs(qd_red[1]) > 1.0 - 1e-5 or abs(qd_red[2]) > 1.0 - 1e-5:
            # vehicle and thrust exactly opposite: full attitude control
            qd_red = qd
        else:
            # rotation from the current to the desired thrust axis, in the world frame
            qd_red = q_mul(qd_red, q)
        # mix the full and the reduced desired attitude: weighted yaw part
        qm = q_canonical(q_mul(q_inversed(qd_red), qd))
        w0 = px4_constrain(qm[0], -1.0, 1.0)
        w3 = px4_constrain(qm[3], -1.0, 1.0)
        yw = self.yaw_w
        qd = q_mul(qd_red, (math.cos(yw * acos_nan(w0)), 0.0, 0.0,
                            math.sin(yw * asin_nan(w3))))
        # qe rotates q onto qd; e = 2 imag(canonical(qe))
        qe = q_canonical(q_mul(q_inversed(q), qd))
        kx, ky, kz = self.gain
        rx, ry, rz = 2.0 * qe[1] * kx, 2.0 * qe[2] * ky, 2.0 * qe[3] * kz
        if math.isfinite(yawspeed_ff):
            # world z expressed in the body frame: dcm_z of q^-1
            zx, zy, zz = q_dcm_z(q_inversed(q))
            rx += zx * yawspeed_ff
            ry += zy * yawspeed_ff
            rz += zz * yawspeed_ff
        mx, my, mz = self.rate_max
        return (px4_constrain(rx, -mx, mx), px4_constrain(ry, -my, my),
                px4_constrain(rz, -mz, mz))


#: RateControl::updateIntegral: ``math::radians(400.f)``, the i_factor's rate scale
_I_FACTOR_RATE = 400.0 * math.pi / 180.0


class RateControl:
    """PX4's body-rate PID in normalised torque units (state: integral, filters).

    PX4 src/lib/rate_control/rate_control.cpp (``update``, ``updateIntegral``) with the
    glue around it: the gyro derivative of ``VehicleAngularVelocity`` (an ``AlphaFilter``
    whose alpha is fixed by the sample rate at reset, :attr:`filter_sample_rate_hz`) and
    the yaw-torque low-pass of ``MulticopterRateControl`` (``MC_YAW_TQ_CUTOFF``).
    """

    def __init__(self) -> None:
        self.p: Vec3 = (0.15, 0.15, 0.2)
        self.i: Vec3 = (0.2, 0.2, 0.1)
        self.d: Vec3 = (0.003, 0.003, 0.0)
        self.ff: Vec3 = (0.0, 0.0, 0.0)
        self.int_lim: Vec3 = (0.3, 0.3, 0.3)
        self.yaw_tq_cutoff_hz = 2.0
        self.dgyro_cutoff_hz = 30.0       # IMU_DGYRO_CUTOFF (angular acceleration filter)
        #: the gyro rate PX4's derivative filter is set up with (the mock's control rate)
        self.filter_sample_rate_hz = 250.0
        self.sat_pos = [False, False, False]
        self.sat_neg = [False, False, False]
        self._alpha_key: tuple[float, float] | None = None
        self._alpha = 1.0
        self.reset()

    def set_gains(self, p: Vec3, i: Vec3, d: Vec3, ff: Vec3, k: Vec3, int_lim: Vec3,
                  yaw_tq_cutoff_hz: float) -> None:
        """PX4 multiplies P, I and D by K (``MulticopterRateControl::parameters_updated``)."""
        self.p = (p[0] * k[0], p[1] * k[1], p[2] * k[2])
        self.i = (i[0] * k[0], i[1] * k[1], i[2] * k[2])
        self.d = (d[0] * k[0], d[1] * k[1], d[2] * k[2])
        self.ff = ff
        self.int_lim = int_lim
        self.yaw_tq_cutoff_hz = yaw_tq_cutoff_hz

    def reset(self) -> None:
        self.integral = [0.0, 0.0, 0.0]
        self._rate_prev: Vec3 | None = None
        self._accel = [0.0, 0.0, 0.0]
        self._yaw_tq = 0.0

    def dgyro_alpha(self) -> float:
        """``VehicleAngularVelocity::ResetFilters``: ``AlphaFilter::setCutoffFreq(fs, fc)``
        gives alpha = (1/fs) / (1/fs + 1/(2 pi fc)); it rejects fc <= 0 or fc >= fs/2,
        and the filter then passes the raw derivative (alpha 1)."""
        fs, fc = self.filter_sample_rate_hz, self.dgyro_cutoff_hz
        if fs <= 0.0 or fc <= 0.0 or fc >= fs / 2.0:
            return 1.0
        ts = 1.0 / fs
        return ts / (ts + 1.0 / (2.0 * math.pi * fc))

    def angular_accel(self, rate: Vec3, dt: float) -> Vec3:
        """The gyro derivative (rad/s^2): raw = (rate - rate_prev) / dt, low-passed with the
        sample-rate alpha; the reset state 0 on the first step."""
        acc = self._accel
        prev = self._rate_prev
        if prev is not None:
            key = (self.filter_sample_rate_hz, self.dgyro_cutoff_hz)
            if key != self._alpha_key:      # set up once, as PX4's ResetFilters does
                self._alpha_key, self._alpha = key, self.dgyro_alpha()
            a = self._alpha
            acc[0] += a * ((rate[0] - prev[0]) / dt - acc[0])
            acc[1] += a * ((rate[1] - prev[1]) / dt - acc[1])
            acc[2] += a * ((rate[2] - prev[2]) / dt - acc[2])
        self._rate_prev = rate
        return (acc[0], acc[1], acc[2])

    def update(self, rate: Vec3, rate_sp: Vec3, dt: float, landed: bool) -> Vec3:
        """Normalised torque (roll, pitch, yaw) for body rates ``rate`` (rad/s, FRD).

        A non-finite component of ``rate_sp`` is replaced by the current rate (no
        correction on that axis, ``MulticopterRateControl``: ``PX4_ISFINITE``).
        """
        isfinite = math.isfinite
        sp = (rate_sp[0] if isfinite(rate_sp[0]) else rate[0],
              rate_sp[1] if isfinite(rate_sp[1]) else rate[1],
              rate_sp[2] if isfinite(rate_sp[2]) else rate[2])
        acc = self.angular_accel(rate, dt)
        out = [0.0, 0.0, 0.0]
        integ = self.integral
        kp, ki, kd, kff = self.p, self.i, self.d, self.ff
        sat_pos, sat_neg, int_lim = self.sat_pos, self.sat_neg, self.int_lim
        for k in (0, 1, 2):
            e = sp[k] - rate[k]
            out[k] = kp[k] * e + integ[k] - kd[k] * acc[k] + kff[k] * sp[k]
            if not landed:
                # px4_min(e, 0), px4_max(e, 0), px4_max(0, 1 - f^2), px4_constrain written
                # out (the same comparisons)
                if sat_pos[k]:
                    e = e if e < 0.0 else 0.0
                if sat_neg[k]:
                    e = e if e > 0.0 else 0.0
                f = e / _I_FACTOR_RATE
                g = 1.0 - f * f
                i_factor = 0.0 if g < 0.0 else g
                ri = integ[k] + i_factor * ki[k] * e * dt
                if isfinite(ri):
                    lim = int_lim[k]
                    integ[k] = -lim if ri < -lim else (lim if ri > lim else ri)
        # AlphaFilter::update(tq_z, dt), time constant 1 / (2 pi MC_YAW_TQ_CUTOFF), 0 when
        # the cutoff is <= FLT_EPSILON: alpha = dt / (tau + dt)
        tau = 1.0 / (2.0 * math.pi * self.yaw_tq_cutoff_hz) \
            if self.yaw_tq_cutoff_hz > FLT_EPSILON else 0.0
        if tau + dt > FLT_EPSILON:
            a = dt / (tau + dt)
            self._yaw_tq += a * (out[2] - self._yaw_tq)
        out[2] = self._yaw_tq
        return (out[0], out[1], out[2])


class Allocator:
    """PX4 control allocation for a quadrotor (normalised torque + thrust -> motor thrusts).

    ``torque_scale_n_m`` gives the N m per unit of PX4 normalised torque on each axis;
    ``max_thrust_n`` the collective thrust of ``thrust_norm = 1``.
    """

    def __init__(self, airframe: Airframe) -> None:
        self.airframe = airframe
        omax = airframe.rotor_speed_max_rad_s
        omin = airframe.rotor_speed_min_rad_s
        # effectiveness per unit normalised motor thrust u (u = Omega^2 / Omega_max^2)
        E = np.array(effectiveness(airframe)) * omax * omax  # rows T, Mx, My, Mz
        mix = np.linalg.inv(E)                               # columns T, Mx, My, Mz
        col_t, col_r, col_p, col_y = mix[:, 0], mix[:, 1], mix[:, 2], mix[:, 3]

        def rp_scale(col: np.ndarray) -> float:
            nnz = int(np.sum(np.abs(col) > 1e-9 * np.max(np.abs(col))))
            return float(math.sqrt(float(np.sum(col * col)) / (nnz / 2.0)))

        s_rp = max(rp_scale(col_r), rp_scale(col_p))
        s_y = float(np.max(col_y))
        s_t = float(np.mean(np.abs(col_t)))
        # PX4 control vector order: roll, pitch, yaw torque, thrust z (negative is up)
        mixn = np.column_stack([col_r / s_rp, col_p / s_rp, col_y / s_y, -col_t / s_t])
        mixn[np.abs(mixn) < 1e-6] = 0.0
        self.mix = tuple(tuple(float(v) for v in row) for row in mixn)
        m = self.mix
        # the columns of the mix per axis (roll, pitch, yaw, thrust z), built once
        self._cols = tuple(tuple(m[k][j] for k in range(4)) for j in range(4))
        self.effectiveness = tuple(tuple(float(v) for v in row) for row in np.linalg.inv(mixn))
        self.torque_scale_n_m: Vec3 = (1.0 / s_rp, 1.0 / s_rp, 1.0 / s_y)
        self.max_thrust_n = 1.0 / s_t
        self.omega_max = omax
        self.omega_min = omin
        self.u_min = (omin / omax) ** 2
        self.unallocated: Vec3 = (0.0, 0.0, 0.0)

    def _gain(self, vec: Sequence[float], u: list[float], lo: float, hi: float) -> float:
        k_min = 0.0
        k_max = 0.0
        for k in range(4):
            d = vec[k]
            if abs(d) < FLT_EPSILON:
                continue
            if u[k] < lo:
                g = (lo - u[k]) / d
                k_min = min(k_min, g)
                k_max = max(k_max, g)
            if u[k] > hi:
                g = (hi - u[k]) / d
                k_min = min(k_min, g)
                k_max = max(k_max, g)
        return k_min + k_max

    def _desaturate(self, u: list[float], vec: Sequence[float], lo: float, hi: float,
                    increase_only: bool = False) -> None:
        if min(u) >= lo and max(u) <= hi:
            return          # nothing saturated: both gains would be zero
        g = self._gain(vec, u, lo, hi)
        if increase_only and g < 0.0:
            return
        for k in range(4):
            u[k] += g * vec[k]
        g = 0.5 * self._gain(vec, u, lo, hi)
        if increase_only and g < 0.0:
            return
        for k in range(4):
            u[k] += g * vec[k]

    def allocate(self, torque: Vec3, thrust_norm: float) -> list[float]:
        """Motor normalised thrusts u (4,) in [0, 1]; sets :attr:`unallocated` torque."""
        m = self.mix
        tz = -thrust_norm
        r, p, y = torque
        u = [m[k][0] * r + m[k][1] * p + m[k][3] * tz for k in range(4)]
        col_r, col_p, col_y, col_tz = self._cols
        lo, hi = 0.0, 1.0
        # airmode disabled: never raise thrust to unsaturate; then reduce roll/pitch
        # (each step only when a motor is saturated, _desaturate's own first test)
        if not (min(u) >= lo and max(u) <= hi):
            self._desaturate(u, col_tz, lo, hi, increase_only=True)
            self._desaturate(u, col_r, lo, hi)
            self._desaturate(u, col_p, lo, hi)
        # yaw mixed on its own, with 15 % headroom above the maximum, then thrust again
        for k in range(4):
            u[k] += col_y[k] * y
        hi_y = hi + 0.15 * (hi - lo)
        if not (min(u) >= lo and max(u) <= hi_y):
            self._desaturate(u, col_y, lo, hi_y)
        if not (min(u) >= lo and max(u) <= hi):
            self._desaturate(u, col_tz, lo, hi, increase_only=True)
        for k in range(4):
            x = u[k]
            x = x if x > 0.0 else 0.0           # min(1, max(0, x)), the same picks
            u[k] = x if x < 1.0 else 1.0
        e = self.effectiveness
        self.unallocated = (r - (e[0][0] * u[0] + e[0][1] * u[1] + e[0][2] * u[2] + e[0][3] * u[3]),
                            p - (e[1][0] * u[0] + e[1][1] * u[1] + e[1][2] * u[2] + e[1][3] * u[3]),
                            y - (e[2][0] * u[0] + e[2][1] * u[1] + e[2][2] * u[2] + e[2][3] * u[3]))
        return u

    def rotor_speeds(self, u: Sequence[float]) -> tuple[float, float, float, float]:
        """Rotor speed commands (rad/s) for normalised motor thrusts (thrust linear in u)."""
        om, lo = self.omega_max, self.omega_min
        sqrt = math.sqrt
        w0, w1, w2, w3 = om * sqrt(u[0]), om * sqrt(u[1]), om * sqrt(u[2]), om * sqrt(u[3])
        # max(lo, w) as a comparison: the same pick
        return (w0 if w0 > lo else lo, w1 if w1 > lo else lo, w2 if w2 > lo else lo,
                w3 if w3 > lo else lo)

    def saturation_flags(self, threshold: float = 1e-4) -> tuple[list[bool], list[bool]]:
        """(positive, negative) saturation per axis for the rate integrators (PX4 rule)."""
        pos = [x > threshold for x in self.unallocated]
        neg = [x < -threshold for x in self.unallocated]
        return pos, neg
