"""The PX4 rules ``ibsmc-fly`` relies on, as PX4 applies them (docs/px4_rules.md).

Each test runs the mock as a process and talks to it over real UDP sockets, with a raw
client or with ``ibsmc-fly`` and ``ibsmc-gcs`` as processes:

* origin: the waypoints are projected about PX4's EKF origin (GPS_GLOBAL_ORIGIN), never
  about home, which moves at arming and with DO_SET_HOME; an origin reset mid-flight
  stops the flight.
* loop delay: TIMESYNC (PX4 answers each request with its ts1), judged before OFFBOARD
  and watched all flight, in vehicle time.
* identity: PX4 files heartbeats by type (``MavlinkReceiver::handle_message_heartbeat``);
  ``ibsmc-fly`` is the vehicle's onboard controller, so a ground station closed mid-flight
  fires PX4's data-link-loss failsafe (``NAV_DLL_ACT``) while ``ibsmc-fly`` flies on.

Every port is a free one (the suite's one mock launcher); the instance numbers 60-69 only
set the mocks' system ids.
"""

from __future__ import annotations

import csv
import json
import math
import re
import socket
import subprocess
import sys
import threading
import time
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import Any

import pytest
from _mockproc import ROOT, mock_process
from _relrig import Control, RawClient
from flight_rig import UdpRelay, finish, free_udp_port, hover_mission, start_fly

from ibsmc_offboard.flightlog import read_flight_log
from ibsmc_offboard.geodesy import project, reproject
from ibsmc_offboard.mavlink.codec import MavCodec
from ibsmc_offboard.mavlink.framing import split_frames

VENV_BIN = Path(sys.executable).parent
LOCAL = "127.0.0.1"
MAV_TYPE_GCS, MAV_TYPE_ONBOARD_CONTROLLER, MAV_AUTOPILOT_INVALID = 6, 18, 8


class Rig:
    """A running mock: its ports and control channel."""

    def __init__(self, proc: Any, ctl_sock: socket.socket) -> None:
        self.proc = proc
        self.instance = proc.instance
        self.sysid = proc.sysid
        self.client_port = proc.client_port           # the mock's offboard link sends here
        gcs = "gcs" in proc.launch.links
        self.gcs_remote = proc.gcs_client_port if gcs else None   # a ground station's port
        self.offboard_port = proc.offboard_port
        self.gcs_port = proc.gcs_port if gcs else -1
        assert proc.control_port is not None
        self.ctl = Control(proc.control_port)
        self.ctl.sock.close()
        self.ctl.sock = ctl_sock


@contextmanager
def px4_mock(tmp_path: Path, instance: int, speed: float, *args: str, gcs: bool = False,
             lockstep: bool = False) -> Iterator[Rig]:
    """The mock (the suite's one launcher, free ports) with its control channel;
    ``instance`` sets its system id (instance + 1)."""
    # the control client's socket is bound first: an ephemeral port taken later could be
    # one of the free ports chosen for the mock to send MAVLink to
    ctl_sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    ctl_sock.bind((LOCAL, 0))
    ctl_sock.settimeout(3.0)
    extra = ["--offboard-remote-port", str(free_udp_port())]
    if gcs:
        extra += ["--gcs-remote-port", str(free_udp_port())]
    with mock_process(tmp_path, instance, speed, *extra, *args, control=True,
                      lockstep=lockstep) as proc:
        rig = Rig(proc, ctl_sock)
        try:
            yield rig
        finally:
            rig.ctl.close()


def _beat(client: RawClient, mav_type: int) -> None:
    client.send(client.mav.heartbeat_encode(mav_type, MAV_AUTOPILOT_INVALID, 0, 0, 4))


def _texts(msgs: list[Any]) -> list[str]:
    return [m.text for m in msgs if m.get_type() == "STATUSTEXT"]


# ------------------------------------------------------------------------ identity


