"""The differentiator for the attitude reference's derivatives eta_d_dot, eta_d_ddot
(docs/math.md §5).

The paper does not say how it obtains them; the project uses, and states:

    backward differences at the control rate, each optionally through a first-order
    low-pass with time constant tau (tau = 0: plain differences, the default)

    rate_raw[k] = wrap(eta_d[k] - eta_d[k-1]) / dt      (angle differences wrapped to
                                                          (-pi, pi], so yaw crossing +-pi
                                                          gives the short way round)
    rate[k]     = rate[k-1] + beta (rate_raw[k] - rate[k-1]),  beta = dt / (tau + dt)
    acc_raw[k]  = (rate[k] - rate[k-1]) / dt
    acc[k]      = acc[k-1] + beta (acc_raw[k] - acc[k-1])

The first sample has no history: its rate and acceleration are zero; the second sample's
acceleration is zero too (one rate is not enough for a difference). The filter is the
backward-Euler discretisation of ``tau y' + y = u``. Plain differences are exact for
polynomials of degree 1 (rate) and 2 (rate up to dt/2 of lag; acceleration exact):
tested in tests/unit/test_control.py.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from ..frames import wrap_pi

FloatArray = NDArray[np.float64]
Vec3 = tuple[float, float, float]

_ZERO: Vec3 = (0.0, 0.0, 0.0)


@dataclass(frozen=True)
class DiffState:
    """History of the differentiator: samples seen (saturates at 2), last angle, rate, acc."""

    count: int = 0
    prev: Vec3 = _ZERO
    rate: Vec3 = _ZERO
    acc: Vec3 = _ZERO


def differentiate(state: DiffState, eta_d: Sequence[float] | FloatArray, dt: float,
                  tau_s: float = 0.0) -> tuple[Vec3, Vec3, DiffState]:
    """One sample: returns (eta_d_dot rad/s, eta_d_ddot rad/s^2, next state); pure.

    ``dt`` (s) is the time since the previous sample (> 0); ``tau_s`` >= 0 the filter's
    time constant.
    """
    if not dt > 0:
        raise ValueError("dt must be > 0")
    if not tau_s >= 0:
        raise ValueError("tau_s must be >= 0")
    e = eta_d.tolist() if isinstance(eta_d, np.ndarray) else [float(x) for x in eta_d]
    cur: Vec3 = (e[0], e[1], e[2])
    if state.count == 0:
        return _ZERO, _ZERO, DiffState(1, cur, _ZERO, _ZERO)
    beta = dt / (tau_s + dt)
    r0, r1, r2 = state.rate
    p0, p1, p2 = state.prev
    rate: Vec3 = (r0 + beta * (wrap_pi(cur[0] - p0) / dt - r0),
                  r1 + beta * (wrap_pi(cur[1] - p1) / dt - r1),
                  r2 + beta * (wrap_pi(cur[2] - p2) / dt - r2))
    if state.count == 1:
        return rate, _ZERO, DiffState(2, cur, rate, _ZERO)
    a0, a1, a2 = state.acc
    acc: Vec3 = (a0 + beta * ((rate[0] - r0) / dt - a0),
                 a1 + beta * ((rate[1] - r1) / dt - a1),
                 a2 + beta * ((rate[2] - r2) / dt - a2))
    return rate, acc, DiffState(2, cur, rate, acc)


# --- Command filter -------------------------------------------------------------------
#
# The other way to obtain the derivatives: a second-order command filter, as in command
# filtered backstepping (docs/replication.md gives the source and the choice of wn),
# critically damped,
#
#     y'' = wn^2 (u - y) - 2 wn y'          (zeta = 1: the output never overshoots u)
#
# driven by the commanded angles u = eta_d. Its output y, y' and y'' replace eta_d,
# eta_d_dot and eta_d_ddot together, so the three are consistent (y' is the derivative of
# y), and none is a difference of a noisy sample. Discretised exactly for u held over
# the step (zero-order hold); the transition matrix of the critically damped pair is
#
#     Phi(h) = exp(-wn h) [[1 + wn h,  h], [-wn^2 h,  1 - wn h]]    on (y - u, y').
#
# At each sample the outputs are the state (y_k, y'_k) and y''_k = (y'_{k+1} - y'_k) / dt,
# the filter's mean acceleration over the step ahead with u_k held (exact, not a
# difference of noisy samples; a ramp gives 0, where the instantaneous value just after
# each stair would be biased by wn^2 slope dt / 2); then the state advances one step.
# The first sample starts the filter at rest on u_0.
# Angle differences u - y are wrapped to (-pi, pi] (yaw crossing +-pi goes the short way).


@dataclass(frozen=True)
class CommandFilterState:
    """The filter's output angle y (rad) and rate y' (rad/s) per axis; ``started`` False
    until the first sample."""

    started: bool = False
    y: Vec3 = _ZERO
    y_dot: Vec3 = _ZERO


def command_filter(state: CommandFilterState, eta_d: Sequence[float] | FloatArray,
                   dt: float, wn_rad_s: float) -> tuple[Vec3, Vec3, Vec3,
                                                         CommandFilterState]:
    """One sample: (eta_ref rad, eta_ref_dot rad/s, eta_ref_ddot rad/s^2, next state); pure.

    ``dt`` (s) > 0 the sample period, ``wn_rad_s`` > 0 the natural frequency.
    """
    if not dt > 0:
        raise ValueError("dt must be > 0")
    if not wn_rad_s > 0:
        raise ValueError("wn_rad_s must be > 0")
    e = eta_d.tolist() if isinstance(eta_d, np.ndarray) else [float(x) for x in eta_d]
    if not state.started:
        state = CommandFilterState(True, (e[0], e[1], e[2]), _ZERO)
    wn = wn_rad_s
    wh = wn * dt
    decay = math.exp(-wh)
    p11, p12, p21, p22 = decay * (1.0 + wh), decay * dt, -decay * wn * wn * dt, decay * (1.0 - wh)
    y_out: list[float] = []
    yd_out: list[float] = []
    ydd_out: list[float] = []
    y_next: list[float] = []
    yd_next: list[float] = []
    for u, y, yd in zip(e, state.y, state.y_dot, strict=True):
        d = wrap_pi(y - u)              # y - u, the short way round
        yd1 = p21 * d + p22 * yd
        y_out.append(y)
        yd_out.append(yd)
        ydd_out.append((yd1 - yd) / dt)
        y_next.append(wrap_pi(u + p11 * d + p12 * yd))
        yd_next.append(yd1)
    return ((y_out[0], y_out[1], y_out[2]), (yd_out[0], yd_out[1], yd_out[2]),
            (ydd_out[0], ydd_out[1], ydd_out[2]),
            CommandFilterState(True, (y_next[0], y_next[1], y_next[2]),
                               (yd_next[0], yd_next[1], yd_next[2])))
