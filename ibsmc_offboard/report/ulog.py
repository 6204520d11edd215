"""PX4 ULog files turned into flight-log rows (:func:`ulog_to_rows`), so a real PX4 flight
is judged by the same code as a simulated one: ``vehicle_local_position`` against
``trajectory_setpoint`` (else ``vehicle_local_position_setpoint``), ``vehicle_attitude``
against ``vehicle_attitude_setpoint``, ``vehicle_status`` for the phase (armed and
``nav_state`` 14, OFFBOARD, is the tracking phase). A ULog that ``ibsmc-fly --ulog``
wrote (:mod:`ibsmc_offboard.ulogwrite`) also holds the ``ibsmc_status`` topic: its phase,
waypoint and IB-SMC terms are then the flight log's own, so the report gives the numbers
the CSV gives."""

from __future__ import annotations

import contextlib
import io
import math
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from ..flightlog import PHASES, TRACK_PHASE, FlightLogError
from ..frames import quat_to_euler

ULOG_MAGIC = b"ULog\x01\x12\x35"

FloatArray = np.ndarray

#: nav_state values of vehicle_status (PX4 msg/VehicleStatus.msg).
NAV_STATE_OFFBOARD = 14
NAV_STATE_TAKEOFF = 17
NAV_STATE_LAND = 18
NAV_STATE_DESCEND = 12
NAV_STATE_PRECLAND = 20
ARMING_STATE_ARMED = 2
#: A setpoint older than this (vehicle time) is not held onto a position sample.
SETPOINT_MAX_AGE_S = 1.0



def _ulog_field(dataset: Any, *names: str) -> FloatArray | None:
    """The first of ``names`` present in a pyulog dataset, as float, else None."""
    for n in names:
        if n in dataset.data:
            return np.asarray(dataset.data[n], dtype=float)
    return None


def _ulog_vector(dataset: Any, base: str, legacy: Sequence[str] = ()) -> FloatArray | None:
    """A 3-vector field: ``base[0..2]`` (PX4 v1.14+) or the legacy scalar names."""
    cols = [_ulog_field(dataset, f"{base}[{i}]") for i in range(3)]
    if all(c is not None for c in cols):
        return np.column_stack(cols)  # type: ignore[arg-type]
    if legacy:
        cols = [_ulog_field(dataset, n) for n in legacy]
        if all(c is not None for c in cols):
            return np.column_stack(cols)  # type: ignore[arg-type]
    return None


def _hold(t_src: FloatArray, values: FloatArray, t_dst: FloatArray,
          max_age_s: float | None) -> FloatArray:
    """Zero-order hold of ``values`` (rows at ``t_src``, seconds) onto ``t_dst``.

    Before the first source sample, or when the held sample is older than ``max_age_s``,
    the result is NaN (a setpoint that stopped is not a setpoint any more).
    """
    order = np.argsort(t_src, kind="stable")
    t_src, values = t_src[order], values[order]
    idx = np.searchsorted(t_src, t_dst, side="right") - 1
    ok = idx >= 0
    safe = np.clip(idx, 0, len(t_src) - 1)
    out = values[safe].astype(float)
    if max_age_s is not None:
        ok &= (t_dst - t_src[safe]) <= max_age_s
    out[~ok] = np.nan
    return out


def _euler_rows(q: FloatArray) -> FloatArray:
    out = np.full((len(q), 3), np.nan)
    for i, qi in enumerate(q):
        if np.all(np.isfinite(qi)) and float(np.dot(qi, qi)) > 1e-12:
            out[i] = quat_to_euler(tuple(float(v) for v in qi))
    return out


def _phase_of(armed: bool, nav_state: float, failsafe: bool, was_armed: bool) -> str:
    if not armed:
        return "landed" if was_armed else "preflight"
    if failsafe:
        return "failsafe"
    if not math.isfinite(nav_state):
        return "hold"
    ns = int(nav_state)
    if ns == NAV_STATE_OFFBOARD:
        return TRACK_PHASE
    if ns == NAV_STATE_TAKEOFF:
        return "takeoff"
    if ns in (NAV_STATE_LAND, NAV_STATE_DESCEND, NAV_STATE_PRECLAND):
        return "land"
    return "hold"


_ULOG_TOPICS = ("vehicle_local_position", "trajectory_setpoint",
                "vehicle_local_position_setpoint", "vehicle_attitude",
                "vehicle_attitude_setpoint", "vehicle_status", "hover_thrust_estimate",
                "ibsmc_status")


