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
  the achieved real-time factor falls. It never runs a burst of seconds of vehicle time on
  inputs that waited (the old loop did, and acted on seconds-old setpoints).
* **Lockstep** (:class:`Lockstep`, ``ibsmc-sim --lockstep``). Once an offboard client
  stamps its setpoints with the ``time_boot_ms`` of the LOCAL_POSITION_NED sample they were
  computed from (``ibsmc-fly`` does), vehicle time stops at each later sample's delivery
  until the setpoint computed from it has arrived; that setpoint then takes effect
  :attr:`LockstepConfig.delay_s` later in vehicle time (the modelled compute delay of a
  companion computer; a link model's uplink latency comes on top). The client's own speed
  then cannot change what it flies: it sees every sample at the same vehicle time, and its
  answer acts at the same vehicle time, on an idle or a loaded host.

  A sample the client leaves unanswered for :attr:`LockstepConfig.answer_wait_s` of
  wall time (it chose not to control on it, or it never arrived) is passed over: the
  vehicle flies on its last setpoint. The wait counts from the client's last answer, and
  once it is over every sample delivered by then is passed over at once: the client has
  had them all at least that long. A burst of lost samples then costs one wait, not one
  each. (It did cost one each: before the lockstep engages the mock free-runs, at
  ``--speed 0`` flat out, and a client slower than that, such as one ``ibsmc-fly``
  reading a fleet's links on one event loop, overflows its socket's receive buffer; the
  kernel drops the newest datagrams. The samples lost were still owed answers when the
  client engaged the lockstep, and with vehicle time standing 0.3 s for each, the
  client, sent nothing meanwhile, saw its telemetry go stale: the fleet test's stalled
  preflight.) The lockstep is released (the mock free-runs with PX4's rules, offboard
  loss after ``COM_OF_LOSS_T`` included) when the client answers nothing for
  :attr:`LockstepConfig.grace_s` of wall time (a frozen or crashed client), when the
  vehicle leaves OFFBOARD or disarms (the client has stopped streaming on purpose), or when
  the vehicle reboots. The next stamped setpoint engages it again (after a release on
  purpose, disarmed or left OFFBOARD, only once the grace has passed: the last setpoints
  of a flight that ended must not hold the clock while nobody answers). Clients that do not
  stamp their setpoints (MAVSDK's offboard plugin sends ``time_boot_ms`` 0) never engage
  it: they fly the free-running mock.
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
#: wall time a lockstep client may go without answering any sample before the mock
#: free-runs
DEFAULT_LOCKSTEP_GRACE_S = 2.0
#: wall time one sample may wait for its answer before it is passed over
DEFAULT_ANSWER_WAIT_S = 0.3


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
    #: a sample left unanswered this long (wall s) is passed over: the vehicle flies on
    #: its last setpoint, as PX4 does when one is late (a client that decided not to
    #: control on that sample). Below a client's own telemetry watchdog (ibsmc-fly: 0.75
    #: s), so that the wait cannot look like a lost link to it.
    answer_wait_s: float = DEFAULT_ANSWER_WAIT_S


@dataclass
class LockstepStats:
    engaged: int = 0             # times a stamped client engaged the lockstep
    released: dict[str, int] = field(default_factory=dict)   # why -> count
    samples: int = 0             # samples the vehicle waited for an answer to
    answered: int = 0
    waits: int = 0               # times the mock had to wait (the client was slower)
    wait_wall_s: float = 0.0     # wall time spent waiting, in all
    wait_wall_max_s: float = 0.0
    early: int = 0               # answers held back to their vehicle time
    passed_over: int = 0         # samples left unanswered past answer_wait_s

    def as_dict(self) -> dict[str, Any]:
        return {"engaged": self.engaged, "released": dict(self.released),
                "samples": self.samples, "answered": self.answered, "waits": self.waits,
                "wait_wall_s": round(self.wait_wall_s, 3),
                "wait_wall_max_s": round(self.wait_wall_max_s, 3), "early": self.early,
                "passed_over": self.passed_over}


class Lockstep:
    """Which link is in lockstep, the samples it owes answers to, and the held answers.

    ``note_sample`` is called for every LOCAL_POSITION_NED a link sends (its stamp and the
    vehicle time it reaches the client); ``answer`` for every stamped setpoint; ``gate``
    before every physics step says whether vehicle time must stop here.
    """

    #: samples remembered per link for engaging: free-running flat out before it engages,
    #: the mock sends thousands of samples a wall second, and a client's first answer may
    #: come a few hundred samples late (10 s of vehicle time at 50 Hz)
    RECENT = 512

    def __init__(self, cfg: LockstepConfig) -> None:
        self.cfg = cfg
        self.stats = LockstepStats()
        self.link: str | None = None                   # the engaged link's name
        #: link -> recent samples (stamp ms, vehicle time delivered)
        self._recent: dict[str, deque[tuple[int, float]]] = {}
        self._pending: deque[tuple[int, float]] = deque()   # (stamp ms, delivered t)
        self._waiting_since = math.nan                 # wall time the current wait began
        self._quiet_until = -math.inf                  # no engaging before (wall time)
        self.last_answer_wall = math.inf               # the engaged client's last answer

    @property
    def engaged(self) -> bool:
        return self.link is not None

    def note_sample(self, link: str, stamp_ms: int, t_delivered: float) -> None:
        recent = self._recent.get(link)
        if recent is None:
            recent = self._recent[link] = deque(maxlen=self.RECENT)
        recent.append((stamp_ms, t_delivered))
        if link == self.link:
            self._pending.append((stamp_ms, t_delivered))
            self.stats.samples += 1

    def answer(self, link: str, stamp_ms: int, t: float, now: float = math.inf
               ) -> float | None:
        """A setpoint stamped ``stamp_ms`` arrived on ``link`` at vehicle time ``t``
        (wall time ``now``, monotonic s).

        Returns the vehicle time it is to take effect at (it answers a sample of the
        lockstep), or None (not a lockstep answer: act on it now). After a release on
        purpose (disarmed, left OFFBOARD) the link engages again only ``grace_s`` of wall
        time later: the last setpoints of a flight that ended do not hold the clock."""
        if stamp_ms <= 0:
            return None
        if self.link is None:
            if now < self._quiet_until:
                return None
            recent = self._recent.get(link)
            if not recent or not recent[0][0] <= stamp_ms <= recent[-1][0]:
                return None
            match = [d for s, d in recent if s == stamp_ms]
            if not match:
                return None
            self.link = link
            self.last_answer_wall = now
            self.stats.engaged += 1
            # the samples after the one answered are owed an answer from now on
            assert recent is not None
            self._pending = deque((s, d) for s, d in recent if s > stamp_ms)
            self._waiting_since = math.nan
            return max(match[0] + self.cfg.delay_s, t)
        if link != self.link:
            return None
        delivered = None
        while self._pending and self._pending[0][0] <= stamp_ms:
            _, delivered = self._pending.popleft()
            self.stats.answered += 1
        if delivered is None:
            return None            # a repeat or an older stamp: not an answer, act now
        self.last_answer_wall = now
        due = delivered + self.cfg.delay_s
        if due > t + 1e-9:
            self.stats.early += 1
        return max(due, t)

    def gate(self, t: float) -> bool:
        """True: vehicle time must not pass ``t`` yet (a delivered sample is unanswered)."""
        return bool(self._pending) and self._pending[0][1] <= t + 1e-9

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

    def quiet_s(self, now: float) -> float:
        """Wall seconds of the current wait without an answer from the client (0 when
        not waiting): since the wait began or the client's last answer, the later. A
        client still answering its backlog is not passed over."""
        if not self.is_waiting:
            return 0.0
        return now - max(self._waiting_since, self.last_answer_wall)

    def pass_over(self, t: float = -math.inf) -> None:
        """The samples delivered by vehicle time ``t`` stay unanswered, and at least the
        oldest: the vehicle moves on without them (the lockstep stays engaged). The wait
        has held vehicle time at ``t``, so the client has had every one of them for as
        long as it has been quiet (a burst lost in its socket, or a choice not to
        answer)."""
        pending = self._pending
        if pending:
            pending.popleft()
            self.stats.passed_over += 1
        while pending and pending[0][1] <= t + 1e-9:
            pending.popleft()
            self.stats.passed_over += 1

    def wait_ended(self, now: float) -> None:
        w = self.waited(now)
        self.stats.wait_wall_s += w
        self.stats.wait_wall_max_s = max(self.stats.wait_wall_max_s, w)
        self._waiting_since = math.nan

    def release(self, why: str, now: float = -math.inf, *, on_purpose: bool = False
                ) -> None:
        if self.link is None:
            return
        if on_purpose:
            self._quiet_until = now + self.cfg.grace_s
        self.link = None
        self._pending.clear()
        self._waiting_since = math.nan
        self.stats.released[why] = self.stats.released.get(why, 0) + 1

    def reset(self) -> None:
        """A reboot: the old boot's stamps mean nothing any more."""
        self.release("reboot")
        self._recent.clear()
