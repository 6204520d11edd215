"""The mock's core in process (no sockets): inner loops, link model, commander, flying.

Vehicle time only; each flight runs at a few tens of times real time on one core.
"""

from __future__ import annotations

import math
import struct
from pathlib import Path

import numpy as np
import pytest

from ibsmc_offboard.model import mix, thrust_and_torque
from ibsmc_offboard.params import load_airframe as load_client_airframe
from sitl_mock.airframe import load_airframe
from sitl_mock.config import DEFAULT_AIRFRAME, LinkSpec, SimConfig, parse_link_spec
from sitl_mock.control import Allocator, AttitudeControl, RateControl
from sitl_mock.linkmodel import LinkModel
from sitl_mock.params import INT32, ParamStore, default_params
from sitl_mock.px4_defs import MavResult, PX4Mode
from sitl_mock.vehicle import Vehicle, yaw_of
from sitl_mock.world import NoiseStreams

NAN = float("nan")
#: the mock's airframe, read by the mock; the client's reading of the same file is only for
#: comparing the mock's numbers with the client's model
AIRFRAME = load_airframe(DEFAULT_AIRFRAME)
CLIENT_AIRFRAME = load_client_airframe(DEFAULT_AIRFRAME)


def make(**kw: object) -> Vehicle:
    cfg = SimConfig(**kw)  # type: ignore[arg-type]
    return Vehicle(cfg, AIRFRAME, NoiseStreams(cfg.seed))


def run(v: Vehicle, seconds: float, watch: list[tuple[float, ...]] | None = None) -> None:
    for _ in range(int(round(seconds / v.dt))):
        v.step()
        if watch is not None and v.steps % 10 == 0:
            s = v.world.state
            watch.append((v.t, *s.p.tolist(), *v.sensors.out.p))


def texts(v: Vehicle) -> list[str]:
    return [t for _, _, t in v.commander.statustexts]


def airborne(v: Vehicle, alt: float = 2.5) -> None:
    """Boot, arm in Hold, take off with NAV_TAKEOFF and settle in Hold."""
    run(v, 3.5)
    assert v.commander.arm(v.t).result == MavResult.ACCEPTED
    assert v.commander.command(22, [NAN] * 7, v.t, 190).result == MavResult.ACCEPTED
    run(v, 12.0)
    assert v.commander.nav_state == PX4Mode.AUTO_LOITER
    assert not v.landed


# ------------------------------------------------------------------ inner loops


def test_allocator_is_px4s_normalised_quad_x() -> None:
    alloc = Allocator(AIRFRAME)
    # PX4 quad X: 0 front right CCW, 1 rear left CCW, 2 front left CW, 3 rear right CW;
    # normalised columns roll, pitch (+-1/sqrt 2), yaw (+-1), thrust z (-1)
    s = math.sqrt(0.5)
    expected = ((-s, s, 1.0, -1.0), (s, -s, 1.0, -1.0), (s, s, -1.0, -1.0),
                (-s, -s, -1.0, -1.0))
    for row, exp in zip(alloc.mix, expected, strict=True):
        assert row == pytest.approx(exp, abs=1e-9)
    d, kt, om = AIRFRAME.arm_length_m, AIRFRAME.thrust_coeff_n_s2, AIRFRAME.rotor_speed_max_rad_s
    f_max = kt * om * om
    assert alloc.torque_scale_n_m[0] == pytest.approx(2 * d * f_max)   # 2 d F_max for X
    assert alloc.max_thrust_n == pytest.approx(AIRFRAME.max_thrust_n)


def test_allocation_is_linear_in_thrust_and_torque() -> None:
    alloc = Allocator(AIRFRAME)
    u = alloc.allocate((0.0, 0.0, 0.0), AIRFRAME.hover_thrust_norm)
    thrust, torque = thrust_and_torque(CLIENT_AIRFRAME, alloc.rotor_speeds(u))
    assert thrust == pytest.approx(AIRFRAME.weight_n)                 # thrust_norm * max
    assert torque == pytest.approx(np.zeros(3), abs=1e-12)
    tau = (0.05, -0.03, 0.02)
    u = alloc.allocate(tau, 0.5)
    omega = np.array(alloc.rotor_speeds(u))
    thrust, torque = mix(CLIENT_AIRFRAME, omega ** 2, "ned")
    assert thrust == pytest.approx(0.5 * AIRFRAME.max_thrust_n)
    assert torque == pytest.approx(np.array(tau) * np.array(alloc.torque_scale_n_m))
    assert alloc.unallocated == pytest.approx((0, 0, 0), abs=1e-12)


