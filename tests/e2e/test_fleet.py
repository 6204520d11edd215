"""Several vehicles from one ``ibsmc-fly`` process (:mod:`ibsmc_offboard.fleet`).

The end-to-end tests run real processes: two ``python -m sitl_mock`` (system ids 41 and 42)
and the installed ``ibsmc-fly`` with one ``--connect`` per vehicle, over
loopback UDP on ports chosen at run time. What they check is in vehicle time and in the
mocks' ground truth, never in wall-clock margins.
"""

from __future__ import annotations

import contextlib
import csv
import json
import math
import subprocess
import sys
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import pytest
from _mockproc import MockProc, mock_process

from ibsmc_offboard.errors import UsageError
from ibsmc_offboard.fleet import (
    FleetConfig,
    fleet_exit_code,
    fleet_urls,
    formation_offsets,
    offset_mission,
    parse_offset,
    vehicle_path,
)
from ibsmc_offboard.flight import FlightConfig, FlightResult
from ibsmc_offboard.geodesy import project
from ibsmc_offboard.mission import load_mission
from ibsmc_offboard.simproc import free_udp_port

ROOT = Path(__file__).resolve().parents[2]
FLY = Path(sys.executable).with_name("ibsmc-fly")
HOVER = ROOT / "missions" / "hover.yaml"
STADIUM = ROOT / "missions" / "stadium.yaml"
INSTANCES = (40, 41)
SPEED = 0.0


# ----------------------------------------------------------------------- pure parts


def test_fleet_urls_number_consecutive_ports_like_px4_sitl_instances() -> None:
    assert fleet_urls("udp://:14540", 3) == ["udp://:14540", "udp://:14541", "udp://:14542"]
    assert fleet_urls("udpout://10.0.0.2:14580", 2) == ["udpout://10.0.0.2:14580",
                                                       "udpout://10.0.0.2:14581"]
    for url, n in (("serial:///dev/ttyACM0:57600", 2), ("udp://:0", 2), ("udp://:65535", 2),
                   ("udp://:14540", 0)):
        with pytest.raises(UsageError):
            fleet_urls(url, n)


def test_formation_offsets_and_their_parser() -> None:
    assert formation_offsets(3, (0.0, 2.5, -1.0)) == [(0.0, 0.0, 0.0), (0.0, 2.5, -1.0),
                                                      (0.0, 5.0, -2.0)]
    assert parse_offset(" 1, -2 ,0.5") == (1.0, -2.0, 0.5)
    for bad in ("1,2", "a,b,c", "1,2,nan", "1,2,3,4"):
        with pytest.raises(UsageError):
            parse_offset(bad)


def test_offset_mission_moves_geodetic_waypoints_by_the_offset_in_metres() -> None:
    m = load_mission(STADIUM)
    moved = offset_mission(m, (3.0, -4.0, -1.0))
    lat0, lon0 = m.waypoints[0].lat_deg, m.waypoints[0].lon_deg
    assert lat0 is not None and lon0 is not None
    for a, b in zip(m.waypoints, moved.waypoints, strict=True):
        assert a.lat_deg is not None and a.lon_deg is not None
        assert b.lat_deg is not None and b.lon_deg is not None
        na, ea = project(a.lat_deg, a.lon_deg, lat0, lon0)
        nb, eb = project(b.lat_deg, b.lon_deg, lat0, lon0)
        assert math.hypot(nb - na - 3.0, eb - ea + 4.0) < 0.01      # 40 m from P1: < 1 cm
        assert b.height_m == pytest.approx(a.height_m + 1.0)
        assert (b.name, b.speed_m_s, b.hold_s) == (a.name, a.speed_m_s, a.hold_s)
    assert moved.takeoff_height_m == pytest.approx(m.takeoff_height_m + 1.0)
    assert offset_mission(m, (0.0, 0.0, 0.0)) is m


def test_offset_mission_moves_local_waypoints() -> None:
    m = load_mission(HOVER)
    moved = offset_mission(m, (1.0, 2.0, 0.0))
    wp, wq = m.waypoints[0], moved.waypoints[0]
    assert wp.north_m is not None and wp.east_m is not None
    assert (wq.north_m, wq.east_m, wq.height_m) == (wp.north_m + 1.0, wp.east_m + 2.0,
                                                    wp.height_m)


def test_fleet_config_rules_and_per_vehicle_files() -> None:
    a = FlightConfig(mission=HOVER, connect="udp://:14540")
    b = FlightConfig(mission=HOVER, connect="udp://:14541")
    assert FleetConfig((a, b)).offsets_ned == ((0.0, 0.0, 0.0), (0.0, 0.0, 0.0))
    with pytest.raises(ValueError, match="same link"):
        FleetConfig((a, a))
    with pytest.raises(ValueError, match="offsets"):
        FleetConfig((a, b), ((0.0, 0.0, 0.0),))
    assert vehicle_path(Path("out/f.csv"), 1, 2) == Path("out/f_1.csv")
    assert vehicle_path(Path("out/f.csv"), 0, 1) == Path("out/f.csv")
    assert vehicle_path(None, 1, 2) is None
    ok, bad3, bad5 = FlightResult(0, "ok"), FlightResult(3, "lost"), FlightResult(5, "abort")
    assert fleet_exit_code([ok, ok]) == 0
    assert fleet_exit_code([ok, bad5, bad3]) == 5


