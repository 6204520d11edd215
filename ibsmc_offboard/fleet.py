"""Several vehicles from one ``ibsmc-fly`` process: one :class:`~.flight.Flight` per link.

    ibsmc-fly MISSION --connect udp://:14540 --connect udp://:14541     two vehicles
    ibsmc-fly MISSION --connect udp://:14540 --fleet 4 --formation-offset 0,3,0
                                                  four, on 14540..14543, 3 m apart east
    ibsmc-fly A.yaml B.yaml --connect udp://:14540 --connect udp://:14541
                                                  one mission per vehicle

Every vehicle is an ordinary :class:`~.flight.Flight`: its own link, codec, vehicle state,
supervisor, failsafes, flight log and result, all on one asyncio loop. They share nothing
but the CPU, so a failsafe on one vehicle (stale telemetry, a takeover, a refused command)
ends that vehicle's flight only; the others fly on. One Ctrl-C is handed to every vehicle
(a controlled landing each; a second Ctrl-C holds them all).

A formation offset moves a vehicle's mission, never its start: vehicle ``i`` flies every
waypoint (and the takeoff height) displaced by ``i * step`` (north, east, down in metres,
:func:`offset_mission`), from wherever it stands. Give each mock instance its own
``--home`` to start the vehicles apart as well.

Library code: nothing is printed; ``report`` gets every vehicle's progress
lines prefixed ``[i]``. The CLI (:mod:`ibsmc_offboard.cli.fly`) builds the
:class:`FleetConfig` and prints the results.
"""

from __future__ import annotations

import asyncio
import contextlib
import math
import re
import signal
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

from .autogains import setup as auto_gains_setup
from .errors import IbsmcError, UsageError
from .flight import INTERRUPT_SIGNALS, SIGNAL_NAMES, Flight, FlightConfig, FlightResult
from .geodesy import reproject
from .mavlink.transport import Link, open_link, parse_url
from .mission import Mission, load_mission
from .params import load_airframe, load_gains

Vec3 = tuple[float, float, float]

__all__ = ["FleetConfig", "FleetResult", "fleet_exit_code", "fleet_urls", "fly_fleet",
           "formation_offsets", "offset_mission", "parse_offset", "vehicle_path"]

EXIT_INTERNAL = 1


@dataclass(frozen=True)
class FleetConfig:
    """One :class:`FlightConfig` per vehicle and each vehicle's formation offset (NED, m)."""

    flights: tuple[FlightConfig, ...]
    offsets_ned: tuple[Vec3, ...] = ()

    def __post_init__(self) -> None:
        if not self.flights:
            raise ValueError("a fleet needs at least one vehicle")
        if not self.offsets_ned:
            object.__setattr__(self, "offsets_ned", ((0.0, 0.0, 0.0),) * len(self.flights))
        if len(self.offsets_ned) != len(self.flights):
            raise ValueError(f"{len(self.offsets_ned)} formation offsets for "
                             f"{len(self.flights)} vehicles")
        urls = [f.connect for f in self.flights]
        dup = sorted({u for u in urls if urls.count(u) > 1})
        if dup:
            raise ValueError(f"two vehicles on the same link: {', '.join(dup)}")
        for off in self.offsets_ned:
            if len(off) != 3 or not all(math.isfinite(x) for x in off):
                raise ValueError(f"formation offset {off!r} must be three finite numbers")

    def __len__(self) -> int:
        return len(self.flights)


@dataclass
class FleetResult:
    """Every vehicle's :class:`FlightResult`, in vehicle order, and the fleet's exit code."""

    results: list[FlightResult]
    connects: list[str]
    offsets_ned: list[Vec3]
    exit_code: int = 0
    wall_s: float = math.nan
    extra: dict[str, Any] = field(default_factory=dict)

    @property
    def latency_s(self) -> list[float]:
        """Every vehicle's telemetry-to-setpoint latencies, pooled."""
        return [x for r in self.results for x in r.latency_s]


# ------------------------------------------------------------------ pure helpers


def fleet_urls(url: str, n: int) -> list[str]:
    """``n`` link URLs on consecutive ports from ``url`` (PX4 SITL instance i: 14540 + i).

    ``udp://:14540`` -> ``udp://:14540``, ``udp://:14541``, ...; a UsageError for a serial
    link or an ephemeral port (0), which cannot be numbered.
    """
    if n < 1:
        raise UsageError(f"--fleet must be at least 1, got {n}")
    ep = parse_url(url)
    if ep.scheme == "serial":
        raise UsageError(f"--fleet needs network links, not {url!r}: give one --connect "
                         "per vehicle")
    if ep.port == 0:
        raise UsageError(f"--fleet cannot number the ephemeral port of {url!r}")
    if ep.port + n - 1 > 65535:
        raise UsageError(f"--fleet {n} from {url!r} runs past port 65535")
    head = re.sub(r":\d+$", "", url.strip())
    return [f"{head}:{ep.port + i}" for i in range(n)]


def parse_offset(text: str) -> Vec3:
    """``north,east,down`` in metres (``--formation-offset``); UsageError if malformed."""
    parts = [p.strip() for p in text.split(",")]
    try:
        values = [float(p) for p in parts]
    except ValueError:
        raise UsageError(f"bad formation offset {text!r}: expected north,east,down in m") \
            from None
    if len(values) != 3 or not all(math.isfinite(v) for v in values):
        raise UsageError(f"bad formation offset {text!r}: expected three finite numbers "
                         "north,east,down in m")
    return (values[0], values[1], values[2])


