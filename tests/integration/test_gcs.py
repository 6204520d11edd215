"""ibsmc-gcs: status decoding, link health, warnings, screen, recording, aborts.

Pure parts are tested directly; aborts run against a scripted vehicle on a real UDP
socket (so refusals and sequence gaps can be made on purpose); the live view runs in a
pseudo-terminal against the real mock (``python -m sitl_mock``); the end-to-end test
flies ``ibsmc-fly`` on the mock while the ground station watches and then aborts.
"""

from __future__ import annotations

import asyncio
import contextlib
import csv
import json
import math
import os
import signal
import socket
import subprocess
import sys
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import pytest
from _mockproc import mock_process

from ibsmc_offboard.errors import LinkTimeout, UsageError
from ibsmc_offboard.flightlog import PHASES
from ibsmc_offboard.gcs import (
    RECORD_COLUMNS,
    Abort,
    GcsConfig,
    GroundStation,
    IbStatus,
    LinkMonitor,
    TelemetryRecorder,
    VehicleView,
    WarningLimits,
    apply_status,
    record_row,
    render,
    run_abort,
    status_line,
    warnings,
)
from ibsmc_offboard.mavlink.codec import MavCodec
from ibsmc_offboard.mavlink.px4 import MavState, PX4Mode, reported_base_mode
from ibsmc_offboard.publish import PHASE_CODES, phase_code, phase_name, status_messages
from ibsmc_offboard.simproc import free_udp_port

VENV_BIN = Path(sys.executable).parent
LOCAL = "127.0.0.1"


# ----------------------------------------------------------------- publish <-> decode


def test_status_messages_round_trip_through_the_codec() -> None:
    fly = MavCodec(255, 190)
    gcs = MavCodec(245, 190)
    msgs = status_messages(fly.mav, 123456, "track", (0.25, -0.5, 0.125), (10.0, -20.0, -5.0))
    assert [m.get_type() for m in msgs] == ["NAMED_VALUE_FLOAT", "NAMED_VALUE_FLOAT",
                                            "DEBUG_VECT", "DEBUG_VECT"]
    wire = b"".join(fly.encode(m) for m in msgs)
    assert 100 < len(wire) <= 144    # the documented cost of one publication
    st = IbStatus()
    for m in gcs.decode(wire, datagram=True):
        assert apply_status(st, m.get_type(), m.to_dict(), 7.0,
                            (m.get_srcSystem(), m.get_srcComponent()))
    assert st.phase == "track" and st.phase_code == 2
    assert st.err_ned_m == (0.25, -0.5, 0.125)
    assert st.err3d_m == pytest.approx(math.sqrt(0.25**2 + 0.5**2 + 0.125**2), rel=1e-6)
    assert st.sp_ned_m == (10.0, -20.0, -5.0)
    assert st.time_boot_ms == 123456 and st.source == (255, 190) and st.messages == 4
    assert st.err_time_boot_ms == st.err3d_time_boot_ms == st.sp_time_boot_ms == 123456
    assert st.age_s(8.5) == pytest.approx(1.5)


def test_status_messages_never_send_non_finite_values() -> None:
    fly = MavCodec(255, 190)
    msgs = status_messages(fly.mav, 10, "preflight", (math.nan, 0.0, 0.0),
                           (math.inf, 0.0, 0.0))
    assert [m.get_type() for m in msgs] == ["NAMED_VALUE_FLOAT"]
    assert msgs[0].value == 0.0


def test_every_flight_phase_has_a_stable_code() -> None:
    assert set(PHASE_CODES) == set(PHASES)
    assert PHASE_CODES == {"preflight": 0, "takeoff": 1, "track": 2, "hold": 3, "land": 4,
                           "landed": 5, "failsafe": 6}
    for p in PHASES:
        assert phase_name(float(phase_code(p))) == p
    assert phase_code("cruise") == -1 and phase_name(9.0) == "?(9)"