def test_allocation_saturates_within_limits_and_flags_it() -> None:
    alloc = Allocator(AIRFRAME)
    u = alloc.allocate((0.9, 0.0, 0.5), 0.95)
    assert all(0.0 <= x <= 1.0 for x in u)
    pos, _ = alloc.saturation_flags()
    assert pos[0]                          # roll torque could not be delivered in full


def test_attitude_controller_is_px4s_p_law() -> None:
    att = AttitudeControl()
    assert att.update((1.0, 0.0, 0.0, 0.0), (1.0, 0.0, 0.0, 0.0)) == pytest.approx((0, 0, 0))
    e = 0.02
    q_roll = (math.cos(e / 2), math.sin(e / 2), 0.0, 0.0)
    r = att.update((1.0, 0.0, 0.0, 0.0), q_roll)
    assert r[0] == pytest.approx(6.5 * e, rel=1e-3) and abs(r[1]) < 1e-9
    q_yaw = (math.cos(e / 2), 0.0, 0.0, math.sin(e / 2))
    r = att.update((1.0, 0.0, 0.0, 0.0), q_yaw)
    assert r[2] == pytest.approx(2.8 * e, rel=1e-2)   # MC_YAW_P after the yaw weighting
    big = (math.cos(1.0), math.sin(1.0), 0.0, 0.0)
    assert att.update((1.0, 0.0, 0.0, 0.0), big)[0] == pytest.approx(math.radians(220))


def test_rate_controller_freezes_its_integral_when_landed() -> None:
    rc = RateControl()
    for _ in range(100):
        rc.update((0.0, 0.0, 0.0), (1.0, 0.0, 0.0), 0.004, landed=True)
    assert rc.integral == [0.0, 0.0, 0.0]
    for _ in range(100):
        tau = rc.update((0.0, 0.0, 0.0), (1.0, 0.0, 0.0), 0.004, landed=False)
    i_factor = 1.0 - (1.0 / math.radians(400.0)) ** 2           # PX4's I-term factor
    assert rc.integral[0] == pytest.approx(0.2 * 1.0 * 0.4 * i_factor, rel=1e-6)
    # the torque uses the integral before this step's update (PX4's order)
    assert tau[0] == pytest.approx(0.15 + rc.integral[0] - 0.2 * 0.004 * i_factor, rel=1e-6)


# ------------------------------------------------------------------- link model


def test_link_model_latency_jitter_order_and_loss() -> None:
    rng = np.random.default_rng(3)
    lm = LinkModel(LinkSpec(latency_s=0.05, jitter_s=0.02), rng)
    for k in range(100):
        lm.submit(k * 0.01, bytes([k]))
    assert lm.due(0.0499) == []
    got = lm.due(10.0)
    assert [b[0] for b in got] == list(range(100))   # order kept despite the jitter
    lossy = LinkModel(LinkSpec(loss=0.2), rng)
    for _ in range(5000):
        lossy.submit(0.0, b"x")
    assert 850 <= lossy.lost <= 1150                  # 20 % +- 4.5 sigma


def test_link_model_bandwidth_is_a_57600_baud_radio() -> None:
    lm = LinkModel(LinkSpec(baud=57600, buffer_s=1.0), np.random.default_rng(0))
    frame = bytes(100)
    for _ in range(200):                              # 20 kB offered at once
        lm.submit(0.0, frame)
    assert lm.overflow > 0
    delivered = len(lm.due(1.0)) * 100
    assert delivered == pytest.approx(5760, abs=100)  # 57600 / 10 bytes per second
    assert parse_link_spec("latency=20ms,jitter=5,loss=1%,baud=57600") == LinkSpec(
        0.02, 0.005, 0.01, 57600, 1.0)


