"""The mock in a subprocess, flown by pymavlink's mavutil over real UDP: PX4's behaviour.

Heartbeat fields and custom modes, arming refusals and their reasons, offboard entry and
loss (measured in vehicle time on the mock's ground-truth CSV), commands, streams,
parameters, TIMESYNC, forwarding, and 10 000 malformed frames survived.
"""

from __future__ import annotations

import csv
import json
import math
import random
import socket
import struct
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import pytest
from _mockproc import Client, MockProc, StartMock, field_is, mock_process

from ibsmc_offboard.mavlink.px4 import float_to_param_value, param_value_to_float
from ibsmc_offboard.simproc import free_udp_port

NAN = float("nan")
HOLD, POSCTL, OFFBOARD = 50593792, 196608, 393216
ARMED = 128


@pytest.fixture(scope="module")
def idle_mock(tmp_path_factory: pytest.TempPathFactory) -> Iterator[MockProc]:
    """One mock for the tests that leave it disarmed on the ground."""
    with mock_process(tmp_path_factory.mktemp("idle"), 5, 20.0) as m:
        yield m


@pytest.fixture()
def client(idle_mock: MockProc) -> Iterator[Client]:
    c = Client(f"udpin:127.0.0.1:{idle_mock.client_port}", idle_mock.sysid)
    c.wait_type("HEARTBEAT", timeout_s=15)
    c.wait_type("HOME_POSITION", timeout_s=15)      # GPS origin set: all streams flowing
    yield c
    c.close()


# ------------------------------------------------------------------ identity, modes


def test_heartbeat_is_px4s(client: Client) -> None:
    hb = client.wait_type("HEARTBEAT", lambda m: m.system_status == 3)   # standby once ready
    assert (hb.type, hb.autopilot, hb.mavlink_version) == (2, 12, 3)   # quadrotor, PX4
    assert hb.get_srcSystem() == 6 and hb.get_srcComponent() == 1      # instance 5 -> id 6
    assert hb.base_mode == 29 and hb.custom_mode == HOLD               # AUTO.LOITER at boot
    t0 = client.t
    stamps: list[float] = []
    while len(stamps) < 4:
        client.wait_type("HEARTBEAT")
        stamps.append(client.t)
    gaps = [b - a for a, b in zip(stamps, stamps[1:], strict=False)]
    assert stamps[0] >= t0
    assert all(abs(g - 1.0) < 0.05 for g in gaps)                       # 1 Hz, vehicle time


@pytest.mark.parametrize("main, sub, custom, base", [
    (1, 0, 65536, 81), (2, 0, 131072, 81), (3, 0, 196608, 81), (6, 0, 393216, 17),
    (7, 0, 458752, 81), (5, 0, 327680, 65), (4, 2, 33816576, 29), (4, 6, 100925440, 29),
    (4, 5, 84148224, 29), (4, 3, 50593792, 29),
])
def test_do_set_mode_custom_modes(client: Client, main: int, sub: int, custom: int,
                                  base: int) -> None:
    assert client.set_mode(main, sub) == 0            # disarmed: every mode change allowed
    hb = client.mode_heartbeat(custom)
    assert hb.base_mode == base


def test_legacy_set_mode_and_unknown_modes(client: Client) -> None:
    client.mav.set_mode_send(client.target, 1, POSCTL)
    ack = client.wait_type("COMMAND_ACK", lambda m: m.command == 176)
    assert ack.result == 0
    client.mode_heartbeat(POSCTL)
    assert client.set_mode(4, 42) == 1                # no such AUTO sub mode
    assert client.set_mode(4, 3) == 0
    client.mode_heartbeat(HOLD)


def test_commands_acked_ignored_or_unsupported(client: Client) -> None:
    assert client.command(31010) == 3                 # MAV_RESULT_UNSUPPORTED
    assert client.command(400, 3.0) == 3              # ARM_DISARM param1 neither 0 nor 1
    # a command for another system id is ignored: no ACK at all (v1.16)
    client.mav.command_long_send(99, 1, 400, 0, 1, 0, 0, 0, 0, 0, 0)
    t0 = client.t
    with pytest.raises(AssertionError):
        client.wait(lambda m: m.get_type() == "COMMAND_ACK" and m.command == 400, 1.0)
    assert client.t > t0 + 2.0                        # the vehicle kept running meanwhile
    assert client.command(400, 0.0) == 0              # disarm while disarmed: accepted