def test_mavsdk_json_fields_decode_too() -> None:
    st = IbStatus()
    assert apply_status(st, "NAMED_VALUE_FLOAT",
                        {"name": "ib_err3d", "time_boot_ms": 5, "value": 0.5}, 1.0)
    assert not apply_status(st, "NAMED_VALUE_FLOAT",
                            {"name": "other", "time_boot_ms": 5, "value": 0.5}, 1.0)
    assert not apply_status(st, "DEBUG_VECT", {"name": "ib_err"}, 1.0)   # fields missing
    assert st.err3d_m == 0.5 and st.messages == 1


# ----------------------------------------------------------------------- link health


def test_link_monitor_counts_sequence_gaps_rates_and_age() -> None:
    lm = LinkMonitor(window_s=2.0)
    seq = 250
    t = 0.0
    for i in range(100):           # 50 Hz, one message lost every 10th, wrapping at 255
        if i % 10 != 9:
            lm.message("ATTITUDE", 1, 1, seq & 0xFF, t)
        seq += 1
        t += 0.02
    lm.message("NAMED_VALUE_FLOAT", 255, 190, 7, t, count_drops=False)
    lm.message("NAMED_VALUE_FLOAT", 255, 190, 90, t, count_drops=False)  # not ours
    assert lm.drops == 9                 # the 10th lost one is still unseen
    assert lm.drop_fraction == pytest.approx(9 / 99)
    assert lm.rates(t)["ATTITUDE"] == pytest.approx(45.0, abs=1.0)
    assert lm.age_s(t + 0.5) == pytest.approx(0.5)
    lm.message("ATTITUDE", 1, 1, (seq - 5) & 0xFF, t)    # old/duplicate: not a drop
    assert lm.drops == 9


def test_heartbeats_are_counted_per_sender() -> None:
    """The autopilot and ibsmc-fly (its onboard controller: the same system id,
    component 191) beat at 1 Hz each: the view shows 1/s for each, never 2/s for the
    system, and a sender that went silent drops to 0."""
    lm = LinkMonitor(window_s=2.0)
    for i in range(10):
        lm.heartbeat(1, 1, 2, i * 1.0)
        if i < 5:
            lm.heartbeat(1, 191, 18, i * 1.0 + 0.5)
    rates = lm.heartbeat_rates(9.0)
    assert rates[(1, 1)] == pytest.approx(1.0)
    assert rates[(1, 191)] == 0.0
    v = _flying_view()
    screen = "\n".join(render(v, lm, IbStatus(), 9.0, "udp://:14550"))
    assert "heartbeats per sender  1/1 quadrotor 1.0/s  1/191 onboard 0.0/s" in screen
    assert "HEARTBEAT" not in screen


# ----------------------------------------------------------------- warnings and screen


def _flying_view(mode: PX4Mode = PX4Mode.OFFBOARD, status: int = MavState.ACTIVE
                 ) -> VehicleView:
    v = VehicleView(system_id=1, found=True, gps_fix=3, gps_sats=12, battery_pct=80.0)
    v.heartbeat(int(mode), reported_base_mode(mode, True), int(status), 0.0)
    return v


def _ib(phase: str, now: float) -> IbStatus:
    st = IbStatus()
    apply_status(st, "NAMED_VALUE_FLOAT", {"name": "ib_phase", "time_boot_ms": 1,
                                           "value": float(phase_code(phase))}, now)
    return st


