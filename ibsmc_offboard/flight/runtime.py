"""The flight: fly a mission with the IB-SMC (or PX4's own P-PID) over MAVLink.

    connect -> pin the PX4 autopilot -> message intervals -> parameters -> local origin
    and a healthy estimate -> project the waypoints about PX4's origin (docs/math.md §8) -> stream
    setpoints >= 1 s -> OFFBOARD -> arm -> takeoff -> track -> descend -> touchdown
    (EXTENDED_SYS_STATE ON_GROUND) -> disarm -> summary

The control runs in the receive path: on each fresh LOCAL_POSITION_NED sample (at most at
the control rate) the reference is sampled at the *vehicle's* time since takeoff, the law
runs with the vehicle-time dt, the setpoint is checked against the envelope and sent at
once. So the telemetry-to-setpoint latency is one decode and one control update, and a
mock running faster than real time flies exactly the same flight.

Watchdogs (telemetry age, command retries, heartbeat) use the monotonic clock. The
failsafe rules are in :mod:`ibsmc_offboard.failsafe` and the tracker; the failsafe runner
carries them out. Library code: nothing is printed; progress goes to ``report`` (the CLI
prints it).

This module holds :class:`Flight`: the asyncio tasks (reader, heartbeat, pump), the
sequence above, ``run()`` and the result, on :mod:`.base` (state, link, supervision, the
control tick around the pure :mod:`.tracker`, the record). It composes two collaborators,
each given what it needs when the flight is built: ``preflight``
(:class:`~.preflight.Preflight`, everything before OFFBOARD) and ``ending``
(:class:`~.failsafe_runner.FailsafeRunner`, how a flight ends). Neither imports this
module nor holds the flight; nothing calls up.
"""

from __future__ import annotations

import asyncio
import contextlib
import math
import signal
import time
from collections.abc import Callable
from typing import Any

from ..errors import (
    FlightAborted,
    IbsmcError,
    LinkError,
    LinkTimeout,
)
from ..failsafe import Action
from ..mavlink.px4 import (
    MavCmd,
    PX4Mode,
)
from ..mavlink.transport import Link
from ..mission import Mission
from ..params import Airframe, Gains
from ..vehicle import (
    AttitudeSample,
    CommandAck,
    HeartbeatSample,
    Origin,
    PositionSample,
    StatusText,
    Timesync,
)
from .base import FlightBase
from .config import (
    DELAY_SAMPLES_WAIT_S,
    DELAY_SETTLE_S,
    INTERRUPT_SIGNALS,
    LOCKSTEP_SILENCE_S,
    LOCKSTEP_WATCH_S,
    MAV_AUTOPILOT_INVALID,
    MAV_STATE_POWEROFF,
    MIN_RTT_SAMPLES,
    PREFLIGHT_STREAM_S,
    SETTLE_MAX_ROUNDS,
    SIGNAL_NAMES,
    FlightConfig,
)
from .failsafe_runner import FailsafeRunner
from .flightio import _cancel_and_wait, _resolve
from .preflight import Preflight
from .result import EXIT_LOG_INCOMPLETE, FlightResult, link_stats
from .tracker import Phase


