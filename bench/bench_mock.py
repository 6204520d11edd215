"""The mock autopilot's speed: ``python -m bench.bench_mock`` from the repo root.

1. Real-time factor of the mock flying (hovering in Hold after a takeoff) at the default
   physics rate (500 Hz) and at 1000 Hz, with every stream on on both UDP links (offboard
   at PX4's onboard rates, GCS at normal rates) and the sockets really sending. The mock
   runs flat out (``--speed 0``) in this process, pinned to one CPU where the OS allows.
2. Wall time of a MAVSDK arm - takeoff - land (to disarm) sequence against the mock in a
   subprocess at ``--speed 10`` (vehicle time about 25 s).

Aim (issue 3): at least 20 times faster than real time on one core.
"""

from __future__ import annotations

import asyncio
import contextlib
import math
import os
import subprocess
import sys
import time
from dataclasses import replace
from pathlib import Path

from sitl_mock.config import SimConfig
from sitl_mock.sim import Simulator

ROOT = Path(__file__).resolve().parents[1]
INSTANCE = 9


async def rtf_windows(physics_rate_hz: float, windows: int = 1, window_s: float = 20.0,
                      instance: int = INSTANCE) -> tuple[list[float], int]:
    """Real-time factors of ``windows`` consecutive ``window_s`` (vehicle time) of a hover
    after a takeoff, flat out, every stream on, and the messages per vehicle second."""
    cfg = SimConfig(speed=0.0, instance=instance, physics_rate_hz=physics_rate_hz,
                    gcs_remote_port=15549, stats_interval_s=1e9)
    sim = Simulator(cfg)
    await sim.start()
    v = sim.vehicle

    async def until(t: float) -> None:
        sim.cfg = replace(sim.cfg, duration_s=t)
        sim._stop.clear()
        await sim.run()

    try:
        await until(3.0)
        assert v.commander.arm(v.t).result == 0
        assert v.commander.command(22, [math.nan] * 7, v.t, 190).result == 0
        await until(13.0)
        assert not v.landed
        frames0 = sum(ep.stats.frames_out for ep in sim.endpoints)
        sim_start = v.t
        rtfs = []
        for k in range(windows):
            wall0, sim0 = time.perf_counter(), v.t
            await until(13.0 + (k + 1) * window_s)
            rtfs.append((v.t - sim0) / (time.perf_counter() - wall0))
        frames = sum(ep.stats.frames_out for ep in sim.endpoints) - frames0
        return rtfs, int(frames / (v.t - sim_start))
    finally:
        await sim.close()


async def _rtf(physics_rate_hz: float, hover_s: float = 20.0) -> tuple[float, int]:
    rtfs, msgs = await rtf_windows(physics_rate_hz, 1, hover_s)
    return rtfs[0], msgs


async def _mavsdk_sequence() -> float:
    from mavsdk.asyncio import ComponentType, Configuration, Mavsdk
    from mavsdk.asyncio.plugins.action import ActionAsync
    from mavsdk.asyncio.plugins.telemetry import FlightMode, TelemetryAsync

    proc = subprocess.Popen([sys.executable, "-m", "sitl_mock", "--instance", str(INSTANCE),
                             "--speed", "10", "--no-gcs"], cwd=ROOT, stdout=subprocess.PIPE,
                            stderr=subprocess.DEVNULL, text=True)
    try:
        assert proc.stdout is not None and "ready" in proc.stdout.readline()
        config = Configuration.create_with_component_type(ComponentType.GROUND_STATION)
        async with Mavsdk(config) as mavsdk:
            await mavsdk.add_any_connection(f"udpin://127.0.0.1:{14540 + INSTANCE}")
            system = await mavsdk.first_autopilot(timeout_s=20.0)
            assert system is not None
            tel, act = TelemetryAsync(system), ActionAsync(system)
            async for h in tel.subscribe_health():
                if h.is_armable and h.is_home_position_ok:
                    break
            t0 = time.perf_counter()
            await act.arm()
            await act.takeoff()
            async for m in tel.subscribe_flight_mode():
                if m == FlightMode.HOLD and await tel.in_air():
                    break
            await act.land()
            async for armed in tel.subscribe_armed():
                if not armed:
                    break
            return time.perf_counter() - t0
    finally:
        proc.terminate()
        with contextlib.suppress(subprocess.TimeoutExpired):
            proc.wait(10)


def main() -> None:
    with contextlib.suppress(AttributeError, OSError):
        os.sched_setaffinity(0, {min(os.sched_getaffinity(0))})   # one core
    for rate in (500.0, 1000.0):
        rtf, msgs = asyncio.run(_rtf(rate))
        print(f"mock real-time factor, hovering, physics {rate:.0f} Hz, all streams on "
              f"({msgs} messages per vehicle second on 2 links): {rtf:.1f}x")
    with contextlib.suppress(AttributeError, OSError):
        os.sched_setaffinity(0, set(range(os.cpu_count() or 1)))
    wall = asyncio.run(_mavsdk_sequence())
    print(f"MAVSDK arm - takeoff - land - disarm at --speed 10: {wall:.2f} s wall "
          f"(~{wall * 10:.0f} s vehicle time)")


if __name__ == "__main__":
    main()