def test_warnings_plain_and_specific() -> None:
    lm = LinkMonitor()
    lm.message("HEARTBEAT", 1, 1, 0, 10.0)
    assert warnings(_flying_view(), lm, _ib("track", 10.0), 10.5) == []
    w = warnings(_flying_view(), lm, _ib("track", 10.0), 13.0)
    assert w[0] == "LINK STALE: nothing from the vehicle for 3.0 s"
    assert "ibsmc-fly silent for 3.0 s" in w
    assert warnings(_flying_view(), lm, _ib("track", 13.0), 13.0,
                    WarningLimits(stale_s=5.0)) == []
    w = warnings(_flying_view(PX4Mode.AUTO_RTL, MavState.CRITICAL), lm, _ib("track", 10),
                 10.1)
    assert w == ["FAILSAFE: the vehicle reports a failsafe (status CRITICAL)",
                 "FAILSAFE MODE: vehicle in AUTO.RTL"]
    w = warnings(_flying_view(PX4Mode.POSCTL), lm, _ib("track", 10.0), 10.1)
    assert w and w[0].startswith("OFFBOARD ENDED: vehicle in POSCTL while ibsmc-fly reports "
                                 "track")
    v = _flying_view(PX4Mode.AUTO_LAND)
    assert warnings(v, lm, _ib("land", 10.0), 10.1) == []   # the flight's own landing
    v.commanded_mode = int(PX4Mode.AUTO_LAND)                # our abort: no alarm
    assert warnings(v, lm, _ib("track", 10.0), 10.1) == []
    v = _flying_view()
    v.battery_pct = 20.0
    assert warnings(v, lm, _ib("track", 10.0), 10.1) == ["BATTERY LOW: 20 %"]
    v.battery_pct = 9.0
    assert warnings(v, lm, _ib("track", 10.0), 10.1) == ["BATTERY CRITICAL: 9 %"]
    v = _flying_view()
    v.gps_fix = 1
    assert warnings(v, lm, _ib("failsafe", 10.0), 10.1) == ["ibsmc-fly reports FAILSAFE",
                                                          "GPS: no fix"]


def test_render_holds_every_field() -> None:
    v = _flying_view()
    v.lat_deg, v.lon_deg, v.alt_amsl_m, v.rel_alt_m = 24.9683, 121.1903, 105.0, 5.0
    v.north_m, v.east_m, v.down_m = 1.5, -2.5, -5.0
    v.vn_m_s, v.ve_m_s, v.vd_m_s = 3.0, 4.0, 0.0
    v.battery_v, v.battery_pct = 15.8, 62.0
    v.heartbeat(int(PX4Mode.AUTO_LAND), reported_base_mode(PX4Mode.AUTO_LAND, True), 4, 1.0)
    lm = LinkMonitor()
    for i in range(20):
        lm.message("ATTITUDE", 1, 1, i, 1.0 + i * 0.05)
    ib = _ib("track", 1.9)
    apply_status(ib, "DEBUG_VECT", {"name": "ib_err", "time_usec": 1000, "x": 0.1,
                                    "y": -0.2, "z": 0.05}, 1.9)
    apply_status(ib, "NAMED_VALUE_FLOAT", {"name": "ib_err3d", "time_boot_ms": 1,
                                           "value": 0.229}, 1.9)
    screen = "\n".join(render(v, lm, ib, 2.0, "udp://:14550"))
    for text in ("MODE     AUTO.LAND", "ARMED", "modes    OFFBOARD > AUTO.LAND",
                 "3D fix, 12 sats", "lat   24.9683000", "lon  121.1903000",
                 "N     1.50  E    -2.50  D    -5.00 m", "height   5.00 m",
                 "speed  5.00 m/s", "BATTERY  15.80 V   62.0 %", "msg/s", "drops 0",
                 "last 0.05 s ago", "IB-SMC   phase track", "error 3-D  0.229 m",
                 "N  0.100 E -0.200 D  0.050", "keys: h hold   l land"):
        assert text in screen, text
    assert "WARNING" in screen       # AUTO.LAND while ibsmc-fly says track
    line = status_line(v, lm, ib, 2.0)   # the one-line form, for a pipe or a log
    assert "\n" not in line
    for text in ("| AUTO.LAND | ARMED |", "NED 1.50 -2.50 -5.00 m", "speed 5.00 m/s",
                 "bat 62 %", "ib track err 0.229 m", "WARNING FAILSAFE MODE: vehicle in "
                 "AUTO.LAND"):
        assert text in line, text


