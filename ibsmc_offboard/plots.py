"""Paper-style figures (Figures 4-7 of the paper), from plain arrays, written as PNG.

Uses matplotlib's object API with the Agg canvas (no pyplot, no global backend state),
so it works headless and from any thread. Every function takes arrays, writes one file
and returns its path as a string; the flight report reuses them with its own labels.
"""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path

import numpy as np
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


def plot_attitude(t: ArrayLike, eta_d: ArrayLike, eta: ArrayLike, path: str | Path,
                  title: str = "Euler angles and their error (Figure 6)") -> str:
    """Per angle (deg): reference and actual (left), error wrapped to +-180 (right)."""
    tt = np.asarray(t, dtype=float)
    ed = np.degrees(np.asarray(eta_d, dtype=float))
    ee = np.degrees(np.asarray(eta, dtype=float))
    err = (ed - ee + 180.0) % 360.0 - 180.0
    fig = Figure(figsize=(11, 8))
    grid = fig.subplots(3, 2, sharex=True)
    for i, name in enumerate(AXES_RPY):
        a, b = grid[i][0], grid[i][1]
        a.plot(tt, ed[:, i], "k--", lw=1.0, label="reference")
        a.plot(tt, ee[:, i], "b-", lw=0.8, label="IB-SMC")
        a.set_ylabel(f"{name} (deg)")
        a.grid(True, alpha=0.3)
        b.plot(tt, err[:, i], "r-", lw=0.8)
        b.set_ylabel(f"error {name} (deg)")
        b.grid(True, alpha=0.3)
    grid[0][0].legend(loc="best")
    grid[2][0].set_xlabel("time (s)")
    grid[2][1].set_xlabel("time (s)")
    fig.suptitle(title)
    fig.tight_layout()
    return _save(fig, path)


def plot_thrust_torques(t: ArrayLike, thrust: ArrayLike, torques: ArrayLike,
                        path: str | Path, thrust_applied: ArrayLike | None = None,
                        torques_applied: ArrayLike | None = None,
                        title: str = "Thrust and torques (Figure 7)",
                        thrust_label: str = "T (N)") -> str:
    """Collective thrust and the three body torques, commanded (and applied if given)."""
    tt = np.asarray(t, dtype=float)
    th = np.asarray(thrust, dtype=float)
    tq = np.asarray(torques, dtype=float)
    fig = Figure(figsize=(10, 9))
    grid = fig.subplots(4, 1, sharex=True)
    grid[0].plot(tt, th, "b-", lw=0.8, label="commanded")
    if thrust_applied is not None:
        grid[0].plot(tt, np.asarray(thrust_applied, dtype=float), "g-", lw=0.8,
                     label="applied")
    grid[0].set_ylabel(thrust_label)
    grid[0].legend(loc="best")
    names = ("M_phi (N m)", "M_theta (N m)", "M_psi (N m)")
    tqa = None if torques_applied is None else np.asarray(torques_applied, dtype=float)
    for i in range(3):
        ax = grid[i + 1]
        ax.plot(tt, tq[:, i], "b-", lw=0.6)
        if tqa is not None:
            ax.plot(tt, tqa[:, i], "g-", lw=0.6)
        ax.set_ylabel(names[i])
        # Corner impulses can be many orders above the rest: scale to the bulk, say so.
        lo, hi = np.percentile(tq[:, i], [1, 99]) if len(tq) else (0.0, 0.0)
        span = max(hi - lo, 1e-6)
        ax.set_ylim(lo - 0.2 * span, hi + 0.2 * span)
    for ax in grid:
        ax.grid(True, alpha=0.3)
    grid[3].set_xlabel("time (s)")
    fig.suptitle(title + " (torque axes clipped to the 1-99 % range)")
    fig.tight_layout()
    return _save(fig, path)
