"""The flight's time, beside its runtime: the loop delay measured in flight (TIMESYNC
requests and PX4's answers, the watch that stops a flight whose link has grown slower
than its gains tolerate) and, in lockstep, the stall of this process's own loop.

:class:`Timing` is one of the flight's rooms (``flight.runtime.Flight`` is made of them):
``FlightBase`` calls its :meth:`Timing._stalled` and :meth:`Timing._send_timesync`, the
runtime's reader :meth:`Timing._on_timesync`.
"""

from __future__ import annotations

import math
import time

from ..failsafe import EXIT_LINK, Decision
from ..vehicle import Timesync
from .base import FlightBase
from .config import DELAY_GRACE_S, DELAY_GRACE_WALL_S, LOCKSTEP_STALL_S


class Timing(FlightBase):
    """The loop delay in flight and the lockstep stall (the module's docstring)."""

    def _stalled(self, wall: float, *, decide: bool = True) -> bool:
        """In lockstep: True (and, ``decide``, the stale decision taken) once this
        process's own loop has been seen not running for LOCKSTEP_STALL_S of wall time
        (stopped or starved: the simulator has flown on without it, and what it holds is
        old). The reader decides, having read what waits for it first (the newest
        heartbeat says whether PX4 has already chosen a mode of its own); the watch only
        notes the gap, and decides itself when the reader hears nothing."""
        gap = wall - self._loop_alive_wall
        if gap > LOCKSTEP_STALL_S:
            if self._stall_gap_s <= 0.0:
                self._stall_seen_wall = wall
                self._stall_clock0 = (self.clock(), wall)
            self._stall_gap_s = max(self._stall_gap_s, gap)
        if self._stall_gap_s <= 0.0:
            return False
        if not decide and wall - self._stall_seen_wall < 1.0:
            return True
        if self._watch and not self._stall_told:
            self._stall_told = True
            self._trigger(Decision(
                self.supervisor.config.stale_action,
                f"telemetry stale: this process did not run for {self._stall_gap_s:.1f} s "
                "(wall); the lockstep simulator has flown on without it", "stale",
                EXIT_LINK))
        return True

    def _send_timesync(self, tv: float) -> None:
        """A TIMESYNC request (tc1 0, ts1 unique): PX4 answers at once with the same ts1
        and its boot time in tc1 (mavlink_timesync.cpp ``MavlinkTimesync::handle_message``),
        so each answer names the request it answers and says in vehicle time when the
        request arrived. ``tv``: the newest sample's vehicle time when it is sent."""
        # in lockstep from the vehicle's time: a lockstep flight sends the same bytes
        ts1 = max(int(round(tv * 1e9)) if self.config.lockstep else time.monotonic_ns(),
                  self._ts_last_ns + 1)
        self._ts_last_ns, self._ts_last_vehicle = ts1, tv
        self._ts_sent[ts1] = tv
        if len(self._ts_sent) > 64:              # unanswered ones are forgotten
            del self._ts_sent[next(iter(self._ts_sent))]
        self._send(self.codec.mav.timesync_encode(0, ts1))

    def _on_timesync(self, msg: Timesync) -> None:
        """An answer: the loop delay is PX4's receipt time (tc1) minus the vehicle time of
        the newest sample ibsmc-fly held when it sent the request, the delay a setpoint
        computed then would have had (the sample's age on arrival, the processing, the
        uplink), in vehicle time. Requests of PX4's own (tc1 0) and answers to another
        client (a ts1 we never sent) are ignored. In flight a delay over what the gains
        tolerate for longer than DELAY_GRACE_S stops the flight (Hold, or Land)."""
        tc1, ts1 = int(msg.tc1), int(msg.ts1)
        if tc1 == 0 and self.config.lockstep:
            # the vehicle's own request: a lockstep simulator's tick, answered by the
            # reader once what came before it has run (sitl_mock.clock)
            self._ts_requests.append(ts1)
            return
        sent = self._ts_sent.pop(ts1, None) if tc1 > 0 else None
        if sent is None:
            return
        t_vehicle = tc1 / 1e9
        delay = t_vehicle - sent
        if not -0.05 < delay < 60.0:             # another boot's clock, or a forged answer
            return
        delay = max(0.0, delay)
        self.delays_s.append((t_vehicle, delay))
        if self.autogains is not None and self.supervisor.in_flight and self.streaming:
            # --gains auto: the gains follow the link (AutoGains.watch_delay, i23)
            stop = self.autogains.watch_delay(t_vehicle, delay, self.clock(),
                                              DELAY_GRACE_S, DELAY_GRACE_WALL_S)
            if stop and self.config.delay_check:
                self._trigger(Decision(self.supervisor.config.stale_action, stop, "delay",
                                       EXIT_LINK))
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
        now = self.clock()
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
