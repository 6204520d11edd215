"""The figures, one implementation for both callers, written headless (matplotlib's object
API with the Agg canvas: no pyplot, no global backend state, safe from any thread).

Every figure is drawn from :class:`Trace` values (one run each: its time, desired and flown
positions or angles, how it is drawn) or, for stacked time series, :class:`Panel` values:

* the flight report overlays one to three flights read from logs
  (:func:`figure_track_3d` ... :func:`figure_position_response`, keyed by :data:`FIGURES`);
* ``ibsmc-replicate`` draws one simulated run from its arrays, the paper's Figures 4-7
  (:func:`plot_track_3d` ... :func:`plot_thrust_torques`, each writing one PNG and
  returning its path).
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
from matplotlib.axes import Axes
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure
from numpy.typing import ArrayLike

from ..flightlog import TRACK_PHASE
from .load import LoadedFlight

FloatArray = np.ndarray

FIGURES: tuple[tuple[str, str], ...] = (
    ("fig4_track_3d", "Figure 4: 3-D track, desired and flown"),
    ("fig5_position_error", "Figure 5: position and tracking error per axis"),
    ("fig6_attitude", "Figure 6: attitude and its setpoint"),
    ("fig7_thrust", "Figure 7: collective thrust setpoint"),
    ("fig11_position_response", "Figure 11: position response (north, east, height)"),
    ("path_vs_plan", "Path against the plan: top view, the mission's waypoints marked"),
    ("error_3d", "3-D tracking error (desired minus estimate) over time"),
)

AXES_XYZ = ("x", "y", "z")
AXES_RPY = ("roll", "pitch", "yaw")

_COLORS = ("#1f5fbf", "#d9730d", "#2a8f3c")
_DESIRED = "#222222"
DPI = 110


# --------------------------------------------------------------------------- the engine


@dataclass(frozen=True)
class Trace:
    """One run on a figure: N samples of a desired and a flown 3-vector (positions in the
    axes plotted, or Euler angles in rad) and how they are drawn."""

    t: FloatArray
    desired: FloatArray                 # N x 3
    flown: FloatArray                   # N x 3
    error: FloatArray                   # N x 3: desired - flown, in the frame it is shown
    color: str
    desired_label: str = "desired"
    flown_label: str = "flown"
    error_label: str = ""               # "": no legend entry
    desired_style: Mapping[str, Any] = field(default_factory=dict)
    flown_lw: float = 1.2
    error_color: str = ""               # "": the trace's colour
    spans: Sequence[tuple[float, float]] = ()   # shaded: the tracking phase
    reference: FloatArray | None = None  # N x 3, a second desired (what a law tracked)


@dataclass(frozen=True)
class Line:
    t: FloatArray
    y: FloatArray
    style: Mapping[str, Any]            # matplotlib keywords, label included


@dataclass(frozen=True)
class Panel:
    """One axis of a stack of time series."""

    ylabel: str
    lines: Sequence[Line]
    scale_unit: str | None = None       # set: scaled to the data's 1-99 % range


def new_figure(width: float, height: float) -> Figure:
    fig = Figure(figsize=(width, height), dpi=DPI, layout="constrained")
    FigureCanvasAgg(fig)
    return fig


def save(fig: Figure, path: str | Path) -> str:
    out = Path(path)
    out.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(str(out), dpi=DPI)
    return str(out)


Shading = Sequence[tuple[str, Sequence[tuple[float, float]]]]   # (colour, time spans)


def _shading(traces: Sequence[Trace]) -> Shading:
    return [(tr.color, tr.spans) for tr in traces]


def _shade(ax: Axes, shading: Shading) -> None:
    for color, spans in shading:
        for a, b in spans:
            ax.axvspan(a, b, color=color, alpha=0.07, lw=0)


def _legend(ax: Axes, **kw: Any) -> None:
    """A legend if anything on ``ax`` is labelled (matplotlib warns otherwise)."""
    if any(not str(h.get_label()).startswith("_") for h in ax.get_lines()):
        ax.legend(**kw)


def gap_at_wraps(t: ArrayLike, angle_rad: ArrayLike, jump_rad: float = math.pi / 2
                 ) -> tuple[np.ndarray, np.ndarray]:
    """``t`` and one angle with a NaN inserted wherever it jumps by more than ``jump_rad``
    between samples (a wrap at +-pi, or roll and yaw flipping as pitch passes +-90 deg),
    so a line plot breaks there instead of drawing a vertical stroke."""
    tt = np.asarray(t, dtype=float)
    yy = np.asarray(angle_rad, dtype=float)
    cut = np.flatnonzero(np.abs(np.diff(yy)) > jump_rad) + 1
    return (np.insert(tt, cut, np.nan), np.insert(yy, cut, np.nan))


def _wrap_pi(x: np.ndarray) -> np.ndarray:
    out: np.ndarray = (x + np.pi) % (2.0 * np.pi) - np.pi
    return out


def _bulk_limits(ax: Axes, tt: np.ndarray, series: Sequence[np.ndarray], unit: str) -> None:
    """Scale ``ax`` to the 1-99 % range of all ``series``; name the peak left off-scale."""
    both = np.concatenate([s[np.isfinite(s)] for s in series])
    if both.size == 0:
        return
    lo, hi = np.percentile(both, [1, 99])
    span = max(hi - lo, 1e-6)
    lo, hi = lo - 0.2 * span, hi + 0.2 * span
    ax.set_ylim(lo, hi)
    peak_s = max(series, key=lambda s: float(np.nanmax(np.abs(s))))
    k = int(np.nanargmax(np.abs(peak_s)))
    if not lo <= peak_s[k] <= hi:
        ax.text(0.99, 0.95, f"off scale: peak {peak_s[k]:.4g} {unit} at t = {tt[k]:.3f} s",
                transform=ax.transAxes, ha="right", va="top", fontsize="small",
                bbox={"facecolor": "white", "alpha": 0.8, "lw": 0})


def track_3d_figure(traces: Sequence[Trace], axis_labels: Sequence[str], title: str,
                    velocity: ArrayLike | None = None, n_arrows: int = 30) -> Figure:
    """Desired and flown tracks in 3-D, a dot at each start; sparse velocity arrows along
    the first trace when ``velocity`` is given."""
    import mpl_toolkits.mplot3d  # noqa: F401  (registers the 3d projection)

    fig = new_figure(7.0, 5.8)
    ax: Any = fig.add_subplot(projection="3d")
    for tr in traces:
        d, f = tr.desired, tr.flown
        ax.plot(d[:, 0], d[:, 1], d[:, 2], label=tr.desired_label, **tr.desired_style)
        ax.plot(f[:, 0], f[:, 1], f[:, 2], color=tr.color, lw=tr.flown_lw,
                label=tr.flown_label)
        ok = np.isfinite(f[:, 0]) & np.isfinite(f[:, 1])
        if ok.any():
            i0 = int(np.argmax(ok))
            ax.scatter([f[i0, 0]], [f[i0, 1]], [f[i0, 2]], color=tr.color, marker="o", s=18)
    if velocity is not None and traces and len(traces[0].flown) > 1:
        pp, vv = traces[0].flown, np.asarray(velocity, dtype=float)
        idx = np.linspace(0, len(pp) - 1, max(2, n_arrows)).astype(int)
        ax.quiver(pp[idx, 0], pp[idx, 1], pp[idx, 2], vv[idx, 0], vv[idx, 1], vv[idx, 2],
                  length=0.3, color="r", lw=0.6, label="velocity")
    ax.set_xlabel(axis_labels[0])
    ax.set_ylabel(axis_labels[1])
    ax.set_zlabel(axis_labels[2])
    ax.set_title(title)
    ax.legend(loc="upper left", fontsize=8)
    return fig


def position_figure(traces: Sequence[Trace], names: Sequence[str], xlabel: str,
                    title: str = "", error_names: Sequence[str] | None = None,
                    with_error: bool = True) -> Figure:
    """Per axis: desired and flown position (left) and, ``with_error``, the error desired -
    flown (right); the tracking phase shaded."""
    fig = new_figure(11.0, 7.5) if with_error else new_figure(10.0, 7.0)
    axes = fig.subplots(3, 2 if with_error else 1, sharex=True, squeeze=False)
    for tr in traces:
        for i in range(3):
            axes[i, 0].plot(tr.t, tr.desired[:, i], label=tr.desired_label,
                            **tr.desired_style)
            axes[i, 0].plot(tr.t, tr.flown[:, i], color=tr.color, lw=tr.flown_lw,
                            label=tr.flown_label)
            if with_error:
                axes[i, 1].plot(tr.t, tr.error[:, i], color=tr.error_color or tr.color,
                                lw=1.0, label=tr.error_label or "_")
    errs = names if error_names is None else error_names
    for i in range(3):
        axes[i, 0].set_ylabel(f"{names[i]} (m)")
        if with_error:
            axes[i, 1].set_ylabel(f"error {errs[i]} (m)")
        for ax in axes[i]:
            _shade(ax, _shading(traces))
            ax.grid(True, alpha=0.3)
    for ax in axes[0]:
        _legend(ax, fontsize=7, loc="best")
    shaded = "; shaded: tracking phase" if any(tr.spans for tr in traces) else ""
    if with_error:
        axes[0, 0].set_title("position")
        axes[0, 1].set_title("error (desired - flown)" + shaded)
    else:
        axes[0, 0].set_title("position response" + shaded)
    for ax in axes[-1]:
        ax.set_xlabel(xlabel)
    if title:
        fig.suptitle(title)
    return fig


def attitude_figure(traces: Sequence[Trace], xlabel: str, title: str) -> Figure:
    """Per angle: commanded and actual (left), the error commanded - actual wrapped to
    +-pi (right); rad on the left axis, degrees on the right. Lines break where an angle
    wraps. A trace's ``reference``, if given, is drawn too (what the attitude law tracked)."""
    fig = new_figure(11.0, 8.0)
    grid = fig.subplots(3, 2, sharex=True)
    for tr in traces:
        err = _wrap_pi(tr.desired - tr.flown)
        for i in range(3):
            a, b = grid[i][0], grid[i][1]
            a.plot(*gap_at_wraps(tr.t, tr.desired[:, i]), label=tr.desired_label,
                   **tr.desired_style)
            if tr.reference is not None:
                a.plot(*gap_at_wraps(tr.t, tr.reference[:, i]), "-", color="0.55", lw=1.0,
                       label="tracked (command filter)")
            a.plot(*gap_at_wraps(tr.t, tr.flown[:, i]), color=tr.color, lw=tr.flown_lw,
                   label=tr.flown_label)
            b.plot(*gap_at_wraps(tr.t, err[:, i]), color=tr.error_color or tr.color, lw=0.8,
                   label=tr.error_label or "_")
    for i, name in enumerate(AXES_RPY):
        a, b = grid[i][0], grid[i][1]
        a.set_ylabel(f"{name} (rad)")
        b.set_ylabel(f"error {name} (rad)")
        for ax in (a, b):
            _shade(ax, _shading(traces))
            ax.grid(True, alpha=0.3)
            ax.secondary_yaxis("right", functions=(np.degrees, np.radians)).set_ylabel("deg")
    _legend(grid[0][0], loc="best", fontsize="small")
    _legend(grid[0][1], loc="best", fontsize="small")
    grid[2][0].set_xlabel(xlabel)
    grid[2][1].set_xlabel(xlabel)
    fig.suptitle(title + " (lines broken where an angle wraps)")
    return fig


