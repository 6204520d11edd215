"""Test rig for real-process flights: the mock, ``ibsmc-fly``, a UDP cut-able proxy, a GCS.

Everything is real: processes, loopback UDP sockets, MAVLink bytes. Every port is a free
one (tests/_mockproc.py); the mock's instance only sets its system id.
"""

from __future__ import annotations

import contextlib
import csv
import json
import os
import select
import socket
import subprocess
import sys
import threading
import time
from collections.abc import Callable, Iterator, Sequence
from pathlib import Path
from typing import Any

from _mockproc import LOCKSTEP_CLIENT_PORTS, MockProc, mock_process

from ibsmc_offboard.mavlink.codec import MavCodec
from ibsmc_offboard.simflight import FLY_NICE, STADIUM_HOME
from ibsmc_offboard.simproc import free_udp_port, stop_process

ROOT = Path(__file__).resolve().parent.parent
MISSIONS = ROOT / "missions"


class UdpRelay:
    """Two UDP sockets and a thread between the mock (which sends to ``vehicle_side_port``)
    and a client listening on ``client_port``: each datagram is forwarded unless a hook
    says otherwise. Subclasses override the hooks (run in the relay's thread)."""

    POLL_S = 0.05

    def __init__(self, vehicle_side_port: int, client_port: int) -> None:
        self.a = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.a.bind(("127.0.0.1", vehicle_side_port))
        self.b = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.b.bind(("127.0.0.1", 0))
        self.client = ("127.0.0.1", client_port)
        self.vehicle: tuple[str, int] | None = None
        self._stop = False
        self._thread = threading.Thread(target=self._run, daemon=True)

    def __enter__(self) -> Any:
        self._thread.start()
        return self

    def __exit__(self, *exc: object) -> None:
        self._stop = True
        self._thread.join(2.0)
        self.a.close()
        self.b.close()

    def on_telemetry(self, data: bytes) -> bool:
        """A vehicle -> client datagram; False: do not forward it."""
        return True

    def after_telemetry(self) -> None:
        """Called after each vehicle -> client datagram."""

    def on_uplink(self, data: bytes) -> bool:
        """A client -> vehicle datagram; False: do not forward it."""
        return True

    def on_idle(self) -> None:
        """Called when nothing arrived for POLL_S."""

    def _run(self) -> None:
        while not self._stop:
            ready, _, _ = select.select([self.a, self.b], [], [], self.POLL_S)
            for s in ready:
                try:
                    data, addr = s.recvfrom(65536)
                except OSError:
                    continue
                if s is self.a:
                    self.vehicle = addr
                    if self.on_telemetry(data):
                        self.b.sendto(data, self.client)
                    self.after_telemetry()
                elif self.vehicle is not None and self.on_uplink(data):
                    self.a.sendto(data, self.vehicle)
            if not ready:
                self.on_idle()


class UdpProxy(UdpRelay):
    """A relay that can cut the link: ``cut_telemetry`` drops vehicle -> client datagrams,
    ``cut_setpoints`` client -> vehicle, ``drop_msgids`` client -> vehicle datagrams with
    frames of these ids. ``watch`` is called with each decoded vehicle message (in the
    relay's thread)."""

    def __init__(self, vehicle_side_port: int, client_port: int) -> None:
        super().__init__(vehicle_side_port, client_port)
        self.cut_telemetry = False
        self.cut_setpoints = False
        self.drop_msgids: set[int] = set()
        self._rx = MavCodec(251, 251)
        self.watch: Callable[[Any], None] | None = None
        self._codec = MavCodec(250, 250)
        self.dropped = 0

    def on_telemetry(self, data: bytes) -> bool:
        if self.watch is not None:
            for m in self._codec.decode(data):
                self.watch(m)
        if self.cut_telemetry:
            self.dropped += 1
            return False
        return True

    def on_uplink(self, data: bytes) -> bool:
        ids = {m.get_msgId() for m in self._rx.decode(data)} if self.drop_msgids else set()
        if self.cut_setpoints or ids & self.drop_msgids:
            self.dropped += 1
            return False
        return True


@contextlib.contextmanager
def mock(instance: int, tmp: Path, *, speed: float = 20.0, seed: int = 1,
         extra: Sequence[str] = (), lockstep: bool = True, gcs: bool = False,
         client_port: int | None = None) -> Iterator[MockProc]:
    """The mock for a flight (tests/_mockproc.py's one launcher, free ports; in lockstep by
    default, as tests/_relrig.py's ``rel_mock``), its truth in
    ``tmp/truth{instance}.csv``; ``instance`` sets its system id."""
    args = ["--seed", str(seed), "--truth", str(tmp / f"truth{instance}.csv"),
            "--truth-rate", "50", "--home", ",".join(repr(x) for x in STADIUM_HOME),
            "--gps-noise", "m8n"]    # the suite's judged flights: M8N noise (metre-level)
    if client_port is not None:
        args += ["--offboard-remote-port", str(client_port)]
    if gcs:
        args += ["--gcs-remote-port", str(free_udp_port())]
    with mock_process(tmp, instance, speed, *args, *extra, lockstep=lockstep) as proc:
        yield proc


