"""The stadium mission end to end, as fast as it still tracks: ``python -m bench --only stadium``.

Each try is what CI's end-to-end test does (``simflight.run_flight``): start ``python -m
sitl_mock`` (sensor noise on, seed 7, ground truth on) at ``--speed S``, fly
``missions/stadium.yaml`` with ``ibsmc-fly``, stop the mock. The wall time is from the
mock's start to ``ibsmc-fly``'s exit. A speed passes the tracking test of
``tests/e2e/test_flight_e2e.py`` when the flight lands and disarms (exit 0), passes every
waypoint, refuses no setpoint and keeps the tracking-phase error (desired minus
estimate) at 3-D RMS <= 0.15 m and max <= 0.5 m. Speeds are tried upwards until one
fails twice in a row (or stops getting faster: the mock at its CPU limit); the highest
passing one is flown twice more and must pass at least two of the three flights, else
the next speed down is tried (the row says so).
"""

from __future__ import annotations

import tempfile
import time
from pathlib import Path
from typing import Any

from ibsmc_offboard.simflight import STADIUM, run_flight

from .table import Row, missing, row

SECTION = "stadium"
INSTANCE = 54
RMS_MAX_M = 0.15
MAX_M = 0.5


def fly_once(speed: float, out: Path) -> dict[str, Any]:
    t0 = time.monotonic()
    res = run_flight(STADIUM, out, instance=INSTANCE, speed=speed, seed=7, quiet=True,
                     timeout_s=240.0)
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
    speeds = speeds or ([10.0, 15.0] if quick else [10.0, 12.5, 15.0, 20.0, 30.0, 40.0])
    tries: list[tuple[float, dict[str, Any]]] = []
    with tempfile.TemporaryDirectory() as tmp:
        for k, speed in enumerate(speeds):
            for attempt in (1, 2):      # a host stall can spoil one flight: one retry
                res = fly_once(speed, Path(tmp) / f"s{k}_{attempt}")
                if log is not None:
                    log(f"stadium at --speed {speed:g}: {'pass' if res['passed'] else 'FAIL'},"
                        f" {res['wall_s']:.1f} s wall, tracking RMS {res['rms_m']:.3f} m, max "
                        f"{res['max_m']:.3f} m, exit {res.get('exit_code')}")
                if res["passed"]:
                    break
            tries.append((speed, res))
            passed = [r for _, r in tries if r["passed"]]
            if not res["passed"]:
                break
            if len(passed) >= 2 and passed[-1]["wall_s"] > 0.95 * passed[-2]["wall_s"]:
                break               # no faster any more: the mock (or the host) is the limit
        passing = sorted((s for s, r in tries if r["passed"]), reverse=True)
        if not passing:
            s0, r0 = tries[0]
            return [missing(SECTION, "stadium mission end to end, wall", "s",
                            f"no speed passed (--speed {s0:g}: exit {r0.get('exit_code')}, "
                            f"RMS {r0['rms_m']:.3f} m, max {r0['max_m']:.3f} m)",
                            goal="< 30")]
        # the best speed is flown twice more and must pass at least two of its three
        # flights (a host stall can spoil one), else the next speed down is tried
        dropped: list[float] = []
        for speed in passing:
            runs = [r for s, r in tries if s == speed]
            for k in range(0 if quick else 2):
                runs.append(fly_once(speed, Path(tmp) / f"again{speed:g}_{k}"))
                if log is not None:
                    r = runs[-1]
                    log(f"stadium at --speed {speed:g}, again: "
                        f"{'pass' if r['passed'] else 'FAIL'}, {r['wall_s']:.1f} s wall, RMS "
                        f"{r['rms_m']:.3f} m, max {r['max_m']:.3f} m")
            if 2 * sum(r["passed"] for r in runs) > len(runs):
                break
            dropped.append(speed)
        else:
            return [missing(SECTION, "stadium mission end to end, wall", "s",
                            "no speed passed two of three flights", goal="< 30")]
    tried = ", ".join(f"{s:g}{'' if r['passed'] else ' (fail)'}" for s, r in tries)
    note = "".join(f"; {d:g} failed a repeat" for d in dropped)
    good = [r for r in runs if r["passed"]]
    failed = "".join(f"; a failed one: exit {r.get('exit_code')}, RMS {r['rms_m']:.2f} m, max "
                     f"{r['max_m']:.2f} m" for r in runs if not r["passed"])
    return [row(SECTION, f"stadium mission end to end, wall, at --speed {speed:g}",
                [r["wall_s"] for r in good], "s", spread="min-max", goal="< 30",
                check=lambda m: m < 30.0,
                detail=f"{len(good)} of {len(runs)} flights passed (walls of those), RMS "
                       f"{max(r['rms_m'] for r in good):.3f} m (<= {RMS_MAX_M}), max "
                       f"{max(r['max_m'] for r in good):.3f} m (<= {MAX_M}) at worst; speeds "
                       f"tried {tried}{note}{failed}")]