def test_stream_rates_in_vehicle_time_and_message_interval(client: Client) -> None:
    counts: dict[str, int] = {}
    client.wait_sim(0.1)
    t0 = client.t

    end = t0 + 3.0
    while client.t < end:
        m = client.recv(0.02)
        if m is not None and m.get_srcSystem() == client.target:
            counts[m.get_type()] = counts.get(m.get_type(), 0) + 1
    span = client.t - t0
    for name, hz in (("ATTITUDE", 100), ("ATTITUDE_QUATERNION", 50), ("HIGHRES_IMU", 50),
                     ("GLOBAL_POSITION_INT", 50), ("LOCAL_POSITION_NED", 30),
                     ("ODOMETRY", 30), ("ALTITUDE", 10), ("TIMESYNC", 10),
                     ("EXTENDED_SYS_STATE", 5), ("SYS_STATUS", 5), ("GPS_RAW_INT", 10),
                     ("SERVO_OUTPUT_RAW", 10), ("VFR_HUD", 10)):
        assert counts.get(name, 0) / span == pytest.approx(hz, rel=0.15), name
    # ATTITUDE to 10 Hz, then back to the default
    assert client.command(511, 30, 100_000) == 0
    client.wait_sim(0.2)
    stamps: list[float] = []
    while len(stamps) < 11:
        client.wait_type("ATTITUDE")
        stamps.append(client.t)
    assert (stamps[-1] - stamps[0]) / 10 == pytest.approx(0.1, abs=0.01)
    assert client.command(511, 0, 1_000_000) == 4     # HEARTBEAT is constant: FAILED
    assert client.command(511, 30, 0) == 0            # default again
    assert client.command(511, 62, -1) == 0           # a PX4 stream without data here
    assert client.command(511, 90, 100_000) == 4      # HIL_STATE: PX4 has no such stream


def test_request_message_and_capabilities(client: Client) -> None:
    assert client.command(512, 148) == 0
    ver = client.wait_type("AUTOPILOT_VERSION")
    assert ver.capabilities & 64 and ver.capabilities & 128 and ver.capabilities & 8192
    assert ver.flight_sw_version >> 16 == (1 << 8) | 16          # v1.16
    assert client.command(512, 242) == 0
    home = client.wait_type("HOME_POSITION")
    assert home.latitude == pytest.approx(249683056, abs=200)     # the stadium's P1
    assert home.longitude == pytest.approx(1211903333, abs=200)
    assert client.command(512, 49) == 0
    origin = client.wait_type("GPS_GLOBAL_ORIGIN")
    assert origin.altitude == pytest.approx(30_000, abs=3000)     # 30 m AMSL, mm
    assert client.command(520, 1) == 0
    client.wait_type("AUTOPILOT_VERSION")
    assert client.command(512, 9999) == 2                         # not a message: DENIED


def test_parameter_protocol(client: Client) -> None:
    client.mav.param_request_list_send(client.target, 1)
    seen: dict[str, tuple[float, int]] = {}
    count = None
    end = time.monotonic() + 10
    while (count is None or len(seen) < count) and time.monotonic() < end:
        m = client.recv()
        if m is not None and m.get_type() == "PARAM_VALUE":
            seen[m.param_id] = (m.param_value, m.param_type)
            count = m.param_count
    assert count is not None and len(seen) == count > 60
    assert seen["MPC_THR_HOVER"][0] == pytest.approx(0.5, abs=1e-4)   # weight / max thrust
    for name, value in (("MPC_XY_P", 0.95), ("MPC_Z_VEL_P_ACC", 4.0), ("MC_ROLL_P", 6.5),
                        ("COM_OF_LOSS_T", 1.0), ("MIS_TAKEOFF_ALT", 2.5)):
        assert seen[name][0] == pytest.approx(value), name
    assert seen["MAV_SYS_ID"][1] == 6                                 # INT32, byte-wise
    assert param_value_to_float(seen["MAV_SYS_ID"][0], 6) == 6.0
    assert param_value_to_float(seen["COM_OBL_RC_ACT"][0], 6) == 0.0
    # set a float and an int32 one; PX4 answers with PARAM_VALUE
    client.mav.param_set_send(client.target, 1, b"COM_OF_LOSS_T", 0.5, 9)
    m = client.wait_type("PARAM_VALUE", lambda m: m.param_id == "COM_OF_LOSS_T")
    assert m.param_value == pytest.approx(0.5)
    client.mav.param_set_send(client.target, 1, b"COM_OBL_RC_ACT",
                              float_to_param_value(5, 6), 6)
    m = client.wait_type("PARAM_VALUE", lambda m: m.param_id == "COM_OBL_RC_ACT")
    assert param_value_to_float(m.param_value, 6) == 5.0
    client.mav.param_request_read_send(client.target, 1, b"MC_YAW_P", -1)
    m = client.wait_type("PARAM_VALUE", lambda m: m.param_id == "MC_YAW_P")
    assert m.param_value == pytest.approx(2.8)
    for name, value, ptype in (("COM_OF_LOSS_T", 1.0, 9), ("COM_OBL_RC_ACT", 0, 6)):
        client.mav.param_set_send(client.target, 1, name.encode(),
                                  float_to_param_value(value, ptype), ptype)
        client.wait_type("PARAM_VALUE", field_is("param_id", name))


