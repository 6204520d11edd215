"""The campaign's flights on threads (its default engine): one draw, both controllers, the
hover mission, real processes over real MAVLink in lockstep. Both flights of the draw
switch to OFFBOARD at ``--start-at`` (``ibsmc-fly`` is started before the mock, so the
mock's free-running preflight is only its own: the handshake ends before that vehicle
time), and the campaign says what each flight cost in CPU."""

from __future__ import annotations

import csv
import json
import math
from pathlib import Path

import pytest

from bench import campaign as cp
from bench import campaign_stats as st

HOVER = Path(__file__).resolve().parents[2] / "missions" / "hover.yaml"


def _rows(path: Path) -> list[dict[str, str]]:
    with open(path, newline="") as f:
        return list(csv.DictReader(f))


@pytest.mark.e2e
def test_a_draws_two_flights_meet_one_world_and_the_results_do_not_depend_on_jobs(
        tmp_path: Path) -> None:
    """One draw flown by both controllers, two flights at a time, then one at a time: both
    switch to OFFBOARD at --start-at, meet the same random streams (the mock's digests
    agree at every 10 s both reached) and the same estimator error, with the loop-delay
    check on; results.csv is the same bytes with --jobs 2 and --jobs 1."""
    s = cp.run_campaign(out=tmp_path / "j2", draws=1, seed=11, n_jobs=2, mission=HOVER)
    assert s["engine"] == "threads" and s["flights"] == 2
    rows = _rows(tmp_path / "j2" / "results.csv")
    starts = []
    for r in rows:
        assert r["exit_code"] == "0" and r["landed"] == "True", r["reason"]
        assert r["lockstep_held"] == "True" and r["streams"], r
        starts.append(float(r["offboard_t_s"]))       # its first row past the preflight
    # OFFBOARD at START_AT_S, then the arming: the first flying row a few s later
    assert all(cp.START_AT_S < t < cp.START_AT_S + 3.0 for t in starts), starts
    assert starts[0] == starts[1], starts
    assert s["pairs_started_apart"] == 0 and s["left_lockstep"] == 0
    assert s["pairs_streams"] == {"pairs": 1, "equal": 1, "differ": 0, "unknown": 0}
    assert st.streams_agree(rows[0]["streams"], rows[1]["streams"])
    e = [float(r["estimate_error_rms_m"]) for r in rows]
    assert abs(e[0] - e[1]) <= 0.02 * max(e), e
    timing = _rows(tmp_path / "j2" / "timing.csv")
    assert all(0.0 < float(r["mock_cpu_s"]) < 60.0 and "engaged 1" in r["mock_clock"]
               for r in timing), timing
    cpu = json.loads((tmp_path / "j2" / "campaign.json").read_text())["cpu"]
    assert cpu["flights"] == 2
    assert all(math.isfinite(cpu[k]) and cpu[k] > 0.0
               for k in ("total_s", "mock_s", "client_s", "campaign_s")), cpu
    table = (tmp_path / "j2" / "table.md").read_text()
    assert "CPU per flight" in table and "real-time factor" in table
    cp.run_campaign(out=tmp_path / "j1", draws=1, seed=11, n_jobs=1, mission=HOVER)
    a = (tmp_path / "j2" / "results.csv").read_bytes()
    assert a == (tmp_path / "j1" / "results.csv").read_bytes()


@pytest.mark.e2e
def test_a_touchdown_before_the_plans_end_is_a_landing_not_a_disarm_in_flight() -> None:
    """Campaign draw 31 of seed 2021 (GPS noise on; the IB-SMC on the stadium): the
    vehicle touches the ground while the estimate is still 0.8 m above it and the plan's
    own landing segment still descends. PX4's COM_DISARM_LAND disarms it 2 s after its
    land detector says landed (Commander.cpp); the flight must have seen the touchdown
    by then (ON_GROUND in the plan's landing segment) and end landed and disarmed, not
    "vehicle disarmed in flight" as it did before."""
    draw = cp.make_draws(2021, 32)[31]
    assert draw.gps_noise
    row = cp.fly(draw, "ibsmc")
    assert row["exit_code"] == 0 and row["landed"], row.get("fly_tail", row["reason"])
    assert row["reason"] == "landed and disarmed" and row["lockstep_held"], row


@pytest.mark.e2e
def test_a_fall_onto_the_ground_ends_in_a_landing_there_not_a_climb_back() -> None:
    """Campaign draw 92 of seed 2021, PX4's P-PID (motor 0 at 80 %, the paper's d2): the
    d2 spin drops the vehicle onto the ground at 8.8 m/s in its takeoff. It used to climb
    back and fly the stadium ("landed and disarmed"); now the impact is seen (the
    estimate's sink stopped within one sample, some 20 times what the rotors can do) and
    the flight ends in a controlled landing where it lies, landed and disarmed, exit 5,
    the reason said. The campaign counts it failed either way (the truth's contact)."""
    draw = cp.make_draws(2021, 93)[92]
    assert draw.paper_disturbances and draw.motor_eff < 0.85
    row = cp.fly(draw, "px4")
    assert row["exit_code"] == 5 and row["landed"], row.get("fly_tail", row["reason"])
    assert "impact at t=" in row["reason"], row["reason"]
    assert "landing where it is, not flying on: landed" in row["fly_tail"], row["fly_tail"]
    assert row["failed"] and row["ground_contact"].endswith(":takeoff"), row
