"""The stadium mission end to end, as fast as it still tracks: ``python -m bench --only stadium``.

Each try is what CI's end-to-end test does (``demo.run_flight``): start ``python -m
sitl_mock`` (sensor noise on, seed 7, ground truth on) at ``--speed S``, fly
``missions/stadium.yaml`` with ``ibsmc-fly``, stop the mock. The wall time is from the
mock's start to ``ibsmc-fly``'s exit. A speed passes the tracking test of
``tests/test_flight_e2e.py`` when the flight lands and disarms (exit 0), passes every
waypoint, refuses no setpoint and keeps the tracking-phase error (desired minus
estimate) at 3-D RMS <= 0.15 m and max <= 0.5 m. Speeds are tried upwards until one
fails (or stops getting faster: the mock at its CPU limit); the highest passing one is
flown again for the spread.
"""

from __future__ import annotations

import socket
import tempfile
import time
from pathlib import Path
from typing import Any

from ibsmc_offboard.demo import STADIUM, run_flight

from .table import Row, missing, row

SECTION = "stadium"
INSTANCE = 54
RMS_MAX_M = 0.15
MAX_M = 0.5


def _free_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def fly_once(speed: float, out: Path) -> dict[str, Any]:
    t0 = time.monotonic()
    res = run_flight(STADIUM, out, instance=INSTANCE, speed=speed, seed=7, quiet=True,
                     timeout_s=240.0, remote_port=_free_port())
    res["wall_s"] = time.monotonic() - t0
    tk = (res.get("summary") or {}).get("tracking") or {}
    res["rms_m"], res["max_m"] = tk.get("rms_3d_m", float("nan")), tk.get("max_3d_m",
                                                                        float("nan"))
    res["passed"] = bool(res.get("exit_code") == 0 and res.get("landed") and res.get("disarmed")
                         and res.get("waypoints") and all(w["passed"] for w in res["waypoints"])
                         and res.get("setpoints_refused", 1) == 0
                         and res["rms_m"] <= RMS_MAX_M and res["max_m"] <= MAX_M)
    return res


def run(quick: bool = False, speeds: list[float] | None = None,
        log: Any = None) -> list[Row]:
    speeds = speeds or ([10.0, 20.0] if quick else [10.0, 15.0, 20.0, 25.0, 30.0, 40.0])
    tries: list[tuple[float, dict[str, Any]]] = []
    with tempfile.TemporaryDirectory() as tmp:
        for k, speed in enumerate(speeds):
            res = fly_once(speed, Path(tmp) / f"s{k}")
            tries.append((speed, res))
            if log is not None:
                log(f"stadium at --speed {speed:g}: {'pass' if res['passed'] else 'FAIL'}, "
                    f"{res['wall_s']:.1f} s wall, tracking RMS {res['rms_m']:.3f} m, max "
                    f"{res['max_m']:.3f} m, exit {res.get('exit_code')}")
            passed = [r for _, r in tries if r["passed"]]
            if not res["passed"]:
                break
            if len(passed) >= 2 and passed[-1]["wall_s"] > 0.95 * passed[-2]["wall_s"]:
                break               # no faster any more: the mock (or the host) is the limit
        best = max(((s, r) for s, r in tries if r["passed"]), default=None,
                   key=lambda sr: sr[0])
        if best is None:
            s0, r0 = tries[0]
            return [missing(SECTION, "stadium mission end to end, wall", "s",
                            f"no speed passed (--speed {s0:g}: exit {r0.get('exit_code')}, "
                            f"RMS {r0['rms_m']:.3f} m, max {r0['max_m']:.3f} m)",
                            goal="< 30")]
        speed, first = best
        walls = [first["wall_s"]]
        rms = [first["rms_m"]]
        for k in range(0 if quick else 2):
            again = fly_once(speed, Path(tmp) / f"again{k}")
            walls.append(again["wall_s"])
            rms.append(again["rms_m"])
    tried = ", ".join(f"{s:g}{'' if r['passed'] else ' (fail)'}" for s, r in tries)
    return [row(SECTION, f"stadium mission end to end, wall, at --speed {speed:g}", walls, "s",
                spread="min-max", goal="< 30", check=lambda m: m < 30.0,
                detail=f"tracking RMS {max(rms):.3f} m (<= {RMS_MAX_M}), max "
                       f"{first['max_m']:.3f} m (<= {MAX_M}); speeds tried {tried}")]
