"""QGroundControl plans and ULog out, flown for real: ``ibsmc-fly`` and the mock as two
processes over UDP, in lockstep.

* QGroundControl's own documented example plan (tests/data/qgc/README.md) flies on the
  mock placed at the plan's home, and its waypoint is reached.
* A flight's ``--ulog`` is read back with pyulog (PX4's topic names and fields), listed by
  pyulog's ``ulog_info``, and ``ibsmc-report`` gets from it the tracking numbers it gets
  from the CSV log; the mock's ``--truth-ulog`` holds PX4 SITL's ground-truth topics.
"""

from __future__ import annotations

import json
import math
import subprocess
import sys
from pathlib import Path

import pytest
from flight_rig import MISSIONS, finish, mock, start_fly

from ibsmc_offboard.report import load_flight
from ibsmc_offboard.report.figures import FIGURES

ROOT = Path(__file__).resolve().parents[2]
QGC_DOCS_PLAN = ROOT / "tests" / "data" / "qgc" / "qgc_docs_example.plan"
BIN = Path(sys.executable).parent

pytestmark = pytest.mark.e2e


def test_the_plan_from_qgroundcontrols_docs_flies_on_the_mock(tmp_path: Path) -> None:
    home = json.loads(QGC_DOCS_PLAN.read_text())["mission"]["plannedHomePosition"]
    with mock(0, tmp_path, speed=0.0, lockstep=True,
              extra=["--home", ",".join(repr(float(x)) for x in home)]) as sim:
        code, out, err = finish(start_fly(QGC_DOCS_PLAN, sim.client_port, tmp_path),
                                timeout_s=150.0)
    assert code == 0, err
    summary = json.loads((tmp_path / "fly.json").read_text())
    # the takeoff item: 50 m above home, then to its position 93 m away (PX4's reading)
    log = load_flight(tmp_path / "fly.csv")
    heights = [-r["down_m"] for r in log.rows]
    assert 49.0 < max(heights) < 51.5
    far = max(math.hypot(r["north_m"], r["east_m"]) for r in log.rows)
    assert 92.0 < far < 95.5, far
    assert summary["all_waypoints_passed"] is True
    assert [w["name"] for w in summary["waypoints"]] == ["item 1"]
    assert summary["landed"] and summary["disarmed"]


def test_ulog_out_reads_back_with_pyulog_and_gives_the_csvs_numbers(tmp_path: Path) -> None:
    from pyulog import ULog

    with mock(0, tmp_path, speed=0.0, lockstep=True,
              extra=["--truth-ulog", str(tmp_path / "truth.ulg")]) as sim:
        code, out, err = finish(start_fly(MISSIONS / "hover.yaml", sim.client_port, tmp_path,
                                          "--ulog", str(tmp_path / "fly.ulg")))
    assert code == 0, err
    ulog = ULog(str(tmp_path / "fly.ulg"))
    names = {d.name for d in ulog.data_list}
    assert {"vehicle_local_position", "trajectory_setpoint", "vehicle_attitude",
            "vehicle_attitude_setpoint", "vehicle_status", "hover_thrust_estimate",
            "ibsmc_status"} <= names
    lp = next(d for d in ulog.data_list if d.name == "vehicle_local_position")
    sp = next(d for d in ulog.data_list if d.name == "trajectory_setpoint")
    assert {"x", "y", "z", "vx", "vy", "vz", "heading", "ref_lat"} <= set(lp.data)
    assert {"position[0]", "velocity[2]", "acceleration[1]", "yaw"} <= set(sp.data)
    assert ulog.msg_info_dict["sys_name"] == "ibsmc-offboard"
    assert "MPC_THR_HOVER" in ulog.initial_parameters

    info = subprocess.run([str(BIN / "ulog_info"), str(tmp_path / "fly.ulg")],
                          capture_output=True, text=True, timeout=60)
    assert info.returncode == 0, info.stderr
    for topic in ("vehicle_local_position", "trajectory_setpoint", "ibsmc_status"):
        assert topic in info.stdout

    csv_flight = load_flight(tmp_path / "fly.csv")
    ulog_flight = load_flight(tmp_path / "fly.ulg")
    a, b = csv_flight.summary, ulog_flight.summary
    assert len(ulog_flight.rows) == len(csv_flight.rows)
    assert a.phases == b.phases
    for key in ("rms_n_m", "rms_e_m", "rms_d_m", "rms_3d_m", "max_3d_m"):
        x, y = getattr(a.tracking, key), getattr(b.tracking, key)
        assert x > 0 and abs(x - y) < 1e-5, (key, x, y)
    assert abs(a.duration_s - b.duration_s) < 1e-6
    assert abs(a.peak_tilt_deg - b.peak_tilt_deg) < 1e-3
    assert abs(a.thrust_max_norm - b.thrust_max_norm) < 1e-6
    rep = subprocess.run([str(BIN / "ibsmc-report"), str(tmp_path / "fly.csv"),
                          str(tmp_path / "fly.ulg"), "--out", str(tmp_path / "report"), "-q"],
                         capture_output=True, text=True, timeout=120, cwd=tmp_path)
    assert rep.returncode == 0, rep.stderr
    page = (tmp_path / "report" / "report.html").read_text()
    assert page.count("data:image/png;base64,") == len(FIGURES) >= 7
    for caption in ("Path against the plan", "3-D tracking error", "attitude",
                    "collective thrust"):
        assert caption in page

    truth = ULog(str(tmp_path / "truth.ulg"))
    tnames = {d.name for d in truth.data_list}
    assert {"vehicle_local_position_groundtruth", "vehicle_attitude_groundtruth",
            "vehicle_status"} <= tnames
    gt = next(d for d in truth.data_list if d.name == "vehicle_local_position_groundtruth")
    assert 1.0 < max(-gt.data["z"]) < 3.0   # the 2 m hover (the estimate has a GPS offset)