def test_recorder_writes_header_and_flushes(tmp_path: Path) -> None:
    path = tmp_path / "rec" / "gcs.csv"
    rec = TelemetryRecorder(path, {"url": "udp://:14550"}, flush_period_s=0.0)
    v = _flying_view()
    ib = _ib("track", 1.0)
    rec.write(record_row(v, LinkMonitor(), ib, 2.0, 1.0))
    lines = path.read_text().splitlines()      # readable before close: flushed
    assert lines[0].startswith("# {") and lines[1] == ",".join(RECORD_COLUMNS)
    row = next(csv.DictReader(lines[1:]))
    assert row["mode"] == "OFFBOARD" and row["armed"] == "1" and row["ib_phase"] == "track"
    assert float(row["time_s"]) == 1.0 and float(row["unix_time_s"]) > 1.7e9
    rec.close()
    with pytest.raises(UsageError, match="cannot record"):
        TelemetryRecorder(tmp_path / "rec" / "gcs.csv" / "x.csv", {})


def test_config_rejects_bad_values() -> None:
    with pytest.raises(UsageError, match="bad link URL"):
        GcsConfig(url="udp:14550")
    with pytest.raises(UsageError, match="at least 2 Hz"):
        GcsConfig(refresh_hz=1.0)
    with pytest.raises(UsageError, match="unknown abort"):
        Abort.parse("loiter")
    assert Abort.parse("RTL").mode is PX4Mode.AUTO_RTL


# -------------------------------------------------------------- a scripted vehicle


class ScriptedVehicle(asyncio.DatagramProtocol):
    """A minimal PX4-looking vehicle on a GCS link: heartbeats, a few streams, and the
    DO_SET_MODE answers it is told to give. It skips sequence numbers on request."""

    def __init__(self, refuse: set[int] | None = None, skip_every: int = 0) -> None:
        self.codec = MavCodec(3, 1)
        self.mode = PX4Mode.OFFBOARD
        self.refuse = refuse or set()
        self.skip_every = skip_every
        self.sent = 0
        self.peer: tuple[str, int] | None = None
        self.transport: asyncio.DatagramTransport | None = None
        self.commands: list[tuple[int, float, float, float]] = []

    def connection_made(self, transport: Any) -> None:
        self.transport = transport

    def send(self, msg: Any) -> None:
        if self.transport is None or self.peer is None:
            return
        self.sent += 1
        if self.skip_every and self.sent % self.skip_every == 0:
            self.codec.mav.seq = (self.codec.mav.seq + 1) % 256    # a "lost" message
        self.transport.sendto(self.codec.encode(msg), self.peer)

    def datagram_received(self, data: bytes, addr: Any) -> None:
        self.peer = (addr[0], addr[1])
        for m in self.codec.decode(data, datagram=True):
            if m.get_type() != "COMMAND_LONG":
                continue
            result = 0
            if m.command == 176:
                self.commands.append((m.command, m.param1, m.param2, m.param3))
                if int(m.param3) in self.refuse:
                    result = 1
                    self.send(self.codec.mav.statustext_encode(
                        4, b"Switching to this mode is currently not available"))
                else:
                    self.mode = PX4Mode((int(m.param2) << 16) | (int(m.param3) << 24))
            self.send(self.codec.mav.command_ack_encode(m.command, result))

    async def stream(self, stop: asyncio.Event) -> None:
        t = 0
        while not stop.is_set():
            if t % 20 == 0:
                self.send(self.codec.mav.heartbeat_encode(
                    2, 12, reported_base_mode(self.mode, True), int(self.mode), 4))
            self.send(self.codec.mav.attitude_encode(t * 10, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0))
            t += 1
            await asyncio.sleep(0.01)


@contextlib.asynccontextmanager
async def scripted_vehicle(**kw: Any) -> Any:
    loop = asyncio.get_running_loop()
    veh = ScriptedVehicle(**kw)
    transport, _ = await loop.create_datagram_endpoint(lambda: veh, local_addr=(LOCAL, 0))
    stop = asyncio.Event()
    task = asyncio.create_task(veh.stream(stop))
    try:
        yield veh, transport.get_extra_info("sockname")[1]
    finally:
        stop.set()
        await task
        transport.close()


