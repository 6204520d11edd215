"""The flight loop with no sockets: ``python -m bench --only loop``.

A real :class:`~ibsmc_offboard.flight.Flight` (stadium mission, IB-SMC, flight log on)
is set up as if streaming in OFFBOARD, and its reader is fed canned datagrams as the mock
sends them at 50 Hz (ATTITUDE_QUATERNION + LOCAL_POSITION_NED, EXTENDED_SYS_STATE every
fifth, HEARTBEAT every fiftieth), the vehicle near the reference. Timed: one datagram in
-> decode -> vehicle state -> supervisor -> reference -> law -> allocation -> check ->
SET_ATTITUDE_TARGET bytes out -> log row, GCS status. This is the CPU the control costs
when the process is busy (caches warm); the loopback flight (``--only flight``) adds
the sockets, the wake-ups and whatever else the machine is doing.
"""

from __future__ import annotations

import asyncio
import contextlib
import math
import tempfile
import time
from dataclasses import replace
from pathlib import Path
from typing import Any

import numpy as np

from ibsmc_offboard import flight as fl
from ibsmc_offboard.errors import LinkError
from ibsmc_offboard.frames import euler_to_quat
from ibsmc_offboard.mavlink.codec import MavCodec
from ibsmc_offboard.mission import load_mission
from ibsmc_offboard.params import load_airframe, load_gains
from ibsmc_offboard.simflight import STADIUM, STADIUM_HOME
from ibsmc_offboard.vehicle import PositionSample

from .table import Row, row

SECTION = "loop"
RATE_HZ = 50.0
PX4_OFFBOARD = 6 << 16


class _CannedLink:
    """A link whose ``recv`` hands out prepared datagrams and times each one's handling."""

    datagram = True
    backlog = 0         # each datagram is the newest: the control runs on every one

    def __init__(self, datagrams: list[bytes]) -> None:
        self._queue = datagrams[::-1]
        self.sent = 0
        self.times: list[float] = []
        self._t = math.nan
        self.stats = None
        self.last_arrival_s = math.nan      # not stamped: the reader's read time counts
        self.prime: Any = None              # feeds the first estimate again, just before reading

    def send(self, data: bytes) -> None:
        self.sent += 1

    async def recv(self) -> bytes:
        now = time.perf_counter()
        if math.isfinite(self._t):
            self.times.append(now - self._t)
        if not self._queue:
            raise LinkError("end of the canned datagrams")
        self._t = time.perf_counter()
        return self._queue.pop()


def make_flight(n: int, log_path: Path | None) -> tuple[Any, _CannedLink]:
    """A Flight in its tracking phase and ``n`` datagrams for it (see the module doc)."""
    cfg = fl.FlightConfig(mission=STADIUM, rate_hz=RATE_HZ, handle_sigint=False,
                          log_path=log_path)
    vehicle = MavCodec(1, 1)
    m = vehicle.mav
    link = _CannedLink([])
    f = fl.Flight(cfg, link, load_mission(cfg.mission), load_airframe(cfg.airframe),  # type: ignore[arg-type]
                  load_gains(cfg.gains))

    def feed(*msgs: Any) -> None:
        for msg in f.codec.decode(b"".join(vehicle.encode(x) for x in msgs), datagram=True):
            taken = f.state.update(msg, time.monotonic())
            if isinstance(taken, PositionSample) and taken.source == "LOCAL_POSITION_NED":
                f.estimate = taken    # what the estimate guard admits first

    lat, lon, alt = STADIUM_HOME
    feed(m.heartbeat_encode(2, 12, 157, PX4_OFFBOARD, 4))
    feed(m.gps_global_origin_encode(int(lat * 1e7), int(lon * 1e7), int(alt * 1e3), 0))
    feed(m.extended_sys_state_encode(0, 2))
    def first_estimate() -> None:
        feed(m.local_position_ned_encode(1000, 0, 0, 0, 0, 0, 0),
             m.attitude_quaternion_encode(1000, 1.0, 0.0, 0.0, 0.0, 0, 0, 0))

    first_estimate()
    link.prime = first_estimate
    f.params.update({"MPC_THR_HOVER": 0.5, "MPC_THR_MIN": 0.12, "MPC_THR_MAX": 1.0,
                     "MPC_TILTMAX_AIR": 45.0, "COM_OF_LOSS_T": 1.0})
    pf = f.preflight                   # what its steps would have found
    pf.hover_thrust_norm = 0.5
    pf.origin = f.state.origin
    pf.make_plan()
    f.log = pf.open_log()
    pf.start_stream()
    f.tracker.take_off(1.0 - 1.0 / f.tracker.rate_hz)   # the reference from t = 1 s
    f.supervisor.expect_mode(PX4_OFFBOARD)
    f.supervisor.in_flight = True
    out = []
    traj = f.tracker.trajectory
    assert traj is not None
    end = float(traj.duration_s) - 1.0
    for k in range(n):
        t = 1.0 + (k + 1) / RATE_HZ
        s = traj.sample(min(t - 1.0, end))
        p, v = s.p, s.v
        msgs = [m.attitude_quaternion_encode(int(t * 1000), *euler_to_quat(0.02, -0.01, s.yaw),
                                             0.01, 0.0, 0.0),
                m.local_position_ned_encode(int(t * 1000), p[0] + 0.02, p[1] - 0.01,
                                            p[2] + 0.01, v[0], v[1], v[2])]
        if k % 5 == 0:
            msgs.append(m.extended_sys_state_encode(0, 2))
        if k % 50 == 0:
            msgs.append(m.heartbeat_encode(2, 12, 157 | 128, PX4_OFFBOARD, 4))
        out.append(b"".join(vehicle.encode(x) for x in msgs))
    link._queue = out[::-1]
    return f, link