@pytest.mark.parametrize("args", [
    ["--connect", "udp://:14540", "--connect", "udp://:14541", "--fleet", "2"],
    ["--connect", "udp://:14540", "--connect", "udp://:14541", "--connect", "udp://:14542",
     str(HOVER)],                                    # 2 missions for 3 vehicles
    ["--connect", "udp://:14540", "--connect", "udp://:14540"],
    ["--fleet", "2", "--formation-offset", "1,2"],
    ["--connect", "udp://:14540", "--connect", "udp://:14541", "--formation-offset", "0,1,0",
     str(HOVER)],                                    # offset with a mission per vehicle
])
def test_fleet_usage_errors_are_one_line_and_exit_2(args: list[str]) -> None:
    res = subprocess.run([str(FLY), str(HOVER), *args, "--timeout", "1"],
                         capture_output=True, text=True, timeout=30, cwd=ROOT)
    assert res.returncode == 2, res.stderr
    assert len(res.stderr.strip().splitlines()) == 1
    assert "Traceback" not in res.stderr


# ------------------------------------------------------------------------ end to end


@contextlib.contextmanager
def _mocks(tmp: Path, ports: list[int], instances: tuple[int, ...] = INSTANCES
           ) -> Iterator[list[MockProc]]:
    """One mock per port (tests/_mockproc.py's launcher), in lockstep at --speed 0. (One
    vehicle of the pair once stalled in its preflight until its telemetry went stale:
    before the lockstep engaged, the mock ran flat out and the client's socket dropped
    the newest samples, each then owed an answer and waited for in turn; one wait now
    passes over every sample delivered by then, sitl_mock/clock.py.)"""
    with contextlib.ExitStack() as stack:
        yield [stack.enter_context(mock_process(
            tmp, inst, SPEED, "--seed", str(10 + i), "--offboard-remote-port", str(port),
            "--truth", str(tmp / f"truth{i}.csv"), "--truth-rate", "20", "--gps-noise", "off",
            lockstep=True, name=f"mock{i}"))
            for i, (inst, port) in enumerate(zip(instances, ports, strict=False))]


def _fly(tmp: Path, ports: list[int], *extra: str, timeout_s: float = 35.0
         ) -> tuple[subprocess.CompletedProcess[str], dict[str, Any]]:
    connect = [a for p in ports for a in ("--connect", f"udp://127.0.0.1:{p}")]
    res = subprocess.run([str(FLY), str(HOVER), *connect, "--log", str(tmp / "flight.csv"),
                          "--summary-json", str(tmp / "fleet.json"), "--lockstep", *extra],
                         capture_output=True, text=True, timeout=timeout_s, cwd=ROOT)
    summary = json.loads((tmp / "fleet.json").read_text()) if (tmp / "fleet.json").exists() \
        else {}
    return res, summary


def _truth_end(path: Path) -> tuple[float, float, float, float]:
    """(max height, final north, final east, final armed) of a mock's ground truth."""
    with open(path, newline="") as f:
        rows = list(csv.DictReader(line for line in f if not line.startswith("#")))
    top = max(-float(r["down_m"]) for r in rows)
    last = rows[-1]
    return top, float(last["north_m"]), float(last["east_m"]), float(last["armed"])


@pytest.mark.e2e
def test_one_process_flies_two_vehicles_in_formation(tmp_path: Path) -> None:
    ports = [free_udp_port(), free_udp_port()]
    with _mocks(tmp_path, ports):
        res, summary = _fly(tmp_path, ports, "--formation-offset", "0,2,0")
    assert res.returncode == 0, res.stderr[-3000:]
    vehicles = summary["vehicles"]
    assert isinstance(vehicles, list) and len(vehicles) == 2
    for i, v in enumerate(vehicles):
        assert v["exit_code"] == 0 and v["landed"] and v["disarmed"], v["reason"]
        assert v["vehicle"] == f"{INSTANCES[i] + 1}/1"          # each its own autopilot
        assert v["setpoints_refused"] == 0
        assert v["waypoints"] and all(w["passed"] for w in v["waypoints"]), v["waypoints"]
        overall = v["summary"]["overall"]      # takeoff, hold (and vehicle 1's leg), land
        assert overall["samples"] > 100 and overall["rms_3d_m"] < 0.3, (i, overall)
        assert (tmp_path / f"flight_{i}.csv").exists()
    # vehicle 1 flew the mission 2 m east of vehicle 0's, in its own local frame ...
    w0, w1 = vehicles[0]["waypoints"][0], vehicles[1]["waypoints"][0]
    assert w1["east_m"] - w0["east_m"] == pytest.approx(2.0, abs=0.05)
    assert w1["north_m"] == pytest.approx(w0["north_m"], abs=0.05)
    # ... and the mocks' truth agrees (GPS noise off: PX4's local frame is the truth's):
    # both climbed, landed and disarmed where planned
    for i, east in ((0, 0.0), (1, 2.0)):
        top, north_end, east_end, armed = _truth_end(tmp_path / f"truth{i}.csv")
        assert top > 1.5
        assert armed == 0.0
        assert math.hypot(north_end, east_end - east) < 0.3
    assert "fleet: 2 of 2 vehicles landed" in res.stdout


@pytest.mark.e2e
def test_a_vehicle_that_never_answers_fails_alone(tmp_path: Path) -> None:
    """Vehicle 1's mock is never started: its flight gives up (exit 3); vehicle 0 lands."""
    ports = [free_udp_port(), free_udp_port()]
    with _mocks(tmp_path, ports[:1]):
        res, summary = _fly(tmp_path, ports, "--timeout", "6")
    assert res.returncode == 3, res.stderr[-3000:]
    v0, v1 = summary["vehicles"]
    assert v0["exit_code"] == 0 and v0["landed"] and v0["disarmed"], v0["reason"]
    assert v1["exit_code"] == 3 and "no PX4 heartbeat" in v1["reason"]
    assert "[1] no PX4 heartbeat" in res.stderr
    assert "fleet: 1 of 2 vehicles landed" in res.stdout
