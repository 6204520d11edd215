"""``ibsmc-gcs``: the ground-station companion, built on MAVSDK (native v4 API).

What the safety pilot and the researcher watch beside ``ibsmc-fly``: a live terminal
view of the vehicle (mode, arming, GPS, position, speed, battery, link health, the
IB-SMC's phase and tracking error as ``ibsmc-fly`` publishes them, plain warnings), abort
keys and one-shot abort commands that put PX4 in Hold, Land or Return and confirm the
acknowledgement, and a telemetry CSV of its own.

How it is put together:

* The link is the project's transport (:func:`~ibsmc_offboard.mavlink.transport.open_link`:
  ``udp://:14550`` listens like QGroundControl, ``udpout://host:port``, ``tcp://``,
  ``serial://``). Every received chunk goes both to our codec (link statistics: rates,
  age, sequence-gap drops, which MAVSDK does not expose; the vehicle HEARTBEAT for the
  exact PX4 custom mode and ``system_status``; the forwarded ``ib_*`` status, whatever
  system id sent it) and to MAVSDK through a ``raw://`` connection; what MAVSDK sends
  (its GCS heartbeat, requests, commands) goes out on the same link.
* MAVSDK finds the vehicle (``first_autopilot``), streams telemetry (GPS, position,
  velocity, attitude, battery, status texts: the Telemetry plugin) and sends the
  mode commands with retries, waiting for the final COMMAND_ACK (MavlinkDirect's
  ``send_command``, which returns the raw MAV_RESULT).
* Signing (``--signing-key``): our codec signs every frame MAVSDK hands us before it goes
  out (:func:`~ibsmc_offboard.mavlink.framing.sign_raw`) and verifies every frame that
  comes in; only the frames it accepted reach MAVSDK, their signature block stripped
  (MAVSDK never holds the key). With ``--signing-require`` (the default) unsigned frames
  other than HEARTBEAT and RADIO_STATUS, replays and MAVLink 1 are refused and counted.
* Abort = ``MAV_CMD_DO_SET_MODE`` (1, main, sub) for AUTO.LOITER / AUTO.LAND / AUTO.RTL,
  straight to the autopilot on its GCS link, so it works whether or not ``ibsmc-fly`` is
  alive; ``ibsmc-fly`` sees the mode change as a pilot takeover and stops.

The state (:class:`VehicleView`, :class:`LinkMonitor`, :class:`IbStatus`), the warnings
(:func:`warnings`) and the screen (:func:`render`) are pure and tested without a terminal.
"""

from __future__ import annotations

import asyncio
import contextlib
import csv
import enum
import json
import logging
import math
import os
import time
from collections import deque
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import IO, Any, TextIO

from . import __version__
from .errors import LinkError, UsageError
from .mavlink.codec import MavCodec
from .mavlink.framing import sign_raw, split_frames, strip_signature
from .mavlink.px4 import (
    MAV_AUTOPILOT_INVALID,
    MAV_COMP_ID_MISSIONPLANNER,
    MAV_TYPE_GCS,
    MAV_TYPE_GENERIC,
    MAV_TYPE_ONBOARD_CONTROLLER,
    MAVSDK_GCS_SYSTEM_ID,
    MavCmd,
    MavResult,
    MavState,
    PX4Mode,
    decode_custom_mode,
    do_set_mode_params,
    is_armed,
    mode_name,
    result_name,
)
from .mavlink.signing import SigningConfig, load_signing_key
from .mavlink.transport import Link, UdpListenLink, UdpOutLink, open_link, parse_url
from .publish import NAME_ERR, NAME_ERR3D, NAME_PHASE, NAME_SP, STATUS_STALE_S, phase_name

log = logging.getLogger(__name__)

nan = math.nan

#: MAVSDK's own ground-station identity (Configuration GROUND_STATION: 245/190).
GCS_SYSTEM_ID = MAVSDK_GCS_SYSTEM_ID
GCS_COMPONENT_ID = MAV_COMP_ID_MISSIONPLANNER


class Abort(enum.Enum):
    """The abort actions: the PX4 mode each one sets."""

    HOLD = PX4Mode.AUTO_LOITER
    LAND = PX4Mode.AUTO_LAND
    RTL = PX4Mode.AUTO_RTL

    @classmethod
    def parse(cls, text: str) -> Abort:
        try:
            return cls[text.strip().upper()]
        except KeyError:
            raise UsageError(f"unknown abort {text!r} (use hold, land or rtl)") from None

    @property
    def mode(self) -> PX4Mode:
        return PX4Mode(self.value)


KEYS: dict[str, Abort] = {"h": Abort.HOLD, "l": Abort.LAND, "r": Abort.RTL}

# ------------------------------------------------------------------ IB-SMC status (decode)


@dataclass
class IbStatus:
    """What ``ibsmc-fly`` last published (see :mod:`ibsmc_offboard.publish`)."""

    phase: str | None = None
    phase_code: int | None = None
    err3d_m: float = nan
    err_ned_m: tuple[float, float, float] | None = None
    sp_ned_m: tuple[float, float, float] | None = None
    time_boot_ms: int | None = None       # vehicle time of the latest status message
    # each value's own vehicle time: the four messages of one publication may arrive in
    # different datagrams, so a snapshot can hold values of two publications
    err3d_time_boot_ms: int | None = None
    err_time_boot_ms: int | None = None
    sp_time_boot_ms: int | None = None
    source: tuple[int, int] | None = None  # (system id, component id) of the sender
    received_s: float | None = None        # our monotonic clock
    messages: int = 0

    def age_s(self, now_s: float) -> float | None:
        return None if self.received_s is None else max(0.0, now_s - self.received_s)


def _text(value: Any) -> str:
    if isinstance(value, bytes | bytearray):
        value = bytes(value).split(b"\0", 1)[0].decode("ascii", "replace")
    return str(value).split("\0", 1)[0]


