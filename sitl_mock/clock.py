"""The mock's clock: pacing against the wall clock, and lockstep with an offboard client.

Honest time. The vehicle acts at vehicle time t only on what had arrived by then, so the
run loop reads every link before each physics step (:meth:`Simulator.run`). This is what
PX4 does: its MAVLink receiver is a thread of its own (``MavlinkReceiver::receive_thread``,
src/modules/mavlink/mavlink_receiver.h), and ``handle_message_set_attitude_target``
publishes each setpoint as a uORB topic, whose newest value the controllers read at their
next cycle (a newer setpoint replaces an older one; none waits in a queue). Two rules
decide when the next step may run:

* **Pacing** (:class:`Pacer`). ``--speed`` is a ceiling: a step runs no earlier than its
  wall-clock due time (``speed`` 0: no wait). When the host falls behind, the mock catches
  up by at most :data:`MAX_CATCH_UP_S` of vehicle time; beyond that the clock gives way
  (the anchor moves, ``slips`` counts it, ``yielded_s`` adds the vehicle time not run) and
  the achieved real-time factor falls. Pacing only ever delays a step: it never changes
  what a lockstep flight does.
* **Lockstep** (:class:`Lockstep`, ``ibsmc-sim --lockstep``): deterministic from the
  process's first step. The contract, in vehicle time only:

  1. At t = 0 the mock runs nothing. It says hello (a HEARTBEAT and a TIMESYNC request
     with ``ts1`` 0) every :data:`HELLO_PERIOD_S` of wall time on the offboard link (the
     TCP or serial link when there is none), so that a client listening for it finds
     it, until a client answers that request (TIMESYNC ``tc1`` != 0, ``ts1`` 0, as PX4's
     own requests are answered: MAVSDK and MAVROS do).
  2. On the lockstep link every LOCAL_POSITION_NED sample is followed in the same
     datagram by a TIMESYNC request whose ``ts1`` is the vehicle's boot time in ns: a
     *tick* (one every :data:`TICK_MAX_S` at least, should the client have turned the
     position stream off). Vehicle time stops at each tick's delivery (its send time
     plus the link model's latency) until the client's answer to it has arrived.
  3. Everything else the client sends on that link is held in arrival order and takes
     effect together, when the answer that follows it arrives, at the answered tick's
     delivery + :attr:`LockstepConfig.delay_s` (the modelled compute delay of a
     companion computer; a link model's uplink latency comes on top).

  A client that answers a tick only after it has reacted to everything it had received
  by then (``ibsmc-fly --lockstep`` does) thus sees every message at the same vehicle
  time and has each of its messages act at the same vehicle time, on an idle or a
  loaded host: the same seed gives the same flight, byte for byte. Every other link is
  served as it is read (a ground station's commands act when they arrive).

  A client that leaves says so (a HEARTBEAT with ``system_status`` MAV_STATE_POWEROFF,
  "will shut down now", after its last answer: ``ibsmc-fly --lockstep`` does): the
  lockstep flight ends at the next tick's delivery, the same vehicle time in every run
  (the closing line's ``until t=``), and the mock free-runs. The ground truth stops there
  when the vehicle is disarmed (a landed flight: the same bytes whenever the mock is
  stopped); a client that left in the air (PX4's failsafe flies on) has the truth go on
  until the vehicle disarms, what PX4 did then being the point of the file.

  The lockstep is released for good (the mock free-runs with PX4's rules, offboard loss
  after ``COM_OF_LOSS_T`` included, and says so in its status and closing line: the
  run is no longer deterministic) when the client leaves a tick unanswered for
  :attr:`LockstepConfig.grace_s` of wall time (a frozen, crashed or finished client),
  when a client that has spoken on that link does not answer the hello within
  :data:`HELLO_ANSWER_S` (it does not speak the lockstep: pymavlink scripts,
  QGroundControl), when a client speaks (more than heartbeats) on another link but the
  ground station's for :data:`HELLO_ANSWER_S` (an ``ibsmc-fly`` over ``--tcp`` without
  ``--lockstep``), or when no client answers within :attr:`LockstepConfig.wait_s` of
  the start. Once released, a mock that hears nothing from any client on any link for
  :attr:`LockstepConfig.orphan_s` of wall time (since the release or the last datagram)
  ends, exit :data:`EXIT_ORPHANED`: its client is gone for good.
"""

from __future__ import annotations

import math
from collections import deque
from dataclasses import dataclass, field
from typing import Any

