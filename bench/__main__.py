"""``python -m bench`` (``make bench``): every performance figure, one table, one run.

    python -m bench                      everything (about 10 minutes on 2 cores)
    python -m bench --quick              fewer samples, shorter flights (about 3 minutes)
    python -m bench --only core,codec    a subset: core codec loop flight mock stadium fleet
                                         rotorpy peers
    python -m bench --markdown           the table as Markdown too (docs/performance.md)
    python -m bench --json out.json      the rows as JSON

Sections (each row is a median with its spread, measured side by side in this run):

    core     one IB-SMC translational update, one allocation, the flight's controller
             step, PX4's P-PID cascade and rotorpy's SE3 controller on the same states
    codec    MAVLink decode and encode, the project's codec vs plain pymavlink (msgs/s)
    loop     the flight loop with no sockets: a datagram in, a setpoint out
    flight   ibsmc-fly against the mock on loopback in real time at 50 and 250 Hz:
             telemetry-to-setpoint latency, period jitter, CPU share, resident memory
    mock     the mock's real-time factor, default physics rate, every stream on
    stadium  the stadium mission end to end at the highest --speed that still tracks
    fleet    the largest fleet one ibsmc-fly process holds at 50 Hz (p99 < 5 ms)
    rotorpy  the IB-SMC with what --gains auto flies for rotorpy's loop against rotorpy's
             SE3 on rotorpy's Hummingbird: circle, lemniscate, stadium, wind, gusts,
             150 ms delay, a delay growing in flight
    peers    the same loop written with MAVSDK-Python, and ibsmc-fly on uvloop, each
             against ibsmc-fly on the default event loop, same mock, same mission

Goals (issue 7; benchmarks, not tests): translational update < 20 us; p99 latency
< 2 ms; ibsmc-fly < 10 % of one core at 50 Hz; mock >= 20x real time; stadium end to end
< 30 s; a fleet of >= 10 at 50 Hz from one process. docs/performance.md has the results.
"""

from __future__ import annotations

import argparse
import contextlib
import json
import math
import os
import platform
import sys
import time
import traceback
from collections.abc import Callable
from dataclasses import asdict

import numpy as np

from .table import Row, format_table, missing, row

SECTIONS = ("core", "codec", "loop", "flight", "mock", "stadium", "fleet", "rotorpy",
            "peers")
MOCK_INSTANCE = 55
FLIGHT_INSTANCE = 56


def _say(text: str) -> None:
    print(f"bench: {text}", file=sys.stderr, flush=True)


def _stats_row(section: str, name: str, stats: dict[str, float], *, detail: str = "",
               goal: str = "", ok: bool | None = None) -> Row:
    """A row from a latency_stats dict (median with its interquartile range, ms)."""
    if not stats.get("n"):
        return missing(section, name, "ms", "no samples", goal=goal)
    return Row(section, name, stats["median_ms"], stats.get("p25_ms", math.nan),
               stats.get("p75_ms", math.nan), "IQR", "ms", int(stats["n"]), detail, goal, ok)


def section_flight(quick: bool, fifo: int | None) -> list[Row]:
    from .bench_flight import run as fly

    rows: list[Row] = []
    hold = 8.0 if quick else 20.0
    pinned = (os.cpu_count() or 1) >= 2
    where = "fly on core 0, mock on core 1" if pinned else "unpinned"
    for rate in (50.0, 250.0):
        r = fly(rate, instance=FLIGHT_INSTANCE, hold_s=hold, speed=1.0,
                fly_core=0 if pinned else None, mock_core=1 if pinned else None, fifo=fifo)
        lat, per = r["latency"], r["period"]
        tag = f"{rate:.0f} Hz"
        if r["exit_code"] != 0:
            rows.append(missing("flight", f"{tag}: flight", "-",
                                f"ibsmc-fly exit {r['exit_code']}"))
            continue
        if rate == 50.0:
            rows.append(_stats_row(
                "flight", f"{tag}: telemetry->setpoint latency (in ibsmc-fly)", lat,
                detail=f"p99 {lat['p99_ms']:.2f}, worst {lat['max_ms']:.1f} ms; {where}",
                goal="p99 < 2", ok=lat["p99_ms"] < 2.0))
        else:
            rows.append(_stats_row(
                "flight", f"{tag}: telemetry->setpoint latency (in ibsmc-fly)", lat,
                detail=f"p99 {lat['p99_ms']:.2f}, worst {lat['max_ms']:.1f} ms"))
        rows.append(Row("flight", f"{tag}: control period", per["median_ms"],
                        per.get("p25_ms", math.nan), per.get("p75_ms", math.nan), "IQR", "ms",
                        int(per["n"]), f"nominal {per['nominal_ms']:.1f}; jitter std "
                        f"{per['jitter_std_ms']:.2f}, p99 |dev| {per['jitter_p99_ms']:.2f}, "
                        f"worst {per['jitter_max_ms']:.1f} ms"))
        air = r["cpu_flight"]
        goal, check = ("< 10", lambda m: m < 10.0) if rate == 50.0 else ("", None)
        rows.append(row("flight", f"{tag}: ibsmc-fly CPU, airborne", air, "% of a core",
                        scale=100.0, spread="IQR", goal=goal, check=check,
                        detail=f"window {100 * r['cpu_airborne']:.1f} %; whole process "
                               f"{100 * r['cpu_share']:.1f} % (start-up included)"))
        rows.append(Row("flight", f"{tag}: ibsmc-fly resident memory", r["rss_mb"],
                        r["rss_mb"], r["maxrss_mb"], "at touchdown..peak", "MB", 1))
    return rows