def test_abort_accepted_refused_and_drops_on_a_scripted_vehicle() -> None:
    async def main() -> None:
        async with scripted_vehicle(refuse={5}, skip_every=25) as (veh, port):
            cfg = GcsConfig(url=f"udpout://{LOCAL}:{port}", abort=Abort.LAND, timeout_s=5)
            async with GroundStation(cfg) as gs:
                assert await gs.wait_vehicle(5.0)
                assert gs.view.system_id == 3
                ok = await gs.set_mode(Abort.LAND)
                assert ok.accepted and ok.confirmed_mode == "AUTO.LAND"
                assert ok.describe() == "land (AUTO.LAND): ACCEPTED, vehicle now in AUTO.LAND"
                bad = await gs.set_mode(Abort.RTL)
                assert bad.result == 1 and not bad.accepted
                assert bad.describe() == ("rtl (AUTO.RTL): refused: TEMPORARILY_REJECTED "
                                          "(Switching to this mode is currently not "
                                          "available)")
                assert gs.view.mode == "AUTO.LAND"
                assert gs.view.mode_history == ["OFFBOARD", "AUTO.LAND"]
                # one message in 25 "lost": the monitor sees the gaps
                while gs.link_monitor.counted < 100:
                    await asyncio.sleep(0.05)
                assert gs.link_monitor.drops >= 3
                assert gs.link_monitor.drop_fraction == pytest.approx(1 / 25, abs=0.015)
                screen = "\n".join(gs.screen())
                assert "refused: TEMPORARILY_REJECTED" in screen
            assert veh.commands[:2] == [(176, 1.0, 4.0, 6.0), (176, 1.0, 4.0, 5.0)]

    asyncio.run(asyncio.wait_for(main(), 30))


def test_one_shot_abort_without_a_vehicle_times_out() -> None:
    port = free_udp_port()
    cfg = GcsConfig(url=f"udp://{LOCAL}:{port}", abort=Abort.HOLD, timeout_s=0.5)
    with pytest.raises(LinkTimeout, match=f"no vehicle heard on udp://{LOCAL}:{port}"):
        asyncio.run(run_abort(cfg))


def test_abort_console_script_exit_codes() -> None:
    async def main() -> tuple[subprocess.CompletedProcess[str], ...]:
        async with scripted_vehicle(refuse={5}) as (_veh, port):
            out = []
            for action in ("hold", "rtl"):
                proc = await asyncio.create_subprocess_exec(
                    str(VENV_BIN / "ibsmc-gcs"), "--connect", f"udpout://{LOCAL}:{port}",
                    "--abort", action, "--timeout", "5", stdout=subprocess.PIPE,
                    stderr=subprocess.PIPE)
                so, se = await asyncio.wait_for(proc.communicate(), 20)
                assert proc.returncode is not None
                out.append(subprocess.CompletedProcess([], proc.returncode, so.decode(),
                                                       se.decode()))
            return tuple(out)

    hold, rtl = asyncio.run(main())
    assert hold.returncode == 0, hold
    assert hold.stdout.strip() == ("ibsmc-gcs: hold (AUTO.LOITER): ACCEPTED, vehicle now in "
                                   "AUTO.LOITER")
    assert rtl.returncode == 4, rtl
    assert "refused: TEMPORARILY_REJECTED" in rtl.stdout
    assert "Traceback" not in hold.stderr + rtl.stderr
    bad = subprocess.run([str(VENV_BIN / "ibsmc-gcs"), "--connect", "bogus"],
                         capture_output=True, text=True, timeout=20)
    assert bad.returncode == 2 and bad.stderr.strip().startswith("ibsmc-gcs: bad link URL")
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as held:   # a live view, say
        held.bind((LOCAL, 0))
        port = held.getsockname()[1]
        busy = subprocess.run([str(VENV_BIN / "ibsmc-gcs"), "--connect",
                               f"udp://{LOCAL}:{port}", "--abort", "land"],
                              capture_output=True, text=True, timeout=20)
    assert busy.returncode == 3
    assert len(busy.stderr.strip().splitlines()) == 1
    assert "cannot listen" in busy.stderr and "another ground station" in busy.stderr