#: the most vehicle time the mock runs back to back to catch up with the wall clock
#: (one 50 Hz control period); further behind, the clock gives way instead
MAX_CATCH_UP_S = 0.02
#: a step due less than this (wall s) from now runs at once instead of sleeping for it
#: (asyncio's sleep granularity is about a millisecond)
SLEEP_MIN_S = 0.001
#: the lockstep's default modelled compute delay: telemetry-to-setpoint time on a
#: companion computer (decode, one control update, encode), plus PX4's next attitude
#: cycle; what ibsmc-fly adds on an idle host is 1-3 ms, a 921600 baud radio about 1 ms
DEFAULT_LOCKSTEP_DELAY_S = 0.01
#: wall time a lockstep client may leave a tick unanswered before the mock free-runs
DEFAULT_LOCKSTEP_GRACE_S = 5.0
#: wall time the mock waits at t = 0 for a client to answer its hello
DEFAULT_LOCKSTEP_WAIT_S = 120.0
#: wall time a mock started in lockstep runs on, once released, with no datagram from any
#: client on any link before it ends (:attr:`LockstepConfig.orphan_s`): its lockstep
#: client (a campaign's ibsmc-fly, its parent killed) is gone for good, and a mock at
#: ``--speed 0`` would otherwise burn a core until someone kills it
DEFAULT_LOCKSTEP_ORPHAN_S = 60.0
#: the exit code of a mock that ended so (``ibsmc-sim: ended: ...``)
EXIT_ORPHANED = 7
#: wall time between two hellos while the mock waits at t = 0
HELLO_PERIOD_S = 0.5
#: wall time a client that has spoken on the lockstep link may take to answer the hello
#: before it is taken for one that does not speak the lockstep (pymavlink, QGroundControl)
HELLO_ANSWER_S = 2.0
#: vehicle time between two ticks at most (a tick of its own when no sample was sent)
TICK_MAX_S = 0.1
#: the hello's TIMESYNC ts1 (vehicle time 0): answered, it engages the lockstep
HELLO_TS1 = 0


class Pacer:
    """When the next physics step may run, against the wall clock (``speed`` 0: now)."""

    def __init__(self, speed: float, now: float, t: float) -> None:
        self.speed = speed
        self.wall0 = now
        self.sim0 = t
        self.slips = 0            # times the clock gave way
        self.yielded_s = 0.0      # vehicle time the clock gave way by, in all

    def wait_s(self, t_next: float, now: float) -> float:
        """Wall seconds to wait before the step that ends at ``t_next`` (0: run it now).

        Behind by more than :data:`MAX_CATCH_UP_S`: the clock gives way (the anchor moves
        so that the step is due now)."""
        if self.speed <= 0:
            return 0.0
        due = self.wall0 + (t_next - self.sim0) / self.speed
        if due > now:
            return due - now
        lag = (now - due) * self.speed           # vehicle time behind the wall clock
        if lag > MAX_CATCH_UP_S:
            self.slips += 1
            self.yielded_s += lag
            self.wall0, self.sim0 = now, t_next
        return 0.0

    def hold(self, now: float, t: float) -> None:
        """Vehicle time stood still (a lockstep wait): restart pacing from here, so the
        wait is neither caught up nor counted as the clock giving way."""
        self.wall0, self.sim0 = now, t


@dataclass(frozen=True)
class LockstepConfig:
    delay_s: float = DEFAULT_LOCKSTEP_DELAY_S
    grace_s: float = DEFAULT_LOCKSTEP_GRACE_S
    wait_s: float = DEFAULT_LOCKSTEP_WAIT_S
    #: 0: never end (see :data:`DEFAULT_LOCKSTEP_ORPHAN_S`)
    orphan_s: float = DEFAULT_LOCKSTEP_ORPHAN_S


@dataclass
class LockstepStats:
    engaged: int = 0             # 1 once a client answered the hello
    released: dict[str, int] = field(default_factory=dict)   # why -> count
    hellos: int = 0              # hellos sent while waiting at t = 0
    ticks: int = 0               # ticks sent on the lockstep link
    answered: int = 0            # ticks answered
    held: int = 0                # client messages held to their tick
    stale: int = 0               # answers to no pending tick (ignored)
    waits: int = 0               # times the mock had to wait (the client was slower)
    wait_wall_s: float = 0.0     # wall time spent waiting, in all
    wait_wall_max_s: float = 0.0
    released_t: float = math.nan  # vehicle time of the release (the lockstep's last instant)

    def as_dict(self) -> dict[str, Any]:
        return {"engaged": self.engaged, "released": dict(self.released),
                "hellos": self.hellos, "ticks": self.ticks, "answered": self.answered,
                "held": self.held, "stale": self.stale, "waits": self.waits,
                "wait_wall_s": round(self.wait_wall_s, 3),
                "wait_wall_max_s": round(self.wait_wall_max_s, 3),
                "released_t": None if math.isnan(self.released_t)
                else round(self.released_t, 3)}


