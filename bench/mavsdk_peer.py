"""The IB-SMC flight loop as a MAVSDK-Python user would write it (the peer in the bench).

    python -m bench.mavsdk_peer --connect udpin://127.0.0.1:PORT --rate 50 --hold 8 \\
        --out result.json

MAVSDK-Python 4 (the native ``mavsdk`` package): telemetry subscriptions
(``subscribe_position_velocity_ned`` at ``--rate``, ``subscribe_attitude_quaternion`` at
``--rate``, the newest kept by a task), ``Action.arm``, ``Offboard.set_attitude`` (roll,
pitch, yaw in degrees, thrust 0..1) and ``Offboard.start``; the IB-SMC law and the
allocation from the project's library (``translational_law``, ``allocate_ned``, the
shipped flight gains), the hover mission's plan as the reference; when the reference
ends, ``Action.land`` and wait for the disarm. Time is the wall clock (MAVSDK's
``PositionVelocityNed`` carries no timestamp), as such a user's loop runs.

It writes one JSON object: per position update, the wall time from its arrival in the
Python loop to ``set_attitude`` returning (``loop_latency_s``), the number of updates and
setpoints, whether it landed, and the airborne window (monotonic) for the CPU sampling.
"""

from __future__ import annotations

import argparse
import asyncio
import json
import math
import sys
import time
from pathlib import Path
from typing import Any

import numpy as np

from ibsmc_offboard.control.allocation import allocate_ned
from ibsmc_offboard.control.ibsmc import TranslationalState, translational_law
from ibsmc_offboard.frames import quat_to_matrix
from ibsmc_offboard.params import CONFIG_DIR, load_airframe, load_gains


async def _first(gen: Any, pred: Any, timeout_s: float) -> Any:
    async def scan() -> Any:
        async for item in gen:
            if pred(item):
                return item
        return None
    try:
        return await asyncio.wait_for(scan(), timeout_s)
    finally:
        await gen.aclose()


async def fly(url: str, mission_path: Path, rate_hz: float, out: dict[str, Any]) -> None:
    from mavsdk.asyncio import ComponentType, Configuration, Mavsdk
    from mavsdk.asyncio.plugins.action import ActionAsync
    from mavsdk.asyncio.plugins.offboard import Attitude, OffboardAsync
    from mavsdk.asyncio.plugins.telemetry import TelemetryAsync

    from ibsmc_offboard.mission import load_mission, plan
    from ibsmc_offboard.simflight import STADIUM_HOME

    af = load_airframe(CONFIG_DIR / "airframe_x.yaml")
    gains = load_gains(CONFIG_DIR / "gains_flight.yaml").translational
    config = Configuration.create_with_component_type(ComponentType.GROUND_STATION)
    async with Mavsdk(config) as mavsdk:
        await mavsdk.add_any_connection(url)
        system = await mavsdk.first_autopilot(timeout_s=30.0)
        tel, act, off = TelemetryAsync(system), ActionAsync(system), OffboardAsync(system)
        await _first(tel.subscribe_health(), lambda h: h.is_local_position_ok
                     and h.is_armable, 30.0)
        await tel.set_rate_position_velocity_ned(rate_hz)
        await tel.set_rate_attitude_quaternion(rate_hz)
        att: dict[str, Any] = {}

        async def attitude() -> None:
            async for q in tel.subscribe_attitude_quaternion():
                att["q"] = (q.w, q.x, q.y, q.z)

        att_task = asyncio.create_task(attitude())
        start = await tel.position_velocity_ned()
        p0 = (start.position.north_m, start.position.east_m, start.position.down_m)
        traj = plan(load_mission(mission_path), *STADIUM_HOME, start_ned=p0,
                    start_yaw_rad=0.0).trajectory
        hover = 0.5                                   # MPC_THR_HOVER (the mock's)
        await off.set_attitude(Attitude(0.0, 0.0, 0.0, 0.0))
        await act.arm()
        await off.start()
        state = TranslationalState.zero()
        lat: list[float] = []
        n_pos = n_sp = 0
        t0 = last = time.monotonic()
        out["air_from"] = t0
        async for pv in tel.subscribe_position_velocity_ned():
            t_in = time.monotonic()
            n_pos += 1
            tau = t_in - t0
            if tau > float(traj.duration_s) or "q" not in att:
                if tau > float(traj.duration_s):
                    break
                continue
            dt = min(max(t_in - last, 1e-3), 0.1)
            last = t_in
            ref = traj.sample(tau)
            p = (pv.position.north_m, pv.position.east_m, pv.position.down_m)
            v = (pv.velocity.north_m_s, pv.velocity.east_m_s, pv.velocity.down_m_s)
            o = translational_law(gains, state, ref.p, ref.v, ref.a, p, v, dt,
                                  integrate=tau > 2.0)
            cmd = allocate_ned(o.alpha4, float(ref.yaw), quat_to_matrix(att["q"]),
                               af.mass_kg, af.gravity_m_s2, hover,
                               tilt_max_rad=math.radians(35.0), thrust_min_norm=0.12)
            state = o.next_state()
            await off.set_attitude(Attitude(math.degrees(cmd.roll_d), math.degrees(cmd.pitch_d),
                                            math.degrees(cmd.yaw_d), float(cmd.thrust_norm)))
            n_sp += 1
            lat.append(time.monotonic() - t_in)
        out["air_to"] = time.monotonic()
        await act.land()
        landed = await _first(tel.subscribe_armed(), lambda a: not a, 60.0)
        att_task.cancel()
        out.update({"landed": landed is not None, "positions": n_pos, "setpoints": n_sp,
                    "loop_latency_s": lat, "wall_s": time.monotonic() - t0})


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="python -m bench.mavsdk_peer")
    p.add_argument("--connect", required=True)
    p.add_argument("--mission", type=Path, required=True)
    p.add_argument("--rate", type=float, default=50.0)
    p.add_argument("--out", type=Path, required=True)
    args = p.parse_args(argv)
    out: dict[str, Any] = {"rate_hz": args.rate}
    try:
        asyncio.run(asyncio.wait_for(fly(args.connect, args.mission, args.rate, out), 180.0))
    except Exception as exc:  # the bench reads the reason
        out["error"] = f"{type(exc).__name__}: {exc}"
    lat = np.asarray(out.get("loop_latency_s", []))
    print(f"mavsdk peer: {out.get('setpoints', 0)} setpoints, loop latency median "
          f"{np.median(lat) * 1e3 if lat.size else math.nan:.2f} ms", flush=True)
    args.out.write_text(json.dumps(out))
    return 0 if out.get("landed") else 1


if __name__ == "__main__":
    sys.exit(main())
