"""Pure logic of the flight: VehicleState, failsafe rules, controller, setpoint checks.

Messages are real pymavlink messages: encoded by a codec with the vehicle's ids and
decoded by another, as on the wire.
"""

from __future__ import annotations

import math
import struct
from dataclasses import replace
from typing import Any

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from ibsmc_offboard.failsafe import Action, FailsafeConfig, Supervisor
from ibsmc_offboard.flightcontrol import (
    AttitudeSetpoint,
    Envelope,
    HoverThrustEstimator,
    IbsmcOffboardController,
    PositionSetpoint,
    check_attitude_setpoint,
    check_position_setpoint,
    tilt_of_quat,
)
from ibsmc_offboard.frames import euler_to_quat, quat_to_matrix, wrap_pi
from ibsmc_offboard.geodesy import geodetic_to_ned, origin_of, project, reproject
from ibsmc_offboard.mavlink.codec import MavCodec
from ibsmc_offboard.mavlink.px4 import PX4Mode, mode_name
from ibsmc_offboard.params import CONFIG_DIR, load_airframe, load_gains
from ibsmc_offboard.trajectory import DescentPlan, HoldReference
from ibsmc_offboard.vehicle import (
    HOME_ORIGIN_SOURCE,
    REBOOT_TOLERANCE_S,
    PositionSample,
    VehicleState,
)

OFFBOARD = int(PX4Mode.OFFBOARD)
POSCTL = int(PX4Mode.POSCTL)


class Vehicle:
    """Encodes messages as a PX4 autopilot (sysid, compid) would send them."""

    def __init__(self, sysid: int = 1, compid: int = 1) -> None:
        self.tx = MavCodec(sysid, compid)
        self.rx = MavCodec(255, 190)

    def msg(self, name: str, *args: Any) -> Any:
        m = getattr(self.tx.mav, f"{name}_encode")(*args)
        (out,) = self.rx.decode(self.tx.encode(m))
        return out

    def heartbeat(self, custom_mode: int = POSCTL, armed: bool = False, autopilot: int = 12,
                  mav_type: int = 2) -> Any:
        return self.msg("heartbeat", mav_type, autopilot, 17 + (128 if armed else 0),
                        custom_mode, 4 if armed else 3)

    def position(self, t_ms: int, p: tuple[float, float, float] = (0.0, 0.0, 0.0),
                 v: tuple[float, float, float] = (0.0, 0.0, 0.0)) -> Any:
        return self.msg("local_position_ned", t_ms, *p, *v)


def pinned_state(now: float = 0.0) -> tuple[VehicleState, Vehicle]:
    s, veh = VehicleState(), Vehicle()
    assert s.update(veh.heartbeat(), now) is s.heartbeat is not None
    return s, veh


# ---------------------------------------------------------------- VehicleState


def test_pins_the_first_px4_autopilot_and_ignores_others() -> None:
    s = VehicleState()
    veh, other, gcs = Vehicle(1, 1), Vehicle(2, 1), Vehicle(255, 190)
    assert s.update(veh.position(100), 0.0) is None          # nothing before a heartbeat
    assert s.update(gcs.heartbeat(autopilot=8, mav_type=6), 0.0) is None
    assert s.update(Vehicle(1, 100).heartbeat(), 0.0) is None   # camera-like component
    assert s.update(veh.heartbeat(autopilot=3), 0.0) is None    # not PX4 (ArduPilot)
    assert s.update(veh.heartbeat(), 0.1) is s.heartbeat is not None
    assert (s.system_id, s.component_id) == (1, 1)
    assert s.update(other.heartbeat(), 0.2) is None
    assert s.update(other.position(200, (5.0, 5.0, 5.0)), 0.2) is None
    assert s.update(veh.position(200, (1.0, 2.0, -3.0)), 0.3) is s.position is not None
    assert s.position is not None and s.position.p_ned == (1.0, 2.0, -3.0)
    assert s.stats.foreign >= 3


def test_non_finite_samples_are_rejected_and_late_ones_not_kept() -> None:
    """A position stamped before the one held is returned (the flight's guard judges its
    order, Tracker.admit) but not kept: ``position`` stays the newest."""
    s, veh = pinned_state()
    s.update(veh.position(1000, (1.0, 1.0, -1.0)), 1.0)
    assert s.update(veh.position(1020, (math.nan, 1.0, -1.0)), 1.02) is None
    assert s.update(veh.position(1040, (1.0, 1.0, -1.0), (math.inf, 0, 0)), 1.04) is None
    assert s.stats.non_finite == 2
    late = s.update(veh.position(990, (9.0, 9.0, 9.0)), 1.05)
    assert isinstance(late, PositionSample) and late.time_s == 0.99
    assert late.p_ned == (9.0, 9.0, 9.0) and late is not s.position
    assert s.stats.behind == 1 and s.stats.out_of_order == 0
    assert s.position is not None and s.position.time_s == 1.0
    assert s.update(veh.msg("attitude_quaternion", 1000, math.nan, 0, 0, 0, 0, 0, 0,
                            [0, 0, 0, 0]), 1.0) is None
    assert s.attitude is None


def test_vehicle_time_and_arrival_time_are_both_kept() -> None:
    s, veh = pinned_state()
    s.update(veh.position(123456, (1.0, 2.0, 3.0), (0.1, 0.2, 0.3)), 50.0)
    pos = s.position
    assert pos is not None
    assert pos.time_s == pytest.approx(123.456) and pos.time_boot_ms == 123456
    assert pos.arrival_s == 50.0
    assert s.age_s("position", 50.25) == pytest.approx(0.25)
    assert s.age_s("attitude", 50.25) == math.inf


