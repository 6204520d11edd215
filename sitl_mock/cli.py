"""``ibsmc-sim``: a mock PX4 quadrotor that MAVLink clients (MAVSDK, mavutil, QGC) fly.

A thin argparse layer over :func:`run`. Prints one line to stdout when the links are up
(the ports, the serial pty path); logs go to stderr. Exit codes: 0 done, 2 bad usage or
config, 3 a port could not be opened, 130 interrupted.
"""

from __future__ import annotations

import argparse
import asyncio
import contextlib
import logging
import math
import signal
import socket
import sys
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import TypeVar

from ibsmc_offboard.errors import IbsmcError, LinkError, UsageError

from .cliargs import (
    OneLineParser,
    add_signing_arguments,
    error_exit,
    host,
    integer,
    number,
    output_path,
    port,
)
from .clock import (
    DEFAULT_LOCKSTEP_DELAY_S,
    DEFAULT_LOCKSTEP_GRACE_S,
    DEFAULT_LOCKSTEP_ORPHAN_S,
    DEFAULT_LOCKSTEP_WAIT_S,
    EXIT_ORPHANED,
    LockstepConfig,
)
from .config import (
    DEFAULT_AIRFRAME,
    HOME_P1,
    LinkSpec,
    SimConfig,
    parse_home,
    parse_link_spec,
    parse_vector,
)
from .faults import KINDS, parse_fault

_LINKS = ("offboard", "gcs", "tcp", "serial")
T = TypeVar("T")


def _arg(fn: Callable[[str], T]) -> Callable[[str], T]:
    """Let a parser's own one-line message through argparse."""
    def parse(text: str) -> T:
        try:
            return fn(text)
        except UsageError as exc:
            raise argparse.ArgumentTypeError(str(exc)) from None
    parse.__name__ = getattr(fn, "__name__", "value")
    return parse


