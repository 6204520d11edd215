"""A flight's result as the CLI shows it: the closing text, the JSON summary and its file.

Shared by one flight (:mod:`.fly`) and a fleet (:mod:`.fleet`), so neither imports the other
for it.
"""

from __future__ import annotations

import json
import math
from pathlib import Path
from typing import Any

from ..flight import FlightResult, latency_stats, period_stats


def format_result(result: FlightResult) -> str:
    lines = []
    if result.summary is not None:
        lines.append(result.summary.format())
    for w in result.waypoints:
        mark = "passed" if w["passed"] else "MISSED"
        lines.append(f"  waypoint {w['name']}: closest {w['closest_m']:.2f} m, {mark}")
    lines += format_design(result.gain_design)
    lat = latency_stats(result.latency_s)
    if lat["n"]:
        lines.append(f"telemetry->setpoint latency: median {lat['median_ms']:.3f} ms, "
                     f"p99 {lat['p99_ms']:.3f} ms, max {lat['max_ms']:.3f} ms "
                     f"({result.setpoints_sent} setpoints)")
    lines.append(f"result: {result.reason} (exit {result.exit_code})")
    return "\n".join(lines)


def format_design(gd: dict[str, Any]) -> list[str]:
    """--gains auto's design as the result shows it: the one flown after the hover
    identification, else the one made before the flight (``--show-design``)."""
    if not gd:
        return []
    which = "designed" if gd.get("design") else "before flight"
    design = gd.get("design") or gd.get("takeoff")
    if not design:
        return []
    loop, m = design["loop"], design.get("measured") or {}
    lines = [f"gains auto ({which}): loop delay {design['delay_s'] * 1e3:.1f} ms (p95 "
             f"{m.get('high_s', math.nan) * 1e3:.1f} ms, latency jitter "
             f"{m.get('jitter_s', math.nan) * 1e3:.1f} ms, {m.get('samples', 0)} answers), "
             f"rate loop {loop['rate_bw_rad_s']:.0f} rad/s (attitude P "
             f"{loop['attitude_p']:g}), delay margin asked "
             f"{design.get('delay_margin_needed_s', math.nan) * 1e3:.0f} ms"]
    for axis in ("xy", "z"):
        a = design.get(axis)
        if a:
            lines.append(
                f"  {axis:2s} A {a['A']:g} J {a['J']:g} Q {a['Q']:g}: crossover "
                f"{a['crossover_rad_s']:.2f} rad/s, PM {a['phase_margin_deg']:.0f} deg, "
                f"GM {a['gain_margin']:.2f}, DM {a['delay_margin_s'] * 1e3:.0f} ms, "
                f"Ms {a['peak_sensitivity']:.2f}")
    if not design.get("ok", True):
        lines.append(f"  no design: {design.get('why', '')}")
    rungs = gd.get("schedule") or []
    if rungs:
        lines.append(f"  schedule: {len(rungs)} designs for loop delays up to "
                     f"{rungs[-1]['worst_s'] * 1e3:.0f} ms; switches in flight: "
                     f"{len(gd.get('switches') or [])}")
    return lines


def result_json(result: FlightResult) -> dict[str, Any]:
    d = result.to_dict()
    d["latency"] = latency_stats(result.latency_s)
    d["period"] = period_stats(result.period_s, result.rate_hz)
    return d


def write_summary(path: Path, data: dict[str, Any]) -> None:
    """The result as JSON, replacing ``path`` whole (a temporary file renamed over it):
    a disk that fills leaves the old file or none, never a cut one."""
    from ..fileio import atomic_write_text

    path.parent.mkdir(parents=True, exist_ok=True)
    atomic_write_text(path, json.dumps(data, indent=2, default=str, allow_nan=True) + "\n")
