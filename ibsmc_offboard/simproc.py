"""Start ``ibsmc-sim`` (the mock PX4) as a real process on free ports, and read back where
it listens. Only its command line and ready line are relied on: nothing of ``sitl_mock``
is imported, so the flight side keeps no arrow to the mock.

One launcher for the demo, the benchmarks, the campaign and the tests: the mock binds
ephemeral ports (``--offboard-port 0``, ``--gcs-port 0``, ``--control-port 0``) and says in
its ready line which ones it got; the client's port (where the mock's offboard link sends
first, as PX4 SITL sends to 14540+i) is a free port picked here. So two mocks, two test
runs or a test run beside a demo never share a port, whatever their instance.

Example::

    with launch_mock(Path("out"), speed=0, lockstep=True) as m:
        fly(..., connect=f"udp://127.0.0.1:{m.client_port}")
"""

from __future__ import annotations

import contextlib
import os
import random
import re
import select
import signal
import socket
import subprocess
import sys
import time
from collections.abc import Iterator, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from .errors import LinkError

#: what the ready line says of each UDP link: "offboard udp 127.0.0.1:40123 -> 127.0.0.1:5"
_LINK_RE = re.compile(r"(\w+) udp ([^\s:]+|\[[^\]]+\]):(\d+) -> ([^\s:]+|\[[^\]]+\]):(\d+)")
_CONTROL_RE = re.compile(r"control udp ([^\s:]+):(\d+)")
_TCP_RE = re.compile(r"tcp ([^\s:]+):(\d+)")
_SERIAL_RE = re.compile(r"serial (\S+?)(?:,|$)")


#: Linux's ephemeral range (``net.ipv4.ip_local_port_range``): where the kernel picks a
#: port for every ``bind(port 0)`` and every unbound client socket on this machine
_EPHEMERAL_RANGE = Path("/proc/sys/net/ipv4/ip_local_port_range")
_PICK = random.SystemRandom()


def _unassigned_ports() -> range:
    """Ports the kernel never hands out itself: the 16384 below its ephemeral range (above
    it, or the range itself, when that leaves too few)."""
    try:
        low, high = (int(v) for v in _EPHEMERAL_RANGE.read_text().split())
    except (OSError, ValueError):
        low, high = 32768, 60999                       # Linux's default range
    if low - 1024 >= 4096:
        return range(max(1024, low - 16384), low)
    if 65535 - high >= 4096:
        return range(high + 1, 65536)
    return range(low, high + 1)


def free_udp_port(host: str = "127.0.0.1") -> int:
    """A UDP port nobody holds now, drawn at random OUTSIDE the kernel's ephemeral range.

    The port is free until someone binds it; a port from the kernel's own pick (bind to 0,
    close) could be handed straight to the next process on the machine that binds port 0
    (a mock, a client, a test beside us): two tests once met that way ("Address already in
    use"). Drawn at random from ports the kernel never assigns, a port is taken between the
    pick and its use only by another picker drawing the same one of 16384."""
    ports = _unassigned_ports()
    for _ in range(256):
        port = _PICK.choice(ports)
        with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
            try:
                s.bind((host, port))
            except OSError:
                continue
            return port
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:   # all taken: the kernel's
        s.bind((host, 0))
        return int(s.getsockname()[1])


@dataclass
class MockLaunch:
    """A running mock process and its addresses (from its ready line)."""

    proc: subprocess.Popen[str]
    ready: str
    instance: int
    log_path: Path
    #: link name -> (port the mock bound, port it sends to until a peer is heard)
    links: dict[str, tuple[int, int]] = field(default_factory=dict)
    control_port: int | None = None
    tcp_port: int | None = None
    serial_path: str | None = None

    @property
    def sysid(self) -> int:
        return self.instance + 1

    @property
    def offboard_port(self) -> int:
        """The mock's own offboard port (send here to reach it)."""
        return self.links["offboard"][0]

    @property
    def client_port(self) -> int:
        """Where the mock's offboard link sends first: an offboard client listens here."""
        return self.links["offboard"][1]

    @property
    def gcs_port(self) -> int:
        return self.links["gcs"][0]

    @property
    def gcs_client_port(self) -> int:
        return self.links["gcs"][1]

    def log(self) -> str:
        return self.log_path.read_text(errors="replace") if self.log_path.exists() else ""


def parse_ready(line: str) -> dict[str, object]:
    """The addresses in ``ibsmc-sim``'s ready line."""
    out: dict[str, object] = {"links": {m.group(1): (int(m.group(3)), int(m.group(5)))
                                        for m in _LINK_RE.finditer(line)}}
    m = _CONTROL_RE.search(line)
    out["control_port"] = int(m.group(2)) if m else None
    m = _TCP_RE.search(line)
    out["tcp_port"] = int(m.group(2)) if m else None
    m = _SERIAL_RE.search(line)
    out["serial_path"] = m.group(1) if m else None
    return out


