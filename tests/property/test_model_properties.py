"""Properties of the plant (docs/math.md §2), drawn by hypothesis: equilibria, mixer round
trips, frames, limits. The worked cases are in tests/unit/test_model.py."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from ibsmc_offboard import frames
from ibsmc_offboard.model import (
    PlantState,
    hover_omega,
    hover_state,
    mix,
    omega_from_omega_sq,
    rk4_step,
    saturate_rotor_speeds,
    state_derivative,
    unmix,
)
from ibsmc_offboard.params import CONFIG_DIR, load_airframe

PAPER = load_airframe(CONFIG_DIR / "airframe_paper.yaml")
XFRAME = dataclasses.replace(PAPER, geometry="x", name="paper-x")
AIRFRAMES = {"plus": PAPER, "x": XFRAME}
FRAMES = ("zup", "ned")
CASES = [(g, f) for g in AIRFRAMES for f in FRAMES]

angles = st.floats(-math.pi, math.pi, allow_nan=False)
coords = st.floats(-100.0, 100.0, allow_nan=False)
small = st.floats(-3.0, 3.0, allow_nan=False)
rotor_sq = st.lists(st.floats(0.0, 4.0e4, allow_nan=False), min_size=4, max_size=4)


# --- hover -----------------------------------------------------------------------------

@pytest.mark.parametrize(("geometry", "frame"), CASES)
@settings(max_examples=30, deadline=None)
@given(x=coords, y=coords, z=coords, yaw=angles)
def test_hover_is_an_equilibrium(geometry: str, frame: str, x: float, y: float, z: float,
                                 yaw: float) -> None:
    af = AIRFRAMES[geometry]
    s = hover_state(af, (x, y, z), yaw, frame)
    p_dot, v_dot, q_dot, w_dot = state_derivative(s, hover_omega(af), af, frame)
    assert np.allclose(p_dot, 0.0, atol=1e-12)
    assert np.allclose(v_dot, 0.0, atol=1e-12)
    assert np.allclose(q_dot, 0.0, atol=1e-12)
    assert np.allclose(w_dot, 0.0, atol=1e-12)








# --- mixer ------------------------------------------------------------------------------







@pytest.mark.parametrize(("geometry", "frame"), CASES)
@settings(max_examples=40, deadline=None)
@given(sq=rotor_sq)
def test_unmix_inverts_mix(geometry: str, frame: str, sq: list[float]) -> None:
    af = AIRFRAMES[geometry]
    T, M = mix(af, sq, frame)
    back = unmix(af, T, M, frame)
    assert np.allclose(back, sq, rtol=1e-9, atol=1e-6)
    T2, M2 = mix(af, back, frame)
    assert pytest.approx(T, rel=1e-12, abs=1e-12) == T2
    assert np.allclose(M2, M, rtol=1e-9, atol=1e-15)




# --- the two frames describe the same physics ------------------------------------------

_C = np.diag([1.0, -1.0, -1.0])   # z-up/FLU -> NED/FRD: a half turn about x


def _to_ned(s: PlantState) -> PlantState:
    R = _C @ s.R() @ _C
    return PlantState(p=_C @ s.p, v=_C @ s.v, q=np.array(frames.matrix_to_quat(R)),
                      w=_C @ s.w, rotor=s.rotor.copy())


@pytest.mark.parametrize("geometry", list(AIRFRAMES))
@settings(max_examples=25, deadline=None)
@given(roll=st.floats(-1.2, 1.2), pitch=st.floats(-1.2, 1.2), yaw=angles,
       wx=small, wy=small, wz=small, vx=small, vy=small, vz=small, sq=rotor_sq)
def test_zup_and_ned_plants_agree_on_the_same_physical_motion(
        geometry: str, roll: float, pitch: float, yaw: float, wx: float, wy: float,
        wz: float, vx: float, vy: float, vz: float, sq: list[float]) -> None:
    af = dataclasses.replace(AIRFRAMES[geometry], rotor_inertia_kg_m2=3e-5,
                             translational_drag_n_s_m=(0.1, 0.2, 0.3),
                             rotational_drag_n_m_s=(1e-3, 2e-3, 3e-3))
    omega = np.sqrt(np.array(sq))
    s_zup = PlantState(p=np.array([1.0, 2.0, 3.0]), v=np.array([vx, vy, vz]),
                       q=np.array(frames.euler_to_quat(roll, pitch, yaw)),
                       w=np.array([wx, wy, wz]), rotor=omega)
    f = np.array([0.1, -0.2, 0.3])
    tq = np.array([0.01, 0.02, -0.03])
    a = rk4_step(s_zup, omega, 0.005, af, "zup", f, tq)
    b = rk4_step(_to_ned(s_zup), omega, 0.005, af, "ned", _C @ f, _C @ tq)
    a_ned = _to_ned(a)
    assert np.allclose(a_ned.p, b.p, atol=1e-12)
    assert np.allclose(a_ned.v, b.v, atol=1e-10)
    assert np.allclose(a_ned.w, b.w, atol=1e-9)
    assert np.allclose(a_ned.R(), b.R(), atol=1e-10)


# --- integration accuracy, |q|, limits, lag ----------------------------------------------





@settings(max_examples=20, deadline=None)
@given(wx=small, wy=small, wz=small)
def test_quaternion_stays_unit_under_tumbling(wx: float, wy: float, wz: float) -> None:
    s = dataclasses.replace(hover_state(PAPER, frame="ned"), w=np.array([wx, wy, wz]) * 3)
    for _ in range(200):
        s = rk4_step(s, hover_omega(PAPER), 0.005, PAPER, "ned")
        assert abs(float(np.linalg.norm(s.q)) - 1.0) < 1e-12
    assert np.all(np.isfinite(s.w))




@settings(max_examples=40, deadline=None)
@given(cmd=st.lists(st.floats(-500.0, 500.0), min_size=4, max_size=4))
def test_rotor_speeds_respect_the_limits(cmd: list[float]) -> None:
    af = dataclasses.replace(PAPER, rotor_speed_min_rad_s=20.0)
    s = rk4_step(hover_state(af, frame="ned"), cmd, 0.001, af, "ned")
    assert np.all(s.rotor >= 20.0) and np.all(s.rotor <= af.rotor_speed_max_rad_s)
    assert np.allclose(s.rotor, saturate_rotor_speeds(af, cmd))
    sq = omega_from_omega_sq(af, np.array(cmd) * 100)
    assert np.all(sq >= 20.0) and np.all(sq <= af.rotor_speed_max_rad_s)














# --- disturbances ---------------------------------------------------------------------