def build_parser() -> argparse.ArgumentParser:
    p = OneLineParser(
        prog="ibsmc-sim",
        description="Mock PX4 autopilot (v1.14-v1.16 as a MAVLink client sees it) flying the "
                    "paper's quadrotor plant. Ports as PX4 SITL: offboard link binds "
                    "14580+i and sends to 14540+i, GCS link binds 18570+i and sends to 14550.")
    p.add_argument("--speed", type=number("--speed", 0.0, 1000.0), default=1.0,
                   help="simulated seconds per wall second (default 1; 0 = as fast as possible)")
    p.add_argument("--physics-rate", type=number("--physics-rate", 50.0, 20000.0),
                   default=500.0, metavar="HZ",
                   help="plant integration rate (default 500 Hz)")
    p.add_argument("--control-rate", type=number("--control-rate", 10.0, 20000.0),
                   default=250.0, metavar="HZ",
                   help="attitude/rate controller rate (default 250 Hz, PX4 SITL's gyro rate)")
    p.add_argument("--seed", type=integer("--seed", 0, 2**32 - 1), default=0,
                   help="seed for every noise source")
    p.add_argument("--config", type=Path, default=DEFAULT_AIRFRAME, metavar="YAML",
                   help=f"airframe file (default {DEFAULT_AIRFRAME.name})")
    p.add_argument("--home", type=_arg(parse_home), default=HOME_P1, metavar="LAT,LON,ALT",
                   help="home (degrees or DMS, m AMSL); default the stadium's P1 "
                        "24°58'05.9\"N 121°11'25.2\"E at 30 m AMSL (assumed)")
    p.add_argument("--yaw", type=number("--yaw", -360.0, 360.0), default=0.0, metavar="DEG",
                   help="initial heading (default 0, north)")
    p.add_argument("--instance", type=integer("--instance", 0, 254), default=0, metavar="I",
                   help="PX4 SITL instance: ports +I, system id I+1 (default 0)")
    p.add_argument("--host", type=host("--host", bind=True), default="127.0.0.1",
                   help="address the endpoints bind (default 127.0.0.1; 0.0.0.0 for all)")
    p.add_argument("--remote-host", type=host("--remote-host"), default="127.0.0.1",
                   help="where the UDP links send before a peer is heard (default 127.0.0.1)")
    p.add_argument("--offboard-port", type=port("--offboard-port", zero_ok=True),
                   help="offboard link local port (14580+I; 0: a free one, shown in the ready "
                        "line)")
    p.add_argument("--offboard-remote-port", type=port("--offboard-remote-port"),
                   help="offboard link remote port (14540+I)")
    p.add_argument("--gcs-port", type=port("--gcs-port", zero_ok=True),
                   help="GCS link local port (18570+I; 0: a free one, shown in the ready line)")
    p.add_argument("--gcs-remote-port", type=port("--gcs-remote-port"), default=14550,
                   help="GCS link remote port (14550)")
    p.add_argument("--no-gcs", action="store_true", help="do not open the GCS link")
    p.add_argument("--tcp", type=port("--tcp", zero_ok=True), metavar="PORT",
                   help="also serve MAVLink on TCP PORT")
    p.add_argument("--serial", action="store_true",
                   help="also offer a serial-like link on a pty (its path is printed)")
    p.add_argument("--wind", type=_arg(lambda s: parse_vector(s, "--wind")),
                   default=(0.0, 0.0, 0.0),
                   metavar="N,E,D", help="steady wind, m/s NED (default 0,0,0)")
    p.add_argument("--gust", type=number("--gust", 0.0, 50.0), default=0.0, metavar="SIGMA",
                   help="gust standard deviation, m/s (Gauss-Markov, 2 s; default 0)")
    p.add_argument("--paper-disturbances", action="store_true",
                   help="add the paper's d1 (0-5 s) and d2 (5-10 s) from the first OFFBOARD")
    p.add_argument("--truth", type=output_path("--truth"), metavar="FILE",
                   help="write ground truth CSV to FILE (a full disk: the rows so far kept, "
                        "one warning, the simulation goes on; exit 6 at the end)")
    p.add_argument("--truth-ulog", type=output_path("--truth-ulog"), metavar="FILE.ulg",
                   help="also write the ground truth as a ULog (PX4 SITL's *_groundtruth "
                        "topics), converted from the truth CSV when the mock stops "
                        "(without --truth, the CSV goes beside it)")
    p.add_argument("--truth-rate", type=number("--truth-rate", 0.1, 20000.0), default=50.0,
                   metavar="HZ",
                   help="ground truth rows per simulated second (default 50)")
    p.add_argument("--gps-noise", choices=("sitl", "m8n", "on", "off"), default="sitl",
                   help="GPS and sensor noise: sitl (default: PX4 SITL's simulated GPS, "
                        "cm-level, as PX4's SensorGpsSim), m8n (a NEO-M8N's 0.5-1 m drift; "
                        "'on' is the same), off (the estimate is the truth)")
    p.add_argument("--gps-rate", type=number("--gps-rate", 0.1, 100.0), default=10.0,
                   metavar="HZ",
                   help="GPS fix rate (default 10 Hz; a NEO-M8N does 5-10)")
    p.add_argument("--link", metavar="SPEC", type=str,
                   help="impairments for every link, e.g. latency=20ms,jitter=5ms,loss=1%%,"
                        "baud=57600")
    for name in _LINKS:
        p.add_argument(f"--link-{name}", metavar="SPEC", type=str,
                       help=f"impairments of the {name} link (overrides --link)")
    p.add_argument("--param", action="append", default=[], metavar="NAME=VALUE",
                   help="set a parameter at boot (repeatable), e.g. COM_OF_LOSS_T=0.5")
    p.add_argument("--lockstep", action="store_true",
                   help="deterministic lockstep from the first step: vehicle time waits at "
                   "t=0 for a client to answer the mock's TIMESYNC hello, then at each "
                   "position sample's tick for its answer, and a client's messages act at "
                   "the vehicle time of the tick they answer (ibsmc-fly --lockstep speaks "
                   "it): the same seed gives the same flight on any host load; --speed "
                   "stays the ceiling (0: as fast as both allow). Without it the mock runs "
                   "in real time (x --speed) for QGroundControl, MAVProxy, MAVSDK")
    p.add_argument("--lockstep-delay", type=number("--lockstep-delay", 0.0, 1000.0),
                   default=DEFAULT_LOCKSTEP_DELAY_S * 1e3,
                   metavar="MS", help="vehicle time from a tick to the client's answer taking "
                   "effect in lockstep: the modelled compute delay (default "
                   f"{DEFAULT_LOCKSTEP_DELAY_S * 1e3:g} ms; a --link latency adds to it)")
    p.add_argument("--lockstep-grace", type=number("--lockstep-grace", 0.1, 600.0),
                   default=DEFAULT_LOCKSTEP_GRACE_S,
                   metavar="S", help="wall seconds a lockstep client may leave a tick "
                   "unanswered (or, having spoken, the hello) before the mock free-runs "
                   f"for good (default {DEFAULT_LOCKSTEP_GRACE_S:g})")
    p.add_argument("--lockstep-wait", type=number("--lockstep-wait", 0.1, 3600.0),
                   default=DEFAULT_LOCKSTEP_WAIT_S,
                   metavar="S", help="wall seconds the mock waits at t=0 for a lockstep "
                   f"client before it free-runs (default {DEFAULT_LOCKSTEP_WAIT_S:g})")
    p.add_argument("--lockstep-orphan", type=number("--lockstep-orphan", 0.0, 86400.0),
                   default=DEFAULT_LOCKSTEP_ORPHAN_S, metavar="S",
                   help="wall seconds the mock runs on once the lockstep is released with "
                   "no datagram from any client on any link before it ends, exit "
                   f"{EXIT_ORPHANED}: its lockstep client is gone (default "
                   f"{DEFAULT_LOCKSTEP_ORPHAN_S:g}; 0: never)")
    p.add_argument("--mass-scale", type=number("--mass-scale", 0.5, 1.5), default=1.0,
                   metavar="K", help="the plant's mass is K times the airframe's (a payload "
                   "at the centre of mass; inertia and MPC_THR_HOVER stay the airframe's)")
    p.add_argument("--duration", type=number("--duration", 0.0, 1e7), metavar="S",
                   help="stop after S simulated seconds")
    add_signing_arguments(
        p,
        key_help="the vehicle's MAVLink 2 signing key file (32 raw bytes or 64 hex "
                 "characters), PX4's mavlink-signing-key.bin: with a key every link signs "
                 "and requires signatures; a missing FILE means signing off until "
                 "SETUP_SIGNING provisions a key, which is then saved to FILE",
        require_help="with a key, reject unsigned messages other than HEARTBEAT and "
                     "RADIO_STATUS (default); --no-signing-require signs but accepts them")
    p.add_argument("--gen-key", type=Path, metavar="FILE",
                   help="write a new random signing key to FILE (mode 0600, never "
                        "overwrites), print its fingerprint and exit")
    p.add_argument("--control-port", type=port("--control-port", zero_ok=True), metavar="PORT",
                   help="JSON-over-UDP control channel on --host for tests and scripts "
                        "(faults, status); 0 picks a free port (shown in the ready line)")
    p.add_argument("--fault", action="append", default=[], metavar="SPEC",
                   help="inject a fault (repeatable), e.g. 't=20:link_drop=1.5s', "
                        "'t=offboard+4:gps_glitch,n=10,for=10s', 't=arm+5:motor=0.7,index=2',"
                        " 'link,latency=50ms,loss=5%%'; kinds: " + ", ".join(KINDS))
    p.add_argument("--log-level", default="warning",
                   choices=("debug", "info", "warning", "error"), help="stderr log level")
    return p


