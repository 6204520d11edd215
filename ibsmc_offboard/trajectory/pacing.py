"""Time-scaling of a reference: slow down along the path when the vehicle cannot keep up.

A reference flown at a time scale ``sigma`` (in ``[sigma_min, 1]``) is sampled at a path
time ``tau`` that advances as ``d tau / dt = sigma``; its velocity is then ``sigma v(tau)``
and its acceleration ``sigma^2 a(tau)`` (the ``d sigma / dt`` term is left out: sigma
changes slowly, at most ``down_per_s`` per second). The vehicle stays on the planned path
and only falls behind in time, instead of falling behind along it until a tracking-error
failsafe.

``sigma`` falls while the controller's command is saturated (its thrust or tilt limit hit,
:class:`~ibsmc_offboard.control.allocation.AttitudeThrust`), and while the position error
is above ``error_slow_m`` it is brought down to ``error_slow_m / error``; otherwise it
returns to 1 at ``up_per_s``. Neither PX4 nor the paper slows its reference: PX4's
position controller lets the vehicle fall behind (its velocity-integral anti-windup,
``PositionControl::_velocityControl``), and the paper's reference is a fixed function of
time. The rates are the project's choice: the slow-down in about a second, the return
over about four.

A command held at its *thrust* limit for much of the recent flight says the vehicle has
less thrust than it was planned with (a weak motor, a payload: lost effectiveness): when
the thrust-limited share of the last ``duty_tau_s`` (an exponential average) passes
``duty_limit``, the pacer caps sigma at ``degraded_sigma`` for the rest of the flight
(:attr:`degraded` says why, once): at half speed the path's accelerations are a quarter,
and a corner no longer asks for thrust the rotors do not have. A command at its *tilt*
limit slows the path while it lasts but does not count: the tilt limit is a parameter
(``MPC_TILTMAX_AIR``, ``MPC_TILTMAX_LND`` near the ground), not the rotors, and a wind
the takeoff cannot lean into holds it there on a vehicle whose rotors are whole
(campaign session 8: 22 of 92 pairs' IB-SMC flew the whole stadium at half speed after
a takeoff held at ``MPC_TILTMAX_LND`` in a 3-5 m/s wind, motors at up to 99 %).

Pure: the caller passes the vehicle time; nothing here reads a clock.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace
from typing import Any

import numpy as np

__all__ = ["ReferencePacer", "scaled_sample"]


def scaled_sample(s: Any, sigma: float) -> Any:
    """A reference sample flown at time scale ``sigma``: velocity (and yaw rate) times
    sigma, acceleration times sigma^2; the position and yaw are the path's."""
    if sigma == 1.0:
        return s
    out = replace(s, v=np.asarray(s.v, dtype=float) * sigma,
                  a=np.asarray(s.a, dtype=float) * (sigma * sigma))
    if hasattr(s, "yaw_rate"):
        out = replace(out, yaw_rate=float(s.yaw_rate) * sigma)
    return out


@dataclass
class ReferencePacer:
    """The path time and its rate (see the module docstring); start with :meth:`start`."""

    sigma_min: float = 0.3
    error_slow_m: float = 1.0
    down_per_s: float = 0.8
    up_per_s: float = 0.25
    sigma: float = 1.0
    tau: float = 0.0
    t_last: float = math.nan
    slowest: float = 1.0             # the smallest sigma of the flight
    slowed_s: float = 0.0            # vehicle time flown with sigma < 1
    duty_tau_s: float = 5.0
    duty_limit: float = 0.3
    degraded_sigma: float = 0.5
    duty: float = 0.0                # the saturated share of the last duty_tau_s
    cap: float = 1.0                 # sigma's ceiling (degraded_sigma once degraded)
    degraded: str = ""               # why the path was slowed for good ("": it was not)
    duty_fired: bool = False         # the saturation duty has slowed it for good

    def __post_init__(self) -> None:
        if not 0.0 < self.sigma_min <= 1.0:
            raise ValueError("sigma_min must be within (0, 1]")
        if not (self.error_slow_m > 0 and self.down_per_s > 0 and self.up_per_s > 0):
            raise ValueError("error_slow_m, down_per_s and up_per_s must be > 0")

    def start(self, t0: float) -> None:
        """The path starts (tau 0, full speed) at vehicle time ``t0``."""
        self.t_last, self.tau, self.sigma = t0, 0.0, 1.0

    def at(self, t: float) -> float:
        """The path time at vehicle time ``t`` (advanced at the current rate; before the
        start, or for an earlier ``t``, it does not move)."""
        if math.isnan(self.t_last):
            self.start(t)
        dt = t - self.t_last
        if dt > 0:
            self.tau += self.sigma * dt
            self.t_last = t
            if self.sigma < 1.0:
                self.slowed_s += dt
        return self.tau

    def degrade(self, reason: str, cap: float) -> None:
        """Fly the rest of the path at most at ``cap`` (lost effectiveness: the duty's
        rule here, or the hover-thrust estimate's, :mod:`ibsmc_offboard.effectiveness`);
        the reasons add up in :attr:`degraded`."""
        self.cap = min(self.cap, max(self.sigma_min, cap))
        self.degraded = f"{self.degraded}; {reason}" if self.degraded else reason

    def feed(self, dt: float, *, saturated: bool, error_m: float,
             may_slow: bool = True, thrust_limited: bool | None = None) -> float:
        """What the last command said (its saturation, the position error in m) over
        ``dt`` s; returns the new sigma. ``thrust_limited``: the saturation was the
        thrust's (None: ``saturated`` says it); only that counts toward lost
        effectiveness. ``may_slow`` False: neither the saturation nor the error slows the
        path now (the thrust limit still counts toward lost effectiveness)."""
        short = saturated if thrust_limited is None else thrust_limited
        k = min(1.0, dt / self.duty_tau_s) if dt > 0 else 0.0
        self.duty += k * ((1.0 if short else 0.0) - self.duty)
        if self.duty > self.duty_limit and not self.duty_fired:
            self.duty_fired = True
            self.degrade(f"thrust-limited {self.duty:.0%} of the last {self.duty_tau_s:g} s: "
                         f"less thrust than planned (a weak motor or a payload?); "
                         f"the path flown at {self.degraded_sigma:g} of its speed",
                         self.degraded_sigma)
        target = self.cap
        if may_slow and math.isfinite(error_m) and error_m > self.error_slow_m:
            target = min(target, max(self.sigma_min, self.error_slow_m / error_m))
        if may_slow and saturated:
            target = self.sigma_min
        if target < self.sigma:
            self.sigma = max(target, self.sigma - self.down_per_s * dt)
        else:
            self.sigma = min(target, self.sigma + self.up_per_s * dt)
        self.slowest = min(self.slowest, self.sigma)
        return self.sigma
