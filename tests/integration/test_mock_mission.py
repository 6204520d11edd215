"""PX4's mission protocol and mission flight in the mock, driven by pymavlink over UDP.

The upload / download / clear / set-current exchanges of ``mavlink_mission.cpp`` with
pymavlink's mission calls (``mavwp``, ``waypoint_*_send``, ``mission_*_send``), PX4's
MISSION_ACK results for what it refuses, and a short mission flown in AUTO.MISSION
(takeoff, two waypoints with a hold and an acceptance radius, a speed change, land),
measured on MISSION_CURRENT / MISSION_ITEM_REACHED and the vehicle's own clock.
"""

from __future__ import annotations

import math
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import pytest
from _mockproc import Client, MockProc, field_is, mock_process
from pymavlink import mavutil, mavwp

from ibsmc_offboard.geodesy import reproject
from sitl_mock.config import HOME_P1

M = mavutil.mavlink
REL_INT = M.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT


@pytest.fixture(scope="module")
def mock(tmp_path_factory: pytest.TempPathFactory) -> Iterator[MockProc]:
    with mock_process(tmp_path_factory.mktemp("mission"), 7, 10.0) as m:
        yield m


@pytest.fixture()
def client(mock: MockProc) -> Iterator[Client]:
    c = Client(f"udpin:127.0.0.1:{mock.client_port}", mock.sysid)
    c.wait_type("HEARTBEAT", timeout_s=15)
    c.wait_type("HOME_POSITION", timeout_s=15)
    c.quiet()
    yield c
    c.close()


def item(c: Client, seq: int, cmd: int, lat: float, lon: float, alt: float,
         p1: float = 0.0, p2: float = 0.0, p4: float = math.nan, frame: int = REL_INT,
         current: int = 0) -> Any:
    return c.mav.mission_item_int_encode(c.target, 1, seq, frame, cmd, current, 1, p1, p2,
                                         0.0, p4, int(round(lat * 1e7)),
                                         int(round(lon * 1e7)), alt, 0)


def upload(c: Client, items: list[Any], mission_type: int = 0) -> tuple[int, list[str]]:
    """MISSION_COUNT, answer every request, return (MISSION_ACK type, requests seen)."""
    c.mav.mission_count_send(c.target, 1, len(items), mission_type)
    seen: list[str] = []
    while True:
        msg = c.wait(lambda m: m.get_type() in ("MISSION_REQUEST", "MISSION_REQUEST_INT",
                                                "MISSION_ACK"), 10, "mission handshake")
        if msg.get_type() == "MISSION_ACK":
            return int(msg.type), seen
        seen.append(msg.get_type())
        c.mav.send(items[msg.seq])


def download(c: Client) -> list[Any]:
    c.mav.mission_request_list_send(c.target, 1)
    n = c.wait_type("MISSION_COUNT", timeout_s=10).count
    out = []
    for seq in range(n):
        c.mav.mission_request_int_send(c.target, 1, seq)
        out.append(c.wait_type("MISSION_ITEM_INT", field_is("seq", seq), 10))
    c.mav.mission_ack_send(c.target, 1, 0)
    return out


def square(c: Client) -> list[Any]:
    lat0, lon0 = HOME_P1[0], HOME_P1[1]
    a = reproject(12.0, 0.0, lat0, lon0)
    b = reproject(12.0, 10.0, lat0, lon0)
    return [
        item(c, 0, M.MAV_CMD_NAV_TAKEOFF, lat0, lon0, 4.0, current=1),
        item(c, 1, M.MAV_CMD_DO_CHANGE_SPEED, 0, 0, 0, 1.0, 3.0, 0, frame=M.MAV_FRAME_MISSION),
        item(c, 2, M.MAV_CMD_NAV_WAYPOINT, a[0], a[1], 4.0, p1=1.0, p2=1.0, p4=-90.0),
        item(c, 3, M.MAV_CMD_NAV_WAYPOINT, b[0], b[1], 4.0),
        item(c, 4, M.MAV_CMD_NAV_LAND, b[0], b[1], 0.0),
    ]


