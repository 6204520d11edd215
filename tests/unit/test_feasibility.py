"""The wrench a path needs against what the rotors give (ibsmc_offboard/feasibility.py)."""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pytest

from ibsmc_offboard.feasibility import (
    Conditions,
    assess,
    max_time_scale,
    rotor_thrusts,
    segment_name,
)
from ibsmc_offboard.mission import load_mission, plan
from ibsmc_offboard.model import mix
from ibsmc_offboard.params import load_airframe
from ibsmc_offboard.simflight import STADIUM_HOME
from ibsmc_offboard.trajectory import Sample

ROOT = Path(__file__).resolve().parents[2]
AF = load_airframe(ROOT / "configs" / "airframe_x.yaml")


@dataclass(frozen=True)
class _Hover:
    """A hover at 5 m for ``duration_s`` (a Trajectory)."""

    duration_s: float = 5.0

    def sample(self, t: float) -> Sample:
        return Sample(t, np.array([0.0, 0.0, -5.0]), np.zeros(3), np.zeros(3), 0.0, "hold", 0)


def _hover_path(duration_s: float = 5.0) -> _Hover:
    return _Hover(duration_s)


def test_rotor_thrusts_are_the_mixers_inverse() -> None:
    f = rotor_thrusts(AF, 6.0, (0.05, -0.03, 0.01))
    omega_sq = f / AF.thrust_coeff_n_s2
    t, tau = mix(AF, omega_sq, "ned")
    assert t == pytest.approx(6.0)
    assert tau == pytest.approx([0.05, -0.03, 0.01], abs=1e-12)


def test_hover_uses_the_airframes_hover_thrust() -> None:
    """Golden: with all four rotors sound, hovering uses weight / maximum thrust (0.5 on
    the thrust-to-weight 2.0 airframe); one rotor at 70 % bounds all four (zero torque:
    every rotor makes T/4), so the same hover uses 0.5 / 0.7 of that rotor."""
    f = assess(_hover_path(), AF)
    assert f.hover_utilisation == pytest.approx(AF.hover_thrust_norm, rel=1e-6)
    assert f.utilisation == pytest.approx(0.5, abs=0.01)
    weak = assess(_hover_path(), AF, Conditions(motor_eff=(1.0, 1.0, 0.7, 1.0)))
    assert weak.utilisation == pytest.approx(0.5 / 0.7, abs=0.01)
    assert weak.ok() and not weak.ok(margin=0.3)


def test_wind_tilts_and_payload_loads() -> None:
    """A 5 m/s wind on 0.25 N s/m pushes 1.25 N: the tilt is atan(1.25 / (m g))."""
    c = Conditions(wind_ned_m_s=(5.0, 0.0, 0.0))
    f = assess(_hover_path(), AF, c)
    assert f.tilt_deg == pytest.approx(math.degrees(math.atan(1.25 / AF.weight_n)), abs=0.1)
    heavy = assess(_hover_path(), AF, Conditions(mass_kg=1.2 * AF.mass_kg))
    assert heavy.utilisation == pytest.approx(0.6, abs=0.01)
    limited = assess(_hover_path(), AF, Conditions(wind_ned_m_s=(5.0, 0.0, 0.0),
                                                   tilt_max_rad=math.radians(10.0)))
    assert limited.binding == "tilt" and not limited.ok()


def test_too_heavy_to_hover_is_infeasible_at_any_speed() -> None:
    c = Conditions(mass_kg=1.2 * AF.mass_kg, motor_eff=(0.55, 1.0, 1.0, 1.0))
    f = assess(_hover_path(), AF, c)
    assert f.utilisation > 1.0 and not f.ok()
    assert max_time_scale(_hover_path(), AF, c) == 0.0


def test_a_sustained_shortfall_leaves_the_vehicle_behind() -> None:
    """Golden lag: a hover at 120 % of the rotors (payload 1.2 on a 50 % rotor) falls
    behind by the shortfall (1 - 1/1.2) g integrated twice: 1.635 t^2 / 2 = 20.4 m in 5 s;
    at 100 % or below there is no lag."""
    c = Conditions(mass_kg=1.2 * AF.mass_kg, motor_eff=(0.5, 1.0, 1.0, 1.0))
    f = assess(_hover_path(5.0), AF, c)
    assert f.hover_utilisation == pytest.approx(1.2, rel=1e-4)
    assert f.lag_m == pytest.approx((1.0 - 1.0 / 1.2) * AF.gravity_m_s2 * 25.0 / 2, rel=0.02)
    assert assess(_hover_path(5.0), AF).lag_m == 0.0


