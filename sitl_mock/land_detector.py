"""PX4's multicopter land detector, as far as the mock models it.

From ``src/modules/land_detector/MulticopterLandDetector.cpp`` (PX4 main) and
``LandDetector.cpp``: three stages, each a hysteresis that turns true only after its
condition held for ``LNDMC_TRIG_TIME / 3`` (``_set_hysteresis_factor(1)``: the mock has
no distance sensor) and false at once:

* ground contact (``_get_ground_contact_state``): the plant rests on the ground (the
  mock's stand-in for PX4's "no vertical or horizontal movement") *and* low throttle,
  the thrust at most ``MPC_THR_MIN`` + 30 % of the range up to ``MPC_THR_HOVER`` (60 %
  with a valid hover-thrust estimate; the mock has none);
* maybe landed (``_get_maybe_landed_state``): ground contact *and* minimal throttle, the
  thrust at most ``MPC_THR_MIN`` + 10 % of that range in the modes that control the
  climb rate (``flag_control_climb_rate_enabled``: position, altitude, AUTO, offboard
  position/velocity/acceleration setpoints), and ``MPC_MANTHR_MIN`` + 0.01 in the others
  (offboard attitude or rates, manual, stabilized, acro); *and* not rotating, the
  roll/pitch rate's norm at most ``LNDMC_ROT_MAX`` (2.5 times that once maybe landed);
* landed (``_get_landed_state``): maybe landed.

So a client flying attitude setpoints is called landed only at a thrust of 0.09 or less:
pressing at ``MPC_THR_MIN`` (0.12) onto the ground is not enough, in PX4 as here.
``landed`` is what EXTENDED_SYS_STATE reports and what Commander's ``COM_DISARM_LAND``
auto-disarm waits for. A vehicle held on the ground at high thrust (fallen, or too heavy
to climb) is not landed and not auto-disarmed.

Not modelled: the free-fall state, the ground-effect state, the 8 s minimal-thrust rule
without an altitude estimate.
"""

from __future__ import annotations

import math
from collections.abc import Callable

#: LNDMC_TRIG_TIME (land_detector_params.c), s
LNDMC_TRIG_TIME_S = 1.0
#: each stage's hysteresis: LNDMC_TRIG_TIME / 3 (MulticopterLandDetector::
#: _set_hysteresis_factor, factor 1)
STAGE_S = LNDMC_TRIG_TIME_S / 3.0
#: MulticopterLandDetector.cpp, _get_ground_contact_state: "low thrust: 30% of throttle
#: range between min and hover" (0.6 with a valid hover-thrust estimate)
LNDMC_LOW_THR_PCT = 0.3
#: _get_maybe_landed_state: "minimal throttle: initially 10% of throttle range between
#: min and hover" (the climb-rate modes)
MIN_THR_PCT = 0.1
#: MPC_MANTHR_MIN (mc_pos_control_params.c, 0.08): _get_maybe_landed_state's minimal
#: throttle outside the climb-rate modes is MPC_MANTHR_MIN + 0.01
MPC_MANTHR_MIN = 0.08
#: LNDMC_ROT_MAX (land_detector_params.c), deg/s: the roll/pitch rate norm allowed landed
LNDMC_ROT_MAX_DEG_S = 20.0


class _Hysteresis:
    """PX4's ``systemlib::Hysteresis`` turned true after ``delay_s`` of its condition,
    false at once (``set_hysteresis_time_from(false, ...)``)."""

    def __init__(self, delay_s: float, state: bool) -> None:
        self.delay_s = delay_s
        self.state = state
        self._since: float | None = None

    def set(self, t: float, value: bool) -> bool:
        if not value:
            self.state, self._since = False, None
        elif not self.state:
            if self._since is None:
                self._since = t
            if t - self._since >= self.delay_s:
                self.state = True
        return self.state


class LandDetector:
    """``landed``, ``maybe_landed`` and ``ground_contact`` (the module docstring)."""

    def __init__(self) -> None:
        self._contact = _Hysteresis(STAGE_S, True)
        self._maybe = _Hysteresis(STAGE_S, True)
        self._landed = _Hysteresis(STAGE_S, True)
        self.landed = True
        self.ground_contact = True

    def reset(self, t: float, on_ground: bool) -> None:
        """A boot: landed (PX4 starts landed), the contact as the plant says."""
        for h in (self._contact, self._maybe, self._landed):
            h.state, h._since = on_ground, None
        self.landed = True
        self.ground_contact = on_ground

    @staticmethod
    def low_throttle(thrust_sp: float, param: Callable[[str], float]) -> bool:
        """PX4's ``_has_low_throttle`` (no hover-thrust estimate)."""
        thr_min = param("MPC_THR_MIN")
        return thrust_sp <= thr_min + (param("MPC_THR_HOVER") - thr_min) * LNDMC_LOW_THR_PCT

    @staticmethod
    def minimal_throttle(thrust_sp: float, param: Callable[[str], float], *,
                         climb_rate_control: bool) -> bool:
        """``_get_maybe_landed_state``'s throttle condition."""
        if climb_rate_control:
            thr_min = param("MPC_THR_MIN")
            return thrust_sp <= thr_min + (param("MPC_THR_HOVER") - thr_min) * MIN_THR_PCT
        return thrust_sp <= MPC_MANTHR_MIN + 0.01

    def update(self, t: float, *, on_ground: bool, armed: bool, thrust_sp: float,
               param: Callable[[str], float], climb_rate_control: bool = True,
               tilt_rate_rad_s: float = 0.0) -> bool:
        """One land-detector tick at vehicle time ``t``; returns ``landed``.
        ``tilt_rate_rad_s``: the norm of the roll and pitch rates."""
        if not armed:
            # PX4: not armed is ground contact, maybe landed and landed
            for h in (self._contact, self._maybe, self._landed):
                h.state, h._since = True, None
            self.ground_contact = on_ground
            self.landed = True
            return True
        contact = self._contact.set(t, on_ground and self.low_throttle(thrust_sp, param))
        rot_max = math.radians(LNDMC_ROT_MAX_DEG_S) * (2.5 if self._maybe.state else 1.0)
        maybe = self._maybe.set(t, contact and tilt_rate_rad_s <= rot_max
                                and self.minimal_throttle(
                                    thrust_sp, param, climb_rate_control=climb_rate_control))
        self.landed = self._landed.set(t, maybe)
        self.ground_contact = on_ground
        return self.landed
