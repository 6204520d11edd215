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
from pathlib import Path
from typing import Any

import numpy as np

from ibsmc_offboard import flight as fl
from ibsmc_offboard.demo import STADIUM, STADIUM_HOME
from ibsmc_offboard.errors import LinkError
from ibsmc_offboard.frames import euler_to_quat
from ibsmc_offboard.mavlink.codec import MavCodec
from ibsmc_offboard.mission import load_mission
from ibsmc_offboard.params import load_airframe, load_gains

from .table import Row, row

SECTION = "loop"
RATE_HZ = 50.0
PX4_OFFBOARD = 6 << 16


class _CannedLink:
    """A link whose ``recv`` hands out prepared datagrams and times each one's handling."""

    datagram = True

    def __init__(self, datagrams: list[bytes]) -> None:
        self._queue = datagrams[::-1]
        self.sent = 0
        self.times: list[float] = []
        self._t = math.nan
        self.stats = None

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
            f.state.update(msg, time.monotonic())

    lat, lon, alt = STADIUM_HOME
    feed(m.heartbeat_encode(2, 12, 157, PX4_OFFBOARD, 4))
    feed(m.gps_global_origin_encode(int(lat * 1e7), int(lon * 1e7), int(alt * 1e3), 0))
    feed(m.extended_sys_state_encode(0, 2))
    feed(m.local_position_ned_encode(1000, 0, 0, 0, 0, 0, 0),
         m.attitude_quaternion_encode(1000, 1.0, 0.0, 0.0, 0.0, 0, 0, 0))
    f.params = {"MPC_THR_HOVER": 0.5, "MPC_THR_MIN": 0.12, "MPC_THR_MAX": 1.0,
                "MPC_TILTMAX_AIR": 45.0, "COM_OF_LOSS_T": 1.0}
    f.hover_thrust_norm = 0.5
    f._make_plan()
    f._open_log()
    f._start_stream()
    f._mode, f._t0 = "trajectory", 1.0
    f.supervisor.expect_mode(PX4_OFFBOARD)
    f.supervisor.in_flight = True
    out = []
    end = float(f.trajectory.duration_s) - 1.0
    for k in range(n):
        t = 1.0 + (k + 1) / RATE_HZ
        s = f.trajectory.sample(min(t - 1.0, end))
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