def panels_figure(panels: Sequence[Panel], xlabel: str, title: str,
                  shading: Shading = (), height: float | None = None) -> Figure:
    """A stack of time-series axes sharing time, ``shading`` drawn on each."""
    fig = new_figure(10.0, height if height is not None else 1.0 + 2.2 * len(panels))
    axes = fig.subplots(len(panels), 1, sharex=True, squeeze=False)[:, 0]
    for ax, panel in zip(axes, panels, strict=True):
        for line in panel.lines:
            ax.plot(line.t, line.y, **line.style)
        ax.set_ylabel(panel.ylabel)
        ax.grid(True, alpha=0.3)
        _shade(ax, shading)
        if panel.scale_unit is not None and panel.lines and len(panel.lines[0].t):
            _bulk_limits(ax, panel.lines[0].t, [ln.y for ln in panel.lines],
                         panel.scale_unit)
    _legend(axes[0], loc="upper left", fontsize="small")
    axes[-1].set_xlabel(xlabel)
    fig.suptitle(title)
    return fig


# ------------------------------------------------- the paper's figures, from one run's arrays


def _run_trace(t: ArrayLike | None, desired: ArrayLike, flown: ArrayLike,
               **kw: Any) -> Trace:
    """One simulated run as the paper draws it: desired black dashed, flown blue, error red."""
    d = np.asarray(desired, dtype=float)
    f = np.asarray(flown, dtype=float)
    style: dict[str, Any] = {
        "t": np.zeros(len(f)) if t is None else np.asarray(t, dtype=float),
        "desired": d, "flown": f, "error": d - f, "color": "b", "flown_label": "IB-SMC",
        "desired_style": {"color": "k", "ls": "--", "lw": 1.2}, "flown_lw": 1.0,
        "error_color": "r"}
    style.update(kw)
    return Trace(**style)