@pytest.mark.parametrize("sigint", ["default", "ignored"])
def test_live_view_waits_for_a_vehicle_and_ctrl_c_restores_the_terminal(sigint: str) -> None:
    """``ignored``: started with SIGINT ignored (as a non-interactive shell starts a
    background job), Ctrl-C in its terminal still stops the view: it handles the signal
    itself once its screen is up."""
    import pexpect

    def ignore_sigint() -> None:
        signal.signal(signal.SIGINT, signal.SIG_IGN)

    port = free_udp_port()
    # PYTHONFAULTHANDLER: should the Ctrl-C not end it, SIGABRT prints where every thread
    # of it was (once, beside two CPU hogs, the screen was not given back within 15 s)
    child = pexpect.spawn(str(VENV_BIN / "ibsmc-gcs"), ["--connect", f"udp://{LOCAL}:{port}"],
                          dimensions=(30, 100), encoding="utf-8", timeout=15,
                          env=dict(os.environ, PYTHONFAULTHANDLER="1"),
                          preexec_fn=ignore_sigint if sigint == "ignored" else None)
    try:
        child.expect(r"\x1b\[\?1049h")                        # alternate screen
        child.expect(rf"waiting for a vehicle on udp://{LOCAL}:{port} \.\.\.")
        child.expect("IB-SMC   not heard")
        child.expect("keys: h hold")
        child.send("l")                                      # no vehicle: said, no crash
        child.expect(r"land \(AUTO.LAND\): not sent: no vehicle found yet")
        child.sendintr()
        try:
            child.expect(r"\x1b\[\?25h\x1b\[\?1049l")          # cursor and screen back
        except pexpect.TIMEOUT:
            child.kill(signal.SIGABRT)
            with contextlib.suppress(pexpect.ExceptionPexpect):
                child.expect(pexpect.EOF, timeout=10)
            raise AssertionError("Ctrl-C did not give the terminal back in 15 s; where it "
                                 f"was:\n{child.before[-6000:]}") from None
        child.expect(pexpect.EOF)
    finally:
        child.close(force=True)
    assert child.exitstatus == 130


# ------------------------------------------------------------- against the real mock


# Instances 0-4 belong to the flight tests and 5-9 to the mock's (tests/_mockproc.py);
# the ground-station tests use 20 and 21 (system ids 21, 22), and every port, local and
# remote, is a free ephemeral one chosen here, so nothing of theirs (nor a real GCS on
# 14550) is in the way.
GCS_INSTANCE_LIVE = 20
GCS_INSTANCE_E2E = 21


def _mock_ports() -> tuple[list[str], int, int]:
    """Mock options putting both links on free ports: (args, gcs port, offboard port)."""
    gcs_port, off_port = free_udp_port(), free_udp_port()
    args = ["--gcs-port", str(free_udp_port()), "--gcs-remote-port", str(gcs_port),
            "--offboard-port", str(free_udp_port()), "--offboard-remote-port", str(off_port)]
    return args, gcs_port, off_port


@pytest.fixture
def mock_live(tmp_path: Path) -> Iterator[tuple[int, int]]:
    """The mock on instance 20, GCS link sending to a free port: (system id, gcs port)."""
    args, gcs_port, _off_port = _mock_ports()
    with mock_process(tmp_path, GCS_INSTANCE_LIVE, 5.0, *args) as mock:
        yield mock.sysid, gcs_port