def test_attitude_from_quaternion_and_euler() -> None:
    s, veh = pinned_state()
    q = euler_to_quat(0.1, -0.2, 2.5)
    assert s.update(veh.msg("attitude_quaternion", 10, *[2 * c for c in q], 0.01, 0.02, 0.03,
                            [0, 0, 0, 0]), 1.0) is None     # |q| = 2: not an attitude
    s.update(veh.msg("attitude_quaternion", 10, *[1.001 * c for c in q], 0.01, 0.02, 0.03,
                     [0, 0, 0, 0]), 1.0)
    att = s.attitude
    assert att is not None
    assert (att.roll_rad, att.pitch_rad, att.yaw_rad) == pytest.approx((0.1, -0.2, 2.5))
    assert math.sqrt(sum(c * c for c in att.q_ned_frd)) == pytest.approx(1.0)
    s.update(veh.msg("attitude", 20, 0.3, 0.0, -1.0, 0, 0, 0), 1.1)
    assert s.attitude is not None and s.attitude.q_ned_frd == pytest.approx(
        euler_to_quat(0.3, 0.0, -1.0))


def test_odometry_body_velocity_is_rotated_into_ned() -> None:
    s, veh = pinned_state()
    q = euler_to_quat(0.0, 0.0, math.pi / 2)      # facing east
    nan9 = [math.nan] * 21
    m = veh.msg("odometry", 5_000_000, 1, 12, 1.0, 2.0, -3.0, list(q), 1.0, 0.0, 0.0,
                0, 0, 0, nan9, nan9, 7, 1, 100)
    assert s.update(m, 1.0) is s.odometry is not None
    odo = s.odometry
    assert odo is not None
    assert odo.v_ned == pytest.approx((0.0, 1.0, 0.0), abs=1e-9)   # forward = east
    assert odo.reset_counter == 7 and odo.time_s == pytest.approx(5.0)


def test_origin_prefers_gps_global_origin_over_home() -> None:
    s, veh = pinned_state()
    home = veh.msg("home_position", 249682000, 1211900000, 100000, 0, 0, 0, [1, 0, 0, 0],
                   0, 0, 0)
    s.update(home, 1.0)
    assert s.origin is not None and s.origin.source == HOME_ORIGIN_SOURCE
    s.update(veh.msg("gps_global_origin", 249683055, 1211903333, 120500), 1.1)
    assert s.origin is not None and s.origin.source == "GPS_GLOBAL_ORIGIN"
    assert s.origin.lat_deg == pytest.approx(24.9683055)
    assert s.origin.alt_m == pytest.approx(120.5)


def test_home_is_moved_back_to_the_origin_by_its_own_local_position() -> None:
    """HOME_POSITION is where home is (it moves at arming and with DO_SET_HOME); its x, y,
    z are that point in the local frame, so the origin is home moved back by them: a
    home 25 m from the origin gives the origin back to within millimetres, never home."""
    lat0, lon0, alt0 = 24.9683019, 121.1903341, 30.39
    lat_h, lon_h = reproject(-20.0, 15.0, lat0, lon0)
    s, veh = pinned_state()
    s.update(veh.msg("home_position", round(lat_h * 1e7), round(lon_h * 1e7),
                     round((alt0 + 1.5) * 1e3), -20.0, 15.0, -1.5, [1, 0, 0, 0], 0, 0, 0),
             1.0)
    o = s.origin
    assert o is not None and o.source == HOME_ORIGIN_SOURCE
    n, e, d = geodetic_to_ned(o.lat_deg, o.lon_deg, o.alt_m, lat0, lon0, alt0)
    assert math.sqrt(n * n + e * e + d * d) < 0.02
    assert s.home is not None and s.home.lat_deg == pytest.approx(lat_h, abs=1e-7)
    # and a home with a non-finite local position is refused, not taken as the origin
    s2, veh2 = pinned_state()
    s2.update(veh2.msg("home_position", round(lat_h * 1e7), round(lon_h * 1e7), 31000,
                       float("nan"), 0.0, 0.0, [1, 0, 0, 0], 0, 0, 0), 1.0)
    assert s2.origin is None


@given(st.floats(-2000, 2000), st.floats(-2000, 2000), st.floats(-60.0, 60.0))
@settings(max_examples=200, deadline=None)
def test_origin_of_inverts_the_projection(n: float, e: float, lat0: float) -> None:
    lat, lon = reproject(n, e, lat0, 10.0)
    lat_b, lon_b, alt_b = origin_of(lat, lon, 50.0, n, e, -3.0)
    back = project(lat, lon, lat_b, lon_b)
    assert math.hypot(back[0] - n, back[1] - e) < 1e-3
    assert alt_b == pytest.approx(47.0)


def test_param_value_integers_are_decoded_bytewise() -> None:
    s, veh = pinned_state()
    as_float = struct.unpack("<f", struct.pack("<i", 3))[0]
    s.update(veh.msg("param_value", b"COM_OBL_RC_ACT", as_float, 6, 100, 1), 1.0)
    s.update(veh.msg("param_value", b"MPC_THR_HOVER", 0.42, 9, 100, 2), 1.0)
    assert s.params["COM_OBL_RC_ACT"].value == 3.0
    assert s.params["MPC_THR_HOVER"].value == pytest.approx(0.42)


def test_estimate_problem_names_what_is_missing() -> None:
    s, veh = pinned_state(0.0)
    assert "position" in (s.estimate_problem(0.0, 0.5) or "")
    s.update(veh.position(100), 0.0)
    assert "attitude" in (s.estimate_problem(0.0, 0.5) or "")
    s.update(veh.msg("attitude", 100, 0, 0, 0, 0, 0, 0), 0.0)
    assert "origin" in (s.estimate_problem(0.0, 0.5) or "")
    s.update(veh.msg("gps_global_origin", 249683055, 1211903333, 120500), 0.0)
    assert s.estimate_problem(0.1, 0.5) is None
    assert "old" in (s.estimate_problem(1.0, 0.5) or "")