class Lockstep:
    """The lockstep's state (waiting at t = 0, engaged on one link, or free), the ticks
    owed an answer and the client messages held to their tick (module docstring).

    The run loop asks :meth:`holds` for every message it reads, passes each TIMESYNC
    answer to :meth:`answer`, notes each tick sent (:meth:`note_tick`) and stops while
    :meth:`gate` says so."""

    def __init__(self, cfg: LockstepConfig, link: str = "offboard") -> None:
        self.cfg = cfg
        self.stats = LockstepStats()
        #: the link the lockstep is offered on (the offboard link: a ground station's
        #: MAVSDK would answer the hello too, and must not take the clock)
        self.offered = link
        self.link: str | None = None            # the lockstep link, once engaged
        self.free = False                       # released for good
        self._ticks: deque[tuple[int, float]] = deque()   # (ts1 ns, vehicle t delivered)
        self._last_tick_t = -math.inf
        #: link -> client messages held (in arrival order) until the next answer
        self.windows: dict[str, list[Any]] = {}
        #: link -> wall time its first message arrived, while waiting at t = 0
        self.first_heard: dict[str, float] = {}
        self._waiting_since = math.nan
        self.last_hello_wall = -math.inf
        #: the client said goodbye (a HEARTBEAT with MAV_STATE_POWEROFF on the lockstep
        #: link): at the next tick's delivery, the one it will not answer, the lockstep
        #: flight ends
        self.goodbye = False
        #: wall times of the last datagram from any client on any link, and of the release
        self.heard_wall = -math.inf
        self.released_wall = -math.inf

    def orphaned(self, now: float) -> bool:
        """Released, and no datagram from any client since the release or for
        ``orphan_s`` of wall time (0: never): the client is gone for good."""
        quiet = now - max(self.heard_wall, self.released_wall)
        return self.free and 0.0 < self.cfg.orphan_s <= quiet

    @property
    def engaged(self) -> bool:
        return self.link is not None and not self.free

    @property
    def waiting(self) -> bool:
        """At t = 0, no client has answered the hello yet."""
        return self.link is None and not self.free

    def holds(self, link: str) -> bool:
        """Messages from ``link`` are held to the lockstep: the link it is offered on,
        from the start (a client's first messages act at the vehicle time its answer to
        the hello gives them); every other link is served as it is read."""
        return not self.free and link == self.offered

    def hold(self, link: str, msg: Any, now: float) -> None:
        self.windows.setdefault(link, []).append(msg)
        self.first_heard.setdefault(link, now)
        self.stats.held += 1

    def answer(self, link: str, ts1: int, t: float) -> tuple[float, list[Any]] | None:
        """A TIMESYNC answer (``ts1``) arrived on ``link`` at vehicle time ``t``: the vehicle
        time the messages held before it take effect at, and those messages; None when
        it answers no tick (a stale or foreign answer: an ordinary message)."""
        if self.free:
            return None
        if link != self.offered:
            return None
        if self.link is None:
            if ts1 != HELLO_TS1:
                return None
            self.link = link
            self.stats.engaged += 1
            return max(t + self.cfg.delay_s, t), self.windows.pop(link, [])
        ticks = self._ticks
        delivered = None
        while ticks and ticks[0][0] <= ts1:
            _, delivered = ticks.popleft()
            self.stats.answered += 1
        if delivered is None:
            self.stats.stale += 1
            return None
        return max(delivered + self.cfg.delay_s, t), self.windows.pop(link, [])

    def other_windows(self) -> list[tuple[str, list[Any]]]:
        """The messages held from links other than the lockstep link (they are served as
        read from now on), emptied."""
        out = [(k, w) for k, w in self.windows.items() if k != self.link]
        for k, _ in out:
            del self.windows[k]
        return out

    def tick_due(self, t: float) -> bool:
        """A tick of its own is due (none for :data:`TICK_MAX_S` of vehicle time)."""
        return t - self._last_tick_t >= TICK_MAX_S - 1e-9

    def note_tick(self, ts1: int, t_sent: float, t_delivered: float | None) -> None:
        """A tick went out at ``t_sent``; ``t_delivered`` None: lost on the way (the link
        model): nothing to wait for."""
        self._last_tick_t = t_sent
        self.stats.ticks += 1
        if t_delivered is not None:
            self._ticks.append((ts1, t_delivered))

    def gate(self, t: float) -> bool:
        """True: vehicle time must not pass ``t`` yet (a delivered tick is unanswered)."""
        return self.engaged and bool(self._ticks) and self._ticks[0][1] <= t + 1e-9

    @property
    def is_waiting(self) -> bool:
        return self._waiting_since == self._waiting_since

    def wait_began(self, now: float) -> None:
        if self._waiting_since != self._waiting_since:
            self._waiting_since = now
            self.stats.waits += 1

    def waited(self, now: float) -> float:
        """Wall seconds the current wait has lasted (0 when not waiting)."""
        w = now - self._waiting_since
        return w if w == w else 0.0

    def wait_ended(self, now: float) -> None:
        w = self.waited(now)
        self.stats.wait_wall_s += w
        self.stats.wait_wall_max_s = max(self.stats.wait_wall_max_s, w)
        self._waiting_since = math.nan

    def release(self, why: str, t: float) -> list[tuple[str, list[Any]]]:
        """Free-running for good from vehicle time ``t``; the messages still held, per
        link (to be served now)."""
        if self.free:
            return []
        self.free = True
        self.stats.released_t = t
        self._ticks.clear()
        self._waiting_since = math.nan
        self.stats.released[why] = self.stats.released.get(why, 0) + 1
        held = list(self.windows.items())
        self.windows.clear()
        return held

    def reset(self) -> None:
        """A reboot: the old boot's ticks mean nothing any more (the new boot's ticks
        follow; the client's messages stay held to them)."""
        self._ticks.clear()
        self._last_tick_t = -math.inf
        self._waiting_since = math.nan
