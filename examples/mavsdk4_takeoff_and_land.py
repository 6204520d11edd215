#!/usr/bin/env python3
"""Takeoff and land with MAVSDK-Python 4.x, the native binding (``pip install mavsdk``
now installs it; ``mavsdk>=4.1,<5`` is this project's pin): ``Mavsdk`` with a
configuration, ``add_any_connection``, ``first_autopilot``, then the plugins' async
classes on the system. The same flight as the 3.x example
(``examples/mavsdk3/takeoff_and_land.py``): wait for a global position and home, arm,
take off (PX4 goes to Hold at ``MIS_TAKEOFF_ALT``), hover, land, wait for the disarm.

    ibsmc-sim --speed 5 &
    python examples/mavsdk4_takeoff_and_land.py udpin://0.0.0.0:14540 --time-scale 5
"""

from __future__ import annotations

import argparse
import asyncio
from collections.abc import AsyncIterator, Callable
from typing import TypeVar

from mavsdk.asyncio import ComponentType, Configuration, Mavsdk
from mavsdk.asyncio.plugins.action import ActionAsync
from mavsdk.asyncio.plugins.telemetry import TelemetryAsync

T = TypeVar("T")


async def first(gen: AsyncIterator[T], pred: Callable[[T], bool]) -> T:
    async for item in gen:
        if pred(item):
            await gen.aclose()   # type: ignore[attr-defined]
            return item
    raise RuntimeError("the stream ended")


async def run(url: str, scale: float) -> None:
    config = Configuration.create_with_component_type(ComponentType.GROUND_STATION)
    async with Mavsdk(config) as mavsdk:
        await mavsdk.add_any_connection(url)
        print("Waiting for drone to connect...")
        system = await mavsdk.first_autopilot(timeout_s=30.0)
        if system is None:
            raise SystemExit("no autopilot found")
        print("-- Connected to drone!")
        telemetry, action = TelemetryAsync(system), ActionAsync(system)
        await first(telemetry.subscribe_health(),
                    lambda h: h.is_global_position_ok and h.is_home_position_ok)
        print("-- Global position estimate OK")
        print("-- Arming")
        await action.arm()
        print("-- Taking off")
        await action.takeoff()
        await asyncio.sleep(10 / scale)
        print("-- Landing")
        await action.land()
        await first(telemetry.subscribe_armed(), lambda armed: not armed)
        print("-- Landed and disarmed")


if __name__ == "__main__":
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("url", nargs="?", default="udpin://0.0.0.0:14540")
    p.add_argument("--time-scale", type=float, default=1.0)
    args = p.parse_args()
    asyncio.run(run(args.url, args.time_scale))