def test_chunked_statustext_is_reassembled() -> None:
    s, veh = pinned_state()
    text = "Arming denied: Resolve system health failures first"       # 51 characters
    s.update(veh.msg("statustext", 2, text[:50].encode(), 7, 0), 1.0)
    assert not s.statustexts
    s.update(veh.msg("statustext", 2, text[50:].encode(), 7, 1), 1.0)
    assert s.statustexts[-1].text == text


def test_statustext_reasons_since_a_time() -> None:
    s, veh = pinned_state()
    s.update(veh.msg("statustext", 6, b"old news"), 1.0)
    s.update(veh.msg("statustext", 3, b"Arming denied: No offboard signal"), 2.0)
    assert s.recent_statustext(1.5) == "Arming denied: No offboard signal"


# ---------------------------------------------------------------- failsafe rules


def flying_state(now: float, mode: int = OFFBOARD, p: tuple[float, float, float] = (0, 0, -5),
                 armed: bool = True) -> VehicleState:
    s, veh = pinned_state(now)
    s.update(veh.heartbeat(mode, armed), now)
    s.update(veh.position(int(now * 1000) + 1, p), now)
    return s


def supervisor(**kw: Any) -> Supervisor:
    """A supervisor as the flight builds it (PX4's mode names in its reasons)."""
    sup = Supervisor(FailsafeConfig(**kw), mode_name=mode_name)
    sup.expect_mode(OFFBOARD)
    sup.in_flight = True
    return sup


def test_healthy_flight_needs_no_decision() -> None:
    assert supervisor(geofence_radius_m=50, height_max_m=10).check(flying_state(1.0), 1.1) \
        is None


@pytest.mark.parametrize("action", [Action.HOLD, Action.LAND])
def test_stale_telemetry_stops_and_hands_over(action: Action) -> None:
    sup = supervisor(telemetry_timeout_s=0.5, stale_action=action)
    s = flying_state(1.0)
    assert sup.check(s, 1.4) is None
    d = sup.check(s, 1.6)
    assert d is not None and d.action == action and d.cause == "stale" and d.exit_code == 3
    assert "0.60 s" in d.reason


def test_heartbeat_loss_is_judged_in_wall_and_vehicle_time() -> None:
    """A vehicle clock slower than the wall (a lockstep simulator on a busy host: 1 s of
    vehicle time in 3 s of wall) keeps its 1 Hz heartbeat fresh; heartbeats that stop
    while the samples go on are stale once 2.5 s of both clocks have passed."""
    sup = supervisor(telemetry_timeout_s=0.75)
    s, veh = pinned_state(0.0)
    s.update(veh.position(10_000), 0.0)
    s.update(veh.heartbeat(OFFBOARD, True), 0.0)
    for k in range(1, 61):                        # 1.2 s of vehicle time over 3.6 s wall
        s.update(veh.position(10_000 + 20 * k), 0.06 * k)
        assert sup.check(s, 0.06 * k) is None
    s.update(veh.heartbeat(OFFBOARD, True), 3.6)
    for k in range(61, 240):                      # the heartbeats stop; samples go on
        s.update(veh.position(10_000 + 20 * k), 0.06 * k)
        d = sup.check(s, 0.06 * k)
        vt_age, wall_age = 0.02 * (k - 60), 0.06 * (k - 60)
        if d is not None:
            break
        assert not (vt_age > 2.5 and wall_age > 2.5)
    assert d is not None and d.cause == "stale" and "no heartbeat" in d.reason
    assert 2.5 < vt_age <= 2.6 and wall_age > 2.5


@pytest.mark.parametrize("limit", [2.5, 5.0])
def test_the_heartbeat_timeout_is_the_users(limit: float) -> None:
    """--heartbeat-timeout (default PX4's HEARTBEAT_TIMEOUT_US, 2.5 s; a lossy radio: up to
    COM_OBC_LOSS_T, 5 s): two heartbeats lost in a row (3 s) stop only the default."""
    sup = supervisor(telemetry_timeout_s=0.75, heartbeat_timeout_s=limit)
    s, veh = pinned_state(0.0)
    s.update(veh.heartbeat(OFFBOARD, True), 0.0)
    for k in range(1, 151):                       # 3 s of samples, no heartbeat
        s.update(veh.position(20 * k), 0.02 * k)
        d = sup.check(s, 0.02 * k)
        if d is not None:
            break
    if limit == 2.5:
        assert d is not None and "no heartbeat" in d.reason and 2.5 < 0.02 * k <= 2.6
    else:
        assert d is None


def test_position_loss_needs_an_attitude_that_kept_coming() -> None:
    """The position stopping while the attitude flows is an estimate lost (GPS); the
    attitude arriving first after a gap in the whole link is not (the gap rule's)."""
    def att(veh: Vehicle, t_ms: int) -> Any:
        return veh.msg("attitude_quaternion", t_ms, 1.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0,
                       (0.0, 0.0, 0.0, 0.0))

    s = flying_state(1.0)                         # position at 1.001 s
    veh = Vehicle()
    for k in range(0, 30):                        # attitude flows on for 1.5 s
        s.update(att(veh, 1000 + 50 * k), 1.0)
    d = supervisor(telemetry_timeout_s=0.75).check(s, 1.0)
    assert d is not None and "position estimate lost" in d.reason
    gap = flying_state(1.0)
    gap.update(att(veh, 1000), 1.0)
    gap.update(att(veh, 2500), 1.0)               # the first attitude after a 1.5 s gap
    assert supervisor(telemetry_timeout_s=0.75).check(gap, 1.0) is None
    gap.update(att(veh, 2550), 1.0)               # and the next one
    assert supervisor(telemetry_timeout_s=0.75).check(gap, 1.0) is None


