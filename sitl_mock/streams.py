"""Telemetry as PX4 streams it: message builders and per-link schedules in vehicle time.

Default rates (Hz) are PX4's ``Mavlink::configure_streams_to_default`` (mavlink_main.cpp): the
offboard link runs the "onboard" set, the GCS link the "normal" set. As in PX4 a stream
sends only when its data updated: GLOBAL_POSITION_INT and HOME_POSITION once valid,
GPS_RAW_INT per fix, GPS_GLOBAL_ORIGIN when the origin changes (polled at 1 Hz),
ATTITUDE_TARGET and POSITION_TARGET_LOCAL_NED when their setpoints were published.
``SET_MESSAGE_INTERVAL`` changes a link's rates; HEARTBEAT is constant at 1 Hz. On a
link with a baud rate (``--link-* baud=``) the rates are scaled down to fit half of it,
as PX4 does for a telemetry radio.
Every timestamp is vehicle time (``time_boot_ms``, ``time_usec``), so the streams keep
their rates in simulated time at any ``--speed``: the autopilot's clock
(:attr:`~sitl_mock.vehicle.Vehicle.time_boot`), back to 0 after a reboot; SYSTEM_TIME's
unix time runs on.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable
from typing import TYPE_CHECKING, Any

from ibsmc_offboard.mavlink.codec import mavlink2 as mav

from .geo import quat_to_euler
from .px4_defs import (
    MAV_AUTOPILOT_PX4,
    MAV_TYPE_QUADROTOR,
    MavLandedState,
    MavState,
    PX4Mode,
    reported_base_mode,
)
from .sensors import pressure_pa

if TYPE_CHECKING:
    from .vehicle import Vehicle

Msg = Any

ONBOARD_RATES: dict[str, float] = {
    "HEARTBEAT": 1.0, "SYS_STATUS": 5.0, "SYSTEM_TIME": 1.0, "ATTITUDE": 100.0,
    "ATTITUDE_QUATERNION": 50.0, "HIGHRES_IMU": 50.0, "GLOBAL_POSITION_INT": 50.0,
    "LOCAL_POSITION_NED": 30.0, "ODOMETRY": 30.0, "ALTITUDE": 10.0, "ATTITUDE_TARGET": 10.0,
    "POSITION_TARGET_LOCAL_NED": 10.0, "TIMESYNC": 10.0, "EXTENDED_SYS_STATE": 5.0,
    "ESTIMATOR_STATUS": 1.0, "HOME_POSITION": 0.5, "BATTERY_STATUS": 0.5,
    "GPS_RAW_INT": 50.0, "GPS_GLOBAL_ORIGIN": 1.0, "VFR_HUD": 10.0,
    "SERVO_OUTPUT_RAW": 10.0, "POSITION_TARGET_GLOBAL_INT": 10.0,
}
NORMAL_RATES: dict[str, float] = {
    "HEARTBEAT": 1.0, "SYS_STATUS": 1.0, "SYSTEM_TIME": 1.0, "ATTITUDE": 15.0,
    "ATTITUDE_QUATERNION": 10.0, "GLOBAL_POSITION_INT": 5.0, "LOCAL_POSITION_NED": 1.0,
    "ALTITUDE": 1.0, "ATTITUDE_TARGET": 2.0, "POSITION_TARGET_LOCAL_NED": 1.5,
    "EXTENDED_SYS_STATE": 1.0, "ESTIMATOR_STATUS": 0.5, "HOME_POSITION": 0.5,
    "BATTERY_STATUS": 0.5, "GPS_RAW_INT": 5.0, "GPS_GLOBAL_ORIGIN": 1.0, "VFR_HUD": 4.0,
    "SERVO_OUTPUT_RAW": 1.0, "POSITION_TARGET_GLOBAL_INT": 1.0,
}
#: Messages that can be streamed or requested; name -> MAVLink id.
STREAM_IDS: dict[str, int] = {name: getattr(mav, f"MAVLINK_MSG_ID_{name}")
                              for name in ONBOARD_RATES}
STREAM_NAMES: dict[int, str] = {v: k for k, v in STREAM_IDS.items()}
#: PX4 streams that exist (SET_MESSAGE_INTERVAL is accepted, as PX4 accepts it) but that a
#: multicopter in this simulation never has data for (PX4 sends nothing either: no
#: airspeed, RC, ESC telemetry, range finder, gimbal, ...). Their intervals are remembered.
SILENT_STREAMS: dict[int, str] = {
    getattr(mav, f"MAVLINK_MSG_ID_{name}"): name for name in (
        "NAV_CONTROLLER_OUTPUT", "WIND_COV", "RC_CHANNELS", "DISTANCE_SENSOR",
        "OPTICAL_FLOW_RAD", "VIBRATION", "SCALED_PRESSURE", "GPS2_RAW", "GPS_STATUS", "PING",
        "MOUNT_ORIENTATION", "OBSTACLE_DISTANCE", "DEBUG", "DEBUG_VECT", "NAMED_VALUE_FLOAT",
        "CAMERA_TRIGGER", "ADSB_VEHICLE", "CAMERA_IMAGE_CAPTURED", "UTM_GLOBAL_POSITION",
        "OPEN_DRONE_ID_ARM_STATUS", "COLLISION", "TRAJECTORY_REPRESENTATION_WAYPOINTS")
    if hasattr(mav, f"MAVLINK_MSG_ID_{name}")}

_S = mav
SENSORS_PRESENT = (
    _S.MAV_SYS_STATUS_SENSOR_3D_GYRO | _S.MAV_SYS_STATUS_SENSOR_3D_ACCEL
    | _S.MAV_SYS_STATUS_SENSOR_3D_MAG | _S.MAV_SYS_STATUS_SENSOR_ABSOLUTE_PRESSURE
    | _S.MAV_SYS_STATUS_SENSOR_GPS | _S.MAV_SYS_STATUS_SENSOR_ANGULAR_RATE_CONTROL
    | _S.MAV_SYS_STATUS_SENSOR_ATTITUDE_STABILIZATION | _S.MAV_SYS_STATUS_SENSOR_YAW_POSITION
    | _S.MAV_SYS_STATUS_SENSOR_Z_ALTITUDE_CONTROL | _S.MAV_SYS_STATUS_SENSOR_XY_POSITION_CONTROL
    | _S.MAV_SYS_STATUS_SENSOR_MOTOR_OUTPUTS | _S.MAV_SYS_STATUS_AHRS
    | _S.MAV_SYS_STATUS_SENSOR_BATTERY | _S.MAV_SYS_STATUS_PREARM_CHECK)
_EST_FLAGS_GOOD = (
    _S.ESTIMATOR_ATTITUDE | _S.ESTIMATOR_VELOCITY_HORIZ | _S.ESTIMATOR_VELOCITY_VERT
    | _S.ESTIMATOR_POS_HORIZ_REL | _S.ESTIMATOR_POS_HORIZ_ABS | _S.ESTIMATOR_POS_VERT_ABS
    | _S.ESTIMATOR_PRED_POS_HORIZ_REL | _S.ESTIMATOR_PRED_POS_HORIZ_ABS)
UINT16_MAX = 65535
INT16_MAX = 32767

#: flight_sw_version of v1.16.0 release: (major << 24) | (minor << 16) | (patch << 8) | 255
FLIGHT_SW_VERSION = (1 << 24) | (16 << 16) | (0 << 8) | 255
#: PX4's capabilities (Mavlink::send_autopilot_capabilities) minus what the mock does not
#: implement, so no client waits for replies that never come: FTP, and MISSION_FENCE and
#: MISSION_RALLY (the mock stores no geofence or rally points; sitl_mock.mission).
CAPABILITIES = (
    _S.MAV_PROTOCOL_CAPABILITY_MISSION_FLOAT | _S.MAV_PROTOCOL_CAPABILITY_PARAM_ENCODE_BYTEWISE
    | _S.MAV_PROTOCOL_CAPABILITY_MISSION_INT | _S.MAV_PROTOCOL_CAPABILITY_COMMAND_INT
    | _S.MAV_PROTOCOL_CAPABILITY_SET_ATTITUDE_TARGET
    | _S.MAV_PROTOCOL_CAPABILITY_SET_POSITION_TARGET_LOCAL_NED
    | _S.MAV_PROTOCOL_CAPABILITY_SET_POSITION_TARGET_GLOBAL_INT
    | _S.MAV_PROTOCOL_CAPABILITY_MAVLINK2)


def _ignore_mask(values: tuple[float, ...], first_bit: int, yaw: float, yawspeed: float
                 ) -> int:
    """POSITION_TARGET_TYPEMASK of a setpoint: a NaN field is an ignored one (bit
    ``first_bit`` + its index; yaw 1024, yaw rate 2048), as PX4's streams report it."""
    mask = 0
    for k, x in enumerate(values):
        if x != x:
            mask |= 1 << (first_bit + k)
    if yaw != yaw:
        mask |= 1024
    if yawspeed != yawspeed:
        mask |= 2048
    return mask


