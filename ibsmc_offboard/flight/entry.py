"""``fly``: load what a flight needs, open the link and fly it with the flight kind its
controller calls for: :class:`~.runtime.Flight` (a setpoint stream: the IB-SMC, PX4's
P-PID, any registered law) or :class:`~.mission_mode.MissionFlight` (PX4's mission mode),
both on the one runtime."""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import replace

from ..autogains import setup as auto_gains_setup
from ..mavlink.transport import open_link
from ..mission import load_mission
from ..params import load_airframe, load_gains
from .config import FlightConfig
from .controllers import CONTROLLERS
from .mission_mode import MissionFlight
from .result import FlightResult
from .runtime import Flight


async def fly(config: FlightConfig, *, report: Callable[[str], None] | None = None
              ) -> FlightResult:
    """Load the mission and configs (all errors before any link opens), open the link, fly."""
    mission = load_mission(config.mission)
    if config.laps > 1:                  # the waypoints again and again (soak flights)
        mission = replace(mission, waypoints=list(mission.waypoints) * config.laps)
    airframe = load_airframe(config.airframe)
    gains = load_gains(config.gains)
    if config.auto_gains:
        mission, gains = auto_gains_setup(mission, gains)
    if config.log_path is not None:      # a log that cannot be written fails before any link
        config.log_path.parent.mkdir(parents=True, exist_ok=True)
        with open(config.log_path, "a", encoding="utf-8"):
            pass
    link = await open_link(config.connect)
    try:
        # PX4's own mission mode: the third flight kind, on the same runtime
        kind = MissionFlight if CONTROLLERS[config.controller].runs_mission else Flight
        flight = kind(config, link, mission, airframe, gains, report=report)
        return await flight.run()
    finally:
        await link.close()
