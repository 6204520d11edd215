"""PX4's P-PID position cascade (ibsmc_offboard.control.ppid): PX4's arithmetic, limits."""

from __future__ import annotations

import math

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from ibsmc_offboard.control.ppid import (
    CONSTANTS_ONE_G,
    PX4PositionControl,
    PX4PosParams,
    PX4PosState,
    constrain_xy,
    limit_tilt,
    position_control,
    setpoint_valid,
    thrust_to_attitude,
)
from ibsmc_offboard.frames import quat_to_euler

NAN = float("nan")
G = CONSTANTS_ONE_G


def tilt_of(q: tuple[float, float, float, float]) -> float:
    w, x, y, _ = q
    return math.acos(max(-1.0, min(1.0, 1.0 - 2.0 * (x * x + y * y))))


def test_hover_is_an_equilibrium() -> None:
    params = PX4PosParams()
    out, state = position_control(params, PX4PosState(), 0.01, (1.0, 2.0, -5.0), (0, 0, 0),
                                  (1.0, 2.0, -5.0), (0, 0, 0), None, 0.3)
    assert out.valid
    assert out.a_ned == pytest.approx((0.0, 0.0, 0.0), abs=1e-12)
    assert out.thrust_norm == pytest.approx(params.thr_hover, abs=1e-12)
    roll, pitch, yaw = quat_to_euler(out.q_d)
    assert (roll, pitch, yaw) == pytest.approx((0.0, 0.0, 0.3), abs=1e-9)
    assert state.vel_int == pytest.approx((0.0, 0.0, 0.0), abs=1e-12)


def test_position_and_velocity_gains_are_px4_defaults() -> None:
    # 1 m behind the setpoint to the north, at rest: v_sp = MPC_XY_P, a = MPC_XY_VEL_P_ACC v_sp
    out, _ = position_control(PX4PosParams(), PX4PosState(), 0.01, (0, 0, 0), (0, 0, 0),
                              (1.0, 0, 0), None, None, 0.0)
    assert out.v_sp == pytest.approx((0.95, 0.0, 0.0))
    assert out.a_ned == pytest.approx((1.8 * 0.95, 0.0, 0.0))
    # body_z = normalize(-a_x, -a_y, g): accelerating north pitches the nose down
    _, pitch, _ = quat_to_euler(out.q_d)
    assert pitch == pytest.approx(-math.atan2(1.8 * 0.95, G), abs=1e-9)
    # collective (a_z Th / g - Th) / cos(tilt) with a_z = 0
    assert out.thrust_norm == pytest.approx(0.5 / math.cos(math.atan2(1.8 * 0.95, G)))
    # 1 m below the setpoint: v_sp_z = -MPC_Z_P, a_z = MPC_Z_VEL_P_ACC v_sp_z
    out, _ = position_control(PX4PosParams(), PX4PosState(), 0.01, (0, 0, 0), (0, 0, 0),
                              (0, 0, -1.0), None, None, 0.0)
    assert out.v_sp[2] == pytest.approx(-1.0)
    assert out.a_ned[2] == pytest.approx(-4.0)
    assert out.thrust_norm == pytest.approx(4.0 * 0.5 / G + 0.5)


def test_velocity_limits_and_priority() -> None:
    out, _ = position_control(PX4PosParams(), PX4PosState(), 0.01, (0, 0, 0), (0, 0, 0),
                              (1000.0, 1000.0, -1000.0), None, None)
    assert math.hypot(out.v_sp[0], out.v_sp[1]) == pytest.approx(12.0)   # MPC_XY_VEL_MAX
    assert out.v_sp[2] == pytest.approx(-3.0)                            # MPC_Z_VEL_MAX_UP
    out, _ = position_control(PX4PosParams(), PX4PosState(), 0.01, (0, 0, 0), (0, 0, 0),
                              (0, 0, 1000.0), None, None)
    assert out.v_sp[2] == pytest.approx(1.5)                             # MPC_Z_VEL_MAX_DN
    # constrainXY keeps the P part and trims the feed-forward
    assert constrain_xy((3.0, 0.0), (0.0, 4.0), 4.0) == pytest.approx(
        (3.0, math.sqrt(7.0)))
    assert constrain_xy((5.0, 0.0), (0.0, 4.0), 4.0) == pytest.approx((4.0, 0.0))


