"""The live view drawn from the state, pure: the full screen and the one-line status."""

from __future__ import annotations

import math
import time

from .. import __version__
from ..mavlink.px4 import (
    MAV_TYPE_GCS,
    MAV_TYPE_GENERIC,
    MAV_TYPE_ONBOARD_CONTROLLER,
)
from .state import (
    _FIX_NAMES,
    _STATE_NAMES,
    IbStatus,
    LinkMonitor,
    VehicleView,
    WarningLimits,
    warnings,
)

nan = math.nan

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


