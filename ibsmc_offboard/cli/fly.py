"""``ibsmc-fly MISSION --connect URL``: fly a mission with the IB-SMC over MAVLink.

A thin argparse layer over :func:`run`. Every user error (bad mission, bad URL,
bad option) is one line on stderr and exit code 2, never a traceback; the other exit codes
come from :mod:`ibsmc_offboard.errors` and :mod:`ibsmc_offboard.failsafe`:

    0  landed and disarmed as planned      4  the vehicle refused a command
    1  internal error                      5  flight aborted (failsafe, takeover)
    2  usage / mission / config error      130 interrupted (Ctrl-C)
    3  link lost / no vehicle / stale telemetry
    6  landed and disarmed, but the flight log or summary is incomplete (a full disk)

SIGTERM and SIGHUP do what Ctrl-C does (the first a controlled landing, the second Hold).
"""

from __future__ import annotations

import argparse
import asyncio
import contextlib
import json
import math
import os
import sys
from collections.abc import Sequence
from pathlib import Path
from typing import Any, TextIO

from ..errors import IbsmcError, UsageError
from ..flight import (
    EXIT_LOG_INCOMPLETE,
    FlightConfig,
    fly,
)
from ..flight.controllers import CONTROLLERS
from ..geodesy import parse_angle
from ..params import CONFIG_DIR
from . import (
    OneLineParser,
    add_signing_arguments,
    error_exit,
    integer,
    number,
    output_path,
    progress_printer,
)
from .fleet import add_fleet_arguments, fleet_config, run_fleet, wants_fleet
from .results import format_result, result_json, write_summary

PROG = "ibsmc-fly"
#: PX4's MPC_TILTMAX_AIR default (multicopter_position_control_params.c), deg: the tilt
#: a dry run allows when the mission allows more (in flight: the vehicle's own value)
MPC_TILTMAX_AIR_DEG = 45.0


def parse_origin(text: str) -> tuple[float, float, float]:
    """``lat,lon,alt`` (decimal degrees or DMS like 24°58'05.9"N; alt in m AMSL)."""
    parts = [p.strip() for p in text.split(",")]
    if len(parts) != 3:
        raise UsageError(f"bad --origin {text!r}: expected lat,lon,alt")
    try:
        lat = parse_angle(_number_or_text(parts[0]), "lat")
        lon = parse_angle(_number_or_text(parts[1]), "lon")
        alt = float(parts[2])
    except ValueError as exc:
        raise UsageError(f"bad --origin {text!r}: {exc}") from None
    if not math.isfinite(alt):
        raise UsageError(f"bad --origin {text!r}: altitude must be finite")
    return lat, lon, alt


def _number_or_text(s: str) -> float | str:
    try:
        return float(s)
    except ValueError:
        return s


