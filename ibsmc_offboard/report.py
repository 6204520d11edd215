"""Flight reports: the paper's figures and the summary metrics of one or two flights.

Reads a flight log CSV (``ibsmc-fly``'s, docs/contracts.md) or a PX4 ULog (``.ulg``)
and writes, headless (matplotlib's Agg canvas, no pyplot state):

* ``fig4_track_3d.png``: the 3-D track, desired and flown (paper Figure 4);
* ``fig5_position_error.png``: position and error per axis (Figure 5);
* ``fig6_attitude.png``: attitude and its setpoint (Figure 6);
* ``fig7_thrust.png``: the thrust setpoint (Figure 7);
* ``fig11_position_response.png``: north, east and height against time, desired and
  flown (the experiment's Figure 11);
* ``metrics.json`` and ``report.html``: the metrics table (from
  :func:`ibsmc_offboard.flightlog.summarize`, the one implementation) and every figure,
  embedded, in one self-contained page.

Given two or three flights (IB-SMC, the ``--controller px4`` baseline and PX4's own
mission, ``--controller px4-mission``) every figure overlays them and the table puts
their metrics side by side. Times are seconds since
each flight's first in-flight row, so two flights of one mission line up.

A ULog is turned into flight-log rows (:func:`ulog_to_rows`): ``vehicle_local_position``
against ``trajectory_setpoint`` (else ``vehicle_local_position_setpoint``),
``vehicle_attitude`` against ``vehicle_attitude_setpoint``, ``vehicle_status`` for the
phase (armed and ``nav_state`` 14, OFFBOARD, is the tracking phase), so a real PX4 flight
is judged by the same code as a simulated one.

Bad input raises :class:`~ibsmc_offboard.flightlog.FlightLogError` (one line naming the
file and, where it helps, the line); a last line cut short by a crash is tolerated and
said in :attr:`Flight.notes`.
"""

from __future__ import annotations

import base64
import contextlib
import html
import io
import json
import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure

from . import __version__
from .fileio import MAX_FLIGHT_LOG_BYTES, MAX_ULOG_BYTES, read_bytes
from .flightlog import (
    COLUMNS,
    FLIGHT_PHASES,
    PHASES,
    TRACK_PHASE,
    FlightLog,
    FlightLogError,
    FlightSummary,
    parse_flight_log,
    summarize,
)
from .frames import quat_to_euler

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

CONTROLLER_LABELS = {"ibsmc": "IB-SMC", "px4": "PX4 P-PID", "px4-mission": "PX4 mission",
                     "ulog": "PX4 ULog"}

FIGURES: tuple[tuple[str, str], ...] = (
    ("fig4_track_3d", "Figure 4: 3-D track, desired and flown"),
    ("fig5_position_error", "Figure 5: position and tracking error per axis"),
    ("fig6_attitude", "Figure 6: attitude and its setpoint"),
    ("fig7_thrust", "Figure 7: collective thrust setpoint"),
    ("fig11_position_response", "Figure 11: position response (north, east, height)"),
)

_COLORS = ("#1f5fbf", "#d9730d", "#2a8f3c")
_DESIRED = "#222222"


# ----------------------------------------------------------------------------- loading


@dataclass
class Flight:
    """One flight read for the report: its rows (flight-log columns) and summary."""

    path: Path
    kind: str                      # "csv" or "ulog"
    label: str
    metadata: dict[str, Any]
    rows: list[dict[str, Any]]
    summary: FlightSummary
    notes: list[str] = field(default_factory=list)

    def column(self, name: str) -> FloatArray:
        return np.array([float(r[name]) for r in self.rows], dtype=float)

    @property
    def phases(self) -> list[str]:
        return [str(r["phase"]) for r in self.rows]

    def time_since_start(self) -> FloatArray:
        """Seconds since the first in-flight row (else the first row)."""
        t = self.column("time_s")
        in_flight = [i for i, p in enumerate(self.phases) if p in FLIGHT_PHASES]
        t0 = t[in_flight[0]] if in_flight else (t[0] if len(t) else 0.0)
        return np.asarray(t - t0, dtype=float)