def start_fly(mission: Path, port: int, tmp: Path, *args: str, name: str = "fly",
              file_size_limit: int | None = None, lockstep: bool | None = None
              ) -> subprocess.Popen[str]:
    """``ibsmc-fly`` on ``mission``; ``file_size_limit`` (bytes): no file it writes may
    grow past it (RLIMIT_FSIZE: a write beyond fails with EFBIG, as on a disk that is
    full, for that process alone). ``lockstep`` (default: whether the mock sending to
    ``port`` runs in lockstep) adds ``--lockstep``."""
    connect = [] if "--connect" in args else ["--connect", f"udp://127.0.0.1:{port}"]
    if lockstep is None:
        lockstep = port in LOCKSTEP_CLIENT_PORTS
    if lockstep and "--lockstep" not in args:
        args = (*args, "--lockstep")
    cmd = [sys.executable, "-m", "ibsmc_offboard.cli.fly", str(mission), *connect,
           "--log", str(tmp / f"{name}.csv"),
           "--summary-json", str(tmp / f"{name}.json"), "--nice", str(FLY_NICE), *args]
    def limit() -> None:
        import resource

        if file_size_limit is not None:
            resource.setrlimit(resource.RLIMIT_FSIZE, (file_size_limit, file_size_limit))

    return subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                            cwd=ROOT, env=dict(os.environ, PYTHONUNBUFFERED="1"),
                            preexec_fn=limit if file_size_limit is not None else None)


def finish(proc: subprocess.Popen[str], timeout_s: float = 120.0) -> tuple[int, str, str]:
    try:
        out, err = proc.communicate(timeout=timeout_s)
    except subprocess.TimeoutExpired:
        stop_process(proc)
        out, err = proc.communicate()
        raise AssertionError(f"ibsmc-fly did not finish in {timeout_s} s:\n{err}") from None
    return proc.returncode, out, err


def summary(tmp: Path, name: str = "fly") -> dict[str, Any]:
    return dict(json.loads((tmp / f"{name}.json").read_text()))


def hover_mission(tmp: Path, hold_s: float = 20.0, height_m: float = 3.0) -> Path:
    """A hover mission with a long hold: time for a failsafe to be provoked mid-flight."""
    text = (MISSIONS / "hover.yaml").read_text()
    text = text.replace("hold_s: 3.0", f"hold_s: {hold_s}")
    text = text.replace("height_m: 2.0  ", f"height_m: {height_m}  ")
    path = tmp / "hover_long.yaml"
    path.write_text(text)
    return path


class Gcs:
    """A ground station on the mock's GCS link (``mock(..., gcs=True)``) with pymavlink's
    mavutil, sending to the mock's own GCS port."""

    def __init__(self, sim: MockProc) -> None:
        from pymavlink import mavutil

        self.mav = mavutil.mavlink_connection(f"udpout:127.0.0.1:{sim.gcs_port}",
                                              source_system=254, source_component=190)
        self.sysid = sim.sysid

    def heartbeat(self) -> None:
        self.mav.mav.heartbeat_send(6, 8, 0, 0, 4)

    def wait(self, predicate: Callable[[Any], bool], timeout_s: float) -> Any:
        deadline = time.monotonic() + timeout_s
        last_hb = 0.0
        while time.monotonic() < deadline:
            if time.monotonic() - last_hb > 0.5:
                self.heartbeat()
                last_hb = time.monotonic()
            m = self.mav.recv_match(blocking=True, timeout=0.1)
            if m is not None and m.get_srcSystem() == self.sysid and predicate(m):
                return m
        raise AssertionError("GCS: condition not seen in time")

    def set_mode(self, main: int, sub: int) -> int:
        self.mav.mav.command_long_send(self.sysid, 1, 176, 0, 1, main, sub, 0, 0, 0, 0)
        ack = self.wait(lambda m: m.get_type() == "COMMAND_ACK" and m.command == 176, 10.0)
        return int(ack.result)

    def close(self) -> None:
        self.mav.close()


def truth_modes(tmp: Path, instance: int) -> list[tuple[float, str, int]]:
    """(time_s, mode, armed) rows of the mock's truth CSV."""
    rows: list[tuple[float, str, int]] = []
    with open(tmp / f"truth{instance}.csv", newline="") as f:
        for rec in csv.DictReader(line for line in f if not line.startswith("#")):
            rows.append((float(rec["time_s"]), str(rec["mode"]), int(float(rec["armed"]))))
    return rows


__all__ = ["STADIUM_HOME", "Gcs", "UdpProxy", "finish", "free_udp_port", "hover_mission",
           "mock", "start_fly", "summary", "truth_modes"]