def apply_status(status: IbStatus, msg_type: str, fields: Mapping[str, Any], now_s: float,
                 source: tuple[int, int] | None = None) -> bool:
    """Update ``status`` from one NAMED_VALUE_FLOAT / DEBUG_VECT; False if not ours.

    ``fields`` is the message's fields by name, as pymavlink's ``to_dict()`` or MAVSDK's
    MavlinkDirect JSON give them.
    """
    name = _text(fields.get("name", ""))
    try:
        if msg_type == "NAMED_VALUE_FLOAT":
            value = float(fields["value"])
            t_ms = int(fields["time_boot_ms"])
            if name == NAME_PHASE:
                status.phase = phase_name(value)
                status.phase_code = int(round(value)) if math.isfinite(value) else None
            elif name == NAME_ERR3D:
                status.err3d_m, status.err3d_time_boot_ms = value, t_ms
            else:
                return False
        elif msg_type == "DEBUG_VECT":
            vec = (float(fields["x"]), float(fields["y"]), float(fields["z"]))
            t_ms = int(fields["time_usec"]) // 1000
            if name == NAME_ERR:
                status.err_ned_m, status.err_time_boot_ms = vec, t_ms
            elif name == NAME_SP:
                status.sp_ned_m, status.sp_time_boot_ms = vec, t_ms
            else:
                return False
        else:
            return False
    except (KeyError, TypeError, ValueError):
        return False
    status.time_boot_ms = t_ms
    status.source = source if source is not None else status.source
    status.received_s = now_s
    status.messages += 1
    return True


# ------------------------------------------------------------------------- link health


class LinkMonitor:
    """Message rates, age of the last message and sequence-gap drops (pure; ``now`` given).

    Drops are counted on the vehicle's own streams only: forwarded messages keep their
    sender's sequence numbers, and a sender's messages that are not forwarded (its
    setpoints, addressed to the vehicle) would look like gaps.
    """

    def __init__(self, window_s: float = 2.0) -> None:
        self.window_s = window_s
        self._times: deque[tuple[float, str]] = deque()
        self._next_seq: dict[tuple[int, int], int] = {}
        self.received = 0          # messages decoded
        self.counted = 0           # messages on the vehicle's streams (drop accounting)
        self.drops = 0
        self.bad = 0               # undecodable frames / garbage
        self.first_s: float | None = None
        self.last_s: float | None = None
        #: heartbeat arrival times per sender (system id, component id): the vehicle's
        #: autopilot, its onboard controller (ibsmc-fly, same system id, component 191)
        #: and any other sender each have their own count, never one sum
        self._beats: dict[tuple[int, int], deque[float]] = {}
        self.beat_types: dict[tuple[int, int], int] = {}

    def heartbeat(self, system_id: int, component_id: int, mav_type: int,
                  now_s: float) -> None:
        """Count one HEARTBEAT of sender ``(system_id, component_id)``."""
        key = (system_id, component_id)
        self._beats.setdefault(key, deque()).append(now_s)
        self.beat_types[key] = mav_type

    def heartbeat_rates(self, now_s: float) -> dict[tuple[int, int], float]:
        """Heartbeats per second of each sender over the last ``window_s`` (0 when it has
        gone silent), in sender order."""
        out = {}
        for key in sorted(self._beats):
            times = self._beats[key]
            while times and times[0] <= now_s - self.window_s:
                times.popleft()
            out[key] = len(times) / self.window_s
        return out

    def message(self, msg_type: str, system_id: int, component_id: int, seq: int,
                now_s: float, count_drops: bool = True) -> None:
        self.received += 1
        self.first_s = now_s if self.first_s is None else self.first_s
        self.last_s = now_s
        self._times.append((now_s, msg_type))
        self._trim(now_s)
        if not count_drops:
            return
        self.counted += 1
        key = (system_id, component_id)
        expected = self._next_seq.get(key)
        if expected is not None:
            gap = (seq - expected) & 0xFF
            if 0 < gap < 128:  # larger: a duplicate, reordering or a restarted sender
                self.drops += gap
        self._next_seq[key] = (seq + 1) & 0xFF

    def bad_data(self, count: int) -> None:
        self.bad += max(0, count)

    def _trim(self, now_s: float) -> None:
        while self._times and self._times[0][0] < now_s - self.window_s:
            self._times.popleft()

    def rates(self, now_s: float) -> dict[str, float]:
        """Messages per second by type over the last ``window_s``."""
        self._trim(now_s)
        span = self._span(now_s)
        out: dict[str, float] = {}
        for _t, kind in self._times:
            out[kind] = out.get(kind, 0.0) + 1.0
        return {k: v / span for k, v in out.items()}

    def rate(self, now_s: float) -> float:
        self._trim(now_s)
        return len(self._times) / self._span(now_s)

    def _span(self, now_s: float) -> float:
        if self.first_s is None:
            return self.window_s
        return max(0.25, min(self.window_s, now_s - self.first_s))

    def age_s(self, now_s: float) -> float | None:
        return None if self.last_s is None else max(0.0, now_s - self.last_s)

    @property
    def drop_fraction(self) -> float:
        total = self.counted + self.drops
        return self.drops / total if total else 0.0


# ------------------------------------------------------------------------ vehicle state


@dataclass
class VehicleView:
    """What the ground station knows of the vehicle; NaN / None = not heard yet."""

    system_id: int | None = None
    found: bool = False                    # MAVSDK has discovered the autopilot
    custom_mode: int | None = None
    base_mode: int | None = None
    system_status: int | None = None
    heartbeat_s: float | None = None
    mode_history: list[str] = field(default_factory=list)
    time_boot_ms: int | None = None
    gps_fix: int | None = None
    gps_sats: int | None = None
    lat_deg: float = nan
    lon_deg: float = nan
    alt_amsl_m: float = nan
    rel_alt_m: float = nan
    north_m: float = nan
    east_m: float = nan
    down_m: float = nan
    vn_m_s: float = nan
    ve_m_s: float = nan
    vd_m_s: float = nan
    roll_rad: float = nan
    pitch_rad: float = nan
    yaw_rad: float = nan
    battery_v: float = nan
    battery_pct: float = nan
    status_texts: deque[tuple[float, str, str]] = field(
        default_factory=lambda: deque(maxlen=20))
    last_command: str = ""
    commanded_mode: int | None = None      # the mode this GCS last asked for (accepted)

    @property
    def armed(self) -> bool | None:
        return None if self.base_mode is None else is_armed(self.base_mode)

    @property
    def mode(self) -> str:
        return "--" if self.custom_mode is None else mode_name(self.custom_mode)

    def heartbeat(self, custom_mode: int, base_mode: int, system_status: int,
                  now_s: float) -> None:
        changed = custom_mode != self.custom_mode
        self.custom_mode, self.base_mode = custom_mode, base_mode
        self.system_status, self.heartbeat_s = system_status, now_s
        if changed:
            self.mode_history.append(mode_name(custom_mode))


