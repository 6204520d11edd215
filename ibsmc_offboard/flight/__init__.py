"""The flight: fly a mission with the IB-SMC (or PX4's own P-PID, or PX4's mission mode)
over MAVLink. The rooms:

- :mod:`.config`: :class:`FlightConfig` and the constants the flight runs by;
- :mod:`.result`: :class:`FlightResult` and :func:`~.result.link_stats`, its counters;
- :mod:`.controllers`: the :class:`~.controllers.Controller` protocol (IB-SMC, PX4
  pass-through; PX4's mission mode) and their registry ``CONTROLLERS``, which builds
  the law and is the one list of their names; the setpoints as
  commands that know their MAVLink message;
- :mod:`.tracker`: the pure core, one sample in, one setpoint or decision and one log row
  out (phase, estimate guard, reference, touchdown, waypoints);
- :mod:`.base`: :class:`~.base.FlightBase`, the flight's state, supervision, control
  tick and record;
- :mod:`.runtime`: :class:`Flight` (the asyncio tasks, ``run()`` and the result), which
  composes the collaborators below, each given what it needs (no mixin);
- :mod:`.flightio`: the link, the clock and the waits (``flight.io``);
- :mod:`.timing`: the loop delay and the lockstep stall (``flight.delay``, ``stall``);
- :mod:`.preflight`: the handshake and the plan, before OFFBOARD (``flight.preflight``);
- :mod:`.failsafe_runner`: how a flight ends (disarm, controlled landing, failsafe
  modes, a reboot: ``flight.ending``);
- :mod:`.mission_mode`: :class:`~.mission_mode.MissionFlight`, PX4's mission mode on the
  same runtime (the upload a strategy, :class:`~.mission_mode.MissionUpload`);
- :mod:`.entry`: :func:`fly`, which picks the flight kind.

What was public in the single ``flight.py`` is re-exported here.
"""

from __future__ import annotations

from .config import (
    GCS_COMPONENT_ID,
    GCS_SYSTEM_ID,
    INTERRUPT_SIGNALS,
    ONBOARD_COMPONENT_ID,
    PARAM_DEFAULTS,
    PARAMS,
    SIGNAL_NAMES,
    UPLINK_SHARE,
    ControllerName,
    FlightConfig,
    max_rate_for,
    uplink_bytes_per_s,
)
from .entry import fly
from .result import EXIT_LOG_INCOMPLETE, FlightResult, latency_stats, period_stats
from .runtime import Flight

__all__ = [
    "EXIT_LOG_INCOMPLETE", "GCS_COMPONENT_ID", "GCS_SYSTEM_ID", "INTERRUPT_SIGNALS",
    "ONBOARD_COMPONENT_ID", "PARAMS", "PARAM_DEFAULTS", "SIGNAL_NAMES", "UPLINK_SHARE",
    "ControllerName", "Flight", "FlightConfig", "FlightResult", "fly", "latency_stats",
    "max_rate_for", "period_stats", "uplink_bytes_per_s",
]
