"""Test helpers: the mock in a real subprocess, and a pymavlink mavutil client for it.

The mock runs as ``python -m sitl_mock`` (as a user runs it) and prints one ready line;
clients talk to it over real UDP/TCP sockets or its pty. Every port is a free one (the
mock binds ephemeral ports and says which; the client ports are picked free), so tests,
other test runs and a demo on the same machine never collide. Waiting is bounded in wall
time; what a test measures is vehicle time (``time_boot_ms`` of the mock's own messages,
its control channel or its ground-truth CSV).
"""

from __future__ import annotations

import time
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import Any

from pymavlink import mavutil

from ibsmc_offboard.simproc import MockLaunch, launch_mock

ROOT = Path(__file__).resolve().parents[1]
CLIENT_SYSID = 250
CLIENT_COMPID = 190          # MAV_COMP_ID_MISSIONPLANNER, as QGC and MAVSDK use


class MockProc:
    """A running mock (:class:`ibsmc_offboard.simproc.MockLaunch`) as the tests use it."""

    def __init__(self, launch: MockLaunch) -> None:
        self.launch = launch
        self.proc = launch.proc
        self.ready = launch.ready
        self.instance = launch.instance
        self.stderr_path = launch.log_path

    @property
    def sysid(self) -> int:
        return self.launch.sysid

    @property
    def client_port(self) -> int:
        """Where the mock's offboard link sends (an offboard client listens here)."""
        return self.launch.client_port

    @property
    def offboard_port(self) -> int:
        """The mock's own offboard port (send here to reach it)."""
        return self.launch.offboard_port

    @property
    def gcs_port(self) -> int:
        """The mock's own GCS-link port."""
        return self.launch.gcs_port

    @property
    def gcs_client_port(self) -> int:
        """Where the mock's GCS link sends (a ground station listens here)."""
        return self.launch.gcs_client_port

    @property
    def control_port(self) -> int | None:
        return self.launch.control_port

    def stderr(self) -> str:
        return self.launch.log()


def _take(args: list[str], name: str) -> str | None:
    """Remove ``name VALUE`` from ``args``; the value (None if absent)."""
    if name not in args:
        return None
    i = args.index(name)
    value = args[i + 1]
    del args[i:i + 2]
    return value


#: the client ports of the lockstep mocks running: ``flight_rig.start_fly`` gives an
#: ``ibsmc-fly`` sent to one of them ``--lockstep`` (the two sides of the contract)
LOCKSTEP_CLIENT_PORTS: set[int] = set()


@contextmanager
def mock_process(tmp_path: Path, instance: int, speed: float, *args: str,
                 lockstep: bool = False, control: bool = False, name: str | None = None,
                 startup_timeout_s: float = 30.0) -> Iterator[MockProc]:
    """The suite's one way to start the mock: ``python -m sitl_mock`` as a real process
    on free ports (:func:`ibsmc_offboard.simproc.launch_mock`); ``instance`` only sets its
    system id (instance + 1). ``--offboard-remote-port`` / ``--gcs-remote-port`` in
    ``args`` name the client ports (a GCS link is opened only with the latter); every
    port the mock binds is ephemeral and read back from its ready line."""
    rest = list(args)
    cport = _take(rest, "--offboard-remote-port")
    gport = _take(rest, "--gcs-remote-port")
    with launch_mock(tmp_path, name=name or f"mock{instance}", speed=speed, instance=instance,
                     lockstep=lockstep, control=control,
                     client_port=int(cport) if cport is not None else None,
                     gcs=gport is not None,
                     gcs_client_port=int(gport) if gport is not None else None,
                     extra=rest, startup_timeout_s=startup_timeout_s, cwd=ROOT) as launch:
        if lockstep:
            LOCKSTEP_CLIENT_PORTS.add(launch.client_port)
        try:
            yield MockProc(launch)
        finally:
            LOCKSTEP_CLIENT_PORTS.discard(launch.client_port)


#: The ``start_mock`` fixture (tests/conftest.py): ``start_mock(instance, speed, *args,
#: lockstep=..., control=..., name=...)`` starts a mock with :func:`mock_process` for the
#: rest of the test and returns it; every mock started so is stopped when the test ends.
StartMock = Callable[..., MockProc]


def field_is(name: str, value: Any) -> Callable[[Any], bool]:
    """A message predicate for :meth:`Client.wait_type`: its field ``name`` is ``value``
    (made once per loop step, so each step's value is its own)."""
    return lambda m: getattr(m, name) == value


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
