"""The ground station's state, pure: the abort actions, the IB-SMC status ``ibsmc-fly``
publishes (decoded), the link's health, the vehicle as heard, and the warnings drawn from them."""

from __future__ import annotations

import enum
import math
from collections import deque
from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Any

from ..errors import UsageError
from ..mavlink.px4 import (
    MavState,
    PX4Mode,
    decode_custom_mode,
    is_armed,
    mode_name,
)
from ..publish import NAME_ERR, NAME_ERR3D, NAME_PHASE, NAME_SP, STATUS_STALE_S, phase_name

nan = math.nan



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