@pytest.mark.e2e
def test_the_mock_files_heartbeats_by_type_as_px4_does(tmp_path: Path) -> None:
    """Type 18 from another system is ignored; type 18 from the vehicle's own system id
    is the onboard computer (not the ground station); only type 6 is the ground station.
    The onboard computer going silent is reported after COM_OBC_LOSS_T."""
    with px4_mock(tmp_path, 60, 2.0, "--param", "COM_OBC_LOSS_T=1") as m:
        stranger = RawClient(free_udp_port(), (LOCAL, m.offboard_port), sysid=250, compid=191)
        onboard = RawClient(m.client_port, (LOCAL, m.offboard_port), sysid=m.sysid,
                            compid=191)
        for c in (stranger, onboard):
            c._beat = math.inf              # no automatic GCS heartbeat: we choose the type
        try:
            # the onboard client speaks first: the mock (as PX4) answers the first peer
            onboard.send(onboard.mav.system_time_encode(0, 0))
            time.sleep(0.1)
            for _ in range(5):
                _beat(stranger, MAV_TYPE_ONBOARD_CONTROLLER)
                time.sleep(0.05)
            dl = m.ctl.status()["data_link"]
            assert dl["gcs_connection_lost"] and not dl["obc_heard"]
            for _ in range(5):
                _beat(onboard, MAV_TYPE_ONBOARD_CONTROLLER)
                time.sleep(0.05)
            dl = m.ctl.status()["data_link"]
            assert dl["obc_heard"] and not dl["obc_lost"]
            assert dl["gcs_connection_lost"]          # an onboard computer is no GCS
            _beat(stranger, MAV_TYPE_GCS)
            st = m.ctl.wait(lambda s: not s["data_link"]["gcs_connection_lost"], 5.0,
                            "the GCS heartbeat to count")
            assert st["data_link"]["gcs_lost_count"] == 0
            # the onboard computer goes silent: PX4 says so after COM_OBC_LOSS_T (1 s)
            t0 = time.monotonic()
            seen: list[str] = []
            while "Connection to mission computer lost" not in seen:
                seen += _texts(onboard.poll(0.05))    # read on: the socket must not fill
                _beat(stranger, MAV_TYPE_GCS)         # the GCS stays, texts come to us
                assert time.monotonic() - t0 < 5.0, (seen, m.ctl.status()["data_link"])
            assert time.monotonic() - t0 >= 0.8
            assert m.ctl.status()["data_link"]["obc_lost"]
        finally:
            stranger.close()
            onboard.close()


def _gcs_process(port: int) -> subprocess.Popen[str]:
    return subprocess.Popen([str(VENV_BIN / "ibsmc-gcs"), "--connect", f"udp://{LOCAL}:{port}",
                             "--refresh", "2"], stdout=subprocess.PIPE,
                            stderr=subprocess.STDOUT, text=True, cwd=ROOT)


@pytest.mark.e2e
def test_a_closed_ground_station_fires_px4s_data_link_failsafe_while_ibsmc_fly_flies(
        tmp_path: Path) -> None:
    """NAV_DLL_ACT = 1 (Hold): arming needs a ground station, so ``ibsmc-gcs`` runs; once
    airborne it is killed. ``ibsmc-fly`` keeps beating as the onboard controller, which
    PX4 does not count as a ground station, so COM_DL_LOSS_T (5 s, wall) later PX4's
    data-link-loss failsafe switches to Hold while ``ibsmc-fly`` is still flying; it
    then sees the mode change as PX4's and stops without fighting it."""
    speed = 4.0
    with px4_mock(tmp_path, 61, speed, "--param", "NAV_DLL_ACT=1", "--param",
                  "COM_DL_LOSS_T=5", gcs=True, lockstep=True) as m:
        assert m.gcs_remote is not None
        gcs = _gcs_process(m.gcs_remote)
        fly = None
        try:
            m.ctl.wait(lambda s: not s["data_link"]["gcs_connection_lost"], 30.0,
                       "ibsmc-gcs to connect")
            # three processes (MAVSDK's among them) at 4x on a shared host: the loop
            # delay watch is not what this test is about (test_300ms_added_mid_flight...)
            fly = start_fly(hover_mission(tmp_path, hold_s=60.0), m.client_port, tmp_path,
                            "--no-delay-check")
            st = m.ctl.wait(lambda s: s["armed"] and -s["truth"]["p"][2] > 2.0, 60.0,
                            "the climb")
            assert st["mode"] == "OFFBOARD" and st["data_link"]["obc_heard"]
            gcs.kill()
            gcs.wait()
            killed = time.monotonic()
            st = m.ctl.wait(lambda s: s["data_link"]["gcs_connection_lost"], 15.0,
                            "PX4 to lose the ground station")
            lost_after = time.monotonic() - killed
            assert 4.0 <= lost_after <= 8.0, lost_after
            # ibsmc-fly still ran and beat as the onboard controller when PX4 failed over
            assert fly.poll() is None, fly.communicate()[1][-2000:]
            assert not st["data_link"]["obc_lost"]
            st = m.ctl.wait(lambda s: s["mode"] == "AUTO.LOITER", 5.0, "the failsafe Hold")
            assert any(e["mode"] == "AUTO.LOITER" and e["failsafe"] for e in st["nav_events"])
            rc, out, err = finish(fly, 60)
        finally:
            if gcs.poll() is None:
                gcs.kill()
                gcs.wait()
            if gcs.stdout is not None:
                gcs.stdout.close()                # its screen is not read: only the link
            if fly is not None and fly.poll() is None:
                fly.kill()
                fly.wait()
    assert rc == 5, err[-2000:]
    assert f"ibsmc-fly is {m.sysid}/191 (onboard controller)" in err
    assert "AUTO.LOITER" in err and "Traceback" not in err


