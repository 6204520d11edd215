"""Identify the attitude loop a position controller drives, from what the vehicle reports.

Pure functions of recorded samples (no clock, socket or file). Two sources, as
``ibsmc-fly --gains auto`` uses them:

* **PX4's parameters**, read at start: the attitude P (``MC_ROLL_P``, ``MC_PITCH_P``) is
  the gain of PX4's attitude controller (``AttitudeControl::update``,
  src/modules/mc_att_control/AttitudeControl/AttitudeControl.cpp: ``rate_setpoint =
  eq.emult(_proportional_gain)``); the rate PID (``MC_ROLLRATE_P/I/D/K``, ideal form ``K (P
  + I/s + D s)``, ``MulticopterRateControl::parameters_updated``) sets the rate loop's
  bandwidth together with the airframe's torque per unit command, which no parameter
  gives: the bandwidth is fitted.
* **A short hover with a small excitation**: the tilt PX4 reports it is flying
  (``ATTITUDE_TARGET``, the setpoint PX4's attitude controller tracks) against the tilt it
  measures (``ATTITUDE_QUATERNION``, the same estimate as ``ATTITUDE``). The model
  (:class:`~ibsmc_offboard.control.gain_design.InnerLoop`) is the attitude P around a rate
  loop of first order at ``rate_bw_rad_s``, the airframe's motor lag and a pure delay; the
  bandwidth and the delay are fitted by least squares on a grid, roll and pitch together,
  each the deviation from its mean over the window.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike

from .control.gain_design import InnerLoop

__all__ = ["AttitudeFit", "excitation", "fit_attitude_loop", "loop_from_params"]

#: The PX4 parameters the identification reads (mc_att_control_params.c,
#: mc_rate_control_params.c).
PARAMS = ("MC_ROLL_P", "MC_PITCH_P", "MC_ROLLRATE_P", "MC_ROLLRATE_I", "MC_ROLLRATE_D",
          "MC_ROLLRATE_K", "MC_PITCHRATE_P", "MC_PITCHRATE_I", "MC_PITCHRATE_D",
          "MC_PITCHRATE_K")
#: PX4's defaults for them (the same files).
PARAM_DEFAULTS = {"MC_ROLL_P": 6.5, "MC_PITCH_P": 6.5, "MC_ROLLRATE_P": 0.15,
                  "MC_ROLLRATE_I": 0.2, "MC_ROLLRATE_D": 0.003, "MC_ROLLRATE_K": 1.0,
                  "MC_PITCHRATE_P": 0.15, "MC_PITCHRATE_I": 0.2, "MC_PITCHRATE_D": 0.003,
                  "MC_PITCHRATE_K": 1.0}

#: A rate-loop bandwidth assumed before the hover has measured one (rad/s): slow for a
#: PX4 multicopter (the mock's is about 76), so the take-off gains are soft.
PRIOR_RATE_BW_RAD_S = 20.0
#: The fit's grid: bandwidth (rad/s) and pure delay (s).
RATE_GRID = tuple(float(x) for x in np.geomspace(5.0, 300.0, 48))
DELAY_GRID = tuple(0.005 * i for i in range(13))
#: The fit is trusted when it explains this share of the tilt's variance.
MIN_FIT_R2 = 0.6
SIM_DT_S = 0.005


def loop_from_params(params: dict[str, float], motor_tau_s: float,
                     rate_bw_rad_s: float = PRIOR_RATE_BW_RAD_S) -> InnerLoop:
    """The inner loop from PX4's parameters alone: the slower of roll and pitch's attitude
    P, and an assumed rate-loop bandwidth (the prior, before the hover)."""
    kp = min(params.get("MC_ROLL_P", PARAM_DEFAULTS["MC_ROLL_P"]),
             params.get("MC_PITCH_P", PARAM_DEFAULTS["MC_PITCH_P"]))
    return InnerLoop(attitude_p=kp, rate_bw_rad_s=rate_bw_rad_s, motor_tau_s=motor_tau_s,
                     attitude_delay_s=0.0, source="parameters, rate loop assumed")


def excitation(t_s: float, amplitude_rad: float, step_s: float) -> tuple[float, float]:
    """(roll, pitch) offsets at ``t_s`` into the window: a doublet on roll (+, -) then
    one on pitch, each step ``step_s`` long; zero outside the 4 steps."""
    k = int(t_s // step_s) if t_s >= 0 else -1
    if 0 <= k < 2:
        return (amplitude_rad if k == 0 else -amplitude_rad), 0.0
    if 2 <= k < 4:
        return 0.0, (amplitude_rad if k == 2 else -amplitude_rad)
    return 0.0, 0.0


@dataclass(frozen=True)
class AttitudeFit:
    """The fitted attitude loop and how well it explains the record."""

    loop: InnerLoop
    r2: float                 # share of the tilt variance explained (roll and pitch)
    rms_rad: float            # residual RMS
    samples: int
    span_s: float
    excitation_rad: float     # RMS of the target's deviation

    @property
    def trusted(self) -> bool:
        return self.r2 >= MIN_FIT_R2 and self.samples >= 50

    def format(self) -> str:
        lp = self.loop
        return (f"attitude loop identified: rate loop {lp.rate_bw_rad_s:.0f} rad/s, delay "
                f"{lp.attitude_delay_s * 1e3:.0f} ms (attitude P {lp.attitude_p:g}, motor "
                f"lag {lp.motor_tau_s * 1e3:.0f} ms); fit R^2 {self.r2:.2f}, residual "
                f"{math.degrees(self.rms_rad):.2f} deg RMS over {self.samples} samples, "
                f"{self.span_s:.1f} s, excitation {math.degrees(self.excitation_rad):.1f} deg")


def _zoh(t_src: np.ndarray, x_src: np.ndarray, t: np.ndarray) -> np.ndarray:
    idx = np.searchsorted(t_src, t, side="right") - 1
    return x_src[np.clip(idx, 0, t_src.size - 1)]


def fit_attitude_loop(t_target_s: ArrayLike, target_rad: ArrayLike,
                      t_att_s: ArrayLike, att_rad: ArrayLike, *,
                      attitude_p: float, motor_tau_s: float,
                      rate_grid: Sequence[float] = RATE_GRID,
                      delay_grid: Sequence[float] = DELAY_GRID) -> AttitudeFit:
    """Fit the rate-loop bandwidth and delay to a record (vehicle times in s, angles in
    rad, rows ``(roll, pitch)``). The target is held between its samples (zero-order
    hold), the model simulated on a 5 ms grid for every (bandwidth, delay) pair at once
    and compared with the measured tilt at its own sample times."""
    tt = np.asarray(t_target_s, dtype=float)
    rr = np.asarray(target_rad, dtype=float).reshape(-1, 2)
    ta = np.asarray(t_att_s, dtype=float)
    yy = np.asarray(att_rad, dtype=float).reshape(-1, 2)
    if tt.size < 10 or ta.size < 10:
        raise ValueError(f"too few samples to identify ({tt.size} targets, {ta.size} "
                         "attitudes)")
    t0, t1 = max(tt[0], ta[0]), min(tt[-1], ta[-1])
    if not t1 - t0 > 0.5:
        raise ValueError(f"the record spans {max(0.0, t1 - t0):.2f} s (needs > 0.5 s)")
    keep = (ta >= t0) & (ta <= t1)
    ta, yy = ta[keep], yy[keep]
    grid = np.arange(t0, t1, SIM_DT_S)
    r = _zoh(tt, rr, grid) - rr[(tt >= t0) & (tt <= t1)].mean(axis=0)
    y = yy - yy.mean(axis=0)
    wr = np.repeat(np.asarray(rate_grid, dtype=float), len(delay_grid))
    dly = np.tile(np.asarray(delay_grid, dtype=float), len(rate_grid))
    shift = np.round(dly / SIM_DT_S).astype(int)
    n, m = grid.size, wr.size
    # the delayed inputs of every candidate, (n, m, 2): row k is r[k - shift]
    rows = np.clip(np.arange(n)[:, None] - shift[None, :], 0, n - 1)
    u = r[rows]
    a_rate = (1.0 - np.exp(-wr * SIM_DT_S))[:, None]
    a_mot = 1.0 - math.exp(-SIM_DT_S / motor_tau_s) if motor_tau_s > 0 else 1.0
    ang = np.zeros((m, 2))
    rate = np.zeros((m, 2))
    out = np.zeros((m, 2))
    traj = np.empty((n, m, 2))
    kp = attitude_p
    for k in range(n):
        rate += a_rate * (kp * (u[k] - ang) - rate)
        ang += rate * SIM_DT_S
        out += a_mot * (ang - out)
        traj[k] = out
    # the model at the measured samples' times (nearest grid step at or before)
    at = np.clip(np.searchsorted(grid, ta, side="right") - 1, 0, n - 1)
    model = traj[at]                                     # (samples, m, 2)
    model = model - model.mean(axis=0, keepdims=True)
    sse = ((model - y[:, None, :]) ** 2).sum(axis=(0, 2))
    best = int(np.argmin(sse))
    sst = float((y**2).sum())
    r2 = 1.0 - float(sse[best]) / sst if sst > 0 else 0.0
    bw = float(wr[best])
    # a time constant under half the sample spacing is not resolved by the samples: a
    # faster fit (a host stall bunching the samples gives one) is taken at that bound
    cap = 2.0 * (ta.size - 1) / float(ta[-1] - ta[0])
    source = "identified in the hover"
    if bw > cap:
        bw, source = cap, f"identified in the hover, capped at {cap:.0f} rad/s (unresolved)"
    loop = InnerLoop(attitude_p=attitude_p, rate_bw_rad_s=bw,
                     motor_tau_s=motor_tau_s, attitude_delay_s=float(dly[best]),
                     source=source)
    return AttitudeFit(loop, r2, math.sqrt(float(sse[best]) / (2 * ta.size)), int(ta.size),
                       float(t1 - t0), float(np.sqrt((r**2).mean())))