def test_the_paper_torque_needs_rotor_differences() -> None:
    """d2 (0.1 N m per axis, docs/math.md §6) needs a yaw torque the rotors make only
    through their drag: large thrust differences, so it raises the utilisation."""
    calm = assess(_hover_path(12.0), AF)
    d = assess(_hover_path(12.0), AF, Conditions(paper_disturbances=True))
    assert d.utilisation > calm.utilisation + 0.05
    assert 5.0 <= d.worst_t_s < 10.0


def test_the_rotors_cancel_d2_so_the_weak_motor_that_matters_is_the_one_it_loads() -> None:
    """The rotors must make -d2 (J w' = M_rotors + d2 = 0), not d2. Cancelling
    d2 = 0.1 (1, -1, -1) N m (FRD, the mock's frame flip) loads rotor 0 (front right)
    most: at hover it is asked for ~0.7 of its thrust with yaw let go, and ~0.95 with
    yaw made. The flights agree: draw 59 of seed 2021 (rotor 0 at 75 %, d2 on) spun up
    and fell into the 5 m Hold; the same draw landed without the paper's disturbances,
    and landed again with the weak motor moved to rotor 2. Asked for +d2, the model
    loaded rotors 2 and 3 instead and called that draw flyable."""
    hover, m = _hover_path(12.0), 1.128 * AF.mass_kg
    weak0 = assess(hover, AF, Conditions(mass_kg=m, motor_eff=(0.75, 1.0, 1.0, 1.0),
                                         paper_disturbances=True))
    weak2 = assess(hover, AF, Conditions(mass_kg=m, motor_eff=(1.0, 1.0, 0.75, 1.0),
                                         paper_disturbances=True))
    assert weak0.utilisation > weak2.utilisation + 0.1
    assert 5.0 <= weak0.worst_t_s < 10.0
    # the yaw d2 asks: not held with rotor 0 at 75 %, held with rotor 2 at 75 %
    assert not weak0.yaw_held() and weak2.yaw_held()
    assert assess(hover, AF).yaw_utilisation == 0.0        # no d2: no yaw asked


def test_slowing_down_makes_the_stadium_flyable() -> None:
    """The stadium with a heavy payload and a weak motor: above the rotors at its planned
    speed, within them time-scaled by what max_time_scale finds (and not above)."""
    p = plan(load_mission(ROOT / "missions" / "stadium.yaml"), *STADIUM_HOME)
    c = Conditions(mass_kg=1.2 * AF.mass_kg, motor_eff=(1.0, 0.65, 1.0, 1.0))
    f = assess(p.trajectory, AF, c)
    assert not f.ok() and f.phase == "takeoff"
    s = max_time_scale(p.trajectory, AF, c)
    assert 0.3 < s < 1.0
    assert assess(p.trajectory, AF, c, time_scale=s).ok()
    assert not assess(p.trajectory, AF, c, time_scale=min(1.0, s * 1.05)).ok()
    names = [w[0] for w in p.waypoints_ned]
    assert segment_name(f.phase, f.waypoint_index, names) == "takeoff to P1"


def test_segment_names() -> None:
    names = ["P1", "P2", "P3"]
    assert segment_name("track", 2, names) == "P2 -> P3"
    assert segment_name("hold", 1, names) == "hold at P2"
    assert segment_name("land", 2, names) == "land"


def test_bad_conditions_are_refused() -> None:
    with pytest.raises(ValueError, match="motor_eff"):
        Conditions(motor_eff=(1.0, 1.0, 1.2, 1.0))
    with pytest.raises(ValueError, match="mass_kg"):
        Conditions(mass_kg=-1.0)
    assert np.isfinite(assess(_hover_path(), AF).utilisation)


# ------------------------------------------------------------------ the pre-flight refusal