def test_streams_are_slowed_to_fit_a_radio_as_px4_does() -> None:
    from sitl_mock.streams import ONBOARD_RATES, StreamState, frame_size

    fast = StreamState(ONBOARD_RATES)
    radio = StreamState(ONBOARD_RATES, datarate=2880.0)     # 57600 baud / 20
    assert fast.rate_mult == 1.0 and 0.05 < radio.rate_mult < 0.2
    sent: dict[str, int] = {}
    for k in range(11000):                                  # 11 s at 1 kHz
        for name in radio.due(k * 0.001):
            if k >= 1000:                                   # after the first burst
                sent[name] = sent.get(name, 0) + 1
    load = sum(n * frame_size(name) for name, n in sent.items()) / 10.0
    assert load <= 2880.0 * 1.02
    assert sent["HEARTBEAT"] == 10                           # constant rate, not scaled
    assert sent["ATTITUDE"] == pytest.approx(100 * radio.rate_mult * 10, abs=2)


def test_int32_params_are_sent_bytewise() -> None:
    from ibsmc_offboard.mavlink.px4 import float_to_param_value

    store = ParamStore(default_params(7, 0.5))
    assert store.get("MAV_SYS_ID") == 7 and store.param("MAV_SYS_ID").ptype == INT32
    wire = float_to_param_value(store.get("COM_OBL_RC_ACT") + 4, INT32)
    assert struct.pack("<f", wire) == struct.pack("<i", 4)
    assert store.names() == sorted(store.names())


# ------------------------------------------------------------------- commander


def test_arming_refusals_name_the_reason() -> None:
    v = make(gps_noise=False)
    c = v.commander
    run(v, 0.2)
    assert c.arm(v.t).result == MavResult.TEMPORARILY_REJECTED
    assert texts(v)[-2:] == ["No valid attitude estimate",
                             "Arming denied: Resolve system health failures first"]
    run(v, 0.5)            # attitude valid, no GPS yet: Hold needs a position
    assert c.arm(v.t).result == MavResult.TEMPORARILY_REJECTED
    assert texts(v)[-2] == "Navigation error: No valid position estimate"
    assert c.request_mode(PX4Mode.OFFBOARD, v.t)        # allowed while disarmed
    assert c.arm(v.t).result == MavResult.TEMPORARILY_REJECTED
    assert texts(v)[-2] == "No offboard signal"
    run(v, 3.0)
    assert c.request_mode(PX4Mode.AUTO_RTL, v.t)
    assert c.arm(v.t).result == MavResult.TEMPORARILY_REJECTED
    assert texts(v)[-2] == "Mode not suitable for arming"
    assert c.request_mode(PX4Mode.POSCTL, v.t)
    assert c.arm(v.t).result == MavResult.TEMPORARILY_REJECTED
    assert texts(v)[-2] == "No manual control input"
    v.manual_control(v.t, 0.0, 0.0, 0.5, 0.0)           # a joystick appears
    assert c.arm(v.t).result == MavResult.ACCEPTED
    assert c.disarm(v.t).result == MavResult.ACCEPTED
    assert c.request_mode(PX4Mode.AUTO_LOITER, v.t)
    assert c.arm(v.t).result == MavResult.ACCEPTED and c.armed
    assert c.command(400, [1.0, 0, 0, 0, 0, 0, 0], v.t, 190).result == MavResult.ACCEPTED
    assert c.command(400, [2.0, 0, 0, 0, 0, 0, 0], v.t, 190).result == MavResult.UNSUPPORTED
    assert c.command(31000, [0.0] * 7, v.t, 190).result == MavResult.UNSUPPORTED


def test_auto_disarm_when_it_never_takes_off() -> None:
    v = make(gps_noise=False)
    run(v, 3.0)
    c = v.commander
    assert c.arm(v.t).result == MavResult.ACCEPTED
    t_arm = v.t
    while c.armed and v.t < t_arm + 20:
        run(v, 0.01)
    # COM_SPOOLUP_TIME 1 s + COM_DISARM_PRFLT 10 s, checked at 10 Hz
    assert v.t - t_arm == pytest.approx(11.0, abs=0.12)


def test_mode_changes_while_armed_follow_px4() -> None:
    v = make(gps_noise=False)
    airborne(v)
    c = v.commander
    assert not c.request_mode(PX4Mode.OFFBOARD, v.t, src_comp=190)   # no signal
    assert texts(v)[-1] == "Switching to Offboard is currently not available"
    assert not c.request_mode(PX4Mode.POSCTL, v.t)                   # no manual control
    assert c.request_mode(PX4Mode.AUTO_LAND, v.t, force=True)
    run(v, 12.0)
    assert not c.armed and v.landed
    assert c.nav_state == PX4Mode.AUTO_LOITER     # Land prevents arming: back to Hold