class Flight(FlightBase):
    """One flight over one open link (see the module docstring): the asyncio tasks
    (reader, heartbeat, pump), the sequence and ``run()``. A flight kind of its own
    (:mod:`.mission_mode`) gives the collaborators its ``streams`` (the preflight's),
    ``px4_flies_on`` (the failsafe runner's) and ``waypoint_results`` (the result's
    waypoints; default the tracker's)."""

    def __init__(self, config: FlightConfig, link: Link, mission: Mission,
                 airframe: Airframe, gains: Gains, *,
                 report: Callable[[str], None] | None = None,
                 streams: list[tuple[int, float]] | None = None, px4_flies_on: bool = False,
                 waypoint_results: Callable[[], list[dict[str, Any]]] | None = None) -> None:
        super().__init__(config, link, mission, airframe, gains, report=report)
        #: the result's waypoints (the plan gives the tracker its waypoint book)
        self._waypoint_results = waypoint_results or (
            lambda: self.tracker.waypoints.summary())
        self.preflight = Preflight(
            config=config, mission=mission, airframe=airframe, gains=gains, link=link,
            codec=self.codec, state=self.state, view=self.view, tracker=self.tracker,
            supervisor=self.supervisor, params=self.params, autogains=self.autogains,
            clock=self.clock, send=self._send, until=self._until, command=self.command,
            decide=self._trigger, hello=self._send_heartbeat,
            take_identity=self._take_identity, report=self.report, streams=streams)
        self.ending = FailsafeRunner(
            state=self.state, tracker=self.tracker, supervisor=self.supervisor,
            commands=self.commands, link=link, clock=self.clock, until=self._until,
            command=self.command, set_mode=self.set_mode, own_mode=self._px4_own_mode,
            failsafe_row=self._failsafe_row, last_setpoint=lambda: self.last_setpoint,
            reboot=lambda: self._reboot, reboot_seen=self._reboot_seen,
            result=self._result, report=self.report, px4_flies_on=px4_flies_on)

    # ========================================================= the tasks

    async def _reader(self) -> None:
        while True:
            lockstep = self.config.lockstep
            data = await self.link.recv()
            self.io.last_rx_wall = time.monotonic()
            # the arrival is when the event loop read the datagram: with a fleet the other
            # vehicles' work since then counts in the latency (and in the telemetry age);
            # in lockstep the flight's clock, the vehicle's time
            now = self.clock()
            t = now if lockstep else self.link.last_arrival_s
            if not t <= now:            # NaN: a link that does not stamp its chunks
                t = now
            # the watchdog first, on the telemetry held so far: when this process was
            # stalled (starved, suspended) the datagrams waiting for it are old, and the
            # verdict the watchdog would have reached meanwhile (telemetry stale) must come
            # before any of them is flown on: a setpoint from one would reach a vehicle
            # that has failed over and bring OFFBOARD back
            self._supervise(now)
            # datagram links: a frame cut off at a datagram's end is dropped at once, so it
            # cannot swallow the next datagram's first frame
            # after a stall of this process the simulator has left the lockstep: the
            # backlog is read as without it (the newest state first, nothing flown on it)
            lockstep = self.config.lockstep and self.stall.gap_s <= 0.0
            if lockstep:
                self.io.corked = []      # what this datagram sets off goes out as one
            try:
                await self._take_datagram(data, t, lockstep)
            finally:
                self._uncork()
            self._notify()
            if self.config.lockstep and self.link.backlog == 0 and self.stall.gap_s <= 0.0:
                continue    # in lockstep what was made ready has run (_settle), and the
                # next recv() suspends: no extra event-loop round per datagram
            if self.config.lockstep and self.stall.gap_s > 0.0 and self.link.backlog:
                continue    # after a stall: the backlog read through before any decision
            # recv() does not suspend while datagrams are queued: yield, or a backlog
            # would starve the watchdogs, the command retries and the failsafe handling
            await asyncio.sleep(0)

    async def _take_datagram(self, data: bytes, t: float, lockstep: bool) -> None:
        """One datagram's messages, each taken (in lockstep with its consequences run and
        the ticks it brought answered before the next)."""
        for msg in self.codec.decode(data, datagram=self.link.datagram):
            if lockstep:
                t = self.clock()
            self._take(msg, t)
            if lockstep:
                # each message's consequences run before the next is taken, and a tick
                # is answered only then: the flight is a function of the messages, not
                # of how they were batched or how fast this host is
                self._notify()
                await self._settle()
                self._chores()
                if self.delay.requests:
                    for ts1 in self.delay.requests:
                        self._send(self.codec.mav.timesync_encode(
                            max(1, int(round(self.clock() * 1e9))), ts1))
                    self.delay.requests.clear()
                    self._uncork(keep=True)     # the answer, with what it answers for

    def _take(self, msg: Any, t: float) -> None:
        """One message from the vehicle, arrived at ``t`` (the flight's clock): the
        telemetry takes it (:meth:`VehicleState.update`) and returns the typed sample it
        made, which is what the flight acts on (a LOCAL_POSITION_NED: one tracker step).
        An attitude sample is judged at once, at its arrival ``t`` (the clock before it):
        judged later, at the clock it advanced, the stale-position rule would come before
        the position-lost one (tests/e2e/test_rel_reactions.py, GPS loss)."""
        state = self.state
        self._checked = None            # what the last check judged has changed
        taken = state.update(msg, t)
        if state.stats.reboots != self._reboots_noted:
            self._on_reboot()
        if state.stats.unsigned_heartbeats and not self._unsigned_hb_warned:
            self._unsigned_hb_warned = True
            self.report("warning: an unsigned HEARTBEAT with the vehicle's ids "
                        "(the vehicle signs): ignored, as every unsigned frame "
                        "from now on (counted in telemetry_unsigned_ignored)")
        if taken is None:
            if self._reboot is None and state.pinned \
                    and msg.get_srcSystem() == state.system_id \
                    and msg.get_srcComponent() == state.component_id \
                    and not (state.seen_signing and not getattr(msg, "_signed", False)):
                self._on_unhandled(msg, t)
            return
        if self._reboot is not None and not isinstance(taken, (CommandAck, StatusText)):
            return    # the new boot's telemetry: nothing of it is flown on
        match taken:
            case PositionSample(source="LOCAL_POSITION_NED"):
                self._on_position(taken, t)
            case CommandAck():
                self.commands.on_ack(msg, t)
            case Origin():
                self.preflight.check_origin()
            case Timesync():
                self.delay.on_timesync(taken)
            case HeartbeatSample():
                self._on_mode(taken)
                self._supervise(t)
            case AttitudeSample(source="ATTITUDE_QUATERNION"):
                self._supervise(t)
            case StatusText(severity=severity, text=text) if severity <= 4:
                self._vehicle_says(text, t)

    def _goodbye(self) -> None:
        """In lockstep, leaving: the ticks taken answered, then a HEARTBEAT with
        MAV_STATE_POWEROFF ("will shut down now"): the simulator ends the lockstep flight
        at its next tick instead of waiting out its grace (sitl_mock.clock)."""
        with contextlib.suppress(Exception):    # a link already gone: nothing to tell
            self._uncork()
            for ts1 in self.delay.requests:
                self._send(self.codec.mav.timesync_encode(
                    max(1, int(round(self.clock() * 1e9))), ts1))
            self.delay.requests.clear()
            if self.state.system_id is not None:
                self._send(self.codec.mav.heartbeat_encode(
                    self._own_type, MAV_AUTOPILOT_INVALID, 0, 0, MAV_STATE_POWEROFF))

    async def _lockstep_watch(self) -> None:
        """In lockstep, on the wall clock: note that the event loop runs (a gap says
        this process was stalled: :meth:`_supervise`) and wake the waits, which check
        for a silent vehicle. A command awaiting its ACK is ended here too: its retries
        and time-out run on the vehicle's clock, which a silent lockstep vehicle has
        stopped (without this, a Land commanded after the mock died waited forever)."""
        while True:
            now = time.monotonic()
            self.stall.stalled(now, decide=False)    # a gap since its last round
            self.stall.alive_wall = now
            silent = now - self.io.last_rx_wall
            if silent > LOCKSTEP_SILENCE_S:
                self.commands.abandon_all(LinkTimeout(
                    f"the lockstep vehicle has sent nothing for {silent:.0f} s (wall): "
                    "no COMMAND_ACK can come"))
            self._notify(all_waiters=True)
            await asyncio.sleep(LOCKSTEP_WATCH_S)

    async def _settle(self) -> None:
        """Let every task that the last message made ready run (and what they set off in
        turn) before the next message is taken: the lockstep's answer means "done"."""
        loop = asyncio.get_running_loop()
        ready = getattr(loop, "_ready", None)      # CPython's asyncio loops
        for _ in range(SETTLE_MAX_ROUNDS):
            if ready is not None and not ready:
                return
            await asyncio.sleep(0)
            if ready is None:
                break

    def _chores(self) -> None:
        """In lockstep, what the heartbeat and pump tasks do on the wall clock, done on
        the flight's clock after each message: command retries, the telemetry watchdog,
        our heartbeat at 1 Hz of vehicle time."""
        now = self.clock()
        self.commands.poll(now)
        if self._watch:
            self._supervise(now)
        if self.state.system_id is not None and now - self._last_hb_vehicle >= 1.0:
            self._send_heartbeat(now, now)

    async def _heartbeat(self) -> None:
        """Our heartbeat at 1 Hz of wall time; at 1 Hz of vehicle time when that runs
        faster (sent from the position handler, :meth:`_on_position`)."""
        while True:
            now = time.monotonic()
            if now - self._last_hb_wall >= 1.0:
                pos = self.estimate
                self._send_heartbeat(now, pos.time_s if pos is not None else -math.inf)
            await asyncio.sleep(max(0.0, self._last_hb_wall + 1.0 - time.monotonic()))

    async def _pump(self) -> None:
        """Command retries and the telemetry watchdog (monotonic clock), run at their
        deadlines (:meth:`_pump_deadline`) rather than polled."""
        loop = asyncio.get_running_loop()
        while True:
            now = time.monotonic()
            self.commands.poll(now)
            if self._watch:
                self._supervise(now)
            # a plain future and a timer (see _until); a new command wakes it early
            delay = max(0.0, self._pump_deadline(now) - time.monotonic()) + 1e-4
            self._pump_wake = loop.create_future()
            timer = loop.call_later(delay, _resolve, self._pump_wake)
            try:
                await self._pump_wake
            finally:
                timer.cancel()
                self._pump_wake = None

    # ====================================================== the sequence

    async def _sequence(self) -> FlightResult:
        cfg, pf = self.config, self.preflight
        await pf.meet_vehicle()
        pf.make_plan()
        self.log = pf.open_log()
        pf.start_stream()
        await self._until(lambda: self.setpoints_sent >= 10 and self.estimate is not None
                          and self.estimate.time_s - self.tracker.stream_start_s
                          >= PREFLIGHT_STREAM_S, cfg.timeout_s, "the preflight setpoint stream")
        if cfg.start_at_s is not None:
            # a fixed vehicle time for the flight: two flights against a seeded simulator
            # then meet the same noise and disturbances (the comparison of controllers)
            start = cfg.start_at_s
            self.report(f"waiting for vehicle time {start:.1f} s to start")
            await self._until(lambda: self.estimate is not None
                              and self.estimate.time_s >= start,
                              cfg.timeout_s + 10.0 * start, f"vehicle time {start:.1f} s")
        with contextlib.suppress(LinkTimeout):
            await self._until(lambda: len(self.delay.delays_s) >= MIN_RTT_SAMPLES,
                              DELAY_SAMPLES_WAIT_S, "TIMESYNC answers")
        limit = self.gains.loop_delay_max_s
        if limit is not None and self.config.delay_check:
            with contextlib.suppress(LinkTimeout):
                await self._until(lambda: self.delay.settled(limit,
                                                             self.tracker.stream_start_s),
                                  DELAY_SETTLE_S, "the loop delay to settle")
        self.delay.judge(self.tracker.stream_start_s)
        pf.check_control_rate(self.setpoints_sent)
        pf.check_origin()
        if pf.origin_error is not None:
            raise FlightAborted(pf.origin_error + ": refusing to fly")
        controller = pf.controller
        if self.autogains is not None and controller is not None:
            # a second of numpy: in a worker thread, the stream keeps going (in lockstep
            # inline: the vehicle waits, and the gains act at the same tick); the loop as
            # measured since the stream began (MeasuredLoop: TIMESYNC and latency)
            start = self.tracker.stream_start_s
            measured = self.delay.delays_s
            delays = [d for t, d in measured if t >= start] or [d for _, d in measured]
            if cfg.lockstep:
                controller.gains = self.autogains.prior(
                    delays, self.gains.translational, list(self.latency_s))
            else:
                controller.gains = await self.autogains.prior_apart(
                    delays, list(self.latency_s), self.gains.translational)
            if self.log is not None:
                self.log.write_header({"gain_design": self.autogains.result()})
            if cfg.show_design:
                return self._result(0, "gains auto --show-design: designed, nothing armed")
        self.report(f"streaming {cfg.controller} setpoints; switching to OFFBOARD")
        await self.set_mode(PX4Mode.OFFBOARD, "OFFBOARD")
        await self._until(lambda: self.state.heartbeat is not None
                          and self.state.heartbeat.custom_mode & 0xFFFF0000 == PX4Mode.OFFBOARD,
                          5.0, "the heartbeat to show OFFBOARD")
        self.supervisor.expect_mode(PX4Mode.OFFBOARD)
        self.report("OFFBOARD; arming")
        await self.command(MavCmd.COMPONENT_ARM_DISARM, (1.0, 0.0), "arm")
        await self._until(lambda: self.state.armed, 5.0, "the heartbeat to show armed")
        self.supervisor.in_flight = True
        pos = self.estimate
        assert pos is not None
        self.tracker.take_off(pos.time_s)
        assert self.tracker.trajectory is not None
        duration = float(self.tracker.trajectory.duration_s)
        self.report(f"armed; taking off (reference {duration:.1f} s)")
        flight_wall = max(120.0, 3.0 * duration + 60.0)
        await self._until(lambda: self.tracker.phase == Phase.GROUND, flight_wall,
                          "touchdown")
        return await self.ending.disarm_and_finish(0, "landed and disarmed")

    async def run(self) -> FlightResult:
        """Fly; returns how it ended, or raises an :class:`IbsmcError` before takeoff.

        A flight log that could not be written in full never ends the flight; a flight
        that landed and disarmed then ends with :data:`EXIT_LOG_INCOMPLETE`."""
        result = await self._run()
        log_ = self.log
        if log_ is not None and log_.error is not None:
            where = (f"; the rows after it are in {log_.rest_path}" if log_.rest_written
                     else "")
            lost = f"; {log_.rows_lost} rows lost" if log_.rows_lost else ""
            note = (f"flight log {log_.path} incomplete ({log_.error.strerror or log_.error})"
                    f"{where}{lost}")
            self.report(f"warning: {note}")
            if not log_.complete and result.exit_code == 0:
                result.exit_code = EXIT_LOG_INCOMPLETE
                result.reason = f"{result.reason}, but {note}"
        return result

    async def _run(self) -> FlightResult:
        loop = asyncio.get_running_loop()
        self._decision_fut = loop.create_future()
        tasks = [asyncio.create_task(self._reader(), name="reader")]
        if not self.config.lockstep:     # in lockstep the reader does their work
            tasks += [asyncio.create_task(self._heartbeat(), name="heartbeat"),
                      asyncio.create_task(self._pump(), name="pump")]
        else:
            tasks.append(asyncio.create_task(self._lockstep_watch(), name="watch"))
        handled: list[signal.Signals] = []
        if self.config.handle_sigint:
            for sig in INTERRUPT_SIGNALS:
                with contextlib.suppress(NotImplementedError, RuntimeError, ValueError):
                    loop.add_signal_handler(sig, self._on_sigint, SIGNAL_NAMES[sig])
                    handled.append(sig)
        seq: asyncio.Task[Any] = asyncio.create_task(self._sequence(), name="flight")
        try:
            while True:
                assert self._decision_fut is not None
                decision_fut = self._decision_fut
                waitset: set[asyncio.Future[Any]] = {seq, decision_fut, tasks[0]}
                done, _ = await asyncio.wait(waitset, return_when=asyncio.FIRST_COMPLETED)
                if self._reboot is not None:   # whatever else ended with it (E3)
                    await _cancel_and_wait(seq)
                    return self.ending.reboot_result()
                if seq in done:
                    if seq.exception() is not None and self.supervisor.in_flight:
                        await self.ending.emergency_land(seq.exception())
                    result: FlightResult = seq.result()
                    return result
                if tasks[0] in done:
                    exc = tasks[0].exception()
                    await _cancel_and_wait(seq)
                    if isinstance(exc, IbsmcError):
                        raise LinkError(f"link lost: {exc}") from exc
                    raise LinkError(f"link lost: {exc!r}")
                d = decision_fut.result()
                self._decision_fut = loop.create_future()
                await _cancel_and_wait(seq)
                if d.action == Action.CONTROLLED_LAND and self._reboot is None:
                    seq = asyncio.create_task(self.ending.controlled_landing(d),
                                              name="landing")
                    continue
                return await self.ending.conclude(d)
        finally:
            self.streaming = False
            if self.config.lockstep:
                self._goodbye()
            for sig in handled:
                loop.remove_signal_handler(sig)
            for t in [*tasks, seq]:
                await _cancel_and_wait(t, 2.0)
            if self.log is not None:
                self._flush_rows()
                self.log.close()
            self.codec.close()          # persists the signing timestamp

    # ======================================================== the result

    def _result(self, exit_code: int, reason: str, *, landed: bool = False,
                disarmed: bool = False) -> FlightResult:
        """How the flight ended, with its record committed and the counters of its parts
        (:func:`~.result.link_stats`)."""
        self._flush_rows()
        summary = self.rows.result() if len(self.rows) else None
        wps = self._waypoint_results()
        st, tr = self.state, self.tracker
        link = link_stats(
            link=self.link.stats, telemetry=st.stats, guard=tr.guard,
            out_of_order=tr.out_of_order, ticks_skipped=tr.ticks_skipped,
            codec=self.codec.stats, signing=self.codec.signing is not None,
            texts_suppressed=self.texts_suppressed, preflight_rate_hz=self.preflight.rate_hz,
            loop_delay_s=self.delay.loop_delay_s, loop_delay_max_s=self.delay.loop_delay_max_s)
        return FlightResult(exit_code, reason, landed, disarmed, summary, wps,
                            self.config.log_path, list(self.latency_s), list(self.period_s),
                            self.setpoints_sent, self.setpoints_refused,
                            f"{st.system_id}/{st.component_id}", self.config.rate_hz, link,
                            list(self.resets),
                            self.autogains.result() if self.autogains is not None else {})