@pytest.mark.e2e
def test_live_view_in_a_pseudo_terminal_against_the_mock(
        mock_live: tuple[int, int], tmp_path: Path) -> None:
    import pexpect

    sysid, port = mock_live
    rec = tmp_path / "gcs.csv"
    child = pexpect.spawn(str(VENV_BIN / "ibsmc-gcs"),
                          ["--connect", f"udp://{LOCAL}:{port}", "--record", str(rec)],
                          dimensions=(40, 120), encoding="utf-8", timeout=20)
    try:
        child.expect(rf"vehicle {sysid} ")
        child.expect(r"GPS      3D fix, \d+ sats")
        child.expect(r"BATTERY  +\d+\.\d+ V")
        child.expect(r"LINK +\d+\.\d msg/s  last \d\.\d\d s ago  drops \d+")
        child.expect(r"keys: h hold")
        time.sleep(1.0)
        child.send("h")
        child.expect(r"hold \(AUTO.LOITER\): ACCEPTED, vehicle now in AUTO.LOITER")
        child.expect(r"MODE     AUTO.LOITER")
        child.send("q")
        child.expect(pexpect.EOF)
    finally:
        child.close(force=True)
    assert child.exitstatus == 0
    rows = list(csv.DictReader(rec.read_text().splitlines()[1:]))
    assert len(rows) >= 5 and rows[-1]["mode"] == "AUTO.LOITER"
    assert any(math.isfinite(float(r["lat_deg"])) for r in rows)


ROOT = Path(__file__).resolve().parents[2]
STADIUM = ROOT / "missions" / "stadium.yaml"


def _error_by_time(log_path: Path) -> dict[int, tuple[float, float, float]]:
    from ibsmc_offboard.flightlog import read_flight_log

    out: dict[int, tuple[float, float, float]] = {}
    for r in read_flight_log(log_path).rows:
        out[int(r["time_boot_ms"])] = (r["north_d_m"] - r["north_m"],
                                       r["east_d_m"] - r["east_m"],
                                       r["down_d_m"] - r["down_m"])
    return out