def test_tilt_and_thrust_limits() -> None:
    params = PX4PosParams(tilt_max_deg=30.0)
    out, _ = position_control(params, PX4PosState(), 0.01, (0, 0, 0), (0, 0, 0), None,
                              None, (50.0, -20.0, 0.0))
    assert tilt_of(out.q_d) == pytest.approx(math.radians(30.0), abs=1e-6)
    assert out.thrust_norm <= params.thr_max + 1e-12
    out, _ = position_control(params, PX4PosState(), 0.01, (0, 0, 0), (0, 0, 0), None, None,
                              (0.0, 0.0, 50.0))
    assert out.thrust_norm == pytest.approx(params.thr_min)             # never below MPC_THR_MIN
    assert out.saturated_z
    out, _ = position_control(params, PX4PosState(), 0.01, (0, 0, 0), (0, 0, 0), None, None,
                              (0.0, 0.0, -50.0))
    assert out.thrust_norm == pytest.approx(params.thr_max)
    assert limit_tilt((1.0, 0.0, 0.0), math.radians(45)) == pytest.approx(
        (math.sqrt(0.5), 0.0, math.sqrt(0.5)))


def test_nan_means_not_set() -> None:
    params = PX4PosParams()
    # acceleration only: it passes straight through the velocity PID
    out, state = position_control(params, PX4PosState(), 0.01, (0, 0, 0), (0.5, 0, 0), None,
                                  None, (1.0, -2.0, 0.5))
    assert out.a_ned == pytest.approx((1.0, -2.0, 0.5))
    assert state.vel_int == pytest.approx((0.0, 0.0, 0.0))
    # velocity feed-forward adds to the position P
    out, _ = position_control(params, PX4PosState(), 0.01, (0, 0, 0), (0, 0, 0),
                              (1.0, NAN, NAN), (0.5, 0.0, 0.0), (NAN, NAN, 0.0))
    assert not out.valid              # x without y: PX4 wants pairs
    out, _ = position_control(params, PX4PosState(), 0.01, (0, 0, 0), (0, 0, 0),
                              (1.0, 0.0, 0.0), (0.5, 0.0, 0.0), None)
    assert out.v_sp[0] == pytest.approx(0.95 + 0.5)
    assert setpoint_valid((NAN, NAN, -3), (0, 0, NAN), (NAN, NAN, NAN))
    assert not setpoint_valid((NAN, NAN, NAN), (0, 0, NAN), (NAN, NAN, NAN))
    assert not setpoint_valid((1, NAN, 0), (NAN, NAN, NAN), (NAN, NAN, NAN))


def test_vertical_anti_windup_at_the_thrust_limit() -> None:
    params = PX4PosParams()
    state = PX4PosState()
    for _ in range(500):   # 5 s far below a setpoint: the climb saturates at MPC_THR_MAX
        out, state = position_control(params, state, 0.01, (0, 0, 0), (0, 0, 0),
                                      (0, 0, -100.0), None, None)
    assert out.thrust_norm == pytest.approx(params.thr_max)
    assert abs(state.vel_int[2]) < 1e-9   # the error is zeroed while saturated upward