# --------------------------------------------------------------------- flying


def test_takeoff_hover_and_land_within_03_m() -> None:
    """PX4's own offboard tests hold 0.3 m; truth and estimate agree without noise."""
    v = make(gps_noise=False)
    run(v, 3.5)
    c = v.commander
    assert c.arm(v.t).result == MavResult.ACCEPTED
    assert c.command(22, [NAN] * 7, v.t, 190).result == MavResult.ACCEPTED
    watch: list[tuple[float, ...]] = []
    run(v, 12.0, watch)
    assert c.nav_state == PX4Mode.AUTO_LOITER       # takeoff done -> Hold
    assert max(-w[3] for w in watch) < 2.5 + 0.3    # no overshoot beyond 0.3 m
    hover: list[tuple[float, ...]] = []
    run(v, 10.0, hover)
    alts = [-h[3] for h in hover]
    assert all(abs(a - 2.5) < 0.3 for a in alts)    # MIS_TAKEOFF_ALT
    assert max(math.hypot(h[1], h[2]) for h in hover) < 0.3
    start = v.world.state.p.tolist()
    assert c.command(21, [NAN] * 7, v.t, 190).result == MavResult.ACCEPTED
    land: list[tuple[float, ...]] = []
    run(v, 4.0, land)
    vz = [(b[3] - a[3]) / (b[0] - a[0]) for a, b in zip(land[50:], land[51:150], strict=False)]
    assert np.mean(vz) == pytest.approx(0.7, abs=0.05)   # MPC_LAND_SPEED
    run(v, 8.0, land)
    assert max(h[3] for h in land) <= 0.0            # never below the ground
    end = v.world.state.p.tolist()
    assert math.hypot(end[0] - start[0], end[1] - start[1]) < 0.3
    assert not c.armed and v.landed                  # COM_DISARM_LAND after touchdown


def test_hover_with_gps_noise_holds_the_estimate() -> None:
    v = make(gps_noise=True, seed=5)
    airborne(v)
    hover: list[tuple[float, ...]] = []
    run(v, 20.0, hover)
    est_err = [math.dist(h[4:7], v.nav.hold_point or (0, 0, 0)) for h in hover]
    assert max(est_err) < 0.3                        # the controller holds its estimate
    truth_drift = [math.dist(h[1:4], hover[0][1:4]) for h in hover]
    assert 0.02 < max(truth_drift) < 2.0             # the truth wanders with the GPS error


def test_offboard_loss_falls_back_to_position_then_returns() -> None:
    v = make(gps_noise=False)
    airborne(v)
    c = v.commander
    hover_q = (1.0, 0.0, 0.0, 0.0)
    for _ in range(20):
        v.offboard_attitude(v.t, hover_q, 0.5, NAN)
        run(v, 0.05)
    assert c.request_mode(PX4Mode.OFFBOARD, v.t)
    for _ in range(40):
        v.offboard_attitude(v.t, hover_q, 0.5, NAN)
        run(v, 0.05)
    assert c.nav_state == PX4Mode.OFFBOARD
    t_last = v.t
    v.offboard_attitude(v.t, hover_q, 0.5, NAN)
    while c.nav_state == PX4Mode.OFFBOARD and v.t < t_last + 3:
        run(v, v.dt)
    assert c.nav_state == PX4Mode.POSCTL and c.failsafe_active
    assert 1.0 <= v.t - t_last <= 1.0 + 0.1 + 1e-6   # COM_OF_LOSS_T, 10 Hz checks
    assert "Failsafe activated" in texts(v)
    run(v, 5.0)
    assert abs(-v.world.state.p[2] - 2.5) < 1.0      # Position mode holds it up
    v.offboard_attitude(v.t, hover_q, 0.5, NAN)      # the stream comes back
    assert c.nav_state == PX4Mode.OFFBOARD and not c.failsafe_active