def plot_track_3d(p_d: ArrayLike, p: ArrayLike, path: str | Path, v: ArrayLike | None = None,
                  title: str = "3-D trajectory tracking (Figure 4)",
                  labels: Sequence[str] = ("x (m)", "y (m)", "z (m)"),
                  n_arrows: int = 30) -> str:
    """Desired and flown track in 3-D, with sparse velocity arrows when ``v`` is given."""
    trace = _run_trace(None, p_d, p)
    return save(track_3d_figure([trace], labels, title, velocity=v, n_arrows=n_arrows), path)


def plot_position_error(t: ArrayLike, p_d: ArrayLike, p: ArrayLike, path: str | Path,
                        axes: Sequence[str] = AXES_XYZ,
                        title: str = "Position and position error (Figure 5)") -> str:
    """Per axis: desired and actual position (left), error desired - actual (right)."""
    fig = position_figure([_run_trace(t, p_d, p)], axes, "time (s)", title=title)
    return save(fig, path)


def plot_attitude(t: ArrayLike, eta_d: ArrayLike, eta: ArrayLike, path: str | Path,
                  title: str = "Euler angles and their error (Figure 6)",
                  eta_ref: ArrayLike | None = None) -> str:
    """Per angle: commanded and actual, the error commanded - actual wrapped to +-pi.
    ``eta_ref``, if given, is a second reference (what the attitude law tracked)."""
    ref = None if eta_ref is None else np.asarray(eta_ref, dtype=float)
    trace = _run_trace(t, eta_d, eta, desired_label="commanded", reference=ref,
                       desired_style={"color": "k", "ls": "--", "lw": 1.0}, flown_lw=0.8)
    return save(attitude_figure([trace], "time (s)", title), path)