# -------------------------------------------------------------------------- origin

MSG_GPS_GLOBAL_ORIGIN, MSG_LOCAL_POSITION_NED = 49, 32


def _msgid(frame: bytes) -> int:
    return frame[7] | frame[8] << 8 | frame[9] << 16 if frame[0] == 0xFD else frame[5]


class OriginRelay(UdpRelay):
    """Between the mock and ``ibsmc-fly``: drops every GPS_GLOBAL_ORIGIN frame while
    ``drop_origin`` holds (a late or lost origin), and can send the client a
    GPS_GLOBAL_ORIGIN of its own from the vehicle's address and ids (an EKF origin reset
    as the client sees it). ``climbed`` is set once the vehicle is above 1.5 m."""

    def __init__(self, vehicle_side_port: int, client_port: int, sysid: int) -> None:
        super().__init__(vehicle_side_port, client_port)
        self.drop_origin = True
        self.dropped = 0
        self.passed = 0
        self._rx = MavCodec(251, 251)
        self._tx = MavCodec(sysid, 1)
        self.climbed = threading.Event()

    def on_telemetry(self, data: bytes) -> bool:
        # cheap on the hot path (a slow relay is loop delay the flight would measure):
        # frames by their length fields; only positions decoded, until the climb
        keep = []
        for f in split_frames(data):
            msgid = _msgid(f)
            if msgid == MSG_GPS_GLOBAL_ORIGIN:
                if self.drop_origin:
                    self.dropped += 1
                    continue
                self.passed += 1
            elif msgid == MSG_LOCAL_POSITION_NED and not self.climbed.is_set():
                for m in self._rx.decode(f):
                    if -m.z > 1.5:
                        self.climbed.set()
            keep.append(f)
        if keep:
            self.b.sendto(b"".join(keep), self.client)
        return False

    def send_origin(self, lat_deg: float, lon_deg: float, alt_m: float) -> None:
        m = self._tx.mav.gps_global_origin_encode(round(lat_deg * 1e7), round(lon_deg * 1e7),
                                                  round(alt_m * 1e3))
        self.b.sendto(self._tx.encode(m), self.client)


def _p1_mission(tmp_path: Path) -> Path:
    """A hover over the stadium's P1 given by latitude and longitude: where it is planned
    depends on the local origin the waypoint is projected about."""
    text = (ROOT / "missions" / "hover.yaml").read_text()
    text = text.replace("    north_m: 0.0                   # m north of the local origin\n"
                        "    east_m: 0.0                    # m east of the local origin\n",
                        f"    lat_deg: {P1[0]:.9f}\n    lon_deg: {P1[1]:.9f}\n")
    text = text.replace("hold_s: 3.0", "hold_s: 1.0")
    assert "lat_deg" in text
    path = tmp_path / "p1.yaml"
    path.write_text(text)
    return path