def _is_ulog(path: Path, head: bytes) -> bool:
    return head.startswith(ULOG_MAGIC) or path.suffix.lower() == ".ulg"


def load_flight(path: str | Path) -> Flight:
    """Read a flight log CSV or a PX4 ULog; :class:`FlightLogError` if it is unusable."""
    p = Path(path)
    name = str(p)
    data = read_bytes(p, max_bytes=MAX_ULOG_BYTES, what="flight log or ULog",
                      error_type=FlightLogError)
    if not data:
        raise FlightLogError("empty file", file=name)
    if _is_ulog(p, data[:8]):
        return _load_ulog(p, data)
    if len(data) > MAX_FLIGHT_LOG_BYTES:
        raise FlightLogError(f"{len(data)} bytes, above the {MAX_FLIGHT_LOG_BYTES} cap for a "
                             "flight log CSV", file=name)
    return _load_csv(p, data)


def _load_csv(p: Path, data: bytes) -> Flight:
    name = str(p)
    try:
        text = data.decode("utf-8")
    except UnicodeDecodeError:
        raise FlightLogError("not a text file (and not a ULog)", file=name) from None
    log: FlightLog = parse_flight_log(text, name)
    notes: list[str] = []
    lines = text.splitlines()
    n_data_lines = sum(1 for line in lines[2:] if line.strip())
    if not log.rows:
        raise FlightLogError("no data rows", file=name, line=3)
    if not text.endswith("\n") and len(log.rows) < n_data_lines:
        fields = len(lines[-1].split(","))
        notes.append(f"{name}:{len(lines)}: last line cut short ({fields} of "
                     f"{len(COLUMNS)} fields), ignored")
    _check_phases(log.rows, name)
    summary = summarize(log.rows)
    label = CONTROLLER_LABELS.get(summary.controller, summary.controller or p.stem)
    return Flight(path=p, kind="csv", label=label, metadata=log.metadata, rows=log.rows,
                  summary=summary, notes=notes)


def _check_phases(rows: Sequence[Mapping[str, Any]], name: str) -> None:
    known = set(PHASES)
    for i, row in enumerate(rows):
        if row["phase"] not in known:
            raise FlightLogError(f"unknown phase {row['phase']!r} (expected one of "
                                 f"{', '.join(PHASES)})", file=name, line=i + 3)


# ------------------------------------------------------------------------------- ULog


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
                "vehicle_attitude_setpoint", "vehicle_status", "hover_thrust_estimate")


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
            "saturated": 0, "controller": "ulog",
        })
    for r in rows:  # plain floats, as parse_flight_log gives
        for k, v in r.items():
            if isinstance(v, np.floating):
                r[k] = float(v)
    return ULogRows(rows=rows, notes=notes, setpoint_topic=sp_name)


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


def _load_ulog(p: Path, data: bytes) -> Flight:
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
            ulog = ULog(io.BytesIO(data), list(_ULOG_TOPICS))
    except Exception as exc:  # pyulog raises many kinds on a bad file
        raise FlightLogError(f"not a readable ULog: {exc}", file=name) from None
    converted = ulog_to_rows(ulog, name)
    notes = list(converted.notes)
    cut = ulog_cut_at(data)
    if cut is not None:
        notes.insert(0, f"{name}: ULog truncated (last message cut short at byte {cut}), "
                        "ignored")
    elif ulog.file_corruption or chatter.getvalue().strip():
        notes.insert(0, f"{name}: ULog is corrupt; used what was readable")
    summary = summarize(converted.rows)
    info = {k: str(v) for k, v in ulog.msg_info_dict.items()}
    return Flight(path=p, kind="ulog", label=f"{p.name} (PX4 ULog)",
                  metadata={"ulog_info": info, "setpoint_topic": converted.setpoint_topic},
                  rows=converted.rows, summary=summary, notes=notes)


# ----------------------------------------------------------------------------- figures


def _new_figure(width: float, height: float) -> Figure:
    fig = Figure(figsize=(width, height), dpi=110, layout="constrained")
    FigureCanvasAgg(fig)
    return fig


