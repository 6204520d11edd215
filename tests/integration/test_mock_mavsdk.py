"""MAVSDK (the native v4 ``mavsdk`` package) flies the mock in a subprocess over UDP.

Discovery as a PX4 multicopter, position near home, arm / takeoff / land with the Action
plugin, then offboard attitude + thrust that climbs when the thrust exceeds hover.
Run at 10x: MAVSDK streams offboard setpoints at 20 Hz of wall time, which is 2 Hz of
vehicle time, still inside COM_OF_LOSS_T.
"""

from __future__ import annotations

import asyncio
import math
from collections.abc import AsyncIterator, Awaitable, Callable
from pathlib import Path
from typing import Any, TypeVar

from _mockproc import MockProc, mock_process
from mavsdk.asyncio import Autopilot, ComponentType, Configuration, Mavsdk, Vehicle
from mavsdk.asyncio.plugins.action import ActionAsync
from mavsdk.asyncio.plugins.offboard import Attitude, OffboardAsync
from mavsdk.asyncio.plugins.telemetry import FlightMode, TelemetryAsync

from ibsmc_offboard.geodesy import project
from sitl_mock.config import HOME_P1

T = TypeVar("T")


async def first(gen: AsyncIterator[T], pred: Callable[[T], bool], timeout_s: float,
                what: str) -> T:
    async def scan() -> T:
        async for item in gen:
            if pred(item):
                return item
        raise AssertionError(f"{what}: stream ended")
    try:
        return await asyncio.wait_for(scan(), timeout_s)
    except asyncio.TimeoutError:
        raise AssertionError(f"timed out waiting for {what}") from None
    finally:
        await gen.aclose()   # type: ignore[attr-defined]


async def retry(call: Callable[[], Awaitable[Any]], tries: int = 3) -> None:
    """An Action call, retried if the vehicle was not ready yet (a client would too)."""
    for k in range(tries):
        try:
            await call()
            return
        except Exception:
            if k == tries - 1:
                raise
            await asyncio.sleep(0.3)


async def fly(mock: MockProc) -> dict[str, float]:
    out: dict[str, float] = {}
    config = Configuration.create_with_component_type(ComponentType.GROUND_STATION)
    async with Mavsdk(config) as mavsdk:
        await mavsdk.add_any_connection(f"udpin://127.0.0.1:{mock.client_port}")
        system = await mavsdk.first_autopilot(timeout_s=20.0)
        assert system is not None, "MAVSDK found no autopilot"
        assert await system.autopilot_type() == Autopilot.PX4
        assert await system.vehicle_type() == Vehicle.MULTICOPTER
        assert await system.get_system_id() == mock.sysid
        tel, act, off = TelemetryAsync(system), ActionAsync(system), OffboardAsync(system)

        await first(tel.subscribe_health(), lambda h: h.is_global_position_ok
                    and h.is_home_position_ok and h.is_armable, 20, "health ok")
        home = await first(tel.subscribe_home(), lambda h: math.isfinite(h.latitude_deg),
                           10, "home")
        pos = await first(tel.subscribe_position(), lambda p: math.isfinite(p.latitude_deg),
                          10, "position")
        out["home_from_p1_m"] = math.hypot(*project(home.latitude_deg, home.longitude_deg,
                                                    HOME_P1[0], HOME_P1[1]))
        out["pos_from_home_m"] = math.hypot(*project(pos.latitude_deg, pos.longitude_deg,
                                                     home.latitude_deg, home.longitude_deg))
        out["home_alt_m"] = home.absolute_altitude_m

        # Action: arm, take off to MIS_TAKEOFF_ALT, land, auto-disarm
        await retry(act.arm)
        await first(tel.subscribe_armed(), lambda a: a, 10, "armed")
        await act.takeoff()
        await first(tel.subscribe_in_air(), lambda a: a, 15, "in air")
        await first(tel.subscribe_flight_mode(), lambda m: m == FlightMode.HOLD, 20,
                    "Hold after takeoff")
        await asyncio.sleep(0.5)          # 5 s of vehicle time hovering in Hold
        alts = []
        async for p in tel.subscribe_position():
            alts.append(p.relative_altitude_m)
            if len(alts) >= 20:
                break
        out["hover_alt_min_m"], out["hover_alt_max_m"] = min(alts), max(alts)
        await act.land()
        await first(tel.subscribe_flight_mode(), lambda m: m == FlightMode.LAND, 10, "Land")
        await first(tel.subscribe_armed(), lambda a: not a, 30, "auto-disarm after landing")
        landed = await tel.position()
        out["landed_alt_m"] = landed.relative_altitude_m

        # Offboard: attitude + thrust above hover (MPC_THR_HOVER 0.5) climbs
        await retry(act.arm)
        await off.set_attitude(Attitude(0.0, 0.0, 0.0, 0.65))
        await off.start()
        await first(tel.subscribe_flight_mode(), lambda m: m == FlightMode.OFFBOARD, 10,
                    "Offboard")
        p = await first(tel.subscribe_position(), lambda p: p.relative_altitude_m > 3.0, 20,
                        "climb in offboard")
        out["offboard_alt_m"] = p.relative_altitude_m
        await off.set_attitude(Attitude(0.0, 0.0, 0.0, 0.5))
        await off.stop()                  # MAVSDK switches to Hold
        await act.land()
        await first(tel.subscribe_armed(), lambda a: not a, 40, "disarm after 2nd landing")
    return out


def test_mavsdk_flies_the_mock(tmp_path: Path) -> None:
    with mock_process(tmp_path, 6, 10.0) as mock:
        out = asyncio.run(asyncio.wait_for(fly(mock), 120))
    assert out["home_from_p1_m"] < 3.0          # the stadium's P1, within the GPS error
    assert out["pos_from_home_m"] < 1.0
    assert 25.0 < out["home_alt_m"] < 35.0      # 30 m AMSL
    assert abs(out["hover_alt_min_m"] - 2.5) < 0.3 and abs(out["hover_alt_max_m"] - 2.5) < 0.3
    # on the ground again; the estimate's height has drifted with the GPS error since home
    # was set at arming (the truth-based 0.3 m landing check is in test_mock_core)
    assert abs(out["landed_alt_m"]) < 0.8
    assert out["offboard_alt_m"] > 3.0