P1 = (24.0 + 58 / 60 + 5.9 / 3600, 121.0 + 11 / 60 + 25.2 / 3600)


def _planned_p1(log: Path) -> tuple[float, float]:
    meta = read_flight_log(log).metadata
    (wp,) = meta["waypoints_ned"]
    return float(wp["north_m"]), float(wp["east_m"])


@pytest.mark.e2e
def test_home_moved_before_the_flight_does_not_move_the_mission(tmp_path: Path) -> None:
    """A ground station moves home 25 m (DO_SET_HOME) before the flight. With
    GPS_GLOBAL_ORIGIN never arriving, ``ibsmc-fly`` takes home moved back by its own local
    x, y, z, and says so; with it arriving late, it waits for it. Either way P1 is planned
    within 0.1 m of where it lies about PX4's EKF origin (taking home as the origin put it
    25 m off). Then PX4 resets its origin 5 m away mid-flight: ``ibsmc-fly`` stops and
    hands the vehicle to Hold at once."""
    with px4_mock(tmp_path, 62, 3.0, gcs=True) as m:
        assert m.gcs_remote is not None
        gcs = RawClient(m.gcs_remote, (LOCAL, m.gcs_port))
        try:
            st = m.ctl.wait(lambda s: s["origin"] is not None and s["home"] is not None,
                            20.0, "the EKF origin and home")
            lat0, lon0, alt0 = st["origin"]
            lat_h, lon_h = reproject(-20.0, 15.0, lat0, lon0)
            assert gcs.command(m.sysid, 179, 0, 0, 0, 0, lat_h, lon_h, alt0 + 1.0) == 0
            st = m.ctl.status()
            home_n, home_e = project(st["home"]["lat"], st["home"]["lon"], lat0, lon0)
            # home moved (COMMAND_LONG carries lat/lon as float32: ~0.1 m), the origin not
            assert math.hypot(home_n + 20.0, home_e - 15.0) < 0.3
            assert st["origin"] == [lat0, lon0, alt0]
            truth_n, truth_e = project(P1[0], P1[1], lat0, lon0)
            mission = _p1_mission(tmp_path)

            # GPS_GLOBAL_ORIGIN never arrives: home moved back by its own x, y, z
            fly_port = free_udp_port()
            with OriginRelay(m.client_port, fly_port, m.sysid) as relay:
                rc, out, err = finish(start_fly(mission, fly_port, tmp_path, name="never"), 90)
                assert rc == 0, err[-2000:]
                assert relay.dropped > 0 and relay.passed == 0
            assert "no GPS_GLOBAL_ORIGIN within 3 s: the local origin is HOME_POSITION" in err
            assert "local origin (HOME_POSITION moved back by its local x, y, z)" in err
            n, e = _planned_p1(tmp_path / "never.csv")
            assert math.hypot(n - truth_n, e - truth_e) < 0.1, (n, e, truth_n, truth_e)
            # home moved again at arming (to where the vehicle stood), the origin did not
            st = m.ctl.wait(lambda s: not s["armed"], 20.0, "disarmed")
            home_n, home_e = project(st["home"]["lat"], st["home"]["lon"], lat0, lon0)
            assert math.hypot(home_n, home_e) < 2.0, (home_n, home_e)
            assert st["origin"] == [lat0, lon0, alt0]

            # GPS_GLOBAL_ORIGIN late (the first 1.5 s of the flight's requests are lost)
            fly_port = free_udp_port()
            with OriginRelay(m.client_port, fly_port, m.sysid) as relay:
                fly = start_fly(mission, fly_port, tmp_path, name="late")
                time.sleep(1.5)
                relay.drop_origin = False
                assert relay.climbed.wait(60), "never climbed"
                # PX4 resets its EKF origin 5 m north: the waypoints' frame is gone
                lat_r, lon_r = reproject(5.0, 0.0, lat0, lon0)
                relay.send_origin(lat_r, lon_r, alt0)
                rc, out, err = finish(fly, 60)
                assert relay.passed > 0
            assert rc == 5, err[-2000:]
            assert "local origin (GPS_GLOBAL_ORIGIN)" in err and "HOME_POSITION" not in err
            moved = re.search(r"the local origin moved (\d+\.\d+) m", err)
            assert moved is not None and 4.9 < float(moved.group(1)) < 5.1, err[-2000:]
            assert "Traceback" not in err
            n, e = _planned_p1(tmp_path / "late.csv")
            assert math.hypot(n - truth_n, e - truth_e) < 0.1, (n, e, truth_n, truth_e)
            st = m.ctl.wait(lambda s: s["mode"] == "AUTO.LOITER", 5.0, "Hold")
            assert st["armed"] and not st["landed"]
            stopped = st["offboard_setpoint_t"]
            time.sleep(0.3)
            assert m.ctl.status()["offboard_setpoint_t"] == stopped   # nothing sent since
        finally:
            gcs.close()