@pytest.mark.parametrize("act, mode", [
    (1, PX4Mode.ALTCTL), (2, PX4Mode.STABILIZED), (3, PX4Mode.AUTO_RTL),
    (4, PX4Mode.AUTO_LAND), (5, PX4Mode.AUTO_LOITER), (6, PX4Mode.TERMINATION),
    (7, None),
])
def test_offboard_loss_action_com_obl_rc_act(act: int, mode: PX4Mode | None) -> None:
    v = make(gps_noise=False, params={"COM_OBL_RC_ACT": act})
    airborne(v)
    c = v.commander
    v.offboard_attitude(v.t, (1.0, 0.0, 0.0, 0.0), 0.5, NAN)
    assert c.request_mode(PX4Mode.OFFBOARD, v.t)
    run(v, 1.3)
    if mode is None:
        assert not c.armed                                # 7: Disarm
    else:
        assert c.nav_state == mode and c.armed


def test_position_fallback_without_position_falls_through_to_altitude() -> None:
    v = make(gps_noise=False)
    airborne(v)
    c = v.commander
    v.offboard_attitude(v.t, (1.0, 0.0, 0.0, 0.0), 0.5, NAN)
    assert c.request_mode(PX4Mode.OFFBOARD, v.t)
    v.sensors.out.xy_valid = False                        # position estimate lost
    v.sensors.update = lambda *a, **k: None               # type: ignore[method-assign]
    run(v, 1.3)
    assert c.nav_state == PX4Mode.ALTCTL


def test_offboard_position_setpoint_is_flown_by_ppid() -> None:
    v = make(gps_noise=False)
    run(v, 3.5)
    c = v.commander
    target = (1.0, -1.0, -3.0)
    v.offboard_trajectory(v.t, target, (NAN,) * 3, (NAN,) * 3, 0.5, NAN)
    assert c.request_mode(PX4Mode.OFFBOARD, v.t)
    assert c.arm(v.t).result == MavResult.ACCEPTED
    for _ in range(300):                                  # 15 s at 20 Hz
        v.offboard_trajectory(v.t, target, (NAN,) * 3, (NAN,) * 3, 0.5, NAN)
        run(v, 0.05)
    assert math.dist(v.world.state.p.tolist(), target) < 0.1
    assert yaw_of(tuple(v.world.state.q.tolist())) == pytest.approx(0.5, abs=0.02)


def test_offboard_attitude_thrust_climbs_only_above_hover() -> None:
    v = make(gps_noise=False)
    run(v, 3.5)
    c = v.commander
    v.offboard_attitude(v.t, (1.0, 0.0, 0.0, 0.0), 0.3, NAN)
    assert c.request_mode(PX4Mode.OFFBOARD, v.t)
    assert c.arm(v.t).result == MavResult.ACCEPTED
    for _ in range(40):
        v.offboard_attitude(v.t, (1.0, 0.0, 0.0, 0.0), 0.3, NAN)
        run(v, 0.05)
    # below hover: stays down, but above PX4's low throttle (MPC_THR_MIN + 30 % of the
    # range to MPC_THR_HOVER): not landed (MulticopterLandDetector, ground contact)
    assert v.world.state.p[2] == 0.0 and not v.landed
    for _ in range(20):
        v.offboard_attitude(v.t, (1.0, 0.0, 0.0, 0.0), 0.6, NAN)
        run(v, 0.05)
    assert v.world.state.p[2] < -0.5 and v.world.state.v[2] < -0.5


def thrust_for(v: Vehicle, thrust: float, seconds: float) -> None:
    for _ in range(int(round(seconds / 0.05))):
        v.offboard_attitude(v.t, (1.0, 0.0, 0.0, 0.0), thrust, NAN)
        run(v, 0.05)


