"""The mock's own physics (sitl_mock/plant.py) and airframe reader (sitl_mock/airframe.py),
checked against the equations and against the client's plant and loader on the same
inputs: the two are written apart and must agree where they model the same thing."""

from __future__ import annotations

import math
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from ibsmc_offboard.errors import ConfigError
from ibsmc_offboard.model import mixer_matrix, rk4_step, state_derivative
from ibsmc_offboard.model.plant import PlantState
from ibsmc_offboard.params import load_airframe as client_load_airframe
from sitl_mock.airframe import Airframe, load_airframe, parse_airframe
from sitl_mock.data import CONFIG_DIR
from sitl_mock.plant import PaperDisturbance, Plant, effectiveness, rotor_layout

AIRFRAMES = sorted(CONFIG_DIR.glob("airframe_*.yaml"))
X = load_airframe(CONFIG_DIR / "airframe_x.yaml")


def level(p: tuple[float, float, float] = (0.0, 0.0, -5.0), yaw: float = 0.0
          ) -> tuple[float, ...]:
    return (*p, 0.0, 0.0, 0.0, math.cos(yaw / 2), 0.0, 0.0, math.sin(yaw / 2), 0.0, 0.0, 0.0)


def test_the_airframe_files_read_as_the_client_reads_them() -> None:
    assert len(AIRFRAMES) >= 2
    for path in AIRFRAMES:
        mine, theirs = load_airframe(path), client_load_airframe(path)
        for name in Airframe.__dataclass_fields__:
            assert getattr(mine, name) == getattr(theirs, name), (path.name, name)
        assert mine.hover_rotor_speed_rad_s == theirs.hover_rotor_speed_rad_s
        assert mine.hover_thrust_norm == theirs.hover_thrust_norm


@pytest.mark.parametrize("text,where", [
    ("type: airframe\nversion: 1\nmass_kg: 0.5\nmass_kg: 0.6\n", ":4: mass_kg: given twice"),
    ("type: airframe\nversion: 1\nmas_kg: 0.5\n", ":3: mas_kg: unknown key"),
    ("type: gains\nversion: 1\n", "type: type must be 'airframe'"),
    ("type: airframe\nversion: 1\nmass_kg: .nan\n", "mass_kg: must be finite"),
    ("type: airframe\nversion: 1\nmass_kg: 5000\n", "mass_kg: must be within"),
    ("type: airframe\nversion: 1\na: &a 1\nmass_kg: *a\n", "aliases"),
    ("type: airframe\nversion: 1\nmass_kg: [[1]]\n", "nested too deep"),
    ("type: airframe\nversion: 1\ninertia_kg_m2: 1\n", "missing"),
])
def test_a_bad_airframe_file_is_one_line_naming_the_place(text: str, where: str) -> None:
    with pytest.raises(ConfigError) as err:
        parse_airframe(text, "f.yaml")
    msg = str(err.value)
    assert msg.startswith("f.yaml") and where in msg and "\n" not in msg, msg


def test_an_airframe_that_cannot_hover_is_refused() -> None:
    text = (CONFIG_DIR / "airframe_x.yaml").read_text().replace(
        "rotor_speed_max_rad_s: 200.02", "rotor_speed_max_rad_s: 141.0")
    with pytest.raises(ConfigError, match="cannot hover"):
        parse_airframe(text, "f.yaml")


@pytest.mark.parametrize("path", AIRFRAMES, ids=lambda p: p.stem)
def test_the_mixer_is_the_clients_in_ned(path: Path) -> None:
    af = load_airframe(path)
    assert np.array(effectiveness(af)).tolist() == mixer_matrix(client_load_airframe(path),
                                                                 "ned").tolist()