def test_leaving_offboard_is_a_takeover_never_re_engaged() -> None:
    sup = supervisor()
    d = sup.check(flying_state(1.0, mode=POSCTL), 1.0)
    assert d is not None and d.action == Action.STOP and d.exit_code == 5
    assert "POSCTL" in d.reason and "not re-engaging" in d.reason
    # final: nothing else is decided after it, even back in OFFBOARD
    assert sup.check(flying_state(2.0, mode=OFFBOARD), 2.0) is None
    assert sup.decision is d


def test_disarmed_in_flight_stops() -> None:
    d = supervisor().check(flying_state(1.0, armed=False), 1.0)
    assert d is not None and d.action == Action.STOP and d.cause == "disarmed"


@pytest.mark.parametrize("p, what", [((40.0, 31.0, -5.0), "geofence"),
                                     ((1.0, 1.0, -12.5), "height")])
def test_geofence_and_height_breach_land(p: tuple[float, float, float], what: str) -> None:
    d = supervisor(geofence_radius_m=50, height_max_m=10).check(flying_state(1.0, p=p), 1.0)
    assert d is not None and d.action == Action.LAND and d.cause == "geofence"
    assert what in d.reason


def test_low_battery_lands() -> None:
    s, veh = pinned_state(1.0)
    s.update(veh.heartbeat(OFFBOARD, True), 1.0)
    s.update(veh.position(1001), 1.0)
    s.update(veh.msg("sys_status", 0, 0, 0, 100, 11100, 500, 15, 0, 0, 0, 0, 0, 0), 1.0)
    d = supervisor(battery_min_pct=20).check(s, 1.0)
    assert d is not None and d.action == Action.LAND and d.cause == "battery"


def test_losing_the_reference_holds() -> None:
    sup = supervisor(tracking_error_max_m=5.0)
    assert sup.check_tracking(4.9) is None
    d = sup.check_tracking(5.1)
    assert d is not None and d.action == Action.HOLD and d.cause == "tracking"
    assert supervisor().check_tracking(math.nan) is not None      # NaN is not "small"
    grounded = supervisor()
    grounded.in_flight = False
    assert grounded.check_tracking(50.0) is None


def test_ctrl_c_lands_first_then_holds() -> None:
    sup = supervisor()
    d1 = sup.interrupt()
    assert d1.action == Action.CONTROLLED_LAND and d1.exit_code == 130
    # during the controlled landing a takeover still ends it at once
    s = flying_state(1.0, mode=POSCTL)
    d = sup.check(s, 1.0)
    assert d is not None and d.action == Action.STOP
    sup2 = supervisor()
    sup2.interrupt()
    assert sup2.check(flying_state(1.0), 1.0) is None     # geofence etc. not re-checked
    d2 = sup2.interrupt()
    assert d2.action == Action.HOLD and d2.exit_code == 130


def test_ctrl_c_before_takeoff_just_stops() -> None:
    sup = Supervisor(FailsafeConfig())
    assert sup.interrupt().action == Action.STOP


# ---------------------------------------------------------------- setpoint checks


ENV = Envelope(tilt_max_rad=math.radians(30), thrust_min_norm=0.12, thrust_max_norm=0.9,
               geofence_radius_m=50, height_max_m=10)


def asp(q: tuple[float, float, float, float] = (1.0, 0.0, 0.0, 0.0), thrust: float = 0.5,
        idle: bool = False) -> AttitudeSetpoint:
    z3 = (0.0, 0.0, 0.0)
    return AttitudeSetpoint(q, thrust, 0.0, 0.0, 0.0, 5.0, z3, False, z3, z3, 0.5, idle)


@pytest.mark.parametrize("sp, why", [
    (asp(q=(math.nan, 0, 0, 0)), "non-finite attitude"),
    (asp(thrust=math.inf), "non-finite thrust"),
    (asp(q=(0.9, 0.0, 0.0, 0.0)), "not unit"),
    (asp(thrust=0.95), "outside"),
    (asp(thrust=0.05), "outside"),
    (asp(q=euler_to_quat(math.radians(40), 0, 0)), "tilt"),
])
def test_attitude_setpoints_out_of_the_envelope_are_refused(sp: AttitudeSetpoint,
                                                            why: str) -> None:
    assert why in (check_attitude_setpoint(sp, ENV) or "")


def test_ground_idle_may_go_below_thrust_min() -> None:
    assert check_attitude_setpoint(asp(thrust=0.0, idle=True), ENV) is None
    assert check_attitude_setpoint(asp(thrust=0.5), ENV) is None


@pytest.mark.parametrize("p, v, why", [
    ((math.nan, 0, -5), (0, 0, 0), "non-finite"),
    ((60, 0, -5), (0, 0, 0), "fence"),
    ((0, 0, -11), (0, 0, 0), "height"),
    ((0, 0, -5), (20, 0, 0), "speed"),
])
def test_position_setpoints_out_of_the_envelope_are_refused(p: Any, v: Any, why: str) -> None:
    sp = PositionSetpoint(p, v, (0.0, 0.0, 0.0), 0.0)
    assert why in (check_position_setpoint(sp, ENV) or "")


# ---------------------------------------------------------------- controller

AIRFRAME = load_airframe(CONFIG_DIR / "airframe_x.yaml")
GAINS_PAPER = load_gains(CONFIG_DIR / "gains_paper.yaml")