def test_timesync_request_is_answered(client: Client) -> None:
    client.mav.timesync_send(0, 123456789)
    m = client.wait_type("TIMESYNC", lambda m: m.ts1 == 123456789)
    assert m.tc1 / 1e9 == pytest.approx(client.t, abs=0.5)          # vehicle time, ns


# --------------------------------------------------------------------- arming


def test_arming_refused_then_accepted_for_the_right_reasons(start_mock: StartMock) -> None:
    # no position estimate for the first 40 s (EKF2_REQ_GPS_H), so Hold cannot arm
    mock = start_mock(6, 10.0, "--param", "EKF2_REQ_GPS_H=40")
    c = Client(f"udpin:127.0.0.1:{mock.client_port}", mock.sysid)
    c.wait_type("HEARTBEAT")
    c.wait_sim(1.0)
    assert c.command(400, 1) == 1                                # TEMPORARILY_REJECTED
    c.wait_sim(0.2)
    assert "Navigation error: No valid position estimate" in c.texts
    assert "Arming denied: Resolve system health failures first" in c.texts
    assert c.set_mode(4, 5) == 0                                 # Return
    c.texts.clear()
    assert c.command(400, 1, 21196) == 1                         # forcing does not help
    c.wait_sim(0.2)
    assert "Mode not suitable for arming" in c.texts
    assert c.set_mode(6) == 0                                    # OFFBOARD, disarmed: ok
    c.texts.clear()
    assert c.command(400, 1) == 1
    c.wait_sim(0.2)
    assert "No offboard signal" in c.texts

    stream = c.every(0.05, lambda: c.mav.set_attitude_target_send(
        c.time_boot_ms, c.target, 1, 7, (1, 0, 0, 0), 0, 0, 0, 0.2))    # 20 Hz
    c.wait_sim(0.5, each=stream)
    assert c.command(400, 1) == 0                                # signal: armed
    c.wait_sim(1.2, each=stream)                                 # keep the signal up
    hb = c.last_heartbeat
    assert hb.base_mode == 17 + ARMED and hb.custom_mode == OFFBOARD
    assert hb.system_status == 4                                 # ACTIVE
    # PX4's land detector: thrust 0.2 by attitude setpoints on the ground is ground
    # contact but not maybe-landed (that needs MPC_MANTHR_MIN + 0.01 = 0.09 or less,
    # MulticopterLandDetector::_get_maybe_landed_state): not landed, no disarm
    assert c.command(400, 0) == 1
    c.wait_sim(0.2, each=stream)
    assert "Disarming denied: not landed" in c.texts
    idle = c.every(0.05, lambda: c.mav.set_attitude_target_send(
        c.time_boot_ms, c.target, 1, 7, (1, 0, 0, 0), 0, 0, 0, 0.0))
    c.wait_sim(1.2, each=idle)                                   # LNDMC_TRIG_TIME
    assert c.command(400, 0) == 0                                # landed: disarm ok
    c.close()


# -------------------------------------------------------------- offboard and loss


def _control(mock: MockProc, req: dict[str, str]) -> dict[str, Any]:
    """One request on the mock's JSON control channel (``--control-port``)."""
    port = int(mock.ready.split("control udp ")[1].split(",")[0].rsplit(":", 1)[1])
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.settimeout(3.0)
        s.sendto(json.dumps(req).encode(), ("127.0.0.1", port))
        return dict(json.loads(s.recv(65536)))


def _truth(path: Path) -> list[dict[str, str]]:
    with open(path, newline="") as f:
        return list(csv.DictReader(f))