def test_upload_download_round_trip_as_px4_stores_it(client: Client) -> None:
    c = client
    items = square(c)
    ack, requests = upload(c, items)
    assert ack == M.MAV_MISSION_ACCEPTED
    # PX4 asks with MISSION_REQUEST until the client has sent a MISSION_ITEM_INT
    assert requests[0] == "MISSION_REQUEST" and set(requests[1:]) == {"MISSION_REQUEST_INT"}
    got = download(c)
    assert [m.command for m in got] == [m.command for m in items]
    assert [m.x for m in got] == [m.x for m in items]
    assert [m.frame for m in got] == [REL_INT, M.MAV_FRAME_MISSION, REL_INT, REL_INT, REL_INT]
    assert got[0].current == 1 and not any(m.current for m in got[1:])
    assert (got[2].param1, got[2].param2) == (1.0, 1.0)          # hold, acceptance radius
    assert abs(got[2].param4 - 270.0) < 1e-3     # yaw comes back wrapped to [0, 360)
    assert got[1].param2 == 3.0
    # MISSION_CURRENT reports the count; MISSION_SET_CURRENT moves it
    cur = c.wait_type("MISSION_CURRENT", lambda m: m.total == 5, 5)
    assert cur.seq == 0
    c.mav.mission_set_current_send(c.target, 1, 3)
    assert c.wait_type("MISSION_CURRENT", lambda m: m.seq == 3, 5).total == 5
    c.mav.mission_set_current_send(c.target, 1, 9)             # not in the list
    c.wait(lambda m: m.get_type() == "STATUSTEXT" and "Not in list" in m.text, 5,
           "WP CURR CMD: Not in list")
    # clear: an empty list, MISSION_CURRENT total UINT16_MAX
    c.mav.mission_clear_all_send(c.target, 1)
    assert c.wait_type("MISSION_ACK", timeout_s=5).type == M.MAV_MISSION_ACCEPTED
    assert download(c) == []
    assert c.wait_type("MISSION_CURRENT", lambda m: m.total == 65535, 5).seq == 0


def test_px4s_refusals(client: Client) -> None:
    c = client
    lat0, lon0 = HOME_P1[0], HOME_P1[1]
    local = item(c, 0, M.MAV_CMD_NAV_WAYPOINT, 0, 0, 5.0, frame=M.MAV_FRAME_LOCAL_NED)
    assert upload(c, [local])[0] == M.MAV_MISSION_UNSUPPORTED_FRAME
    weird = item(c, 0, 31000, lat0, lon0, 5.0)            # a user command PX4 does not parse
    assert upload(c, [weird])[0] == M.MAV_MISSION_UNSUPPORTED
    fence = item(c, 0, M.MAV_CMD_NAV_FENCE_CIRCLE_INCLUSION, lat0, lon0, 0, p1=50.0)
    assert upload(c, [fence])[0] == M.MAV_MISSION_ERROR    # a fence vertex in a mission
    # fence and rally are not implemented (and not advertised)
    assert upload(c, [fence], mission_type=1)[0] == M.MAV_MISSION_UNSUPPORTED
    c.mav.mission_count_send(c.target, 1, 2001, 0)
    assert c.wait_type("MISSION_ACK", timeout_s=5).type == M.MAV_MISSION_NO_SPACE
    # an item with no transfer under way
    c.mav.send(item(c, 5, M.MAV_CMD_NAV_WAYPOINT, lat0, lon0, 5.0))
    assert c.wait_type("MISSION_ACK", timeout_s=5).type == M.MAV_MISSION_ERROR
    # the refused uploads left no mission
    assert download(c) == []
    cap = None
    for _ in range(3):
        if c.command(M.MAV_CMD_REQUEST_MESSAGE, M.MAVLINK_MSG_ID_AUTOPILOT_VERSION) == 0:
            cap = c.wait_type("AUTOPILOT_VERSION", timeout_s=5).capabilities
            break
    assert cap is not None
    assert cap & M.MAV_PROTOCOL_CAPABILITY_MISSION_INT
    assert not cap & (M.MAV_PROTOCOL_CAPABILITY_MISSION_FENCE
                      | M.MAV_PROTOCOL_CAPABILITY_MISSION_RALLY)