def test_integral_removes_a_steady_force() -> None:
    """A constant disturbance acceleration is rejected by the velocity integral."""
    params = PX4PosParams()
    ctl = PX4PositionControl(params)
    p, v = [0.0, 0.0, -5.0], [0.0, 0.0, 0.0]
    dt = 0.01
    for _ in range(4000):   # 40 s, a point mass pushed north at 0.5 m/s^2
        a_cmd, _, _ = ctl.update(dt, p, v, (0.0, 0.0, -5.0), None, None, 0.0)
        for k in range(3):
            acc = a_cmd[k] + (0.5 if k == 0 else 0.0)
            v[k] += acc * dt
            p[k] += v[k] * dt
    assert abs(p[0]) < 0.02 and abs(p[2] + 5.0) < 0.02
    assert ctl.state.vel_int[0] == pytest.approx(-0.5, abs=0.02)


def test_hover_thrust_change_keeps_the_thrust_continuous() -> None:
    """PX4's updateHoverThrust rescales I_z so that the thrust does not jump."""
    args = ((0.0, 0.0, 0.0), (0.0, 0.0, 0.3), (0.0, 0.0, -1.0), None, None, 0.0)
    same = PX4PositionControl(PX4PosParams())
    changed = PX4PositionControl(PX4PosParams())
    for ctl in (same, changed):
        ctl.update(0.01, *args)
        ctl.update(0.01, *args)
    changed.set_hover_thrust(0.6)
    _, _, t_same = same.update(0.01, *args)
    _, _, t_changed = changed.update(0.01, *args)
    assert changed.params.thr_hover == 0.6
    # equal up to PX4's own lag (the rescale uses the previous step's a_sp_z)
    assert t_changed == pytest.approx(t_same, rel=1e-3)
    assert t_changed != pytest.approx(t_same * 0.6 / 0.5, rel=1e-2)


def test_thrust_to_attitude_yaw_and_inverted_guard() -> None:
    q, t = thrust_to_attitude((0.0, 0.0, -0.5), math.radians(90))
    assert t == pytest.approx(0.5)
    assert quat_to_euler(q) == pytest.approx((0.0, 0.0, math.radians(90)), abs=1e-9)
    q, _ = thrust_to_attitude((0.0, 0.0, 0.0), 0.0)       # zero thrust: level
    assert q == pytest.approx((1.0, 0.0, 0.0, 0.0))


@settings(max_examples=200, deadline=None)
@given(st.lists(st.floats(-50, 50), min_size=9, max_size=9),
       st.floats(-math.pi, math.pi), st.floats(10.0, 80.0), st.floats(0.2, 0.8))
def test_outputs_respect_every_limit(xs: list[float], yaw: float, tilt_deg: float,
                                     hover: float) -> None:
    params = PX4PosParams(tilt_max_deg=tilt_deg, thr_hover=hover)
    out, state = position_control(params, PX4PosState(), 0.02, xs[0:3], xs[3:6], xs[6:9],
                                  None, None, yaw)
    assert out.valid
    assert params.thr_min - 1e-9 <= out.thrust_norm <= params.thr_max + 1e-9
    # PX4 saturates vertical first but keeps a horizontal margin (MPC_THR_XY_MARG): at full
    # thrust the tilt may exceed MPC_TILTMAX_AIR, up to asin(margin / MPC_THR_MAX)
    bound = max(math.radians(tilt_deg), math.asin(params.thr_xy_margin / params.thr_max))
    assert tilt_of(out.q_d) <= bound + 1e-6
    if not out.saturated_xy and out.thrust_norm < params.thr_max - 1e-9:
        assert tilt_of(out.q_d) <= math.radians(tilt_deg) + 1e-6
    assert math.fsum(c * c for c in out.q_d) == pytest.approx(1.0)
    assert all(math.isfinite(c) for c in (*out.a_ned, *out.thrust_ned, *state.vel_int))
    assert abs(state.vel_int[2]) <= G + 50.0 * 2.0 * 0.02


def test_params_are_validated() -> None:
    with pytest.raises(ValueError, match="thr_min"):
        PX4PosParams(thr_min=0.9, thr_max=0.5)
    with pytest.raises(ValueError, match="tilt"):
        PX4PosParams(tilt_max_deg=95.0)