def parse_param(item: str) -> tuple[str, float]:
    """``NAME=VALUE`` of ``--param``: a parameter the mock has, a finite value within the
    range PX4 gives it (``sitl_mock.params.default_params``)."""
    from .params import default_params

    if "=" not in item:
        raise UsageError(f"--param {item[:60]!r}: expected NAME=VALUE")
    name, raw = item.split("=", 1)
    name = name.strip().upper()
    known = {p.name: p for p in default_params(1, 0.5)}
    if name not in known:
        raise UsageError(f"--param {name[:40]}: no such parameter in the mock")
    try:
        value = float(raw)
    except (ValueError, OverflowError):
        raise UsageError(f"--param {name}: {raw[:40]!r} is not a number") from None
    p = known[name]
    if not (math.isfinite(value) and p.minimum <= value <= p.maximum):
        raise UsageError(f"--param {name}: {raw[:40]} is outside {p.minimum:g}..{p.maximum:g}")
    return name, value


#: The exit code when an output file (``--truth``) could not be written in full (a full
#: disk), as ibsmc-fly's 6 for its flight log: the simulation itself ran to its end.
EXIT_OUTPUT_INCOMPLETE = 6


def check_remote_host(host: str) -> None:
    """The host the links send to before a peer is heard must resolve, as ibsmc-fly's and
    ibsmc-gcs's ``udpout://`` hosts must (a :class:`LinkError`, exit 3, one line): a name
    that does not (``999.1.1.1``) would start a mock that sends its telemetry nowhere."""
    try:
        socket.getaddrinfo(host, None, type=socket.SOCK_DGRAM)
    except (OSError, UnicodeError) as exc:
        why = getattr(exc, "strerror", None) or exc
        raise LinkError(f"--remote-host: cannot resolve {host[:60]!r}: {why}") from None


