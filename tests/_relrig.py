"""Test rig of the reliability tests: the mock with its control channel, a raw client.

Every port is a free one chosen at run time (tests/_mockproc.py), so nothing collides
with the other suites or another run on the machine; the instance sets the system id.
Waiting is bounded in wall time; what is measured is vehicle time (the
mock's own clock, read through its control channel or its messages).
"""

from __future__ import annotations

import json
import socket
import time
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import Any

from _mockproc import MockProc, mock_process
from flight_rig import UdpRelay, free_udp_port

from ibsmc_offboard.mavlink.codec import MavCodec
from ibsmc_offboard.mavlink.signing import SigningConfig

LOCAL = "127.0.0.1"


class Control:
    """The mock's JSON control channel (``--control-port``)."""

    def __init__(self, port: int) -> None:
        self.addr = (LOCAL, port)
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.settimeout(3.0)

    def __call__(self, req: dict[str, Any]) -> dict[str, Any]:
        self.sock.sendto(json.dumps(req).encode(), self.addr)
        reply = dict(json.loads(self.sock.recv(65536)))
        return reply

    def fault(self, spec: str) -> dict[str, Any]:
        reply = self({"fault": spec})
        assert reply["ok"], reply
        return reply

    def status(self) -> dict[str, Any]:
        return self({"cmd": "status"})

    def wait(self, pred: Callable[[dict[str, Any]], bool], timeout_s: float = 20.0,
             what: str = "condition", period_s: float = 0.02) -> dict[str, Any]:
        end = time.monotonic() + timeout_s
        while True:
            st = self.status()
            if pred(st):
                return st
            if time.monotonic() > end:
                raise AssertionError(f"mock: timed out waiting for {what} "
                                     f"(t={st['t']:.2f}, mode {st['mode']})")
            time.sleep(period_s)

    def close(self) -> None:
        self.sock.close()


class RelMock:
    """A running mock: its process, ports and control channel."""

    def __init__(self, proc: MockProc) -> None:
        self.proc = proc
        self.client_port = proc.client_port      # the mock's offboard link sends here
        # and its GCS link here (None: no GCS link)
        self.gcs_remote = proc.gcs_client_port if "gcs" in proc.launch.links else None
        self.instance = proc.instance
        self.sysid = proc.sysid
        self.offboard_port = proc.offboard_port  # the mock's own ports
        self.gcs_port = proc.gcs_port if self.gcs_remote is not None else None
        assert proc.control_port is not None
        self.ctl = Control(proc.control_port)

    def stderr(self) -> str:
        return self.proc.stderr()


@contextmanager
def rel_mock(tmp_path: Path, instance: int, speed: float, *args: str, gcs: bool = False,
             client_port: int | None = None, lockstep: bool = True) -> Iterator[RelMock]:
    """The mock (tests/_mockproc.py's one launcher, free ports) with its control channel.

    In lockstep by default: a flight's reactions are then judged in vehicle time that the
    host's load cannot stretch; a client that stops answering (a cut link, a frozen
    process) releases it after the grace (2 s of wall time) and the mock free-runs with
    PX4's rules, so loss and freeze reactions still happen as on PX4. A client that does
    not stamp its setpoints never engages it."""
    extra = [] if client_port is None else ["--offboard-remote-port", str(client_port)]
    if gcs:
        extra += ["--gcs-remote-port", str(free_udp_port())]
    with mock_process(tmp_path, instance, speed, *extra, *args, control=True,
                      lockstep=lockstep) as proc:
        m = RelMock(proc)
        try:
            yield m
        finally:
            m.ctl.close()


