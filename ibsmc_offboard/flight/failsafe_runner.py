"""How a flight ends (:class:`FailsafeRunner`): the disarm after touchdown, the
controlled landing (Ctrl-C, low battery), a failsafe decision carried out (stop, or Hold
/ Land unless PX4 has already chosen a mode of its own; Hold refused: Land), the
emergency Land of a sequence failed in the air, a vehicle reboot (nothing more is sent).
The rules that decide are :mod:`ibsmc_offboard.failsafe`'s and the tracker's; this carries
them out.

A collaborator of the flight, not a part of it: :class:`~.runtime.Flight` builds it with
what it needs (the telemetry, the tracker, the supervisor, the command client and
``command`` / ``set_mode`` to send, the link's backlog, the clock and ``until``,
``own_mode`` the vehicle's mode when PX4 chose it, ``failsafe_row`` to log one, ``reboot``
the reboot decision and ``reboot_seen`` its event, ``result`` the flight's
:class:`~.result.FlightResult` builder). ``px4_flies_on``: the flight kind in which PX4
flies its own mission (:mod:`.mission_mode`): a decision sends nothing, a Ctrl-C only
ends the watch.
"""

from __future__ import annotations

import asyncio
import contextlib
from collections.abc import Awaitable, Callable
from typing import Any, Protocol

from ..errors import (
    CommandRejected,
    IbsmcError,
    LinkTimeout,
)
from ..failsafe import (
    EXIT_ABORTED,
    Action,
    Decision,
    Supervisor,
)
from ..flightcontrol import AttitudeSetpoint, PositionSetpoint
from ..mavlink.command_tracker import CommandOutcome
from ..mavlink.commands import CommandClient
from ..mavlink.px4 import (
    MavCmd,
    PX4Mode,
)
from ..mavlink.transport import Link
from ..vehicle import VehicleState
from .config import (
    CATCH_UP_S,
    GROUND_IDLE_S,
    HEARTBEAT_CURRENT_S,
    HEARTBEAT_WAIT_S,
    REBOOT_SETTLE_S,
)
from .flightio import _cancel_and_wait
from .result import FlightResult
from .tracker import Phase, Tracker


class ResultOf(Protocol):
    """The flight's result builder (``Flight._result``)."""

    def __call__(self, exit_code: int, reason: str, *, landed: bool = False,
                 disarmed: bool = False) -> FlightResult: ...


