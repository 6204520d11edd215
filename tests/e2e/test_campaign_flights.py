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

HOVER = Path(__file__).resolve().parents[2] / "missions" / "hover.yaml"


@pytest.mark.e2e
def test_both_flights_of_a_draw_start_at_the_start_time(tmp_path: Path) -> None:
    s = cp.run_campaign(out=tmp_path, draws=1, seed=11, n_jobs=2, mission=HOVER)
    assert s["engine"] == "threads" and s["flights"] == 2
    with open(tmp_path / "results.csv", newline="") as f:
        rows = list(csv.DictReader(f))
    starts = []
    for r in rows:
        assert r["exit_code"] == "0" and r["landed"] == "True", r["reason"]
        assert "engaged 1" in r["mock_clock"]
        starts.append(float(r["offboard_t_s"]))       # its first row past the preflight
        assert 0.0 < float(r["mock_cpu_s"]) < 60.0
    # OFFBOARD at START_AT_S, then the arming: the first flying row a few s later (a
    # handshake that ran past --start-at would start later, and the two apart)
    assert all(cp.START_AT_S < t < cp.START_AT_S + 3.0 for t in starts), starts
    assert abs(starts[0] - starts[1]) <= 0.05, starts
    assert s["pairs_started_apart"] == 0
    cpu = json.loads((tmp_path / "campaign.json").read_text())["cpu"]
    assert cpu["flights"] == 2
    assert all(math.isfinite(cpu[k]) and cpu[k] > 0.0
               for k in ("total_s", "mock_s", "client_s", "campaign_s")), cpu
    assert cpu["total_s"] > cpu["mock_s"] + cpu["client_s"] - 0.01
    assert "CPU per flight" in (tmp_path / "table.md").read_text()
