"""The flight's state and what every part of it runs on: the link (send, wait for an
update, the COMMAND_LONG client), the supervision (a decision stops the stream at once),
the control tick on each position sample (the pure :class:`~.tracker.Tracker` in, its
setpoint out) and the record (rows held until a heartbeat confirms OFFBOARD). It builds
and holds its collaborators, each given what it needs and sharing none of the flight's
state: ``io`` (:class:`~.flightio.FlightIO`: the clock, sending, the waits; the flight's
``clock``, ``_send`` and ``_until`` are its methods), and the flight's time
(:mod:`.timing`): ``delay``, the loop delay by TIMESYNC, and ``stall``, the lockstep stall.

:class:`FlightBase` is the bottom of the flight's rooms, a plain class (no mixin):
:class:`~.runtime.Flight` builds on it and composes the two collaborators of
:mod:`.preflight` (the pre-flight handshake and the plan) and :mod:`.failsafe_runner`
(how a flight ends) with the asyncio tasks and ``run()``. Nothing here calls up into them.
"""

from __future__ import annotations

import asyncio
import contextlib
import logging
import math
import time
from collections import deque
from collections.abc import Callable
from typing import Any

from pymavlink.dialects.v20.common import MAVLINK_MSG_ID_LOCAL_POSITION_NED

from .. import publish
from ..autogains import AutoGains
from ..errors import LinkTimeout
from ..estimate import EstimateGuard
from ..failsafe import (
    Action,
    Decision,
    Supervisor,
)
from ..flightcontrol import (
    AttitudeSetpoint,
    PositionSetpoint,
)
from ..flightlog import FlightLogWriter, SummaryAccumulator
from ..mavlink.codec import MavCodec
from ..mavlink.command_tracker import CommandOutcome
from ..mavlink.commands import CommandClient, command_long
from ..mavlink.framing import datagrams_holding
from ..mavlink.px4 import (
    MAV_COMP_ID_MISSIONPLANNER,
    MavCmd,
    PX4Mode,
    do_set_mode_params,
    mode_name,
)
from ..mavlink.transport import Link
from ..mission import Mission
from ..params import Airframe, Gains
from ..vehicle import (
    AttitudeSample,
    PositionSample,
    VehicleState,
)
from .config import (
    MAV_AUTOPILOT_INVALID,
    MAV_STATE_ACTIVE,
    PUMP_MAX_SLEEP_S,
    RADIO_TIMESYNC_PERIOD_S,
    STATUS_PERIOD_S,
    TIMESYNC_PERIOD_S,
    FlightConfig,
)
from .controllers import CONTROLLERS
from .flightio import FlightIO
from .timing import LoopDelay, StallWatch
from .tracker import Sample, Step, Tracker
from .view import EstimateView

log = logging.getLogger(__name__)


