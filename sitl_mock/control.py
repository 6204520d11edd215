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

from ibsmc_offboard.frames import quat_multiply, quat_normalize
from ibsmc_offboard.model import mixer_matrix
from ibsmc_offboard.params import Airframe

Vec3 = tuple[float, float, float]
Quat = tuple[float, float, float, float]
FLT_EPSILON = 1.1920929e-07


def _dcm_z(q: Quat) -> Vec3:
    """Third column of R(q): the body z axis in the world frame."""
    w, x, y, z = q
    return (2.0 * (x * z + w * y), 2.0 * (y * z - w * x), 1.0 - 2.0 * (x * x + y * y))


def _quat_between(src: Vec3, dst: Vec3) -> Quat:
    """PX4 ``Quaternion(src, dst)``: the shortest rotation taking src onto dst (world)."""
    cx = src[1] * dst[2] - src[2] * dst[1]
    cy = src[2] * dst[0] - src[0] * dst[2]
    cz = src[0] * dst[1] - src[1] * dst[0]
    dot = src[0] * dst[0] + src[1] * dst[1] + src[2] * dst[2]
    if math.sqrt(cx * cx + cy * cy + cz * cz) < 1e-5 and dot < 0.0:
        ax, ay, az = abs(src[0]), abs(src[1]), abs(src[2])
        if ax < ay:
            v = (1.0, 0.0, 0.0) if ax < az else (0.0, 0.0, 1.0)
        else:
            v = (0.0, 1.0, 0.0) if ay < az else (0.0, 0.0, 1.0)
        cx = src[1] * v[2] - src[2] * v[1]
        cy = src[2] * v[0] - src[0] * v[2]
        cz = src[0] * v[1] - src[1] * v[0]
        w = 0.0
    else:
        w = dot + math.sqrt((src[0] ** 2 + src[1] ** 2 + src[2] ** 2)
                            * (dst[0] ** 2 + dst[1] ** 2 + dst[2] ** 2))
    return quat_normalize((w, cx, cy, cz))


class AttitudeControl:
    """PX4's quaternion attitude P controller; gains from MC_* parameters (rad, rad/s)."""

    def __init__(self, roll_p: float = 6.5, pitch_p: float = 6.5, yaw_p: float = 2.8,
                 yaw_weight: float = 0.4, rate_max_deg: Vec3 = (220.0, 220.0, 200.0)) -> None:
        self.set_gains(roll_p, pitch_p, yaw_p, yaw_weight, rate_max_deg)

    def set_gains(self, roll_p: float, pitch_p: float, yaw_p: float, yaw_weight: float,
                  rate_max_deg: Vec3) -> None:
        self.yaw_w = min(1.0, max(0.0, yaw_weight))
        # PX4 setProportionalGain: the yaw gain compensates the yaw weighting
        self.gain = (roll_p, pitch_p, yaw_p / self.yaw_w if self.yaw_w > 1e-4 else yaw_p)
        self.rate_max = tuple(math.radians(r) for r in rate_max_deg)

    def update(self, q: Quat, q_d: Quat, yawspeed_ff: float = float("nan")) -> Vec3:
        """Body rate setpoint (rad/s, FRD) for attitude ``q`` and setpoint ``q_d``."""
        qd = q_d
        e_z = _dcm_z(q)
        e_z_d = _dcm_z(qd)
        qd_red = _quat_between(e_z, e_z_d)
        if abs(qd_red[1]) > 1.0 - 1e-5 or abs(qd_red[2]) > 1.0 - 1e-5:
            qd_red = qd
        else:
            qd_red = quat_multiply(qd_red, q)
        # q_mix = qd_red^-1 * qd, canonical
        inv = (qd_red[0], -qd_red[1], -qd_red[2], -qd_red[3])
        qm = quat_multiply(inv, qd)
        if qm[0] < 0.0:
            qm = (-qm[0], -qm[1], -qm[2], -qm[3])
        w0 = min(1.0, max(-1.0, qm[0]))
        w3 = min(1.0, max(-1.0, qm[3]))
        yw = self.yaw_w
        q_yaw = (math.cos(yw * math.acos(w0)), 0.0, 0.0, math.sin(yw * math.asin(w3)))
        qd = quat_multiply(qd_red, q_yaw)
        # qe = q^-1 * qd; e = 2 imag(canonical(qe))
        qe = quat_multiply((q[0], -q[1], -q[2], -q[3]), qd)
        s = 2.0 if qe[0] >= 0.0 else -2.0
        kx, ky, kz = self.gain
        rx, ry, rz = s * qe[1] * kx, s * qe[2] * ky, s * qe[3] * kz
        if yawspeed_ff == yawspeed_ff:  # finite yaw-rate feed-forward about world z
            w, x, y, z = q
            # world z expressed in the body frame: third row of R = R^T e_z
            rx += 2.0 * (x * z - w * y) * yawspeed_ff
            ry += 2.0 * (y * z + w * x) * yawspeed_ff
            rz += (1.0 - 2.0 * (x * x + y * y)) * yawspeed_ff
        mx, my, mz = self.rate_max
        return (min(mx, max(-mx, rx)), min(my, max(-my, ry)), min(mz, max(-mz, rz)))