# ---------------------------------------------------------------------- loop delay

def _measured_ms(err: str) -> float:
    m = re.search(r"loop delay: (\d+) ms of vehicle time \(TIMESYNC", err)
    assert m is not None, err[-2000:]
    return float(m.group(1))


def _armed_ever(st: dict[str, Any]) -> bool:
    return any(c["command"] == 400 and c["params"][0] == 1.0 and c["result"] == 0
               for c in st["commands_since_boot"]) or st["armed"]


@pytest.mark.e2e
def test_a_slow_link_from_the_start_is_refused_before_offboard(tmp_path: Path) -> None:
    """270 ms and then 300 ms each way (vehicle time): the TIMESYNC answers name their
    requests, so a late answer is never taken for a fast one; the measured delay is at
    least the link's round trip and ``ibsmc-fly`` refuses before OFFBOARD, never armed."""
    with px4_mock(tmp_path, 63, 2.0, "--link-offboard", "latency=270ms") as m:
        for one_way_ms in (270, 300):
            if one_way_ms == 300:
                m.ctl.fault("link,latency=300ms,link=offboard")
            fly = start_fly(hover_mission(tmp_path), m.client_port, tmp_path,
                            name=f"slow{one_way_ms}")
            rc, out, err = finish(fly, 90)
            st = m.ctl.status()
            assert rc == 5, err[-2000:]
            measured = _measured_ms(err)
            assert 2 * one_way_ms <= measured <= 2 * one_way_ms + 300, measured
            assert f"loop delay {measured:.0f} ms exceeds the 170 ms" in err
            assert "Traceback" not in err
            assert not _armed_ever(st)
            assert "OFFBOARD" not in [e["mode"] for e in st["nav_events"]]


@pytest.mark.e2e
def test_300ms_added_mid_flight_stops_streaming_and_holds(tmp_path: Path) -> None:
    """Airborne on a hover, the link gains 300 ms each way: the in-flight TIMESYNC
    answers show the delay, and after DELAY_GRACE_S over the gains' 170 ms ``ibsmc-fly``
    stops streaming and commands Hold, within 2 s of vehicle time of the change; the
    vehicle never climbs past the mission's max_height_m (5 m)."""
    truth = tmp_path / "truth.csv"
    with px4_mock(tmp_path, 64, 1.0, "--truth", str(truth), "--truth-rate", "20") as m:
        fly = start_fly(hover_mission(tmp_path, hold_s=20.0), m.client_port, tmp_path)
        try:
            m.ctl.wait(lambda s: s["armed"] and -s["truth"]["p"][2] > 2.7, 60.0, "the climb")
            m.ctl.fault("link,latency=300ms,link=offboard")
            t_fault = m.ctl.status()["t"]
            rc, out, err = finish(fly, 60)
            st = m.ctl.wait(lambda s: s["mode"] == "AUTO.LOITER", 10.0, "Hold")
        finally:
            if fly.poll() is None:
                fly.kill()
                fly.wait()
    assert rc == 3, err[-2000:]
    assert "FAILSAFE: loop delay" in err and "over the 170 ms the gains" in err
    assert "Hold accepted by the vehicle" in err
    t_hold = next(e["t"] for e in st["nav_events"] if e["mode"] == "AUTO.LOITER"
                  and e["t"] > t_fault)
    print(f"300 ms added at t={t_fault:.2f} s: Hold at t={t_hold:.2f} s "
          f"(+{t_hold - t_fault:.2f} s)")
    assert t_hold - t_fault <= 2.0
    rows = [r for r in csv.DictReader(truth.read_text().splitlines())
            if float(r["time_s"]) >= t_fault]
    top = max(-float(r["down_m"]) for r in rows)
    print(f"highest after the change: {top:.2f} m")
    assert top <= 5.0


