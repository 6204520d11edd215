"""PX4's multicopter land detector, as far as the mock models it.

``landed`` (what EXTENDED_SYS_STATE reports, what Commander's COM_DISARM_LAND
auto-disarm waits for) is ground contact held for ``LNDMC_TRIG_TIME``. Ground contact is
the plant's (the world says the vehicle rests on the ground: the mock has no estimate-only
rule for it) *and* PX4's low-throttle condition, from
``MulticopterLandDetector::_get_ground_contact_state`` (src/modules/land_detector/
MulticopterLandDetector.cpp): ``_has_low_throttle``, the thrust at most ``MPC_THR_MIN`` +
30 % of the range up to ``MPC_THR_HOVER`` (60 % with a valid hover-thrust estimate; the
mock has none). A vehicle held on the ground at high thrust (fallen, or too heavy to
climb) is therefore not landed and not auto-disarmed, as in PX4.

Not modelled: PX4's vertical/horizontal movement checks, and the maybe-landed stage
(``_get_maybe_landed_state``: the thrust at most ``MPC_THR_MIN`` + 10 % of the range in the
climb-rate modes, ``MPC_MANTHR_MIN`` + 0.01 otherwise, no rotation), each held for a
third of ``LNDMC_TRIG_TIME`` (``_set_hysteresis_factor``).
"""

from __future__ import annotations

from collections.abc import Callable

#: LNDMC_TRIG_TIME (land_detector_params.c), s
LNDMC_TRIG_TIME_S = 1.0
#: MulticopterLandDetector.cpp, _get_ground_contact_state: "low thrust: 30% of throttle
#: range between min and hover" (0.6 with a valid hover-thrust estimate)
LNDMC_LOW_THR_PCT = 0.3


class LandDetector:
    """``landed`` and ``ground_contact`` from the plant's contact and the thrust set."""

    def __init__(self) -> None:
        self.landed = True
        self.ground_contact = True
        self._since: float | None = 0.0

    def reset(self, t: float, on_ground: bool) -> None:
        """A boot: landed, the contact (if any) counted from ``t``."""
        self.landed = True
        self.ground_contact = on_ground
        self._since = t if on_ground else None

    @staticmethod
    def low_throttle(thrust_sp: float, param: Callable[[str], float]) -> bool:
        """PX4's ``_has_low_throttle`` (no hover-thrust estimate)."""
        thr_min = param("MPC_THR_MIN")
        return thrust_sp <= thr_min + (param("MPC_THR_HOVER") - thr_min) * LNDMC_LOW_THR_PCT

    def update(self, t: float, *, on_ground: bool, armed: bool, thrust_sp: float,
               param: Callable[[str], float]) -> bool:
        """One land-detector tick at vehicle time ``t``; returns ``landed``."""
        if on_ground and self.low_throttle(thrust_sp, param):
            if self._since is None:
                self._since = t
        else:
            self._since = None
        self.ground_contact = on_ground
        if not armed:
            self.landed = True
        else:
            self.landed = self._since is not None \
                and (t - self._since >= LNDMC_TRIG_TIME_S or self.landed)
        return self.landed