def plot_thrust_torques(t: ArrayLike, thrust: ArrayLike, torques: ArrayLike,
                        path: str | Path, thrust_applied: ArrayLike | None = None,
                        torques_applied: ArrayLike | None = None,
                        title: str = "Thrust and torques (Figure 7)",
                        thrust_label: str = "T (N)") -> str:
    """Collective thrust (a) and the three body torques (b-d), commanded (a wide pale line)
    and, if given, applied (a thin line on top, so both show where they coincide). Each axis is
    scaled to the 1-99 % range of its data and names any peak left off the scale."""
    tt = np.asarray(t, dtype=float)
    th = np.asarray(thrust, dtype=float)
    tq = np.asarray(torques, dtype=float)
    tha = None if thrust_applied is None else np.asarray(thrust_applied, dtype=float)
    tqa = None if torques_applied is None else np.asarray(torques_applied, dtype=float)
    series = [(th, tha, thrust_label, "N")]
    series += [(tq[:, i], None if tqa is None else tqa[:, i], name, "N m")
               for i, name in enumerate(("M_phi (N m)", "M_theta (N m)", "M_psi (N m)"))]
    panels = []
    for cmd, app, label, unit in series:
        lines = [Line(tt, cmd, {"color": "tab:blue", "lw": 2.6, "alpha": 0.45,
                                "label": "commanded"})]
        if app is not None:
            same = bool(np.array_equal(app, cmd))
            lines.append(Line(tt, app, {"color": "tab:red", "lw": 0.7,
                                        "label": "applied (= commanded)" if same
                                        else "applied"}))
        panels.append(Panel(label, lines, scale_unit=unit))
    fig = panels_figure(panels, "time (s)",
                        title + " (axes scaled to the 1-99 % range of the data)", height=9.0)
    return save(fig, path)