def test_land_detector_needs_low_throttle_and_auto_disarms_only_then() -> None:
    """PX4's MulticopterLandDetector: no ground contact, so no landed and no
    COM_DISARM_LAND auto-disarm (Commander.cpp), while the thrust is above MPC_THR_MIN +
    30 % of the range to MPC_THR_HOVER (_get_ground_contact_state): a vehicle held on the
    ground at high thrust (fallen, or too heavy to climb) is not landed (campaign draw 83,
    P-PID: the mock disarmed it "by landing" while its motors ran at full thrust). With
    ground contact but attitude setpoints (no climb-rate control) maybe-landed needs the
    thrust at MPC_MANTHR_MIN + 0.01 or less (_get_maybe_landed_state): pressing at
    MPC_THR_MIN is not landed. Below that it lands, and COM_DISARM_LAND later it is
    disarmed."""
    v = make(gps_noise=False, mass_scale=1.5)       # too heavy to lift at 0.6 thrust
    run(v, 3.5)
    c = v.commander
    v.offboard_attitude(v.t, (1.0, 0.0, 0.0, 0.0), 0.6, NAN)
    assert c.request_mode(PX4Mode.OFFBOARD, v.t)
    assert c.arm(v.t).result == MavResult.ACCEPTED
    thrust_for(v, 0.6, 6.0)                          # > COM_DISARM_LAND + LNDMC_TRIG_TIME
    assert v.world.state.p[2] == 0.0 and not v.landed and c.armed
    p = v.params.get
    low = p("MPC_THR_MIN") + 0.3 * (p("MPC_THR_HOVER") - p("MPC_THR_MIN"))
    thrust_for(v, low - 0.01, 3.0)                   # ground contact, not minimal thrust
    assert v.land_detector._contact.state and not v.landed and c.armed
    thrust_for(v, p("MPC_THR_MIN"), 3.0)             # pressing at MPC_THR_MIN: still not
    assert not v.landed and c.armed
    thrust_for(v, 0.09, 0.6)                         # MPC_MANTHR_MIN + 0.01: 2 of 3 stages
    assert not v.landed and c.armed
    thrust_for(v, 0.09, 0.5)                         # LNDMC_TRIG_TIME in all: landed
    assert v.landed and c.armed
    thrust_for(v, 0.09, 2.5)                         # then COM_DISARM_LAND
    assert not c.armed and "Disarmed by landing" in texts(v)


def test_land_detector_in_the_climb_rate_modes_lands_at_thr_min_plus_a_tenth() -> None:
    """In a climb-rate mode (offboard velocity setpoints here) maybe-landed's minimal
    thrust is MPC_THR_MIN + 10 % of the range to MPC_THR_HOVER; rotating (roll/pitch rate
    above LNDMC_ROT_MAX) is never landed."""
    from sitl_mock.land_detector import LandDetector

    params = {"MPC_THR_MIN": 0.12, "MPC_THR_HOVER": 0.5}
    ld = LandDetector()
    ld.reset(0.0, True)
    t = 0.0
    for thrust, climb, rate, want in ((0.6, True, 0.0, False),     # armed, high thrust
                                      (0.15, True, 0.0, True),     # <= 0.12 + 0.038: landed
                                      (0.6, True, 0.0, False),
                                      (0.15, False, 0.0, False),   # attitude: > 0.09
                                      (0.15, True, 1.0, False)):   # rotating
        for _ in range(60):                                        # 1.2 s at 50 Hz
            t += 0.02
            got = ld.update(t, on_ground=True, armed=True, thrust_sp=thrust,
                            param=params.__getitem__, climb_rate_control=climb,
                            tilt_rate_rad_s=rate)
        assert got is want, (thrust, climb, rate)


def test_return_to_launch_climbs_returns_and_lands_at_home() -> None:
    v = make(gps_noise=False, params={"RTL_RETURN_ALT": 6.0, "RTL_DESCEND_ALT": 4.0})
    airborne(v)
    c = v.commander
    lat, lon, alt = v.sensors.local_to_global((12.0, 5.0, -3.0))
    assert c.command(192, [-1, 1, 0, NAN, lat, lon, alt], v.t, 190).result == 0
    run(v, 12.0)
    assert math.dist(v.world.state.p.tolist(), (12.0, 5.0, -3.0)) < 0.3
    assert c.command(20, [NAN] * 7, v.t, 190).result == MavResult.ACCEPTED
    peak = 0.0
    for _ in range(60):
        run(v, 1.0)
        peak = max(peak, -v.world.state.p[2])
        if not c.armed:
            break
    assert peak == pytest.approx(6.0, abs=0.3)            # RTL_RETURN_ALT
    assert math.hypot(*v.world.state.p[:2].tolist()) < 0.3
    assert not c.armed and v.world.state.p[2] == 0.0


def test_steady_wind_is_rejected_in_hold() -> None:
    v = make(gps_noise=False, wind_ned_m_s=(4.0, -2.0, 0.0))
    airborne(v)
    run(v, 15.0)
    hover: list[tuple[float, ...]] = []
    run(v, 5.0, hover)
    hp = v.nav.hold_point
    assert hp is not None
    assert max(math.dist(h[1:4], hp) for h in hover) < 0.3