def test_offboard_only_with_a_signal_and_loss_falls_back_to_position(tmp_path: Path) -> None:
    truth = tmp_path / "truth.csv"
    with mock_process(tmp_path, 7, 10.0, "--truth", str(truth), "--truth-rate", "100",
                      "--control-port", "0") as mock:
        c = Client(f"udpin:127.0.0.1:{mock.client_port}", mock.sysid)
        c.wait_type("HOME_POSITION", timeout_s=15)
        c.quiet()
        assert c.command(400, 1) == 0
        assert c.command(22, NAN, 0, 0, NAN, NAN, NAN, NAN) == 0     # NAV_TAKEOFF
        c.wait_type("EXTENDED_SYS_STATE", lambda m: m.landed_state == 2, 15)
        c.mode_heartbeat(HOLD, 15)                                   # takeoff done -> Hold
        assert c.set_mode(6) == 1                                    # armed, no signal

        def send() -> None:
            c.mav.set_attitude_target_send(c.time_boot_ms, c.target, 1, 7, (1, 0, 0, 0),
                                           0, 0, 0, 0.5)
        stream = c.every(0.05, send)                                 # 20 Hz, vehicle time
        c.wait_sim(1.0, each=stream)
        assert c.set_mode(6) == 0                                    # with a signal
        c.wait_sim(1.2, each=stream)                                 # a heartbeat or two
        hb = c.last_heartbeat
        assert hb.custom_mode == OFFBOARD and hb.base_mode == 17 + ARMED
        c.wait_sim(1.0, each=stream)
        c.drain()
        send()
        t_stop = c.t          # the mock received the last setpoint at or after this time
        hb = c.mode_heartbeat(POSCTL, 10)
        assert hb.base_mode == 81 + ARMED and hb.system_status == 5  # failsafe: CRITICAL
        c.wait_sim(3.0)
        assert "Failsafe activated" in c.texts
        c.close()
        nav = _control(mock, {"cmd": "status"})["nav_events"]
    rows = _truth(truth)
    t_switch = next(float(r["time_s"]) for r in rows
                    if r["mode"] == "POSCTL" and float(r["time_s"]) > t_stop)
    # never before COM_OF_LOSS_T (1 s) after the last setpoint the client sent (its view
    # of the clock lags when it is starved of CPU, which only makes this larger)
    assert t_switch - t_stop >= 1.0 - 0.05
    # and, by the mock's own clock, at most 0.1 s after it (the 10 Hz check)
    fs = next(e for e in nav if e["failsafe"])
    assert fs["mode"] == "POSCTL" and 1.0 <= fs["t"] - fs["last_setpoint_t"] <= 1.1 + 1e-6
    after = [r for r in rows if float(r["time_s"]) > t_switch + 1.0]
    assert after and all(-float(r["down_m"]) > 1.5 for r in after)   # Position holds it up
    assert all(float(r["down_m"]) <= 0.0 for r in rows)             # never below the ground


# ------------------------------------------------------------------ robustness


def _garbage(rng: random.Random, codec_mav: object) -> list[bytes]:
    """10 000 frames: random bytes, truncated, bad CRC, unknown ids, lying lengths."""
    good = codec_mav.heartbeat_encode(6, 8, 0, 0, 0).pack(codec_mav)  # type: ignore[attr-defined]
    frames = []
    for k in range(10_000):
        kind = k % 5
        if kind == 0:
            frames.append(bytes(rng.getrandbits(8) for _ in range(rng.randint(1, 300))))
        elif kind == 1:
            frames.append(good[: rng.randint(1, len(good) - 1)])
        elif kind == 2:
            bad = bytearray(good)
            bad[-1] ^= 0xFF
            frames.append(bytes(bad))
        elif kind == 3:
            hdr = bytes([0xFD, 4, 0, 0, k % 256, 250, 1]) + struct.pack("<I", 0xABCDE0)[:3]
            frames.append(hdr + b"\x01\x02\x03\x04" + b"\x00\x00")
        else:
            frames.append(bytes([0xFD, 255, 0, 0, 0, 250, 1, 76, 0, 0]) + bytes(40))
    return frames