# --------------------------------------------------- the report's figures, from flights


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


def _desired_style(k: int) -> dict[str, Any]:
    return {"color": _DESIRED if k == 0 else _COLORS[k], "ls": "--", "lw": 1.0}


#: (estimate column, desired column, sign, label) per plotted axis: height is up
POSITION_AXES = (("north_m", "north_d_m", 1.0, "north"),
                 ("east_m", "east_d_m", 1.0, "east"),
                 ("down_m", "down_d_m", -1.0, "height"))
_ATTITUDE_COLUMNS = (("roll_rad", "roll_sp_rad"), ("pitch_rad", "pitch_sp_rad"),
                     ("yaw_rad", "yaw_sp_rad"))


def _flight_trace(k: int, f: LoadedFlight, columns: Sequence[tuple[str, str, float]],
                  **kw: Any) -> Trace:
    """Flight ``k`` of a report as a trace of (flown, desired, sign) columns; the error is
    desired - flown in the log's own frame (NED), not signed."""
    t = f.time_since_start()
    flown = np.column_stack([f.column(c) for c, _d, _s in columns])
    desired = np.column_stack([f.column(d) for _c, d, _s in columns])
    sign = np.array([s for _c, _d, s in columns])
    style: dict[str, Any] = {
        "t": t, "desired": sign * desired, "flown": sign * flown, "error": desired - flown,
        "color": _COLORS[k], "desired_label": f"desired ({f.label})",
        "flown_label": f"flown ({f.label})", "error_label": f.label,
        "desired_style": _desired_style(k), "spans": _track_spans(t, f.phases)}
    style.update(kw)
    return Trace(**style)


def _position_traces(flights: Sequence[LoadedFlight], **kw: Any) -> list[Trace]:
    cols = [(c, d, s) for c, d, s, _n in POSITION_AXES]
    return [_flight_trace(k, f, cols, **kw) for k, f in enumerate(flights)]


def figure_track_3d(flights: Sequence[LoadedFlight]) -> Figure:
    cols = [("east_m", "east_d_m", 1.0), ("north_m", "north_d_m", 1.0),
            ("down_m", "down_d_m", -1.0)]
    traces = [_flight_trace(k, f, cols, flown_lw=1.4) for k, f in enumerate(flights)]
    return track_3d_figure(traces, ("east (m)", "north (m)", "height (m)"), "3-D track")


def figure_position_error(flights: Sequence[LoadedFlight]) -> Figure:
    return position_figure(_position_traces(flights), [n for *_x, n in POSITION_AXES],
                           "time since takeoff (s)", error_names=("N", "E", "D"))


def figure_position_response(flights: Sequence[LoadedFlight]) -> Figure:
    return position_figure(_position_traces(flights, flown_lw=1.3),
                           [n for *_x, n in POSITION_AXES], "time since takeoff (s)",
                           with_error=False)


def figure_attitude(flights: Sequence[LoadedFlight]) -> Figure:
    cols = [(c, s, 1.0) for c, s in _ATTITUDE_COLUMNS]
    traces = [_flight_trace(k, f, cols, desired_label=f"setpoint ({f.label})",
                            flown_label=f"attitude ({f.label})",
                            desired_style={"color": _COLORS[k], "ls": "--", "lw": 1.0,
                                           "alpha": 0.8})
              for k, f in enumerate(flights)]
    return attitude_figure(traces, "time since takeoff (s)",
                           "attitude (solid) and setpoint (dashed)")


