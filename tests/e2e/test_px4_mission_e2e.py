"""``ibsmc-fly --controller px4-mission`` against the mock: PX4's own mission mode flies
the paper's square (real processes, loopback UDP), logged in the flight log's columns."""

from __future__ import annotations

import math
from pathlib import Path

import pytest

from ibsmc_offboard.flightlog import read_flight_log
from ibsmc_offboard.mission import load_mission
from ibsmc_offboard.simflight import run_flight

pytestmark = pytest.mark.e2e

ROOT = Path(__file__).resolve().parents[2]
SQUARE = ROOT / "missions" / "paper_square.yaml"


def test_px4_mission_flies_the_square_and_logs_px4s_setpoint(tmp_path: Path) -> None:
    res = run_flight(SQUARE, tmp_path / "m", instance=3, speed=10.0,
                     controller="px4-mission", seed=7, quiet=True, timeout_s=180.0)
    assert res["exit_code"] == 0, res.get("reason")
    assert res["landed"] and res["disarmed"]
    # every waypoint of the mission in the result (the mission flight's own closest
    # approach of each), each passed
    assert len(res["waypoints"]) == len(load_mission(SQUARE).waypoints), res["waypoints"]
    assert all(w["passed"] for w in res["waypoints"]), res["waypoints"]
    log = read_flight_log(res["paths"]["log"])
    assert log.metadata["controller"] == "px4-mission"
    rows = [r for r in log.rows if r["phase"] == "track"]
    assert len(rows) > 100 and {r["controller"] for r in log.rows} == {"px4-mission"}
    # every waypoint was flown to, in order (P1 is above the takeoff point: PX4 has
    # reached it as soon as the takeoff hold ends)
    idx = [r["waypoint_index"] for r in rows]
    assert {1, 2, 3, 4} <= set(idx) <= {0, 1, 2, 3, 4} and idx == sorted(idx)
    # desired is PX4's own moving setpoint (POSITION_TARGET_LOCAL_NED), not the waypoints:
    # it passes between them and stays near the vehicle
    corners = {(0.0, 0.0), (3.0, 4.0), (0.0, 8.0), (-3.0, 4.0)}
    off_corner = [r for r in rows if min(math.dist((r["north_d_m"], r["east_d_m"]), c)
                                         for c in corners) > 1.0]
    assert len(off_corner) > len(rows) // 3
    err = [math.dist((r["north_d_m"], r["east_d_m"], r["down_d_m"]),
                     (r["north_m"], r["east_m"], r["down_m"])) for r in rows]
    assert max(err) < 2.5
    tk = res["summary"]["tracking"]
    assert 0.0 < tk["rms_3d_m"] < 1.0
    # PX4's attitude setpoint and thrust are logged too
    assert all(math.isfinite(r["thrust_sp_norm"]) and math.isfinite(r["q_sp_w"])
               for r in rows)


def test_px4_mission_heartbeats_as_the_onboard_controller(tmp_path: Path) -> None:
    """The px4-mission flight says what the other controllers say (onboard: the vehicle's
    system id, component 191, MAV_TYPE_ONBOARD_CONTROLLER): PX4 (the mock, as
    MavlinkReceiver::handle_message_heartbeat) files it as the onboard computer and the
    ground-station link stays lost. It heartbeat as a ground station (type 6), hiding a
    real ground station's loss from NAV_DLL_ACT."""
    from _relrig import fly_hover, rel_mock
    from flight_rig import finish

    with rel_mock(tmp_path, 44, 10.0) as mock:
        fly = fly_hover(tmp_path, mock.client_port, "--controller", "px4-mission",
                        hold_s=3.0)
        st = mock.ctl.wait(lambda s: s["armed"], timeout_s=60, what="armed")
        rc, out, err = finish(fly, 120)
    assert rc == 0, err[-2000:]
    assert st["data_link"]["obc_heard"], st["data_link"]
    assert st["data_link"]["gcs_connection_lost"], st["data_link"]
    assert f"ibsmc-fly is {mock.sysid}/191" in err + out
