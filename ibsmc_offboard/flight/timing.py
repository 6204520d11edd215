"""The flight's time, beside its runtime: the loop delay measured in flight (TIMESYNC
requests and PX4's answers, the watch that stops a flight whose link has grown slower
than its gains tolerate) and, in lockstep, the stall of this process's own loop.

Two collaborators of the flight, each given what it needs when the flight is built
(:class:`~.base.FlightBase`), none sharing the flight's state: :class:`LoopDelay` (the
flight asks it for a request, hands it each TIMESYNC taken, reads ``delays_s`` and has
it judge the delay before OFFBOARD) and
:class:`StallWatch` (the reader and the lockstep watch ask it whether the loop stalled;
the flight's clock reads ``clock0``). What they decide goes back through ``decide``, the
flight's trigger.
"""

from __future__ import annotations

import math
import time
from collections import deque
from collections.abc import Callable
from typing import Any

from ..autogains import AutoGains
from ..errors import FlightAborted
from ..failsafe import EXIT_LINK, Action, Decision
from ..params import Gains
from ..vehicle import Timesync
from .config import (
    DELAY_GRACE_S,
    DELAY_GRACE_WALL_S,
    DELAY_JUDGED,
    LOCKSTEP_STALL_S,
    MIN_RTT_SAMPLES,
)