_FIX_NAMES = {0: "no GPS", 1: "no fix", 2: "2D fix", 3: "3D fix", 4: "DGPS", 5: "RTK float",
              6: "RTK fixed"}
_STATE_NAMES = {int(s): s.name for s in MavState}
#: Modes PX4 falls back to, or is sent to, when something is wrong (PX4 failsafe/failsafe.cpp,
#: commander_params.c).
FAILSAFE_MODES = frozenset({PX4Mode.AUTO_RTL, PX4Mode.AUTO_LAND, PX4Mode.TERMINATION})
FALLBACK_MODES = frozenset({PX4Mode.POSCTL, PX4Mode.ALTCTL, PX4Mode.STABILIZED,
                            PX4Mode.AUTO_LOITER, PX4Mode.MANUAL})


@dataclass(frozen=True)
class WarningLimits:
    stale_s: float = 2.0             # nothing from the vehicle for this long: stale link
    battery_warn_pct: float = 25.0
    battery_crit_pct: float = 15.0
    ib_stale_s: float = STATUS_STALE_S


def warnings(view: VehicleView, link: LinkMonitor, ib: IbStatus, now_s: float,
             limits: WarningLimits = WarningLimits()) -> list[str]:
    """The plain warnings for the current state, most urgent first."""
    out: list[str] = []
    age = link.age_s(now_s)
    if age is not None and age > limits.stale_s:
        out.append(f"LINK STALE: nothing from the vehicle for {age:.1f} s")
    status = view.system_status
    if status == MavState.CRITICAL:
        out.append("FAILSAFE: the vehicle reports a failsafe (status CRITICAL)")
    elif status == MavState.EMERGENCY:
        out.append("EMERGENCY: the vehicle reports status EMERGENCY")
    elif status == MavState.FLIGHT_TERMINATION:
        out.append("FLIGHT TERMINATION reported by the vehicle")
    mode = decode_custom_mode(view.custom_mode) if view.custom_mode is not None else None
    ours = view.commanded_mode is not None and view.custom_mode == view.commanded_mode
    flying_phase = ib.phase in ("takeoff", "track", "hold")
    if view.armed and mode in FAILSAFE_MODES and not ours and ib.phase not in ("land",
                                                                               "landed"):
        out.append(f"FAILSAFE MODE: vehicle in {mode_name(mode)}")
    elif view.armed and mode in FALLBACK_MODES and flying_phase and not ours:
        out.append(f"OFFBOARD ENDED: vehicle in {mode_name(mode)} while ibsmc-fly reports "
                   f"{ib.phase} (pilot takeover or offboard-loss fallback)")
    if ib.phase == "failsafe":
        out.append("ibsmc-fly reports FAILSAFE")
    pct = view.battery_pct
    if math.isfinite(pct):
        if pct <= limits.battery_crit_pct:
            out.append(f"BATTERY CRITICAL: {pct:.0f} %")
        elif pct <= limits.battery_warn_pct:
            out.append(f"BATTERY LOW: {pct:.0f} %")
    if view.found and view.gps_fix is not None and view.gps_fix < 3:
        out.append(f"GPS: {_FIX_NAMES.get(view.gps_fix, view.gps_fix)}")
    ib_age = ib.age_s(now_s)
    if view.armed and ib_age is not None and ib_age > limits.ib_stale_s:
        out.append(f"ibsmc-fly silent for {ib_age:.1f} s")
    return out


# ------------------------------------------------------------------------------ screen


def _f(value: float, fmt: str = "8.2f") -> str:
    """``value`` formatted, or ``--`` as wide when not known (NaN)."""
    if math.isfinite(value):
        return f"{value:{fmt}}"
    width = fmt.split(".")[0]
    return "--".rjust(int(width)) if width.isdigit() else "--"


_RATE_TYPES = ("ATTITUDE", "LOCAL_POSITION_NED", "GLOBAL_POSITION_INT",
               "GPS_RAW_INT", "SYS_STATUS", "NAMED_VALUE_FLOAT", "DEBUG_VECT")
#: HEARTBEAT types by name, for the live view's heartbeat line (MAV_TYPE)
_BEAT_TYPES = {MAV_TYPE_GCS: "GCS", MAV_TYPE_ONBOARD_CONTROLLER: "onboard", 2: "quadrotor",
               MAV_TYPE_GENERIC: "generic"}