def controller(env: Envelope = ENV, hover: float = 0.5) -> IbsmcOffboardController:
    return IbsmcOffboardController(GAINS_PAPER.translational, AIRFRAME, env, hover)


def test_at_rest_on_the_reference_it_commands_hover() -> None:
    c = controller()
    ref = HoldReference(0.0, (1.0, 2.0, -5.0), yaw=0.7)
    sp = c.update(ref, (1.0, 2.0, -5.0), (0.0, 0.0, 0.0),
                  quat_to_matrix(euler_to_quat(0, 0, 0.7)), 0.0, 0.02, integrate=True,
                  airborne=True)
    assert sp.thrust_norm == pytest.approx(0.5)
    assert tilt_of_quat(sp.q_ned_frd) == pytest.approx(0.0, abs=1e-9)
    assert sp.yaw_rad == pytest.approx(0.7)
    assert check_attitude_setpoint(sp, ENV) is None


def test_a_yaw_running_away_is_countered_not_chased() -> None:
    """A body yaw rate more than twice MPC_YAWRAUTO_MAX from the reference's, turning away
    from the reference's heading (a yaw torque the rotors cannot cancel), sets the yaw
    setpoint pi/2 ahead of the vehicle's heading against the spin (PX4 then asks its most
    yaw rate against it on every turn), the tilt and thrust unchanged; it lasts until the
    rate is within half the bound. Within the bound, turning fast toward the heading (PX4
    closing a heading error), or with a reference that itself turns that fast, the
    reference's heading is held."""
    from ibsmc_offboard.flightcontrol import YAW_COUNTER_LEAD_RAD, YAW_RUNAWAY_RAD_S
    from ibsmc_offboard.trajectory import Sample as RefSample

    heading = 2.0                       # the reference's 0.3 lies to the left (negative)
    R = quat_to_matrix(euler_to_quat(0.0, 0.0, heading))
    ref = HoldReference(0.0, (1.0, 0.0, -5.0), yaw=0.3)
    lead = YAW_COUNTER_LEAD_RAD

    def step(c: IbsmcOffboardController, r: float, reference: Any = ref) -> Any:
        return c.update(reference, (0.0, 0.0, -5.0), (0.0, 0.0, 0.0), R, 0.0, 0.02,
                        integrate=True, airborne=True, yaw_rate_rad_s=r)

    c = controller()
    held = step(c, 0.9 * YAW_RUNAWAY_RAD_S)
    assert held.yaw_rad == pytest.approx(0.3) and not held.yaw_countered
    toward = step(c, -4.0)              # turning left, toward the heading: obeying
    assert not toward.yaw_countered and toward.yaw_rad == pytest.approx(0.3)
    away = step(c, 4.0)                 # turning right, away from it: a runaway
    assert away.yaw_countered and away.yaw_rad == pytest.approx(wrap_pi(heading - lead))
    assert away.thrust_norm == pytest.approx(held.thrust_norm)
    assert tilt_of_quat(away.q_ned_frd) == pytest.approx(tilt_of_quat(held.q_ned_frd))
    slower = step(c, 0.6 * YAW_RUNAWAY_RAD_S)      # still above half the bound: countered
    assert slower.yaw_countered and slower.yaw_rad == pytest.approx(wrap_pi(heading - lead))
    assert not step(c, 0.4 * YAW_RUNAWAY_RAD_S).yaw_countered     # back: the heading
    left = step(controller(), -4.0, replace(ref, yaw=2.5))      # away to the left
    assert left.yaw_countered and left.yaw_rad == pytest.approx(wrap_pi(heading + lead))
    turning = RefSample(0.0, np.array(ref.p), np.zeros(3), np.zeros(3), 0.3, "track", 0,
                        yaw_rate=3.5)       # the reference turns as fast: not a runaway
    assert not step(controller(), 4.0, turning).yaw_countered


def test_north_error_pitches_nose_down() -> None:
    c = controller()
    sp = c.update(HoldReference(0.0, (1.0, 0.0, -5.0)), (0.0, 0.0, -5.0), (0.0, 0.0, 0.0),
                  np.eye(3), 0.0, 0.02, integrate=True, airborne=True)
    assert sp.pitch_rad < 0 and sp.a_cmd_ned[0] > 0


vec = st.floats(-50, 50, allow_nan=False)


@settings(max_examples=200, deadline=None)
@given(st.tuples(vec, vec, vec), st.tuples(vec, vec, vec), st.floats(-3.2, 3.2),
       st.floats(-0.6, 0.6), st.floats(-0.6, 0.6))
def test_every_output_passes_its_own_envelope_check(err: Any, vel: Any, yaw: float,
                                                    roll: float, pitch: float) -> None:
    """Whatever the error, the controller's setpoint is finite and inside the envelope."""
    c = controller()
    ref = HoldReference(0.0, (0.0, 0.0, -5.0), yaw=yaw)
    p = (err[0], err[1], -5.0 + err[2])
    R = quat_to_matrix(euler_to_quat(roll, pitch, yaw))
    for _ in range(3):
        sp = c.update(ref, p, vel, R, abs(roll), 0.02, integrate=True, airborne=True)
        assert check_attitude_setpoint(sp, ENV) is None


def test_anti_windup_stops_the_integral_on_saturated_axes() -> None:
    c = controller()
    ref = HoldReference(0.0, (30.0, 0.0, -5.0))      # far away north: tilt-limited
    chis = []
    for _ in range(200):
        sp = c.update(ref, (0.0, 0.0, -5.0), (0.0, 0.0, 0.0), np.eye(3), 0.0, 0.02,
                      integrate=True, airborne=True)
        assert sp.saturated
        chis.append(sp.chi[0])
    assert chis[-1] == pytest.approx(chis[0], abs=1e-9)   # frozen, not growing by 30 m/s


