"""MAVLink codec throughput: ``python -m bench --only codec``.

The input is real: the mock's offboard link (PX4's onboard stream set, about 20 message
types at their default rates) recorded for a few vehicle seconds over loopback UDP while
it hovers. Then, on the same bytes, timed in repeats of the whole recording:

* decode, project path: ``MavCodec.decode(datagram, datagram=True)`` per datagram (our
  framing, resynchronisation and the signing policy hook, then pymavlink's generated
  unpacking of one delimited frame);
* decode, plain pymavlink: ``MAVLink.parse_buffer(datagram)`` with robust parsing;
* encode, project path: ``MavCodec.encode(msg)`` (sequence number, counters, signing hook);
* encode, plain pymavlink: ``msg.pack(mav)`` and the sequence increment ``mav.send`` does.

Messages per second (median of the repeats, with the spread).
"""

from __future__ import annotations

import asyncio
import math
import socket
import time
from dataclasses import replace
from typing import Any

import numpy as np

from ibsmc_offboard.mavlink.codec import MavCodec, mavlink2
from sitl_mock.config import SimConfig
from sitl_mock.sim import Simulator

from .table import Row, row

SECTION = "codec"
INSTANCE = 53


async def record_onboard_stream(vehicle_s: float = 3.0, instance: int = INSTANCE
                                ) -> list[bytes]:
    """The datagrams of the mock's offboard link over ``vehicle_s`` of a hover (flat out)."""
    rx = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    rx.bind(("127.0.0.1", 0))
    rx.setblocking(False)
    port = rx.getsockname()[1]
    cfg = SimConfig(speed=0.0, instance=instance, gcs=False, offboard_remote_port=port,
                    stats_interval_s=1e9)
    sim = Simulator(cfg)
    await sim.start()
    got: list[bytes] = []
    try:
        sim.cfg = replace(sim.cfg, duration_s=2.0)       # boot: GPS fix, estimator
        await sim.run()
        while True:                                      # drop the boot's datagrams
            try:
                rx.recv(65536)
            except BlockingIOError:
                break
        sim._stop.clear()
        sim.cfg = replace(sim.cfg, duration_s=2.0 + vehicle_s)
        run = asyncio.ensure_future(sim.run())
        while not run.done():
            await asyncio.sleep(0.001)
            while True:
                try:
                    got.append(rx.recv(65536))
                except BlockingIOError:
                    break
        await run
        await asyncio.sleep(0.05)
        while True:
            try:
                got.append(rx.recv(65536))
            except BlockingIOError:
                break
    finally:
        await sim.close()
        rx.close()
    return got


def _rates(fns: list[Any], count: int, repeats: int) -> list[np.ndarray]:
    """Messages per second of each of ``fns`` (each handles ``count`` messages), the
    repeats interleaved (A B C D A B C D ...) so that a busy machine slows all alike."""
    for fn in fns:
        fn()                                              # warm-up
    out: list[list[float]] = [[] for _ in fns]
    for _ in range(repeats):
        for k, fn in enumerate(fns):
            t0 = time.perf_counter()
            fn()
            out[k].append(count / (time.perf_counter() - t0))
    return [np.array(x) for x in out]


def run(quick: bool = False) -> list[Row]:
    datagrams = asyncio.run(record_onboard_stream(2.0 if quick else 4.0))
    repeats = 7 if quick else 21
    probe = MavCodec(255, 190)
    msgs = [m for d in datagrams for m in probe.decode(d, datagram=True)]
    n = len(msgs)
    kinds = len({m.get_msgId() for m in msgs})
    nbytes = sum(len(d) for d in datagrams)

    def decode_codec() -> None:
        codec = MavCodec(255, 190)
        for d in datagrams:
            codec.decode(d, datagram=True)

    def decode_plain() -> None:
        mav = mavlink2.MAVLink(None, srcSystem=255, srcComponent=190)
        mav.robust_parsing = True
        for d in datagrams:
            mav.parse_buffer(d)

    def encode_codec() -> None:
        codec = MavCodec(1, 1)
        for m in msgs:
            codec.encode(m)

    def encode_plain() -> None:
        mav = mavlink2.MAVLink(None, srcSystem=1, srcComponent=1)
        for m in msgs:
            m.pack(mav)
            mav.seq = (mav.seq + 1) % 256

    check = MavCodec(255, 190)
    plain = mavlink2.MAVLink(None, srcSystem=255, srcComponent=190)
    plain.robust_parsing = True
    same = sum(len(check.decode(d, datagram=True)) for d in datagrams) == \
        sum(len(plain.parse_buffer(d) or []) for d in datagrams)
    dec_c, dec_p, enc_c, enc_p = _rates([decode_codec, decode_plain, encode_codec,
                                         encode_plain], n, repeats)
    what = f"{n} msgs, {kinds} types, {len(datagrams)} datagrams, {nbytes / 1e3:.0f} kB"
    dc, dp = float(np.median(dec_c)), float(np.median(dec_p))
    ec, ep = float(np.median(enc_c)), float(np.median(enc_p))
    return [
        row(SECTION, "decode, MavCodec (project path)", dec_c, "msgs/s",
            detail=f"{dc / dp:.2f}x pymavlink; {what}"
                   + ("" if same else "; MESSAGE COUNTS DIFFER")),
        row(SECTION, "decode, plain pymavlink parse_buffer", dec_p, "msgs/s"),
        row(SECTION, "encode, MavCodec.encode", enc_c, "msgs/s",
            detail=f"{ec / ep:.2f}x pymavlink"),
        row(SECTION, "encode, plain pymavlink msg.pack", enc_p, "msgs/s"),
    ] if math.isfinite(dp) else []