def formation_offsets(n: int, step_ned: Vec3) -> list[Vec3]:
    """Vehicle ``i`` at ``i * step_ned``: a line abreast (or astern) of vehicle 0."""
    return [(i * step_ned[0], i * step_ned[1], i * step_ned[2]) for i in range(n)]


def offset_mission(mission: Mission, offset_ned: Sequence[float]) -> Mission:
    """``mission`` with every waypoint moved ``offset_ned`` (m) and heights raised by
    ``-offset_ned[2]`` (the takeoff height too); the limits are those of the mission.

    Geodetic waypoints move on the ground by PX4's projection about themselves
    (:func:`geodesy.reproject`), local ones by the offset itself.
    """
    dn, de, dd = (float(x) for x in offset_ned)
    if dn == de == dd == 0.0:
        return mission
    wps = []
    for wp in mission.waypoints:
        height = wp.height_m - dd
        if wp.kind == "geodetic":
            assert wp.lat_deg is not None and wp.lon_deg is not None
            lat, lon = reproject(dn, de, wp.lat_deg, wp.lon_deg)
            wps.append(replace(wp, lat_deg=lat, lon_deg=lon, height_m=height))
        else:
            assert wp.north_m is not None and wp.east_m is not None
            wps.append(replace(wp, north_m=wp.north_m + dn, east_m=wp.east_m + de,
                               height_m=height))
    return replace(mission, waypoints=wps, takeoff_height_m=mission.takeoff_height_m - dd,
                   name=f"{mission.name}+({dn:g},{de:g},{dd:g})")


def vehicle_path(path: Path | None, index: int, count: int) -> Path | None:
    """Vehicle ``index``'s file for ``path``: ``flight.csv`` -> ``flight_1.csv`` (n > 1)."""
    if path is None or count == 1:
        return path
    return path.with_name(f"{path.stem}_{index}{path.suffix}")


def fleet_exit_code(results: Sequence[FlightResult]) -> int:
    """0 when every vehicle landed as planned, else the first failing vehicle's code."""
    for r in results:
        if r.exit_code != 0:
            return r.exit_code
    return 0


# ------------------------------------------------------------------------ flying


def _failed(config: FlightConfig, exc: BaseException) -> FlightResult:
    """A vehicle whose flight raised (before takeoff: no vehicle, a refused command...)."""
    if isinstance(exc, IbsmcError):
        return FlightResult(exc.exit_code, str(exc), rate_hz=config.rate_hz)
    return FlightResult(EXIT_INTERNAL, f"internal error: {exc!r}", rate_hz=config.rate_hz)


async def fly_fleet(config: FleetConfig, *, report: Callable[[str], None] | None = None
                    ) -> FleetResult:
    """Fly every vehicle of ``config`` at once; returns when every flight has ended.

    Missions, airframes and gains are all loaded (and every log file checked writable)
    before any link opens, so a bad file fails the whole fleet at once (IbsmcError).
    A vehicle that fails later gets its own result; the others are not disturbed.
    """
    say = report or (lambda text: None)
    loop = asyncio.get_running_loop()
    t0 = loop.time()
    missions: dict[Path, Mission] = {}
    prepared = []
    for i, (cfg, off) in enumerate(zip(config.flights, config.offsets_ned, strict=True)):
        base = missions.get(cfg.mission)
        if base is None:
            base = missions[cfg.mission] = load_mission(cfg.mission)
        mission = offset_mission(base, off)
        if cfg.log_path is not None:
            cfg.log_path.parent.mkdir(parents=True, exist_ok=True)
            with open(cfg.log_path, "a", encoding="utf-8"):
                pass
        gains = load_gains(cfg.gains)
        if cfg.auto_gains:
            mission, gains = auto_gains_setup(mission, gains)
        prepared.append((i, replace(cfg, handle_sigint=False), mission,
                         load_airframe(cfg.airframe), gains))
    links: list[Link] = []
    flights: list[Flight] = []
    handled: list[signal.Signals] = []
    try:
        for i, cfg, mission, airframe, gains in prepared:
            links.append(await open_link(cfg.connect))
            flights.append(Flight(cfg, links[-1], mission, airframe, gains,
                                  report=lambda text, i=i: say(f"[{i}] {text}")))  # type: ignore[misc]
        def interrupt_all(what: str) -> None:
            for f in flights:
                f.interrupt(what)

        for sig in INTERRUPT_SIGNALS:
            with contextlib.suppress(NotImplementedError, RuntimeError, ValueError):
                loop.add_signal_handler(sig, interrupt_all, SIGNAL_NAMES[sig])
                handled.append(sig)
        outcomes = await asyncio.gather(*(f.run() for f in flights), return_exceptions=True)
    finally:
        for sig in handled:
            loop.remove_signal_handler(sig)
        for link in links:
            with contextlib.suppress(Exception):
                await link.close()
    results: list[FlightResult] = []
    for (_, cfg, *_rest), out in zip(prepared, outcomes, strict=True):
        if isinstance(out, FlightResult):
            results.append(out)
        elif isinstance(out, (KeyboardInterrupt, SystemExit)):
            raise out
        else:
            results.append(_failed(cfg, out))
    return FleetResult(results, [c.connect for c in config.flights],
                       list(config.offsets_ned), fleet_exit_code(results),
                       wall_s=loop.time() - t0)