def test_mavwp_loader_upload_and_mission_mode_rules(client: Client, tmp_path: Path) -> None:
    """pymavlink's own waypoint file and calls (what MAVProxy's ``wp load`` uses)."""
    c = client
    lat0, lon0 = HOME_P1[0], HOME_P1[1]
    wpl = tmp_path / "m.waypoints"
    wpl.write_text("QGC WPL 110\n"
                   f"0\t1\t0\t16\t0\t0\t0\t0\t{lat0:.7f}\t{lon0:.7f}\t30.0\t1\n"
                   f"1\t0\t3\t22\t0\t0\t0\t0\t{lat0:.7f}\t{lon0:.7f}\t5.0\t1\n"
                   f"2\t0\t3\t16\t0\t0\t0\t0\t{lat0 + 1e-4:.7f}\t{lon0:.7f}\t5.0\t1\n")
    wp = mavwp.MAVWPLoader(target_system=c.target, target_component=1)
    assert wp.load(str(wpl)) == 3
    c.conn.waypoint_clear_all_send()
    assert c.wait_type("MISSION_ACK", timeout_s=5).type == 0
    c.conn.waypoint_count_send(wp.count())
    while True:
        msg = c.wait(lambda m: m.get_type() in ("MISSION_REQUEST", "MISSION_REQUEST_INT",
                                                "MISSION_ACK"), 10, "wp upload")
        if msg.get_type() == "MISSION_ACK":
            assert msg.type == 0
            break
        w = wp.wp(msg.seq)
        w.target_system, w.target_component = c.target, 1
        c.mav.send(w)          # MISSION_ITEM (float), as mavwp keeps them
    c.conn.waypoint_request_list_send()
    assert c.wait_type("MISSION_COUNT", timeout_s=5).count == 3
    for seq in range(3):       # PX4 serves the items in order only
        c.conn.waypoint_request_send(seq)
        back = c.wait_type("MISSION_ITEM", field_is("seq", seq), 5)   # float: float
    assert back.frame == M.MAV_FRAME_GLOBAL_RELATIVE_ALT
    assert abs(back.x - (lat0 + 1e-4)) < 1e-5
    c.mav.mission_ack_send(c.target, 1, 0)
    # Mission mode: accepted while disarmed (PX4 allows every mode change then)
    assert c.set_mode(4, 4) == 0
    c.mav.mission_clear_all_send(c.target, 1)
    assert c.wait_type("MISSION_ACK", timeout_s=5).type == 0
    # without a mission, arming in Mission is refused with PX4's reason
    assert c.command(M.MAV_CMD_COMPONENT_ARM_DISARM, 1) == 1
    c.wait(lambda m: m.get_type() == "STATUSTEXT" and m.text == "No valid mission available",
           5, "No valid mission available")
    assert c.set_mode(4, 3) == 0            # back to Hold


def test_mission_flown_in_auto_mission(tmp_path: Path) -> None:
    with mock_process(tmp_path, 8, 10.0) as mock:
        c = Client(f"udpin:127.0.0.1:{mock.client_port}", mock.sysid)
        c.wait_type("HOME_POSITION", timeout_s=15)
        c.quiet()
        ack, _ = upload(c, square(c))
        assert ack == 0
        assert c.set_mode(4, 4) == 0
        assert c.command(M.MAV_CMD_COMPONENT_ARM_DISARM, 1) == 0
        reached: dict[int, float] = {}
        currents: list[int] = []
        texts_at: dict[str, float] = {}
        alt_max = 0.0
        t0 = c.t
        while c.t - t0 < 90.0:
            msg = c.recv(0.1)
            if msg is None or msg.get_srcSystem() != c.target:
                continue
            kind = msg.get_type()
            if kind == "MISSION_ITEM_REACHED" and msg.seq not in reached:
                reached[msg.seq] = c.t
            elif kind == "MISSION_CURRENT" and (not currents or currents[-1] != msg.seq):
                currents.append(msg.seq)
            elif kind == "GLOBAL_POSITION_INT":
                alt_max = max(alt_max, msg.relative_alt / 1000.0)
            elif kind == "HEARTBEAT" and msg.get_srcComponent() == 1 \
                    and not msg.base_mode & 128 and 4 in reached:
                break
        for text in c.texts:
            texts_at.setdefault(text, c.t)
        c.close()
    assert sorted(reached) == [0, 1, 2, 3, 4], reached
    assert currents[:5] == [0, 2, 3, 4] or currents[:4] == [0, 1, 2, 3], currents
    assert 3.5 < alt_max < 5.0                   # the items' 4 m, not MIS_TAKEOFF_ALT
    # item 2 counts as reached after its 1 s hold; then 10 m less the 2 m NAV_ACC_RAD of
    # item 3 at the changed 3 m/s (~3.6 s with the acceleration), not the 5 m/s cruise
    # (~2.4 s)
    leg = reached[3] - reached[2]
    assert 3.1 < leg < 6.0, leg
    assert "Takeoff detected" in c.texts and "Landing detected" in c.texts
    assert "Armed by external command" in c.texts
    assert "Mission finished, landed" in c.texts
    assert "Disarmed by landing" in c.texts
