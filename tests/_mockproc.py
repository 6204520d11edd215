"""Test helpers: the mock in a real subprocess, and a pymavlink mavutil client for it.

The mock runs as ``python -m sitl_mock`` (as a user runs it) and prints one ready line;
clients talk to it over real UDP/TCP sockets or its pty. Instances 5-9 are this suite's
(ports 14545-14549, 14585-14589, 18575-18579), so colleagues' tests on other instances
do not collide. Waiting is bounded in wall time; what a test measures is vehicle time
(``time_boot_ms`` of the mock's own messages, or its ground-truth CSV).
"""

from __future__ import annotations

import os
import select
import subprocess
import sys
import time
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from dataclasses import dataclass
from pathlib import Path
from typing import Any

os.environ.setdefault("MAVLINK20", "1")

from pymavlink import mavutil  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]
CLIENT_SYSID = 250
CLIENT_COMPID = 190          # MAV_COMP_ID_MISSIONPLANNER, as QGC and MAVSDK use


@dataclass
class MockProc:
    proc: subprocess.Popen[str]
    ready: str
    instance: int
    stderr_path: Path

    @property
    def sysid(self) -> int:
        return self.instance + 1

    @property
    def offboard_port(self) -> int:
        """The port the mock sends its offboard link to (clients listen here)."""
        return 14540 + self.instance

    def stderr(self) -> str:
        return self.stderr_path.read_text(errors="replace")


@contextmanager
def mock_process(tmp_path: Path, instance: int, speed: float, *args: str,
                 startup_timeout_s: float = 30.0) -> Iterator[MockProc]:
    """Start ``python -m sitl_mock --instance I --speed S args...``; stop it afterwards."""
    err = tmp_path / f"mock{instance}.stderr"
    cmd = [sys.executable, "-m", "sitl_mock", "--instance", str(instance), "--speed",
           str(speed), "--log-level", "warning", *args]
    if "--gcs-remote-port" not in args:
        cmd.append("--no-gcs")           # keep clear of a GCS on 14550
    with open(err, "w") as ferr:
        proc = subprocess.Popen(cmd, cwd=ROOT, stdout=subprocess.PIPE, stderr=ferr, text=True)
    try:
        assert proc.stdout is not None
        ready, _, _ = select.select([proc.stdout], [], [], startup_timeout_s)
        line = proc.stdout.readline() if ready else ""
        if "ready" not in line:
            proc.kill()
            proc.wait()
            raise AssertionError(f"mock did not start: {line!r}\n{err.read_text()}")
        yield MockProc(proc, line.strip(), instance, err)
    finally:
        if proc.poll() is None:
            proc.terminate()
            try:
                proc.wait(10)
            except subprocess.TimeoutExpired:
                proc.kill()
                proc.wait()


