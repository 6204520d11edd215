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
failsafe rules are in :mod:`ibsmc_offboard.failsafe`; this module carries them out.
Library code: nothing is printed; progress goes to ``report`` (the CLI prints it).
"""

from __future__ import annotations

import asyncio
import contextlib
import logging
import math
import signal
import time
from collections import deque
from collections.abc import Callable
from dataclasses import asdict, replace
from typing import Any, cast

from .. import __version__, publish
from ..autogains import AUTO_PARAM_DEFAULTS, AUTO_PARAMS, AutoGains, IdentifyingController
from ..autogains import setup as auto_gains_setup
from ..errors import (
    CommandRejected,
    FlightAborted,
    IbsmcError,
    LinkError,
    LinkTimeout,
)
from ..estimate import EstimateGuard
from ..failsafe import (
    EXIT_ABORTED,
    EXIT_LINK,
    HEARTBEAT_TIMEOUT_S,
    Action,
    Decision,
    FailsafeConfig,
    Supervisor,
)
from ..flightcontrol import (
    AttitudeSetpoint,
    Envelope,
    IbsmcOffboardController,
    PositionSetpoint,
)
from ..flightlog import FlightLogWriter, SummaryAccumulator
from ..geodesy import geodetic_to_ned
from ..mavlink.codec import MavCodec
from ..mavlink.commands import CommandClient, command_long
from ..mavlink.px4 import (
    MAV_COMP_ID_MISSIONPLANNER,
    CommandOutcome,
    MavCmd,
    PX4Mode,
    do_set_mode_params,
    mode_name,
)
from ..mavlink.transport import Link, UdpListenLink, open_link
from ..params import Airframe, Gains, load_airframe, load_gains
from ..vehicle import (
    AttitudeSample,
    Origin,
    PositionSample,
    VehicleState,
)
from .config import (
    CATCH_UP_S,
    DELAY_GRACE_S,
    DELAY_GRACE_WALL_S,
    DELAY_JUDGED,
    DELAY_SAMPLES_WAIT_S,
    DELAY_SETTLE_S,
    GCS_SYSTEM_ID,
    GROUND_IDLE_S,
    HEARTBEAT_CURRENT_S,
    HEARTBEAT_WAIT_S,
    INTERRUPT_SIGNALS,
    MAV_AUTOPILOT_INVALID,
    MAV_STATE_ACTIVE,
    MAX_BEHIND,
    MIN_RTT_SAMPLES,
    MSG_ATTITUDE_QUATERNION,
    MSG_ATTITUDE_TARGET,
    MSG_EXTENDED_SYS_STATE,
    MSG_GPS_GLOBAL_ORIGIN,
    MSG_HOME_POSITION,
    MSG_LOCAL_POSITION_NED,
    MSG_ODOMETRY,
    ODOMETRY_RATE_HZ,
    ORIGIN_SHIFT_MAX_M,
    ORIGIN_WAIT_S,
    PARAM_DEFAULTS,
    PARAMS,
    PREFLIGHT_STREAM_S,
    PUMP_MAX_SLEEP_S,
    RADIO_TIMESYNC_PERIOD_S,
    REBOOT_SETTLE_S,
    SIGNAL_NAMES,
    STATUS_PERIOD_S,
    TIMESYNC_PERIOD_S,
    UNUSED_STREAMS,
    WRONG_KEY_FRAMES,
    FlightConfig,
)
from .controllers import CONTROLLERS, Controller, IbsmcControl, Px4PassThrough
from .result import EXIT_LOG_INCOMPLETE, FlightResult
from .tracker import Phase, Sample, Step, Tracker

log = logging.getLogger(__name__)


# ------------------------------------------------------------------------ flight


def _resolve(fut: asyncio.Future[None]) -> None:
    if not fut.done():
        fut.set_result(None)


async def _cancel_and_wait(task: asyncio.Task[Any], timeout_s: float = 5.0) -> None:
    """Cancel ``task`` and wait (bounded) for it to finish; its outcome is dropped."""
    if not task.done():
        task.cancel()
    await asyncio.wait({task}, timeout=timeout_s)
    if task.done() and not task.cancelled():
        task.exception()        # retrieved: no "exception was never retrieved" warning


class Flight:
    """One flight over one open link (see the module docstring)."""

    def __init__(self, config: FlightConfig, link: Link, mission: Any, airframe: Airframe,
                 gains: Gains, *, report: Callable[[str], None] | None = None) -> None:
        self.config = config
        self.link = link
        self.mission = mission
        self.airframe = airframe
        self.gains = gains
        self.report = report or (lambda text: log.info("%s", text))
        own_sys, own_comp, self._own_type = config.own_ids(None)
        self.codec = MavCodec(own_sys, own_comp, signing=config.signing_config())
        self.state = VehicleState(system_id=config.system_id,
                                  signed_state=self.codec.signing is not None,
                                  pin_signed_only=self.codec.signing is not None
                                  and self.codec.signing.config.require)
        self._unsigned_hb_warned = False
        self._pos_ok: PositionSample | None = None     # the last sample the guard passed
        self._says: deque[tuple[float, str]] = deque()  # vehicle texts reported, last 1 s
        self._skipped = 0                 # control ticks skipped in a row (a backlog)
        self.ticks_skipped = 0
        self.texts_suppressed = 0
        self.commands = CommandClient(
            lambda req: self._send(command_long(self.codec.mav, req)),
            timeout_s=config.command_timeout_s, retries=config.command_retries,
            own_system=own_sys, wake=self._wake_pump)
        # the loop delay by TIMESYNC (PX4 answers each request with its ts1 and its own
        # boot time in tc1): ts1 -> vehicle time of the newest sample when it was sent
        self._ts_sent: dict[int, float] = {}
        self._ts_last_ns = 0
        self._ts_last_vehicle = -math.inf
        self._ts_period_s = RADIO_TIMESYNC_PERIOD_S if config.radio_baud() > 0 \
            else TIMESYNC_PERIOD_S
        self.delays_s: deque[tuple[float, float]] = deque(maxlen=20_000)  # (tc1 s, delay s)
        self._delay_over_since: tuple[float, float] | None = None   # (vehicle s, wall s)
        self.loop_delay_s = math.nan                       # measured before OFFBOARD
        self.loop_delay_max_s = math.nan                   # the largest in flight
        self.preflight_rate_hz = math.nan                 # setpoints/s before OFFBOARD
        self._waiters: list[asyncio.Future[None]] = []
        self.supervisor = Supervisor(FailsafeConfig(
            telemetry_timeout_s=config.telemetry_timeout_s,
            stale_action=Action.LAND if config.failsafe == "land" else Action.HOLD,
            battery_min_pct=config.battery_min_pct, tracking_error_max_m=config.max_error_m),
            mode_name=mode_name)
        self._decision_fut: asyncio.Future[Decision] | None = None
        # a vehicle reboot (docs/reliability.md E3): the decision, set once, and its event
        self._reboot: Decision | None = None
        self._reboot_seen = asyncio.Event()
        self._reboots_noted = 0
        self._failsafe_rows = 0
        # the pure core: phase, estimate guard, reference, touchdown, waypoints
        self.params: dict[str, float] = {}
        self.tracker = Tracker(self.supervisor, rate_hz=config.rate_hz, params=self.params,
                               controller_name=config.controller)
        self._last_send_wall: float | None = None
        self._last_status_s = -math.inf
        self._last_hb_wall = -math.inf
        self._last_hb_vehicle = -math.inf
        self._pump_wake: asyncio.Future[None] | None = None
        self._reported_texts = 0
        # planning and control
        self.plan: Any = None
        #: the IB-SMC law (None: PX4 flies its own position loop); the gain design sets
        #: its gains before takeoff
        self.controller: IbsmcOffboardController | None = None
        self.hover_thrust_norm = airframe.hover_thrust_norm
        #: the local origin the waypoints are projected about, and why the flight must
        #: not start when it moved before the vehicle was armed
        self.origin: Origin | None = None
        self._origin_error: str | None = None
        # rows waiting for a heartbeat to confirm OFFBOARD (_commit_rows), and the vehicle
        # time of the newest heartbeat that showed the mode this flight engaged
        self._pending_rows: deque[dict[str, Any]] = deque()
        self._mode_ok_s = -math.inf
        # records
        self.log: FlightLogWriter | None = None
        # constant memory for a flight of any length (soak): the summary accumulates, the
        # latency and period samples keep the latest 20,000 (400 s at 50 Hz)
        self.rows = SummaryAccumulator()
        self.latency_s: deque[float] = deque(maxlen=20_000)
        self.period_s: deque[float] = deque(maxlen=20_000)
        self.setpoints_sent = 0
        self.setpoints_refused = 0
        self.last_setpoint: AttitudeSetpoint | PositionSetpoint | None = None
        self.autogains: AutoGains | None = None
        if config.auto_gains and CONTROLLERS[config.controller].designs_gains:
            self.autogains = AutoGains(airframe.motor_time_constant_s, config.rate_hz,
                                       report=self.report)

    @property
    def streaming(self) -> bool:
        """Setpoints go out (the tracker's; a decision stops them at once)."""
        return self.tracker.streaming

    @streaming.setter
    def streaming(self, on: bool) -> None:
        self.tracker.streaming = on

    @property
    def _watch(self) -> bool:
        """The failsafe rules are active (the setpoint stream has started)."""
        return self.tracker.watch

    @_watch.setter
    def _watch(self, on: bool) -> None:
        self.tracker.watch = on

    @property
    def guard(self) -> EstimateGuard:
        return self.tracker.guard

    @property
    def resets(self) -> list[dict[str, float]]:
        return self.tracker.resets

    # ================================================================== I/O plumbing

    def _send(self, msg: Any) -> None:
        self.link.send(self.codec.encode(msg))

    def _notify(self) -> None:
        waiters, self._waiters = self._waiters, []
        for w in waiters:
            if not w.done():
                w.set_result(None)

    async def _until(self, predicate: Callable[[], bool], timeout_s: float, what: str) -> None:
        """Wait (monotonic ``timeout_s``) until ``predicate()`` holds after some update."""
        deadline = time.monotonic() + timeout_s
        loop = asyncio.get_running_loop()
        while not predicate():
            remaining = deadline - time.monotonic()
            if remaining <= 0:
                raise LinkTimeout(f"timed out after {timeout_s:.1f} s waiting for {what}")
            # a plain future and a timer, not asyncio.wait_for: on Python 3.11 wait_for
            # loses a cancellation that arrives as its future completes, and _notify
            # completes these futures on every datagram
            fut: asyncio.Future[None] = loop.create_future()
            self._waiters.append(fut)
            timer = loop.call_later(min(remaining, 0.1), _resolve, fut)
            try:
                await fut
            finally:
                timer.cancel()

    async def _reader(self) -> None:
        state = self.state
        while True:
            data = await self.link.recv()
            # the arrival is when the event loop read the datagram: with a fleet the other
            # vehicles' work since then counts in the latency (and in the telemetry age)
            now = time.monotonic()
            t = self.link.last_arrival_s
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
            for msg in self.codec.decode(data, datagram=self.link.datagram):
                kind = state.update(msg, t)
                if state.stats.reboots != self._reboots_noted:
                    self._on_reboot()
                if state.stats.unsigned_heartbeats and not self._unsigned_hb_warned:
                    self._unsigned_hb_warned = True
                    self.report("warning: an unsigned HEARTBEAT with the vehicle's ids "
                                "(the vehicle signs): ignored, as every unsigned frame "
                                "from now on (counted in telemetry_unsigned_ignored)")
                if kind is None:
                    continue
                if self._reboot is not None and kind not in ("COMMAND_ACK", "STATUSTEXT"):
                    continue    # the new boot's telemetry: nothing of it is flown on
                if kind == "LOCAL_POSITION_NED":
                    self._on_position(t)
                elif kind == "COMMAND_ACK":
                    self.commands.on_ack(msg, t)
                elif kind in ("GPS_GLOBAL_ORIGIN", "HOME_POSITION"):
                    self._check_origin()
                elif kind == "TIMESYNC":
                    self._on_timesync(msg)
                elif kind in ("HEARTBEAT", "ATTITUDE_QUATERNION"):
                    if kind == "HEARTBEAT":
                        self._on_mode(state.heartbeat)
                    self._supervise(t)
                elif kind == "STATUSTEXT":
                    st = state.statustexts[-1]
                    if st.severity <= 4:
                        self._vehicle_says(st.text, t)
            self._notify()
            # recv() does not suspend while datagrams are queued: yield, or a backlog
            # would starve the watchdogs, the command retries and the failsafe handling
            await asyncio.sleep(0)

    def _on_mode(self, hb: Any) -> None:
        """A heartbeat still showing the mode this flight engaged confirms the rows up to
        the telemetry it came with as flown by this flight."""
        expected = self.supervisor.expected_mode
        if hb is not None and expected is not None \
                and hb.custom_mode & 0xFFFF0000 == expected and hb.vehicle_time_s > self._mode_ok_s:
            self._mode_ok_s = hb.vehicle_time_s
            self._commit_rows(self._mode_ok_s)

    def _vehicle_says(self, text: str, now: float) -> None:
        """Report a vehicle's warning, at most 5 a second and each text once a second:
        the report goes to a terminal or a pipe, whose writes block the event loop (a
        flood of STATUSTEXT, genuine or forged, once stalled the control loop)."""
        window = self._says
        while window and now - window[0][0] > 1.0:
            window.popleft()
        if len(window) >= 5 or any(t == text for _, t in window):
            self.texts_suppressed += 1
            return
        window.append((now, text))
        self.report(f"vehicle says: {text}")

    def _send_heartbeat(self, now: float, vehicle_s: float) -> None:
        self._send(self.codec.mav.heartbeat_encode(
            self._own_type, MAV_AUTOPILOT_INVALID, 0, 0, MAV_STATE_ACTIVE))
        self._last_hb_wall, self._last_hb_vehicle = now, vehicle_s

    def _take_identity(self) -> None:
        """Once the vehicle is pinned: send as its onboard controller (its system id)."""
        sysid, compid, _ = self.config.own_ids(self.state.system_id)
        self.codec.mav.srcSystem, self.codec.mav.srcComponent = sysid, compid
        self.commands.own_system = sysid

    async def _heartbeat(self) -> None:
        """Our heartbeat at 1 Hz of wall time; at 1 Hz of vehicle time when that runs
        faster (sent from the position handler, :meth:`_on_position`)."""
        while True:
            now = time.monotonic()
            if now - self._last_hb_wall >= 1.0:
                pos = self.state.position
                self._send_heartbeat(now, pos.time_s if pos is not None else -math.inf)
            await asyncio.sleep(max(0.0, self._last_hb_wall + 1.0 - time.monotonic()))

    def _wake_pump(self) -> None:
        if self._pump_wake is not None and not self._pump_wake.done():
            self._pump_wake.set_result(None)

    def _pump_deadline(self, now: float) -> float:
        """When :meth:`_pump` must run next: a command retry, or the moment the latest
        position or heartbeat would be stale (the supervisor's clock-driven rules)."""
        wake = now + PUMP_MAX_SLEEP_S
        cmd = self.commands.next_deadline()
        if cmd is not None:
            wake = min(wake, cmd)
        if self._watch:
            st, limit = self.state, self.config.telemetry_timeout_s
            if st.position is not None:
                wake = min(wake, st.position.arrival_s + limit)
            if st.heartbeat is not None:
                wake = min(wake, st.heartbeat.arrival_s + max(HEARTBEAT_TIMEOUT_S, limit))
        return wake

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

    def _retry_allowed(self, mode: int) -> Callable[[float], bool]:
        """The gate of a failsafe mode command (:meth:`_failsafe_mode`): it is resent
        only once a heartbeat newer than its last transmission shows the vehicle still
        in the mode this flight engaged: a retry from a stale picture of the vehicle
        could reach it after PX4 (or the pilot) had chosen a mode of its own, and
        override it."""
        def allow(sent: float) -> bool:
            hb = self.state.heartbeat
            return not (hb is None or hb.arrival_s <= sent
                        or self._px4_own_mode(mode) is not None)
        return allow

    async def command(self, command: int, params: tuple[float, ...], what: str
                      ) -> CommandOutcome:
        """Send a COMMAND_LONG with retries; CommandRejected (with the STATUSTEXT reason)
        unless ACCEPTED, LinkTimeout if never acknowledged."""
        sysid, compid = self.state.system_id, self.state.component_id
        assert sysid is not None and compid is not None
        now = time.monotonic()

        async def reason() -> str:
            text = self.state.recent_statustext(now - 0.05)
            # PX4 gives a refused mode change's reason only to component 190
            # (Commander.cpp, DO_SET_MODE: printRejectMode for MAV_COMP_ID_MISSIONPLANNER):
            # as the onboard controller, waiting for one only delays the next step
            texts = command != MavCmd.DO_SET_MODE \
                or self.codec.component_id == MAV_COMP_ID_MISSIONPLANNER
            if not text and texts:   # PX4 may send the reason just after the ack
                with contextlib.suppress(LinkTimeout):
                    await self._until(lambda: bool(self.state.recent_statustext(now - 0.05)),
                                      0.3, "a STATUSTEXT")
                text = self.state.recent_statustext(now - 0.05)
            return text

        return await self.commands.call(command, params, sysid, compid, what, now,
                                        reason=reason)

    async def set_mode(self, mode: PX4Mode, what: str) -> CommandOutcome:
        return await self.command(MavCmd.DO_SET_MODE, do_set_mode_params(mode), what)

    # ================================================================== supervision

    def _supervise(self, now: float) -> None:
        if not self._watch:
            return
        d = self.supervisor.check(self.state, now)
        if d is not None:
            self._trigger(d)

    def _trigger(self, d: Decision) -> None:
        if d.action != Action.CONTROLLED_LAND:
            self.streaming = False      # stop at once, before anything else runs
        if self._decision_fut is not None and not self._decision_fut.done():
            self._decision_fut.set_result(d)
        elif self._decision_fut is not None:
            # a later, escalating decision (e.g. second Ctrl-C): new future
            loop = asyncio.get_running_loop()
            self._decision_fut = loop.create_future()
            self._decision_fut.set_result(d)

    def _on_sigint(self, what: str = "Ctrl-C") -> None:
        self._trigger(self.supervisor.interrupt(what))

    def _on_reboot(self) -> None:
        """The vehicle rebooted (``state.last_reboot``): stop for good at once, before or
        during the flight, whatever was being done. Streaming stops, every command in
        flight (a Hold being retried, a pre-flight SET_MESSAGE_INTERVAL) is withdrawn,
        and nothing is sent to the vehicle again: no OFFBOARD, no arming (E3)."""
        self._reboots_noted = self.state.stats.reboots
        ev = self.state.last_reboot
        if self._reboot is not None or ev is None:
            return              # the first reboot ends the flight; a later one adds nothing
        engaged = self.supervisor.expected_mode is not None or self.supervisor.in_flight
        self._reboot = self.supervisor.rebooted(ev.from_s, ev.to_s, engaged=engaged)
        self.streaming = False
        self.commands.withdraw_all()
        self._reboot_seen.set()
        self._trigger(self._reboot)

    def interrupt(self, what: str = "Ctrl-C") -> None:
        """A Ctrl-C (or SIGTERM, SIGHUP) delivered by a caller that owns the signals (the
        fleet; ``handle_sigint`` False): the first asks for a controlled landing, the
        second for Hold."""
        self._on_sigint(what)

    # ================================================================== control tick

    def _on_position(self, t_arrival: float) -> None:
        pos = self.state.position
        assert pos is not None
        tv = pos.time_s
        tr = self.tracker
        adm = tr.admit(pos, engaged=self.supervisor.expected_mode is not None)
        if adm.decision is not None:
            self._trigger(adm.decision)
        if adm.note is not None:
            self.report(adm.note)
        if adm.position is None:
            # a held or refused sample is not an estimate: nothing downstream (the
            # supervisor's geofence, the controller) sees it, and its age keeps running
            self.state.position = self._pos_ok
            self._supervise(t_arrival)
            return
        self.state.position = self._pos_ok = adm.position
        self._supervise(t_arrival)
        if tr.streaming and not self._behind():
            dt = tr.due(tv)
            if dt is not None:
                self._tick(dt, t_arrival)
        if tv - self._last_hb_vehicle >= 1.0:   # vehicle time running faster than the wall
            self._send_heartbeat(t_arrival, tv)
        if tv - self._ts_last_vehicle >= self._ts_period_s and self.link.backlog == 0:
            # only from the newest sample: one taken from a backlog (this process fell
            # behind, see _behind) measures the backlog, which the control skips
            self._send_timesync(tv)

    def _behind(self) -> bool:
        """True while received datagrams wait in the link's inbox (this process fell
        behind the telemetry, e.g. starved of CPU): the control then runs on the newest
        sample only, instead of on each stale one in turn, which added the backlog to
        the loop delay (2.5 s of vehicle time in a soak on a loaded machine, and the
        vehicle diverged). At most MAX_BEHIND samples in a row are skipped."""
        if self.link.backlog > 0 and self._skipped < MAX_BEHIND:
            self._skipped += 1
            self.ticks_skipped += 1
            return True
        self._skipped = 0
        return False

    def _sample(self, pos: PositionSample | None = None, att: AttitudeSample | None = None
                ) -> Sample:
        st = self.state
        pos = pos if pos is not None else st.position
        assert pos is not None
        return Sample(pos, att if att is not None else st.attitude, st.landed_state,
                      st.attitude_target)

    def _tick(self, dt: float, t_arrival: float) -> None:
        """One control update (:meth:`Tracker.control`): its setpoint sent at once, then
        its row and decisions."""
        st = self.state
        step = self.tracker.control(self._sample(), dt)
        if step is None:
            return
        if step.command is None:            # refused by the envelope check: not sent
            self.setpoints_refused += 1
            for d in step.decisions:
                self._trigger(d)
            return
        pos = st.position
        assert pos is not None
        self._send(step.command.message(self.codec.mav, pos.time_boot_ms,
                                        st.system_id or 0, st.component_id or 0))
        t_out = time.monotonic()
        self.latency_s.append(t_out - t_arrival)
        if self._last_send_wall is not None:
            self.period_s.append(t_out - self._last_send_wall)
        self._last_send_wall = t_out
        self.setpoints_sent += 1
        self.last_setpoint = step.command.setpoint
        self._after_step(pos, step)

    def _after_step(self, pos: PositionSample, step: Step) -> None:
        """A step's row logged (once confirmed, :meth:`_commit_rows`), its decisions
        carried out, the status published to the ground station, its notes reported."""
        assert step.row is not None
        self._pending_rows.append(step.row)
        self._commit_rows(self._mode_ok_s if self.supervisor.expected_mode is not None
                          else math.inf)
        for d in step.decisions:
            self._trigger(d)
        if pos.time_s - self._last_status_s >= STATUS_PERIOD_S:
            self._last_status_s = pos.time_s
            # one datagram for the lot: each send wakes the vehicle's process
            msgs = publish.status_messages(self.codec.mav, pos.time_boot_ms, step.phase,
                                           step.error, step.desired)
            self.link.send(b"".join(self.codec.encode(m) for m in msgs))
        for note in step.notes:
            self.report(note)

    # ------------------------------------------------------------------ the record

    def _commit_rows(self, upto_s: float) -> None:
        """Log and count the rows up to vehicle time ``upto_s``. Once OFFBOARD is engaged
        a row waits for a heartbeat newer than it that still shows OFFBOARD (PX4 sends it
        at 1 Hz): until then PX4 may already fly a mode of its own, and the row is not
        known to be tracking (:meth:`_flush_rows`)."""
        q = self._pending_rows
        while q and float(q[0]["time_s"]) <= upto_s:
            self._commit(q.popleft())

    def _flush_rows(self) -> None:
        """The flight ends: the rows still waiting are committed; if PX4 has left OFFBOARD
        for a mode of its own (a takeover, its failsafe), those newer than the last
        heartbeat showing OFFBOARD were flown by PX4, not tracked: they are logged as
        ``failsafe``."""
        taken = self._px4_own_mode() is not None
        for row in self._pending_rows:
            if taken and float(row["time_s"]) > self._mode_ok_s \
                    and row["phase"] in ("takeoff", "track", "hold", "land"):
                row["phase"] = "failsafe"
            self._commit(row)
        self._pending_rows.clear()

    def _commit(self, row: dict[str, Any]) -> None:
        if self.log is not None:
            self.log.write(row)
        self.rows.add(row)
        self.tracker.waypoints.see(row)

    # ================================================================== the sequence

    async def _connect(self) -> None:
        cfg = self.config
        self.report(f"waiting for a PX4 heartbeat on {cfg.connect}")
        if cfg.identity == "gcs":
            self.report("warning: --identity gcs: ibsmc-fly says it is a ground station "
                        f"({GCS_SYSTEM_ID}/{self.codec.component_id}, type 6); PX4 takes its "
                        "heartbeat for the ground-station link, so a real ground station's "
                        "loss goes unseen (NAV_DLL_ACT) while it runs")
        # send our heartbeat first: PX4 (and a udpout/tcp peer) learns where we are
        self._send_heartbeat(time.monotonic(), -math.inf)
        st = self.codec.stats
        # frames keep failing their signature and none passes: the other key (said at
        # once, not after the whole timeout)
        def wrong_key() -> bool:
            # another key, or (signing required) a vehicle that does not sign: no signed
            # heartbeat will ever pin it, so say so as soon as its frames show it
            return (self.codec.signing is not None and st.signed_ok == 0
                    and (st.signature_failures >= WRONG_KEY_FRAMES
                         or (self.codec.signing.config.require
                             and st.rejected_unsigned >= WRONG_KEY_FRAMES)))

        try:
            await self._until(lambda: self.state.heartbeat is not None or wrong_key(),
                              cfg.timeout_s, "a PX4 heartbeat")
            if self.state.heartbeat is None:
                self._signing_mismatch()
        except LinkTimeout:
            raise LinkTimeout(f"no PX4 heartbeat on {cfg.connect} within "
                              f"{cfg.timeout_s:.0f} s") from None
        hb = self.state.heartbeat
        assert hb is not None
        self._take_identity()
        self._send_heartbeat(time.monotonic(), -math.inf)
        self.report(f"PX4 autopilot {self.state.system_id}/{self.state.component_id}: "
                    f"{mode_name(hb.custom_mode)}, {'armed' if hb.armed else 'disarmed'}; "
                    f"ibsmc-fly is {self.codec.system_id}/{self.codec.component_id} "
                    f"({'onboard controller' if cfg.identity == 'onboard' else 'GCS'})")
        if hb.armed:
            raise FlightAborted("the vehicle is already armed: refusing to take over a "
                                "flight in progress")
        # a UDP listener replies to the peer last heard: from now on only the vehicle's
        # address is heard, so a stranger on the port can neither feed the flight nor
        # divert its setpoints (docs/reliability.md A1, fuzzing from another address)
        if isinstance(self.link, UdpListenLink):
            self.link.lock_peer()

    async def _set_intervals(self) -> None:
        """The streams the flight needs at its rates, and the onboard-mode defaults it does
        not use switched off: PX4's onboard link sends about 400 messages/s by default,
        about 16 kB/s, more than a 57600-baud radio carries (docs/math.md §7) and a large share of
        a companion computer's CPU; the flight needs about 120 messages/s."""
        rate = self.config.rate_hz
        wanted: list[tuple[int, float]] = [
            (MSG_LOCAL_POSITION_NED, rate), (MSG_ATTITUDE_QUATERNION, rate),
            (MSG_EXTENDED_SYS_STATE, 10.0), (MSG_ODOMETRY, ODOMETRY_RATE_HZ)]
        kind = CONTROLLERS[self.config.controller]
        if kind.attitude_target_hz is not None:     # what PX4 flies, for the log
            wanted.append((MSG_ATTITUDE_TARGET, kind.attitude_target_hz))
        elif self.autogains is not None:     # what PX4 flies, for the identification
            wanted.append((MSG_ATTITUDE_TARGET, rate))
        else:
            wanted.append((MSG_ATTITUDE_TARGET, -1.0))
        wanted += [(msg_id, -1.0) for msg_id in UNUSED_STREAMS]
        for msg_id, hz in wanted:
            interval_us = 1e6 / hz if hz > 0 else -1.0
            what = f"SET_MESSAGE_INTERVAL {msg_id} " + (f"at {hz:.0f} Hz" if hz > 0 else "off")
            try:
                await self.command(MavCmd.SET_MESSAGE_INTERVAL, (float(msg_id), interval_us),
                                   what)
            except (CommandRejected, LinkTimeout) as exc:
                if isinstance(exc, LinkTimeout):
                    self._signing_mismatch()
                if hz > 0:      # a stream we need; one we switch off may not exist at all
                    self.report(f"warning: {what} not set: {exc}")

    def _signing_mismatch(self) -> None:
        """A command went unanswered: when the two sides disagree on signing, say so at
        once (LinkError) instead of waiting out every command of the preflight."""
        st = self.codec.stats
        if self.codec.signing is None and st.signed_unverified > 0:
            raise LinkError("the vehicle signs its MAVLink messages and does not answer "
                            "unsigned commands: give --signing-key with its key")
        if self.codec.signing is not None and st.rejected_unsigned > 0 and st.signed_ok == 0:
            raise LinkError("the vehicle's messages are unsigned and it does not answer: "
                            "provision the key (ibsmc-gcs --setup-signing) or fly without "
                            "--signing-key")
        if self.codec.signing is not None and st.signature_failures > 0 and st.signed_ok == 0:
            raise LinkError("the vehicle signs with another key (every signature failed): "
                            "check --signing-key")

    async def _read_params(self) -> None:
        cfg = self.config
        sysid, compid = self.state.system_id or 0, self.state.component_id or 0
        names = PARAMS + (AUTO_PARAMS if self.autogains is not None else ())
        for name in names:
            got = False
            for _ in range(cfg.command_retries + 1):
                self._send(self.codec.mav.param_request_read_encode(
                    sysid, compid, name.encode(), -1))
                with contextlib.suppress(LinkTimeout):
                    await self._until(lambda n=name: n in self.state.params,  # type: ignore[misc]
                                      cfg.command_timeout_s, f"parameter {name}")
                    got = True
                    break
            if got:
                self.params[name] = self.state.params[name].value
            elif name in PARAM_DEFAULTS or name in AUTO_PARAMS:
                self.params[name] = PARAM_DEFAULTS.get(name) or AUTO_PARAM_DEFAULTS[name]
                self.report(f"warning: {name} not read, using PX4's default "
                            f"{PARAM_DEFAULTS[name]}")
            else:
                self.report(f"warning: {name} not read, using the airframe's hover thrust "
                            f"{self.airframe.hover_thrust_norm:.3f}")
        thr_min, thr_max = self.params["MPC_THR_MIN"], self.params["MPC_THR_MAX"]
        hover = self.params.get("MPC_THR_HOVER", self.airframe.hover_thrust_norm)
        if not (0.0 <= thr_min < hover < thr_max <= 1.0):
            raise FlightAborted(f"vehicle parameters inconsistent: MPC_THR_MIN {thr_min}, "
                                f"MPC_THR_HOVER {hover}, MPC_THR_MAX {thr_max}")
        self.hover_thrust_norm = hover
        loss_t = self.params["COM_OF_LOSS_T"]
        if 1.0 / cfg.rate_hz > loss_t / 4:
            raise FlightAborted(f"control rate {cfg.rate_hz} Hz too slow for COM_OF_LOSS_T "
                                f"{loss_t} s")
        self.report("parameters: " + ", ".join(f"{k} {v:g}" for k, v in self.params.items()))
        if self.autogains is not None:
            self.autogains.take_params(self.params)

    async def _wait_estimate(self) -> None:
        cfg = self.config
        sysid, compid = self.state.system_id or 0, self.state.component_id or 0
        deadline = time.monotonic() + cfg.timeout_s
        last_request = -math.inf
        while True:
            now = time.monotonic()
            problem = self.state.estimate_problem(now, max(cfg.telemetry_timeout_s, 0.5))
            if problem is None:
                break
            if now > deadline:
                raise LinkTimeout(f"no healthy estimate within {cfg.timeout_s:.0f} s: "
                                  f"{problem}")
            if self.state.origin is None and now - last_request > 1.0:
                last_request = now
                self._request_origin(sysid, compid)
            with contextlib.suppress(LinkTimeout):
                await self._until(lambda: False, 0.1, "estimate")
        if self.state.gps_origin is None:
            # PX4's own origin is what the waypoints must be projected about: ask for it
            # and wait (at most ORIGIN_WAIT_S) before falling back to home moved back
            deadline = time.monotonic() + ORIGIN_WAIT_S
            while self.state.gps_origin is None and time.monotonic() < deadline:
                self._request_origin(sysid, compid)
                with contextlib.suppress(LinkTimeout):
                    await self._until(lambda: self.state.gps_origin is not None, 0.5,
                                      "GPS_GLOBAL_ORIGIN")
        origin = self.state.origin
        assert origin is not None
        self.origin = origin
        if origin.source != "GPS_GLOBAL_ORIGIN":
            home, ned = self.state.home, self.state.home_ned
            assert home is not None and ned is not None
            self.report(f"warning: no GPS_GLOBAL_ORIGIN within {ORIGIN_WAIT_S:g} s: the local "
                        f"origin is HOME_POSITION ({home.lat_deg:.7f}, {home.lon_deg:.7f}, "
                        f"{home.alt_m:.2f} m) moved back by its local x, y, z ({ned[0]:+.2f}, "
                        f"{ned[1]:+.2f}, {ned[2]:+.2f}) m")
        self.report(f"local origin ({origin.source}): {origin.lat_deg:.7f}, "
                    f"{origin.lon_deg:.7f}, {origin.alt_m:.2f} m")

    def _request_origin(self, sysid: int, compid: int) -> None:
        for msg_id in (MSG_GPS_GLOBAL_ORIGIN, MSG_HOME_POSITION):
            self._send(self.codec.mav.command_long_encode(
                sysid, compid, MavCmd.REQUEST_MESSAGE, 0, float(msg_id), 0, 0, 0, 0, 0, 0))

    def _origin_shift_m(self) -> float:
        """How far (m, 3-D) the vehicle's local origin now is from the one the waypoints
        were projected about (0 before the plan)."""
        now, used = self.state.origin, self.origin
        if now is None or used is None:
            return 0.0
        n, e, d = geodetic_to_ned(now.lat_deg, now.lon_deg, now.alt_m, used.lat_deg,
                                  used.lon_deg, used.alt_m)
        return math.sqrt(n * n + e * e + d * d)

    def _check_origin(self) -> None:
        """PX4 reset its EKF origin (a new GPS_GLOBAL_ORIGIN, or home's implied origin
        moved): the local frame the waypoints were projected in is gone. Before takeoff
        the flight refuses (no OFFBOARD, no arming); once streaming it stops and hands
        the vehicle to Hold (or Land, ``--failsafe``), which holds where it is."""
        shift = self._origin_shift_m()
        if shift <= ORIGIN_SHIFT_MAX_M:
            return
        now = self.state.origin
        assert now is not None and self.origin is not None
        why = (f"the local origin moved {shift:.2f} m ({self.origin.source} -> "
               f"{now.source}: PX4 reset its EKF origin); the waypoints were projected about "
               "the old one")
        if self._watch:
            self._trigger(Decision(self.supervisor.config.stale_action, why + ": stopped",
                                   "origin", EXIT_ABORTED))
        else:
            self._origin_error = why

    def _make_plan(self) -> None:
        from ..mission import plan as make_plan

        origin = self.origin
        pos = self.state.position
        att = self.state.attitude
        assert origin is not None and pos is not None and att is not None
        # a step before the flight is not a frame change to fly in: the flight's frame
        # is PX4's (the waypoints are projected about PX4's origin)
        pos = self.state.position = self.tracker.fold_offset(pos)
        self.plan = make_plan(self.mission, origin.lat_deg, origin.lon_deg, origin.alt_m,
                              start_ned=pos.p_ned, start_yaw_rad=att.yaw_rad)
        wps = [(str(w[0]), float(w[1]), float(w[2]), float(w[3]))
               for w in self.plan.waypoints_ned]
        radii = [float(w.blend_radius_m) + self.config.waypoint_radius_m
                 for w in self.mission.waypoints]
        envelope = self._envelope()
        self.supervisor.config = FailsafeConfig(
            telemetry_timeout_s=self.config.telemetry_timeout_s,
            stale_action=self.supervisor.config.stale_action,
            geofence_radius_m=envelope.geofence_radius_m,
            height_max_m=envelope.height_max_m,
            battery_min_pct=self.config.battery_min_pct,
            tracking_error_max_m=self.config.max_error_m)
        control: Controller
        if CONTROLLERS[self.config.controller].designs_gains:
            self.controller = IbsmcOffboardController(
                self.gains.translational, self.airframe, envelope,
                self.hover_thrust_norm, estimate_hover=self.config.estimate_hover)
            if self.autogains is not None:
                self.controller = cast(IbsmcOffboardController, IdentifyingController(
                    self.controller, self.autogains, lambda: (
                        self.state.attitude_target, self.state.attitude), self._auto_done))
            control = IbsmcControl(self.controller)
        else:
            control = Px4PassThrough(self.hover_thrust_norm, self.airframe.weight_n)
        self.tracker.plan(self.plan.trajectory, pos, att.yaw_rad, wps, radii,
                          envelope=envelope, controller=control,
                          descent_speed_m_s=float(self.mission.descent_speed_m_s),
                          hover_thrust_norm=self.hover_thrust_norm)
        self.report(f"plan: {len(wps)} waypoints, {self.plan.duration_s:.1f} s, peak "
                    f"{self.plan.peak_speed_m_s:.2f} m/s, {self.plan.peak_accel_m_s2:.2f} m/s^2, "
                    f"{self.plan.peak_tilt_deg:.1f} deg")

    def _envelope(self) -> Envelope:
        lim = self.mission.limits
        tilt_deg = min(float(lim.max_tilt_deg), self.params.get("MPC_TILTMAX_AIR", 45.0))
        return Envelope(
            tilt_max_rad=math.radians(tilt_deg),
            thrust_min_norm=self.params.get("MPC_THR_MIN", 0.12),
            thrust_max_norm=self.params.get("MPC_THR_MAX", 1.0),
            speed_max_m_s=float(lim.max_speed_m_s) * 1.5 + 0.5,
            accel_max_m_s2=max(10.0, 2.0 * float(lim.max_accel_m_s2)),
            geofence_radius_m=float(lim.geofence_radius_m),
            height_max_m=float(lim.max_height_m))

    def _open_log(self) -> None:
        if self.config.log_path is None:
            return
        origin = self.origin
        meta = {
            "type": "ibsmc-flight-log", "version": 1, "software": __version__,
            "mission": str(self.config.mission),
            "mission_name": self.mission.name,
            "origin": asdict(origin) if origin is not None else None,
            "waypoints_ned": [{"name": n, "north_m": a, "east_m": b, "down_m": c}
                              for n, a, b, c in self.tracker.waypoints.waypoints],
            "start_ned": list(self.tracker.idle_p),
            "airframe": asdict(self.airframe), "gains": asdict(self.gains),
            "controller": self.config.controller, "rate_hz": self.config.rate_hz,
            "params": self.params, "vehicle_system_id": self.state.system_id,
            "plan": {"duration_s": self.plan.duration_s,
                     "peak_speed_m_s": self.plan.peak_speed_m_s,
                     "peak_accel_m_s2": self.plan.peak_accel_m_s2,
                     "peak_tilt_deg": self.plan.peak_tilt_deg},
            "time_s": "vehicle time since boot, s (time_boot_ms / 1000)",
        }
        self.log = FlightLogWriter(self.config.log_path, meta,
                                   on_error=self._log_failed).open()

    def _log_failed(self, exc: OSError) -> None:
        """A flight-log write failed (a full disk): said once; the flight goes on, rows
        wait in a bounded buffer (:class:`FlightLogWriter`) and the exit code tells."""
        self.report(f"warning: the flight log cannot be written ({exc.strerror or exc}): "
                    "flying on, rows kept in memory for the end of the flight")

    # ------------------------------------------------------------------ loop delay

    def _send_timesync(self, tv: float) -> None:
        """A TIMESYNC request (tc1 0, ts1 unique): PX4 answers at once with the same ts1
        and its boot time in tc1 (mavlink_timesync.cpp ``MavlinkTimesync::handle_message``),
        so each answer names the request it answers and says in vehicle time when the
        request arrived. ``tv``: the newest sample's vehicle time when it is sent."""
        ts1 = max(time.monotonic_ns(), self._ts_last_ns + 1)
        self._ts_last_ns, self._ts_last_vehicle = ts1, tv
        self._ts_sent[ts1] = tv
        if len(self._ts_sent) > 64:              # unanswered ones are forgotten
            del self._ts_sent[next(iter(self._ts_sent))]
        self._send(self.codec.mav.timesync_encode(0, ts1))

    def _on_timesync(self, msg: Any) -> None:
        """An answer: the loop delay is PX4's receipt time (tc1) minus the vehicle time of
        the newest sample ibsmc-fly held when it sent the request, the delay a setpoint
        computed then would have had (the sample's age on arrival, the processing, the
        uplink), in vehicle time. Requests of PX4's own (tc1 0) and answers to another
        client (a ts1 we never sent) are ignored. In flight a delay over what the gains
        tolerate for longer than DELAY_GRACE_S stops the flight (Hold, or Land)."""
        tc1, ts1 = int(msg.tc1), int(msg.ts1)
        sent = self._ts_sent.pop(ts1, None) if tc1 > 0 else None
        if sent is None:
            return
        t_vehicle = tc1 / 1e9
        delay = t_vehicle - sent
        if not -0.05 < delay < 60.0:             # another boot's clock, or a forged answer
            return
        delay = max(0.0, delay)
        self.delays_s.append((t_vehicle, delay))
        limit = self.gains.loop_delay_max_s
        # judged before OFFBOARD by _check_loop_delay; watched from arming on
        if not (self.supervisor.in_flight and self.streaming and self.config.delay_check
                and limit is not None):
            return
        self.loop_delay_max_s = delay if not math.isfinite(self.loop_delay_max_s) \
            else max(self.loop_delay_max_s, delay)
        if delay <= limit:
            self._delay_over_since = None
            return
        now = time.monotonic()
        if self._delay_over_since is None:
            self._delay_over_since = (t_vehicle, now)
            return
        since_v, since_wall = self._delay_over_since
        if t_vehicle - since_v >= DELAY_GRACE_S and now - since_wall >= DELAY_GRACE_WALL_S:
            self._trigger(Decision(
                self.supervisor.config.stale_action,
                f"loop delay {delay * 1e3:.0f} ms (TIMESYNC, vehicle time) over the "
                f"{limit * 1e3:.0f} ms the gains {self.gains.name!r} tolerate for "
                f"{t_vehicle - since_v:.1f} s: stopped", "delay", EXIT_LINK))

    def _newest_delays_within(self, limit: float) -> bool:
        """The newest DELAY_JUDGED answers, all since the stream began, all within
        ``limit``."""
        newest = list(self.delays_s)[-DELAY_JUDGED:]
        return len(newest) == DELAY_JUDGED and all(
            t >= self.tracker.stream_start_s and d <= limit for t, d in newest)

    def _check_loop_delay(self) -> None:
        """The loop delay, measured before OFFBOARD by TIMESYNC, against what the gains
        tolerate: FlightAborted (nothing armed yet) when the median of the answers
        exceeds the gains' ``loop_delay_max_s`` unless ``delay_check`` is off; a warning
        above half. The answers judged are the newest DELAY_JUDGED since the setpoint
        stream began (the loop closed, as it will fly), when there are enough of them,
        else all."""
        start = self.tracker.stream_start_s
        delays = sorted(d for t, d in list(self.delays_s)[-DELAY_JUDGED:] if t >= start)
        if len(delays) < MIN_RTT_SAMPLES:
            delays = sorted(d for _, d in self.delays_s)
        if len(delays) < MIN_RTT_SAMPLES:
            self.report(f"loop delay: not measured ({len(delays)} TIMESYNC answers)")
            return
        delay = delays[len(delays) // 2]
        self.loop_delay_s = delay
        limit = self.gains.loop_delay_max_s
        tolerated = f"; the gains tolerate {limit * 1e3:.0f} ms" if limit is not None else ""
        self.report(f"loop delay: {delay * 1e3:.0f} ms of vehicle time (TIMESYNC, median of "
                    f"{len(delays)}, max {delays[-1] * 1e3:.0f} ms){tolerated}")
        if limit is None:
            return
        if delay > limit:
            msg = (f"loop delay {delay * 1e3:.0f} ms exceeds the {limit * 1e3:.0f} ms the "
                   f"gains {self.gains.name!r} tolerate (their loop_delay_max_s): over a "
                   "slow radio fly --gains configs/gains_radio.yaml")
            if self.config.delay_check:
                raise FlightAborted(msg + " (--no-delay-check flies anyway)")
            self.report(f"warning: {msg} (--no-delay-check: flying anyway)")
        elif delay > 0.5 * limit:
            self.report(f"warning: loop delay {delay * 1e3:.0f} ms is over half of the "
                        f"{limit * 1e3:.0f} ms the gains {self.gains.name!r} tolerate")

    def _check_control_rate(self) -> None:
        """A warning when the preflight stream ran well below ``--rate``: the control runs
        on each position sample, and PX4 slows its streams on a slow link (half the baud,
        ``Mavlink::update_rate_mult``) or a busy one."""
        pos = self.state.position
        if pos is None or not math.isfinite(self.tracker.stream_start_s):
            return
        span = pos.time_s - self.tracker.stream_start_s
        if span <= 0.0:
            return
        hz = self.setpoints_sent / span
        self.preflight_rate_hz = hz
        if hz < 0.8 * self.config.rate_hz:
            self.report(f"warning: the control runs at {hz:.1f} Hz, not the {self.config.rate_hz:g}"
                        " Hz asked for: the vehicle sends its position no faster (a slow or "
                        "busy link)")

    def _start_stream(self) -> None:
        pos = self.state.position
        assert pos is not None
        self.tracker.start_stream(pos.time_s)

    async def _sequence(self) -> FlightResult:
        cfg = self.config
        await self._connect()
        await self._set_intervals()
        await self._read_params()
        await self._wait_estimate()
        self._make_plan()
        self._open_log()
        self._start_stream()
        await self._until(lambda: self.setpoints_sent >= 10 and self.state.position is not None
                          and self.state.position.time_s - self.tracker.stream_start_s
                          >= PREFLIGHT_STREAM_S, cfg.timeout_s, "the preflight setpoint stream")
        if cfg.start_at_s is not None:
            # a fixed vehicle time for the flight: two flights against a seeded simulator
            # then meet the same noise and disturbances (the comparison of controllers)
            start = cfg.start_at_s
            self.report(f"waiting for vehicle time {start:.1f} s to start")
            await self._until(lambda: self.state.position is not None
                              and self.state.position.time_s >= start,
                              cfg.timeout_s + 10.0 * start, f"vehicle time {start:.1f} s")
        with contextlib.suppress(LinkTimeout):
            await self._until(lambda: len(self.delays_s) >= MIN_RTT_SAMPLES,
                              DELAY_SAMPLES_WAIT_S, "TIMESYNC answers")
        limit = self.gains.loop_delay_max_s
        if limit is not None and self.config.delay_check:
            with contextlib.suppress(LinkTimeout):
                await self._until(lambda: self._newest_delays_within(limit),
                                  DELAY_SETTLE_S, "the loop delay to settle")
        self._check_loop_delay()
        self._check_control_rate()
        self._check_origin()
        if self._origin_error is not None:
            raise FlightAborted(self._origin_error + ": refusing to fly")
        if self.autogains is not None and self.controller is not None:
            # a few hundred ms of numpy: in a worker process, the stream keeps going
            self.controller.gains = await self.autogains.prior_apart(
                self.loop_delay_s, self.gains.translational)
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
        pos = self.state.position
        assert pos is not None
        self.tracker.take_off(pos.time_s)
        assert self.tracker.trajectory is not None
        duration = float(self.tracker.trajectory.duration_s)
        self.report(f"armed; taking off (reference {duration:.1f} s)")
        flight_wall = max(120.0, 3.0 * duration + 60.0)
        await self._until(lambda: self.tracker.phase == Phase.GROUND, flight_wall,
                          "touchdown")
        return await self._disarm_and_finish(0, "landed and disarmed")

    async def _disarm_and_finish(self, exit_code: int, reason: str) -> FlightResult:
        tr = self.tracker
        await self._until(lambda: tr.ground_since is not None and self.state.position
                          is not None and self.state.position.time_s - tr.ground_since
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
        pos = self.state.position
        assert pos is not None
        yaw = self.tracker.idle_yaw
        if self.last_setpoint is not None and self.tracker.phase == Phase.TRAJECTORY:
            yaw = self.last_setpoint.yaw_rad
        self.tracker.controlled_landing(pos, yaw)
        self.report(d.reason)
        await self._until(lambda: self.tracker.phase == Phase.GROUND, 120.0, "touchdown")
        return await self._disarm_and_finish(d.exit_code, d.reason + ": landed")

    def _mark_failsafe(self, samples: tuple[Any, Any] | None = None) -> None:
        """One ``failsafe`` row in the log (the latest estimate against the last reference,
        no setpoint: none is sent any more) and the phase published to the GCS.
        ``samples``: the (position, attitude) to use instead of the state's (a reboot's
        last samples of the old boot)."""
        pos, att = samples if samples is not None else (self.state.position,
                                                        self.state.attitude)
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
                                  or self.state.age_s("heartbeat", time.monotonic()) > 3.0,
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

    def _px4_own_mode(self, commanded: int | None = None) -> str | None:
        """The name of the vehicle's mode if it is neither the one this flight engaged nor
        ``commanded`` (PX4's failsafe or the pilot chose it), else None."""
        hb = self.state.heartbeat
        if hb is None or self.supervisor.expected_mode is None:
            return None
        mode = hb.custom_mode & 0xFFFF0000
        if mode == self.supervisor.expected_mode or (
                commanded is not None and mode == commanded & 0xFFFF0000):
            return None
        return mode_name(hb.custom_mode)

    async def _failsafe_mode(self, mode: PX4Mode, what: str) -> str | None:
        """Command ``mode`` (with the retries of any command): None once accepted. If the
        vehicle meanwhile switches to a mode of its own (a link drop: PX4 fails over while
        the command waits for the link), the command is withdrawn, never to arrive late
        and override that mode, and the mode's name is returned. Raises as
        :meth:`command` does."""
        sysid, compid = self.state.system_id, self.state.component_id
        assert sysid is not None and compid is not None
        key = (int(MavCmd.DO_SET_MODE), sysid, compid)
        self.commands.gate(key, self._retry_allowed(int(mode)), time.monotonic())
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

    def _auto_done(self, why: str) -> None:
        """--gains auto has designed (``why`` empty) or cannot: PX4 lands the vehicle."""
        assert self.autogains is not None
        with contextlib.suppress(OSError):
            self.autogains.write(self.config.log_path)
        if why:
            self._trigger(Decision(Action.LAND, why, "gains", EXIT_ABORTED))
        else:
            self.report("gains auto: flying the designed gains")

    def _link_stats(self) -> dict[str, int]:
        out = {k: int(v) for k, v in vars(self.link.stats).items()}
        out["telemetry_foreign"] = self.state.stats.foreign
        out["telemetry_non_finite"] = self.state.stats.non_finite
        out["telemetry_out_of_order"] = self.state.stats.out_of_order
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
        if math.isfinite(self.loop_delay_s):
            out["loop_delay_ms"] = round(self.loop_delay_s * 1e3)   # measured before OFFBOARD
        if math.isfinite(self.loop_delay_max_s):
            out["loop_delay_max_ms"] = round(self.loop_delay_max_s * 1e3)   # in flight
        out["codec_bad_data"] = c.bad_data
        out["codec_unknown_id"] = c.unknown_id
        if self.codec.signing is not None:
            out["signing_sent_signed"] = c.sent_signed
            out["signing_accepted"] = c.signed_ok
            out["signing_rejected"] = c.rejected
            out["signing_previous_run"] = c.previous_run
        return out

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
        t0 = time.monotonic()
        st = self.state

        def told() -> bool:
            return self._reboot is not None or any(
                x is not None and x.arrival_s > t0 for x in (st.position, st.attitude))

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
            self._mark_failsafe((ev.position, ev.attitude))
        self.report(f"FAILSAFE: {d.reason}")
        return self._result(d.exit_code, d.reason)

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
        tasks = [asyncio.create_task(self._reader(), name="reader"),
                 asyncio.create_task(self._heartbeat(), name="heartbeat"),
                 asyncio.create_task(self._pump(), name="pump")]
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
                    return self._reboot_result()
                if seq in done:
                    if seq.exception() is not None and self.supervisor.in_flight:
                        await self._emergency_land(seq.exception())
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
                    seq = asyncio.create_task(self._controlled_landing(d), name="landing")
                    continue
                return await self._conclude(d)
        finally:
            self.streaming = False
            for sig in handled:
                loop.remove_signal_handler(sig)
            for t in [*tasks, seq]:
                await _cancel_and_wait(t, 2.0)
            if self.log is not None:
                self._flush_rows()
                self.log.close()
            self.codec.close()          # persists the signing timestamp


# ------------------------------------------------------------------------ entry


async def fly(config: FlightConfig, *, report: Callable[[str], None] | None = None
              ) -> FlightResult:
    """Load the mission and configs (all errors before any link opens), open the link, fly."""
    from ..mission import load_mission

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
        if CONTROLLERS[config.controller].runs_mission:   # PX4's own mission mode flies it
            from ..px4mission import fly_px4_mission
            return await fly_px4_mission(config, link, mission, airframe, report)
        flight = Flight(config, link, mission, airframe, gains, report=report)
        return await flight.run()
    finally:
        await link.close()