def test_battery_drains_with_thrust() -> None:
    v = make(gps_noise=False)
    run(v, 3.0)
    idle = v.battery.consumed_mah
    airborne(v)
    before = v.battery.consumed_mah
    run(v, 60.0)
    used = v.battery.consumed_mah - before
    assert idle < 1.0
    assert 20.0 < used < 200.0                  # a few amperes at hover for a minute
    assert 0.9 < v.battery.remaining < 1.0
    assert 3 * 3.5 < v.battery.voltage_v < 3 * 4.2


def test_paper_disturbances_start_with_offboard() -> None:
    v = make(gps_noise=False, paper_disturbances=True)
    airborne(v)
    assert v.world.paper_t0 is None
    v.offboard_attitude(v.t, (1.0, 0.0, 0.0, 0.0), 0.5, NAN)
    assert v.commander.request_mode(PX4Mode.OFFBOARD, v.t)
    assert v.world.paper_t0 == pytest.approx(v.t)
    f, tq = v.world._external(v.t + 1.0)
    assert f == pytest.approx((0.25, -0.25, -0.25), abs=0.06)   # d1, z-up mapped to NED
    f, tq = v.world._external(v.t + 6.0)
    assert f == pytest.approx((0, 0, 0)) and tq == pytest.approx((0.1, -0.1, -0.1), abs=0.06)


def test_reboot_fault_in_flight_drops_the_vehicle_and_boots_afresh(tmp_path: Path) -> None:
    """docs/reliability.md E3, the mock's side: a reset in the air (the ``reboot`` fault) stops the
    motors at once; the airframe falls under the plant's dynamics alone; after ``down``
    the autopilot boots as at power-up (disarmed, Hold, a new estimator and origin, its
    clock from 0), its parameters kept."""
    import asyncio

    from ibsmc_offboard.simflight import read_truth
    from sitl_mock.sim import Simulator

    truth_path = tmp_path / "truth.csv"
    cfg = SimConfig(speed=0, gps_noise=False, duration_s=30.0, truth_path=truth_path,
                    truth_rate_hz=100.0, faults=("t=arm+14:reboot=1.5s",),
                    params={"MPC_XY_P": 0.9})
    sim = Simulator(cfg)                       # no sockets: the run loop only
    v = sim.vehicle
    airborne(v)                                # armed at 3.5 s, hovering at 2.5 m
    assert v.powered and v.boots == 1
    sim.faults.watch(v.t)
    asyncio.run(sim.run())
    assert sim.truth is not None
    sim.truth.close()
    (rb,) = sim.reboots
    assert rb["cause"] == "fault" and rb["armed"] is True
    assert rb["t_down"] == pytest.approx(3.5 + 14.0, abs=0.06)
    assert rb["t_boot"] - rb["t_down"] == pytest.approx(1.5, abs=0.01)
    assert v.boots == 2 and v.powered and v.boot_t == rb["t_boot"]
    assert v.time_boot == pytest.approx(v.t - rb["t_boot"])
    assert sim.telemetry.time_boot_ms == int(v.time_boot * 1000)
    # the fall: hovering before; motors off at once, then free fall (less the rotors'
    # spin-down and drag) to the ground in under a second; on the ground after the boot
    tr = read_truth(truth_path)
    t, z, vd = tr["time_s"], tr["down_m"], tr["vd_m_s"]
    before = [z[i] for i in range(len(t)) if rb["t_down"] - 1.0 <= t[i] < rb["t_down"]]
    assert before and all(abs(x + 2.5) < 0.3 for x in before)
    i_fall = next(i for i in range(len(t)) if t[i] >= rb["t_down"] + 0.3)
    assert vd[i_fall] > 1.5                    # falling (free fall: 2.9 m/s by now)
    i_down = next(i for i in range(len(t)) if z[i] > -0.02)
    assert t[i_down] - rb["t_down"] < 1.0
    assert all(abs(z[i]) < 0.05 for i in range(len(t)) if t[i] >= rb["t_boot"])
    assert tr["armed"][i_fall] == 0
    c = v.commander
    assert not c.armed and c.nav_state == PX4Mode.AUTO_LOITER and not c.terminated
    assert v.landed and v.params.get("MPC_XY_P") == pytest.approx(0.9)  # stored params kept
    # a new estimator: aligned again, a new origin (set after the boot, where it now is)
    assert v.sensors.out.attitude_valid and v.sensors.origin is not None
    assert v.sensors.origin_time_s > rb["t_boot"]
    assert v.nav_events[-1][0] == rb["t_boot"] and v.nav_events[-1][1] == "AUTO.LOITER"
    st = sim.status()
    assert st["boots"] == 2 and st["boot_t"] == rb["t_boot"] and st["powered"]
    assert st["reboots"][0]["t_boot"] == rb["t_boot"]
    assert st["time_boot_s"] == pytest.approx(st["t"] - rb["t_boot"])


