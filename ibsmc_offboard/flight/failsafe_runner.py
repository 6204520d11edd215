"""How a flight ends (:class:`FailsafeRunner`): the disarm after touchdown, the
controlled landing (Ctrl-C, low battery), a failsafe decision carried out (stop, or Hold
/ Land unless PX4 has already chosen a mode of its own; Hold refused: Land), the
emergency Land of a sequence failed in the air, a vehicle reboot (nothing more is sent),
and the :class:`~.result.FlightResult` with the link's counters. The rules that decide
are :mod:`ibsmc_offboard.failsafe`'s and the tracker's; this carries them out.
"""

from __future__ import annotations

import asyncio
import contextlib
import math
from typing import Any

from ..errors import (
    CommandRejected,
    IbsmcError,
    LinkTimeout,
)
from ..failsafe import (
    EXIT_ABORTED,
    Action,
    Decision,
)
from ..mavlink.px4 import (
    MavCmd,
    PX4Mode,
)
from .base import FlightBase, _cancel_and_wait
from .config import (
    CATCH_UP_S,
    GROUND_IDLE_S,
    HEARTBEAT_CURRENT_S,
    HEARTBEAT_WAIT_S,
    REBOOT_SETTLE_S,
)
from .result import FlightResult
from .tracker import Phase