class FlightBase:
    """One flight over one open link: its state and its I/O (see the module docstring)."""

    def __init__(self, config: FlightConfig, link: Link, mission: Mission, airframe: Airframe,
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
        #: the link, the clock and the waits: the flight's clock, _send, _until are its methods
        self.io = FlightIO(lockstep=config.lockstep, link=link, codec=self.codec,
                           state=self.state)
        self.clock = self.io.clock
        self._send, self._send_bytes = self.io.send, self.io.send_bytes
        self._until, self._notify, self._uncork = self.io.until, self.io.notify, self.io.uncork
        #: what the flight and its failsafe rules read of the vehicle: the telemetry, with
        #: the estimate guard's last admitted position (:attr:`estimate`) in place of the
        #: raw one, which stays in ``state`` as received
        self.view: EstimateView
        self._says: deque[tuple[float, str]] = deque()  # vehicle texts reported, last 1 s
        self.texts_suppressed = 0
        self.commands = CommandClient(
            lambda req: self._send(command_long(self.codec.mav, req)),
            timeout_s=config.command_timeout_s, retries=config.command_retries,
            own_system=own_sys, wake=self._wake_pump)
        self.supervisor = Supervisor(config.failsafe_config(), mode_name=mode_name)
        #: in lockstep, this process's own loop stalled (the flight's clock reads it)
        self.stall = StallWatch(clock=self.clock, decide=self._trigger,
                                watched=lambda: self.tracker.watch,
                                stale_action=self._stale_action)
        self.io.stall = self.stall
        self._decision_fut: asyncio.Future[Decision] | None = None
        # a vehicle reboot (docs/reliability.md E3): the decision, set once, and its event
        self._reboot: Decision | None = None
        self._reboot_seen = asyncio.Event()
        self._reboots_noted = 0
        #: in lockstep, the last completed check's inputs (the flight's clock and the
        #: supervisor's state) while no message has been taken since (:meth:`_supervise`)
        self._checked: tuple[Any, ...] | None = None
        # the pure core: phase, estimate guard, reference, touchdown, waypoints
        self.params: dict[str, float] = {}
        self.tracker = Tracker(self.supervisor, rate_hz=config.rate_hz, params=self.params,
                               controller_name=config.controller)
        self.view = EstimateView(self.state, self.tracker)
        self._last_send_wall: float | None = None
        self._last_status_s = -math.inf
        self._last_hb_wall = -math.inf
        self._last_hb_vehicle = -math.inf
        self._pump_wake: asyncio.Future[None] | None = None
        self._reported_texts = 0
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
                                       report=self.report, inline=config.lockstep)
        #: the loop delay by TIMESYNC, and the lockstep simulator's ticks to answer
        self.delay = LoopDelay(
            mav=self.codec.mav, send=self._send, clock=self.clock, decide=self._trigger,
            watched=lambda: self.supervisor.in_flight and self.tracker.streaming,
            gains=gains, stale_action=self._stale_action, lockstep=config.lockstep,
            delay_check=config.delay_check,
            period_s=RADIO_TIMESYNC_PERIOD_S if config.radio_baud() > 0
            else TIMESYNC_PERIOD_S, autogains=self.autogains, report=self.report)

    def _stale_action(self) -> Action:
        """What stale telemetry calls for (the failsafe configuration's, completed by
        the preflight)."""
        return self.supervisor.config.stale_action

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
    def estimate(self) -> PositionSample | None:
        """The last position sample the estimate guard admitted, in the flight's frame
        (with its vehicle time and arrival): what the flight controls on and its
        failsafe rules judge; ``state.position`` is the telemetry's newest, raw."""
        return self.tracker.estimate

    @estimate.setter
    def estimate(self, pos: PositionSample | None) -> None:
        self.tracker.estimate = pos

    @property
    def ticks_skipped(self) -> int:
        """Control ticks skipped for a backlog (the tracker's backlog rule)."""
        return self.tracker.ticks_skipped

    @property
    def guard(self) -> EstimateGuard:
        return self.tracker.guard

    @property
    def resets(self) -> list[dict[str, float]]:
        return self.tracker.resets

    # ====================================================== I/O plumbing

    def _on_mode(self, hb: Any) -> None:
        """A heartbeat still showing the mode this flight engaged confirms the rows up to
        the telemetry it came with as flown by this flight."""
        expected = self.supervisor.expected_mode
        if hb is not None and expected is not None \
                and hb.custom_mode & 0xFFFF0000 == expected and hb.vehicle_time_s > self._mode_ok_s:
            self._mode_ok_s = hb.vehicle_time_s
            self._commit_rows(self._mode_ok_s)

    def _on_unhandled(self, msg: Any, t: float) -> None:
        """A message from the pinned autopilot that the telemetry does not take (the
        mission protocol's, for one): a flight kind that needs it reads it here."""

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
            if self.estimate is not None:
                wake = min(wake, self.estimate.arrival_s + limit)
            if st.heartbeat is not None:
                wake = min(wake, st.heartbeat.arrival_s
                           + max(self.config.heartbeat_timeout_s, limit))
        return wake

    async def command(self, command: int, params: tuple[float, ...], what: str
                      ) -> CommandOutcome:
        """Send a COMMAND_LONG with retries; CommandRejected (with the STATUSTEXT reason)
        unless ACCEPTED, LinkTimeout if never acknowledged."""
        sysid, compid = self.state.system_id, self.state.component_id
        assert sysid is not None and compid is not None
        now = self.clock()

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

    # ======================================================= supervision

    def _supervise(self, now: float) -> None:
        """The failsafe rules on the telemetry held, at the flight's time ``now``.

        In lockstep a check on the same inputs as the last one (the same clock, the
        supervisor in the same state, no message taken since: :meth:`_take` forgets it)
        is not run again: the reader's check before a datagram repeats the check after
        the previous datagram's last message (:meth:`_chores`), and would decide the
        same. The stall watch still runs first: a gap of this process is seen there."""
        if not self._watch:
            return
        sup = self.supervisor
        if self.config.lockstep:
            if self.stall.stalled(time.monotonic(), decide=self.link.backlog == 0):
                return
            key = (now, sup.expected_mode, sup.in_flight, sup.decision)
            if key == self._checked:
                return
            self._checked = key
        d = sup.check(self.view, now)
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

    # ====================================================== control tick

    def _on_position(self, pos: PositionSample, t_arrival: float) -> None:
        """A LOCAL_POSITION_NED sample, as the telemetry took it (raw, the typed sample
        :meth:`VehicleState.update` returned): one tracker step (:meth:`Tracker.step`: the
        estimate guard, the supervision, the control) decides, and :meth:`_enact` sends
        and carries out what it decided."""
        judge = self._watch and not (self.config.lockstep and self.stall.stalled(
            time.monotonic(), decide=self.link.backlog == 0))
        step = self.tracker.step(
            self._sample(pos, backlog=0 if self.config.lockstep else self._newer_positions()),
            engaged=self.supervisor.expected_mode is not None,
            view=self.view if judge else None, now_s=t_arrival)
        self._enact(step, t_arrival)

    def _newer_positions(self) -> int:
        """The received datagrams still queued that hold a newer LOCAL_POSITION_NED (the
        tracker's backlog rule controls on the newest: a queue of attitude and status
        messages is no reason to skip this sample; PX4 sends one message a datagram,
        ``Mavlink::send_finish``). A stream link's chunks may cut a frame: there every
        queued chunk counts."""
        link = self.link
        if not link.backlog:
            return 0
        if not link.datagram:
            return link.backlog
        return datagrams_holding(link.queued(), MAVLINK_MSG_ID_LOCAL_POSITION_NED)

    def _enact(self, step: Step, t_arrival: float) -> None:
        """A tracker step carried out: its command sent at once, its row held for the
        log, its decisions taken, its notes reported; then the heartbeat and TIMESYNC
        the telemetry's time calls for."""
        adm = step.admission
        assert adm is not None
        if step.command is not None:
            self._send_command(step, t_arrival)   # then its row, decisions, notes
        else:
            if step.controlled:                    # refused by the envelope check
                self.setpoints_refused += 1
            for d in step.decisions:
                self._trigger(d)
            for note in step.notes:
                self.report(note)
        if adm.position is None:
            return
        tv = adm.position.time_s
        if tv - self._last_hb_vehicle >= 1.0:   # vehicle time running faster than the wall
            self._send_heartbeat(t_arrival, tv)
        if self.delay.due(tv) and (self.link.backlog == 0 or self.config.lockstep):
            # only from the newest sample: one taken from a backlog (this process fell
            # behind, the tracker's backlog rule) measures the backlog, which the control
            # skips
            self.delay.request(tv)

    def _sample(self, pos: PositionSample | None = None, att: AttitudeSample | None = None,
                *, backlog: int = 0) -> Sample:
        st = self.state
        pos = pos if pos is not None else self.estimate
        assert pos is not None
        return Sample(pos, att if att is not None else st.attitude, st.landed_state,
                      st.attitude_target, backlog)

    def _send_command(self, step: Step, t_arrival: float) -> None:
        """A step's command sent at once, then its row and status."""
        st = self.state
        assert step.command is not None
        pos = self.estimate
        assert pos is not None
        self._send(step.command.message(self.codec.mav, pos.time_boot_ms,
                                        st.system_id or 0, st.component_id or 0))
        t_out = self.clock()
        # in lockstep the vehicle waits for the setpoint: no latency in its time (the
        # mock models the delay: --lockstep-delay)
        self.latency_s.append(0.0 if self.config.lockstep else t_out - t_arrival)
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
            self._send_bytes(b"".join(self.codec.encode(m) for m in msgs))
        for note in step.notes:
            self.report(note)

    # ======================================================== the record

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

    def _failsafe_row(self, samples: tuple[Any, Any] | None = None) -> bool:
        """One ``failsafe`` row in the log (the latest estimate against the last reference,
        no setpoint: none is sent any more) and the phase published to the GCS; False
        when there was none to log. ``samples``: the (position, attitude) to use instead
        of the estimate and the state's attitude (a reboot's last samples of the old
        boot)."""
        pos, att = samples if samples is not None else (self.estimate, self.state.attitude)
        if pos is None or att is None:
            return False
        step = self.tracker.failsafe_row(self._sample(pos, att))
        if step is None:
            return False
        self._last_status_s = -math.inf
        self._after_step(pos, step)
        self._flush_rows()
        if self.log is not None:
            self.log.flush()
        return True

    def _commit(self, row: dict[str, Any]) -> None:
        if self.log is not None:
            self.log.write(row)
        self.rows.add(row)
        self.tracker.waypoints.see(row)