FAST_ACCEL = 6.5


def fast_stadium(tmp: Path) -> Path:
    """The stadium asked to accelerate at 6.5 m/s^2 (and climb at 2 m/s): the takeoff then
    needs 0.5 (9.81 + 6.5) / 9.81 = 83 % of the rotors, above the 80 % allowed."""
    text = (ROOT / "missions" / "stadium.yaml").read_text()
    for a, b in (("\nspeed_m_s: 2.0 ", "\nspeed_m_s: 5.0 "),
                 ("max_accel_m_s2: 1.5 ", f"max_accel_m_s2: {FAST_ACCEL} "),
                 ("max_jerk_m_s3: 2.0 ", "max_jerk_m_s3: 20.0 "),
                 ("climb_speed_m_s: 1.0 ", "climb_speed_m_s: 2.0 "),
                 ("max_tilt_deg: 25.0 ", "max_tilt_deg: 45.0 ")):
        assert a in text, a
        text = text.replace(a, b)
    path = tmp / "stadium_fast.yaml"
    path.write_text(text)
    return path


def test_a_mission_too_fast_for_the_airframe_is_refused_naming_the_segment(
        tmp_path: Path) -> None:
    from dataclasses import replace

    from ibsmc_offboard.errors import MissionError
    from ibsmc_offboard.feasibility import preflight_refusal

    path = fast_stadium(tmp_path)
    mission = load_mission(path)
    p = plan(mission, *STADIUM_HOME)
    err = preflight_refusal(p, AF)
    assert isinstance(err, MissionError) and err.exit_code == 2
    text = str(err)
    assert "\n" not in text
    assert text.startswith(f"{path}:")                # the file, the line, the key
    assert "takeoff.climb_speed_m_s" in text and "segment takeoff to P1" in text, text
    # golden: the takeoff's peak upward acceleration on four equal rotors
    up = max(-float(p.trajectory.sample(0.01 * k).a[2]) for k in range(1000))
    need = AF.hover_thrust_norm * (AF.gravity_m_s2 + up) / AF.gravity_m_s2
    said = float(text.split(" needs ")[1].split("%")[0]) / 100.0
    assert said == pytest.approx(need, abs=0.006) and "plan for 80%" in text, text
    # the speed it can: the time scale s with 0.5 (9.81 + up s^2) / 9.81 = 0.8
    s = math.sqrt((0.8 / 0.5 - 1.0) * AF.gravity_m_s2 / up)
    said = float(text.split("limits.max_accel_m_s2 <= ")[1].split(",")[0])
    assert said == pytest.approx(s * s * FAST_ACCEL, abs=0.02), text
    # ... and the mission with what it says is flown
    slow = replace(mission, climb_speed_m_s=2.0 * s * 0.99,
                   limits=replace(mission.limits, max_accel_m_s2=FAST_ACCEL * s * s * 0.99,
                                  max_jerk_m_s3=20.0 * s ** 3 * 0.99),
                   waypoints=[replace(w, speed_m_s=w.speed_m_s * s * 0.99)
                              for w in mission.waypoints])
    assert preflight_refusal(plan(slow, *STADIUM_HOME), AF) is None
    # the measured hover thrust stands for the airframe's: a strong vehicle may fly it
    assert preflight_refusal(p, AF, hover_thrust_norm=0.35) is None
    # and the planned stadium is flown, unless the vehicle says it hovers at 75 %
    sp = plan(load_mission(ROOT / "missions" / "stadium.yaml"), *STADIUM_HOME)
    assert preflight_refusal(sp, AF, hover_thrust_norm=0.5) is None
    heavy = preflight_refusal(sp, AF, hover_thrust_norm=0.75)
    assert heavy is not None and "MPC_THR_HOVER 0.750" in str(heavy)


def test_a_vehicle_that_cannot_hover_with_the_margin_is_told_so() -> None:
    from ibsmc_offboard.feasibility import preflight_refusal

    sp = plan(load_mission(ROOT / "missions" / "stadium.yaml"), *STADIUM_HOME)
    err = preflight_refusal(sp, AF, hover_thrust_norm=0.85)
    assert err is not None and "at any speed (hovering needs 85%)" in str(err), err