def test_integral_frozen_on_the_ground() -> None:
    c = controller()
    for _ in range(50):
        sp = c.update(HoldReference(0.0, (0.0, 0.0, -1.0)), (0.0, 0.0, 0.0), (0, 0, 0),
                      np.eye(3), 0.0, 0.02, integrate=False, airborne=False)
    assert sp.chi == (0.0, 0.0, 0.0)
    assert c.hover_thrust_norm == 0.5                     # nor a hover update


def test_hover_thrust_estimate_converges_and_stays_bounded() -> None:
    h_true, g, dt = 0.62, 9.81, 0.02
    est = HoverThrustEstimator.around(0.5, 0.12, 1.0)
    rng = np.random.default_rng(1)
    vd = 0.0
    for _ in range(2000):             # 40 s of steady flight with noisy velocity
        u = h_true * (1.0 + 0.02 * rng.standard_normal())
        a_down = g - g * u / h_true    # what thrust u really does
        vd += a_down * dt
        est.update(u, 0.05, vd + 0.03 * rng.standard_normal(), dt, g, 0.0, False, True)
    assert est.value == pytest.approx(h_true * math.cos(0.05), abs=0.02)
    est2 = HoverThrustEstimator.around(0.5, 0.12, 1.0)
    for i in range(2000):             # a nonsense measurement stream stays in bounds
        est2.update(1.0, 0.0, 0.0 if i % 2 else 5.0, dt, g, 0.0, False, True)
    assert 0.3 - 1e-9 <= est2.value <= 0.7 + 1e-9


def test_descent_plan_is_smooth_and_ends_below_the_ground() -> None:
    plan = DescentPlan(10.0, (1.0, 2.0, -3.0), 0.5, 0.0, speed_m_s=0.5, ramp_s=1.0,
                       overshoot_m=0.6, v0_down_m_s=0.2)
    s0 = plan.sample(10.0)
    assert s0.p == pytest.approx((1.0, 2.0, -3.0)) and s0.v[2] == pytest.approx(0.2)
    prev = s0
    for i in range(1, 2000):
        s = plan.sample(10.0 + i * 0.005)
        assert 0.0 <= s.v[2] <= 0.5 + 1e-9
        assert abs(s.p[2] - prev.p[2]) <= 0.5 * 0.005 + 1e-9     # no jump
        assert (s.p[0], s.p[1]) == (1.0, 2.0)
        prev = s
    assert prev.p[2] == pytest.approx(0.6)


# ---------------------------------------------------------------- reboots (E3)


def _quat(veh: Vehicle, t_ms: int) -> Any:
    return veh.msg("attitude_quaternion", t_ms, 1.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0,
                   [0, 0, 0, 0])


def _flying_state() -> tuple[VehicleState, Vehicle]:
    """A state holding a position, an attitude, odometry and an origin at about 60 s."""
    s, veh = pinned_state()
    assert s.update(veh.position(60_000, (1.0, 2.0, -3.0)), 10.0) is s.position is not None
    assert s.update(_quat(veh, 60_010), 10.01) is s.attitude is not None
    assert s.update(veh.msg("odometry", 60_005_000, 1, 1, 1.0, 2.0, -3.0, [1, 0, 0, 0], 0, 0,
                            0, 0, 0, 0, [math.nan] * 21, [math.nan] * 21, 3, 1, 0),
                    10.01) is s.odometry is not None
    assert s.update(veh.msg("gps_global_origin", 249680000, 1211900000, 30000, 0),
                    10.02) is s.gps_origin is not None
    return s, veh


def test_a_clock_back_by_more_than_the_tolerance_twice_is_a_reboot() -> None:
    s, veh = _flying_state()
    # the new boot's first sample: held back, not yet believed
    assert s.update(_quat(veh, 420), 11.0) is None
    assert s.stats.reboots == 0 and s.stats.out_of_order == 1
    assert s.attitude is not None and s.attitude.time_s == pytest.approx(60.01)
    # a second sample on the same new clock confirms it: the old boot is dropped
    assert s.update(veh.position(440, (0.0, 0.0, 0.0)), 11.02) is s.position is not None
    assert s.stats.reboots == 1 and s.stats.stale_dropped == 4
    ev = s.last_reboot
    assert ev is not None and ev.from_s == pytest.approx(60.01) and ev.to_s == pytest.approx(0.42)
    assert ev.source == "LOCAL_POSITION_NED" and ev.position is not None
    assert ev.position.p_ned == (1.0, 2.0, -3.0)           # the old boot's, for the log
    assert s.position is not None and s.position.time_s == pytest.approx(0.44)
    assert s.attitude is None and s.odometry is None and s.origin is None
    # the new boot goes on normally: its own small reorders are not kept (the flight's
    # guard refuses them), a far one is out of order
    assert s.update(_quat(veh, 450), 11.03) is s.attitude is not None
    late = s.update(veh.position(430, (0.0, 0.0, 0.0)), 11.04)
    assert late is not None and late is not s.position and s.stats.behind == 1
    assert s.position.time_s == pytest.approx(0.44)
    assert s.stats.reboots == 1 and s.stats.out_of_order == 1