def build_parser() -> argparse.ArgumentParser:
    p = OneLineParser(prog=PROG, description="Fly a mission with the IB-SMC (or PX4's own "
                "position controller) over MAVLink, PX4 offboard.")
    p.add_argument("mission", type=Path, nargs="+",
                   help="mission YAML (type: mission), or a QGroundControl .plan or "
                        "QGC WPL file; several: one per vehicle (fleet)")
    p.add_argument("--connect", action="append", default=None, metavar="URL",
                   help="MAVLink link: udp://:14540 (listen, default), udpout://host:port, "
                        "tcp://host:port, serial:///dev/ttyACM0:57600; repeat it to fly "
                        "one vehicle per link from this process")
    add_fleet_arguments(p)
    p.add_argument("--airframe", type=Path, default=CONFIG_DIR / "airframe_x.yaml",
                   help="airframe YAML (mass for thrust in N; default configs/airframe_x.yaml)")
    p.add_argument("--gains", type=Path, default=CONFIG_DIR / "gains_flight.yaml",
                   help="IB-SMC gains YAML (default configs/gains_flight.yaml; "
                        "configs/gains_paper.yaml is Table 2), or 'auto': design them for "
                        "this vehicle's attitude loop (identified in a short hover after "
                        "take-off) and the loop delay measured before OFFBOARD")
    p.add_argument("--show-design", action="store_true",
                   help="with --gains auto: connect, measure the loop, design the gains "
                        "(for PX4's MC_* parameters: the hover identification needs a "
                        "flight), print the design and exit 0; nothing is armed")
    p.add_argument("--rate", type=number("--rate", 5, 500), default=50.0, metavar="HZ",
                   help="control rate, Hz (default 50)")
    p.add_argument("--log", type=output_path("--log"), default=None, metavar="CSV",
                   help="flight log CSV")
    p.add_argument("--summary-json", type=output_path("--summary-json"), default=None,
                   metavar="FILE",
                   help="write the result (summary, waypoints, latency) as JSON")
    p.add_argument("--controller", choices=tuple(CONTROLLERS), default="ibsmc",
                   help="ibsmc (attitude + thrust setpoints), px4 (position, velocity and "
                        "acceleration setpoints flown by PX4's P-PID: the baseline) or "
                        "px4-mission (the waypoints uploaded as a PX4 mission, flown by "
                        "PX4 in AUTO.MISSION)")
    p.add_argument("--telemetry-timeout", type=number("--telemetry-timeout", 0.05, 10),
                   default=0.75, metavar="S",
                   help="failsafe when the position estimate is older than this (wall s, "
                        "default 0.75: a 0.5 s link drop rides through)")
    p.add_argument("--heartbeat-timeout", type=number("--heartbeat-timeout", 1.5, 10),
                   default=2.5, metavar="S",
                   help="failsafe when no vehicle heartbeat came for this long (default 2.5, "
                        "PX4's HEARTBEAT_TIMEOUT_US; over a lossy radio up to 5, "
                        "COM_OBC_LOSS_T: PX4 sends one a second)")
    p.add_argument("--failsafe", choices=("hold", "land"), default="hold",
                   help="PX4 mode to hand over to on stale telemetry (default hold)")
    p.add_argument("--timeout", type=number("--timeout", 0.1, 3600), default=30.0,
                   metavar="S", help="wall seconds to find the vehicle and finish preflight")
    p.add_argument("--battery-min", type=number("--battery-min", 0, 100), default=20.0,
                   metavar="PCT", help="land below this battery charge (default 20 %%)")
    p.add_argument("--max-error", type=number("--max-error", 0.1, 1000), default=5.0,
                   metavar="M", help="hold when the 3-D tracking error (desired - estimate) "
                                     "exceeds this in flight (default 5 m)")
    p.add_argument("--start-at", type=number("--start-at", 0, 1e6), default=None,
                   metavar="S", help="switch to OFFBOARD at this vehicle time (s since boot): "
                   "flights compared against a seeded simulator then see the same noise")
    p.add_argument("--no-hover-estimate", action="store_true",
                   help="keep MPC_THR_HOVER fixed (no online hover-thrust estimate)")
    p.add_argument("--dry-run", action="store_true",
                   help="print the plan as one JSON object and exit; needs --origin")
    p.add_argument("--origin", default=None, metavar="LAT,LON,ALT",
                   help="local origin for --dry-run (decimal degrees or DMS, m AMSL), and "
                        "the plan's home for --export-plan")
    p.add_argument("--export-plan", type=output_path("--export-plan"), default=None,
                   metavar="OUT.plan",
                   help="write the mission as a QGroundControl .plan and exit (local "
                        "waypoints need --origin)")
    p.add_argument("--export-mission", type=output_path("--export-mission"), default=None,
                   metavar="OUT.yaml",
                   help="write the mission (e.g. a .plan) as mission YAML and exit")
    p.add_argument("--ulog", type=output_path("--ulog"), default=None, metavar="FILE.ulg",
                   help="also write the flight log as a ULog (PX4's topics; PlotJuggler, "
                        "Flight Review, pyulog), converted from the CSV log after the "
                        "flight (without --log, the CSV goes beside it)")
    p.add_argument("--nice", type=integer("--nice", -20, 19), default=None, metavar="N",
                   help="scheduling priority change for this process (e.g. -10 raises it, "
                        "as a control process on a busy companion computer should run; "
                        "needs the privilege to lower the nice value)")
    p.add_argument("--quiet", action="store_true", help="print only the summary")
    p.add_argument("--laps", type=integer("--laps", 1, 1000), default=1, metavar="N",
                   help="fly the mission's waypoints N times over (soak flights; default 1)")
    p.add_argument("--system-id", type=integer("--system-id", 1, 255), default=None,
                   metavar="N",
                   help="fly the autopilot of system N only (default: the first PX4 "
                        "autopilot heard: another system heard first would be pinned)")
    p.add_argument("--identity", choices=("onboard", "gcs"), default="onboard",
                   help="what ibsmc-fly says it is: onboard (default: the vehicle's onboard "
                        "controller, its system id, component 191, MAV_TYPE_ONBOARD_"
                        "CONTROLLER) or gcs (255/190, type GCS: only for a bench without "
                        "any ground station where NAV_DLL_ACT > 0 would deny arming; it "
                        "masks PX4's data-link-loss failsafe)")
    p.add_argument("--component-id", type=integer("--component-id", 2, 255), default=None,
                   metavar="N",
                   help="the component id to send from (default 191 onboard, 190 gcs)")
    p.add_argument("--lockstep", action="store_true",
                   help="the vehicle is a lockstep simulator (ibsmc-sim --lockstep): the "
                        "flight's clock is the vehicle's time and its TIMESYNC ticks are "
                        "answered once what came before them has run, so the same seed "
                        "flies the same flight, byte for byte, on any host load. Never "
                        "against a real vehicle")
    p.add_argument("--no-delay-check", action="store_true",
                   help="fly even when the loop delay (TIMESYNC, vehicle time) exceeds the "
                        "gains' loop_delay_max_s: before OFFBOARD (refused by default) and "
                        "in flight (by default: over it for 0.3 s, streaming stops and "
                        "--failsafe's mode is commanded)")
    p.add_argument("--link-baud", type=integer("--link-baud", 300, 100_000_000), default=None,
                   metavar="BAUD",
                   help="the link runs over a radio at BAUD (e.g. a SiK radio behind a UDP "
                        "bridge; serial URLs carry their own): refuse a --rate whose "
                        "uplink needs more than half of it")
    add_signing_arguments(
        p, prog=PROG,
        key_help="MAVLink 2 signing key (32 raw bytes or 64 hex characters): sign "
                 "everything sent, verify everything received (never printed)",
        require_help="with a key, refuse unsigned messages other than HEARTBEAT and "
                     "RADIO_STATUS, replays and MAVLink 1 (default)")
    return p