def _track_spans(t: FloatArray, phases: Sequence[str]) -> list[tuple[float, float]]:
    spans: list[tuple[float, float]] = []
    start: float | None = None
    for ti, ph in zip(t, phases, strict=True):
        if ph == TRACK_PHASE and start is None:
            start = float(ti)
        elif ph != TRACK_PHASE and start is not None:
            spans.append((start, float(ti)))
            start = None
    if start is not None and len(t):
        spans.append((start, float(t[-1])))
    return spans


def _shade_tracking(ax: Any, flights: Sequence[Flight]) -> None:
    for k, f in enumerate(flights):
        for a, b in _track_spans(f.time_since_start(), f.phases):
            ax.axvspan(a, b, color=_COLORS[k], alpha=0.07, lw=0)


def _desired_style(k: int) -> dict[str, Any]:
    return {"color": _DESIRED if k == 0 else _COLORS[k], "ls": "--", "lw": 1.0}


def figure_track_3d(flights: Sequence[Flight]) -> Figure:
    fig = _new_figure(7.0, 5.6)
    ax = fig.add_subplot(projection="3d")
    for k, f in enumerate(flights):
        n, e, h = f.column("north_m"), f.column("east_m"), -f.column("down_m")
        nd, ed, hd = f.column("north_d_m"), f.column("east_d_m"), -f.column("down_d_m")
        ax.plot(ed, nd, hd, label=f"desired ({f.label})", **_desired_style(k))
        ax.plot(e, n, h, color=_COLORS[k], lw=1.4, label=f"flown ({f.label})")
        ok = np.isfinite(n) & np.isfinite(e)
        if ok.any():
            i0 = int(np.argmax(ok))
            ax.scatter([e[i0]], [n[i0]], [h[i0]], color=_COLORS[k], marker="o", s=18)
    ax.set_xlabel("east (m)")
    ax.set_ylabel("north (m)")
    ax.set_zlabel("height (m)")
    ax.set_title("3-D track")
    ax.legend(loc="upper left", fontsize=8)
    return fig


#: (estimate column, desired column, sign, label) per plotted axis: height is up
POSITION_AXES = (("north_m", "north_d_m", 1.0, "north (m)"),
                 ("east_m", "east_d_m", 1.0, "east (m)"),
                 ("down_m", "down_d_m", -1.0, "height (m)"))

def figure_position_error(flights: Sequence[Flight]) -> Figure:
    fig = _new_figure(11.0, 7.5)
    axes = fig.subplots(3, 2, sharex=True)
    pos = POSITION_AXES
    err_labels = ("error N (m)", "error E (m)", "error D (m)")
    for k, f in enumerate(flights):
        t = f.time_since_start()
        for i, (col, dcol, sign, _label) in enumerate(pos):
            actual, desired = f.column(col), f.column(dcol)
            axes[i, 0].plot(t, sign * desired, **_desired_style(k),
                            label=f"desired ({f.label})")
            axes[i, 0].plot(t, sign * actual, color=_COLORS[k], lw=1.2,
                            label=f"flown ({f.label})")
            axes[i, 1].plot(t, desired - actual, color=_COLORS[k], lw=1.0, label=f.label)
    for i in range(3):
        axes[i, 0].set_ylabel(pos[i][3])
        axes[i, 1].set_ylabel(err_labels[i])
        for j in range(2):
            _shade_tracking(axes[i, j], flights)
            axes[i, j].grid(True, alpha=0.3)
    axes[0, 0].legend(fontsize=7, loc="best")
    axes[0, 1].legend(fontsize=7, loc="best")
    axes[0, 0].set_title("position")
    axes[0, 1].set_title("error (desired - flown); shaded: tracking phase")
    for j in range(2):
        axes[2, j].set_xlabel("time since takeoff (s)")
    return fig