def render(view: VehicleView, link: LinkMonitor, ib: IbStatus, now_s: float, url: str,
           limits: WarningLimits = WarningLimits(), keys: bool = True,
           width: int = 100) -> list[str]:
    """The live view's lines (no terminal codes)."""
    lines: list[str] = []
    who = f"vehicle {view.system_id}" if view.system_id is not None else "no vehicle yet"
    lines.append(f"ibsmc-gcs {__version__}  {url}  {who}  {time.strftime('%H:%M:%S')}")
    if view.heartbeat_s is None:
        lines.append(f"waiting for a vehicle on {url} ...")
    armed = {None: "--", True: "ARMED", False: "DISARMED"}[view.armed]
    state = _STATE_NAMES.get(view.system_status, "--") if view.system_status is not None \
        else "--"
    lines.append(f"MODE     {view.mode:<14} {armed:<9} status {state}")
    hist = " > ".join(view.mode_history[-8:]) if view.mode_history else "--"
    lines.append(f"modes    {hist}")
    fix = _FIX_NAMES.get(view.gps_fix, str(view.gps_fix)) if view.gps_fix is not None else "--"
    sats = str(view.gps_sats) if view.gps_sats is not None else "--"
    lines.append(f"GPS      {fix}, {sats} sats   lat {_f(view.lat_deg, '12.7f')}  "
                 f"lon {_f(view.lon_deg, '12.7f')}  alt {_f(view.alt_amsl_m, '7.1f')} m AMSL")
    lines.append(f"POS NED  N {_f(view.north_m)}  E {_f(view.east_m)}  D {_f(view.down_m)} m"
                 f"   height {_f(-view.down_m, '6.2f')} m (rel {_f(view.rel_alt_m, '6.2f')})")
    speed = math.sqrt(view.vn_m_s ** 2 + view.ve_m_s ** 2 + view.vd_m_s ** 2)
    ground = math.hypot(view.vn_m_s, view.ve_m_s)
    lines.append(f"VEL NED  N {_f(view.vn_m_s)}  E {_f(view.ve_m_s)}  D {_f(view.vd_m_s)} m/s"
                 f" speed {_f(speed, '5.2f')} m/s (ground {_f(ground, '5.2f')})")
    lines.append(f"ATTITUDE roll {_f(math.degrees(view.roll_rad), '6.1f')}  pitch "
                 f"{_f(math.degrees(view.pitch_rad), '6.1f')}  yaw "
                 f"{_f(math.degrees(view.yaw_rad), '6.1f')} deg")
    lines.append(f"BATTERY  {_f(view.battery_v, '5.2f')} V  {_f(view.battery_pct, '5.1f')} %")
    age = link.age_s(now_s)
    age_text = f"{age:.2f} s ago" if age is not None else "never"
    lines.append(f"LINK     {link.rate(now_s):6.1f} msg/s  last {age_text}  drops {link.drops}"
                 f" ({100 * link.drop_fraction:.1f} %)  bad {link.bad}  total {link.received}")
    rates = link.rates(now_s)
    shown = [f"{k} {rates[k]:.1f}" for k in _RATE_TYPES if k in rates]
    lines.append("  rates  " + ("  ".join(shown) if shown else "--"))
    beats = []
    for (sys_id, comp), hz in link.heartbeat_rates(now_s).items():
        kind = link.beat_types[(sys_id, comp)]
        beats.append(f"{sys_id}/{comp} {_BEAT_TYPES.get(kind, f'type {kind}')} {hz:.1f}/s")
    lines.append("  heartbeats per sender  " + ("  ".join(beats) if beats else "--"))
    ib_age = ib.age_s(now_s)
    if ib_age is None:
        lines.append("IB-SMC   not heard (ibsmc-fly publishes ib_phase/ib_err)")
    else:
        e = ib.err_ned_m or (nan, nan, nan)
        src = f"sys {ib.source[0]}" if ib.source else "?"
        lines.append(f"IB-SMC   phase {ib.phase or '--':<9} error 3-D {_f(ib.err3d_m, '6.3f')}"
                     f" m  N {_f(e[0], '6.3f')} E {_f(e[1], '6.3f')} D {_f(e[2], '6.3f')}"
                     f"  ({ib_age:.1f} s ago, {src})")
        if ib.sp_ned_m is not None:
            s = ib.sp_ned_m
            lines.append(f"  setpoint N {_f(s[0])}  E {_f(s[1])}  D {_f(s[2])} m")
    if view.last_command:
        lines.append(f"COMMAND  {view.last_command}")
    recent = [(t, sev, text) for t, sev, text in view.status_texts if now_s - t < 30.0]
    for _t, sev, text in recent[-3:]:
        lines.append(f"MESSAGE  [{sev}] {text}")
    warns = warnings(view, link, ib, now_s, limits)
    for w in warns:
        lines.append(f"WARNING  {w}")
    if keys:
        lines.append("keys: h hold   l land   r return (RTL)   q quit")
    return [line[:width] for line in lines]


def status_line(view: VehicleView, link: LinkMonitor, ib: IbStatus, now_s: float,
                limits: WarningLimits = WarningLimits()) -> str:
    """One line of the same state, for a log or a pipe (no terminal)."""
    armed = {None: "--", True: "ARMED", False: "DISARMED"}[view.armed]
    speed = math.sqrt(view.vn_m_s ** 2 + view.ve_m_s ** 2 + view.vd_m_s ** 2)
    age = link.age_s(now_s)
    parts = [time.strftime("%H:%M:%S"), view.mode, armed,
             f"NED {_f(view.north_m, '.2f')} {_f(view.east_m, '.2f')} {_f(view.down_m, '.2f')}"
             f" m", f"speed {_f(speed, '.2f')} m/s", f"bat {_f(view.battery_pct, '.0f')} %",
             f"link {link.rate(now_s):.0f} msg/s, last {'--' if age is None else f'{age:.2f}'}"
             f" s, drops {link.drops}"]
    if ib.received_s is not None:
        parts.append(f"ib {ib.phase or '--'} err {_f(ib.err3d_m, '.3f')} m")
    parts += [f"WARNING {w}" for w in warnings(view, link, ib, now_s, limits)]
    return " | ".join(parts)


# ---------------------------------------------------------------------------- recording

RECORD_COLUMNS: tuple[str, ...] = (
    "time_s", "unix_time_s", "time_boot_ms", "mode", "custom_mode", "armed",
    "system_status", "lat_deg", "lon_deg", "alt_amsl_m", "rel_alt_m",
    "north_m", "east_m", "down_m", "vn_m_s", "ve_m_s", "vd_m_s",
    "roll_rad", "pitch_rad", "yaw_rad", "battery_v", "battery_pct", "gps_fix", "gps_sats",
    "link_rate_hz", "link_age_s", "drops",
    "ib_time_boot_ms", "ib_phase", "ib_err3d_time_boot_ms", "ib_err3d_m",
    "ib_err_time_boot_ms", "ib_err_n_m", "ib_err_e_m", "ib_err_d_m",
    "ib_sp_time_boot_ms", "ib_sp_n_m", "ib_sp_e_m", "ib_sp_d_m", "ib_age_s",
)
"""Columns of the ground station's own telemetry CSV (``--record``)."""


def _cell(value: Any) -> str:
    if value is None:
        return ""
    if isinstance(value, bool):
        return "1" if value else "0"
    if isinstance(value, float):
        return "nan" if not math.isfinite(value) else repr(round(value, 6))
    return str(value)