async def _drain(f: Any) -> None:
    # The estimate was fed with the host's clock when the flight was built; on a loaded host
    # (or with a fleet built one after another) more than the 0.75 s telemetry timeout can
    # pass before the reading starts, and the supervisor rightly calls it stale. Fed again
    # now, the canned datagrams start as fresh as a real link's would.
    f.link.prime()
    with contextlib.suppress(LinkError):
        await f._reader()


def run(quick: bool = False) -> list[Row]:
    n = 1500 if quick else 4000
    with tempfile.TemporaryDirectory() as tmp:
        f, link = make_flight(n, Path(tmp) / "flight.csv")
        asyncio.run(_drain(f))
        if f.log is not None:
            f.log.close()
    times = np.array(link.times[50:]) * 1e6          # skip the first, cold ones
    ok = f.setpoints_sent >= n - 1 and f.setpoints_refused == 0
    return [row(SECTION, "control datagram in -> setpoint out, no sockets", times, "us",
                detail=f"{f.setpoints_sent} setpoints, log on, p99 "
                       f"{np.percentile(times, 99):.0f} us"
                       + ("" if ok else "; SETPOINTS MISSING"))]


# ------------------------------------------------------------------ client capacity


class _TimedLink(_CannedLink):
    """Canned datagrams handed out at their own times (50 Hz from ``t0``, monotonic), as
    a vehicle's link would: ``recv`` sleeps until the next one is due; the latency is
    from that moment to the setpoint's ``send``."""

    def __init__(self, datagrams: list[bytes], t0: float) -> None:
        super().__init__(datagrams)
        self._due = t0
        self.last_arrival_s = math.nan
        self.latency: list[float] = []
        self.backlog = 0

    def send(self, data: bytes) -> None:
        self.sent += 1
        if data[:1] == b"\xfd" and len(data) > 9 and data[7] == 82:   # SET_ATTITUDE_TARGET
            self.latency.append(time.monotonic() - self.last_arrival_s)

    async def recv(self) -> bytes:
        if not self._queue:
            raise LinkError("end of the canned datagrams")
        wait = self._due - time.monotonic()
        if wait > 0:
            await asyncio.sleep(wait)
        self.last_arrival_s = self._due
        self._due += 1.0 / RATE_HZ
        return self._queue.pop()


def client_capacity(n: int, seconds: float = 10.0) -> dict[str, float]:
    """``n`` flights in one process and one event loop, each fed its vehicle's telemetry
    at 50 Hz of wall time (staggered over the period, as independent vehicles are), no
    mocks and no sockets: what the client alone costs. CPU share of one core, latency
    (from a datagram being due to its setpoint's send: the wait behind the other
    vehicles included) median and p99 in ms, setpoint rate per vehicle."""
    k = int(seconds * RATE_HZ)
    with tempfile.TemporaryDirectory() as tmp:
        made = [make_flight(k, Path(tmp) / f"flight_{i}.csv") for i in range(n)]
        t0 = time.monotonic() + 0.2
        for f, _ in made:       # the set-up took a while: its samples are fresh again
            st = f.state
            for name in ("position", "attitude", "heartbeat"):
                if getattr(st, name) is not None:
                    setattr(st, name, replace(getattr(st, name), arrival_s=t0 - 0.1))
        rng = np.random.default_rng(n)
        flights = []
        for f, canned in made:
            link = _TimedLink(canned._queue[::-1], t0 + float(rng.uniform(0, 1 / RATE_HZ)))
            f.link = link
            flights.append((f, link))

        async def all_of() -> float:
            c0 = time.process_time()
            await asyncio.gather(*(_drain(f) for f, _ in flights))
            return time.process_time() - c0

        w0 = time.monotonic()
        cpu = asyncio.run(all_of())
        wall = time.monotonic() - max(w0, t0)
        for f, _ in flights:
            if f.log is not None:
                f.log.close()
    lat = np.array([x for _, link in flights for x in link.latency]) * 1e3
    rates = [len(link.latency) / seconds for _, link in flights]
    return {"n": n, "cpu_share": cpu / wall, "median_ms": float(np.median(lat)),
            "p99_ms": float(np.percentile(lat, 99)), "min_rate_hz": min(rates),
            "setpoints": int(sum(f.setpoints_sent for f, _ in flights))}


if __name__ == "__main__":
    import json
    import sys

    if len(sys.argv) >= 3 and sys.argv[1] == "capacity":
        secs = float(sys.argv[3]) if len(sys.argv) > 3 else 10.0
        print(json.dumps(client_capacity(int(sys.argv[2]), secs)), flush=True)
