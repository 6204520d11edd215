"""Paper-style figures (Figures 4-7 of the paper), from plain arrays, written as PNG.

Uses matplotlib's object API with the Agg canvas (no pyplot, no global backend state),
so it works headless and from any thread. Every function takes arrays, writes one file
and returns its path as a string; the flight report reuses them with its own labels.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from pathlib import Path

import numpy as np
from matplotlib.axes import Axes
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure
from numpy.typing import ArrayLike

AXES_XYZ = ("x", "y", "z")
AXES_RPY = ("roll", "pitch", "yaw")


def _save(fig: Figure, path: str | Path) -> str:
    FigureCanvasAgg(fig)
    out = Path(path)
    out.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(str(out), dpi=110)
    return str(out)


def plot_track_3d(p_d: ArrayLike, p: ArrayLike, path: str | Path, v: ArrayLike | None = None,
                  title: str = "3-D trajectory tracking (Figure 4)",
                  labels: Sequence[str] = ("x (m)", "y (m)", "z (m)"),
                  n_arrows: int = 30) -> str:
    """Desired and flown track in 3-D, with sparse velocity arrows when ``v`` is given."""
    import mpl_toolkits.mplot3d  # noqa: F401  (registers the 3d projection)

    pd = np.asarray(p_d, dtype=float)
    pp = np.asarray(p, dtype=float)
    fig = Figure(figsize=(7, 6))
    ax = fig.add_subplot(projection="3d")
    ax.plot(pd[:, 0], pd[:, 1], pd[:, 2], "k--", lw=1.2, label="desired")
    ax.plot(pp[:, 0], pp[:, 1], pp[:, 2], "b-", lw=1.0, label="IB-SMC")
    if v is not None and len(pp) > 1:
        vv = np.asarray(v, dtype=float)
        idx = np.linspace(0, len(pp) - 1, max(2, n_arrows)).astype(int)
        ax.quiver(pp[idx, 0], pp[idx, 1], pp[idx, 2], vv[idx, 0], vv[idx, 1], vv[idx, 2],
                  length=0.3, color="r", lw=0.6, label="velocity")
    ax.set_xlabel(labels[0])
    ax.set_ylabel(labels[1])
    ax.set_zlabel(labels[2])
    ax.set_title(title)
    ax.legend(loc="upper left")
    return _save(fig, path)


def plot_position_error(t: ArrayLike, p_d: ArrayLike, p: ArrayLike, path: str | Path,
                        axes: Sequence[str] = AXES_XYZ,
                        title: str = "Position and position error (Figure 5)") -> str:
    """Per axis: desired and actual position (left), error desired - actual (right)."""
    tt = np.asarray(t, dtype=float)
    pd = np.asarray(p_d, dtype=float)
    pp = np.asarray(p, dtype=float)
    fig = Figure(figsize=(11, 8))
    grid = fig.subplots(3, 2, sharex=True)
    for i, name in enumerate(axes):
        a, b = grid[i][0], grid[i][1]
        a.plot(tt, pd[:, i], "k--", lw=1.2, label="desired")
        a.plot(tt, pp[:, i], "b-", lw=1.0, label="IB-SMC")
        a.set_ylabel(f"{name} (m)")
        a.grid(True, alpha=0.3)
        b.plot(tt, pd[:, i] - pp[:, i], "r-", lw=1.0)
        b.set_ylabel(f"error {name} (m)")
        b.grid(True, alpha=0.3)
    grid[0][0].legend(loc="best")
    grid[2][0].set_xlabel("time (s)")
    grid[2][1].set_xlabel("time (s)")
    fig.suptitle(title)
    fig.tight_layout()
    return _save(fig, path)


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


def plot_attitude(t: ArrayLike, eta_d: ArrayLike, eta: ArrayLike, path: str | Path,
                  title: str = "Euler angles and their error (Figure 6)",
                  eta_ref: ArrayLike | None = None) -> str:
    """Per angle: commanded and actual (a, c, e), error commanded - actual wrapped to
    +-pi (b, d, f); rad on the left axis, degrees on the right. Lines break where an angle
    wraps. ``eta_ref``, if given, is a second reference (what the attitude law tracked)."""
    tt = np.asarray(t, dtype=float)
    ed = np.asarray(eta_d, dtype=float)
    ee = np.asarray(eta, dtype=float)
    er = None if eta_ref is None else np.asarray(eta_ref, dtype=float)
    err = _wrap_pi(ed - ee)
    fig = Figure(figsize=(11, 8))
    grid = fig.subplots(3, 2, sharex=True)
    for i, name in enumerate(AXES_RPY):
        a, b = grid[i][0], grid[i][1]
        a.plot(*gap_at_wraps(tt, ed[:, i]), "k--", lw=1.0, label="commanded")
        if er is not None:
            a.plot(*gap_at_wraps(tt, er[:, i]), "-", color="0.55", lw=1.0,
                   label="tracked (command filter)")
        a.plot(*gap_at_wraps(tt, ee[:, i]), "b-", lw=0.8, label="IB-SMC")
        a.set_ylabel(f"{name} (rad)")
        b.plot(*gap_at_wraps(tt, err[:, i]), "r-", lw=0.8)
        b.set_ylabel(f"error {name} (rad)")
        for ax in (a, b):
            ax.grid(True, alpha=0.3)
            ax.secondary_yaxis("right", functions=(np.degrees, np.radians)).set_ylabel("deg")
    grid[0][0].legend(loc="best", fontsize="small")
    grid[2][0].set_xlabel("time (s)")
    grid[2][1].set_xlabel("time (s)")
    fig.suptitle(title + " (lines broken where an angle wraps)")
    fig.tight_layout()
    return _save(fig, path)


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
    fig = Figure(figsize=(10, 9))
    grid = fig.subplots(4, 1, sharex=True)
    panels = [(th, tha, thrust_label, "N")]
    panels += [(tq[:, i], None if tqa is None else tqa[:, i], name, "N m")
               for i, name in enumerate(("M_phi (N m)", "M_theta (N m)", "M_psi (N m)"))]
    for ax, (cmd, app, label, unit) in zip(grid, panels, strict=True):
        ax.plot(tt, cmd, "-", color="tab:blue", lw=2.6, alpha=0.45, label="commanded")
        series = [cmd]
        if app is not None:
            same = bool(np.array_equal(app, cmd))
            ax.plot(tt, app, "-", color="tab:red", lw=0.7,
                    label="applied (= commanded)" if same else "applied")
            series.append(app)
        ax.set_ylabel(label)
        ax.grid(True, alpha=0.3)
        if len(tt):
            _bulk_limits(ax, tt, series, unit)
    grid[0].legend(loc="upper left", fontsize="small")
    grid[3].set_xlabel("time (s)")
    fig.suptitle(title + " (axes scaled to the 1-99 % range of the data)")
    fig.tight_layout()
    return _save(fig, path)