def figure_attitude(flights: Sequence[Flight]) -> Figure:
    fig = _new_figure(10.0, 7.0)
    axes = fig.subplots(3, 1, sharex=True)
    names = (("roll_rad", "roll_sp_rad", "roll (deg)"), ("pitch_rad", "pitch_sp_rad",
             "pitch (deg)"), ("yaw_rad", "yaw_sp_rad", "yaw (deg)"))
    for k, f in enumerate(flights):
        t = f.time_since_start()
        for i, (col, scol, _label) in enumerate(names):
            axes[i].plot(t, np.degrees(f.column(scol)), color=_COLORS[k], ls="--", lw=1.0,
                         alpha=0.8, label=f"setpoint ({f.label})")
            axes[i].plot(t, np.degrees(f.column(col)), color=_COLORS[k], lw=1.2,
                         label=f"attitude ({f.label})")
    for i, (_c, _s, label) in enumerate(names):
        axes[i].set_ylabel(label)
        axes[i].grid(True, alpha=0.3)
        _shade_tracking(axes[i], flights)
    axes[0].legend(fontsize=7, loc="best")
    axes[0].set_title("attitude (solid) and setpoint (dashed)")
    axes[2].set_xlabel("time since takeoff (s)")
    return fig


def figure_thrust(flights: Sequence[Flight]) -> Figure:
    have_n = any(np.isfinite(f.column("thrust_sp_n")).any() for f in flights)
    fig = _new_figure(10.0, 6.0 if have_n else 3.8)
    axes = fig.subplots(2 if have_n else 1, 1, sharex=True, squeeze=False)[:, 0]
    for k, f in enumerate(flights):
        t = f.time_since_start()
        axes[0].plot(t, f.column("thrust_sp_norm"), color=_COLORS[k], lw=1.1,
                     label=f"setpoint ({f.label})")
        hover = f.column("hover_thrust_norm")
        if np.isfinite(hover).any():
            axes[0].plot(t, hover, color=_COLORS[k], ls=":", lw=1.0,
                         label=f"hover thrust ({f.label})")
        if have_n:
            axes[1].plot(t, f.column("thrust_sp_n"), color=_COLORS[k], lw=1.1,
                         label=f.label)
    axes[0].set_ylabel("thrust (normalised 0..1)")
    axes[0].set_title("collective thrust setpoint")
    axes[0].legend(fontsize=7, loc="best")
    if have_n:
        axes[1].set_ylabel("thrust (N)")
    for ax in axes:
        ax.grid(True, alpha=0.3)
        _shade_tracking(ax, flights)
    axes[-1].set_xlabel("time since takeoff (s)")
    return fig


def figure_position_response(flights: Sequence[Flight]) -> Figure:
    fig = _new_figure(10.0, 7.0)
    axes = fig.subplots(3, 1, sharex=True)
    pos = POSITION_AXES
    for k, f in enumerate(flights):
        t = f.time_since_start()
        for i, (col, dcol, sign, _label) in enumerate(pos):
            axes[i].plot(t, sign * f.column(dcol), **_desired_style(k),
                         label=f"desired ({f.label})")
            axes[i].plot(t, sign * f.column(col), color=_COLORS[k], lw=1.3,
                         label=f"flown ({f.label})")
    for i, (_c, _d, _s, label) in enumerate(pos):
        axes[i].set_ylabel(label)
        axes[i].grid(True, alpha=0.3)
        _shade_tracking(axes[i], flights)
    axes[0].legend(fontsize=7, loc="best")
    axes[0].set_title("position response")
    axes[2].set_xlabel("time since takeoff (s)")
    return fig


_FIGURE_FUNCS = {
    "fig4_track_3d": figure_track_3d,
    "fig5_position_error": figure_position_error,
    "fig6_attitude": figure_attitude,
    "fig7_thrust": figure_thrust,
    "fig11_position_response": figure_position_response,
}


# ----------------------------------------------------------------------------- metrics


_PHASE_ROWS = "rows per phase"


def _fmt(value: float, digits: int = 3) -> str:
    return "n/a" if not math.isfinite(value) else f"{value:.{digits}f}"