def _ulog_datasets(ulog: Any) -> dict[str, Any]:
    out: dict[str, Any] = {}
    for d in ulog.data_list:
        if d.multi_id == 0 and d.name not in out:
            out[d.name] = d
    return out


@dataclass(frozen=True)
class ULogRows:
    rows: list[dict[str, Any]]
    notes: list[str]          # what is missing or doubtful, said to the user
    setpoint_topic: str       # where the desired position came from


def ulog_to_rows(ulog: Any, name: str = "<ulog>") -> ULogRows:
    """Flight-log rows (docs/contracts.md columns) from a parsed ``pyulog.ULog``.

    One row per ``vehicle_local_position`` sample; setpoints, attitude and status are
    held (zero-order) onto its timestamps; a setpoint older than
    :data:`SETPOINT_MAX_AGE_S` counts as absent (NaN).
    """
    notes: list[str] = []
    ds = _ulog_datasets(ulog)
    if "vehicle_local_position" not in ds:
        raise FlightLogError("ULog has no vehicle_local_position topic", file=name)
    lp = ds["vehicle_local_position"]
    t_us = _ulog_field(lp, "timestamp")
    pos = _ulog_vector(lp, "_unused_", ("x", "y", "z"))
    vel = _ulog_vector(lp, "_unused_", ("vx", "vy", "vz"))
    if t_us is None or pos is None or vel is None:
        raise FlightLogError("vehicle_local_position lacks timestamp/x/y/z/vx/vy/vz",
                             file=name)
    if len(t_us) == 0:
        raise FlightLogError("vehicle_local_position has no samples", file=name)
    t = t_us / 1e6

    sp_name = next((n for n in ("trajectory_setpoint", "vehicle_local_position_setpoint")
                    if n in ds), None)
    if sp_name is None:
        raise FlightLogError("ULog has no position setpoint (trajectory_setpoint or "
                             "vehicle_local_position_setpoint)", file=name)
    sp = ds[sp_name]
    sp_t = np.asarray(sp.data["timestamp"], dtype=float) / 1e6
    p_sp = _ulog_vector(sp, "position", ("x", "y", "z"))
    v_sp = _ulog_vector(sp, "velocity", ("vx", "vy", "vz"))
    a_sp = _ulog_vector(sp, "acceleration")
    if p_sp is None:
        raise FlightLogError(f"{sp_name} lacks a position", file=name)
    nan3 = np.full((len(sp_t), 3), np.nan)
    sp_all = np.column_stack([p_sp, v_sp if v_sp is not None else nan3,
                              a_sp if a_sp is not None else nan3])
    sp_held = _hold(sp_t, sp_all, t, SETPOINT_MAX_AGE_S)

    att = np.full((len(t), 3), np.nan)
    if "vehicle_attitude" in ds:
        va = ds["vehicle_attitude"]
        q = _ulog_vector4(va, "q")
        if q is not None:
            att = _hold(np.asarray(va.data["timestamp"], float) / 1e6, _euler_rows(q), t,
                        SETPOINT_MAX_AGE_S)
    else:
        notes.append(f"{name}: no vehicle_attitude topic: attitude not shown")

    att_sp = np.full((len(t), 8), np.nan)  # roll, pitch, yaw, qw, qx, qy, qz, thrust
    if "vehicle_attitude_setpoint" in ds:
        vs = ds["vehicle_attitude_setpoint"]
        vs_t = np.asarray(vs.data["timestamp"], float) / 1e6
        qd = _ulog_vector4(vs, "q_d")
        if qd is not None:
            eul = _euler_rows(qd)
        else:
            legacy = _ulog_vector(vs, "_unused_", ("roll_body", "pitch_body", "yaw_body"))
            eul = legacy if legacy is not None else np.full((len(vs_t), 3), np.nan)
            qd = np.full((len(vs_t), 4), np.nan)
        tb = _ulog_field(vs, "thrust_body[2]")
        thrust = -tb if tb is not None else np.full(len(vs_t), np.nan)
        att_sp = _hold(vs_t, np.column_stack([eul, qd, thrust]), t, SETPOINT_MAX_AGE_S)
    else:
        notes.append(f"{name}: no vehicle_attitude_setpoint topic: setpoints not shown")

    hover = np.full(len(t), np.nan)
    if "hover_thrust_estimate" in ds:
        he = ds["hover_thrust_estimate"]
        ht = _ulog_field(he, "hover_thrust")
        if ht is not None:
            hover = _hold(np.asarray(he.data["timestamp"], float) / 1e6, ht[:, None], t,
                          None)[:, 0]

    phases = ["hold"] * len(t)
    if "vehicle_status" in ds:
        st = ds["vehicle_status"]
        st_t = np.asarray(st.data["timestamp"], float) / 1e6
        nav = _ulog_field(st, "nav_state")
        arm = _ulog_field(st, "arming_state")
        fs = _ulog_field(st, "failsafe")
        cols = [c if c is not None else np.full(len(st_t), np.nan) for c in (nav, arm, fs)]
        held = _hold(st_t, np.column_stack(cols), t, None)
        was_armed = False
        for i, (ns, arming, failsafe) in enumerate(held):
            armed = math.isfinite(arming) and int(arming) == ARMING_STATE_ARMED
            phases[i] = _phase_of(armed, ns, bool(math.isfinite(failsafe) and failsafe),
                                  was_armed)
            was_armed = was_armed or armed
    else:
        notes.append(f"{name}: no vehicle_status topic: every sample counted as in flight")

    own = _ibsmc_status(ds, t)
    if own is not None:
        phases = [PHASES[int(c)] if math.isfinite(c) and int(c) < len(PHASES) else "hold"
                  for c in own[:, 0]]
    controller = str(getattr(ulog, "msg_info_dict", {}).get("ibsmc_controller", "ulog"))
    rows: list[dict[str, Any]] = []
    nan = math.nan
    for i in range(len(t)):
        s = sp_held[i]
        a = att_sp[i]
        rows.append({
            "time_s": float(t[i] - t[0]), "time_boot_ms": int(t_us[i] // 1000),
            "phase": phases[i], "waypoint_index": -1,
            "north_d_m": s[0], "east_d_m": s[1], "down_d_m": s[2],
            "north_m": pos[i, 0], "east_m": pos[i, 1], "down_m": pos[i, 2],
            "vn_d_m_s": s[3], "ve_d_m_s": s[4], "vd_d_m_s": s[5],
            "vn_m_s": vel[i, 0], "ve_m_s": vel[i, 1], "vd_m_s": vel[i, 2],
            "an_d_m_s2": s[6], "ae_d_m_s2": s[7], "ad_d_m_s2": s[8],
            "an_cmd_m_s2": nan, "ae_cmd_m_s2": nan, "ad_cmd_m_s2": nan,
            "roll_rad": att[i, 0], "pitch_rad": att[i, 1], "yaw_rad": att[i, 2],
            "roll_sp_rad": a[0], "pitch_sp_rad": a[1], "yaw_sp_rad": a[2],
            "q_sp_w": a[3], "q_sp_x": a[4], "q_sp_y": a[5], "q_sp_z": a[6],
            "thrust_sp_norm": a[7], "thrust_sp_n": nan, "hover_thrust_norm": hover[i],
            "s2_n": nan, "s2_e": nan, "s2_d": nan, "chi_n": nan, "chi_e": nan, "chi_d": nan,
            "saturated": 0, "controller": controller,
        })
        if own is not None:
            o = own[i]
            rows[-1].update({
                "waypoint_index": int(o[1]) if math.isfinite(o[1]) else -1,
                "an_cmd_m_s2": o[2], "ae_cmd_m_s2": o[3], "ad_cmd_m_s2": o[4],
                "s2_n": o[5], "s2_e": o[6], "s2_d": o[7],
                "chi_n": o[8], "chi_e": o[9], "chi_d": o[10],
                "thrust_sp_n": o[11], "saturated": int(o[12]) if math.isfinite(o[12]) else 0})
    for r in rows:  # plain floats, as parse_flight_log gives
        for k, v in r.items():
            if isinstance(v, np.floating):
                r[k] = float(v)
    return ULogRows(rows=rows, notes=notes, setpoint_topic=sp_name)


def _ibsmc_status(ds: dict[str, Any], t: FloatArray) -> FloatArray | None:
    """``ibsmc_status`` held onto ``t``: phase, waypoint, a_cmd, s2, chi, thrust N,
    saturated (13 columns), or None when the ULog has no such topic."""
    if "ibsmc_status" not in ds:
        return None
    st = ds["ibsmc_status"]
    cols = [_ulog_field(st, n) for n in ("phase", "waypoint_index")]
    for base in ("a_cmd", "s2", "chi"):
        cols += [_ulog_field(st, f"{base}[{k}]") for k in range(3)]
    cols += [_ulog_field(st, "thrust_n"), _ulog_field(st, "saturated")]
    if any(c is None for c in cols):
        return None
    return _hold(np.asarray(st.data["timestamp"], float) / 1e6,
                 np.column_stack(cols), t, None)  # type: ignore[arg-type]


def _ulog_vector4(dataset: Any, base: str) -> FloatArray | None:
    cols = [_ulog_field(dataset, f"{base}[{i}]") for i in range(4)]
    if all(c is not None for c in cols):
        return np.column_stack(cols)  # type: ignore[arg-type]
    return None


def ulog_cut_at(data: bytes) -> int | None:
    """Byte offset of a message cut short by the end of the file, else None.

    Walks the message headers (uint16 size, uint8 type) from the end of the 16-byte file
    header; pyulog itself stops silently at a cut message.
    """
    pos = 16
    n = len(data)
    while pos + 3 <= n:
        size = int.from_bytes(data[pos:pos + 2], "little")
        if pos + 3 + size > n:
            return pos
        pos += 3 + size
    return pos if pos != n else None



class _ReadBudgetSpent(Exception):
    """Raised by :class:`_BoundedReader`: not one of the kinds pyulog catches."""


class _BoundedReader(io.BytesIO):
    """The ULog's bytes for pyulog, with a bound on the reading.

    pyulog 1.x's ``_read_file_definitions`` steps back ``2 + msg_size`` bytes after a
    corrupt header (``_check_packet_corruption``), but near the end of the file it read
    fewer than ``msg_size``, so it steps back before where it began and loops for ever
    (3,000 random bytes behind the magic did). A sound file is read about once; a
    corrupt one is scanned a byte at a time, each step reading at most one message
    (< 64 KiB). So: at most 4 reads per byte and 8 times the file plus 64 MiB read."""

    def __init__(self, data: bytes) -> None:
        super().__init__(data)
        self._reads_left = 4 * len(data) + 10_000
        self._bytes_left = 8 * len(data) + (64 << 20)

    def read(self, size: int | None = -1, /) -> bytes:
        self._reads_left -= 1
        out = super().read(size)
        self._bytes_left -= len(out)
        if self._reads_left < 0 or self._bytes_left < 0:
            raise _ReadBudgetSpent
        return out


def _one_line(exc: BaseException) -> str:
    text = " ".join(str(exc).split()) or type(exc).__name__
    return text if len(text) <= 160 else text[:157] + "..."


@dataclass(frozen=True)
class ULogRead:
    """A ULog file read as flight-log rows, with what to tell the user about it."""

    rows: list[dict[str, Any]]
    notes: list[str]
    metadata: dict[str, Any]   # ulog_info (the file's info messages), setpoint_topic


def read_ulog(p: Path, data: bytes) -> ULogRead:
    """The bytes ``data`` of the ULog at ``p`` as rows; :class:`FlightLogError` if unusable."""
    name = str(p)
    if not data.startswith(ULOG_MAGIC):
        raise FlightLogError("not a ULog (no ULog header magic)", file=name)
    try:
        from pyulog import ULog
    except ImportError:  # pragma: no cover - pyulog is a dependency
        raise FlightLogError("reading a ULog needs pyulog (pip install pyulog)",
                             file=name) from None
    chatter = io.StringIO()
    try:
        with contextlib.redirect_stdout(chatter):  # pyulog prints its warnings
            ulog = ULog(_BoundedReader(data), list(_ULOG_TOPICS))
    except _ReadBudgetSpent:
        raise FlightLogError("not a readable ULog: corrupt (its message headers lead the "
                             "reader back over the same bytes without end)",
                             file=name) from None
    except Exception as exc:  # pyulog raises many kinds on a bad file
        raise FlightLogError(f"not a readable ULog: {_one_line(exc)}", file=name) from None
    try:
        converted = ulog_to_rows(ulog, name)
    except FlightLogError:
        raise
    except (KeyError, ValueError, TypeError, IndexError, OverflowError) as exc:
        # topics present but not as PX4 logs them (a hostile or damaged definition)
        raise FlightLogError(f"not a usable ULog: {_one_line(exc)}", file=name) from None
    notes = list(converted.notes)
    cut = ulog_cut_at(data)
    if cut is not None:
        notes.insert(0, f"{name}: ULog truncated (last message cut short at byte {cut}), "
                        "ignored")
    elif ulog.file_corruption or chatter.getvalue().strip():
        notes.insert(0, f"{name}: ULog is corrupt; used what was readable")
    info = {k: str(v) for k, v in ulog.msg_info_dict.items()}
    return ULogRead(rows=converted.rows, notes=notes,
                    metadata={"ulog_info": info, "setpoint_topic": converted.setpoint_topic})
