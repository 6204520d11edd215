"""IB-SMC laws (docs/math.md §4-5), allocation (§3), the differentiator, and closed loops."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest

from ibsmc_offboard import frames
from ibsmc_offboard.control.allocation import allocate_ned, allocate_zup
from ibsmc_offboard.control.differentiator import (
    CommandFilterState,
    DiffState,
    command_filter,
    differentiate,
)
from ibsmc_offboard.control.ibsmc import (
    RotationalState,
    TranslationalState,
    conditional_integration_mask,
    next_state_conditional,
    rotational_law,
    sat,
    translational_law,
)
from ibsmc_offboard.model import (
    PaperDisturbance,
    hover_state,
    omega_from_omega_sq,
    rk4_step,
    rk4_step_wrench,
    unmix,
)
from ibsmc_offboard.params import CONFIG_DIR, LoopGains, load_airframe, load_gains

PAPER = load_airframe(CONFIG_DIR / "airframe_paper.yaml")
GAINS = load_gains(CONFIG_DIR / "gains_paper.yaml")
GT, GR = GAINS.translational, GAINS.rotational
M_KG, G = PAPER.mass_kg, PAPER.gravity_m_s2



# --- sat ------------------------------------------------------------------------------

def test_sat_per_axis_and_norm() -> None:
    assert np.allclose(sat([1.0, -10.0, 5.0], 5.0), [0.2, -1.0, 1.0])
    assert np.allclose(sat([3.0, 4.0, 0.0], 10.0, "norm"), [0.3, 0.4, 0.0])
    assert np.allclose(sat([30.0, 40.0, 0.0], 10.0, "norm"), [0.6, 0.8, 0.0])
    with pytest.raises(ValueError):
        sat([1.0, 1.0, 1.0], 0.0)
    with pytest.raises(ValueError):
        sat([1.0, 1.0, 1.0], 1.0, "cube")




# --- translational law ------------------------------------------------------------------

def test_translational_law_golden_values() -> None:
    # One axis by hand, eq 45-52 with Table 2: A2 = 9, J2 = 0.9, Q2 = 50, eps2 = 2, D = 5.
    chi = 0.1
    pd, vd, ad, p, v = 1.0, 2.0, 0.5, 0.8, 1.0
    ep = pd - p                              # 0.2
    e3 = ep + 0.9 * chi                      # 0.29
    alpha3 = vd + 9 * e3 + 0.9 * ep          # 4.79
    S2 = alpha3 - v                          # 3.79
    alpha4 = ad + 9 * (S2 - 9 * e3) + 0.9 * (vd - v) + 50 * S2 + 2 * (S2 / 5)
    out = translational_law(GT, TranslationalState(np.array([chi, 0.0, -chi])),
                            [pd, 0.0, -pd], [vd, 0.0, -vd], [ad, 0.0, -ad],
                            [p, 0.0, -p], [v, 0.0, -v], 0.01)
    assert out.alpha4[0] == pytest.approx(alpha4, rel=1e-12)
    assert out.alpha4[2] == pytest.approx(-alpha4, rel=1e-12)   # odd in the errors
    assert out.alpha4[1] == 0.0
    assert out.S2[0] == pytest.approx(S2) and out.e3[0] == pytest.approx(e3)
    assert out.alpha3[0] == pytest.approx(alpha3)
    assert out.chi_next[0] == pytest.approx(chi + ep * 0.01)


def test_translational_law_outside_the_boundary_layer_uses_the_sign() -> None:
    out = translational_law(GT, TranslationalState.zero(), [0, 0, 0], [10.0, 0, 0],
                            [0, 0, 0], [0, 0, 0], [0, 0, 0], 0.01)
    S2 = 10.0
    assert out.alpha4[0] == pytest.approx(9 * S2 + 0.9 * 10 + 50 * S2 + 2 * 1.0)


def test_integration_can_be_frozen_per_axis() -> None:
    st0 = TranslationalState(np.array([0.1, 0.2, 0.3]))
    args = ([1.0, 1.0, 1.0], [0.0] * 3, [0.0] * 3, [0.0] * 3, [0.0] * 3, 0.1)
    assert np.allclose(translational_law(GT, st0, *args, integrate=False).chi_next,
                       st0.chi)
    out = translational_law(GT, st0, *args, integrate=(True, False, True))
    assert np.allclose(out.chi_next, [0.2, 0.2, 0.4])
    assert np.allclose(out.next_state().chi, out.chi_next)


def test_textbook_cross_term_adds_e3() -> None:
    tb = dataclasses.replace(GT, textbook_cross_term=True)
    st0 = TranslationalState(np.array([0.1, 0.0, 0.0]))
    args = ([0.5, 0, 0], [0, 0, 0], [0, 0, 0], [0, 0, 0], [0, 0, 0], 0.01)
    a = translational_law(GT, st0, *args)
    b = translational_law(tb, st0, *args)
    assert np.allclose(b.alpha4 - a.alpha4, a.e3)


def test_conditional_integration_freezes_only_the_winding_axes() -> None:
    assert conditional_integration_mask(False, [5, 5, 5], [0, 0, 0], [1, 1, 1]) == (
        True, True, True)
    mask = conditional_integration_mask(True, [5.0, 5.0, -5.0], [2.0, 5.0, -2.0],
                                        [1.0, 1.0, 1.0])
    # x: short of alpha4 and ep pushes it further -> freeze; y: not limited; z: limited
    # but ep pulls alpha4 back toward what is achievable -> keep integrating.
    assert mask == (False, True, True)
    st0 = TranslationalState(np.zeros(3))
    out = translational_law(GT, st0, [1, 1, 1], [0] * 3, [0] * 3, [0] * 3, [0] * 3, 0.1)
    nxt = next_state_conditional(st0, out, True, out.alpha4 * 0.5, 0.1)
    assert np.allclose(nxt.chi, 0.0)
    nxt = next_state_conditional(st0, out, False, out.alpha4 * 0.5, 0.1)
    assert np.allclose(nxt.chi, [0.1, 0.1, 0.1])


# --- rotational law ---------------------------------------------------------------------

def test_rotational_law_golden_values() -> None:
    I = PAPER.inertia_kg_m2
    xi = np.array([0.01, -0.02, 0.03])
    eta_d, eta = np.array([0.2, -0.1, 0.3]), np.array([0.1, 0.0, 0.25])
    eta_d_dot, eta_d_ddot = np.array([0.5, 0.1, -0.2]), np.array([1.0, -2.0, 0.5])
    eta_dot = w = np.array([0.4, 0.2, -0.1])
    out = rotational_law(GR, RotationalState(xi), eta_d, eta_d_dot, eta_d_ddot, eta,
                         eta_dot, w, I, 0.001)
    ea = eta_d - eta
    e1 = ea + 3.0 * xi
    alpha1 = eta_d_dot + 1.5 * e1 + 3.0 * ea
    S1 = alpha1 - eta_dot
    Iv = np.array(I)
    f = np.cross(w, Iv * w) / Iv
    alpha2 = Iv * (eta_d_ddot + 1.5 * (S1 - 1.5 * e1) + 3.0 * (eta_d_dot - eta_dot) + f
                   + 10.0 * np.clip(S1 / 5.0, -1, 1) + 5.0 * S1)
    assert np.allclose(out.torque, alpha2, rtol=1e-12)
    assert np.allclose(out.S1, S1) and np.allclose(out.e1, e1)
    assert np.allclose(out.xi_next, xi + ea * 0.001)
    mg = np.array([0.001, -0.002, 0.0])
    out2 = rotational_law(GR, RotationalState(xi), eta_d, eta_d_dot, eta_d_ddot, eta,
                          eta_dot, w, I, 0.001, gyro_torque=mg)
    assert np.allclose(out2.torque - out.torque, mg)        # M = alpha2 + Mg (eq 36)
    assert np.allclose(out2.alpha2, out.alpha2)


def test_rotational_law_wraps_the_yaw_error() -> None:
    out = rotational_law(GR, RotationalState.zero(), [0, 0, math.pi - 0.1], [0] * 3,
                         [0] * 3, [0, 0, -math.pi + 0.1], [0] * 3, [0] * 3,
                         PAPER.inertia_kg_m2, 0.001)
    assert out.ea[2] == pytest.approx(-0.2)




# --- allocation -------------------------------------------------------------------------











def test_sign_sanity_of_spec_3() -> None:
    north = allocate_ned([2.0, 0.0, 0.0], 0.0, None, M_KG, G, 0.5)
    east = allocate_ned([0.0, 2.0, 0.0], 0.0, None, M_KG, G, 0.5)
    assert north.pitch_d < 0 and abs(north.roll_d) < 1e-12      # nose down
    assert east.roll_d > 0 and abs(east.pitch_d) < 1e-12        # right wing down
    up = allocate_ned([0.0, 0.0, -2.0], 0.0, None, M_KG, G, 0.5)
    assert up.thrust_n > M_KG * G
    level = allocate_ned([0.0, 0.0, 0.0], 0.3, None, M_KG, G, 0.43)
    assert level.thrust_norm == pytest.approx(0.43)
    assert frames.rotation_angle_between(level.q_d, frames.euler_to_quat(0, 0, 0.3)) < 1e-12
    # heading east, a north acceleration is a roll to the left (negative)
    east_heading = allocate_ned([2.0, 0.0, 0.0], math.pi / 2, None, M_KG, G, 0.5)
    assert east_heading.roll_d < 0 and abs(east_heading.pitch_d) < 1e-12
    # z-up: +x needs a positive pitch, +y a negative roll (eq 27-28)
    assert allocate_zup([2.0, 0.0, 0.0], 0.0, None, M_KG, G).pitch_d > 0
    assert allocate_zup([0.0, 2.0, 0.0], 0.0, None, M_KG, G).roll_d < 0




def test_tilt_limit_keeps_the_azimuth() -> None:
    out = allocate_ned([30.0, 30.0, 0.0], 0.0, None, M_KG, G, 0.5,
                       tilt_max_rad=math.radians(30))
    assert out.tilt_limited and out.saturated
    assert out.pitch_d < 0 and out.roll_d > 0
    assert out.a_achieved[0] == pytest.approx(out.a_achieved[1])


def test_above_the_maximum_thrust_the_vertical_comes_first() -> None:
    """PX4 PositionControl::_velocityControl: the vertical thrust is saturated first, the
    horizontal gets sqrt(thr_max^2 - thr_z^2). Climbing at 8 m/s^2 and accelerating north
    at 12 m/s^2 on a hover thrust of 0.5 (at most 2 g of specific force): the climb is met
    in full (17.81 m/s^2 up), the north part is cut to sqrt(19.62^2 - 17.81^2) = 8.23, not
    both scaled down together (which loses 1.6 m/s^2 of the climb: altitude first)."""
    a = [12.0, 0.0, -8.0]
    out = allocate_ned(a, 0.0, None, M_KG, G, 0.5, thrust_max_norm=1.0)
    assert out.thrust_limited and out.saturated and out.thrust_norm == pytest.approx(1.0)
    assert G - out.a_achieved[2] == pytest.approx(G + 8.0)
    assert -out.a_achieved[0] == pytest.approx(-math.sqrt((2 * G) ** 2 - (G + 8.0) ** 2))
    old = allocate_ned(a, 0.0, None, M_KG, G, 0.5, thrust_max_norm=1.0,
                       prioritise_vertical=False)
    assert G - old.a_achieved[2] < G + 8.0 - 1.5
    # within the maximum nothing changes
    assert np.allclose(allocate_ned([3.0, 0.0, -2.0], 0.0, None, M_KG, G, 0.5).a_achieved,
                       [3.0, 0.0, -2.0])


def test_the_vertical_priority_keeps_px4s_horizontal_margin() -> None:
    """PX4 PositionControl::_velocityControl, "Prioritize vertical control while keeping a
    horizontal margin": the vertical gets at most sqrt(thr_max^2 - min(thr_xy,
    MPC_THR_XY_MARG)^2). A climb at 12 m/s^2 (more than the 2 g a hover thrust of 0.5
    gives) with 12 m/s^2 north: without the margin all the thrust goes up and none north
    (a vehicle short of thrust drifts with the wind); with PX4's default 0.3 (5.886 m/s^2
    of specific force) the north keeps 5.886 and the climb gets sqrt(19.62^2 - 5.886^2).
    A horizontal demand below the margin keeps all of it."""
    a = [12.0, 0.0, -12.0]
    none = allocate_ned(a, 0.0, None, M_KG, G, 0.5, thrust_max_norm=1.0)
    assert none.a_achieved[0] == pytest.approx(0.0, abs=1e-9)
    assert G - none.a_achieved[2] == pytest.approx(2 * G)
    kept = allocate_ned(a, 0.0, None, M_KG, G, 0.5, thrust_max_norm=1.0,
                        thrust_xy_margin_norm=0.3)
    margin = 0.3 * G / 0.5
    assert kept.thrust_limited and kept.thrust_norm == pytest.approx(1.0)
    assert kept.a_achieved[0] == pytest.approx(margin)
    assert G - kept.a_achieved[2] == pytest.approx(math.sqrt((2 * G) ** 2 - margin ** 2))
    small = allocate_ned([2.0, 0.0, -12.0], 0.0, None, M_KG, G, 0.5, thrust_max_norm=1.0,
                         thrust_xy_margin_norm=0.3)
    assert small.a_achieved[0] == pytest.approx(2.0)
    assert G - small.a_achieved[2] == pytest.approx(math.sqrt((2 * G) ** 2 - 4.0))


# --- differentiator ---------------------------------------------------------------------

def test_differentiator_is_exact_on_ramps_and_parabolas() -> None:
    dt = 0.001
    s = DiffState()
    outs = []
    for k in range(10):
        t = k * dt
        eta = (0.3 * t, 2.0 * t * t, -0.1 + 0.5 * t)
        outs.append(differentiate(s, eta, dt))
        s = outs[-1][2]
    assert outs[0][0] == (0.0, 0.0, 0.0) and outs[0][1] == (0.0, 0.0, 0.0)
    assert outs[1][1] == (0.0, 0.0, 0.0)
    rate, accel, _ = outs[-1]
    t = 9 * dt
    assert rate[0] == pytest.approx(0.3) and rate[2] == pytest.approx(0.5)
    assert rate[1] == pytest.approx(4.0 * t - 2.0 * dt)     # backward difference lag dt/2
    assert accel[1] == pytest.approx(4.0) and accel[0] == pytest.approx(0.0, abs=1e-9)


def test_differentiator_takes_the_short_way_round_at_yaw_wrap() -> None:
    s = DiffState()
    rate = (0.0, 0.0, 0.0)
    for k in range(5):
        yaw = frames.wrap_pi(math.pi - 0.002 + 0.001 * k)
        rate, _, s = differentiate(s, (0.0, 0.0, yaw), 0.001)
    assert rate[2] == pytest.approx(1.0, rel=1e-6)


def test_differentiator_filter_is_a_first_order_lag() -> None:
    dt, tau = 0.001, 0.01
    s = DiffState()
    rates = []
    for k in range(200):
        rate, _, s = differentiate(s, (k * dt * 1.0, 0.0, 0.0), dt, tau_s=tau)
        rates.append(rate[0])
    beta = dt / (tau + dt)
    assert rates[1] == pytest.approx(beta * 1.0)
    assert rates[20] < 1.0
    assert rates[-1] == pytest.approx(1.0, rel=1e-6)
    with pytest.raises(ValueError):
        differentiate(DiffState(), (0, 0, 0), 0.0)


def test_command_filter_step_is_the_critically_damped_response() -> None:
    # y(t) = u (1 - (1 + wn t) exp(-wn t)) for a step u from rest at 0: exact at the samples
    dt, wn, u = 0.001, 50.0, 0.3
    st = CommandFilterState()
    _, _, _, st = command_filter(st, (0.0, 0.0, 0.0), dt, wn)     # at rest on 0
    for k in range(300):
        y, yd, ydd, st = command_filter(st, (u, -u, 0.0), dt, wn)
        t = k * dt
        e = math.exp(-wn * t)
        assert y[0] == pytest.approx(u * (1 - (1 + wn * t) * e), abs=1e-12)
        assert yd[0] == pytest.approx(u * wn * wn * t * e, abs=1e-10)
        t1 = t + dt                            # y'' is the mean over the step ahead
        assert ydd[0] == pytest.approx(u * wn * wn * (t1 * math.exp(-wn * t1) - t * e) / dt,
                                       abs=1e-8)
        assert y[1] == pytest.approx(-y[0], abs=1e-15) and y[2] == 0.0
    assert 0.0 < y[0] <= u                     # zeta = 1: no overshoot


def test_command_filter_on_a_ramp_lags_2_over_wn_with_consistent_derivatives() -> None:
    dt, wn, slope = 0.001, 50.0, 0.5
    st = CommandFilterState()
    ys, yds, ydds = [], [], []
    for k in range(1000):
        y, yd, ydd, st = command_filter(st, (slope * k * dt, 0.0, 0.0), dt, wn)
        ys.append(y[0])
        yds.append(yd[0])
        ydds.append(ydd[0])
    assert ys[0] == 0.0 and yds[0] == 0.0        # starts at rest on the first command
    assert yds[-1] == pytest.approx(slope, rel=1e-3)   # the input is a staircase (ZOH)
    assert ydds[-1] == pytest.approx(0.0, abs=1e-9)
    assert slope * 0.999 - ys[-1] == pytest.approx(slope * 2.0 / wn, rel=0.02)
    # y' is the derivative of y (trapezoid over one step), y'' the mean slope of y'
    y_a, yd_a, ydd_a = np.array(ys), np.array(yds), np.array(ydds)
    assert np.allclose(np.diff(y_a) / dt, (yd_a[1:] + yd_a[:-1]) / 2, atol=2e-3)
    assert np.allclose(np.diff(yd_a) / dt, ydd_a[:-1], atol=1e-9)


def test_command_filter_takes_the_short_way_round_at_yaw_wrap() -> None:
    st = CommandFilterState()
    _, _, _, st = command_filter(st, (0.0, 0.0, math.pi - 0.01), 0.001, 50.0)
    for _ in range(400):
        y, yd, _, st = command_filter(st, (0.0, 0.0, -math.pi + 0.01), 0.001, 50.0)
    assert abs(frames.wrap_pi(y[2] - (-math.pi + 0.01))) < 1e-6   # went +0.02, not -6.26
    assert max(abs(y[2]), math.pi) <= math.pi and yd[2] >= 0.0
    with pytest.raises(ValueError):
        command_filter(CommandFilterState(), (0, 0, 0), 0.001, 0.0)


# --- closed loops -----------------------------------------------------------------------

def _fly_ned(steps: int, p_ref: np.ndarray, t_step: float,
             disturbance: PaperDisturbance | None = None, dt: float = 0.001,
             ideal_actuators: bool = False) -> tuple[np.ndarray, np.ndarray]:
    """Both IB-SMC loops in NED on the plus airframe; returns times and position errors.

    Rotors (eq 30, speeds clamped to the airframe's range) unless ``ideal_actuators``.
    """
    af = PAPER
    s = hover_state(af, (0.0, 0.0, -5.0), 0.0, "ned")
    ts, rs, ds = TranslationalState.zero(), RotationalState.zero(), DiffState()
    errs, times = [], []
    for k in range(steps):
        t = k * dt
        p_d = p_ref if t >= t_step else np.array([0.0, 0.0, -5.0])
        q, w = s.q.tolist(), s.w.tolist()
        eta = frames.quat_to_euler(q)
        tr = translational_law(GT, ts, p_d, np.zeros(3), np.zeros(3), s.p, s.v, dt)
        al = allocate_ned(tr.alpha4, 0.0, frames.quat_to_matrix(q), af.mass_kg,
                          af.gravity_m_s2, af.hover_thrust_norm, thrust_min_norm=-math.inf,
                          thrust_max_norm=math.inf)
        eta_d = (al.roll_d, al.pitch_d, al.yaw_d)
        rate, accel, ds = differentiate(ds, eta_d, dt)
        ro = rotational_law(GR, rs, eta_d, rate, accel, eta, w, w, af.inertia_kg_m2, dt)
        omega = omega_from_omega_sq(af, unmix(af, al.thrust_n, ro.torque, "ned"))
        f = disturbance.force(t) if disturbance else None
        tq = disturbance.torque(t) if disturbance else None
        for _ in range(2):
            if ideal_actuators:
                s = rk4_step_wrench(s, al.thrust_n, ro.torque, dt / 2, af, "ned", f, tq)
            else:
                s = rk4_step(s, omega, dt / 2, af, "ned", f, tq)
        ts, rs = tr.next_state(), ro.next_state()
        errs.append(p_d - s.p)
        times.append(t + dt)
    return np.array(times), np.array(errs)


def test_closed_loop_converges_on_a_step_without_disturbance() -> None:
    # A 2 cm step north-east-down after 0.1 s of hover (the differentiator then sees the
    # attitude command move; the paper's gains command ~10 deg of tilt per cm).
    target = np.array([0.02, -0.02, -5.02])
    t, e = _fly_ned(4000, target, 0.1)
    assert np.all(np.isfinite(e))
    assert np.max(np.abs(e[t > 3.5])) < 1e-3          # settled within 1 mm
    assert np.max(np.abs(e[t > 0.5])) < 0.03          # no large excursion


def test_closed_loop_stays_bounded_under_the_papers_force_disturbance() -> None:
    # Ideal actuators, as the replication's default: with the rotor clamp the torque
    # noise of the differentiated attitude command (+-1 N m) saturates the rotors.
    dist = PaperDisturbance(np.random.default_rng(3), frame="ned")
    t, e = _fly_ned(5000, np.array([0.0, 0.0, -5.0]), 0.0, dist, ideal_actuators=True)
    assert np.all(np.isfinite(e))
    assert np.max(np.abs(e)) < 5e-3
    assert np.max(np.abs(e[t > 4.0])) < 5e-4     # the integral takes out the static part


def test_closed_loop_rejects_a_torque_the_papers_robustness_condition_covers() -> None:
    # The paper assumes eps1 >= |I^-1 d2| (eq 42). Its d2 = 0.1 N m gives 42.6 rad/s^2 on
    # Ix = 2.35e-3 kg m^2, above eps1 = 10; scaled to 0.02 N m (8.5 rad/s^2) it holds and
    # the loop must keep the vehicle near the point through the whole torque window.
    dist = PaperDisturbance(np.random.default_rng(4), frame="ned", scale=0.2)

    class TorqueOnly:
        def force(self, t: float) -> np.ndarray:
            return np.zeros(3)

        def torque(self, t: float) -> np.ndarray:
            return dist.torque(t + 5.0)     # the 5-10 s window, from t = 0

    t, e = _fly_ned(5000, np.array([0.0, 0.0, -5.0]), 0.0, TorqueOnly(),  # type: ignore[arg-type]
                    ideal_actuators=True)
    assert np.all(np.isfinite(e))
    assert np.max(np.abs(e)) < 0.05


def test_loop_gains_type() -> None:
    assert isinstance(GT, LoopGains) and GT.A == (9.0, 9.0, 9.0)


def test_the_horizontal_margin_never_tilts_past_the_tilt_limit() -> None:
    """Near the ground (MPC_TILTMAX_LND 12 deg) a climb far above the thrust limit with a
    horizontal demand: the margin kept for the horizontal is at most fz_max sin(12 deg),
    so the thrust leans 12 deg, not asin(0.3) = 17.5 deg as PX4's own saturation would
    (campaign draw 92: 17.5 deg commanded while the vehicle lay on the ground)."""
    tilt = math.radians(12.0)
    out = allocate_ned([8.0, 0.0, -45.0], 0.0, None, M_KG, G, 0.5, tilt_max_rad=tilt,
                       thrust_max_norm=1.0, thrust_xy_margin_norm=0.3)
    assert out.thrust_limited and out.thrust_norm == pytest.approx(1.0)
    a = out.a_achieved
    assert math.atan2(math.hypot(a[0], a[1]), G - a[2]) == pytest.approx(tilt)
    air = allocate_ned([8.0, 0.0, -45.0], 0.0, None, M_KG, G, 0.5,
                       tilt_max_rad=math.radians(25.0), thrust_max_norm=1.0,
                       thrust_xy_margin_norm=0.3)
    assert math.hypot(air.a_achieved[0], air.a_achieved[1]) == pytest.approx(0.3 * G / 0.5)
