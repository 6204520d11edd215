"""The fleet side of ``ibsmc-fly``: several ``--connect`` URLs (or ``--fleet N``) fly
several vehicles from one process (:mod:`ibsmc_offboard.fleet`).

    ibsmc-fly missions/stadium.yaml --connect udp://:14540 --connect udp://:14541
    ibsmc-fly missions/stadium.yaml --connect udp://:14540 --fleet 4 --formation-offset 0,3,0
    ibsmc-fly a.yaml b.yaml --connect udp://:14540 --connect udp://:14541

Each vehicle's summary is printed under ``== vehicle i (URL)``, then one fleet line; logs
and the summary JSON are per vehicle (``flight.csv`` -> ``flight_0.csv``, ``flight_1.csv``;
the JSON holds a ``vehicles`` list). Exit code: 0 when every vehicle landed and disarmed,
else the first failing vehicle's code.
"""

from __future__ import annotations

import argparse
import asyncio
import math
import sys
from dataclasses import replace
from pathlib import Path
from typing import Any, TextIO

from ..errors import IbsmcError, UsageError
from ..fleet import (
    FleetConfig,
    FleetResult,
    fleet_urls,
    fly_fleet,
    formation_offsets,
    parse_offset,
    vehicle_path,
)
from ..flight import FlightConfig, latency_stats, period_stats
from . import error_exit, progress_printer
from .results import format_result, result_json, write_summary

PROG = "ibsmc-fly"


def add_fleet_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--fleet", type=int, default=None, metavar="N",
                   help="fly N vehicles on consecutive ports from the --connect URL "
                        "(PX4 SITL instances 0..N-1: udp://:14540 .. 14540+N-1)")
    p.add_argument("--formation-offset", default=None, metavar="N,E,D",
                   help="with several vehicles and one mission: vehicle i flies it moved "
                        "by i times this offset (m, north,east,down)")


def wants_fleet(args: argparse.Namespace) -> bool:
    return (len(args.mission) > 1 or len(args.connect or ()) > 1 or args.fleet is not None
            or args.formation_offset is not None)


def fleet_config(template: FlightConfig, args: argparse.Namespace) -> FleetConfig:
    """The fleet the options ask for: one vehicle per URL (or ``--fleet N`` from one),
    ``template`` (the single-vehicle config the options give) for everything else."""
    missions: list[Path] = args.mission
    connects: list[str] = args.connect or [template.connect]
    if args.fleet is not None:
        if len(connects) > 1:
            raise UsageError("--fleet numbers the ports of one --connect URL; give either "
                             "--fleet or several --connect")
        connects = fleet_urls(connects[0], args.fleet)
    n = len(connects)
    if template.system_id is not None:
        raise UsageError("--system-id names one vehicle: a fleet pins each link's own "
                         "autopilot")
    if len(missions) not in (1, n):
        raise UsageError(f"{len(missions)} missions for {n} vehicles: give one mission, "
                         "or one per vehicle")
    if args.formation_offset is not None and len(missions) > 1:
        raise UsageError("--formation-offset moves one mission for every vehicle; with a "
                         "mission per vehicle, write the offsets into the missions")
    step = parse_offset(args.formation_offset) if args.formation_offset else (0.0, 0.0, 0.0)
    flights = tuple(replace(template, mission=missions[i if len(missions) > 1 else 0],
                            connect=url, log_path=vehicle_path(template.log_path, i, n))
                    for i, url in enumerate(connects))
    return FleetConfig(flights, tuple(formation_offsets(n, step)))


def fleet_json(result: FleetResult) -> dict[str, Any]:
    vehicles = [{"connect": url, "offset_ned": list(off), **result_json(r)}
                for url, off, r in zip(result.connects, result.offsets_ned, result.results,
                                       strict=True)]
    periods = [x for r in result.results for x in r.period_s]
    rate = result.results[0].rate_hz if result.results else math.nan
    return {"exit_code": result.exit_code, "vehicles": vehicles, "wall_s": result.wall_s,
            "latency": latency_stats(result.latency_s), "period": period_stats(periods, rate)}


def run_fleet(config: FleetConfig, *, out: TextIO | None = None, err: TextIO | None = None,
              summary_json: Path | None = None, quiet: bool = False) -> int:
    """Fly a fleet; every vehicle's summary on ``out``, progress on ``err``; exit code."""
    from ..flight import EXIT_LOG_INCOMPLETE

    out = out or sys.stdout
    err = err or sys.stderr
    try:
        result = asyncio.run(fly_fleet(config, report=progress_printer(PROG, err, quiet=quiet)))
    except (IbsmcError, KeyboardInterrupt, OSError) as exc:
        return error_exit(PROG, exc, err)
    for i, (url, r) in enumerate(zip(result.connects, result.results, strict=True)):
        print(f"== vehicle {i} ({url})", file=out)
        print(format_result(r), file=out, flush=True)
    lat = latency_stats(result.latency_s)
    landed = sum(1 for r in result.results if r.exit_code == 0)
    line = f"fleet: {landed} of {len(result.results)} vehicles landed"
    if lat["n"]:
        line += (f"; telemetry->setpoint latency median {lat['median_ms']:.3f} ms, p99 "
                 f"{lat['p99_ms']:.3f} ms, max {lat['max_ms']:.3f} ms")
    print(f"{line} (exit {result.exit_code})", file=out, flush=True)
    code = result.exit_code
    if summary_json is not None:
        try:
            write_summary(summary_json, fleet_json(result))
        except OSError as exc:          # a full disk: the flights are over and told
            print(f"{PROG}: warning: the summary cannot be written: "
                  f"{exc.strerror or exc}: {summary_json}", file=err, flush=True)
            code = EXIT_LOG_INCOMPLETE if code == 0 else code
    for i, r in enumerate(result.results):
        if r.exit_code != 0:
            print(f"{PROG}: [{i}] {r.reason}", file=err, flush=True)
    return code
