"""Properties of the IB-SMC laws (docs/math.md §4-5) and the allocation (§3), drawn by
hypothesis. The worked cases and the closed loops are in tests/unit/test_control.py."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import assume, given, settings
from hypothesis import strategies as st

from ibsmc_offboard import frames
from ibsmc_offboard.control.allocation import allocate_ned, allocate_zup
from ibsmc_offboard.control.ibsmc import (
    RotationalState,
    rotational_law,
    sat,
)
from ibsmc_offboard.model import (
    PlantState,
    state_derivative,
    unmix,
)
from ibsmc_offboard.params import CONFIG_DIR, load_airframe, load_gains

PAPER = load_airframe(CONFIG_DIR / "airframe_paper.yaml")
GAINS = load_gains(CONFIG_DIR / "gains_paper.yaml")
GT, GR = GAINS.translational, GAINS.rotational
M_KG, G = PAPER.mass_kg, PAPER.gravity_m_s2

angles = st.floats(-math.pi, math.pi, allow_nan=False)
tilts = st.floats(-1.2, 1.2, allow_nan=False)
acc = st.floats(-15.0, 15.0, allow_nan=False)
vec = st.floats(-5.0, 5.0, allow_nan=False)


# --- sat ------------------------------------------------------------------------------



@settings(max_examples=50, deadline=None)
@given(a=vec, b=vec, c=vec, delta=st.floats(0.1, 10.0))
def test_sat_is_bounded_and_odd(a: float, b: float, c: float, delta: float) -> None:
    for mode in ("axis", "norm"):
        s = sat([a, b, c], delta, mode)
        assert np.all(np.abs(s) <= 1.0 + 1e-12)
        assert np.allclose(sat([-a, -b, -c], delta, mode), -s)


# --- translational law ------------------------------------------------------------------











# --- rotational law ---------------------------------------------------------------------





@settings(max_examples=50, deadline=None)
@given(r=tilts, p=tilts, y=angles, a=vec, b=vec, c=vec, u=vec, v=vec, w=vec)
def test_rotational_law_inverts_the_papers_simplified_dynamics(
        r: float, p: float, y: float, a: float, b: float, c: float, u: float, v: float,
        w: float) -> None:
    # On the reference (ea = 0, xi = 0, eta_dot = eta_d_dot) the torque gives exactly
    # eta_ddot = eta_d_ddot through I eta_ddot = M - eta_dot x I eta_dot (sec. 2.3).
    I = np.array(PAPER.inertia_kg_m2)
    rates = np.array([a, b, c])
    want = np.array([u, v, w]) * 10
    out = rotational_law(GR, RotationalState.zero(), [r, p, y], rates, want, [r, p, y],
                         rates, rates, I, 0.001)
    got = (out.torque - np.cross(rates, I * rates)) / I
    assert np.allclose(got, want, rtol=1e-9, atol=1e-9)


# --- allocation -------------------------------------------------------------------------

def _through_plant_ned(q_d: tuple[float, ...], thrust_n: float) -> np.ndarray:
    """The acceleration the NED plant produces at attitude q_d with collective thrust T."""
    omega = np.sqrt(np.maximum(unmix(PAPER, thrust_n, (0.0, 0.0, 0.0), "ned"), 0.0))
    s = PlantState(p=np.zeros(3), v=np.zeros(3), q=np.array(q_d), w=np.zeros(3),
                   rotor=omega)
    return state_derivative(s, omega, PAPER, "ned")[1]


@settings(max_examples=80, deadline=None)
@given(ax=acc, ay=acc, az=acc, yaw=angles)
def test_ned_allocation_reproduces_the_acceleration_through_the_plant(
        ax: float, ay: float, az: float, yaw: float) -> None:
    a = np.array([ax, ay, az])
    assume(np.linalg.norm(a - [0, 0, G]) > 0.1)
    first = allocate_ned(a, yaw, None, M_KG, G, 0.5, thrust_max_norm=math.inf)
    # current attitude = desired attitude (then the projection is the whole force)
    out = allocate_ned(a, yaw, frames.quat_to_matrix(first.q_d), M_KG, G, 0.5,
                       thrust_max_norm=math.inf)
    assert out.yaw_d == pytest.approx(frames.wrap_pi(yaw), abs=1e-12)
    assert np.allclose(_through_plant_ned(out.q_d, out.thrust_n), a, atol=1e-9)
    assert np.allclose(out.a_achieved, a, atol=1e-9)
    assert not out.saturated
    assert out.thrust_norm == pytest.approx(out.thrust_n / (M_KG * G) * 0.5)


@settings(max_examples=80, deadline=None)
@given(ax=acc, ay=acc, az=acc, yaw=angles)
def test_zup_allocation_reproduces_the_acceleration_through_the_plant(
        ax: float, ay: float, az: float, yaw: float) -> None:
    a = np.array([ax, ay, az])
    assume(az + G > 0.1)   # rotors push only up; the T < 0 case is checked below
    first = allocate_zup(a, yaw, None, M_KG, G)
    out = allocate_zup(a, yaw, frames.quat_to_matrix(first.q_d), M_KG, G)
    omega = np.sqrt(np.maximum(unmix(PAPER, out.thrust_n, (0.0, 0.0, 0.0), "zup"), 0.0))
    s = PlantState(p=np.zeros(3), v=np.zeros(3), q=np.array(out.q_d), w=np.zeros(3),
                   rotor=omega)
    assert np.allclose(state_derivative(s, omega, PAPER, "zup")[1], a, atol=1e-9)
    assert np.allclose(out.a_achieved, a, atol=1e-9)
    # eqs 27-28 as printed whenever az + g > 0
    f = math.sqrt(ax**2 + ay**2 + (az + G) ** 2)
    y = frames.wrap_pi(yaw)
    assert out.roll_d == pytest.approx(
        math.asin((ax * math.sin(y) - ay * math.cos(y)) / f), abs=1e-9)
    assert out.pitch_d == pytest.approx(
        math.atan((ax * math.cos(y) + ay * math.sin(y)) / (az + G)), abs=1e-9)


@settings(max_examples=50, deadline=None)
@given(ax=acc, ay=acc, az=st.floats(-60.0, -10.0), yaw=angles)
def test_zup_allocation_stays_consistent_when_thrust_must_be_negative(
        ax: float, ay: float, az: float, yaw: float) -> None:
    # az + g < 0: eq 28's atan keeps the body upright, so T R e3 = m (a + g e3) needs T < 0
    a = np.array([ax, ay, az])
    assume(az + G < -0.1)
    first = allocate_zup(a, yaw, None, M_KG, G)
    R = frames.quat_to_matrix(first.q_d)
    out = allocate_zup(a, yaw, R, M_KG, G)
    assert out.thrust_n < 0
    assert np.allclose(out.thrust_n * R[:, 2], M_KG * (a + [0, 0, G]), atol=1e-9)
    assert R[2, 2] > 0


@settings(max_examples=60, deadline=None)
@given(ax=acc, ay=acc, az=acc, yaw=angles, r=tilts, p=tilts, y=angles)
def test_thrust_is_the_projection_on_the_current_body_z(
        ax: float, ay: float, az: float, yaw: float, r: float, p: float, y: float) -> None:
    a = np.array([ax, ay, az])
    R = frames.euler_to_matrix(r, p, y)
    ned = allocate_ned(a, yaw, R, M_KG, G, 0.5, thrust_min_norm=-math.inf,
                       thrust_max_norm=math.inf)
    assert ned.thrust_n == pytest.approx(M_KG * float((np.array([0, 0, G]) - a) @ R[:, 2]),
                                         rel=1e-12, abs=1e-12)
    assert np.allclose(ned.a_achieved, [0, 0, G] - ned.thrust_n / M_KG * R[:, 2])
    zup = allocate_zup(a, yaw, R, M_KG, G)
    assert zup.thrust_n == pytest.approx(M_KG * float((a + [0, 0, G]) @ R[:, 2]),
                                         rel=1e-12, abs=1e-12)
    # attitude does not depend on the current attitude
    assert ned.q_d == allocate_ned(a, yaw, None, M_KG, G, 0.5, thrust_min_norm=-math.inf,
                                   thrust_max_norm=math.inf).q_d




@settings(max_examples=80, deadline=None)
@given(ax=st.floats(-40, 40), ay=st.floats(-40, 40), az=st.floats(-40, 40), yaw=angles,
       tilt_deg=st.floats(5, 80), hover=st.floats(0.2, 0.8))
def test_ned_allocation_respects_every_limit(ax: float, ay: float, az: float, yaw: float,
                                             tilt_deg: float, hover: float) -> None:
    a = np.array([ax, ay, az])
    tilt = math.radians(tilt_deg)
    out = allocate_ned(a, yaw, None, M_KG, G, hover, tilt_max_rad=tilt,
                       thrust_min_norm=0.12, thrust_max_norm=1.0)
    R = frames.quat_to_matrix(out.q_d)
    assert math.acos(min(1.0, R[2, 2])) <= tilt + 1e-9
    assert 0.12 - 1e-12 <= out.thrust_norm <= 1.0 + 1e-12
    assert out.thrust_n == pytest.approx(out.thrust_norm / hover * M_KG * G)
    assert np.all(np.isfinite(out.a_achieved))
    if out.tilt_limited and not out.thrust_limited and G - az > 0:
        # PX4 order: the vertical component of the needed force is kept
        assert out.a_achieved[2] == pytest.approx(az, abs=1e-9)
    if not out.saturated:
        assert np.allclose(out.a_achieved, a, atol=1e-9)
    assert out.saturated == (out.tilt_limited or out.thrust_limited)
    if out.thrust_limited and G - az > 0 and out.thrust_norm >= 1.0 - 1e-12:
        # above MPC_THR_MAX the vertical part comes first, the horizontal gets what is left
        # (PX4 PositionControl::_velocityControl): the vertical need is met when the
        # maximum can meet it, and the horizontal is not reversed
        f_max = 1.0 / hover * G
        assert -(out.a_achieved[2] - G) == pytest.approx(min(G - az, f_max), rel=1e-9)
        assert out.a_achieved[0] * ax >= -1e-9 and out.a_achieved[1] * ay >= -1e-9




# --- differentiator ---------------------------------------------------------------------













# --- closed loops -----------------------------------------------------------------------