def record_row(view: VehicleView, link: LinkMonitor, ib: IbStatus, now_s: float,
               start_s: float) -> dict[str, Any]:
    e = ib.err_ned_m or (nan, nan, nan)
    s = ib.sp_ned_m or (nan, nan, nan)
    return {
        "time_s": now_s - start_s, "unix_time_s": round(time.time(), 3),
        "time_boot_ms": view.time_boot_ms, "mode": view.mode,
        "custom_mode": view.custom_mode, "armed": view.armed,
        "system_status": view.system_status, "lat_deg": view.lat_deg,
        "lon_deg": view.lon_deg, "alt_amsl_m": view.alt_amsl_m, "rel_alt_m": view.rel_alt_m,
        "north_m": view.north_m, "east_m": view.east_m, "down_m": view.down_m,
        "vn_m_s": view.vn_m_s, "ve_m_s": view.ve_m_s, "vd_m_s": view.vd_m_s,
        "roll_rad": view.roll_rad, "pitch_rad": view.pitch_rad, "yaw_rad": view.yaw_rad,
        "battery_v": view.battery_v, "battery_pct": view.battery_pct,
        "gps_fix": view.gps_fix, "gps_sats": view.gps_sats,
        "link_rate_hz": link.rate(now_s), "link_age_s": link.age_s(now_s),
        "drops": link.drops, "ib_time_boot_ms": ib.time_boot_ms, "ib_phase": ib.phase,
        "ib_err3d_time_boot_ms": ib.err3d_time_boot_ms, "ib_err3d_m": ib.err3d_m,
        "ib_err_time_boot_ms": ib.err_time_boot_ms,
        "ib_err_n_m": e[0], "ib_err_e_m": e[1], "ib_err_d_m": e[2],
        "ib_sp_time_boot_ms": ib.sp_time_boot_ms,
        "ib_sp_n_m": s[0], "ib_sp_e_m": s[1], "ib_sp_d_m": s[2], "ib_age_s": ib.age_s(now_s),
    }


class TelemetryRecorder:
    """The GCS's telemetry CSV: a ``#`` JSON metadata line, the header, one row per call;
    flushed at least every ``flush_period_s`` (monotonic), so a crash loses at most that."""

    def __init__(self, path: str | Path, metadata: Mapping[str, Any],
                 flush_period_s: float = 1.0) -> None:
        self.path = Path(path)
        self.flush_period_s = flush_period_s
        try:
            self.path.parent.mkdir(parents=True, exist_ok=True)
            self._file: TextIO | None = open(self.path, "w", newline="",  # noqa: SIM115
                                             encoding="utf-8")
        except OSError as exc:
            raise UsageError(f"{self.path}: cannot record: {exc.strerror or exc}") from None
        self._file.write("# " + json.dumps(dict(metadata), sort_keys=True) + "\n")
        self._writer = csv.writer(self._file, lineterminator="\n")
        self._writer.writerow(RECORD_COLUMNS)
        self._file.flush()
        self._last_flush = time.monotonic()
        self.rows = 0

    def write(self, row: Mapping[str, Any]) -> None:
        if self._file is None:
            return
        self._writer.writerow([_cell(row.get(c)) for c in RECORD_COLUMNS])
        self.rows += 1
        now = time.monotonic()
        if now - self._last_flush >= self.flush_period_s:
            self._file.flush()
            self._last_flush = now

    def close(self) -> None:
        if self._file is not None:
            self._file.flush()
            self._file.close()
            self._file = None


# -------------------------------------------------------------------------- the station


@dataclass(frozen=True)
class GcsConfig:
    """What ``ibsmc-gcs`` was asked for."""

    url: str = "udp://:14550"
    abort: Abort | None = None
    record: Path | None = None
    record_rate_hz: float = 5.0
    refresh_hz: float = 4.0
    timeout_s: float = 10.0          # how long a one-shot abort waits for the vehicle
    ack_timeout_s: float = 5.0
    duration_s: float | None = None  # live view: quit after this long (scripts, tests)
    limits: WarningLimits = WarningLimits()
    signing_key: Path | None = None  # MAVLink 2 signing key file (never printed)
    signing_require: bool = True
    signing_timestamp: Path | None = None   # default: the key file + ".ibsmc-gcs.ts"

    def __post_init__(self) -> None:
        parse_url(self.url)  # UsageError naming the URL
        if not self.refresh_hz >= 2.0:
            raise UsageError("--refresh must be at least 2 Hz")
        if not self.record_rate_hz > 0:
            raise UsageError("--record-rate must be positive")

    def signing_config(self) -> SigningConfig | None:
        """The codec's signing (ConfigError naming the key file if it is unusable)."""
        if self.signing_key is None:
            return None
        ts = self.signing_timestamp or self.signing_key.with_name(
            self.signing_key.name + ".ibsmc-gcs.ts")
        return SigningConfig(load_signing_key(self.signing_key), link_id=1,
                             require=self.signing_require, timestamp_store=ts)


@dataclass(frozen=True)
class CommandOutcome:
    """The vehicle's answer to a mode command."""

    action: Abort
    result: int | None              # MAV_RESULT; None = no acknowledgement
    reason: str = ""                # STATUSTEXT near a refusal, or why no ack
    confirmed_mode: str | None = None  # the mode the next heartbeat showed
    sent: bool = True               # False: there was no vehicle to send it to

    @property
    def accepted(self) -> bool:
        return self.result == MavResult.ACCEPTED

    def describe(self) -> str:
        what = f"{self.action.name.lower()} ({self.action.mode.px4_name})"
        if not self.sent:
            return f"{what}: not sent: {self.reason}"
        if self.result is None:
            return f"{what}: no acknowledgement: {self.reason}"
        if self.accepted:
            if self.confirmed_mode == self.action.mode.px4_name:
                return f"{what}: ACCEPTED, vehicle now in {self.confirmed_mode}"
            shown = self.confirmed_mode or "?"
            return f"{what}: ACCEPTED, but the vehicle still reports {shown}"
        text = f"{what}: refused: {result_name(self.result)}"
        return text + (f" ({self.reason})" if self.reason else "")


