#!/usr/bin/env python3
"""Offboard position control in NED with MAVSDK-Python 3.x (the gRPC ``System()`` API).

Written for this project as an equivalent of MAVSDK-Python's published example
``examples/offboard_position_ned.py`` (the same calls and setpoints in the same order:
arm, an initial setpoint at 0, 0, 0, start offboard, 5 m up, 5 m north facing east,
10 m east, back down to 0 m facing south, stop offboard), since the published file is not
shipped in the ``mavsdk`` wheel and code from elsewhere is not copied here. Two
differences, for running it against a mock faster than real time: the URL is the first
argument (default ``udpin://0.0.0.0:14540``) and ``--time-scale K`` divides its waits by K.
Needs ``mavsdk>=3,<4`` (``make venv-mavsdk3``).
"""

import argparse
import asyncio

from mavsdk import System
from mavsdk.offboard import OffboardError, PositionNedYaw


async def run(url: str, scale: float) -> None:
    drone = System()
    await drone.connect(system_address=url)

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
    print("-- Setting initial setpoint")
    await drone.offboard.set_position_ned(PositionNedYaw(0.0, 0.0, 0.0, 0.0))
    print("-- Starting offboard")
    try:
        await drone.offboard.start()
    except OffboardError as error:
        print(f"Starting offboard mode failed with error code: {error._result.result}")
        print("-- Disarming")
        await drone.action.disarm()
        return

    for north, east, down, yaw, wait in ((0.0, 0.0, -5.0, 0.0, 10), (5.0, 0.0, -5.0, 90.0, 10),
                                         (5.0, 10.0, -5.0, 90.0, 15),
                                         (0.0, 10.0, 0.0, 180.0, 10)):
        print(f"-- Go {north:g} m North, {east:g} m East, {down:g} m Down, yaw {yaw:g}")
        await drone.offboard.set_position_ned(PositionNedYaw(north, east, down, yaw))
        await asyncio.sleep(wait / scale)

    print("-- Stopping offboard")
    try:
        await drone.offboard.stop()
    except OffboardError as error:
        print(f"Stopping offboard mode failed with error code: {error._result.result}")


if __name__ == "__main__":
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("url", nargs="?", default="udpin://0.0.0.0:14540")
    p.add_argument("--time-scale", type=float, default=1.0)
    args = p.parse_args()
    asyncio.run(run(args.url, args.time_scale))
