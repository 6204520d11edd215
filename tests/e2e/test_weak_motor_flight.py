"""A weak motor, a payload and wind (issue 22): the IB-SMC sees its command saturate for
much of the takeoff, says so, flies the rest of the stadium at half speed and lands.
Without the slow-down the same flight ended in the 5 m tracking-error Hold (its thrust
saturated at every corner and the vehicle, level, overshot): the commit that added it
says what was measured."""

from __future__ import annotations

from pathlib import Path

import pytest
from flight_rig import STADIUM_HOME, finish, mock, start_fly, summary

from ibsmc_offboard.flightlog import read_flight_log
from ibsmc_offboard.mission import load_mission, plan
from ibsmc_offboard.simflight import contact_in_flight, ground_contacts, log_phases, read_truth

ROOT = Path(__file__).resolve().parents[2]
pytestmark = pytest.mark.e2e


def brisk_stadium(tmp: Path) -> Path:
    """The stadium with a brisker takeoff and corners: climb 2 m/s, 3 m/s^2, 4 m/s^3."""
    text = (ROOT / "missions" / "stadium.yaml").read_text()
    for a, b in (("  climb_speed_m_s: 1.0 ", "  climb_speed_m_s: 2.0 "),
                 ("max_accel_m_s2: 1.5 ", "max_accel_m_s2: 3.0 "),
                 ("max_jerk_m_s3: 2.0 ", "max_jerk_m_s3: 4.0 ")):
        assert a in text, a
        text = text.replace(a, b)
    path = tmp / "stadium_brisk.yaml"
    path.write_text(text)
    return path


def test_a_weak_motor_with_payload_and_wind_flies_the_stadium_slower_and_lands(
        tmp_path: Path) -> None:
    extra = ["--gps-noise", "off", "--mass-scale", "1.2", "--wind=-3,0,0",
             "--fault", "t=arm+0:motor=0.63,index=2"]
    mission = brisk_stadium(tmp_path)
    planned = plan(load_mission(mission), *STADIUM_HOME)
    planned_s = planned.duration_s
    with mock(0, tmp_path, speed=0.0, seed=7, extra=extra) as sim:
        code, _, err = finish(start_fly(mission, sim.client_port, tmp_path),
                              timeout_s=300.0)
    assert code == 0, err
    assert "lost effectiveness at t=" in err and "0.5 of its speed" in err, err
    s = summary(tmp_path)
    assert s["exit_code"] == 0 and all(w["passed"] for w in s["waypoints"]), s["waypoints"]
    rows = [r for r in read_flight_log(tmp_path / "fly.csv").rows
            if r["phase"] in ("takeoff", "track", "hold")]
    flown_s = rows[-1]["time_s"] - rows[0]["time_s"]
    # slowed: the reference (takeoff to the last hold) took longer than planned
    assert flown_s > 1.3 * planned_s, (flown_s, planned_s)
    assert s["summary"]["tracking"]["max_3d_m"] < 2.0, s["summary"]["tracking"]
    landing = assert_no_fall(tmp_path)
    assert [c["phase"] for c in landing] == ["land"], landing     # the touchdown, seen


def assert_no_fall(tmp: Path) -> list[dict]:
    """The mock's truth: the vehicle met the ground only in its landing (a fall onto the
    mock's ground, which lets a vehicle fly on, is a crash); its ground contacts."""
    contacts = ground_contacts(read_truth(tmp / "truth0.csv"), log_phases(tmp / "fly.csv"))
    assert contact_in_flight({"ground_contacts": contacts}) is None, contacts
    return contacts


def test_an_infeasible_draw_ends_in_a_controlled_landing_with_the_reason(
        tmp_path: Path) -> None:
    """The same world with a motor too weak for the stadium: payload 1.2 and one rotor at
    50 % (the rotors cannot even hover it: ``feasibility.assess`` says 1.20 of their
    capacity in calm air, an infeasible draw). The IB-SMC's command saturates, the path
    slows for good ("lost effectiveness"), the vehicle still falls behind and does not
    come back, and the flight ends in a controlled landing where the vehicle is, with the
    reason said, landed and disarmed: not the 5 m Hold, which would keep a vehicle short
    of thrust in the air."""
    import math

    from ibsmc_offboard.feasibility import Conditions, assess
    from ibsmc_offboard.params import CONFIG_DIR, load_airframe

    mission = ROOT / "missions" / "stadium.yaml"
    af = load_airframe(CONFIG_DIR / "airframe_x.yaml")
    planned = plan(load_mission(mission), *STADIUM_HOME)
    verdict = assess(planned.trajectory, af, Conditions(
        mass_kg=1.2 * af.mass_kg, motor_eff=(1.0, 1.0, 0.5, 1.0),
        wind_ned_m_s=(-3.0, 0.0, 0.0), tilt_max_rad=math.radians(25.0)))
    assert verdict.hover_utilisation > 1.0, verdict        # infeasible: cannot hover
    extra = ["--gps-noise", "off", "--mass-scale", "1.2", "--wind=-3,0,0",
             "--fault", "t=arm+0:motor=0.5,index=2"]
    with mock(0, tmp_path, speed=0.0, seed=7, extra=extra) as sim:
        code, _, err = finish(start_fly(mission, sim.client_port, tmp_path),
                              timeout_s=300.0)
    s = summary(tmp_path)
    assert code == 5 and s["exit_code"] == 5, (code, err)
    reason = s["reason"]
    assert reason.startswith("lost effectiveness: ") and "landing where it is" in reason, \
        reason
    assert "lost effectiveness at t=" in err and "tracking error" not in reason, err
    assert s["landed"] and s["disarmed"], s
    rows = read_flight_log(tmp_path / "fly.csv").rows
    assert any(r["phase"] == "land" for r in rows) and rows[-1]["phase"] == "landed"
    assert_no_fall(tmp_path)
