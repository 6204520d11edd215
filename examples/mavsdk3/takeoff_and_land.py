#!/usr/bin/env python3
"""Takeoff and land with MAVSDK-Python 3.x (the gRPC ``System()`` API).

Written for this project as an equivalent of MAVSDK-Python's published example
``examples/takeoff_and_land.py`` (the same calls in the same order: connect, wait for the
connection and a global position and home, arm, take off, hover 10 s, land), since the
published file is not shipped in the ``mavsdk`` wheel and code from elsewhere is not
copied here. Two differences, both for running it against a mock faster than real time:
the URL is the first argument (default ``udpin://0.0.0.0:14540``, the example's) and
``--time-scale K`` divides its waits by K. Needs ``mavsdk>=3,<4`` (``make venv-mavsdk3``).

    .venv-mavsdk3/bin/python examples/mavsdk3/takeoff_and_land.py udpin://0.0.0.0:14540
"""

import argparse
import asyncio

from mavsdk import System


async def run(url: str, scale: float) -> None:
    drone = System()
    await drone.connect(system_address=url)

    texts = asyncio.ensure_future(print_status_text(drone))

    print("Waiting for drone to connect...")
    async for state in drone.core.connection_state():
        if state.is_connected:
            print("-- Connected to drone!")
            break

    print("Waiting for drone to have a global position estimate...")
    async for health in drone.telemetry.health():
        if health.is_global_position_ok and health.is_home_position_ok:
            print("-- Global position estimate OK")
            break

    print("-- Arming")
    await drone.action.arm()
    print("-- Taking off")
    await drone.action.takeoff()
    await asyncio.sleep(10 / scale)
    print("-- Landing")
    await drone.action.land()
    texts.cancel()


async def print_status_text(drone: System) -> None:
    try:
        async for text in drone.telemetry.status_text():
            print(f"Status: {text.type}: {text.text}")
    except asyncio.CancelledError:
        return


if __name__ == "__main__":
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("url", nargs="?", default="udpin://0.0.0.0:14540")
    p.add_argument("--time-scale", type=float, default=1.0)
    args = p.parse_args()
    asyncio.run(run(args.url, args.time_scale))
