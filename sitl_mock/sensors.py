"""Sensors and the estimator stand-in: GPS (NEO-M8N-like), IMU, baro, mag, battery.

* **GPS** at ``gps_rate_hz`` (default 10 Hz): no fix for ``warmup_s`` after boot, then a 3D
  fix with 12 satellites. Position error per axis = white noise + a first-order
  Gauss-Markov drift (horizontal sigma 0.3 m white + 0.6 m drift with a 30 s time
  constant): about 0.5-1 m, a NEO-M8N's short-term behaviour. Height as EKF2 gets it with
  the barometer fused: 0.2 m white + 0.4 m drift.
  Velocity noise 0.05 m/s. ``noise=False`` gives exact fixes.
* **Estimator** (EKF2's role): the local origin is the first fix that passes EKF2's gates
  (``EKF2_REQ_EPH``, ``_EPV``, ``_NSATS``) for ``EKF2_REQ_GPS_H`` seconds (SITL: 0.5 s);
  its lat/lon and altitude become the reference (``project`` about it, ``z = -(alt -
  ref_alt)``; px4_facts 5). Between fixes it integrates the true acceleration (plus accel
  noise) and at each fix corrects position and velocity with fixed gains (a steady-state
  Kalman filter of about 0.3 rad/s bandwidth), so LOCAL_POSITION_NED is smooth and follows
  the GPS drift as EKF2 does. Attitude is the truth rotated by a slowly wandering error of
  about 0.1 deg (plus gyro noise on the rates). Without noise the estimate is the truth.
* **Battery**: 3S 5200 mAh Li-Po; current from the rotors' induced power (momentum
  theory, 10 inch props, figure of merit 0.6, drive efficiency 0.8) plus 0.3 A avionics;
  voltage from a linear open-circuit curve 4.2-3.5 V per cell and 15 mOhm per cell.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass

from ibsmc_offboard.geodesy import project, reproject

from .world import Noise

Vec3 = tuple[float, float, float]
Quat = tuple[float, float, float, float]

EARTH_MAG_NED_GAUSS: Vec3 = (0.35, -0.02, 0.27)  # Taoyuan, Taiwan (approx., WMM 2025)
RHO_AIR = 1.225          # kg/m^3
SEA_LEVEL_PA = 101325.0


@dataclass
class GpsFix:
    t: float
    lat_deg: float
    lon_deg: float
    alt_m: float
    vel_ned: Vec3
    fix_type: int
    satellites: int
    eph_m: float
    epv_m: float
    hdop: float
    vdop: float


@dataclass
class EstimatorOutput:
    """What EKF2 would publish (vehicle_local_position, vehicle_attitude, ...)."""

    p: Vec3 = (0.0, 0.0, 0.0)       # local NED about the origin, m
    v: Vec3 = (0.0, 0.0, 0.0)       # m/s
    q: Quat = (1.0, 0.0, 0.0, 0.0)  # attitude estimate
    w: Vec3 = (0.0, 0.0, 0.0)       # gyro (body rates), rad/s
    xy_valid: bool = False
    z_valid: bool = False
    v_xy_valid: bool = False
    global_valid: bool = False
    attitude_valid: bool = False
    reset_counter: int = 0


class Sensors:
    """GPS, IMU and the estimator; call :meth:`update` at the estimator rate."""

    def __init__(self, home_lat: float, home_lon: float, home_alt: float, noise: Noise,
                 *, gps_noise: bool = True, gps_rate_hz: float = 10.0, warmup_s: float = 2.0,
                 req_gps_h_s: float = 0.5, attitude_init_s: float = 0.5) -> None:
        self.home_lat, self.home_lon, self.home_alt = home_lat, home_lon, home_alt
        self.noise = noise
        self.gps_noise = gps_noise
        self.gps_period = 1.0 / gps_rate_hz
        self.warmup_s = warmup_s
        self.req_gps_h_s = req_gps_h_s
        self.attitude_init_s = attitude_init_s
        self.out = EstimatorOutput()
        self.fix: GpsFix | None = None
        self.fix_count = 0
        self._next_fix = 0.0
        self._gps_good_since: float | None = None
        self.origin: tuple[float, float, float] | None = None   # lat, lon, alt
        self.origin_time_s = 0.0
        self._gm = [0.0, 0.0, 0.0]       # GPS Gauss-Markov drift, m
        self._att_err = [0.0, 0.0, 0.0]  # attitude error (small angles), rad
        self._last_v_true: Vec3 = (0.0, 0.0, 0.0)
        # offset truth -> local frame (the local origin seen from the truth frame)
        self._offset: Vec3 = (0.0, 0.0, 0.0)
        self.gyro: Vec3 = (0.0, 0.0, 0.0)
        self.accel_frd: Vec3 = (0.0, 0.0, -9.81)
        self.req_eph, self.req_epv, self.req_nsats = 3.0, 5.0, 6

    # --------------------------------------------------------------------------- GPS

    def _gps(self, t: float, p: Vec3, v: Vec3) -> GpsFix:
        n = self.noise
        if t < self.warmup_s:
            return GpsFix(t, 0.0, 0.0, 0.0, (0.0, 0.0, 0.0), 1, 3, 99.0, 99.0, 99.99, 99.99)
        if self.gps_noise:
            a = math.exp(-self.gps_period / 30.0)
            b = math.sqrt(1.0 - a * a)
            g = self._gm
            g[0] = a * g[0] + 0.6 * b * n.normal()
            g[1] = a * g[1] + 0.6 * b * n.normal()
            g[2] = a * g[2] + 0.4 * b * n.normal()
            ex, ey, ez = g[0] + 0.3 * n.normal(), g[1] + 0.3 * n.normal(), g[2] + 0.2 * n.normal()
            vel = (v[0] + 0.05 * n.normal(), v[1] + 0.05 * n.normal(), v[2] + 0.08 * n.normal())
            eph, epv, hdop, vdop = 0.9, 1.4, 0.8, 1.2
        else:
            ex = ey = ez = 0.0
            vel = v
            eph, epv, hdop, vdop = 0.3, 0.5, 0.5, 0.7
        lat, lon = reproject(p[0] + ex, p[1] + ey, self.home_lat, self.home_lon)
        alt = self.home_alt - (p[2] + ez)
        return GpsFix(t, lat, lon, alt, vel, 3, 12, eph, epv, hdop, vdop)

    # --------------------------------------------------------------------- estimator

    def update(self, t: float, dt: float, p_true: Vec3, v_true: Vec3, q_true: Quat,
               w_true: Vec3, accel_ned: Vec3, g: float) -> None:
        """Advance sensors and estimate to time ``t`` (s); truth in the world frame."""
        out = self.out
        n = self.noise
        noisy = self.gps_noise
        # IMU
        if noisy:
            self.gyro = (w_true[0] + 0.003 * n.normal(), w_true[1] + 0.003 * n.normal(),
                         w_true[2] + 0.003 * n.normal())
        else:
            self.gyro = w_true
        qw, qx, qy, qz = q_true
        # specific force in the body frame
        self.accel_frd = world_to_body(q_true, (accel_ned[0], accel_ned[1], accel_ned[2] - g))
        # attitude estimate
        out.w = self.gyro
        if noisy:
            a = math.exp(-dt / 5.0)
            b = math.radians(0.1) * math.sqrt(1.0 - a * a)
            e = self._att_err
            e[0] = a * e[0] + b * n.normal()
            e[1] = a * e[1] + b * n.normal()
            e[2] = a * e[2] + 2.0 * b * n.normal()
            dq = (1.0, 0.5 * e[0], 0.5 * e[1], 0.5 * e[2])
            w, x, y, z = (qw * dq[0] - qx * dq[1] - qy * dq[2] - qz * dq[3],
                          qw * dq[1] + qx * dq[0] + qy * dq[3] - qz * dq[2],
                          qw * dq[2] - qx * dq[3] + qy * dq[0] + qz * dq[1],
                          qw * dq[3] + qx * dq[2] - qy * dq[1] + qz * dq[0])
            nq = math.sqrt(w * w + x * x + y * y + z * z)
            out.q = (w / nq, x / nq, y / nq, z / nq)
        else:
            out.q = q_true
        out.attitude_valid = t >= self.attitude_init_s

        # GPS fix
        new_fix = False
        if t + 1e-9 >= self._next_fix:
            self._next_fix += self.gps_period
            if self._next_fix <= t:
                self._next_fix = t + self.gps_period
            self.fix = self._gps(t, p_true, v_true)
            self.fix_count += 1
            new_fix = True
            self._check_origin(t)

        if self.origin is None:
            # no position aiding: EKF2 keeps the local position at its start, invalid
            out.p = (0.0, 0.0, 0.0)
            out.v = (0.0, 0.0, 0.0)
            out.xy_valid = out.z_valid = out.v_xy_valid = out.global_valid = False
            self._last_v_true = v_true
            return
        ox, oy, oz = self._offset
        if not noisy:
            out.p = (p_true[0] - ox, p_true[1] - oy, p_true[2] - oz)
            out.v = v_true
        else:
            # predict with the true velocity change (the IMU) plus accel noise
            px, py, pz = out.p
            vx, vy, vz = out.v
            lv = self._last_v_true
            s = 0.05 * dt
            vx += v_true[0] - lv[0] + s * n.normal()
            vy += v_true[1] - lv[1] + s * n.normal()
            vz += v_true[2] - lv[2] + s * n.normal()
            px += vx * dt
            py += vy * dt
            pz += vz * dt
            if new_fix and self.fix is not None and self.fix.fix_type >= 3:
                f = self.fix
                mx, my = project(f.lat_deg, f.lon_deg, self.origin[0], self.origin[1])
                mz = -(f.alt_m - self.origin[2])
                k1, k2, k3 = 0.04, 0.008, 0.05   # position, velocity-from-position, velocity
                ix, iy, iz = mx - px, my - py, mz - pz
                px, py, pz = px + k1 * ix, py + k1 * iy, pz + k1 * iz
                gv = f.vel_ned
                vx += k2 * ix + k3 * (gv[0] - vx)
                vy += k2 * iy + k3 * (gv[1] - vy)
                vz += k2 * iz + k3 * (gv[2] - vz)
            out.p = (px, py, pz)
            out.v = (vx, vy, vz)
        self._last_v_true = v_true
        out.xy_valid = out.z_valid = out.v_xy_valid = out.global_valid = True

    def _check_origin(self, t: float) -> None:
        f = self.fix
        if self.origin is not None or f is None:
            return
        good = (f.fix_type >= 3 and f.eph_m <= self.req_eph and f.epv_m <= self.req_epv
                and f.satellites >= self.req_nsats)
        if not good:
            self._gps_good_since = None
            return
        if self._gps_good_since is None:
            self._gps_good_since = t
        if t - self._gps_good_since + 1e-9 >= self.req_gps_h_s:
            self.origin = (f.lat_deg, f.lon_deg, f.alt_m)
            self.origin_time_s = t
            ox, oy = project(f.lat_deg, f.lon_deg, self.home_lat, self.home_lon)
            self._offset = (ox, oy, -(f.alt_m - self.home_alt))
            self.out.reset_counter += 1

    # ------------------------------------------------------------------ conversions

    def local_to_global(self, p: Vec3) -> tuple[float, float, float]:
        """(lat, lon, alt AMSL) of a local NED point about the estimator's origin."""
        if self.origin is None:
            return (float("nan"), float("nan"), float("nan"))
        lat, lon = reproject(p[0], p[1], self.origin[0], self.origin[1])
        return lat, lon, self.origin[2] - p[2]

    def global_to_local(self, lat: float, lon: float, alt: float) -> Vec3:
        if self.origin is None:
            return (float("nan"), float("nan"), float("nan"))
        x, y = project(lat, lon, self.origin[0], self.origin[1])
        return (x, y, -(alt - self.origin[2]))

    def magnetometer(self, q: Quat) -> Vec3:
        """Earth field in body FRD (gauss)."""
        return world_to_body(q, EARTH_MAG_NED_GAUSS)


