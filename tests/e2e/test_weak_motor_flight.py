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
