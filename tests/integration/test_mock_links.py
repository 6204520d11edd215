"""The mock's other links and its command line: TCP, a serial pty, the link model, the
ground-truth CSV, ``--duration`` and one-line errors. Real subprocesses, real sockets."""

from __future__ import annotations

import csv
import socket
import subprocess
import sys
import time
from pathlib import Path

import pytest
from _mockproc import ROOT, Client, StartMock

from ibsmc_offboard.simproc import free_udp_port
from sitl_mock.truth import COLUMNS


def _free_port() -> int:
    """A TCP port nobody holds (the one port picker: outside the kernel's ephemeral range,
    where TCP and UDP ports are both never handed out by the kernel itself)."""
    return free_udp_port()


def test_tcp_and_serial_links_speak_mavlink(start_mock: StartMock) -> None:
    port = _free_port()
    mock = start_mock(7, 4.0, "--tcp", str(port), "--serial")
    assert f"tcp 127.0.0.1:{port}" in mock.ready
    pty = mock.ready.split("serial ")[1].split(",")[0]
    assert pty.startswith("/dev/pts/")
    tcp = Client(f"tcp:127.0.0.1:{port}", mock.sysid)
    hb = tcp.wait_type("HEARTBEAT", timeout_s=10)
    assert hb.autopilot == 12
    assert tcp.command(512, 148) == 0
    tcp.close()
    ser = Client(pty, mock.sysid, baud=57600)
    hb = ser.wait_type("HEARTBEAT", timeout_s=10)
    assert hb.type == 2
    assert ser.command(400, 5.0) == 3                 # acknowledged on the serial link
    ser.close()


def test_a_second_tcp_client_is_refused_and_the_first_keeps_the_link(start_mock: StartMock) -> None:
    port = _free_port()
    mock = start_mock(7, 4.0, "--tcp", str(port))
    first = Client(f"tcp:127.0.0.1:{port}", mock.sysid)
    first.wait_type("HEARTBEAT", timeout_s=10)
    assert first.command(512, 148) == 0               # talking: it has the link
    with socket.create_connection(("127.0.0.1", port), timeout=5) as stranger:
        stranger.sendall(b"\xfd\x09\x00\x00\x00\xc8\xbe" + bytes(14))
        stranger.settimeout(5)
        got = b""
        try:
            while chunk := stranger.recv(4096):       # refused: closed at once
                got += chunk
        except ConnectionResetError:
            pass
        assert got == b""                             # it never saw the vehicle
    t0 = first.t
    first.wait_sim(2.0)                               # the first still hears it
    assert first.t > t0 and first.command(512, 148) == 0
    first.close()


def test_streams_fit_a_57600_baud_radio(start_mock: StartMock) -> None:
    mock = start_mock(8, 5.0, "--link-offboard",
                      "baud=57600,latency=100ms")
    c = Client(f"udpin:127.0.0.1:{mock.client_port}", mock.sysid)
    c.wait_type("HEARTBEAT", timeout_s=10)
    c.wait_sim(1.0)
    sock = c.conn.port
    t0, n_bytes = c.t, 0
    end = time.monotonic() + 6
    while c.t < t0 + 4.0 and time.monotonic() < end:
        try:
            data = sock.recv(65536)
        except BlockingIOError:
            time.sleep(0.002)
            continue
        n_bytes += len(data)
        for m in c.conn.mav.parse_buffer(data) or []:
            tb = getattr(m, "time_boot_ms", None)
            if m.get_srcSystem() == c.target and tb is not None:
                c.time_boot_ms = max(c.time_boot_ms, tb)
    rate = n_bytes / (c.t - t0)
    # PX4 fits its streams into half the radio's 5.76 kB/s (MAV_x_RATE 0: baud / 20)
    assert rate == pytest.approx(2880, rel=0.25)
    # latency: a command's ACK comes back no sooner than the two-way delay
    c.drain()
    t_send = c.t
    assert c.command(400, 7.0) == 3
    assert c.t - t_send >= 0.1                # at least the downlink's 100 ms
    c.close()


def test_truth_csv_and_duration(tmp_path: Path) -> None:
    truth = tmp_path / "truth.csv"
    cmd = [sys.executable, "-m", "sitl_mock", "--instance", "9", "--no-gcs", "--speed", "0",
           "--offboard-port", "0", "--duration", "3", "--truth", str(truth), "--truth-rate",
           "20", "--gps-noise", "off"]
    done = subprocess.run(cmd, cwd=ROOT, capture_output=True, text=True, timeout=60)
    assert done.returncode == 0, done.stderr
    assert done.stdout.startswith("ibsmc-sim ready: sysid 10")
    with open(truth, newline="") as f:
        rows = list(csv.DictReader(f))
        assert tuple(rows[0].keys()) == COLUMNS
    assert len(rows) == pytest.approx(3 * 20, abs=2)
    assert float(rows[-1]["time_s"]) == pytest.approx(3.0, abs=0.06)
    assert {r["mode"] for r in rows} == {"AUTO.LOITER"} and {r["armed"] for r in rows} == {"0"}
    assert all(float(r["down_m"]) == 0.0 and float(r["q_w"]) == 1.0 for r in rows)


@pytest.mark.parametrize("args, message", [
    (["--home", "91,0,0"], "lat 91 is outside"),
    (["--link-offboard", "loss=2"], "bad value for loss"),
    (["--link", "foo=1"], "unknown key 'foo'"),
    (["--config", "/nonexistent.yaml"], "file not found"),
    (["--param", "NO_SUCH=1"], "no such parameter"),
    (["--speed", "-2"], "--speed must be in 0..1000"),
])
def test_bad_input_gives_one_clear_line(args: list[str], message: str) -> None:
    done = subprocess.run([sys.executable, "-m", "sitl_mock", *args, "--duration", "1"],
                          cwd=ROOT, capture_output=True, text=True, timeout=60)
    assert done.returncode == 2
    lines = done.stderr.strip().splitlines()
    assert len(lines) == 1 and message in lines[0] and lines[0].startswith("ibsmc-sim: ")


def test_port_in_use_is_exit_code_3(tmp_path: Path) -> None:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))                     # a port someone holds
        taken = str(s.getsockname()[1])
        done = subprocess.run([sys.executable, "-m", "sitl_mock", "--offboard-port", taken,
                               "--no-gcs", "--duration", "1"], cwd=ROOT, capture_output=True,
                              text=True, timeout=60)
    assert done.returncode == 3
    assert "cannot bind" in done.stderr.strip().splitlines()[-1]


@pytest.mark.skipif(not Path("/proc/self/environ").exists(), reason="reads /proc (Linux)")
def test_a_launched_mock_runs_in_the_launchers_environment(
        start_mock: StartMock, monkeypatch: pytest.MonkeyPatch) -> None:
    """launch_mock starts the mock with child_env (one OpenBLAS thread: the start-up
    docs/performance.md measures), whatever the caller's environment lacks."""
    monkeypatch.delenv("OPENBLAS_NUM_THREADS", raising=False)
    mock = start_mock(0, 1.0)
    env = Path(f"/proc/{mock.proc.pid}/environ").read_bytes().split(b"\0")
    assert b"OPENBLAS_NUM_THREADS=1" in env and b"PYTHONUNBUFFERED=1" in env