_SEVERITY = {0: "DEBUG", 1: "INFO", 2: "NOTICE", 3: "WARNING", 4: "ERROR", 5: "CRITICAL",
             6: "ALERT", 7: "EMERGENCY"}  # MAVSDK's StatusTextType order


class GroundStation:
    """The link, the codec, MAVSDK and the state; an async context manager.

    ``clock`` is the monotonic clock used for ages and rates (injectable for tests).
    """

    def __init__(self, cfg: GcsConfig, clock: Callable[[], float] = time.monotonic) -> None:
        self.cfg = cfg
        self.clock = clock
        self.view = VehicleView()
        self.link_monitor = LinkMonitor()
        self.ib = IbStatus()
        self.link: Link | None = None
        self.link_error: str | None = None
        self.codec = MavCodec(GCS_SYSTEM_ID, GCS_COMPONENT_ID, signing=cfg.signing_config())
        self.unsignable_out = 0          # MAVSDK frames that could not be signed (dropped)
        self.start_s = clock()
        self._mavsdk: Any = None
        self._system: Any = None
        self._direct: Any = None
        self._telemetry: Any = None
        self._tasks: set[asyncio.Task[Any]] = set()
        self._loop: asyncio.AbstractEventLoop | None = None
        self._vehicle_found = asyncio.Event()
        self._heartbeat_seen = asyncio.Event()
        self._datagram = False

    # -- lifecycle
    async def __aenter__(self) -> GroundStation:
        await self.open()
        return self

    async def __aexit__(self, *exc: object) -> None:
        await self.close()

    async def open(self) -> None:
        from mavsdk import ComponentType, Configuration, Mavsdk

        self._loop = asyncio.get_running_loop()
        self.link = await open_link(self.cfg.url)
        self._datagram = isinstance(self.link, UdpListenLink | UdpOutLink)
        config = Configuration.create_with_component_type(ComponentType.GROUND_STATION)
        self._mavsdk = Mavsdk(config)
        self._mavsdk.add_any_connection_with_handle("raw://")
        self._mavsdk.subscribe_raw_bytes_to_be_sent(self._outgoing)
        self._spawn(self._read_loop(), "reader")
        self._spawn(self._discover(), "discover")

    async def close(self) -> None:
        tasks = list(self._tasks)
        for t in tasks:
            t.cancel()
        for t in tasks:
            with contextlib.suppress(BaseException):
                await t
        # MAVSDK objects go down in order, on this thread: plugins, then the instance. (A
        # plugin collected by the GC while the instance is destroyed elsewhere aborts.)
        for plugin in (self._telemetry, self._direct):
            if plugin is not None:
                plugin.destroy()
        self._telemetry = self._direct = None
        if self._mavsdk is not None:
            mav, self._mavsdk = self._mavsdk, None
            mav.destroy()
        if self.link is not None:
            await self.link.close()
        self.codec.close()             # persists the signing timestamp

    def _spawn(self, coro: Any, name: str) -> asyncio.Task[Any]:
        task = asyncio.create_task(coro, name=f"gcs-{name}")
        self._tasks.add(task)
        task.add_done_callback(self._task_done)
        return task

    def _task_done(self, task: asyncio.Task[Any]) -> None:
        self._tasks.discard(task)
        if not task.cancelled() and task.exception() is not None:
            log.warning("%s ended: %r", task.get_name(), task.exception())

    # -- bytes both ways
    def _outgoing(self, data: bytes) -> None:
        """MAVSDK's bytes to send (called on MAVSDK's thread)."""
        loop, link = self._loop, self.link
        if loop is None or link is None:
            return
        send = link.send if self.codec.signing is None else self._send_signed
        with contextlib.suppress(RuntimeError):  # the loop is closing
            loop.call_soon_threadsafe(send, bytes(data))

    def _send_signed(self, data: bytes) -> None:
        """MAVSDK's frames, signed with our key (on the loop's thread: the signing state
        is not shared with MAVSDK's)."""
        assert self.codec.signing is not None and self.link is not None
        out = []
        for frame in split_frames(data):
            signed = sign_raw(self.codec.signing, frame)
            if signed is None:
                self.unsignable_out += 1
            else:
                out.append(signed)
        if out:
            self.link.send(b"".join(out))

    async def _read_loop(self) -> None:
        assert self.link is not None
        while True:
            try:
                data = await self.link.recv()
            except LinkError as exc:
                self.link_error = str(exc)
                return
            msgs = self.ingest(data, self.clock())
            if self._mavsdk is not None:
                if self.codec.signing is not None:
                    # only what our codec verified, unsigned again: MAVSDK holds no key
                    data = b"".join(strip_signature(bytes(m.get_msgbuf())) for m in msgs)
                if data:
                    self._mavsdk.pass_received_raw_bytes(data)

    def ingest(self, data: bytes, now_s: float) -> list[Any]:
        """Account for and decode one received chunk (link stats, heartbeat, ib status);
        returns the messages accepted."""
        before = self.codec.stats.bad_data
        msgs = self.codec.decode(data, datagram=self._datagram)
        self.link_monitor.bad_data(self.codec.stats.bad_data - before)
        for msg in msgs:
            self._message(msg, now_s)
        return msgs

    def _message(self, msg: Any, now_s: float) -> None:
        kind = msg.get_type()
        sysid, compid = msg.get_srcSystem(), msg.get_srcComponent()
        if kind == "HEARTBEAT" and msg.autopilot != MAV_AUTOPILOT_INVALID \
                and msg.type != MAV_TYPE_GCS:
            if self.view.system_id is None:
                self.view.system_id = sysid
            if sysid == self.view.system_id:
                self.view.heartbeat(int(msg.custom_mode), int(msg.base_mode),
                                    int(msg.system_status), now_s)
                self._heartbeat_seen.set()
        own = self.view.system_id is not None and sysid == self.view.system_id
        self.link_monitor.message(kind, sysid, compid, msg.get_seq(), now_s, count_drops=own)
        if kind == "HEARTBEAT":
            self.link_monitor.heartbeat(sysid, compid, int(msg.type), now_s)
        if kind in ("NAMED_VALUE_FLOAT", "DEBUG_VECT"):
            apply_status(self.ib, kind, msg.to_dict(), now_s, (sysid, compid))
        elif own and hasattr(msg, "time_boot_ms"):
            self.view.time_boot_ms = int(msg.time_boot_ms)

    # -- MAVSDK
    async def _discover(self) -> None:
        from mavsdk.asyncio.system import System

        assert self._mavsdk is not None and self._loop is not None
        loop = self._loop
        while True:
            fut: asyncio.Future[Any] = loop.create_future()

            def done(raw: Any, fut: asyncio.Future[Any] = fut) -> None:
                with contextlib.suppress(RuntimeError):
                    loop.call_soon_threadsafe(
                        lambda: None if fut.done() else fut.set_result(raw))

            handle = self._mavsdk.first_autopilot_async(5.0, done)
            try:
                raw = await fut
            finally:
                if self._mavsdk is not None:
                    self._mavsdk.cancel_first_autopilot(handle)
            if raw is not None:
                break
        self._system = System(raw)
        self.view.system_id = await self._system.get_system_id()
        self.view.found = True
        self._subscribe()
        self._vehicle_found.set()

    def _subscribe(self) -> None:
        from mavsdk.asyncio.plugins.mavlink_direct import MavlinkDirectAsync
        from mavsdk.asyncio.plugins.telemetry import TelemetryAsync

        tel = self._telemetry = TelemetryAsync(self._system)
        self._direct = MavlinkDirectAsync(self._system)
        v = self.view

        def gps(g: Any) -> None:
            v.gps_fix, v.gps_sats = int(g.fix_type), int(g.num_satellites)

        def position(p: Any) -> None:
            v.lat_deg, v.lon_deg = p.latitude_deg, p.longitude_deg
            v.alt_amsl_m, v.rel_alt_m = p.absolute_altitude_m, p.relative_altitude_m

        def pos_vel(pv: Any) -> None:
            v.north_m, v.east_m, v.down_m = (pv.position.north_m, pv.position.east_m,
                                             pv.position.down_m)
            v.vn_m_s, v.ve_m_s, v.vd_m_s = (pv.velocity.north_m_s, pv.velocity.east_m_s,
                                            pv.velocity.down_m_s)

        def attitude(a: Any) -> None:
            v.roll_rad, v.pitch_rad, v.yaw_rad = (math.radians(a.roll_deg),
                                                  math.radians(a.pitch_deg),
                                                  math.radians(a.yaw_deg))

        def battery(b: Any) -> None:
            v.battery_v, v.battery_pct = b.voltage_v, b.remaining_percent

        def status_text(s: Any) -> None:
            v.status_texts.append((self.clock(), _SEVERITY.get(int(s.type), "?"), s.text))

        for name, gen, fn in (
                ("gps", tel.subscribe_gps_info, gps),
                ("position", tel.subscribe_position, position),
                ("posvel", tel.subscribe_position_velocity_ned, pos_vel),
                ("attitude", tel.subscribe_attitude_euler, attitude),
                ("battery", tel.subscribe_battery, battery),
                ("statustext", tel.subscribe_status_text, status_text)):
            self._spawn(self._pump(gen, fn), name)

    @staticmethod
    async def _pump(gen: Callable[[], Any], fn: Callable[[Any], None]) -> None:
        async for item in gen():
            fn(item)

    async def wait_vehicle(self, timeout_s: float) -> bool:
        """True once MAVSDK has found the autopilot and its heartbeat was decoded."""
        try:
            await asyncio.wait_for(asyncio.gather(self._vehicle_found.wait(),
                                                  self._heartbeat_seen.wait()), timeout_s)
        except asyncio.TimeoutError:
            return False
        return True

    async def set_mode(self, action: Abort, confirm_s: float = 3.0) -> CommandOutcome:
        """Send DO_SET_MODE for ``action``'s mode; wait for the ack and the next heartbeat."""
        from mavsdk.plugins.mavlink_direct import MavlinkDirectError, MavlinkMessage

        if self._direct is None or self.view.system_id is None:
            outcome = CommandOutcome(action, None, "no vehicle found yet", sent=False)
            self.view.last_command = outcome.describe()
            return outcome
        mode = action.mode
        p1, p2, p3 = do_set_mode_params(mode)
        fields = {"target_system": self.view.system_id, "target_component": 1,
                  "command": int(MavCmd.DO_SET_MODE), "confirmation": 0, "param1": p1,
                  "param2": p2, "param3": p3, "param4": 0.0, "param5": 0.0, "param6": 0.0,
                  "param7": 0.0}
        msg = MavlinkMessage("COMMAND_LONG", GCS_SYSTEM_ID, GCS_COMPONENT_ID,
                             self.view.system_id, 1, json.dumps(fields))
        sent_s = self.clock()
        self.view.last_command = f"{action.name.lower()}: sent, waiting for the ack"
        try:
            ack = await asyncio.wait_for(self._direct.send_command(msg), self.cfg.ack_timeout_s)
        except MavlinkDirectError as exc:
            outcome = CommandOutcome(action, None, f"MAVSDK: {exc.result.name}")
            self.view.last_command = outcome.describe()
            return outcome
        except asyncio.TimeoutError:
            outcome = CommandOutcome(action, None, f"none within {self.cfg.ack_timeout_s:g} s")
            self.view.last_command = outcome.describe()
            return outcome
        try:
            result = int(json.loads(ack.fields_json)["result"])
        except (ValueError, KeyError, TypeError):
            result = None
        reason = ""
        confirmed: str | None = None
        if result == MavResult.ACCEPTED:
            self.view.commanded_mode = int(mode)
            deadline = self.clock() + confirm_s
            while self.clock() < deadline and self.view.custom_mode != int(mode):
                await asyncio.sleep(0.05)
            confirmed = self.view.mode
        elif result is not None:
            await asyncio.sleep(0.3)  # PX4 sends its reason as a STATUSTEXT
            texts = [t for ts, sev, t in self.view.status_texts
                     if ts >= sent_s and sev in ("WARNING", "ERROR", "CRITICAL", "ALERT",
                                                 "EMERGENCY", "NOTICE", "INFO")]
            reason = "; ".join(texts[-2:])
        outcome = CommandOutcome(action, result, reason or ("" if result is not None
                                                            else "unreadable ack"), confirmed)
        self.view.last_command = outcome.describe()
        return outcome

    def status_line(self) -> str:
        line = status_line(self.view, self.link_monitor, self.ib, self.clock(),
                           self.cfg.limits)
        return line if not self.link_error else f"LINK ERROR: {self.link_error} | {line}"

    def record_row(self) -> dict[str, Any]:
        return record_row(self.view, self.link_monitor, self.ib, self.clock(), self.start_s)

    def screen(self, keys: bool = True, width: int = 100) -> list[str]:
        lines = render(self.view, self.link_monitor, self.ib, self.clock(), self.cfg.url,
                       self.cfg.limits, keys=keys, width=width)
        if self.link_error:
            lines.insert(1, f"LINK ERROR: {self.link_error}")
        return lines