@pytest.mark.parametrize("back_ms", [1, 500, int(REBOOT_TOLERANCE_S * 1000)])
def test_a_reorder_within_the_tolerance_is_not_a_reboot(back_ms: int) -> None:
    s, veh = _flying_state()            # newest sample: the attitude at 60.010 s
    for _ in range(3):
        late = s.update(veh.position(min(60_000, 60_010 - back_ms)), 11.0)
        assert late is not None and late is not s.position      # not kept
        assert s.update(_quat(veh, 60_010 - back_ms), 11.0) is None
    assert s.stats.reboots == 0 and s.last_reboot is None
    assert s.position is not None and s.position.time_s == pytest.approx(60.0)
    assert s.origin is not None


def test_one_bad_timestamp_is_not_a_reboot() -> None:
    """A single sample far back (a corrupt or forged frame) is refused; so are two that
    disagree with each other; the old clock going on clears the suspicion."""
    s, veh = _flying_state()
    assert s.update(veh.position(3_000), 11.0) is None
    assert s.update(_quat(veh, 60_030), 11.01) is s.attitude is not None
    assert s.update(veh.position(3_100), 11.02) is None     # not confirmed by the last one
    assert s.update(_quat(veh, 20_000), 11.03) is None      # 17 s apart: not one clock
    assert s.update(veh.position(60_050, (1.0, 2.0, -3.0)), 11.04) is s.position is not None
    assert s.stats.reboots == 0 and s.stats.out_of_order == 3
    assert s.origin is not None and s.attitude is not None


def test_a_reboot_stops_the_flight_and_overrides_any_decision() -> None:
    sup = Supervisor(FailsafeConfig())
    s, veh = pinned_state(0.0)
    sup.expect_mode(OFFBOARD)
    s.update(veh.position(41_250), 0.1)
    s.update(veh.heartbeat(POSCTL, armed=True), 0.1)
    taken = sup.check(s, 0.1)                     # the new boot's Hold looks like a takeover
    assert taken is not None and taken.cause == "takeover"
    d = sup.rebooted(41.25, 0.004, engaged=True)
    assert d.action == Action.STOP and d.cause == "reboot" and d.exit_code == 5
    assert d.reason == ("vehicle rebooted (time_boot went from 41.250 s to 0.004 s): "
                        "not re-engaging")
    assert sup.decision is d and sup.check(s, 0.2) is None
    assert sup.interrupt() is d                   # nothing to land: Ctrl-C changes nothing
    pre = Supervisor(FailsafeConfig()).rebooted(12.0, 0.5, engaged=False)
    assert "during the pre-flight handshake" in pre.reason and pre.exit_code == 5


def test_waypoints_are_passed_only_in_order_while_tracking() -> None:
    """P1 and P1_return at the same place: reaching P1 does not pass P1_return; a
    waypoint is passed only while tracking, with the reference flying to it, after the
    ones before it; rows of other phases (a takeover's, logged as failsafe) count for
    nothing."""
    from pathlib import Path

    from ibsmc_offboard.flight import Flight, FlightConfig
    from ibsmc_offboard.flight.tracker import WaypointBook

    # no link and no mission: the part tested touches neither
    f = Flight(FlightConfig(mission=Path("m.yaml")), link=None,  # type: ignore[arg-type]
               mission=None,  # type: ignore[arg-type]
               airframe=load_airframe(CONFIG_DIR / "airframe_x.yaml"),
               gains=load_gains(CONFIG_DIR / "gains_flight.yaml"))
    book = f.tracker.waypoints = WaypointBook(
        [("P1", 0.0, 0.0, -5.0), ("P2", 30.0, 0.0, -5.0), ("P1_return", 0.0, 0.0, -5.0)],
        [1.0, 1.0, 1.0])
    assert book.closest == [math.inf] * 3 and book.passed == [False] * 3

    def row(n: float, phase: str, index: int) -> dict[str, Any]:
        return {"time_s": 1.0, "phase": phase, "waypoint_index": index, "north_m": n,
                "east_m": 0.0, "down_m": -5.0, "north_d_m": n, "east_d_m": 0.0,
                "down_d_m": -5.0, "roll_rad": 0.0, "pitch_rad": 0.0,
                "thrust_sp_norm": 0.5, "thrust_sp_n": 5.0, "controller": "ibsmc"}

    f._commit(row(0.0, "track", 0))                 # at P1: P1 only
    assert book.passed == [True, False, False]
    f._commit(row(30.0, "failsafe", 1))             # at P2, but flown by PX4
    assert book.passed == [True, False, False]
    f._commit(row(0.0, "track", 1))                 # back at P1 on the way to P2: no
    assert book.passed == [True, False, False]
    f._commit(row(30.0, "track", 1))
    f._commit(row(0.0, "hold", 2))
    assert book.passed == [True, True, True]
    assert book.closest == [0.0, 0.0, 0.0]


# ------------------------------------ the flight's estimate apart from the telemetry


class _Wire:
    """A link that keeps what the flight sends (its heartbeat, TIMESYNC requests)."""

    backlog = 0
    datagram = True

    def __init__(self) -> None:
        self.sent: list[bytes] = []

    def send(self, data: bytes) -> None:
        self.sent.append(data)


def _flight_on_wire(mission: Any = None) -> tuple[Any, Vehicle]:
    from pathlib import Path

    from ibsmc_offboard.flight import Flight, FlightConfig

    f = Flight(FlightConfig(mission=Path("m.yaml")), link=_Wire(),  # type: ignore[arg-type]
               mission=mission, airframe=load_airframe(CONFIG_DIR / "airframe_x.yaml"),
               gains=load_gains(CONFIG_DIR / "gains_flight.yaml"))
    veh = Vehicle()
    assert f.state.update(veh.heartbeat(), 0.0) is f.state.heartbeat is not None
    return f, veh