def dry_run(mission_path: Path, origin: tuple[float, float, float],
            airframe_path: Path | None = None) -> dict[str, Any]:
    """The plan about ``origin`` as one JSON-able dict (no vehicle). With an airframe, a
    plan its rotors cannot fly with the margin is refused (MissionError) as in flight,
    from the airframe's own hover thrust (no vehicle to measure MPC_THR_HOVER)."""
    from ..feasibility import assess, preflight_refusal
    from ..mission import load_mission, plan
    from ..params import load_airframe

    mission = load_mission(mission_path)
    p = plan(mission, *origin)
    result: dict[str, Any] = p.to_json_dict()
    if airframe_path is not None:
        airframe = load_airframe(airframe_path)
        tilt = math.radians(min(float(mission.limits.max_tilt_deg), MPC_TILTMAX_AIR_DEG))
        refusal = preflight_refusal(p, airframe, tilt_max_rad=tilt)
        if refusal is not None:
            raise refusal
        result["peak_rotor_utilisation"] = round(assess(p.trajectory, airframe).utilisation,
                                                 4)
    return result


def run(config: FlightConfig, *, out: TextIO | None = None, err: TextIO | None = None,
        summary_json: Path | None = None, quiet: bool = False) -> int:
    """Fly ``config``; print progress to ``err`` and the summary to ``out``; exit code."""
    out = out or sys.stdout
    err = err or sys.stderr
    try:
        result = asyncio.run(fly(config, report=progress_printer(PROG, err, quiet=quiet)))
    except (IbsmcError, KeyboardInterrupt, OSError) as exc:
        return error_exit(PROG, exc, err)
    say = progress_printer(PROG, err)   # silent, not raising, once err is gone (SIGHUP)
    if summary_json is not None:        # first: the terminal may be gone (SIGHUP)
        try:
            write_summary(summary_json, result_json(result))
        except OSError as exc:          # a full disk: the flight itself is over and told
            say(f"warning: the summary cannot be written: {exc.strerror or exc}: "
                f"{summary_json}")
            if result.exit_code == 0:
                result.exit_code = EXIT_LOG_INCOMPLETE
                result.reason += ", but the summary was not written"
    with contextlib.suppress(OSError, ValueError):
        print(format_result(result), file=out, flush=True)
    if result.exit_code != 0:
        say(result.reason)
    return result.exit_code