def mock_args(*, speed: float, seed: int = 1, instance: int = 0, client_port: int,
              gcs_client_port: int | None = None, lockstep: bool = False,
              truth: Path | None = None, control: bool = False,
              home: tuple[float, float, float] | None = None,
              extra: Sequence[str] = ()) -> list[str]:
    """The command line of a mock on ephemeral ports (``gcs_client_port`` None: no GCS
    link)."""
    cmd = [sys.executable, "-m", "sitl_mock", "--instance", str(instance),
           "--speed", f"{speed:g}", "--seed", str(seed),
           "--offboard-port", "0", "--offboard-remote-port", str(client_port)]
    if gcs_client_port is None:
        cmd.append("--no-gcs")
    else:
        cmd += ["--gcs-port", "0", "--gcs-remote-port", str(gcs_client_port)]
    if lockstep:
        cmd.append("--lockstep")
    if control:
        cmd += ["--control-port", "0"]
    if truth is not None:
        cmd += ["--truth", str(truth), "--truth-rate", "50"]
    if home is not None:
        cmd += ["--home", f"{home[0]!r},{home[1]!r},{home[2]!r}"]
    return cmd + list(extra)


def child_env() -> dict[str, str]:
    """The environment of the mock and ``ibsmc-fly`` as launched here: ours, with output
    unbuffered (each line reaches its log at once) and numpy's BLAS (OpenBLAS) on one
    thread unless ``OPENBLAS_NUM_THREADS`` is set. Both processes work on 3- and 4-vectors,
    where BLAS runs on the calling thread anyway; the pool OpenBLAS starts when numpy is
    imported, a thread per core, only costs CPU: some 0.1 s of each process's start-up
    (docs/performance.md, the lockstep pair). The numbers are the same either way."""
    env = dict(os.environ, PYTHONUNBUFFERED="1")
    env.setdefault("OPENBLAS_NUM_THREADS", "1")
    return env


def stop_process(proc: subprocess.Popen[Any], timeout_s: float = 5.0) -> None:
    """SIGINT, then SIGTERM, then SIGKILL: ends only the process we started."""
    if proc.poll() is not None:
        return
    for sig in (signal.SIGINT, signal.SIGTERM):
        with contextlib.suppress(ProcessLookupError):
            proc.send_signal(sig)
        try:
            proc.wait(timeout_s)
            return
        except subprocess.TimeoutExpired:
            continue
    with contextlib.suppress(ProcessLookupError):
        proc.kill()
    proc.wait(timeout_s)


@contextlib.contextmanager
def launch_mock(out_dir: Path, *, name: str = "mock", speed: float = 0.0, seed: int = 1,
                instance: int = 0, lockstep: bool = False, gcs: bool = False,
                client_port: int | None = None, gcs_client_port: int | None = None,
                truth: Path | None = None, control: bool = False,
                home: tuple[float, float, float] | None = None, extra: Sequence[str] = (),
                log_level: str = "warning", startup_timeout_s: float = 30.0,
                cwd: Path | None = None) -> Iterator[MockLaunch]:
    """Start ``python -m sitl_mock`` on free ports; its output goes to ``out_dir/name.log``.

    The mock is stopped (SIGINT, then harder) when the block ends. ``gcs``: open the GCS
    link too (sending to ``gcs_client_port``, a free port when None). Raises LinkError if
    the mock does not say it is ready in ``startup_timeout_s``."""
    out_dir.mkdir(parents=True, exist_ok=True)
    cport = client_port if client_port is not None else free_udp_port()
    gport = None
    if gcs:
        gport = gcs_client_port if gcs_client_port is not None else free_udp_port()
    # the caller's own options come last, so that they win (argparse keeps the last)
    cmd = mock_args(speed=speed, seed=seed, instance=instance, client_port=cport,
                    gcs_client_port=gport, lockstep=lockstep, truth=truth, control=control,
                    home=home, extra=["--log-level", log_level, *extra])
    log_path = out_dir / f"{name}.log"
    env = child_env()
    with open(log_path, "w") as log:
        proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=log, text=True, env=env,
                                cwd=cwd)
    try:
        assert proc.stdout is not None
        line = ""
        end = time.monotonic() + startup_timeout_s
        while "ready" not in line:
            left = end - time.monotonic()
            ready, _, _ = select.select([proc.stdout], [], [], max(0.0, left))
            if not ready:
                break
            line = proc.stdout.readline()
            if not line:
                break
        if "ready" not in line:
            stop_process(proc)
            raise LinkError(f"the mock did not start ({line.strip()!r}): "
                            f"{log_path.read_text(errors='replace')[-2000:]}")
        info = parse_ready(line)
        links = info["links"]
        assert isinstance(links, dict)
        launch = MockLaunch(proc, line.strip(), instance, log_path, links,
                            info["control_port"], info["tcp_port"],  # type: ignore[arg-type]
                            info["serial_path"])  # type: ignore[arg-type]
        yield launch
    finally:
        stop_process(proc)
        if proc.stdout is not None:
            proc.stdout.close()