class LoopDelay:
    """The loop delay by TIMESYNC (PX4 answers each request with its ts1 and its own boot
    time in tc1): ``send`` sends a message, ``clock`` is the flight's clock, ``decide``
    its trigger, ``report`` its progress line, ``watched()`` says the flight is armed and
    streaming (the delay rule applies), ``stale_action()`` what a link too slow calls for
    (the failsafe configuration's, read when it decides: the preflight completes it)."""

    def __init__(self, *, mav: Any, send: Callable[[Any], None], clock: Callable[[], float],
                 decide: Callable[[Decision], None], watched: Callable[[], bool],
                 gains: Gains, stale_action: Callable[[], Action], lockstep: bool,
                 delay_check: bool, period_s: float, autogains: AutoGains | None,
                 report: Callable[[str], None]) -> None:
        self._mav, self._send, self._clock, self._decide = mav, send, clock, decide
        self._report = report
        self._watched = watched
        self.gains = gains
        self.stale_action = stale_action
        self.lockstep, self.delay_check = lockstep, delay_check
        self.period_s = period_s
        self.autogains = autogains
        #: ts1 -> vehicle time of the newest sample when the request was sent
        self._sent: dict[int, float] = {}
        self._last_ns = 0
        #: the vehicle time of the last request (the flight asks for one each period_s)
        self.last_vehicle_s = -math.inf
        self.delays_s: deque[tuple[float, float]] = deque(maxlen=20_000)  # (tc1 s, delay s)
        self._over_since: tuple[float, float] | None = None   # (vehicle s, wall s)
        self.loop_delay_s = math.nan                         # judged before OFFBOARD
        self.loop_delay_max_s = math.nan                     # the largest in flight
        #: TIMESYNC requests of the vehicle's to answer (ts1): a lockstep simulator's ticks
        self.requests: list[int] = []

    def settled(self, limit: float, since_s: float) -> bool:
        """The newest DELAY_JUDGED answers, all since ``since_s`` (the stream began), all
        within ``limit``."""
        newest = list(self.delays_s)[-DELAY_JUDGED:]
        return len(newest) == DELAY_JUDGED and all(
            t >= since_s and d <= limit for t, d in newest)

    def judge(self, since_s: float) -> None:
        """The loop delay, measured before OFFBOARD by TIMESYNC, against what the gains
        tolerate: FlightAborted (nothing armed yet) when the median of the answers
        exceeds the gains' ``loop_delay_max_s`` unless ``delay_check`` is off; a warning
        above half. The answers judged are the newest DELAY_JUDGED since ``since_s`` (the
        setpoint stream began: the loop closed, as it will fly), when there are enough of
        them, else all. The median is kept as ``loop_delay_s``."""
        delays = sorted(d for t, d in list(self.delays_s)[-DELAY_JUDGED:] if t >= since_s)
        if len(delays) < MIN_RTT_SAMPLES:
            delays = sorted(d for _, d in self.delays_s)
        if len(delays) < MIN_RTT_SAMPLES:
            self._report(f"loop delay: not measured ({len(delays)} TIMESYNC answers)")
            return
        delay = delays[len(delays) // 2]
        self.loop_delay_s = delay
        limit = self.gains.loop_delay_max_s
        tolerated = f"; the gains tolerate {limit * 1e3:.0f} ms" if limit is not None else ""
        self._report(f"loop delay: {delay * 1e3:.0f} ms of vehicle time (TIMESYNC, median "
                     f"of {len(delays)}, max {delays[-1] * 1e3:.0f} ms){tolerated}")
        if limit is None:
            return
        if delay > limit:
            msg = (f"loop delay {delay * 1e3:.0f} ms exceeds the {limit * 1e3:.0f} ms the "
                   f"gains {self.gains.name!r} tolerate (their loop_delay_max_s): over a "
                   "slow radio fly --gains configs/gains_radio.yaml")
            if self.delay_check:
                raise FlightAborted(msg + " (--no-delay-check flies anyway)")
            self._report(f"warning: {msg} (--no-delay-check: flying anyway)")
        elif delay > 0.5 * limit:
            self._report(f"warning: loop delay {delay * 1e3:.0f} ms is over half of the "
                         f"{limit * 1e3:.0f} ms the gains {self.gains.name!r} tolerate")

    def due(self, tv: float) -> bool:
        """A request is due at the sample of vehicle time ``tv``."""
        return tv - self.last_vehicle_s >= self.period_s

    def request(self, tv: float) -> None:
        """A TIMESYNC request (tc1 0, ts1 unique): PX4 answers at once with the same ts1
        and its boot time in tc1 (mavlink_timesync.cpp ``MavlinkTimesync::handle_message``),
        so each answer names the request it answers and says in vehicle time when the
        request arrived. ``tv``: the newest sample's vehicle time when it is sent."""
        # in lockstep from the vehicle's time: a lockstep flight sends the same bytes
        ts1 = max(int(round(tv * 1e9)) if self.lockstep else time.monotonic_ns(),
                  self._last_ns + 1)
        self._last_ns, self.last_vehicle_s = ts1, tv
        self._sent[ts1] = tv
        if len(self._sent) > 64:              # unanswered ones are forgotten
            del self._sent[next(iter(self._sent))]
        self._send(self._mav.timesync_encode(0, ts1))

    def on_timesync(self, msg: Timesync) -> None:
        """An answer: the loop delay is PX4's receipt time (tc1) minus the vehicle time of
        the newest sample ibsmc-fly held when it sent the request, the delay a setpoint
        computed then would have had (the sample's age on arrival, the processing, the
        uplink), in vehicle time. Requests of PX4's own (tc1 0) and answers to another
        client (a ts1 we never sent) are ignored. In flight a delay over what the gains
        tolerate for longer than DELAY_GRACE_S stops the flight (Hold, or Land)."""
        tc1, ts1 = int(msg.tc1), int(msg.ts1)
        if tc1 == 0 and self.lockstep:
            # the vehicle's own request: a lockstep simulator's tick, answered by the
            # reader once what came before it has run (sitl_mock.clock)
            self.requests.append(ts1)
            return
        sent = self._sent.pop(ts1, None) if tc1 > 0 else None
        if sent is None:
            return
        t_vehicle = tc1 / 1e9
        delay = t_vehicle - sent
        if not -0.05 < delay < 60.0:             # another boot's clock, or a forged answer
            return
        delay = max(0.0, delay)
        self.delays_s.append((t_vehicle, delay))
        watched = self._watched()
        if self.autogains is not None and watched:
            # --gains auto: the gains follow the link (AutoGains.watch_delay, i23)
            stop = self.autogains.watch_delay(t_vehicle, delay, self._clock(),
                                              DELAY_GRACE_S, DELAY_GRACE_WALL_S)
            if stop and self.delay_check:
                self._decide(Decision(self.stale_action(), stop, "delay", EXIT_LINK))
            watched = self._watched()
        limit = self.gains.loop_delay_max_s
        # judged before OFFBOARD (judge); watched from arming on
        if not (watched and self.delay_check and limit is not None):
            return
        self.loop_delay_max_s = delay if not math.isfinite(self.loop_delay_max_s) \
            else max(self.loop_delay_max_s, delay)
        if delay <= limit:
            self._over_since = None
            return
        now = self._clock()
        if self._over_since is None:
            self._over_since = (t_vehicle, now)
            return
        since_v, since_wall = self._over_since
        if t_vehicle - since_v >= DELAY_GRACE_S and now - since_wall >= DELAY_GRACE_WALL_S:
            self._decide(Decision(
                self.stale_action(),
                f"loop delay {delay * 1e3:.0f} ms (TIMESYNC, vehicle time) over the "
                f"{limit * 1e3:.0f} ms the gains {self.gains.name!r} tolerate for "
                f"{t_vehicle - since_v:.1f} s: stopped", "delay", EXIT_LINK))


class StallWatch:
    """In lockstep, this process's own loop not running (stopped or starved): ``clock`` is
    the flight's clock, ``decide`` its trigger, ``watched()`` says the failsafe rules are
    active, ``stale_action()`` what a stall calls for."""

    def __init__(self, *, clock: Callable[[], float], decide: Callable[[Decision], None],
                 watched: Callable[[], bool], stale_action: Callable[[], Action]) -> None:
        self._clock, self._decide, self._watched = clock, decide, watched
        self.stale_action = stale_action
        self.alive_wall = time.monotonic()      # the lockstep watch's last round
        self.gap_s = 0.0                        # the longest stall seen
        self._told = False
        self._seen_wall = math.inf
        #: (the flight's clock, wall) when the stall was seen: the clock runs on from it
        self.clock0: tuple[float, float] | None = None

    def stalled(self, wall: float, *, decide: bool = True) -> bool:
        """True (and, ``decide``, the stale decision taken) once this process's own loop
        has been seen not running for LOCKSTEP_STALL_S of wall time (the simulator has
        flown on without it, and what it holds is old). The reader decides, having read
        what waits for it first (the newest heartbeat says whether PX4 has already chosen
        a mode of its own); the watch only notes the gap, and decides itself when the
        reader hears nothing."""
        gap = wall - self.alive_wall
        if gap > LOCKSTEP_STALL_S:
            if self.gap_s <= 0.0:
                self._seen_wall = wall
                self.clock0 = (self._clock(), wall)
            self.gap_s = max(self.gap_s, gap)
        if self.gap_s <= 0.0:
            return False
        if not decide and wall - self._seen_wall < 1.0:
            return True
        if self._watched() and not self._told:
            self._told = True
            self._decide(Decision(
                self.stale_action(),
                f"telemetry stale: this process did not run for {self.gap_s:.1f} s "
                "(wall); the lockstep simulator has flown on without it", "stale",
                EXIT_LINK))
        return True