# ------------------------------------------------------------------------- entry points


async def run_abort(cfg: GcsConfig) -> CommandOutcome:
    """One-shot abort: find the vehicle, set the mode, wait for the ack (and heartbeat).

    Raises :class:`~ibsmc_offboard.errors.LinkTimeout` if no vehicle is heard in time.
    """
    from .errors import LinkTimeout

    assert cfg.abort is not None
    async with GroundStation(cfg) as gs:
        if not await gs.wait_vehicle(cfg.timeout_s):
            raise LinkTimeout(f"no vehicle heard on {cfg.url} within {cfg.timeout_s:g} s")
        return await gs.set_mode(cfg.abort)


class Terminal:
    """Full-screen drawing and single-key input on a TTY; plain lines otherwise."""

    def __init__(self, out: TextIO, inp: IO[str] | None) -> None:
        self.out = out
        self.inp = inp
        self.tty_out = out.isatty()
        self.tty_in = inp is not None and inp.isatty()
        self._saved: Any = None

    def __enter__(self) -> Terminal:
        if self.tty_in and self.inp is not None:
            import termios
            import tty

            fd = self.inp.fileno()
            self._saved = termios.tcgetattr(fd)
            tty.setcbreak(fd)
        if self.tty_out:
            self.out.write("\x1b[?1049h\x1b[?25l")  # alternate screen, hide cursor
            self.out.flush()
        return self

    def __exit__(self, *exc: object) -> None:
        if self.tty_out:
            self.out.write("\x1b[?25h\x1b[?1049l")
            self.out.flush()
        if self._saved is not None and self.inp is not None:
            import termios

            termios.tcsetattr(self.inp.fileno(), termios.TCSADRAIN, self._saved)

    def size(self) -> tuple[int, int]:
        try:
            cols, rows = os.get_terminal_size(self.out.fileno())
        except (OSError, ValueError):
            cols, rows = 100, 40
        return cols, rows

    def draw(self, lines: Sequence[str], line: str = "") -> None:
        """The full screen on a TTY; otherwise ``line`` (one line per call)."""
        if self.tty_out:
            # every line placed by cursor address: no reliance on the tty's newline mode
            cols, rows = self.size()
            body = "".join(f"\x1b[{i + 1};1H{line[:cols - 1]}\x1b[K"
                           for i, line in enumerate(lines[:rows - 1]))
            self.out.write(body + f"\x1b[{min(len(lines), rows - 1) + 1};1H\x1b[J")
        else:
            self.out.write((line or " | ".join(lines[1:4])) + "\n")
        self.out.flush()