# ---------------------------------------------------------------- touchdown, records

def _tilt_deg(r: dict[str, Any]) -> float:
    c = math.cos(r["roll_sp_rad"]) * math.cos(r["pitch_sp_rad"])
    return math.degrees(math.acos(max(-1.0, min(1.0, c))))


@pytest.mark.e2e
def test_touchdown_tilt_is_limited_to_mpc_tiltmax_lnd_and_level_once_landed(
        tmp_path: Path) -> None:
    """GPS noise on (the estimate still reads tens of centimetres up when the vehicle is
    down): in the last metre of the descent the commanded tilt stays within PX4's
    MPC_TILTMAX_LND, read from the vehicle (here set to 8 deg), and after touchdown the
    setpoint is level at zero thrust until disarmed."""
    with px4_mock(tmp_path, 65, 3.0, "--gps-noise", "on", "--param",
                  "MPC_TILTMAX_LND=8") as m:
        rc, out, err = finish(start_fly(hover_mission(tmp_path, hold_s=2.0), m.client_port,
                                        tmp_path), 90)
    assert rc == 0, err[-2000:]
    assert "MPC_TILTMAX_LND 8" in err
    log = read_flight_log(tmp_path / "fly.csv")
    ground = float(log.metadata["start_ned"][2])
    landed_at = next(i for i, r in enumerate(log.rows) if r["phase"] == "landed")
    last_metre = [r for r in log.rows[:landed_at]
                  if r["phase"] == "land" and ground - r["down_m"] < 1.0]
    assert len(last_metre) > 20
    worst = max(_tilt_deg(r) for r in last_metre)
    print(f"largest commanded tilt in the last metre: {worst:.2f} deg "
          f"({len(last_metre)} rows)")
    assert worst <= 8.0 + 0.01          # the logged quaternion rounds (float32)
    after = log.rows[landed_at:]
    assert after and all(r["phase"] == "landed" for r in after)
    assert all(_tilt_deg(r) == 0.0 and r["thrust_sp_norm"] == 0.0 for r in after)


@pytest.mark.e2e
def test_rows_after_a_takeover_are_not_tracking(tmp_path: Path) -> None:
    """A ground station switches the vehicle to Hold mid-hover. PX4 reports its mode at
    1 Hz, so ibsmc-fly learns of it up to a second later: the rows it logged meanwhile
    were flown by PX4's Hold and are logged as ``failsafe``, none as tracking; the
    waypoint it never reached in order is not passed."""
    with px4_mock(tmp_path, 66, 3.0, gcs=True, lockstep=True) as m:
        assert m.gcs_remote is not None
        gcs = RawClient(m.gcs_remote, (LOCAL, m.gcs_port))
        try:
            fly = start_fly(hover_mission(tmp_path, hold_s=20.0), m.client_port, tmp_path)
            m.ctl.wait(lambda s: s["armed"] and -s["truth"]["p"][2] > 2.5, 60.0, "the climb")
            time.sleep(0.5)
            assert gcs.command(m.sysid, 176, 1, 4, 3) == 0        # DO_SET_MODE Hold
            rc, out, err = finish(fly, 60)
            st = m.ctl.status()
        finally:
            gcs.close()
    assert rc == 5, err[-2000:]
    t_hold = next(e["t"] for e in st["nav_events"] if e["mode"] == "AUTO.LOITER"
                  and e["t"] > 1.0)
    log = read_flight_log(tmp_path / "fly.csv")
    after = [r for r in log.rows if r["time_s"] > t_hold + 0.05]
    assert after, "no row after the switch: nothing to check"
    assert {r["phase"] for r in after} == {"failsafe"}, sorted({r["phase"] for r in after})
    res = json.loads((tmp_path / "fly.json").read_text())
    assert res["summary"]["phases"]["failsafe"] >= 2