def main(argv: Sequence[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    fleet = None
    try:
        connects: list[str] = args.connect or ["udp://:14540"]
        if args.export_plan is not None or args.export_mission is not None:
            return export(args)
        if args.dry_run:
            if args.origin is None:
                raise UsageError("--dry-run needs --origin lat,lon,alt")
            if len(args.mission) > 1:
                raise UsageError("--dry-run takes one mission")
            origin = parse_origin(args.origin)
            print(json.dumps(dry_run(args.mission[0], origin, args.airframe),
                             default=float))
            return 0
        if args.origin is not None:
            raise UsageError("--origin is only for --dry-run and --export-plan (in flight "
                             "the vehicle's own local origin is used)")
        if args.ulog is not None:
            if wants_fleet(args):
                raise UsageError("--ulog writes one vehicle's flight: not with a fleet")
            if args.log is None:
                args.log = args.ulog.with_suffix(".csv")
        from ..mavlink.transport import parse_url

        for url in connects:
            parse_url(url)               # a bad URL is a usage error before anything else
        auto = str(args.gains) == "auto"
        if auto and not CONTROLLERS[args.controller].designs_gains:
            raise UsageError("--gains auto designs IB-SMC gains: not with --controller "
                             f"{args.controller}")
        if args.show_design and not auto:
            raise UsageError("--show-design shows the design of --gains auto: give it too")
        config = FlightConfig(
            mission=args.mission[0], connect=connects[0], airframe=args.airframe,
            gains=CONFIG_DIR / "gains_flight.yaml" if auto else args.gains,
            auto_gains=auto, show_design=args.show_design, rate_hz=args.rate,
            log_path=args.log,
            controller=args.controller, telemetry_timeout_s=args.telemetry_timeout,
            heartbeat_timeout_s=args.heartbeat_timeout,
            failsafe=args.failsafe, timeout_s=args.timeout, battery_min_pct=args.battery_min,
            max_error_m=args.max_error, start_at_s=args.start_at,
            estimate_hover=not args.no_hover_estimate, laps=args.laps,
            signing_key=args.signing_key, signing_require=args.signing_require,
            signing_timestamp=args.signing_timestamp, link_baud=args.link_baud,
            system_id=args.system_id, delay_check=not args.no_delay_check,
            identity=args.identity, component_id=args.component_id,
            lockstep=args.lockstep)
        config.signing_config()          # an unusable key fails before any link opens
        config.check_link_budget()       # and so does a rate the radio cannot carry
        if wants_fleet(args):
            if args.show_design:
                raise UsageError("--show-design designs for one vehicle: give one --connect")
            fleet = fleet_config(config, args)
    except (IbsmcError, ValueError, OSError) as exc:
        return error_exit(PROG, exc, sys.stderr)
    if args.nice is not None:
        try:
            os.nice(args.nice)
        except OSError as exc:
            print(f"{PROG}: warning: --nice {args.nice} not applied: {exc.strerror}",
                  file=sys.stderr)
    if fleet is not None:
        return run_fleet(fleet, summary_json=args.summary_json, quiet=args.quiet)
    code = run(config, summary_json=args.summary_json, quiet=args.quiet)
    if args.ulog is not None:
        code = _write_ulog(args.log, args.ulog, code)
    return code


def export(args: argparse.Namespace) -> int:
    """``--export-plan`` / ``--export-mission``: convert the mission and exit."""
    from ..mission import load_mission
    from ..mission.dump import write_mission_yaml
    from ..mission.qgc import write_plan

    if len(args.mission) > 1:
        raise UsageError("--export-plan / --export-mission take one mission")
    mission = load_mission(args.mission[0])
    if args.export_plan is not None:
        origin = parse_origin(args.origin) if args.origin is not None else None
        write_plan(mission, args.export_plan, origin)
    if args.export_mission is not None:
        write_mission_yaml(mission, args.export_mission)
    return 0


def _write_ulog(csv_path: Path, ulog_path: Path, code: int) -> int:
    """The flight's CSV log converted to a ULog (after the flight: a crash leaves the CSV,
    which converts as well: ``python -m ibsmc_offboard.ulogwrite LOG.csv OUT.ulg``)."""
    from ..ulogwrite import csv_to_ulog

    if not csv_path.exists():          # no flight began (no vehicle, a refused start)
        return code
    try:
        csv_to_ulog(csv_path, ulog_path)
    except (IbsmcError, OSError, ValueError) as exc:
        print(f"{PROG}: warning: the ULog was not written: {exc}", file=sys.stderr)
        return EXIT_LOG_INCOMPLETE if code == 0 else code
    return code


if __name__ == "__main__":
    sys.exit(main())
