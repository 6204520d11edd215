"""``ibsmc-gcs``: live view, abort keys and one-shot aborts, telemetry recording.

A thin argparse layer over :func:`ibsmc_offboard.gcs.run_live` and
:func:`ibsmc_offboard.gcs.run_abort`. Exit codes:

    0  live view quit (q, --duration) / abort ACCEPTED     3  link error, no vehicle, no ack
    2  usage error (bad URL, option, record file)           4  abort refused by the vehicle
    6  live view ran to its end, but --record is incomplete (a full disk; the rows written
       before are kept, the view went on)                   130 interrupted (Ctrl-C)
"""

from __future__ import annotations

import argparse
import asyncio
import logging
import sys
from collections.abc import Sequence
from pathlib import Path
from typing import Any

from ..errors import IbsmcError, UsageError
from . import OneLineParser, add_signing_arguments, error_exit, number, output_path

log = logging.getLogger("ibsmc_offboard.gcs")


def build_parser() -> argparse.ArgumentParser:
    p = OneLineParser(
        prog="ibsmc-gcs",
        description="Ground-station companion for ibsmc-fly, built on MAVSDK: a live view "
                    "of the vehicle and of the IB-SMC's tracking (keys: h hold, l land, "
                    "r return, q quit), one-shot aborts, and a telemetry CSV of its own.",
        epilog="exit codes: 0 ok / abort accepted, 2 usage, 3 link / no vehicle / no ack, "
               "4 abort refused, 6 --record incomplete (full disk), 130 Ctrl-C")
    p.add_argument("--connect", default="udp://:14550", metavar="URL",
                   help="vehicle GCS link: udp://:14550 (listen, default), "
                        "udpout://host:port, tcp://host:port, serial:///dev/ttyUSB0:57600")
    p.add_argument("--abort", choices=("hold", "land", "rtl"),
                   help="one shot: put the vehicle in Hold / Land / Return, confirm the "
                        "acknowledgement and exit (0 accepted, 4 refused, 3 no answer)")
    p.add_argument("--record", type=output_path("--record"), metavar="FILE.csv",
                   help="write the ground station's own telemetry CSV (flushed every second)")
    p.add_argument("--record-rate", type=number("--record-rate", 0.1, 1000.0), default=5.0,
                   metavar="HZ",
                   help="rows per second in the record (default 5)")
    p.add_argument("--refresh", type=number("--refresh", 2.0, 100.0), default=4.0,
                   metavar="HZ",
                   help="screen refresh rate, at least 2 (default 4)")
    p.add_argument("--timeout", type=number("--timeout", 0.1, 3600.0), default=10.0,
                   metavar="S",
                   help="--abort: how long to wait for the vehicle (default 10 s)")
    p.add_argument("--duration", type=number("--duration", 0.0, 1e7), metavar="S",
                   help="live view: quit after this many seconds")
    p.add_argument("--stale", type=number("--stale", 0.1, 3600.0), default=2.0, metavar="S",
                   help="warn when nothing arrived from the vehicle for this long (default 2)")
    p.add_argument("--battery-warn", type=number("--battery-warn", 0.0, 100.0), default=25.0,
                   metavar="PCT",
                   help="low-battery warning threshold (default 25 %%)")
    p.add_argument("--battery-critical", type=number("--battery-critical", 0.0, 100.0),
                   default=15.0, metavar="PCT",
                   help="critical-battery threshold (default 15 %%)")
    p.add_argument("--log", type=output_path("--log"), metavar="FILE",
                   help="write diagnostics (MAVSDK's messages included) to FILE")
    add_signing_arguments(
        p, prog="ibsmc-gcs",
        key_help="MAVLink 2 signing key (32 raw bytes or 64 hex characters): sign everything "
                 "sent, verify everything received (the key is never shown; its fingerprint "
                 "is)",
        require_help="with a key, refuse unsigned messages other than HEARTBEAT and "
                     "RADIO_STATUS (default)")
    p.add_argument("--setup-signing", type=Path, metavar="KEYFILE",
                   help="one shot: provision the vehicle with the key in KEYFILE by "
                        "SETUP_SIGNING (signed with --signing-key if the vehicle has one), "
                        "wait for its heartbeat signed with it, exit (0 confirmed, 3 no "
                        "confirmation, 4 refused)")
    return p