def config_from_args(args: argparse.Namespace) -> SimConfig:
    base = parse_link_spec(args.link) if args.link else None
    links: dict[str, LinkSpec] = {}
    for name in _LINKS:
        spec = getattr(args, f"link_{name}")
        if spec:
            links[name] = parse_link_spec(spec, base)
        elif base is not None:
            links[name] = base
    params = {name: value for name, value in map(parse_param, args.param)}
    for text in args.fault:
        parse_fault(text)                     # one clear line (exit 2) if a spec is bad
    check_remote_host(args.remote_host)
    return SimConfig(
        airframe=args.config, speed=args.speed, physics_rate_hz=args.physics_rate,
        control_rate_hz=min(args.control_rate, args.physics_rate), seed=args.seed,
        home=args.home, yaw_deg=args.yaw, instance=args.instance, host=args.host,
        remote_host=args.remote_host, offboard_port=args.offboard_port,
        offboard_remote_port=args.offboard_remote_port, gcs_port=args.gcs_port,
        gcs_remote_port=args.gcs_remote_port, gcs=not args.no_gcs, tcp_port=args.tcp,
        serial=args.serial, wind_ned_m_s=args.wind, gust_sigma_m_s=args.gust,
        paper_disturbances=args.paper_disturbances, truth_path=args.truth,
        truth_rate_hz=args.truth_rate, gps_noise=args.gps_noise != "off",
        gps_profile="sitl" if args.gps_noise == "sitl" else "m8n",
        gps_rate_hz=args.gps_rate, links=links,
        duration_s=args.duration, params=params, signing_key=args.signing_key,
        signing_require=args.signing_require, signing_timestamp=args.signing_timestamp,
        control_port=args.control_port, faults=tuple(args.fault),
        lockstep=LockstepConfig(args.lockstep_delay / 1e3, args.lockstep_grace,
                                args.lockstep_wait, args.lockstep_orphan)
        if args.lockstep else None, mass_scale=args.mass_scale)


async def run(cfg: SimConfig, *, ready: bool = True) -> int:
    """Run the mock until ``duration``, SIGINT or SIGTERM; returns an exit code."""
    from .sim import Simulator

    sim = Simulator(cfg)
    loop = asyncio.get_running_loop()
    for sig in (signal.SIGINT, signal.SIGTERM):
        with contextlib.suppress(NotImplementedError, RuntimeError):
            loop.add_signal_handler(sig, sim.stop)
    started = False
    incomplete: str | None = None
    try:
        await sim.start()
        started = True
        if ready:
            print(sim.ready_line(), flush=True)
        await sim.run()
    finally:
        await sim.close()
        truth = getattr(sim, "truth", None)
        incomplete = truth.incomplete() if truth is not None else None
        if started:   # one closing line with the counters (stderr; stdout had "ready")
            print(f"ibsmc-sim: stopped at t={sim.vehicle.t:.2f} s, {sim.summary()}"
                  + (f"; {incomplete}" if incomplete else ""), file=sys.stderr, flush=True)
            # the random streams met, by vehicle time (a campaign pairs flights on them)
            marks = " ".join(f"{t:g}:{h}" for t, h in sim.stream_checkpoints)
            print(f"ibsmc-sim: streams {marks or '-'}", file=sys.stderr, flush=True)
    if incomplete:
        return EXIT_OUTPUT_INCOMPLETE
    return EXIT_ORPHANED if sim.orphaned else 0


def _gen_key(path: Path) -> int:
    from ibsmc_offboard.mavlink.signing import (
        generate_signing_key,
        key_fingerprint,
        write_signing_key,
    )

    key = generate_signing_key()
    try:
        write_signing_key(path, key)
    except FileExistsError:
        raise UsageError(f"--gen-key {path}: the file exists (a key is never overwritten)") \
            from None
    except OSError as exc:
        raise UsageError(f"--gen-key {path}: {exc.strerror or exc}") from None
    print(f"ibsmc-sim: wrote a new signing key to {path} (fingerprint {key_fingerprint(key)})")
    return 0


def main(argv: Sequence[str] | None = None) -> int:
    parser = build_parser()
    try:
        args = parser.parse_args(argv)
        logging.basicConfig(level=getattr(logging, args.log_level.upper()),
                            format="%(asctime)s %(name)s %(levelname)s: %(message)s",
                            stream=sys.stderr)
        if args.gen_key is not None:
            return _gen_key(args.gen_key)
        if args.truth_ulog is not None and args.truth is None:
            args.truth = args.truth_ulog.with_suffix(".csv")
        cfg = config_from_args(args)
        try:
            return asyncio.run(run(cfg))
        finally:
            if args.truth_ulog is not None and args.truth.exists():
                from .truthulog import truth_to_ulog

                truth_to_ulog(args.truth, args.truth_ulog, cfg.home)
    except (IbsmcError, ValueError, OSError) as exc:
        return error_exit("ibsmc-sim", exc, sys.stderr)
    except KeyboardInterrupt:
        return 130


if __name__ == "__main__":
    sys.exit(main())