class RateControl:
    """PX4's body-rate PID in normalised torque units (state: integral, filters)."""

    def __init__(self) -> None:
        self.p: Vec3 = (0.15, 0.15, 0.2)
        self.i: Vec3 = (0.2, 0.2, 0.1)
        self.d: Vec3 = (0.003, 0.003, 0.0)
        self.ff: Vec3 = (0.0, 0.0, 0.0)
        self.int_lim: Vec3 = (0.3, 0.3, 0.3)
        self.yaw_tq_cutoff_hz = 2.0
        self.dgyro_cutoff_hz = 30.0       # IMU_DGYRO_CUTOFF (angular acceleration filter)
        self.sat_pos = [False, False, False]
        self.sat_neg = [False, False, False]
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

    def update(self, rate: Vec3, rate_sp: Vec3, dt: float, landed: bool) -> Vec3:
        """Normalised torque (roll, pitch, yaw) for body rates ``rate`` (rad/s, FRD).

        A NaN component of ``rate_sp`` is replaced by the current rate (no correction on
        that axis, as ``mc_rate_control`` does for offboard rate setpoints).
        """
        sp = tuple(r if s != s else s for r, s in zip(rate, rate_sp, strict=True))
        # angular acceleration: derivative of the gyro, low-passed (IMU_DGYRO_CUTOFF)
        if self._rate_prev is None:
            acc = self._accel
        else:
            a = dt / (dt + 1.0 / (2.0 * math.pi * self.dgyro_cutoff_hz))
            acc = self._accel
            for k in range(3):
                acc[k] += a * ((rate[k] - self._rate_prev[k]) / dt - acc[k])
        self._rate_prev = rate
        out = [0.0, 0.0, 0.0]
        integ = self.integral
        for k in range(3):
            e = sp[k] - rate[k]
            out[k] = self.p[k] * e + integ[k] - self.d[k] * acc[k] + self.ff[k] * sp[k]
            if not landed:
                if self.sat_pos[k]:
                    e = min(e, 0.0)
                if self.sat_neg[k]:
                    e = max(e, 0.0)
                f = e / 6.981317007977318  # radians(400)
                i_factor = max(0.0, 1.0 - f * f)
                ri = integ[k] + i_factor * self.i[k] * e * dt
                if ri == ri:
                    lim = self.int_lim[k]
                    integ[k] = min(lim, max(-lim, ri))
        if self.yaw_tq_cutoff_hz > 0.0:
            a = dt / (dt + 1.0 / (2.0 * math.pi * self.yaw_tq_cutoff_hz))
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
        E = mixer_matrix(airframe, "ned") * omax * omax      # rows T, Mx, My, Mz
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
        col_tz = (m[0][3], m[1][3], m[2][3], m[3][3])
        col_r = (m[0][0], m[1][0], m[2][0], m[3][0])
        col_p = (m[0][1], m[1][1], m[2][1], m[3][1])
        col_y = (m[0][2], m[1][2], m[2][2], m[3][2])
        lo, hi = 0.0, 1.0
        # airmode disabled: never raise thrust to unsaturate; then reduce roll/pitch
        self._desaturate(u, col_tz, lo, hi, increase_only=True)
        self._desaturate(u, col_r, lo, hi)
        self._desaturate(u, col_p, lo, hi)
        # yaw mixed on its own, with 15 % headroom above the maximum, then thrust again
        for k in range(4):
            u[k] += col_y[k] * y
        self._desaturate(u, col_y, lo, hi + 0.15 * (hi - lo))
        self._desaturate(u, col_tz, lo, hi, increase_only=True)
        for k in range(4):
            u[k] = min(1.0, max(0.0, u[k]))
        e = self.effectiveness
        self.unallocated = (r - (e[0][0] * u[0] + e[0][1] * u[1] + e[0][2] * u[2] + e[0][3] * u[3]),
                            p - (e[1][0] * u[0] + e[1][1] * u[1] + e[1][2] * u[2] + e[1][3] * u[3]),
                            y - (e[2][0] * u[0] + e[2][1] * u[1] + e[2][2] * u[2] + e[2][3] * u[3]))
        return u

    def rotor_speeds(self, u: Sequence[float]) -> tuple[float, float, float, float]:
        """Rotor speed commands (rad/s) for normalised motor thrusts (thrust linear in u)."""
        om, lo = self.omega_max, self.omega_min
        return (max(lo, om * math.sqrt(u[0])), max(lo, om * math.sqrt(u[1])),
                max(lo, om * math.sqrt(u[2])), max(lo, om * math.sqrt(u[3])))

    def saturation_flags(self, threshold: float = 1e-4) -> tuple[list[bool], list[bool]]:
        """(positive, negative) saturation per axis for the rate integrators (PX4 rule)."""
        pos = [x > threshold for x in self.unallocated]
        neg = [x < -threshold for x in self.unallocated]
        return pos, neg