def metrics_table(flights: Sequence[Flight]) -> list[tuple[str, list[str]]]:
    """Rows of (metric, one cell per flight), in display order."""
    rows: list[tuple[str, list[str]]] = []
    for section, attr in (("tracking phase", "tracking"), ("overall (in flight)", "overall")):
        stats = [getattr(f.summary, attr) for f in flights]
        rows.append((f"{section}: samples", [str(s.samples) for s in stats]))
        for kind in ("rms", "max"):
            for axis, key in (("N", "n"), ("E", "e"), ("D", "d"), ("3-D", "3d")):
                rows.append((f"{section}: {kind.upper()} error {axis} (m)",
                             [_fmt(getattr(s, f"{kind}_{key}_m")) for s in stats]))
    s = [f.summary for f in flights]
    rows.append(("peak tilt (deg)", [_fmt(x.peak_tilt_deg, 1) for x in s]))
    rows.append(("thrust range (normalised)",
                 [f"{_fmt(x.thrust_min_norm)} .. {_fmt(x.thrust_max_norm)}" for x in s]))
    rows.append(("thrust range (N)",
                 [f"{_fmt(x.thrust_min_n, 2)} .. {_fmt(x.thrust_max_n, 2)}" for x in s]))
    rows.append(("saturated (% of in-flight rows)",
                 [_fmt(100 * x.saturated_fraction, 1) for x in s]))
    rows.append(("flight duration (s)", [_fmt(x.flight_duration_s, 1) for x in s]))
    rows.append(("log duration (s)", [_fmt(x.duration_s, 1) for x in s]))
    rows.append((_PHASE_ROWS, [", ".join(f"{k} {v}" for k, v in x.phases.items())
                               for x in s]))
    return rows


def format_metrics(flights: Sequence[Flight]) -> str:
    """The metrics table as plain text (what ``ibsmc-report`` prints)."""
    table = [(n, c) for n, c in metrics_table(flights) if n != _PHASE_ROWS]
    width = max(len(name) for name, _ in table)
    cols = [max([len(f.label)] + [len(cells[i]) for _, cells in table])
            for i, f in enumerate(flights)]
    lines = [" " * width + "  " + "  ".join(f.label.rjust(cols[i])
                                           for i, f in enumerate(flights))]
    for name, cells in table:
        lines.append(name.ljust(width) + "  " + "  ".join(c.rjust(cols[i])
                                                           for i, c in enumerate(cells)))
    for f in flights:   # too wide for a column
        lines.append(f"{_PHASE_ROWS} ({f.label}): "
                     + ", ".join(f"{k} {v}" for k, v in f.summary.phases.items()))
    return "\n".join(lines)


def _json_safe(value: Any) -> Any:
    if isinstance(value, float) and not math.isfinite(value):
        return None
    if isinstance(value, dict):
        return {k: _json_safe(v) for k, v in value.items()}
    if isinstance(value, list | tuple):
        return [_json_safe(v) for v in value]
    return value


# ----------------------------------------------------------------------------- output


@dataclass(frozen=True)
class ReportConfig:
    """What ``ibsmc-report`` was asked for."""

    paths: tuple[Path, ...]
    out_dir: Path
    labels: tuple[str, ...] = ()
    title: str = ""
    dpi: int = 110


@dataclass(frozen=True)
class ReportResult:
    flights: list[Flight]
    figures: dict[str, Path]
    html: Path
    metrics_json: Path
    notes: list[str]


