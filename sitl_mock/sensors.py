"""Sensors and the estimator stand-in: GPS (NEO-M8N-like), IMU, baro, mag, battery.

* **GPS** at ``gps_rate_hz`` (default 10 Hz): no fix for ``warmup_s`` after boot, then a 3D
  fix with 12 satellites. Position error per axis = white noise + a first-order
  Gauss-Markov drift (horizontal sigma 0.3 m white + 0.6 m drift with a 30 s time
  constant): about 0.5-1 m, a NEO-M8N's short-term behaviour. Height as EKF2 gets it with
  the barometer fused: 0.2 m white + 0.4 m drift.
  Velocity noise 0.05 m/s. ``noise=False`` gives exact fixes. ``gps_profile="sitl"``
  (``ibsmc-sim``'s default) is PX4 SITL's simulated GPS instead (PX4
  ``src/modules/simulation/sensor_gps_sim/SensorGpsSim.cpp`` ``Run``: a first-order
  Gauss-Markov error per axis, per 8 Hz sample ``n = 0.76 n + 0.02 * 0.8 * w``, vertical
  x1.5; velocity ``0.54``, ``0.4 * 0.05``, vertical x1.2; eph 0.9, epv 1.78), rate-corrected
  to ``gps_rate_hz``: about 2.5 cm horizontally, 3.7 cm vertically, 0.46 s correlation,
  which is why PX4 SITL holds a hover within centimetres.
* **Estimator** (EKF2's role): the local origin is the first fix that passes EKF2's gates
  (``EKF2_REQ_EPH``, ``_EPV``, ``_NSATS``) for ``EKF2_REQ_GPS_H`` seconds (SITL: 0.5 s);
  its lat/lon and altitude become the reference (``project`` about it, ``z = -(alt -
  ref_alt)``; PX4 ekf2 gps_checks.cpp). Between fixes it integrates the true acceleration (plus
  accel
  noise) and at each fix corrects position and velocity with fixed gains (a steady-state
  Kalman filter of about 0.3 rad/s bandwidth), so LOCAL_POSITION_NED is smooth and follows
  the GPS drift as EKF2 does. Attitude is the truth rotated by a slowly wandering error of
  about 0.1 deg (plus gyro noise on the rates). Without noise the estimate is the truth.
* **Faults** (:mod:`sitl_mock.faults`): a GPS glitch adds an offset to the fixes (one fix,
  or held); GPS loss stops them. As EKF2, a horizontal innovation beyond its gate
  (``EKF2_GPS_P_GATE`` 5 x max(``EKF2_GPS_P_NOISE`` 0.5 m, eph)) is rejected; when no fix
  has been fused for ``RESET_TIMEOUT_S`` the estimate resets to the GPS (a step, with
  ``reset_counter`` + 1); after ``NOAID_TIMEOUT_S`` without any fix the horizontal
  estimate is invalid (PX4 then stops LOCAL_POSITION_NED) until a fix resets it. The
  height stays on the barometer, so a GPS altitude glitch moves only GPS_RAW_INT. An
  injected estimator reset steps the published local position by a given vector and
  bumps ``reset_counter`` (a frame change, as after EKF2 realigns).
* **Battery**: 3S 5200 mAh Li-Po; current from the rotors' induced power (momentum
  theory, 10 inch props, figure of merit 0.6, drive efficiency 0.8) plus 0.3 A avionics;
  voltage from a linear open-circuit curve 4.2-3.5 V per cell and 15 mOhm per cell.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass

from .geo import project, quat_rotate_inverse, reproject
from .world import NoiseStreams

Vec3 = tuple[float, float, float]
Quat = tuple[float, float, float, float]

EARTH_MAG_NED_GAUSS: Vec3 = (0.35, -0.02, 0.27)  # Taoyuan, Taiwan (approx., WMM 2025)
RHO_AIR = 1.225          # kg/m^3
SEA_LEVEL_PA = 101325.0
GPS_P_GATE_SD = 5.0      # EKF2_GPS_P_GATE
GPS_P_NOISE_M = 0.5      # EKF2_GPS_P_NOISE
# EKF2 resets to the GPS once horizontal fusion has failed this long (its
# reset_timeout_max is 7 s; the mock resets earlier, before the estimate would be
# declared invalid, so a held glitch gives one clean step)
RESET_TIMEOUT_S = 5.0
NOAID_TIMEOUT_S = 5.0    # EKF2_NOAID_TOUT: no fix this long -> horizontal estimate invalid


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
    glitch: Vec3 = (0.0, 0.0, 0.0)   # injected offset (m, NED) included in lat/lon/alt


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

    def __init__(self, home_lat: float, home_lon: float, home_alt: float,
                 noise: NoiseStreams,
                 *, gps_noise: bool = True, gps_rate_hz: float = 10.0, warmup_s: float = 2.0,
                 req_gps_h_s: float = 0.5, attitude_init_s: float = 0.5,
                 gps_profile: str = "m8n") -> None:
        self.home_lat, self.home_lon, self.home_alt = home_lat, home_lon, home_alt
        # one stream each (sitl_mock.world.STREAMS): GPS errors, the gyro, the attitude
        # estimate's error, the estimator's accelerometer noise
        self._n_gps, self._n_imu = noise.gps, noise.imu
        self._n_att, self._n_est = noise.attitude, noise.estimator
        self.noise = noise
        self.gps_noise = gps_noise
        self.gps_profile = gps_profile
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
        # faults (sitl_mock.faults) and EKF2's gate / reset / aiding-loss logic
        self.glitch: Vec3 = (0.0, 0.0, 0.0)
        self._glitch_until = -1.0        # vehicle time; the glitch is on while t < this
        self._glitch_fixes = 0           # or for this many more fixes (single sample)
        self._gps_off_from = math.inf
        self._gps_off_until = -1.0
        self._shift: Vec3 = (0.0, 0.0, 0.0)    # injected estimator resets, accumulated
        self._gbias = [0.0, 0.0]         # noise-free mode: estimate - truth (xy) after glitches
        self._p_int: Vec3 = (0.0, 0.0, 0.0)    # noisy mode: the filter's own position
        self._last_fused = 0.0           # vehicle time of the last fused GPS fix
        self._last_fix = 0.0             # and of the last 3D fix at all
        self.rejected_fixes = 0
        self.gps_resets = 0
        self.last_reset_t = math.nan     # vehicle time of the last reset to the GPS
        self.invalid_since = math.nan    # since when the horizontal estimate is invalid

    # -------------------------------------------------------------------------- faults

    def set_glitch(self, offset: Vec3, t: float, duration_s: float | None) -> None:
        """Add ``offset`` (m NED) to the next fix only (``duration_s`` None) or for a while."""
        self.glitch = offset
        if duration_s is None:
            self._glitch_fixes, self._glitch_until = 1, -1.0
        else:
            self._glitch_fixes, self._glitch_until = 0, t + duration_s

    def set_gps_loss(self, t: float, duration_s: float | None) -> None:
        self._gps_off_from = t
        self._gps_off_until = math.inf if duration_s is None else t + duration_s

    def estimator_reset(self, step: Vec3) -> None:
        """The local position estimate steps by ``step`` (m NED); reset_counter + 1."""
        s = self._shift
        self._shift = (s[0] + step[0], s[1] + step[1], s[2] + step[2])
        o = self.out
        o.p = (o.p[0] + step[0], o.p[1] + step[1], o.p[2] + step[2])
        o.reset_counter += 1

    def _glitch_now(self, t: float) -> Vec3:
        if self._glitch_fixes > 0:
            self._glitch_fixes -= 1
            return self.glitch
        if t < self._glitch_until:
            return self.glitch
        return (0.0, 0.0, 0.0)

    # --------------------------------------------------------------------------- GPS

    def _gps(self, t: float, p: Vec3, v: Vec3) -> GpsFix:
        n = self._n_gps
        if t < self.warmup_s:
            return GpsFix(t, 0.0, 0.0, 0.0, (0.0, 0.0, 0.0), 1, 3, 99.0, 99.0, 99.99, 99.99)
        if self._gps_off_from <= t < self._gps_off_until:
            return GpsFix(t, 0.0, 0.0, 0.0, (0.0, 0.0, 0.0), 0, 0, 99.0, 99.0, 99.99, 99.99)
        gl = self._glitch_now(t)
        if self.gps_noise and self.gps_profile == "sitl":
            ex, ey, ez, vel = self._sitl_gps_error(v)
            eph, epv, hdop, vdop = 0.9, 1.78, 0.7, 1.1      # SensorGpsSim's
        elif self.gps_noise:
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
        lat, lon = reproject(p[0] + ex + gl[0], p[1] + ey + gl[1], self.home_lat, self.home_lon)
        alt = self.home_alt - (p[2] + ez + gl[2])
        return GpsFix(t, lat, lon, alt, vel, 3, 12, eph, epv, hdop, vdop, gl)

    def _sitl_gps_error(self, v: Vec3) -> tuple[float, float, float, Vec3]:
        """PX4 SensorGpsSim's Gauss-Markov GPS error (module docstring), its per-sample
        constants (at 8 Hz, SIH) turned into a time constant and a stationary sigma."""
        n, g = self._n_gps, self._gm
        sim_dt = 1.0 / 8.0
        out = []
        for k, (markov, step, scale) in enumerate(((0.76, 0.02 * 0.8, 1.0),
                                                   (0.76, 0.02 * 0.8, 1.0),
                                                   (0.76, 0.02 * 0.8, 1.5))):
            tau = -sim_dt / math.log(markov)
            sigma = step * scale / math.sqrt(1.0 - markov * markov)
            a = math.exp(-self.gps_period / tau)
            g[k] = a * g[k] + sigma * math.sqrt(1.0 - a * a) * n.normal()
            out.append(g[k])
        vs = 0.4 * 0.05 / math.sqrt(1.0 - 0.54 * 0.54)    # white at 10 Hz (0.16 s tau)
        vel = (v[0] + vs * n.normal(), v[1] + vs * n.normal(), v[2] + 1.2 * vs * n.normal())
        return out[0], out[1], out[2], vel

    # --------------------------------------------------------------------- estimator

    def update(self, t: float, dt: float, p_true: Vec3, v_true: Vec3, q_true: Quat,
               w_true: Vec3, accel_ned: Vec3, g: float) -> None:
        """Advance sensors and estimate to time ``t`` (s); truth in the world frame."""
        out = self.out
        noisy = self.gps_noise
        # IMU
        if noisy:
            n = self._n_imu
            self.gyro = (w_true[0] + 0.003 * n.normal(), w_true[1] + 0.003 * n.normal(),
                         w_true[2] + 0.003 * n.normal())
        else:
            self.gyro = w_true
        qw, qx, qy, qz = q_true
        # specific force in the body frame
        self.accel_frd = quat_rotate_inverse(q_true,
                                             (accel_ned[0], accel_ned[1], accel_ned[2] - g))
        # attitude estimate
        out.w = self.gyro
        if noisy:
            a = math.exp(-dt / 5.0)
            b = math.radians(0.1) * math.sqrt(1.0 - a * a)
            n = self._n_att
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
        f = self.fix
        meas: Vec3 | None = None        # this step's new 3D fix in the local frame
        gate = GPS_P_GATE_SD * GPS_P_NOISE_M
        if new_fix and f is not None and f.fix_type >= 3:
            mx, my = project(f.lat_deg, f.lon_deg, self.origin[0], self.origin[1])
            # the height is the barometer's: a GPS altitude glitch does not reach it
            meas = (mx, my, -(f.alt_m - self.origin[2]) - f.glitch[2])
            gate = GPS_P_GATE_SD * max(GPS_P_NOISE_M, f.eph_m)
        fused = False
        # EKF2: horizontal fusion timed out (or no estimate at all): the next fix resets
        reset = meas is not None and self.origin_time_s < t and (
            t - self._last_fused >= RESET_TIMEOUT_S or not out.xy_valid)
        if meas is not None:
            self._last_fix = t
        meas_gate = None if reset else meas
        if not noisy:
            bx, by = self._gbias
            px, py, pz = p_true[0] - ox + bx, p_true[1] - oy + by, p_true[2] - oz
            if meas_gate is not None:
                ix, iy = meas_gate[0] - px, meas_gate[1] - py
                if ix * ix + iy * iy <= gate * gate:
                    fused = True
                    if abs(ix) > 1e-3 or abs(iy) > 1e-3:   # only ever after a glitch
                        self._gbias = [bx + 0.04 * ix, by + 0.04 * iy]
                        px, py = px + 0.04 * ix, py + 0.04 * iy
            vx, vy, vz = v_true
        else:
            # predict with the true velocity change (the IMU) plus accel noise
            px, py, pz = self._p_int
            vx, vy, vz = out.v
            lv = self._last_v_true
            s = 0.05 * dt
            n = self._n_est
            vx += v_true[0] - lv[0] + s * n.normal()
            vy += v_true[1] - lv[1] + s * n.normal()
            vz += v_true[2] - lv[2] + s * n.normal()
            px += vx * dt
            py += vy * dt
            pz += vz * dt
            if meas is not None and f is not None:
                mx, my, mz = meas
                k1, k2, k3 = 0.04, 0.008, 0.05   # position, velocity-from-position, velocity
                ix, iy, iz = mx - px, my - py, mz - pz
                if not reset and ix * ix + iy * iy <= gate * gate:
                    fused = True
                    px, py = px + k1 * ix, py + k1 * iy
                    gv = f.vel_ned
                    vx += k2 * ix + k3 * (gv[0] - vx)
                    vy += k2 * iy + k3 * (gv[1] - vy)
                elif not reset:
                    self.rejected_fixes += 1
                pz += k1 * iz                    # height: barometer-like, always fused
                vz += k2 * iz + k3 * (f.vel_ned[2] - vz)
        if fused:
            self._last_fused = t
        elif reset and meas is not None:
            if noisy:
                px, py = meas[0], meas[1]
            else:
                self._gbias = [meas[0] - (p_true[0] - ox), meas[1] - (p_true[1] - oy)]
                px, py = meas[0], meas[1]
            self._last_fused = t
            self.gps_resets += 1
            self.last_reset_t = t
            out.reset_counter += 1
        elif meas is not None and not noisy:
            self.rejected_fixes += 1
        self._p_int = (px, py, pz)
        sx, sy, sz = self._shift
        out.p = (px + sx, py + sy, pz + sz)
        out.v = (vx, vy, vz)
        self._last_v_true = v_true
        aided = t - self._last_fix <= NOAID_TIMEOUT_S
        if out.xy_valid and not aided:
            self.invalid_since = t
        out.xy_valid = out.v_xy_valid = out.global_valid = aided
        out.z_valid = True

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
            self._last_fused = self._last_fix = t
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
        return quat_rotate_inverse(q, EARTH_MAG_NED_GAUSS)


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