def section_mock(quick: bool) -> list[Row]:
    import asyncio

    from .bench_mock import rtf_windows

    cores = sorted(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else []
    with contextlib.suppress(AttributeError, OSError):
        os.sched_setaffinity(0, {cores[-1]})           # one core, as a CI job would have
    try:
        rtfs, msgs = asyncio.run(rtf_windows(500.0, 3 if quick else 6, 5.0,
                                             instance=MOCK_INSTANCE))
    finally:
        with contextlib.suppress(AttributeError, OSError):
            os.sched_setaffinity(0, set(cores))
    return [row("mock", "mock real-time factor, 500 Hz physics, all streams on", rtfs, "x",
                spread="min-max", goal=">= 20", check=lambda m: m >= 20.0,
                detail=f"{msgs} msgs per vehicle second on 2 UDP links, hovering, flat out, "
                       "one core; windows of 5 s")]


def run_sections(names: list[str], quick: bool, fifo: int | None) -> list[Row]:
    rows: list[Row] = []
    jobs: dict[str, Callable[[], list[Row]]] = {
        "core": lambda: __import__("bench.bench_controllers", fromlist=["run"]).run(quick),
        "codec": lambda: __import__("bench.bench_codec", fromlist=["run"]).run(quick),
        "loop": lambda: __import__("bench.bench_loop", fromlist=["run"]).run(quick),
        "flight": lambda: section_flight(quick, fifo or None),
        "mock": lambda: section_mock(quick),
        "stadium": lambda: __import__("bench.bench_stadium", fromlist=["run"]).run(
            quick, log=_say),
        "fleet": lambda: __import__("bench.bench_fleet", fromlist=["run"]).run(
            quick, log=_say, **({} if fifo is None else {"fifo": fifo or None})),
        "rotorpy": lambda: __import__("bench.bench_rotorpy", fromlist=["run"]).run(quick),
        "peers": lambda: __import__("bench.bench_peers", fromlist=["run"]).run(
            quick, log=_say),
    }
    for name in names:
        t0 = time.monotonic()
        _say(f"{name} ...")
        try:
            got = jobs[name]()
        except Exception as exc:  # a benchmark that breaks says so in its row
            traceback.print_exc(file=sys.stderr)
            got = [missing(name, f"{name} section", "-", f"{type(exc).__name__}: {exc}"[:140])]
        rows.extend(got)
        _say(f"{name} done in {time.monotonic() - t0:.0f} s")
    return rows


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="python -m bench", description=__doc__.split("\n\n")[0],
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--only", default=",".join(SECTIONS),
                   help=f"comma-separated sections ({', '.join(SECTIONS)}; default all)")
    p.add_argument("--quick", action="store_true", help="fewer samples, shorter flights")
    p.add_argument("--fifo", type=int, default=None, metavar="PRIO",
                   help="run ibsmc-fly at this SCHED_FIFO priority (needs root or "
                        "CAP_SYS_NICE): in the flight section (default: the default "
                        "scheduler at nice -10) and the fleet section (default 50; 0: the "
                        "default scheduler)")
    p.add_argument("--markdown", action="store_true", help="also print a Markdown table")
    p.add_argument("--json", default=None, metavar="FILE", help="write the rows as JSON")
    args = p.parse_args(argv)
    names = [n.strip() for n in args.only.split(",") if n.strip()]
    bad = [n for n in names if n not in SECTIONS]
    if bad:
        p.error(f"unknown section {', '.join(bad)} (choose from {', '.join(SECTIONS)})")
    t0 = time.monotonic()
    load = os.getloadavg()[0] if hasattr(os, "getloadavg") else math.nan
    rows = run_sections(names, args.quick, args.fifo)
    wall = time.monotonic() - t0
    head = (f"ibsmc-offboard benchmarks ({'quick' if args.quick else 'full'}), "
            f"{platform.python_implementation()} {platform.python_version()}, numpy "
            f"{np.__version__}, {os.cpu_count()} CPUs, load {load:.2f} at the start, "
            f"{wall:.0f} s" + (f", ibsmc-fly SCHED_FIFO {args.fifo}" if args.fifo else ""))
    print(head)
    print(format_table(rows))
    if args.markdown:
        print()
        print(format_table(rows, markdown=True))
    if args.json:
        with open(args.json, "w") as f:
            json.dump({"header": head, "rows": [asdict(r) for r in rows]}, f, indent=2,
                      default=float)
    missed = [r for r in rows if r.ok is False]
    if missed:
        print(f"goals missed: {', '.join(r.name for r in missed)}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