class FailsafeRunner(FlightBase):
    """The end of a flight, however it comes (see the module docstring)."""

    # =========================================================== landing

    async def _disarm_and_finish(self, exit_code: int, reason: str) -> FlightResult:
        tr = self.tracker
        await self._until(lambda: tr.ground_since is not None and self.estimate
                          is not None and self.estimate.time_s - tr.ground_since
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
        self.streaming = False
        self.supervisor.in_flight = False
        self.supervisor.expected_mode = None
        self._watch = False
        self.report("disarmed" if disarmed else "warning: still armed")
        return self._result(exit_code if disarmed else EXIT_ABORTED,
                            reason if disarmed else "touched down but did not disarm",
                            landed=True, disarmed=disarmed)

    async def _controlled_landing(self, d: Decision) -> FlightResult:
        pos = self.estimate
        assert pos is not None
        yaw = self.tracker.idle_yaw
        if self.last_setpoint is not None and self.tracker.phase == Phase.TRAJECTORY:
            yaw = self.last_setpoint.yaw_rad
        self.tracker.controlled_landing(pos, yaw)
        self.report(d.reason)
        await self._until(lambda: self.tracker.phase == Phase.GROUND, 120.0, "touchdown")
        return await self._disarm_and_finish(d.exit_code, d.reason + ": landed")

    # ========================================================== failsafe

    def _mark_failsafe(self, samples: tuple[Any, Any] | None = None) -> None:
        """One ``failsafe`` row in the log (the latest estimate against the last reference,
        no setpoint: none is sent any more) and the phase published to the GCS.
        ``samples``: the (position, attitude) to use instead of the estimate and the
        state's attitude (a reboot's last samples of the old boot)."""
        pos, att = samples if samples is not None else (self.estimate, self.state.attitude)
        if pos is None or att is None:
            return
        step = self.tracker.failsafe_row(self._sample(pos, att))
        if step is None:
            return
        self._last_status_s = -math.inf
        self._after_step(pos, step)
        self._failsafe_rows += 1
        self._flush_rows()
        if self.log is not None:
            self.log.flush()

    async def _failsafe(self, d: Decision) -> FlightResult:
        self.streaming = False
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
        return self._px4_own_mode()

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
            lambda: cmd.done() or self._px4_own_mode(int(mode)) is not None, 3600.0,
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
        return self._px4_own_mode(int(mode))

    async def _emergency_land(self, exc: BaseException | None) -> None:
        """The sequence failed in the air: stop streaming and hand the vehicle to Land."""
        self.streaming = False
        self.report(f"FAILSAFE: {exc}: commanding Land")
        with contextlib.suppress(IbsmcError):
            await self.set_mode(PX4Mode.AUTO_LAND, "Land")

    async def _conclude(self, d: Decision) -> FlightResult:
        """Carry out the final decision ``d`` (:meth:`_failsafe`). A vehicle reboot seen
        before that is done ends the flight as a reboot instead, at once. A takeover or
        disarm decision (a stop: nothing is sent) first waits for the next sample, since
        a rebooted vehicle's first heartbeat causes one by itself (:data:`REBOOT_SETTLE_S`).
        """
        if d.action == Action.STOP and d.cause in ("takeover", "disarmed"):
            await self._settle_reboot()
        if self._reboot is not None:
            return self._reboot_result()
        fs = asyncio.ensure_future(self._failsafe(d))
        rb = asyncio.ensure_future(self._reboot_seen.wait())
        try:
            await asyncio.wait({fs, rb}, return_when=asyncio.FIRST_COMPLETED)
        finally:
            rb.cancel()
        if self._reboot is None:
            return fs.result()
        await _cancel_and_wait(fs)
        return self._reboot_result()

    async def _settle_reboot(self) -> None:
        """Wait for the next timestamped sample (it tells a reboot) or REBOOT_SETTLE_S."""
        t0 = self.clock()
        st = self.state

        def told() -> bool:
            return self._reboot is not None or any(
                x is not None and x.arrival_s > t0 for x in (self.estimate, st.attitude))

        with contextlib.suppress(LinkTimeout):
            await self._until(told, REBOOT_SETTLE_S, "the next sample")

    def _reboot_result(self) -> FlightResult:
        """How a flight ends when its vehicle rebooted: nothing more is sent."""
        d = self._reboot
        assert d is not None
        self.streaming = False
        self.commands.withdraw_all()
        ev = self.state.last_reboot
        if self._failsafe_rows == 0 and ev is not None:
            # the old boot's last admitted estimate (nothing of the new boot is admitted:
            # the reader no longer hands its samples to the flight) and its attitude
            self._mark_failsafe((self.estimate, ev.attitude))
        self.report(f"FAILSAFE: {d.reason}")
        return self._result(d.exit_code, d.reason)

    # ======================================================== the result

    def _result(self, exit_code: int, reason: str, *, landed: bool = False,
                disarmed: bool = False) -> FlightResult:
        self._flush_rows()
        summary = self.rows.result() if len(self.rows) else None
        wps = self.tracker.waypoints.summary()
        return FlightResult(exit_code, reason, landed, disarmed, summary, wps,
                            self.config.log_path, list(self.latency_s), list(self.period_s),
                            self.setpoints_sent, self.setpoints_refused,
                            f"{self.state.system_id}/{self.state.component_id}",
                            self.config.rate_hz, self._link_stats(), list(self.resets),
                            self.autogains.result() if self.autogains is not None else {})

    def _link_stats(self) -> dict[str, int]:
        out = {k: int(v) for k, v in vars(self.link.stats).items()}
        out["telemetry_foreign"] = self.state.stats.foreign
        out["telemetry_non_finite"] = self.state.stats.non_finite
        # refused for their order: far behind by the telemetry's clock checks, behind the
        # estimate by the tracker's guard (Tracker.admit)
        out["telemetry_out_of_order"] = self.state.stats.out_of_order \
            + self.tracker.out_of_order
        out["telemetry_reboots"] = self.state.stats.reboots
        out["telemetry_stale_dropped"] = self.state.stats.stale_dropped
        out["telemetry_ahead_held"] = self.state.stats.ahead_held
        out["telemetry_clock_jumps"] = self.state.stats.clock_jumps
        out["telemetry_unsigned_ignored"] = self.state.stats.unsigned_ignored
        out["telemetry_unsigned_heartbeats"] = self.state.stats.unsigned_heartbeats
        out["telemetry_implausible"] = self.state.stats.implausible + self.guard.implausible
        out["estimate_resets"] = self.guard.resets
        out["estimate_outliers"] = self.guard.outliers
        out["estimate_held"] = self.guard.held
        c = self.codec.stats
        out["statustext_suppressed"] = self.texts_suppressed
        out["control_ticks_skipped_backlog"] = self.ticks_skipped
        if math.isfinite(self.preflight_rate_hz):
            out["preflight_rate_hz"] = round(self.preflight_rate_hz)
        if math.isfinite(self.delay.loop_delay_s):
            out["loop_delay_ms"] = round(self.delay.loop_delay_s * 1e3)   # measured before OFFBOARD
        if math.isfinite(self.delay.loop_delay_max_s):
            out["loop_delay_max_ms"] = round(self.delay.loop_delay_max_s * 1e3)   # in flight
        out["codec_bad_data"] = c.bad_data
        out["codec_unknown_id"] = c.unknown_id
        if self.codec.signing is not None:
            out["signing_sent_signed"] = c.sent_signed
            out["signing_accepted"] = c.signed_ok
            out["signing_rejected"] = c.rejected
            out["signing_previous_run"] = c.previous_run
        return out
