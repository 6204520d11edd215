"""MAVSDK's MissionRaw and Mission plugins against the mock (a subprocess over UDP).

MissionRaw: upload, download (the items as PX4 stores them), clear. Mission: a two-leg
plan with a speed, flown in AUTO.MISSION after Action's arm, followed on MAVSDK's mission
progress to its end, then Hold ("Mission finished, loitering" -> Commander's Hold), land.
"""

from __future__ import annotations

import asyncio
import math
from pathlib import Path
from typing import Any

from _mockproc import MockProc, mock_process
from mavsdk.asyncio import ComponentType, Configuration, Mavsdk
from mavsdk.asyncio.plugins.action import ActionAsync
from mavsdk.asyncio.plugins.mission import MissionAsync, MissionItem, MissionPlan
from mavsdk.asyncio.plugins.mission_raw import MissionItem as RawItem
from mavsdk.asyncio.plugins.mission_raw import MissionRawAsync
from mavsdk.asyncio.plugins.telemetry import FlightMode, TelemetryAsync
from test_mock_mavsdk import first, retry

from ibsmc_offboard.geodesy import project, reproject
from sitl_mock.config import HOME_P1

NAN = float("nan")


def raw_items() -> list[RawItem]:
    lat0, lon0 = HOME_P1[0], HOME_P1[1]
    a = reproject(10.0, 0.0, lat0, lon0)

    def it(seq: int, frame: int, cmd: int, p: tuple[float, float, float, float],
           lat: float, lon: float, alt: float) -> RawItem:
        return RawItem(seq, frame, cmd, 1 if seq == 0 else 0, 1, *p, int(round(lat * 1e7)),
                       int(round(lon * 1e7)), alt, 0)
    return [it(0, 6, 22, (0, 0, 0, NAN), lat0, lon0, 5.0),
            it(1, 2, 178, (1, 4.0, -1, 0), 0, 0, 0),
            it(2, 6, 16, (0, 1.5, 0, 90.0), a[0], a[1], 5.0),
            it(3, 6, 21, (0, 0, 0, NAN), a[0], a[1], 0.0)]


def plan() -> MissionPlan:
    lat0, lon0 = HOME_P1[0], HOME_P1[1]
    legs = [reproject(8.0, 0.0, lat0, lon0), reproject(8.0, 8.0, lat0, lon0)]
    cam = MissionItem.CameraAction.NONE
    act = MissionItem.VehicleAction.NONE
    return MissionPlan([MissionItem(lat, lon, 4.0, 3.0, True, NAN, NAN, cam, NAN, NAN, 1.0,
                                    NAN, NAN, act) for lat, lon in legs])


async def session(mock: MockProc) -> dict[str, Any]:
    out: dict[str, Any] = {}
    config = Configuration.create_with_component_type(ComponentType.GROUND_STATION)
    async with Mavsdk(config) as mavsdk:
        await mavsdk.add_any_connection(f"udpin://127.0.0.1:{mock.client_port}")
        system = await mavsdk.first_autopilot(timeout_s=20.0)
        assert system is not None
        raw, mis = MissionRawAsync(system), MissionAsync(system)
        tel, act = TelemetryAsync(system), ActionAsync(system)
        await first(tel.subscribe_health(), lambda h: h.is_global_position_ok
                    and h.is_home_position_ok, 20, "health ok")

        # MissionRaw: upload, download, clear
        items = raw_items()
        await raw.upload_mission(items)
        back = await raw.download_mission()
        out["raw"] = [(b.seq, b.frame, b.command, b.current, b.x, b.y, b.z, b.param2,
                       b.param4) for b in back]
        await raw.clear_mission()
        out["raw_after_clear"] = len(await raw.download_mission())

        # Mission: upload, arm, start, follow the progress to the end, land
        await mis.set_return_to_launch_after_mission(False)
        await mis.upload_mission(plan())
        await retry(act.arm)
        await mis.start_mission()
        await first(tel.subscribe_flight_mode(), lambda m: m == FlightMode.MISSION, 10,
                    "Mission mode")
        progress = []
        async def follow() -> None:
            async for p in mis.subscribe_mission_progress():
                progress.append((p.current, p.total))
                if p.current == p.total:
                    return
        await asyncio.wait_for(follow(), 60)
        out["progress"] = progress
        out["finished"] = await mis.is_mission_finished()
        await first(tel.subscribe_flight_mode(), lambda m: m == FlightMode.HOLD, 10,
                    "Hold after the mission")
        pos = await tel.position()
        out["end"] = (pos.latitude_deg, pos.longitude_deg, pos.relative_altitude_m)
        await act.land()
        await first(tel.subscribe_armed(), lambda a: not a, 40, "disarm after landing")
    return out


def test_mavsdk_mission_raw_and_mission(tmp_path: Path) -> None:
    with mock_process(tmp_path, 9, 10.0) as mock:
        out = asyncio.run(asyncio.wait_for(session(mock), 150))
    raw = out["raw"]
    sent = raw_items()
    assert [r[2] for r in raw] == [s.command for s in sent]
    assert [r[1] for r in raw] == [6, 2, 6, 6]
    assert raw[0][3] == 1 and raw[2][4:6] == (sent[2].x, sent[2].y)
    assert raw[1][7] == 4.0                       # DO_CHANGE_SPEED param2
    assert raw[2][7] == 1.5 and abs(raw[2][8] - 90.0) < 1e-3
    assert out["raw_after_clear"] == 0
    assert out["progress"][-1] == (2, 2) and out["finished"]
    lat0, lon0 = HOME_P1[0], HOME_P1[1]
    end = reproject(8.0, 8.0, lat0, lon0)
    n, e = project(out["end"][0], out["end"][1], end[0], end[1])
    assert math.hypot(n, e) < 2.5, (n, e)       # holding at the last waypoint
    assert abs(out["end"][2] - 4.0) < 1.0
