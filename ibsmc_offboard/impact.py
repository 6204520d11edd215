"""A fall onto the ground in flight, as the flight sees it: land there, do not fly on.

The robustness campaign (docs/campaign.md, "Falls onto the ground") showed vehicles
falling 4-5 m onto the ground at 1.8-8.8 m/s in the middle of a mission (the paper's d2
on a weak rotor) and then climbing back and flying the rest of it: the controller, still
in its takeoff or track, asked for the thrust to rejoin the path. A real airframe that
hit the ground that hard has broken propellers or arms, may lie on its side, and must
not be asked to take off again.

PX4 says nothing of it over MAVLink: its land detector calls a vehicle landed only at low
thrust (``MulticopterLandDetector``), which a controller climbing back does not send, and
sends neither ground contact nor maybe-landed (:mod:`ibsmc_offboard.ground_contact`). What
the flight does see is the estimate's vertical speed: the mock's stops within one position
sample at an impact (8.8 m/s down to 0.02 m/s in 20 ms on campaign draw 92, some 440 m/s^2
upward); EKF2, which fuses the accelerometer at the IMU's rate, should stop it within a
sample or two (not checked against a real impact here: a stop spread over more samples
than the threshold allows is missed, never mistaken). No rotor thrust does that: at
``MPC_THR_MAX`` the rotors give ``g MPC_THR_MAX / MPC_THR_HOVER`` (PX4's linear thrust
model, PositionControl::_accelerationControl: "hover thrust produces standard gravity"), 2
g here, less gravity. So an upward acceleration of the estimate above
:data:`IMPACT_OF_THRUST` times the rotors' whole acceleration, from a sink of at least
:data:`IMPACT_SINK_M_S` to at most :data:`IMPACT_STOPPED_OF_SINK` of it, is an impact, and
the flight ends in a controlled landing where the vehicle is (the supervisor's
``land_here``: OFFBOARD kept, a vertical descent onto the ground it is already on, then
PX4's land detector and the disarm), with the reason said.

Watched only while the flight flies its path after the vehicle was seen airborne (its
takeoff, track and hold; not its landing, where the vehicle is meant to meet the ground: a
touchdown at ``MPC_LAND_SPEED``, 0.7 m/s by default in
multicopter_position_control_params.c, stopped in one 20 ms sample, would be 35 m/s^2). An
estimator reset is a position step, re-based by :mod:`ibsmc_offboard.estimate`; a velocity
step of this size in the air would be one too, and a landing is then the safe answer as
well.

Pure: the caller passes the vehicle time and the estimate's vertical speed.
"""

from __future__ import annotations

from dataclasses import dataclass

#: the sink (m/s, down) the vehicle had in the sample before: slower is no fall
IMPACT_SINK_M_S = 1.0
#: how many times the rotors' whole upward acceleration the stop must exceed
IMPACT_OF_THRUST = 3.0
#: the sink left after the stop, at most, as a share of the sink before
IMPACT_STOPPED_OF_SINK = 0.5
#: samples further apart than this (s, vehicle time) are not compared
IMPACT_MAX_GAP_S = 0.1


@dataclass
class ImpactWatch:
    """``thrust_accel_m_s2``: the rotors' whole acceleration at ``MPC_THR_MAX``
    (``g MPC_THR_MAX / MPC_THR_HOVER``)."""

    thrust_accel_m_s2: float
    _last: tuple[float, float] | None = None

    @classmethod
    def of(cls, hover_thrust_norm: float, thrust_max_norm: float,
           gravity_m_s2: float = 9.81) -> ImpactWatch:
        return cls(gravity_m_s2 * thrust_max_norm / max(hover_thrust_norm, 1e-3))

    @property
    def threshold_m_s2(self) -> float:
        return IMPACT_OF_THRUST * self.thrust_accel_m_s2

    def update(self, t: float, vz_down_m_s: float, watching: bool) -> str | None:
        """One estimate at vehicle time ``t`` (``vz_down_m_s``: NED, down positive); the
        reason when it says the vehicle just hit the ground (or something)."""
        last, self._last = self._last, (t, vz_down_m_s)
        if not watching or last is None:
            return None
        dt = t - last[0]
        if not 0.0 < dt <= IMPACT_MAX_GAP_S or last[1] < IMPACT_SINK_M_S:
            return None
        stop = (last[1] - vz_down_m_s) / dt
        # and the sink is (nearly) gone: at a fast telemetry rate (250 Hz) a blip of the
        # estimate's noise on a brisk descent may pass the rate, but does not halve it
        if stop <= self.threshold_m_s2 or vz_down_m_s > IMPACT_STOPPED_OF_SINK * last[1]:
            return None
        return (f"impact at t={t:.1f} s: the vehicle was sinking at {last[1]:.1f} m/s and "
                f"stopped within {dt * 1e3:.0f} ms ({stop:.0f} m/s^2, "
                f"{stop / self.thrust_accel_m_s2:.0f}x what its rotors give): it hit the "
                "ground or something; landing where it is, not flying on")