async def run_live(cfg: GcsConfig, out: TextIO, inp: IO[str] | None) -> int:
    """The live view until ``q`` (or ``cfg.duration_s``); returns the exit code."""
    loop = asyncio.get_running_loop()
    stop = asyncio.Event()
    recorder: TelemetryRecorder | None = None
    if cfg.record is not None:
        recorder = TelemetryRecorder(cfg.record, {"url": cfg.url, "version": __version__,
                                                  "started_unix_s": round(time.time(), 3)})
    pending: set[asyncio.Task[Any]] = set()
    try:
        async with GroundStation(cfg) as gs:
            with Terminal(out, inp) as term:

                def key(ch: str) -> None:
                    ch = ch.lower()
                    if ch == "q":
                        stop.set()
                    elif ch in KEYS:
                        t = asyncio.create_task(gs.set_mode(KEYS[ch]))
                        pending.add(t)
                        t.add_done_callback(pending.discard)

                reading = False
                if term.tty_in and inp is not None:
                    fd = inp.fileno()

                    def readable() -> None:
                        try:
                            data = os.read(fd, 64).decode("utf-8", "ignore")
                        except OSError:
                            data = ""
                        for ch in data:
                            key(ch)

                    loop.add_reader(fd, readable)
                    reading = True
                # asyncio.wait, not wait_for, around the stop event: on Python 3.11
                # wait_for in a loop can lose a cancellation (Ctrl-C) (CPython gh-86296)
                stopped = asyncio.ensure_future(stop.wait())
                try:
                    end = None if cfg.duration_s is None else gs.clock() + cfg.duration_s
                    period = 1.0 / cfg.refresh_hz
                    plain_period = 1.0
                    last_plain = -math.inf
                    next_rec = gs.clock()
                    while not stop.is_set():
                        now = gs.clock()
                        if term.tty_out or now - last_plain >= plain_period:
                            cols, _rows = term.size()
                            term.draw(gs.screen(keys=term.tty_in, width=max(40, cols)),
                                      "" if term.tty_out else gs.status_line())
                            last_plain = now
                        if recorder is not None and now >= next_rec:
                            recorder.write(gs.record_row())
                            next_rec = max(next_rec + 1.0 / cfg.record_rate_hz, now)
                        if end is not None and now >= end:
                            break
                        wait = period if recorder is None else min(
                            period, max(0.0, next_rec - gs.clock()))
                        await asyncio.wait({stopped}, timeout=max(0.01, wait))
                    if pending:  # let an abort in flight finish
                        await asyncio.wait(set(pending), timeout=cfg.ack_timeout_s + 4.0)
                finally:
                    stopped.cancel()
                    if reading and inp is not None:
                        loop.remove_reader(inp.fileno())
    finally:
        if recorder is not None:
            recorder.close()
    return 0