def figure_thrust(flights: Sequence[LoadedFlight]) -> Figure:
    have_n = any(np.isfinite(f.column("thrust_sp_n")).any() for f in flights)
    norm: list[Line] = []
    newton: list[Line] = []
    for k, f in enumerate(flights):
        t = f.time_since_start()
        norm.append(Line(t, f.column("thrust_sp_norm"),
                         {"color": _COLORS[k], "lw": 1.1, "label": f"setpoint ({f.label})"}))
        hover = f.column("hover_thrust_norm")
        if np.isfinite(hover).any():
            norm.append(Line(t, hover, {"color": _COLORS[k], "ls": ":", "lw": 1.0,
                                        "label": f"hover thrust ({f.label})"}))
        if have_n:
            newton.append(Line(t, f.column("thrust_sp_n"),
                               {"color": _COLORS[k], "lw": 1.1, "label": f.label}))
    panels = [Panel("thrust (normalised 0..1)", norm)]
    if have_n:
        panels.append(Panel("thrust (N)", newton))
    shading = [(_COLORS[k], _track_spans(f.time_since_start(), f.phases))
               for k, f in enumerate(flights)]
    return panels_figure(panels, "time since takeoff (s)", "collective thrust setpoint",
                         shading=shading, height=6.0 if have_n else 3.8)


def figure_path_vs_plan(flights: Sequence[LoadedFlight]) -> Figure:
    """Top view (east right, north up): the plan's waypoints (the flight log's
    ``waypoints_ned``), the desired path and each flown path."""
    fig = new_figure(7.0, 6.0)
    ax = fig.add_subplot(1, 1, 1)
    for k, f in enumerate(flights):
        ax.plot(f.column("east_d_m"), f.column("north_d_m"), **_desired_style(k),
                label=f"desired ({f.label})")
        ax.plot(f.column("east_m"), f.column("north_m"), color=_COLORS[k], lw=1.2,
                label=f"flown ({f.label})")
        wps = f.metadata.get("waypoints_ned") or []
        for w in wps if isinstance(wps, list) else []:
            try:
                e, n, name = float(w["east_m"]), float(w["north_m"]), str(w["name"])
            except (KeyError, TypeError, ValueError):
                continue
            ax.plot([e], [n], "o", color=_COLORS[k], mfc="none", ms=9)
            ax.annotate(name, (e, n), textcoords="offset points", xytext=(6, 6),
                        fontsize=8, color=_COLORS[k])
    ax.set_xlabel("east (m)")
    ax.set_ylabel("north (m)")
    ax.set_aspect("equal", adjustable="datalim")
    ax.grid(True, alpha=0.3)
    ax.set_title("path against the plan (waypoints circled)")
    _legend(ax, fontsize=8)
    return fig


def figure_error_3d(flights: Sequence[LoadedFlight]) -> Figure:
    lines = []
    for k, f in enumerate(flights):
        err = np.sqrt(sum((f.column(d) - f.column(c)) ** 2
                          for c, d, _s, _n in POSITION_AXES))
        lines.append(Line(f.time_since_start(), err, {"color": _COLORS[k], "lw": 1.0,
                                                      "label": f.label}))
    shading = [(_COLORS[k], _track_spans(f.time_since_start(), f.phases))
               for k, f in enumerate(flights)]
    return panels_figure([Panel("3-D error (m)", lines)], "time since takeoff (s)",
                         "tracking error, tracking phase shaded", shading=shading,
                         height=3.4)


FIGURE_FUNCS = {
    "path_vs_plan": figure_path_vs_plan,
    "error_3d": figure_error_3d,
    "fig4_track_3d": figure_track_3d,
    "fig5_position_error": figure_position_error,
    "fig6_attitude": figure_attitude,
    "fig7_thrust": figure_thrust,
    "fig11_position_response": figure_position_response,
}