def world_to_body(q: Quat, v: Vec3) -> Vec3:
    """``R(q)^T v``: a world (NED) vector in the body frame of attitude ``q``."""
    qw, qx, qy, qz = q
    vx, vy, vz = v
    return ((1 - 2 * (qy * qy + qz * qz)) * vx + 2 * (qx * qy + qw * qz) * vy
            + 2 * (qx * qz - qw * qy) * vz,
            2 * (qx * qy - qw * qz) * vx + (1 - 2 * (qx * qx + qz * qz)) * vy
            + 2 * (qy * qz + qw * qx) * vz,
            2 * (qx * qz + qw * qy) * vx + 2 * (qy * qz - qw * qx) * vy
            + (1 - 2 * (qx * qx + qy * qy)) * vz)


def pressure_pa(alt_amsl_m: float) -> float:
    """ISA static pressure (Pa) at an altitude (m)."""
    return SEA_LEVEL_PA * (1.0 - 2.25577e-5 * alt_amsl_m) ** 5.25588


class Battery:
    """3S Li-Po (Table 3: 5200 mAh) that drains with the rotors' power."""

    def __init__(self, cells: int = 3, capacity_mah: float = 5200.0,
                 disk_area_m2: float = 4 * math.pi * 0.127 ** 2) -> None:
        self.cells = cells
        self.capacity_mah = capacity_mah
        self.consumed_mah = 0.0
        self.energy_j = 0.0
        self.current_a = 0.0
        self.voltage_v = 4.2 * cells
        self._k_induced = 1.0 / math.sqrt(2.0 * RHO_AIR * disk_area_m2)
        self.start_wall = time.time()

    @property
    def remaining(self) -> float:
        return max(0.0, 1.0 - self.consumed_mah / self.capacity_mah)

    def update(self, dt: float, thrust_n: float, armed: bool) -> None:
        ocv = self.cells * (3.5 + 0.7 * self.remaining)
        power = 0.0
        if thrust_n > 0.0:
            power = max(0.0, thrust_n) ** 1.5 * self._k_induced / (0.6 * 0.8)
        i = 0.3 + (power / max(ocv, 1.0) if armed else 0.0)
        self.current_a = i
        self.voltage_v = ocv - i * 0.015 * self.cells
        self.consumed_mah += i * dt / 3.6
        self.energy_j += self.voltage_v * i * dt