def _position_in(f: Any, veh: Vehicle, t_ms: int, p: tuple[float, float, float],
                 arrival_s: float, *, kept: bool | None = None) -> PositionSample:
    """One LOCAL_POSITION_NED through the reader's path: VehicleState, then the flight
    (``kept``: whether the telemetry keeps it as its newest, checked if given)."""
    taken = f.state.update(veh.position(t_ms, p), arrival_s)
    assert isinstance(taken, PositionSample)
    if kept is not None:
        assert (taken is f.state.position) == kept
    f._on_position(taken, arrival_s)
    return taken


def test_a_refused_sample_never_becomes_the_estimate() -> None:
    """The flight's estimate keeps the last sample the guard admitted, and its age (what
    the failsafe rules read) runs on from that one's arrival; the telemetry keeps what
    the vehicle said, and the flight writes nothing into it (once it replaced
    ``state.position`` with its estimate, then retracted the refused sample from it)."""
    f, veh = _flight_on_wire()
    _position_in(f, veh, 10_000, (0.0, 0.0, -5.0), 1.00)
    _position_in(f, veh, 10_020, (0.0, 0.0, -5.0), 1.02)
    admitted = f.state.position
    assert f.estimate is admitted                            # no offset: the same sample
    _position_in(f, veh, 10_040, (40.0, 0.0, -20.0), 1.04)   # forged: the guard holds it
    assert f.guard.held == 1 and not hasattr(f.state, "retract_position")
    assert f.state.position is not None and f.state.position.p_ned == (40.0, 0.0, -20.0)
    assert f.estimate is admitted and f.view.position is admitted
    assert f.view.age_s("position", 1.78) == pytest.approx(0.76)
    # the flight's supervision judges the estimate: stale at 0.75 s
    f._watch = True
    f._supervise(1.77)
    assert f.supervisor.decision is None
    f._supervise(1.78)
    d = f.supervisor.decision
    assert d is not None and d.cause == "stale" and "0.76 s" in d.reason


def test_a_frame_forged_just_ahead_does_not_blank_the_genuine_samples_behind_it() -> None:
    """A forged LOCAL_POSITION_NED stamped 0.2 s ahead passes VehicleState's clock checks
    (within FORWARD_TOLERANCE_S) and is refused by the estimate guard (a 40 m jump): the
    genuine samples after it, stamped before it, are still taken and flown on: the
    telemetry returns them (behind the forged one, not kept) and the guard judges their
    order against the estimate. Once they were refused as out of order for 0.2 s of
    vehicle time, and a forger sending one such frame every 0.2 s starved the flight of
    its estimate; a late sample (reordered) is still refused, by the guard."""
    f, veh = _flight_on_wire()
    _position_in(f, veh, 10_000, (0.0, 0.0, -5.0), 1.00)
    _position_in(f, veh, 10_020, (0.0, 0.0, -5.0), 1.02)
    _position_in(f, veh, 10_220, (40.0, 0.0, -20.0), 1.03)   # forged, 0.2 s ahead
    assert f.guard.held == 1 and f.state.stats.ahead_held == 0
    for k in range(1, 6):                                    # genuine, 10.04 .. 10.12 s
        taken = _position_in(f, veh, 10_020 + 20 * k, (0.0, 0.0, -5.0), 1.02 + 0.02 * k)
        assert taken.time_s == pytest.approx(10.02 + 0.02 * k)
        assert f.estimate is taken
    assert f.state.stats.behind == 5 and f.state.position is not None
    assert f.state.position.time_s == pytest.approx(10.22)   # the newest the vehicle "said"
    assert f.state.stats.out_of_order == 0 and f.tracker.out_of_order == 0
    assert f.guard.held == 1
    late = _position_in(f, veh, 10_100, (0.0, 0.0, -5.0), 1.13, kept=False)  # reordered
    assert f.tracker.out_of_order == 1 and f.estimate is not late
    assert f.estimate is not None and f.estimate.time_s == pytest.approx(10.12)


def test_an_estimator_reset_is_re_based_in_the_estimate_not_in_the_telemetry() -> None:
    """A persisting step is a reset: the estimate is re-based into the flight's frame,
    VehicleState keeps PX4's own numbers; the plan folds the offset back into the
    estimate (PX4's frame before takeoff), and still leaves VehicleState alone."""
    from ibsmc_offboard.mission import MISSIONS_DIR, load_mission

    f, veh = _flight_on_wire(load_mission(MISSIONS_DIR / "hover.yaml"))
    _position_in(f, veh, 10_000, (0.0, 0.0, -0.5), 1.00)
    _position_in(f, veh, 10_020, (2.0, 0.0, -0.5), 1.02)      # a step: held
    assert f.estimate is not None and f.estimate.time_s == 10.0
    _position_in(f, veh, 10_040, (2.0, 0.0, -0.5), 1.04)      # it persists: a reset
    raw = f.state.position
    assert raw is not None and raw.p_ned == (2.0, 0.0, -0.5)
    assert f.estimate is not None and f.estimate.time_s == 10.04
    assert f.estimate.p_ned == pytest.approx((0.0, 0.0, -0.5))
    assert f.estimate.arrival_s == raw.arrival_s and f.guard.offset == (2.0, 0.0, 0.0)
    assert f.state.update(_quat(veh, 10_041), 1.041) is f.state.attitude is not None
    assert f.state.update(veh.msg("gps_global_origin", 249680000, 1211900000, 30000, 0),
                          1.042) is f.state.gps_origin is not None
    f.preflight.origin = f.state.origin
    f.preflight.make_plan()
    assert f.state.position is raw
    assert f.estimate is not None and f.estimate.p_ned == pytest.approx((2.0, 0.0, -0.5))
    assert f.guard.offset == (0.0, 0.0, 0.0) and f.tracker.idle_p == f.estimate.p_ned