@pytest.mark.parametrize("scale, climbs", [(1.0, True), (1.2, False)])
def test_mass_scale_is_a_payload_the_autopilot_does_not_know(scale: float,
                                                             climbs: bool) -> None:
    """--mass-scale: the plant is heavier, MPC_THR_HOVER stays the airframe's; 55 % thrust
    lifts the nominal vehicle (hover 50 %) and not one 20 % heavier (hover 60 %)."""
    v = make(gps_noise=False, mass_scale=scale)
    assert v.world.weight_n == pytest.approx(AIRFRAME.weight_n * scale)
    assert v.params.get("MPC_THR_HOVER") == pytest.approx(AIRFRAME.hover_thrust_norm)
    run(v, 3.5)
    c = v.commander
    v.offboard_attitude(v.t, (1.0, 0.0, 0.0, 0.0), 0.55, NAN)
    assert c.request_mode(PX4Mode.OFFBOARD, v.t)
    assert c.arm(v.t).result == MavResult.ACCEPTED
    for _ in range(40):
        v.offboard_attitude(v.t, (1.0, 0.0, 0.0, 0.0), 0.55, NAN)
        run(v, 0.05)
    assert (v.world.state.p[2] < -0.2) == climbs


def test_mass_scale_out_of_range_is_refused() -> None:
    from ibsmc_offboard.errors import UsageError

    with pytest.raises(UsageError, match="--mass-scale"):
        SimConfig(mass_scale=1.6)


def test_world_steps_give_the_floats_of_the_plantstate_form_bit_for_bit() -> None:
    """The world stepped on plain floats against the World it replaced (arrays each step:
    bench/physics_reference.py, frozen): the same state, acceleration, contact flags and
    counters, step after step, through resting (skipped steps), take-off, flight with a
    steady wind, turbulence, a 1-cosine gust, a weak motor and the paper's disturbances,
    and touchdowns (the ground constraint)."""
    from bench.physics_reference import reference_world
    from sitl_mock.world import WindConfig, World

    hover = AIRFRAME.hover_rotor_speed_rad_s
    for kw in ({}, {"wind": WindConfig((3.0, -2.0, 0.0), 0.7)},
               {"paper_disturbances": True, "wind": WindConfig((1.0, 0.0, 0.0), 0.3)}):
        a = reference_world(CLIENT_AIRFRAME, 0.002, 5, **kw)
        b = World(AIRFRAME, 0.002, NoiseStreams(5), **kw)  # type: ignore[arg-type]
        rng = np.random.default_rng(3)
        airborne = 0
        for i in range(12000):
            t = i * 0.002
            if i == 100:
                for w in (a, b):
                    w.set_motor_efficiency(2, 0.8)
                    w.paper_t0 = t
            if i == 5000:
                for w in (a, b):
                    w.add_gust(t, 2.0, (2.0, 1.0, -0.5))
            scale = (0.0, 1.05, 0.9, 1.0)[(i // 1500) % 4]
            cmd = [0.0] * 4 if scale == 0.0 else (hover * scale
                                                  + rng.normal(0.0, 10.0, 4)).tolist()
            a.step(cmd, t)
            b.step(cmd, t)
            if i % 3 == 0 or i > 11990:
                for name in ("p", "v", "q", "w", "rotor"):
                    assert getattr(a.state, name).tolist() == getattr(b.state, name).tolist(), \
                        (i, name)
                assert (a.accel_ned, a.on_ground, a.resting, a.skipped_steps, a.resets) \
                    == (b.accel_ned, b.on_ground, b.resting, b.skipped_steps, b.resets), i
            airborne += not b.on_ground
        assert airborne > 1000 and b.skipped_steps > 0     # it flew, and it rested