def test_quad_x_is_px4s_rotor_order() -> None:
    """PX4's SITL quad (10015_gazebo-classic_iris): rotor 0 front right, 1 rear left
    (both KM > 0, counter-clockwise: spin -z in FRD), 2 front left, 3 rear right (CW)."""
    lay = rotor_layout(X)
    signs = [(math.copysign(1, x), math.copysign(1, y), s) for x, y, s in lay]
    assert signs == [(1, 1, -1), (-1, -1, -1), (1, -1, 1), (-1, 1, 1)]
    # a CCW rotor alone yaws the body right (+z FRD): the reaction torque
    T, mx, my, mz = (sum(r[i] * (100.0 ** 2 if i == 0 else 0.0) for i in range(4))
                     for r in effectiveness(X))
    assert mz > 0 and mx < 0 and my > 0 and T > 0      # front right lifts: roll left, pitch up


def test_hover_is_an_equilibrium() -> None:
    plant = Plant(X)
    h = X.hover_rotor_speed_rad_s
    s, r = level(), (h, h, h, h)
    d = plant.derivative(s, r)
    assert max(abs(v) for v in d) < 1e-12
    for _ in range(500):
        s, r = plant.step(s, r, (h, h, h, h), 0.002)
    assert max(abs(a - b) for a, b in zip(s, level(), strict=True)) < 1e-9


def test_free_fall_is_g_and_quadratic() -> None:
    plant = Plant(X)
    s, r = level((0.0, 0.0, -100.0)), (0.0, 0.0, 0.0, 0.0)
    assert plant.derivative(s, r)[5] == X.gravity_m_s2
    for _ in range(1000):
        s, r = plant.step(s, r, (0.0, 0.0, 0.0, 0.0), 0.002)
    t = 2.0
    assert s[5] == pytest.approx(X.gravity_m_s2 * t, rel=1e-12)
    assert s[2] == pytest.approx(-100.0 + 0.5 * X.gravity_m_s2 * t * t, rel=1e-9)


def test_a_torque_gives_the_body_rate_it_should() -> None:
    """d2 about one body axis from rest: w_dot = d2 / I on that axis (eq 14: the other
    terms vanish at w = 0), and the quaternion turns about it."""
    plant = Plant(X)
    h = X.hover_rotor_speed_rad_s
    ix, iy, iz = X.inertia_kg_m2
    for axis, inertia in enumerate((ix, iy, iz)):
        tq = [0.0, 0.0, 0.0]
        tq[axis] = 0.01
        s, r = level(), (h, h, h, h)
        d = plant.derivative(s, r, t_ext=(tq[0], tq[1], tq[2]))
        assert d[10 + axis] == pytest.approx(0.01 / inertia, rel=1e-12)
        for _ in range(50):
            s, r = plant.step(s, r, (h, h, h, h), 0.002, t_ext=(tq[0], tq[1], tq[2]))
        assert s[10 + axis] == pytest.approx(0.01 / inertia * 0.1, rel=1e-9)
        assert s[7 + axis] > 0


def test_gyroscopic_and_euler_drag_terms_follow_the_equations() -> None:
    from dataclasses import replace

    af = replace(X, rotor_inertia_kg_m2=1e-4, rotational_drag_n_m_s=(0.01, 0.02, 0.03))
    plant = Plant(af)
    w = (0.3, -0.2, 0.1)
    s = (*level()[:10], *w)
    r = (300.0, 310.0, 290.0, 305.0)
    d = plant.derivative(s, r)
    T, mx, my, mz, og = plant.wrench(*r)
    assert og == pytest.approx(sum(sp * o for sp, o in zip(plant.spins, r, strict=True)))
    ix, iy, iz = af.inertia_kg_m2
    hg = af.rotor_inertia_kg_m2 * og
    # level attitude: eta_dot = W^-1 w = w (roll = pitch = 0)
    k4, k5, k6 = af.rotational_drag_n_m_s
    assert d[10] == pytest.approx((mx - (iz - iy) * w[1] * w[2] - hg * w[1] - k4 * w[0]) / ix)
    assert d[11] == pytest.approx((my - (ix - iz) * w[2] * w[0] + hg * w[0] - k5 * w[1]) / iy)
    assert d[12] == pytest.approx((mz - (iy - ix) * w[0] * w[1] - k6 * w[2]) / iz)