@pytest.mark.e2e
def test_e2e_gcs_watches_ibsmc_fly_then_abort_land_stops_it(tmp_path: Path) -> None:
    """The stadium mission on the mock: the live view shows the modes and the IB-SMC's
    error (matching the flight log at the same vehicle time); ``--abort land`` lands the
    vehicle and ``ibsmc-fly`` stops with its takeover message."""
    import pexpect

    instance = GCS_INSTANCE_E2E
    ports, gcs_port, off_port = _mock_ports()
    truth = tmp_path / "truth.csv"
    flight_log = tmp_path / "flight.csv"
    rec1, rec2 = tmp_path / "gcs1.csv", tmp_path / "gcs2.csv"
    summary_json = tmp_path / "summary.json"
    gcs_exe = str(VENV_BIN / "ibsmc-gcs")
    url = f"udp://{LOCAL}:{gcs_port}"
    fly: subprocess.Popen[str] | None = None
    children: list[Any] = []

    def live_view(record: Path) -> Any:
        child = pexpect.spawn(gcs_exe, ["--connect", url, "--record", str(record)],
                              dimensions=(40, 120), encoding="utf-8", timeout=60)
        children.append(child)
        return child

    with mock_process(tmp_path, instance, 5.0, *ports, "--truth", str(truth),
                      "--truth-rate", "10"):
        try:
            live = live_view(rec1)
            live.expect(rf"vehicle {instance + 1} ")
            live.expect(r"MODE     \S+ +DISARMED")
            fly = subprocess.Popen(
                [str(VENV_BIN / "ibsmc-fly"), str(STADIUM), "--connect",
                 f"udp://{LOCAL}:{off_port}", "--log", str(flight_log),
                 "--summary-json", str(summary_json)],
                stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True, cwd=ROOT)
            live.expect(r"MODE     OFFBOARD +ARMED")
            live.expect(r"IB-SMC   phase takeoff")
            live.expect(r"IB-SMC   phase track +error 3-D +\d+\.\d+ m")
            time.sleep(1.0)
            live.expect(r"modes    (\S+ > )*OFFBOARD")
            live.send("q")
            live.expect(pexpect.EOF, timeout=15)
            live.close()
            assert live.exitstatus == 0

            ab = subprocess.run([gcs_exe, "--connect", url, "--abort", "land", "--timeout",
                                 "10"], capture_output=True, text=True, timeout=40)
            assert ab.returncode == 0, (ab.stdout, ab.stderr)
            assert ab.stdout.strip() == ("ibsmc-gcs: land (AUTO.LAND): ACCEPTED, vehicle now "
                                         "in AUTO.LAND")
            fly_out, _ = fly.communicate(timeout=20)   # "at once": seconds, not minutes
            assert fly.returncode == 5, fly_out
            assert "vehicle left OFFBOARD for AUTO.LAND" in fly_out
            assert "takeover" in fly_out

            live = live_view(rec2)
            live.expect(r"MODE     AUTO.LAND +ARMED")
            # landed and auto-disarmed; PX4 then shows the last mode one may arm in again
            # (here OFFBOARD: UserModeIntention's mode after disarming)
            live.expect(r"MODE     \S+ +DISARMED")
            live.send("q")
            live.expect(pexpect.EOF, timeout=15)
        finally:
            for child in children:
                child.close(force=True)
            if fly is not None and fly.poll() is None:
                fly.kill()
                fly.wait()

    rows1 = list(csv.DictReader(rec1.read_text().splitlines()[1:]))
    modes = [r["mode"] for r in rows1]
    assert "OFFBOARD" in modes and modes.index("OFFBOARD") > 0   # seen before and during
    phases = {r["ib_phase"] for r in rows1}
    assert {"takeoff", "track"} <= phases
    # the error the ground station shows is the flight log's, at the same vehicle time
    by_time = _error_by_time(flight_log)
    matched = 0
    for r in rows1:
        if r["ib_phase"] != "track" or not r["ib_err_time_boot_ms"]:
            continue
        t_vec, t_3d = int(r["ib_err_time_boot_ms"]), int(r["ib_err3d_time_boot_ms"])
        if t_vec not in by_time or t_3d not in by_time:
            continue
        en, ee, ed = by_time[t_vec]
        assert float(r["ib_err_n_m"]) == pytest.approx(en, abs=1e-4)
        assert float(r["ib_err_e_m"]) == pytest.approx(ee, abs=1e-4)
        assert float(r["ib_err_d_m"]) == pytest.approx(ed, abs=1e-4)
        assert float(r["ib_err3d_m"]) == pytest.approx(math.dist((0, 0, 0), by_time[t_3d]),
                                                       abs=1e-4)
        matched += 1
    assert matched >= 3
    # landed: the mock's truth ends on the ground, disarmed
    last = list(csv.DictReader(truth.read_text().splitlines()))[-1]
    assert abs(float(last["down_m"])) < 0.3
    assert last["armed"] in ("0", "False", "false")
    rows2 = list(csv.DictReader(rec2.read_text().splitlines()[1:]))
    assert rows2[0]["mode"] in ("AUTO.LAND", "--") and rows2[-1]["armed"] == "0"
    assert "AUTO.LAND" in {r["mode"] for r in rows2}

    # the report on this real (aborted) flight log: every figure, and the metrics are the
    # ones the flight itself printed
    from ibsmc_offboard.cli.report import main as report_main

    out = tmp_path / "report"
    assert report_main([str(flight_log), "--out", str(out), "--dpi", "50", "-q"]) == 0
    for name in ("fig4_track_3d", "fig5_position_error", "fig6_attitude", "fig7_thrust",
                 "fig11_position_response"):
        assert (out / f"{name}.png").stat().st_size > 1000
    assert (out / "report.html").stat().st_size > 5000
    (got,) = json.loads((out / "metrics.json").read_text()).values()
    flown = json.loads(summary_json.read_text())["summary"]
    _close(got["tracking"], flown["tracking"])
    _close(got["overall"], flown["overall"])
    for key in ("peak_tilt_deg", "thrust_min_norm", "thrust_max_norm", "duration_s",
                "flight_duration_s"):
        _close(got[key], flown[key])


def _close(a: Any, b: Any) -> None:
    if isinstance(b, dict):
        for k, v in b.items():
            _close(a[k], v)
    elif isinstance(b, float) and math.isnan(b) or b is None:
        assert a is None or (isinstance(a, float) and math.isnan(a))
    else:   # the log holds values rounded to 1e-6; the flight summarised full precision
        assert a == pytest.approx(b, rel=1e-5, abs=1e-5)
