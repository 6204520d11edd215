"""Ground contact as a flight that sends attitude and thrust sees it (the tracker's hook).

PX4 calls a vehicle flown by attitude setpoints landed only at a thrust of
``MPC_MANTHR_MIN`` + 0.01 or less: with no climb-rate control, that is
``MulticopterLandDetector::_get_maybe_landed_state``'s minimal throttle
(src/modules/land_detector/MulticopterLandDetector.cpp), and landed is maybe-landed held
(``_get_landed_state``). A law that presses onto the ground at ``MPC_THR_MIN`` (0.12) is
therefore never called landed, never touches down and never disarms. PX4's own position
control, for the same reason, idles once its land detector says maybe-landed ("the
mc_pos_control goes into idle (thrust_sp = 0.0)"). PX4 sends neither ground contact nor
maybe-landed over MAVLink, so the flight judges contact itself:

* landing (the descent, or the plan's own landing segment), after it was seen airborne;
* the command's thrust at most :data:`CONTACT_THRUST_OF_HOVER` of the hover thrust (the
  law asks at least a quarter of g downward);
* the estimate's vertical speed under :data:`CONTACT_VZ_M_S`;

all held for :data:`CONTACT_DWELL_S`. In the air the vehicle would gain 0.25 g x 0.35 s
= 0.86 m/s downward in that time, so this holds only on the ground. While it holds the
flight counts as not airborne (no integration, no hover-thrust learning: pressed on the
ground, the thrust lifts nothing, which says nothing about hover); once held, the ground
idle (level, thrust 0) is sent until PX4 says landed, and a vertical speed above
3 x :data:`CONTACT_VZ_M_S` (it was not the ground) ends it. Laws that send position
setpoints (PX4's P-PID: PX4's climb-rate modes) leave all of it to PX4.
"""

from __future__ import annotations

from dataclasses import dataclass

CONTACT_THRUST_OF_HOVER = 0.75
CONTACT_VZ_M_S = 0.1
CONTACT_DWELL_S = 0.35


@dataclass
class GroundContact:
    """The contact state of one flight (vehicle time in seconds)."""

    since: float | None = None     # the conditions hold since (not yet for the dwell)
    held: bool = False             # held for the dwell: the ground idle is sent

    @property
    def pressing(self) -> bool:
        """On the ground or about to be called so: not airborne for the law."""
        return self.held or self.since is not None

    def keep_idle(self, vz_m_s: float) -> bool:
        """Before a command: send the ground idle? (False again once it moves.)"""
        if self.held and abs(vz_m_s) > 3.0 * CONTACT_VZ_M_S:
            self.held, self.since = False, None
        return self.held

    def update(self, t: float, p_ned: tuple[float, float, float], vz_m_s: float,
               thrust_norm: float, hover_thrust_norm: float, landing: bool) -> str | None:
        """After a command at (flight) time ``t``: the note once contact is held."""
        if self.held:
            return None
        if not (landing and thrust_norm <= CONTACT_THRUST_OF_HOVER * hover_thrust_norm
                and abs(vz_m_s) < CONTACT_VZ_M_S):
            self.since = None
            return None
        if self.since is None:
            self.since = t
        if t - self.since < CONTACT_DWELL_S:
            return None
        self.held = True
        return (f"ground contact at t={t:.1f} s ({p_ned[0]:.2f}, {p_ned[1]:.2f}, "
                f"{p_ned[2]:.2f}) m: ground idle")