class Client:
    """A mavutil connection that heartbeats as a GCS and keeps the vehicle's clock."""

    def __init__(self, url: str, target_system: int, *, heartbeat: bool = True,
                 source_system: int = CLIENT_SYSID, **kw: Any) -> None:
        self.conn = mavutil.mavlink_connection(url, source_system=source_system,
                                               source_component=CLIENT_COMPID, **kw)
        self.target = target_system
        self.heartbeat = heartbeat
        self.time_boot_ms = 0         # the latest vehicle time seen, ms
        self.texts: list[str] = []
        self.last_heartbeat: Any = None
        self._beat_wall = 0.0
        # the messages that arrived while waiting for the last COMMAND_ACK: a reply sent
        # just before the ACK (REQUEST_MESSAGE) must not be lost; the next wait() sees them
        self._backlog: list[Any] = []
        self._collect = False
        self._chunks: dict[int, str] = {}

    @property
    def mav(self) -> Any:
        return self.conn.mav

    @property
    def t(self) -> float:
        return self.time_boot_ms / 1000.0

    def beat(self) -> None:
        now = time.monotonic()
        if getattr(self.conn, "udp_server", False) and not self.conn.clients:
            return            # udpin: mavutil cannot send before it has heard the vehicle
        if self.heartbeat and now - self._beat_wall > 0.2:
            self._beat_wall = now
            self.mav.heartbeat_send(mavutil.mavlink.MAV_TYPE_GCS,
                                    mavutil.mavlink.MAV_AUTOPILOT_INVALID, 0, 0, 0)

    def recv(self, timeout: float = 0.05) -> Any:
        self.beat()
        msg = self.conn.recv_match(blocking=True, timeout=timeout)
        if msg is None or msg.get_type() == "BAD_DATA":
            return None
        if self._collect:
            self._backlog.append(msg)
        if msg.get_srcSystem() == self.target:
            tb = getattr(msg, "time_boot_ms", None)
            if tb is not None and tb > self.time_boot_ms:
                self.time_boot_ms = tb
            kind = msg.get_type()
            if kind == "STATUSTEXT":          # reassemble chunks (id, chunk_seq)
                part = msg.text
                text = part if msg.chunk_seq == 0 else self._chunks.pop(msg.id, "") + part
                if len(part.encode()) < 50:
                    self.texts.append(text)
                else:
                    self._chunks[msg.id] = text
            elif kind == "HEARTBEAT" and msg.get_srcComponent() == 1:
                self.last_heartbeat = msg
        return msg

    def drain(self, max_messages: int = 20000) -> None:
        """Read everything already received, so that :attr:`t` is the vehicle's latest."""
        for _ in range(max_messages):
            if self.recv(0.0) is None:
                return

    def quiet(self, rate_hz: float = 10.0) -> None:
        """Slow the high-rate streams with SET_MESSAGE_INTERVAL (a Python client at 10x
        cannot parse PX4's ~370 messages per vehicle second in real time)."""
        for msg_id in (30, 31, 105, 33, 331, 32):  # ATTITUDE(_QUATERNION), HIGHRES_IMU,
            assert self.command(511, msg_id, 1e6 / rate_hz) == 0   # GLOBAL_POS, ODOM, LPOS

    def wait(self, pred: Callable[[Any], bool], timeout_s: float = 10.0,
             what: str = "message") -> Any:
        """The first message from the vehicle matching ``pred`` (those that came with the
        last command's ACK first)."""
        backlog, self._backlog = self._backlog, []
        for msg in backlog:
            if msg.get_srcSystem() == self.target and pred(msg):
                return msg
        end = time.monotonic() + timeout_s
        while time.monotonic() < end:
            msg = self.recv()
            if msg is not None and msg.get_srcSystem() == self.target and pred(msg):
                return msg
        raise AssertionError(f"timed out waiting for {what}")

    def wait_type(self, kind: str, pred: Callable[[Any], bool] = lambda m: True,
                  timeout_s: float = 10.0) -> Any:
        return self.wait(lambda m: m.get_type() == kind and pred(m), timeout_s, kind)

    def wait_sim(self, seconds: float, timeout_s: float = 20.0,
                 each: Callable[[], None] | None = None) -> None:
        """Let ``seconds`` of vehicle time pass (measured on the vehicle's clock)."""
        t_end = self.t + seconds
        end = time.monotonic() + timeout_s
        while self.t < t_end:
            if time.monotonic() > end:
                raise AssertionError(f"vehicle clock stuck at {self.t:.2f} s")
            self.recv(0.01)
            if each is not None:
                each()

    def command(self, command: int, *params: float, target_system: int | None = None,
                timeout_s: float = 5.0) -> int:
        """COMMAND_LONG; returns COMMAND_ACK.result."""
        p = list(params) + [0.0] * (7 - len(params))
        self._backlog.clear()
        self._collect = True
        end = time.monotonic() + timeout_s
        confirmation = 0
        resend = 0.0
        try:
            while time.monotonic() < end:
                if time.monotonic() >= resend:   # retry like MAVSDK: every 1.5 s, counted
                    self.mav.command_long_send(
                        self.target if target_system is None else target_system, 1, command,
                        confirmation, *p)
                    confirmation += 1
                    resend = time.monotonic() + 1.5
                msg = self.recv()
                if msg is not None and msg.get_srcSystem() == self.target \
                        and msg.get_type() == "COMMAND_ACK" and msg.command == command:
                    self._backlog.pop()
                    return int(msg.result)
        finally:
            self._collect = False
        raise AssertionError(f"timed out waiting for COMMAND_ACK {command}")

    def every(self, period_s: float, send: Callable[[], None]) -> Callable[[], None]:
        """A callable that runs ``send`` at most once per ``period_s`` of vehicle time."""
        last = [-1e9]

        def tick() -> None:
            if self.t - last[0] >= period_s:
                last[0] = self.t
                send()
        return tick

    def set_mode(self, main: int, sub: int = 0) -> int:
        return self.command(176, 1, main, sub)

    def mode_heartbeat(self, custom_mode: int, timeout_s: float = 10.0) -> Any:
        return self.wait(lambda m: m.get_type() == "HEARTBEAT" and m.get_srcComponent() == 1
                         and m.custom_mode == custom_mode, timeout_s,
                         f"HEARTBEAT custom_mode {custom_mode}")

    def close(self) -> None:
        self.conn.close()