def _i32(x: float) -> int:
    return int(max(-2147483648, min(2147483647, round(x))))


def _i16(x: float) -> int:
    return int(max(-32768, min(32767, round(x))))


def frame_size(name: str) -> int:
    """Bytes of a MAVLink 2 frame of message ``name`` (full payload + 12 bytes framing)."""
    msg_id = STREAM_IDS[name]
    return int(mav.mavlink_map[msg_id].unpacker.size) + 12


class StreamState:
    """One link's schedule: interval per stream (s, None = off) and the next due time.

    ``datarate`` (bytes/s, 0 = unlimited) scales the intervals as PX4's
    ``Mavlink::update_rate_mult`` does: when the streams would need more than the link's
    data rate, every stream but HEARTBEAT is slowed by the same factor.
    """

    def __init__(self, rates: dict[str, float], t0: float = 0.0,
                 datarate: float = 0.0) -> None:
        self.defaults = dict(rates)
        self.interval: dict[str, float | None] = {}
        self.next: dict[str, float] = {}
        self.last_sent: dict[str, float] = {}     # data version sent (for "on update")
        self.silent: dict[str, float | None] = {}  # SILENT_STREAMS intervals asked for
        for name in ONBOARD_RATES:
            rate = rates.get(name, 0.0)
            self.interval[name] = 1.0 / rate if rate > 0 else None
            self.next[name] = t0
        self.next_any = t0
        self.datarate = datarate
        self.rate_mult = 1.0
        self._update_rate_mult()

    def _update_rate_mult(self) -> None:
        if self.datarate <= 0:
            self.rate_mult = 1.0
            return
        const = 0.0
        need = 0.0
        for name, iv in self.interval.items():
            if iv is None:
                continue
            if name == "HEARTBEAT":
                const += frame_size(name) / iv
            else:
                need += frame_size(name) / iv
        self.rate_mult = min(1.0, max(0.01, (self.datarate - const) / need)) if need else 1.0

    def set_interval(self, name: str, interval_us: float, t: float) -> None:
        """MAV_CMD_SET_MESSAGE_INTERVAL: < 0 stops, 0 restores the default, > 0 sets it."""
        if interval_us < 0:
            self.interval[name] = None
        elif interval_us == 0:
            rate = self.defaults.get(name, 0.0)
            self.interval[name] = 1.0 / rate if rate > 0 else None
        else:
            self.interval[name] = max(1e-4, interval_us * 1e-6)
        self.next[name] = t
        self.next_any = min(self.next_any, t)
        self._update_rate_mult()

    def interval_us(self, name: str) -> int:
        iv = self.interval.get(name, self.silent.get(name))
        return -1 if iv is None else int(round(iv * 1e6))

    def due(self, t: float) -> list[str]:
        if t + 1e-9 < self.next_any:
            return []
        out = []
        nxt = math.inf
        mult = self.rate_mult
        for name, iv in self.interval.items():
            if iv is None:
                continue
            if mult < 1.0 and name != "HEARTBEAT":
                iv = iv / mult
            n = self.next[name]
            if t + 1e-9 >= n:
                out.append(name)
                n += iv
                if n <= t:
                    n = t + iv
                self.next[name] = n
            if n < nxt:
                nxt = n
        self.next_any = nxt
        return out