def _client_state(s: tuple[float, ...], r: tuple[float, ...]) -> PlantState:
    return PlantState(p=np.array(s[0:3]), v=np.array(s[3:6]), q=np.array(s[6:10]),
                      w=np.array(s[10:13]), rotor=np.array(r))


@pytest.mark.parametrize("path", AIRFRAMES, ids=lambda p: p.stem)
def test_the_plant_agrees_with_the_clients_on_the_same_inputs(path: Path) -> None:
    """Random states, commands and disturbances, with and without the extra terms (drag,
    rotor inertia, motor lag): the derivative and the RK4 step agree to 1e-9 (in fact to
    the bit: the same operations in the same order)."""
    from dataclasses import replace

    rng = np.random.default_rng(11)
    base = load_airframe(path)
    cbase = client_load_airframe(path)
    extra: dict[str, Any] = {"translational_drag_n_s_m": (0.1, 0.2, 0.3), "rotational_drag_n_m_s":
             (0.01, 0.02, 0.03), "rotor_inertia_kg_m2": 2e-5, "motor_time_constant_s": 0.03}
    for mine, theirs in ((base, cbase), (replace(base, **extra), replace(cbase, **extra))):
        plant = Plant(mine)
        for _ in range(200):
            q = rng.normal(size=4)
            q /= np.linalg.norm(q)
            s = (*rng.normal(size=6).tolist(), *q.tolist(), *rng.normal(0, 2, 3).tolist())
            r = tuple(rng.uniform(0, mine.rotor_speed_max_rad_s, 4).tolist())
            cmd = tuple(rng.uniform(-50, mine.rotor_speed_max_rad_s + 50, 4).tolist())
            f = tuple(rng.normal(0, 0.3, 3).tolist())
            tq = tuple(rng.normal(0, 0.05, 3).tolist())
            st = _client_state(s, r)
            dp, dv, dq, dw = state_derivative(st, r, theirs, "ned", f, tq)
            d = plant.derivative(s, r, f, tq)             # type: ignore[arg-type]
            ref = [*dp.tolist(), *dv.tolist(), *dq.tolist(), *dw.tolist()]
            assert max(abs(a - b) for a, b in zip(d, ref, strict=True)) <= 1e-9
            s1, r1 = plant.step(s, r, cmd, 0.002, f, tq)  # type: ignore[arg-type]
            c1 = rk4_step(st, cmd, 0.002, theirs, "ned", f, tq)
            ref1 = [*c1.p.tolist(), *c1.v.tolist(), *c1.q.tolist(), *c1.w.tolist()]
            assert max(abs(a - b) for a, b in zip(s1, ref1, strict=True)) <= 1e-9
            assert list(r1) == c1.rotor.tolist()


def test_the_papers_disturbance_in_ned() -> None:
    """d1 = 0.25 + U(+-0.05) N per axis for 0 <= t < 5 s, d2 = 0.1 + U(+-0.05) N m for
    5 <= t < 10 s, zero otherwise; the paper's z-up (x, y, z) is NED (x, -y, -z)."""
    d = PaperDisturbance(np.random.default_rng(1))
    f = [d.force(t) for t in np.arange(0.0, 5.0, 0.01)]
    assert all(0.2 <= x <= 0.3 and -0.3 <= y <= -0.2 and -0.3 <= z <= -0.2 for x, y, z in f)
    assert len({v[0] for v in f}) == len(f)               # drawn afresh each call
    assert d.force(5.0) == (0.0, 0.0, 0.0) and d.torque(4.99) == (0.0, 0.0, 0.0)
    tq = [d.torque(t) for t in np.arange(5.0, 10.0, 0.01)]
    assert all(0.05 <= x <= 0.15 and -0.15 <= y <= -0.05 for x, y, _ in tq)
    assert d.torque(10.0) == (0.0, 0.0, 0.0)
