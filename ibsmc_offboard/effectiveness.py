"""Lost effectiveness, the last step: land where the vehicle is when even the slowed path
cannot be held (issue 22, point 3).

The first step is the pacer's (:mod:`ibsmc_offboard.trajectory.pacing`): a command
saturated for much of the recent flight says the rotors give less than planned, and the
rest of the path is flown at half speed. When the vehicle still falls behind that slowed
path, by more than :data:`LAND_ERROR_M` for :data:`LAND_DWELL_S` of vehicle time, no
speed will do: a Hold (PX4's position control where the vehicle is, the 5 m rule's
action) would keep a vehicle with too little thrust in the air, drifting. Instead the
flight ends in a controlled landing where it is (OFFBOARD kept, a vertical descent, then
the disarm), with the reason said.

The paper does not do this. PX4 comes closest with its motor-failure detection, which
works from ESC telemetry (``FD_ACT_EN``, answered by the ``COM_ACT_FAIL_ACT`` failsafe:
warning, Hold, Land, Return or Terminate). It does not infer lost thrust from the
position loop. The thresholds are the project's choice: 3 m lies between the pacer's
1 m, where it begins to slow down, and the 5 m Hold; 2 s is longer than a gust.

Pure: the caller passes the vehicle time.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

__all__ = ["LAND_DWELL_S", "LAND_ERROR_M", "EffectivenessWatch"]

LAND_ERROR_M = 3.0
LAND_DWELL_S = 2.0


@dataclass
class EffectivenessWatch:
    """``check`` once per control update; a reason (once) when it is time to land."""

    land_error_m: float = LAND_ERROR_M
    dwell_s: float = LAND_DWELL_S
    behind_since: float = math.nan
    fired: bool = False

    def check(self, t: float, error_m: float, degraded: str) -> str | None:
        """``degraded``: the pacer's reason for flying slower ("": it does not). The
        landing's reason, once, or None."""
        if self.fired or not degraded or not error_m > self.land_error_m:
            self.behind_since = math.nan
            return None
        if math.isnan(self.behind_since):
            self.behind_since = t
        if t - self.behind_since < self.dwell_s:
            return None
        self.fired = True
        return (f"lost effectiveness: {error_m:.1f} m behind the path even at reduced "
                f"speed for {self.dwell_s:g} s ({degraded}): landing where it is")
