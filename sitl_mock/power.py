"""The autopilot's power: reboots (docs/reliability.md E3) and what a boot resets.

MAV_CMD_PREFLIGHT_REBOOT_SHUTDOWN (246) as PX4's Commander answers it
(:meth:`PowerCycle.reboot_command`), and the ``reboot`` fault (a reset even in flight,
:mod:`sitl_mock.faults`). While the autopilot is off nothing is sent and everything
received is dropped (the run loop asks ``vehicle.powered``); at boot time_boot restarts at
0, every link's sequence numbers at 0 and its streams at their defaults, on the same
sockets (PX4 SITL comes back on the same ports). The vehicle (the world) is untouched.
"""

from __future__ import annotations

import logging
import math
from collections import deque
from collections.abc import Callable
from typing import Any

from .endpoints import MavEndpoint
from .faults import DEFAULT_BOOT_S
from .mission import MissionProtocol
from .px4_defs import MavResult
from .signing import VehicleSigning
from .streams import StreamState, Telemetry
from .vehicle import Vehicle

log = logging.getLogger("sitl_mock")

#: PX4 Commander answers an accepted reboot and resets 400 ms later
#: (``px4_reboot_request(REBOOT_REQUEST, 400_ms)``, Commander.cpp)
REBOOT_DELAY_S = 0.4


class PowerCycle:
    """Pending power-off and boot times (vehicle s) and a record per reboot.

    ``on_power_off`` is called as the autopilot goes down (the run loop forgets the
    lockstep and the answers it holds). ``acted`` and ``boot_commands`` are the
    simulator's: a boot snapshots the first and clears the second."""

    def __init__(self, vehicle: Vehicle, telemetry: Telemetry, missions: MissionProtocol,
                 signing: VehicleSigning, endpoints: list[MavEndpoint], *,
                 acted: dict[int, dict[str, int]], boot_commands: deque[dict[str, Any]],
                 on_power_off: Callable[[], None]) -> None:
        self.vehicle = vehicle
        self.telemetry = telemetry
        self.missions = missions
        self.signing = signing
        self.endpoints = endpoints
        self.acted = acted
        self.boot_commands = boot_commands
        self.on_power_off = on_power_off
        self._power_off_at = math.inf
        self._boot_at = math.inf
        #: the next power event (vehicle s): the run loop calls :meth:`events` from then
        self.next_t = math.inf
        self._down_s = DEFAULT_BOOT_S
        self.reboots: list[dict[str, Any]] = []

    @property
    def pending(self) -> bool:
        """An accepted reboot has not reset the autopilot yet (Commander is in its reboot
        loop and answers nothing more)."""
        return self._power_off_at < math.inf

    def reboot_command(self, p: list[float], t: float) -> int:
        """MAV_CMD_PREFLIGHT_REBOOT_SHUTDOWN as PX4's Commander handles it (Commander.cpp,
        ``handle_command``; v1.14-v1.16 ``!isArmed()``, older ``shutdown_if_allowed()``,
        which also refuses while armed): param1 0 (nothing for the autopilot) ACCEPTED;
        1 (reboot) ACCEPTED only while disarmed, the reset following 400 ms after the
        ACK; everything else DENIED: while armed, 2 (shutdown: SITL has no power
        control), 3 (bootloader: the mock has none), non-numbers. Param 2 (the companion
        computer) is other modules' business and ignored, as in Commander."""
        if not math.isfinite(p[0]):
            return MavResult.DENIED
        action = int(p[0])             # C's float -> int conversion truncates
        if action == 0:
            return MavResult.ACCEPTED
        if action == 1 and not self.vehicle.commander.armed:
            self.reboot(t, "command", down_s=DEFAULT_BOOT_S, delay_s=REBOOT_DELAY_S)
            return MavResult.ACCEPTED
        return MavResult.DENIED

    def reboot(self, t: float, cause: str, *, down_s: float = DEFAULT_BOOT_S,
               delay_s: float = 0.0) -> bool:
        """Reset the autopilot at ``t + delay_s`` and boot it ``down_s`` later (simulation
        time); False if one is already under way. The vehicle (the world) is untouched."""
        if self._power_off_at < math.inf or not self.vehicle.powered:
            return False
        self._power_off_at = t + delay_s
        self._down_s = down_s
        self.reboots.append({"cause": cause, "t_request": t, "t_down": None, "t_boot": None,
                             "armed": bool(self.vehicle.commander.armed),
                             "acted_at_boot": None})
        self.next_t = self._power_off_at
        if delay_s <= 0:
            self.events(t)
        return True

    def events(self, t: float) -> None:
        """What is due at ``t``: the power-off, the boot."""
        if t + 1e-9 >= self._power_off_at:
            self._power_off(t)
        if t + 1e-9 >= self._boot_at:
            self._boot(t)
        self.next_t = min(self._power_off_at, self._boot_at)

    def _power_off(self, t: float) -> None:
        v = self.vehicle
        log.warning("t=%.2f autopilot reset (%s, %s)", t, self.reboots[-1]["cause"],
                    "armed" if v.commander.armed else "disarmed")
        v.power_off()
        self.on_power_off()
        self.reboots[-1]["t_down"] = t
        self._power_off_at = math.inf
        self._boot_at = t + self._down_s
        for ep in self.endpoints:
            ep.param_queue.clear()
            ep.texts.clear()

    def _boot(self, t: float) -> None:
        """The autopilot is back: a new boot on the same sockets."""
        v = self.vehicle
        v.boot()
        self.telemetry.reboot()
        self.missions.reboot()
        self._boot_at = math.inf
        for ep in self.endpoints:
            ep.codec.mav.seq = 0                     # MAVLink sequence numbers restart
            st = ep.streams
            ep.streams = StreamState(st.defaults, t0=t, datarate=st.datarate)
            ep.param_queue.clear()
            ep.texts.clear()
            ep.gcs_heartbeat_wall = -1e9             # no GCS heard yet in this boot
        # the signing key and timestamp are stored; the table of incoming streams is RAM
        self.signing.streams.clear()
        self.boot_commands.clear()
        rec = self.reboots[-1]
        rec["t_boot"] = t
        rec["acted_at_boot"] = {str(k): dict(x) for k, x in self.acted.items()}
        log.warning("t=%.2f autopilot booted (boot %d)", t, v.boots)