class FailsafeRunner:
    """The end of a flight, however it comes (see the module docstring)."""

    def __init__(self, *, state: VehicleState, tracker: Tracker, supervisor: Supervisor,
                 commands: CommandClient, link: Link, clock: Callable[[], float],
                 until: Callable[[Callable[[], bool], float, str], Awaitable[None]],
                 command: Callable[[int, tuple[float, ...], str], Awaitable[CommandOutcome]],
                 set_mode: Callable[[PX4Mode, str], Awaitable[CommandOutcome]],
                 own_mode: Callable[[int | None], str | None],
                 failsafe_row: Callable[[tuple[Any, Any] | None], bool],
                 last_setpoint: Callable[[], AttitudeSetpoint | PositionSetpoint | None],
                 reboot: Callable[[], Decision | None], reboot_seen: asyncio.Event,
                 result: ResultOf, report: Callable[[str], None],
                 px4_flies_on: bool = False) -> None:
        self.state, self.tracker, self.supervisor = state, tracker, supervisor
        self.commands, self.link, self.clock, self._until = commands, link, clock, until
        self.command, self.set_mode, self._own_mode = command, set_mode, own_mode
        self._failsafe_row, self._last_setpoint = failsafe_row, last_setpoint
        self._reboot, self._reboot_seen = reboot, reboot_seen
        self._result, self.report = result, report
        self.px4_flies_on = px4_flies_on
        #: ``failsafe`` rows logged (a reboot logs one only when none was)
        self.failsafe_rows = 0

    # =========================================================== landing

    async def disarm_and_finish(self, exit_code: int, reason: str) -> FlightResult:
        tr = self.tracker
        await self._until(lambda: tr.ground_since is not None and tr.estimate
                          is not None and tr.estimate.time_s - tr.ground_since
                          >= GROUND_IDLE_S, 10.0, "ground idle")
        # on the ground from here: a disarm (ours, or PX4's auto-disarm) is the plan now
        self.supervisor.in_flight = False
        for attempt in range(5):
            if not self.state.armed:
                break
            try:
                await self.command(MavCmd.COMPONENT_ARM_DISARM, (0.0, 0.0), "disarm")
                break
            except CommandRejected as exc:
                self.report(f"{exc}; retrying")
                if attempt == 4:
                    raise
                await asyncio.sleep(0.5)
        with contextlib.suppress(LinkTimeout):
            await self._until(lambda: not self.state.armed, 5.0, "the heartbeat to show "
                              "disarmed")
        disarmed = not self.state.armed
        self.tracker.streaming = False
        self.supervisor.in_flight = False
        self.supervisor.expected_mode = None
        self.tracker.watch = False
        self.report("disarmed" if disarmed else "warning: still armed")
        return self._result(exit_code if disarmed else EXIT_ABORTED,
                            reason if disarmed else "touched down but did not disarm",
                            landed=True, disarmed=disarmed)

    async def controlled_landing(self, d: Decision) -> FlightResult:
        """Ctrl-C, low battery: the tracker lands where the vehicle is; with
        ``px4_flies_on`` the client only stops watching (PX4 flies on: its mission, its
        failsafes)."""
        if self.px4_flies_on:
            return await self.conclude(d)
        pos = self.tracker.estimate
        assert pos is not None
        yaw = self.tracker.idle_yaw
        last = self._last_setpoint()
        if last is not None and self.tracker.phase == Phase.TRAJECTORY:
            yaw = last.yaw_rad
        self.tracker.controlled_landing(pos, yaw)
        self.report(d.reason)
        await self._until(lambda: self.tracker.phase == Phase.GROUND, 120.0, "touchdown")
        return await self.disarm_and_finish(d.exit_code, d.reason + ": landed")

    # ========================================================== failsafe

    def _mark_failsafe(self, samples: tuple[Any, Any] | None = None) -> None:
        """One ``failsafe`` row in the log (``failsafe_row``: the latest estimate against
        the last reference, no setpoint: none is sent any more), counted."""
        if self._failsafe_row(samples):
            self.failsafe_rows += 1

    async def _failsafe(self, d: Decision) -> FlightResult:
        self.tracker.streaming = False
        self._mark_failsafe()
        self.report(f"FAILSAFE: {d.reason}")
        if d.action == Action.STOP:
            return self._result(d.exit_code, d.reason)
        mode = PX4Mode.AUTO_LOITER if d.action == Action.HOLD else PX4Mode.AUTO_LAND
        what = "Hold" if d.action == Action.HOLD else "Land"
        left = await self._already_left_offboard()
        try:
            if left is None:
                left = await self._failsafe_mode(mode, what)
            if left is None:
                self.report(f"{what} accepted by the vehicle")
                note = f"{what} commanded and accepted"
        except CommandRejected as exc:
            if mode != PX4Mode.AUTO_LOITER:
                note = f"{what} command failed ({exc}); PX4's own failsafe takes over"
                self.report(note)
            else:
                # Hold needs a position estimate; without one PX4 refuses it: Land
                # needs only altitude (PX4's own fallback order, docs/reliability.md D4)
                self.report(f"{what} refused ({exc}): commanding Land")
                what = "Land"
                try:
                    left = await self._failsafe_mode(PX4Mode.AUTO_LAND, "Land")
                    if left is None:
                        self.report("Land accepted by the vehicle")
                        note = "Hold refused; Land commanded and accepted"
                except (CommandRejected, LinkTimeout) as exc2:
                    note = f"Hold refused, Land failed ({exc2}); PX4's own failsafe takes over"
                    self.report(note)
        except LinkTimeout as exc:
            note = f"{what} command failed ({exc}); PX4's own failsafe takes over"
            self.report(note)
        if left is not None:
            # PX4's own failsafe or the pilot has the vehicle: a Hold or Land from here
            # would override the one or take the vehicle from the other
            note = f"PX4 had already left OFFBOARD for {left}: {what} not commanded"
            self.report(note)
            return self._result(d.exit_code, f"{d.reason} ({note})")
        landed = disarmed = False
        if d.action == Action.LAND and d.cause != "stale":
            with contextlib.suppress(LinkTimeout):
                await self._until(lambda: not self.state.armed
                                  or self.state.age_s("heartbeat", self.clock()) > 3.0,
                                  120.0, "the vehicle to land")
            disarmed = not self.state.armed
            landed = disarmed
        return self._result(d.exit_code, f"{d.reason} ({note})", landed=landed,
                            disarmed=disarmed)

    async def _already_left_offboard(self) -> str | None:
        """The mode PX4 has switched to by itself, or None while it is still in the mode
        this flight engaged (or none was confirmed yet). What waits in the link's inbox is
        read first: a process that stalled wakes to seconds of queued telemetry, and the
        newest heartbeat in it is what the vehicle is doing now."""
        if self.supervisor.expected_mode is None:
            return None
        with contextlib.suppress(LinkTimeout):
            await self._until(lambda: self.link.backlog == 0,
                              CATCH_UP_S, "the link's inbox to be read")
        hb = self.state.heartbeat
        if hb is not None and self.state.newest_time_s() - hb.vehicle_time_s \
                > HEARTBEAT_CURRENT_S:
            # telemetry came back after a silence, the mode is from before it (PX4 may
            # have failed over meanwhile): the next heartbeat tells
            heard = hb.arrival_s
            with contextlib.suppress(LinkTimeout):
                await self._until(lambda: self.state.heartbeat is not None
                                  and self.state.heartbeat.arrival_s > heard,
                                  HEARTBEAT_WAIT_S, "a heartbeat")
        return self._own_mode(None)

    def _retry_allowed(self, mode: int) -> Callable[[float], bool]:
        """The gate of a failsafe mode command (:meth:`_failsafe_mode`): it is resent
        only once a heartbeat newer than its last transmission shows the vehicle still
        in the mode this flight engaged: a retry from a stale picture of the vehicle
        could reach it after PX4 (or the pilot) had chosen a mode of its own, and
        override it."""
        def allow(sent: float) -> bool:
            hb = self.state.heartbeat
            return not (hb is None or hb.arrival_s <= sent
                        or self._own_mode(mode) is not None)
        return allow

    async def _failsafe_mode(self, mode: PX4Mode, what: str) -> str | None:
        """Command ``mode`` (with the retries of any command): None once accepted. If the
        vehicle meanwhile switches to a mode of its own (a link drop: PX4 fails over while
        the command waits for the link), the command is withdrawn, never to arrive late
        and override that mode, and the mode's name is returned. Raises as
        :meth:`command` does."""
        sysid, compid = self.state.system_id, self.state.component_id
        assert sysid is not None and compid is not None
        key = (int(MavCmd.DO_SET_MODE), sysid, compid)
        self.commands.gate(key, self._retry_allowed(int(mode)), self.clock())
        cmd = asyncio.ensure_future(self.set_mode(mode, what))
        took = asyncio.ensure_future(self._until(
            lambda: cmd.done() or self._own_mode(int(mode)) is not None, 3600.0,
            f"{what} or PX4's own mode"))
        try:
            await asyncio.wait({cmd, took}, return_when=asyncio.FIRST_COMPLETED)
        finally:
            took.cancel()
            with contextlib.suppress(asyncio.CancelledError, LinkTimeout):
                await took
            if cmd.done():
                self.commands.ungate(key)
        if cmd.done():
            cmd.result()
            return None
        self.commands.ungate(key)
        self.commands.withdraw(key)
        cmd.cancel()
        with contextlib.suppress(asyncio.CancelledError):
            await cmd
        return self._own_mode(int(mode))

    async def emergency_land(self, exc: BaseException | None) -> None:
        """The sequence failed in the air: stop streaming and hand the vehicle to Land."""
        self.tracker.streaming = False
        self.report(f"FAILSAFE: {exc}: commanding Land")
        with contextlib.suppress(IbsmcError):
            await self.set_mode(PX4Mode.AUTO_LAND, "Land")

    async def conclude(self, d: Decision) -> FlightResult:
        """Carry out the final decision ``d`` (:meth:`_failsafe`). A vehicle reboot seen
        before that is done ends the flight as a reboot instead, at once. A takeover or
        disarm decision (a stop: nothing is sent) first waits for the next sample, since
        a rebooted vehicle's first heartbeat causes one by itself (:data:`REBOOT_SETTLE_S`).
        With ``px4_flies_on`` a decision sends nothing: PX4 flies the mission and its
        failsafes are its own; the flight only stops watching (a reboot ends it as a
        reboot).
        """
        if self.px4_flies_on:
            if self._reboot() is not None:
                return self.reboot_result()
            return self._result(d.exit_code, f"{d.reason}; PX4 flies on in its own mode")
        if d.action == Action.STOP and d.cause in ("takeover", "disarmed"):
            await self._settle_reboot()
        if self._reboot() is not None:
            return self.reboot_result()
        fs = asyncio.ensure_future(self._failsafe(d))
        rb = asyncio.ensure_future(self._reboot_seen.wait())
        try:
            await asyncio.wait({fs, rb}, return_when=asyncio.FIRST_COMPLETED)
        finally:
            rb.cancel()
        if self._reboot() is None:
            return fs.result()
        await _cancel_and_wait(fs)
        return self.reboot_result()

    async def _settle_reboot(self) -> None:
        """Wait for the next timestamped sample (it tells a reboot) or REBOOT_SETTLE_S."""
        t0 = self.clock()
        st, tr = self.state, self.tracker

        def told() -> bool:
            return self._reboot() is not None or any(
                x is not None and x.arrival_s > t0 for x in (tr.estimate, st.attitude))

        with contextlib.suppress(LinkTimeout):
            await self._until(told, REBOOT_SETTLE_S, "the next sample")

    def reboot_result(self) -> FlightResult:
        """How a flight ends when its vehicle rebooted: nothing more is sent."""
        d = self._reboot()
        assert d is not None
        self.tracker.streaming = False
        self.commands.withdraw_all()
        ev = self.state.last_reboot
        if self.failsafe_rows == 0 and ev is not None:
            # the old boot's last admitted estimate (nothing of the new boot is admitted:
            # the reader no longer hands its samples to the flight) and its attitude
            self._mark_failsafe((self.tracker.estimate, ev.attitude))
        self.report(f"FAILSAFE: {d.reason}")
        return self._result(d.exit_code, d.reason)