def test_malformed_frames_and_bad_setpoints_never_hurt(tmp_path: Path) -> None:
    with mock_process(tmp_path, 8, 10.0) as mock:
        c = Client(f"udpin:127.0.0.1:{mock.client_port}", mock.sysid)
        c.wait_type("HOME_POSITION", timeout_s=15)
        c.quiet()
        sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        rng = random.Random(42)
        frames = _garbage(rng, c.mav)
        # 4 frames a datagram (the codec resynchronises inside a datagram too), paced so
        # the kernel's socket buffer does not drop them before the mock reads them
        for k in range(0, len(frames), 4):
            sock.sendto(b"".join(frames[k:k + 4]), ("127.0.0.1", mock.offboard_port))
            if k % 80 == 76:
                time.sleep(0.01)
                c.drain(200)
        sock.close()
        # non-finite and out-of-range setpoints
        m = c.mav
        m.set_attitude_target_send(0, c.target, 1, 7, (NAN, 0, 0, 0), 0, 0, 0, 0.5)
        m.set_attitude_target_send(0, c.target, 1, 7, (1, 0, 0, 0), 0, 0, 0, math.inf)
        m.set_attitude_target_send(0, c.target, 1, 7, (0, 0, 0, 0), 0, 0, 0, 0.5)
        m.set_attitude_target_send(0, c.target, 1, 128, (1, 0, 0, 0), 1e3, 0, 0, 0.5)
        m.set_position_target_local_ned_send(0, c.target, 1, 1, 2552, 2e4, 0, -5, 0, 0, 0,
                                             0, 0, 0, 0, 0)
        m.set_position_target_local_ned_send(0, c.target, 1, 1, 2552, 0, math.inf, -5, 0, 0,
                                             0, 0, 0, 0, 0, 0)
        m.set_position_target_local_ned_send(0, c.target, 1, 7, 2552, 0, 0, -5, 0, 0, 0,
                                             0, 0, 0, 0, 0)                 # bad frame
        # it still answers, and flies
        assert c.command(512, 148) == 0
        c.wait_type("AUTOPILOT_VERSION")
        assert c.command(400, 1) == 0
        assert c.command(22, NAN, 0, 0, NAN, NAN, NAN, NAN) == 0
        c.wait_type("GLOBAL_POSITION_INT", lambda g: g.relative_alt > 2200, 15)
        c.close()
    stopped = [ln for ln in mock.stderr().splitlines() if "stopped at" in ln]
    assert stopped, mock.stderr()
    summary = stopped[-1]
    bad = int(summary.split("frames bad ")[1].split(",")[0])
    unknown = int(summary.split("unknown id ")[1].split(",")[0])
    rejected = int(summary.split("rejected setpoints ")[1].split(",")[0])
    # every crafted frame is dropped and counted: in process the same datagrams give
    # 18 492 bad + 2 686 unknown-id events (a bad frame's bytes are rescanned)
    assert bad + unknown >= 19000
    assert unknown >= 1500                # the 2000 frames with an unknown message id
    assert rejected == 7                  # every bad setpoint


# ------------------------------------------------------------------ forwarding


def test_named_value_float_is_forwarded_to_the_gcs_link(start_mock: StartMock) -> None:
    gcs_port = free_udp_port()
    mock = start_mock(9, 10.0, "--gcs-remote-port", str(gcs_port))
    off = Client(f"udpin:127.0.0.1:{mock.client_port}", mock.sysid, source_system=42)
    gcs = Client(f"udpin:127.0.0.1:{gcs_port}", mock.sysid, source_system=255)
    off.wait_type("HEARTBEAT")
    gcs.wait_type("HEARTBEAT")
    got: dict[str, Any] = {}
    end = time.monotonic() + 10
    while len(got) < 2 and time.monotonic() < end:
        off.mav.named_value_float_send(off.time_boot_ms, b"ib_err3d", 0.125)
        off.mav.debug_vect_send(b"ib_err", off.time_boot_ms * 1000, 0.1, -0.2, 0.3)
        off.recv(0.02)
        for _ in range(5):
            m = gcs.recv(0.02)
            if m is not None and m.get_type() in ("NAMED_VALUE_FLOAT", "DEBUG_VECT"):
                got[m.get_type()] = m
    assert got["NAMED_VALUE_FLOAT"].get_srcSystem() == 42          # sender's ids kept
    assert got["NAMED_VALUE_FLOAT"].value == pytest.approx(0.125)
    assert got["DEBUG_VECT"].name == "ib_err" and got["DEBUG_VECT"].y == pytest.approx(-0.2)
    # the GCS link streams at PX4's normal-mode rates
    t0 = gcs.t
    n_att = 0
    while gcs.t < t0 + 2.0:
        m = gcs.recv(0.02)
        n_att += m is not None and m.get_type() == "ATTITUDE"
    assert n_att / (gcs.t - t0) == pytest.approx(15, rel=0.25)
    off.close()
    gcs.close()