def _page(cfg: ReportConfig, flights: Sequence[Flight], pngs: Mapping[str, bytes]) -> str:
    esc = html.escape
    title = cfg.title or "Flight report: " + " vs ".join(f.label for f in flights)
    head = "".join(f"<th>{esc(f.label)}</th>" for f in flights)
    body = "".join(
        f"<tr><td>{esc(name)}</td>" + "".join(f"<td>{esc(c)}</td>" for c in cells) + "</tr>"
        for name, cells in metrics_table(flights))
    sources = "".join(
        f"<li><b>{esc(f.label)}</b>: <code>{esc(str(f.path))}</code> ({esc(f.kind)}, "
        f"{len(f.rows)} rows"
        + (f", mission <code>{esc(str(f.metadata.get('mission')))}</code>"
           if f.metadata.get("mission") else "")
        + (f", desired position from <code>{esc(str(f.metadata['setpoint_topic']))}</code>"
           if f.metadata.get("setpoint_topic") else "")
        + ")</li>" for f in flights)
    notes = [n for f in flights for n in f.notes]
    notes_html = ("<h2>Notes</h2><ul>" + "".join(f"<li>{esc(n)}</li>" for n in notes)
                  + "</ul>") if notes else ""
    figs = "".join(
        f"<figure><img alt=\"{esc(caption)}\" src=\"data:image/png;base64,"
        f"{base64.b64encode(pngs[key]).decode('ascii')}\"><figcaption>{esc(caption)}"
        f"</figcaption></figure>" for key, caption in FIGURES)
    return f"""<!DOCTYPE html>
<html lang="en"><head><meta charset="utf-8"><title>{esc(title)}</title>
<style>
body {{ font-family: sans-serif; margin: 2em auto; max-width: 1200px; color: #222; }}
table {{ border-collapse: collapse; margin: 1em 0; }}
td, th {{ border: 1px solid #ccc; padding: 3px 10px; text-align: right; }}
td:first-child {{ text-align: left; }}
th {{ background: #eee; }}
figure {{ margin: 2em 0; }} img {{ max-width: 100%; }}
figcaption {{ font-style: italic; color: #555; }}
</style></head><body>
<h1>{esc(title)}</h1>
<p>Errors are desired minus estimated position (NED, m). The tracking phase is the
flight log's <code>track</code> phase (OFFBOARD in a ULog); "overall" is every
in-flight row (takeoff, track, hold, land). Generated by ibsmc-report {esc(__version__)}.</p>
<h2>Flights</h2><ul>{sources}</ul>
<h2>Metrics</h2>
<table><tr><th>metric</th>{head}</tr>{body}</table>
{notes_html}
<h2>Figures</h2>
{figs}
</body></html>
"""


def label_flights(flights: Sequence[Flight], labels: Sequence[str] = ()) -> None:
    """Apply user labels; make equal labels distinct (file name, else A/B/C)."""
    for i, label in enumerate(labels[:len(flights)]):
        flights[i].label = label
    for label in {f.label for f in flights}:
        same = [f for f in flights if f.label == label]
        if len(same) < 2:
            continue
        names = [f.path.name for f in same]
        if len(set(names)) == len(names):
            for f in same:
                f.label = f"{f.label} ({f.path.name})"
        else:
            for k, f in enumerate(same):
                f.label = f"{f.label} ({'ABC'[k]})"


def run(cfg: ReportConfig) -> ReportResult:
    """Read the flights, write the figures, ``metrics.json`` and ``report.html``."""
    if not 1 <= len(cfg.paths) <= 3:
        raise FlightLogError("give one flight, or two or three to compare")
    flights = [load_flight(p) for p in cfg.paths]
    label_flights(flights, cfg.labels)
    try:
        cfg.out_dir.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise FlightLogError(f"cannot create the output directory: {exc.strerror or exc}",
                             file=str(cfg.out_dir)) from None
    figures: dict[str, Path] = {}
    pngs: dict[str, bytes] = {}
    for key, _caption in FIGURES:
        fig = _FIGURE_FUNCS[key](flights)
        buf = io.BytesIO()
        fig.savefig(buf, format="png", dpi=cfg.dpi)
        pngs[key] = buf.getvalue()
        path = cfg.out_dir / f"{key}.png"
        path.write_bytes(pngs[key])
        figures[key] = path
    metrics_json = cfg.out_dir / "metrics.json"
    metrics_json.write_text(json.dumps(
        _json_safe({f.label: {"file": str(f.path), **f.summary.to_dict()} for f in flights}),
        indent=2, sort_keys=True) + "\n", encoding="utf-8")
    page = cfg.out_dir / "report.html"
    page.write_text(_page(cfg, flights, pngs), encoding="utf-8")
    notes = [n for f in flights for n in f.notes]
    return ReportResult(flights=flights, figures=figures, html=page,
                        metrics_json=metrics_json, notes=notes)
