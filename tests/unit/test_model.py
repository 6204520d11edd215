"""The plant (docs/math.md §2): equilibria, mixer round trips, frames, limits, lag, disturbances."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest

from ibsmc_offboard import frames
from ibsmc_offboard.model import (
    NoDisturbance,
    PaperDisturbance,
    gyroscopic_torque,
    hover_omega,
    hover_state,
    mix,
    mixer_matrix,
    rk4_step,
    rk4_step_wrench,
    state_derivative,
    thrust_and_torque,
    unmix,
)
from ibsmc_offboard.params import CONFIG_DIR, Airframe, load_airframe

PAPER = load_airframe(CONFIG_DIR / "airframe_paper.yaml")
XFRAME = dataclasses.replace(PAPER, geometry="x", name="paper-x")
AIRFRAMES = {"plus": PAPER, "x": XFRAME}
FRAMES = ("zup", "ned")
CASES = [(g, f) for g in AIRFRAMES for f in FRAMES]



# --- hover -----------------------------------------------------------------------------



@pytest.mark.parametrize(("geometry", "frame"), CASES)
def test_hover_holds_over_many_rk4_steps(geometry: str, frame: str) -> None:
    af = AIRFRAMES[geometry]
    s0 = hover_state(af, (1.0, -2.0, 3.0), 0.7, frame)
    s = s0
    for _ in range(500):
        s = rk4_step(s, hover_omega(af), 0.002, af, frame)
    assert np.allclose(s.p, s0.p, atol=1e-9)
    assert np.allclose(s.v, 0.0, atol=1e-9)
    # (rotation matrices, not the angle: acos near 1 resolves only ~1e-8 rad)
    assert np.allclose(s.R(), s0.R(), atol=1e-10)
    assert np.allclose(s.rotor, hover_omega(af))


def test_hover_state_rejects_unknown_frame() -> None:
    with pytest.raises(ValueError, match="frame"):
        hover_state(PAPER, frame="enu")


def test_x_hover_needs_the_same_rotor_speed_as_plus() -> None:
    assert np.allclose(hover_omega(XFRAME), hover_omega(PAPER))
    T, M = thrust_and_torque(XFRAME, hover_omega(XFRAME), "ned")
    assert pytest.approx(PAPER.weight_n, rel=1e-12) == T
    assert np.allclose(M, 0.0, atol=1e-15)


# --- mixer ------------------------------------------------------------------------------

def test_plus_mixer_is_eq_7_term_by_term() -> None:
    kt, kd, d = PAPER.thrust_coeff_n_s2, PAPER.drag_coeff_n_m_s2, PAPER.arm_length_m
    expected = np.array([[kt, kt, kt, kt],
                         [0.0, -d * kt, 0.0, d * kt],      # M_phi = d kt (O4^2 - O2^2)
                         [-d * kt, 0.0, d * kt, 0.0],      # M_theta = d kt (O3^2 - O1^2)
                         [-kd, kd, -kd, kd]])              # M_psi = kd (O2^2+O4^2-O1^2-O3^2)
    assert np.allclose(mixer_matrix(PAPER, "zup"), expected, rtol=0, atol=1e-18)


def test_plus_unmix_is_eq_30() -> None:
    kt, kd, d = PAPER.thrust_coeff_n_s2, PAPER.drag_coeff_n_m_s2, PAPER.arm_length_m
    U1, U2, U3, U4 = 5.0, 0.03, -0.02, 0.004
    expected = [U1 / (4 * kt) - U3 / (2 * d * kt) - U4 / (4 * kd),
                U1 / (4 * kt) - U2 / (2 * d * kt) + U4 / (4 * kd),
                U1 / (4 * kt) + U3 / (2 * d * kt) - U4 / (4 * kd),
                U1 / (4 * kt) + U2 / (2 * d * kt) + U4 / (4 * kd)]
    assert np.allclose(unmix(PAPER, U1, (U2, U3, U4), "zup"), expected, rtol=1e-12)


def test_x_mixer_follows_px4_quad_x_signs_in_frd() -> None:
    # PX4 quad-X (airframe 4001_quad_x): 0 front right CCW, 1 rear left CCW, 2 front left CW, 3 rear
    # right CW; FRD torques: a right rotor rolls left (-), a front rotor pitches up (+), a
    # CCW rotor yaws the body clockwise seen from above (+ about FRD z).
    M = mixer_matrix(XFRAME, "ned")
    assert np.all(M[0] > 0)
    assert list(np.sign(M[1])) == [-1, 1, 1, -1]
    assert list(np.sign(M[2])) == [1, -1, 1, -1]
    assert list(np.sign(M[3])) == [1, 1, -1, -1]




@pytest.mark.parametrize("geometry", list(AIRFRAMES))
def test_ned_mixer_is_zup_mixer_with_y_and_z_flipped(geometry: str) -> None:
    af = AIRFRAMES[geometry]
    assert np.allclose(mixer_matrix(af, "ned"),
                       np.diag([1.0, 1.0, -1.0, -1.0]) @ mixer_matrix(af, "zup"))


# --- the two frames describe the same physics ------------------------------------------

_C = np.diag([1.0, -1.0, -1.0])   # z-up/FLU -> NED/FRD: a half turn about x






# --- integration accuracy, |q|, limits, lag ----------------------------------------------

@pytest.mark.parametrize("frame", FRAMES)
def test_free_fall_is_exact(frame: str) -> None:
    s = hover_state(PAPER, (0.0, 0.0, 0.0), 0.0, frame)
    for _ in range(100):
        s = rk4_step(s, np.zeros(4), 0.01, PAPER, frame)
    g = PAPER.gravity_m_s2
    sign = -1.0 if frame == "zup" else 1.0
    assert s.p[2] == pytest.approx(sign * 0.5 * g * 1.0**2, rel=1e-12)
    assert s.v[2] == pytest.approx(sign * g, rel=1e-12)
    assert np.allclose(s.rotor, 0.0)


@pytest.mark.parametrize("frame", FRAMES)
def test_spin_about_the_principal_z_axis_matches_the_closed_form(frame: str) -> None:
    r = 2.5   # rad/s about body z: w x Iw = 0, so a steady spin
    s = dataclasses.replace(hover_state(PAPER, frame=frame), w=np.array([0.0, 0.0, r]))
    for _ in range(1000):
        s = rk4_step(s, hover_omega(PAPER), 0.002, PAPER, frame)
    roll, pitch, yaw = s.euler()
    assert yaw == pytest.approx(frames.wrap_pi(r * 2.0), abs=1e-9)
    assert abs(roll) < 1e-12 and abs(pitch) < 1e-12




def test_torque_free_tumbling_conserves_energy_and_momentum() -> None:
    # Unequal inertia, no torque: |I w| and w.Iw are invariants of Euler's equations.
    af = dataclasses.replace(PAPER, inertia_kg_m2=(2e-3, 3e-3, 5e-3))
    s = dataclasses.replace(hover_state(af, frame="zup"), w=np.array([1.0, 0.2, -0.5]))
    omega = np.zeros(4)
    I = np.array(af.inertia_kg_m2)
    h0 = s.R() @ (I * s.w)
    e0 = float(s.w @ (I * s.w))
    for _ in range(2000):
        s = rk4_step(s, omega, 0.001, af, "zup")
    assert np.allclose(s.R() @ (I * s.w), h0, rtol=1e-7, atol=1e-10)
    assert float(s.w @ (I * s.w)) == pytest.approx(e0, rel=1e-7)




def test_motor_lag_is_the_exact_first_order_response() -> None:
    af = dataclasses.replace(PAPER, motor_time_constant_s=0.02)
    s = hover_state(af, frame="ned")
    w0 = af.hover_rotor_speed_rad_s
    cmd = np.full(4, 180.0)
    for _ in range(10):
        s = rk4_step(s, cmd, 0.001, af, "ned")
    expected = 180.0 + (w0 - 180.0) * math.exp(-0.01 / 0.02)
    assert np.allclose(s.rotor, expected, rtol=1e-12)
    # The lagging thrust rises less than an instant one would.
    instant = rk4_step(hover_state(PAPER, frame="ned"), cmd, 0.001, PAPER, "ned")
    lagged = rk4_step(hover_state(af, frame="ned"), cmd, 0.001, af, "ned")
    assert abs(lagged.v[2]) < abs(instant.v[2])


def test_translational_drag_opposes_velocity() -> None:
    af = dataclasses.replace(PAPER, translational_drag_n_s_m=(0.5, 0.25, 0.1))
    s = dataclasses.replace(hover_state(af, frame="ned"), v=np.array([2.0, -4.0, 1.0]))
    _, v_dot, _, _ = state_derivative(s, hover_omega(af), af, "ned")
    assert np.allclose(v_dot, -np.array([0.5 * 2.0, 0.25 * -4.0, 0.1]) / af.mass_kg)


def test_rotational_drag_is_k_times_euler_rates() -> None:
    af = dataclasses.replace(PAPER, rotational_drag_n_m_s=(1e-3, 2e-3, 3e-3))
    s = dataclasses.replace(hover_state(af, frame="zup"), w=np.array([0.3, -0.2, 0.1]))
    _, _, _, w_dot = state_derivative(s, hover_omega(af), af, "zup")
    I = np.array(af.inertia_kg_m2)
    coupling = np.cross(s.w, I * s.w)
    expected = (-coupling - np.array([1e-3, 2e-3, 3e-3]) * s.w) / I   # level: eta_dot = w
    assert np.allclose(w_dot, expected, rtol=1e-12)


@pytest.mark.parametrize("frame", FRAMES)
def test_gyroscopic_term_matches_eq_16(frame: str) -> None:
    af = dataclasses.replace(PAPER, rotor_inertia_kg_m2=5e-5)
    rotor = np.array([150.0, 130.0, 150.0, 130.0])    # "+": 1/3 one way, 2/4 the other
    w = np.array([0.4, -0.3, 0.0])
    s = dataclasses.replace(hover_state(af, frame=frame), w=w, rotor=rotor)
    omega_g = (150.0 - 130.0 + 150.0 - 130.0) * (1.0 if frame == "zup" else -1.0)
    mg = gyroscopic_torque(af, w, rotor, frame)
    assert np.allclose(mg, 5e-5 * omega_g * np.array([w[1], -w[0], 0.0]))
    _, _, _, w_dot = state_derivative(s, rotor, af, frame)
    _, _, _, w_dot0 = state_derivative(s, rotor, PAPER, frame)
    assert np.allclose((w_dot0 - w_dot) * np.array(af.inertia_kg_m2), mg, atol=1e-15)


def test_wrench_step_equals_rotor_step_for_achievable_commands() -> None:
    s = dataclasses.replace(hover_state(PAPER, frame="ned"), w=np.array([0.1, 0.2, -0.1]))
    omega = np.array([150.0, 140.0, 130.0, 145.0])
    T, M = mix(PAPER, omega**2, "ned")
    a = rk4_step(s, omega, 0.002, PAPER, "ned")
    b = rk4_step_wrench(s, T, M, 0.002, PAPER, "ned")
    assert np.allclose(a.v, b.v, atol=1e-14) and np.allclose(a.w, b.w, atol=1e-12)


def test_step_is_pure() -> None:
    s = hover_state(PAPER, frame="ned")
    before = [a.copy() for a in (s.p, s.v, s.q, s.w, s.rotor)]
    rk4_step(s, np.full(4, 180.0), 0.01, PAPER, "ned", np.ones(3), np.ones(3))
    for a, b in zip(before, (s.p, s.v, s.q, s.w, s.rotor), strict=True):
        assert np.array_equal(a, b)


def test_rk4_step_gives_the_floats_of_the_vectorised_form_bit_for_bit() -> None:
    """The written-out RK4 (plain floats, no generators) against the code it replaced
    (bench/physics_reference.py, frozen): the same floats, step after step, for every
    term of the model (drag, rotational drag through the Euler rates, gyroscopics, motor
    lag and none, saturation, external force and torque), in both frames."""
    from bench.physics_reference import ref_rk4_step

    rich = dataclasses.replace(XFRAME, translational_drag_n_s_m=(0.1, 0.2, 0.3),
                               rotational_drag_n_m_s=(1e-3, 2e-3, 3e-3),
                               rotor_inertia_kg_m2=1e-5, motor_time_constant_s=0.02)
    x_af = load_airframe(CONFIG_DIR / "airframe_x.yaml")
    rng = np.random.default_rng(7)
    for af in (PAPER, rich, x_af):
        for frame in FRAMES:
            a = b = hover_state(af, frame=frame)
            for _ in range(400):
                cmd = rng.uniform(-10.0, 1.2 * af.rotor_speed_max_rad_s, 4)
                f, t = rng.normal(size=3), 0.01 * rng.normal(size=3)
                a = ref_rk4_step(a, cmd, 0.002, af, frame, f, t)
                b = rk4_step(b, cmd, 0.002, af, frame, f, t)
            for name in ("p", "v", "q", "w", "rotor"):
                assert getattr(a, name).tolist() == getattr(b, name).tolist(), (af.name,
                                                                                frame, name)
            assert np.linalg.norm(a.v) > 1.0      # it went somewhere: not a trivial match


# --- disturbances ---------------------------------------------------------------------

def test_paper_disturbance_windows_and_bounds() -> None:
    d = PaperDisturbance(np.random.default_rng(1))
    forces = np.array([d.force(t) for t in np.linspace(0.0, 4.999, 500)])
    assert np.all(forces >= 0.2 - 1e-12) and np.all(forces <= 0.3 + 1e-12)
    assert abs(forces.mean() - 0.25) < 0.01
    assert len({tuple(f) for f in forces}) == len(forces)      # redrawn every call
    assert np.array_equal(d.force(5.0), np.zeros(3))
    assert np.array_equal(d.torque(4.999), np.zeros(3))
    torques = np.array([d.torque(t) for t in np.linspace(5.0, 9.999, 500)])
    assert np.all(torques >= 0.05 - 1e-12) and np.all(torques <= 0.15 + 1e-12)
    assert np.array_equal(d.torque(10.0), np.zeros(3))
    assert np.array_equal(NoDisturbance().force(1.0), np.zeros(3))


def test_paper_disturbance_is_seeded_and_maps_to_ned() -> None:
    a = PaperDisturbance(np.random.default_rng(7))
    b = PaperDisturbance(np.random.default_rng(7), frame="ned")
    fa, fb = a.force(1.0), b.force(1.0)
    assert np.allclose(fb, fa * np.array([1.0, -1.0, -1.0]))
    c = PaperDisturbance(np.random.default_rng(8))
    assert not np.array_equal(c.force(1.0), PaperDisturbance(np.random.default_rng(7)
                                                             ).force(1.0))


def test_airframe_type_is_frozen() -> None:
    assert isinstance(PAPER, Airframe)
    with pytest.raises(dataclasses.FrozenInstanceError):
        PAPER.mass_kg = 1.0  # type: ignore[misc]