class RawClient:
    """A MAVLink client on a plain UDP socket with the project's codec (signing optional).

    It binds ``port`` (where the mock sends) and sends to ``remote``.
    """

    def __init__(self, port: int, remote: tuple[str, int], *, sysid: int = 250,
                 compid: int = 190, key: bytes | None = None, require: bool = True,
                 link_id: int = 7) -> None:
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.bind((LOCAL, port))
        self.sock.setblocking(False)
        self.remote = remote
        cfg = SigningConfig(key, link_id=link_id, require=require) if key is not None else None
        self.codec = MavCodec(sysid, compid, signing=cfg)
        self.time_boot_ms = 0
        self.seen: list[Any] = []
        self._beat = 0.0

    @property
    def mav(self) -> Any:
        return self.codec.mav

    def send(self, msg: Any) -> None:
        self.sock.sendto(self.codec.encode(msg), self.remote)

    def send_bytes(self, data: bytes) -> None:
        self.sock.sendto(data, self.remote)

    def heartbeat(self) -> None:
        now = time.monotonic()
        if now - self._beat > 0.3:
            self._beat = now
            self.send(self.mav.heartbeat_encode(6, 8, 0, 0, 4))

    def poll(self, timeout_s: float = 0.02) -> list[Any]:
        """Everything that arrived (for up to ``timeout_s``), decoded by our codec."""
        self.heartbeat()
        out: list[Any] = []
        end = time.monotonic() + timeout_s
        while True:
            try:
                data = self.sock.recv(65536)
            except BlockingIOError:
                if time.monotonic() >= end:
                    return out
                time.sleep(0.002)
                continue
            for m in self.codec.decode(data, datagram=True):
                tb = getattr(m, "time_boot_ms", None)
                if tb is not None and m.get_srcComponent() == 1:
                    self.time_boot_ms = max(self.time_boot_ms, int(tb))
                out.append(m)

    def wait(self, pred: Callable[[Any], bool], timeout_s: float = 10.0,
             what: str = "message") -> Any:
        end = time.monotonic() + timeout_s
        while time.monotonic() < end:
            for m in self.poll():
                if pred(m):
                    return m
        raise AssertionError(f"timed out waiting for {what}")

    def command(self, target: int, command: int, *params: float, timeout_s: float = 5.0
                ) -> int | None:
        """COMMAND_LONG with retries every 0.5 s; the ACK's result (None: no ACK)."""
        p = list(params) + [0.0] * (7 - len(params))
        end = time.monotonic() + timeout_s
        conf = 0
        resend = 0.0
        while time.monotonic() < end:
            if time.monotonic() >= resend:
                self.send(self.mav.command_long_encode(target, 1, command, conf, *p))
                conf += 1
                resend = time.monotonic() + 0.5
            for m in self.poll():
                if m.get_type() == "COMMAND_ACK" and m.command == command \
                        and m.get_srcSystem() == target:
                    return int(m.result)
        return None

    def close(self) -> None:
        self.sock.close()


def send_datagrams(datagrams: list[bytes], addrs: list[tuple[str, int]], *,
                   rate_hz: float = 4000.0) -> int:
    """Send each datagram to each address from one foreign socket, paced; returns how many
    went out (a full buffer drops, as a radio would)."""
    sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    sock.setblocking(False)
    sent = 0
    period = 1.0 / rate_hz
    t_next = time.monotonic()
    try:
        for d in datagrams:
            for a in addrs:
                try:
                    sock.sendto(d, a)
                    sent += 1
                except (BlockingIOError, OSError):
                    pass
            t_next += period
            delay = t_next - time.monotonic()
            if delay > 0.001:
                time.sleep(delay)
    finally:
        sock.close()
    return sent


def fly_hover(tmp: Path, port: int, *args: str, hold_s: float = 15.0, height_m: float = 3.0,
              name: str = "fly") -> Any:
    """Start ``ibsmc-fly`` on a long hover against a mock sending to ``port``."""
    from flight_rig import hover_mission, start_fly

    mission = hover_mission(tmp, hold_s=hold_s, height_m=height_m)
    return start_fly(mission, port, tmp, *args, name=name)


class FuzzProxy(UdpRelay):
    """Between the mock (which sends to ``vehicle_side_port``) and ``ibsmc-fly`` (listening
    on ``client_port``): forwards both ways, injects datagrams into the vehicle -> client
    direction from the proxy's own socket (so they come from the vehicle's address, as
    corruption on a radio link does), and checks every client -> vehicle frame.

    ``out_frames`` counts the client's frames, ``out_non_finite`` those with a NaN or
    infinite float field (the goal is 0), ``out_types`` per message type.
    """

    POLL_S = 0.005

    def __init__(self, vehicle_side_port: int, client_port: int) -> None:
        import threading

        from fuzz_corpora import all_finite

        super().__init__(vehicle_side_port, client_port)
        self._all_finite = all_finite
        self._rx = MavCodec(253, 253)
        self._lock = threading.Lock()
        self._inject: list[bytes] = []
        self.injected = 0
        self.out_frames = 0
        self.out_non_finite = 0
        self.out_types: dict[str, int] = {}
        self.bad_out: list[str] = []

    def inject(self, datagrams: list[bytes]) -> None:
        with self._lock:
            self._inject.extend(datagrams)

    @property
    def pending(self) -> int:
        with self._lock:
            return len(self._inject)

    def after_telemetry(self) -> None:
        self._pace_injection(3)

    def on_idle(self) -> None:
        self._pace_injection(8)

    def on_uplink(self, data: bytes) -> bool:
        for m in self._rx.decode(data, datagram=True):
            self.out_frames += 1
            kind = m.get_type()
            self.out_types[kind] = self.out_types.get(kind, 0) + 1
            if not self._all_finite(m):
                self.out_non_finite += 1
                self.bad_out.append(str(m))
        return True

    def _pace_injection(self, k: int) -> None:
        with self._lock:
            batch, self._inject = self._inject[:k], self._inject[k:]
        for d in batch:
            self.b.sendto(d, self.client)
            self.injected += 1


