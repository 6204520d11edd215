"""Lost effectiveness, the last step: land where the vehicle is when even the slowed path
cannot be held (issue 22, point 3).

The first step is the pacer's (:mod:`ibsmc_offboard.trajectory.pacing`): a command at
its thrust limit for much of the recent flight says the rotors give less than planned, and the
rest of the path is flown at half speed. When the vehicle still falls behind that slowed
path, by more than :data:`LAND_ERROR_M` for :data:`LAND_DWELL_S` of vehicle time, no
speed will do: a Hold (PX4's position control where the vehicle is, the 5 m rule's
action) would keep a vehicle with too little thrust in the air, drifting. Instead the
flight ends in a controlled landing where it is (OFFBOARD kept, a vertical descent, then
the disarm), with the reason said.

Only a vehicle that is not coming back lands: behind by more than :data:`LAND_ERROR_M`
for :data:`LAND_DWELL_S` *and* not closing in on the path at :data:`CLOSING_M_S` (its
error's fall over the last :data:`CLOSING_WINDOW_S`). A vehicle pushed off by a gust or
held by a tilt limit and now returning is not one whose rotors have given out (campaign
draw 53, a flyable draw: a takeoff held to ``MPC_TILTMAX_LND`` in a 4.2 m/s wind, 4.3 m
off and closing at 1.7 m/s when the landing was decided). 0.25 m/s: from the 5 m Hold back under
3 m within 8 s.

A second sign comes from the hover-thrust estimate (:class:`HoverThrustWatch`): the thrust
the vehicle needs to hover, as the IB-SMC's estimator measures it in flight
(:class:`~ibsmc_offboard.flightcontrol.HoverThrustEstimator`, PX4's MPC_USE_HTE does the
same for its own controller), against the most the rotors give (``MPC_THR_MAX``). When
the path's peak acceleration at full speed no longer fits in that headroom with a margin,
the path is flown as fast as it fits (``sigma^2`` scales the path's acceleration). A
payload shows in it whole; a weak motor only by its share of the lost thrust (one rotor at
``e`` raises the collective hover thrust by ``4 / (3 + e)``, while that rotor reaches its
limit first), which the saturation duty (:mod:`ibsmc_offboard.trajectory.pacing`) sees.

The paper does not do this. PX4 comes closest with its motor-failure detection, which
works from ESC telemetry (``FD_ACT_EN``, answered by the ``COM_ACT_FAIL_ACT`` failsafe:
warning, Hold, Land, Return or Terminate). It does not infer lost thrust from the
position loop. The thresholds are the project's choice: 3 m lies between the pacer's
1 m, where it begins to slow down, and the 5 m Hold; 2 s is longer than a gust.

Pure: the caller passes the vehicle time.
"""

from __future__ import annotations

import math
from collections import deque
from dataclasses import dataclass, field

__all__ = ["CLOSING_M_S", "CLOSING_WINDOW_S", "HTE_MARGIN", "LAND_DWELL_S", "LAND_ERROR_M",
           "EffectivenessWatch", "HoverThrustWatch"]

LAND_ERROR_M = 3.0
LAND_DWELL_S = 2.0
CLOSING_M_S = 0.25
#: the closing speed is the error's fall over this long (s): longer than a control
#: period's noise, short against the dwell
CLOSING_WINDOW_S = 0.5
#: the share of MPC_THR_MAX kept in reserve for control (the campaign's marginal class
#: uses the same 10 % headroom, bench/campaign_classes.py)
HTE_MARGIN = 0.1


@dataclass
class EffectivenessWatch:
    """``check`` once per control update; a reason (once) when it is time to land."""

    land_error_m: float = LAND_ERROR_M
    dwell_s: float = LAND_DWELL_S
    closing_m_s: float = CLOSING_M_S
    window_s: float = CLOSING_WINDOW_S
    behind_since: float = math.nan
    #: (vehicle time, error) over the last ``window_s``: the closing speed's samples
    recent: deque[tuple[float, float]] = field(default_factory=deque)
    fired: bool = False

    def closing(self) -> float:
        """How fast the error fell over the last ``window_s`` (m/s; 0 with one sample)."""
        (t0, e0), (t1, e1) = self.recent[0], self.recent[-1]
        return (e0 - e1) / (t1 - t0) if t1 > t0 else 0.0

    def check(self, t: float, error_m: float, degraded: str) -> str | None:
        """``degraded``: the pacer's reason for flying slower ("": it does not). The
        landing's reason, once, or None."""
        rec = self.recent
        rec.append((t, error_m))
        while rec and rec[0][0] < t - self.window_s:
            rec.popleft()
        if self.fired or not degraded or not error_m > self.land_error_m:
            self.behind_since = math.nan
            return None
        if math.isnan(self.behind_since):
            self.behind_since = t
        if t - self.behind_since < self.dwell_s:
            return None
        if self.closing() >= self.closing_m_s:
            return None            # coming back: not lost (yet)
        self.fired = True
        return (f"lost effectiveness: {error_m:.1f} m behind the path even at reduced "
                f"speed for {self.dwell_s:g} s ({degraded}): landing where it is")


@dataclass
class HoverThrustWatch:
    """The hover-thrust estimate against the rotors' most (module docstring).

    ``planned_hover``: MPC_THR_HOVER as read; ``thrust_max``: MPC_THR_MAX; ``peak_accel``:
    the path's peak acceleration at full speed (m/s^2). :meth:`check` returns, once, the
    time scale the path fits at and the reason, when the estimate leaves less than
    :data:`HTE_MARGIN` of the headroom the full-speed path needs (its peak acceleration
    taken straight up, the worst case: ``(g + a) / g`` times the hover thrust)."""

    planned_hover: float
    thrust_max: float
    peak_accel: float
    g: float = 9.81
    margin: float = HTE_MARGIN
    sigma_min: float = 0.3
    fired: bool = False

    def need(self, sigma: float) -> float:
        """The thrust (normalised, per unit hover thrust) the path at ``sigma`` asks."""
        return (self.g + sigma * sigma * self.peak_accel) / self.g

    def check(self, hover_estimate: float, updates: int) -> tuple[float, str] | None:
        """``updates``: the estimator's steady samples so far (none: it has not measured
        anything yet, and the planned value says nothing new)."""
        if self.fired or updates <= 0 or not hover_estimate > 0:
            return None
        headroom = (1.0 - self.margin) * self.thrust_max / hover_estimate
        if headroom >= self.need(1.0):
            return None
        self.fired = True
        a = self.peak_accel
        fit = math.sqrt(max(0.0, (headroom - 1.0) * self.g / a)) if a > 0 else 1.0
        sigma = min(1.0, max(self.sigma_min, fit))
        return sigma, (f"hover thrust estimated {hover_estimate:.2f} (MPC_THR_HOVER "
                       f"{self.planned_hover:.2f}): MPC_THR_MAX {self.thrust_max:.2f} leaves "
                       f"{headroom:.2f}x hover with a {self.margin:.0%} margin, the path's "
                       f"{a:.1f} m/s^2 asks {self.need(1.0):.2f}x; the path flown at "
                       f"{sigma:.2f} of its speed")