class Telemetry:
    """Builds each message from the vehicle's state; ``None`` when there is nothing new."""

    def __init__(self, vehicle: Vehicle, mavlink: Any) -> None:
        self.v = vehicle
        self.m = mavlink        # a pymavlink MAVLink object (its *_encode constructors)
        self.unix_at_boot_us = int(time.time() * 1e6)   # at the mock's start (t = 0)
        self._builders: dict[str, Callable[[StreamState], Msg | None]] = {
            "HEARTBEAT": self.heartbeat, "SYS_STATUS": self.sys_status,
            "SYSTEM_TIME": self.system_time, "ATTITUDE": self.attitude,
            "ATTITUDE_QUATERNION": self.attitude_quaternion, "HIGHRES_IMU": self.highres_imu,
            "GLOBAL_POSITION_INT": self.global_position_int,
            "LOCAL_POSITION_NED": self.local_position_ned, "ODOMETRY": self.odometry,
            "ALTITUDE": self.altitude, "ATTITUDE_TARGET": self.attitude_target,
            "POSITION_TARGET_LOCAL_NED": self.position_target_local_ned,
            "TIMESYNC": self.timesync, "EXTENDED_SYS_STATE": self.extended_sys_state,
            "ESTIMATOR_STATUS": self.estimator_status, "HOME_POSITION": self.home_position,
            "BATTERY_STATUS": self.battery_status, "GPS_RAW_INT": self.gps_raw_int,
            "GPS_GLOBAL_ORIGIN": self.gps_global_origin, "VFR_HUD": self.vfr_hud,
            "SERVO_OUTPUT_RAW": self.servo_output_raw,
            "POSITION_TARGET_GLOBAL_INT": self.position_target_global_int,
        }
        self._cache_t = -1.0
        self._text_id = 0
        self._cache: dict[str, Msg | None] = {}

    def build(self, name: str, state: StreamState, *, forced: bool = False) -> Msg | None:
        """The message for stream ``name`` now (shared between links within one instant)."""
        t = self.v.t
        if not forced and name in ("ATTITUDE_TARGET", "POSITION_TARGET_LOCAL_NED",
                                   "POSITION_TARGET_GLOBAL_INT", "GPS_RAW_INT",
                                   "GPS_GLOBAL_ORIGIN"):
            return self._builders[name](state)
        if t != self._cache_t:
            self._cache_t = t
            self._cache = {}
        if name in self._cache:
            return self._cache[name]
        builder = self._builders[name]
        msg = builder(state) if not forced else self._forced(name, state)
        self._cache[name] = msg
        return msg

    def _forced(self, name: str, state: StreamState) -> Msg | None:
        """REQUEST_MESSAGE: send the current data even if it did not change."""
        if name == "GPS_GLOBAL_ORIGIN":
            return self._origin_msg()
        if name == "ATTITUDE_TARGET":
            return self._attitude_target_msg()
        if name == "POSITION_TARGET_LOCAL_NED":
            return self._position_target_msg()
        if name == "POSITION_TARGET_GLOBAL_INT":
            return self._position_target_global_msg()
        if name == "GPS_RAW_INT":
            return self._gps_msg()
        return self._builders[name](state)

    @property
    def time_boot_ms(self) -> int:
        return int(self.v.time_boot * 1000.0)

    @property
    def time_usec(self) -> int:
        return int(self.v.time_boot * 1e6)

    def reboot(self) -> None:
        """The autopilot booted again: nothing cached, STATUSTEXT ids from 0."""
        self._cache_t = -1.0
        self._cache = {}
        self._text_id = 0

    # ----------------------------------------------------------------- builders

    def heartbeat(self, _: StreamState | None = None) -> Msg:
        c = self.v.commander
        mode = c.nav_state
        body_rate = mode == PX4Mode.OFFBOARD and self.v.control == "rates" \
            and self.v.ob_sp is not None
        base = reported_base_mode(mode, c.armed, offboard_body_rate=body_rate)
        if mode == PX4Mode.TERMINATION:
            status = MavState.FLIGHT_TERMINATION
        elif c.armed:
            status = MavState.CRITICAL if c.failsafe_active else MavState.ACTIVE
        elif c.arming_failure(self.v.t) is None:      # pre_flight_checks_pass
            status = MavState.STANDBY
        else:
            status = MavState.UNINIT
        return self.m.heartbeat_encode(MAV_TYPE_QUADROTOR, MAV_AUTOPILOT_PX4, base,
                                       mode.custom_mode, int(status), 3)

    def sys_status(self, _: StreamState) -> Msg:
        v = self.v
        est = v.sensors.out
        health = SENSORS_PRESENT
        if not (est.global_valid and v.sensors.fix is not None and v.sensors.fix.fix_type >= 3):
            health &= ~mav.MAV_SYS_STATUS_SENSOR_GPS
        if not est.attitude_valid:
            health &= ~mav.MAV_SYS_STATUS_AHRS
        if v.commander.armed or v.commander.arming_failure(v.t) is not None:
            health &= ~mav.MAV_SYS_STATUS_PREARM_CHECK
        b = v.battery
        return self.m.sys_status_encode(SENSORS_PRESENT, SENSORS_PRESENT, health, 250,
                                        int(b.voltage_v * 1000), int(b.current_a * 100),
                                        int(b.remaining * 100), 0, 0, 0, 0, 0, 0)

    def system_time(self, _: StreamState) -> Msg:
        return self.m.system_time_encode(self.unix_at_boot_us + int(self.v.t * 1e6),
                                         self.time_boot_ms)

    def attitude(self, _: StreamState) -> Msg:
        est = self.v.sensors.out
        r, p, y = quat_to_euler(est.q)
        w = est.w
        return self.m.attitude_encode(self.time_boot_ms, r, p, y, w[0], w[1], w[2])

    def attitude_quaternion(self, _: StreamState) -> Msg:
        est = self.v.sensors.out
        q, w = est.q, est.w
        return self.m.attitude_quaternion_encode(self.time_boot_ms, q[0], q[1], q[2], q[3],
                                                 w[0], w[1], w[2], (0.0, 0.0, 0.0, 0.0))

    def highres_imu(self, _: StreamState) -> Msg:
        s = self.v.sensors
        a, g = s.accel_frd, s.gyro
        mag = s.magnetometer(s.out.q)
        alt = self.v.cfg.home[2] - self.v.world.x[2]
        return self.m.highres_imu_encode(self.time_usec, a[0], a[1], a[2], g[0], g[1], g[2],
                                         mag[0], mag[1], mag[2], pressure_pa(alt) / 100.0,
                                         0.0, float(alt), 25.0, 0x1BFF, 0)

    def global_position_int(self, _: StreamState) -> Msg | None:
        v = self.v
        est = v.sensors.out
        if not est.global_valid:
            return None
        lat, lon, alt = v.sensors.local_to_global(est.p)
        home = v.commander.home
        rel = alt - home.alt if home is not None else alt
        hdg = math.degrees(quat_to_euler(est.q)[2]) % 360.0
        return self.m.global_position_int_encode(
            self.time_boot_ms, _i32(lat * 1e7), _i32(lon * 1e7), _i32(alt * 1000.0),
            _i32(rel * 1000.0), _i16(est.v[0] * 100.0), _i16(est.v[1] * 100.0),
            _i16(est.v[2] * 100.0), int(round(hdg * 100.0)) % 36000)

    def local_position_ned(self, _: StreamState) -> Msg | None:
        est = self.v.sensors.out
        if not est.xy_valid and self.v.sensors.origin is not None:
            # PX4 sends it only while xy and v_xy are valid (LOCAL_POSITION_NED.hpp); the
            # mock keeps sending zeros before the first fix, as it always has
            return None
        p, v = est.p, est.v
        return self.m.local_position_ned_encode(self.time_boot_ms, p[0], p[1], p[2],
                                                v[0], v[1], v[2])

    def odometry(self, _: StreamState) -> Msg:
        est = self.v.sensors.out
        p, v, q, w = est.p, est.v, est.q, est.w
        fix = self.v.sensors.fix
        ph = (fix.eph_m if fix is not None else 10.0) ** 2 if self.v.cfg.gps_noise else 0.01
        pose_cov = [0.0] * 21
        pose_cov[0] = pose_cov[6] = ph
        pose_cov[11] = 2.0 * ph
        pose_cov[15] = pose_cov[18] = 1e-4
        pose_cov[20] = 1e-3
        vel_cov = [0.0] * 21
        vel_cov[0] = vel_cov[6] = vel_cov[11] = 0.01
        vel_cov[15] = vel_cov[18] = vel_cov[20] = float("nan")
        return self.m.odometry_encode(self.time_usec, mav.MAV_FRAME_LOCAL_NED,
                                      mav.MAV_FRAME_LOCAL_NED, p[0], p[1], p[2], q,
                                      v[0], v[1], v[2], w[0], w[1], w[2], pose_cov, vel_cov,
                                      est.reset_counter % 256, mav.MAV_ESTIMATOR_TYPE_AUTOPILOT,
                                      0)

    def altitude(self, _: StreamState) -> Msg:
        v = self.v
        est = v.sensors.out
        origin = v.sensors.origin
        ref_alt = origin[2] if origin is not None else v.cfg.home[2]
        z = est.p[2]
        home = v.commander.home
        rel = -(z - home.z) if home is not None else -z
        return self.m.altitude_encode(self.time_usec, ref_alt - z, ref_alt - z, -z, rel,
                                      float("nan"), float("nan"))

    def _attitude_target_msg(self) -> Msg:
        v = self.v
        q = v.att_q_sp
        r = v.rate_sp
        # stamped when the setpoint was taken, as PX4 does (MavlinkStreamAttitudeTarget::
        # send, src/modules/mavlink/streams/ATTITUDE_TARGET.hpp: time_boot_ms =
        # att_sp.timestamp / 1000), not when the stream sends it
        t_ms = int((v.att_sp_t - v.boot_t) * 1000) if v.att_sp_t >= v.boot_t else \
            self.time_boot_ms
        return self.m.attitude_target_encode(t_ms, 0, q, r[0], r[1], r[2], v.thrust_sp)

    def attitude_target(self, state: StreamState) -> Msg | None:
        v = self.v
        if v.att_sp_t < 0 or state.last_sent.get("ATTITUDE_TARGET") == v.att_sp_t:
            return None
        state.last_sent["ATTITUDE_TARGET"] = v.att_sp_t
        return self._attitude_target_msg()

    def _position_target_msg(self) -> Msg | None:
        pt = self.v.pos_target
        if pt is None:
            return None
        vals = (*pt.p, *pt.v, *pt.a)
        mask = _ignore_mask(vals, 0, pt.yaw, pt.yawspeed)
        return self.m.position_target_local_ned_encode(
            int((pt.t - self.v.boot_t) * 1000), mav.MAV_FRAME_LOCAL_NED, mask, *vals, pt.yaw,
            pt.yawspeed)

    def position_target_local_ned(self, state: StreamState) -> Msg | None:
        pt = self.v.pos_target
        if pt is None or state.last_sent.get("POSITION_TARGET_LOCAL_NED") == pt.t:
            return None
        state.last_sent["POSITION_TARGET_LOCAL_NED"] = pt.t
        return self._position_target_msg()

    def _position_target_global_msg(self) -> Msg | None:
        pt = self.v.pos_target
        s = self.v.sensors
        if pt is None or s.origin is None or pt.p[0] != pt.p[0] or pt.p[2] != pt.p[2]:
            return None
        lat, lon, alt = s.local_to_global(pt.p)
        mask = _ignore_mask((*pt.v, *pt.a), 3, pt.yaw, pt.yawspeed)
        return self.m.position_target_global_int_encode(
            int((pt.t - self.v.boot_t) * 1000), mav.MAV_FRAME_GLOBAL_INT, mask, _i32(lat * 1e7),
            _i32(lon * 1e7), alt, *pt.v, *pt.a, pt.yaw, pt.yawspeed)

    def position_target_global_int(self, state: StreamState) -> Msg | None:
        pt = self.v.pos_target
        if pt is None or state.last_sent.get("POSITION_TARGET_GLOBAL_INT") == pt.t:
            return None
        state.last_sent["POSITION_TARGET_GLOBAL_INT"] = pt.t
        return self._position_target_global_msg()

    def servo_output_raw(self, _: StreamState) -> Msg:
        """Motor outputs as PWM (PX4 PWM_MAIN: 1000 us off/disarmed, 2000 us full)."""
        armed = self.v.commander.armed
        pwm = [int(1000 + 1000 * u) if armed else 1000 for u in self.v.u]
        return self.m.servo_output_raw_encode(self.time_usec & 0xFFFFFFFF, 0, *pwm, 0, 0, 0, 0)

    def timesync(self, _: StreamState) -> Msg:
        return self.m.timesync_encode(0, int(self.v.time_boot * 1e9))

    def landed_state(self) -> int:
        v = self.v
        if v.landed:
            return MavLandedState.ON_GROUND
        mode = v.commander.nav_state
        if mode == PX4Mode.AUTO_TAKEOFF:
            return MavLandedState.TAKEOFF
        if v.nav.landing and mode in (PX4Mode.AUTO_LAND, PX4Mode.AUTO_RTL):
            return MavLandedState.LANDING
        return MavLandedState.IN_AIR

    def extended_sys_state(self, _: StreamState) -> Msg:
        return self.m.extended_sys_state_encode(0, int(self.landed_state()))

    def estimator_status(self, _: StreamState) -> Msg:
        est = self.v.sensors.out
        flags = _EST_FLAGS_GOOD if est.global_valid else (
            mav.ESTIMATOR_ATTITUDE | mav.ESTIMATOR_CONST_POS_MODE if est.attitude_valid else 0)
        fix = self.v.sensors.fix
        eph = fix.eph_m if fix is not None else 99.0
        epv = fix.epv_m if fix is not None else 99.0
        return self.m.estimator_status_encode(self.time_usec, flags, 0.05, 0.1, 0.1, 0.05,
                                              0.0, 0.0, eph, epv)

    def home_position(self, _: StreamState) -> Msg | None:
        h = self.v.commander.home
        if h is None:
            return None
        q = (math.cos(h.yaw / 2), 0.0, 0.0, math.sin(h.yaw / 2))
        return self.m.home_position_encode(_i32(h.lat * 1e7), _i32(h.lon * 1e7),
                                           _i32(h.alt * 1000.0), h.x, h.y, h.z, q,
                                           0.0, 0.0, 0.0, self.time_usec)

    def battery_status(self, _: StreamState) -> Msg:
        b = self.v.battery
        cell_mv = int(b.voltage_v / b.cells * 1000)
        volts = [cell_mv] * b.cells + [UINT16_MAX] * (10 - b.cells)
        return self.m.battery_status_encode(0, mav.MAV_BATTERY_FUNCTION_ALL,
                                            mav.MAV_BATTERY_TYPE_LIPO, INT16_MAX, volts,
                                            int(b.current_a * 100), int(b.consumed_mah),
                                            int(b.energy_j / 100.0), int(b.remaining * 100),
                                            0, mav.MAV_BATTERY_CHARGE_STATE_OK)

    def _gps_msg(self) -> Msg | None:
        f = self.v.sensors.fix
        if f is None:
            return None
        vn, ve = f.vel_ned[0], f.vel_ned[1]
        vel = math.hypot(vn, ve)
        cog = (math.degrees(math.atan2(ve, vn)) % 360.0) * 100 if vel > 0.1 else UINT16_MAX
        return self.m.gps_raw_int_encode(
            int((f.t - self.v.boot_t) * 1e6), f.fix_type, _i32(f.lat_deg * 1e7),
            _i32(f.lon_deg * 1e7), _i32(f.alt_m * 1000), int(min(UINT16_MAX, f.hdop * 100)),
            int(min(UINT16_MAX, f.vdop * 100)), int(min(UINT16_MAX, vel * 100)),
            int(cog) % 36000 if cog != UINT16_MAX else UINT16_MAX, f.satellites,
            _i32(f.alt_m * 1000), int(f.eph_m * 1000), int(f.epv_m * 1000), 100, 0, 0)

    def gps_raw_int(self, state: StreamState) -> Msg | None:
        s = self.v.sensors
        if s.fix is None or state.last_sent.get("GPS_RAW_INT") == s.fix_count:
            return None
        state.last_sent["GPS_RAW_INT"] = s.fix_count
        return self._gps_msg()

    def _origin_msg(self) -> Msg | None:
        o = self.v.sensors.origin
        if o is None:
            return None
        return self.m.gps_global_origin_encode(_i32(o[0] * 1e7), _i32(o[1] * 1e7),
                                               _i32(o[2] * 1000),
                                               int((self.v.sensors.origin_time_s
                                                    - self.v.boot_t) * 1e6))

    def gps_global_origin(self, state: StreamState) -> Msg | None:
        s = self.v.sensors
        if s.origin is None or state.last_sent.get("GPS_GLOBAL_ORIGIN") == s.origin_time_s:
            return None
        state.last_sent["GPS_GLOBAL_ORIGIN"] = s.origin_time_s
        return self._origin_msg()

    def vfr_hud(self, _: StreamState) -> Msg:
        v = self.v
        est = v.sensors.out
        gs = math.hypot(est.v[0], est.v[1])
        hdg = int(math.degrees(quat_to_euler(est.q)[2]) % 360.0)
        origin = v.sensors.origin
        ref_alt = origin[2] if origin is not None else v.cfg.home[2]
        thr = int(round(100 * v.thrust_sp)) if v.commander.armed else 0
        return self.m.vfr_hud_encode(gs, gs, hdg, thr, ref_alt - est.p[2], -est.v[2])

    # ------------------------------------------------------------------ on request

    def autopilot_version(self) -> Msg:
        sysid = self.v.cfg.system_id
        return self.m.autopilot_version_encode(
            CAPABILITIES, FLIGHT_SW_VERSION, FLIGHT_SW_VERSION, 0, 0, [0] * 8, [0] * 8, [0] * 8,
            0, 0, 0x4D4F434B00000000 + sysid, [0] * 18)   # uid: "MOCK" + system id

    def statustext(self, severity: int, text: str) -> list[Msg]:
        """STATUSTEXT, chunked in 50-byte pieces as PX4 does (``id`` counts texts)."""
        raw = text.encode("utf-8", "replace")[:250]
        chunks = [raw[i:i + 50] for i in range(0, max(1, len(raw)), 50)]
        text_id = self._text_id
        self._text_id = (self._text_id + 1) % 65536
        return [self.m.statustext_encode(severity, c, text_id, k) for k, c in enumerate(chunks)]