def rss_kb(pid: int) -> int | None:
    """Resident set size of a process (kB) from /proc, None once it is gone."""
    try:
        with open(f"/proc/{pid}/status") as f:
            for line in f:
                if line.startswith("VmRSS:"):
                    return int(line.split()[1])
    except OSError:
        return None
    return None


def soak(tmp: Path, *, mission: Path, laps: int, speed: float, instance: int,
         link: str = "latency=20ms,jitter=130ms,loss=5%",
         gains: Path | None = None, ping_period_s: float = 0.5, seed: int = 3,
         timeout_s: float = 3600.0, lockstep: bool = False) -> dict[str, Any]:
    """A long flight over an impaired link (both of the mock's links), with a ground
    station pinging the vehicle with COMMAND_LONG over the GCS link meanwhile
    (``lockstep``: the mock waits for ibsmc-fly's answers).

    Returns the flight's exit code and reason, the simulated seconds flown, failsafes
    seen by the vehicle, the pings (sent / acknowledged within 5 retries / retries
    needed), and RSS samples (kB) of ibsmc-fly and the mock over the flight.
    """
    import json as _json
    import threading

    from flight_rig import finish, start_fly

    args = ["--seed", str(seed), "--link", link]
    # over a 5 % lossy link two heartbeats in a row are lost about once in 400 s of
    # flight: the 2.5 s default would Hold there; a radio user raises it to PX4's own
    # COM_OBC_LOSS_T (5 s), which the other telemetry's 0.75 s still backs
    fly_args = ["--laps", str(laps), "--heartbeat-timeout", "5"]
    if gains is not None:
        fly_args += ["--gains", str(gains)]
    with rel_mock(tmp, instance, speed, *args, gcs=True, lockstep=lockstep) as mock:
        assert mock.gcs_remote is not None and mock.gcs_port is not None   # gcs=True
        gcs = RawClient(mock.gcs_remote, (LOCAL, mock.gcs_port), sysid=245)
        fly = start_fly(mission, mock.client_port, tmp, *fly_args, name="soak")
        if lockstep:     # vehicle time stands at 0 until ibsmc-fly answers the hello
            mock.ctl.wait(lambda s: s["t"] > 0.5, timeout_s=60, what="the lockstep")
        samples: list[tuple[float, int | None, int | None]] = []
        pings: dict[str, Any] = {"sent": 0, "acked": 0, "attempts": []}
        stop = threading.Event()

        def pinger() -> None:
            # one command at a time, like a ground station: COMMAND_LONG REQUEST_MESSAGE
            # (AUTOPILOT_VERSION), resent every 0.2 s wall up to 5 times
            while not stop.is_set():
                pings["sent"] += 1
                for attempt in range(1, 7):
                    gcs.send(gcs.mav.command_long_encode(mock.sysid, 1, 512, attempt - 1,
                                                         148, 0, 0, 0, 0, 0, 0))
                    end = time.monotonic() + 0.2
                    got = False
                    while time.monotonic() < end and not got:
                        for m in gcs.poll(0.01):
                            if m.get_type() == "COMMAND_ACK" and m.command == 512:
                                got = True
                    if got:
                        pings["acked"] += 1
                        pings["attempts"].append(attempt)
                        break
                stop.wait(ping_period_s)

        th = threading.Thread(target=pinger, daemon=True)
        th.start()
        t0 = time.monotonic()
        try:
            while fly.poll() is None and time.monotonic() - t0 < timeout_s:
                samples.append((time.monotonic() - t0, rss_kb(fly.pid),
                                rss_kb(mock.proc.proc.pid)))
                time.sleep(1.0)
        finally:
            stop.set()
            th.join(5)
        rc, out, err = finish(fly, 60)
        st = mock.ctl.status()
        gcs.close()
    summ = tmp / "soak.json"
    res = _json.loads(summ.read_text()) if summ.exists() else {}
    return {"exit_code": rc, "reason": res.get("reason", err[-300:]),
            "wall_s": time.monotonic() - t0, "sim_s": st["t"],
            "flight_s": (res.get("summary") or {}).get("flight_duration_s"),
            "failsafes": [e for e in st["nav_events"] if e["failsafe"]],
            "pings": pings, "rss": samples, "summary": res.get("summary"),
            "link": res.get("link", {}), "mock_stats": st["stats"],
            "mock_clock": st["clock"], "out": out, "err": err}
