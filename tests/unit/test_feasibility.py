"""The wrench a path needs against what the rotors give (ibsmc_offboard/feasibility.py)."""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pytest

from ibsmc_offboard.demo import STADIUM_HOME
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
from ibsmc_offboard.trajectory import HoldReference

ROOT = Path(__file__).resolve().parents[2]
AF = load_airframe(ROOT / "configs" / "airframe_x.yaml")


@dataclass(frozen=True)
class _Hover:
    """A hover at 5 m for ``duration_s`` (a Trajectory)."""

    duration_s: float = 5.0

    def sample(self, t: float) -> HoldReference:
        return HoldReference(t, (0.0, 0.0, -5.0), phase="hold", waypoint_index=0)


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


def test_the_paper_torque_needs_rotor_differences() -> None:
    """d2 (0.1 N m per axis, docs/math.md §6) needs a yaw torque the rotors make only
    through their drag: large thrust differences, so it raises the utilisation."""
    calm = assess(_hover_path(12.0), AF)
    d = assess(_hover_path(12.0), AF, Conditions(paper_disturbances=True))
    assert d.utilisation > calm.utilisation + 0.1
    assert 5.0 <= d.worst_t_s < 10.0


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