def check_mavsdk() -> None:
    """ibsmc-gcs is written for MAVSDK-Python 4.x, the native binding (``Mavsdk``,
    ``mavsdk.asyncio``); 3.x (gRPC ``System()``) in this environment is one clear error."""
    try:
        from mavsdk import LogLevel, Mavsdk, log_subscribe  # noqa: F401
    except ImportError:
        import importlib.metadata as md

        try:
            version = md.version("mavsdk")
        except md.PackageNotFoundError:
            version = "not installed"
        raise UsageError(f"ibsmc-gcs needs mavsdk 4.x, the native binding (found "
                         f"{version}): pip install 'mavsdk>=4.1,<5'; the 3.x gRPC API goes "
                         "in a venv of its own (requirements-mavsdk3.txt)") from None


def _route_mavsdk_logs() -> None:
    """MAVSDK's C++ logging would scribble over the screen: send it to our logger."""
    from mavsdk import LogLevel, log_subscribe

    levels = {LogLevel.DEBUG: logging.DEBUG, LogLevel.INFO: logging.INFO,
              LogLevel.WARN: logging.WARNING, LogLevel.ERROR: logging.ERROR}

    def handler(level: Any, message: str, file: str | None, line: int) -> bool:
        log.log(levels.get(level, logging.INFO), "mavsdk: %s", message)
        return True

    log_subscribe(handler)


def _setup_signing(args: argparse.Namespace) -> int:
    from ..mavlink.keytool import provision
    from ..mavlink.signing import load_signing_key

    new = load_signing_key(args.setup_signing)
    current = load_signing_key(args.signing_key) if args.signing_key else None
    outcome = asyncio.run(provision(args.connect, new, current_key=current,
                                    timeout_s=args.timeout))
    print(f"ibsmc-gcs: setup signing: {outcome.reason}")
    return outcome.exit_code


def main(argv: Sequence[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    from ..gcs import Abort, GcsConfig, WarningLimits, run_abort, run_live

    if args.log is not None:
        from ..fileio import make_parent

        logging.basicConfig(filename=make_parent(args.log), level=logging.DEBUG,
                            format="%(asctime)s %(levelname)s %(name)s: %(message)s")
    try:
        if args.setup_signing is not None:
            return _setup_signing(args)
        cfg = GcsConfig(
            url=args.connect, abort=Abort.parse(args.abort) if args.abort else None,
            record=args.record, record_rate_hz=args.record_rate, refresh_hz=args.refresh,
            timeout_s=args.timeout, duration_s=args.duration,
            limits=WarningLimits(stale_s=args.stale, battery_warn_pct=args.battery_warn,
                                 battery_crit_pct=args.battery_critical),
            signing_key=args.signing_key, signing_require=args.signing_require,
            signing_timestamp=args.signing_timestamp)
        if cfg.abort is not None and cfg.record is not None:
            raise UsageError("--record goes with the live view, not with --abort")
        check_mavsdk()
        _route_mavsdk_logs()
        if cfg.abort is not None:
            outcome = asyncio.run(run_abort(cfg))
            print(f"ibsmc-gcs: {outcome.describe()}")
            if outcome.accepted:
                return 0
            return 3 if outcome.result is None else 4
        return asyncio.run(run_live(cfg, sys.stdout, sys.stdin))
    except (ValueError, OSError) as exc:
        if not isinstance(exc, IbsmcError):
            return error_exit("ibsmc-gcs", exc, sys.stderr)
        hint = ""
        if "cannot listen" in str(exc) and "in use" in str(exc):
            hint = (" (another ground station holds this port: use its keys h/l/r, or "
                    "quit it first)")
        print(f"ibsmc-gcs: {exc}{hint}", file=sys.stderr)
        return exc.exit_code
    except KeyboardInterrupt:
        return 130


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
