"""The sans-I/O half of MAVLink's command protocol: COMMAND_LONG / COMMAND_INT out,
COMMAND_ACK in, with retries, IN_PROGRESS and time-outs, as MAVSDK's
``MavlinkCommandSender`` runs it (PX4 sends its own commands to other components with
the same protocol: src/modules/mavlink/mavlink_command_sender.cpp).

:class:`CommandTracker` takes ``now`` as an argument and never sleeps; the asyncio client
around it (futures, gated retries) is :mod:`ibsmc_offboard.mavlink.commands`.
"""

from __future__ import annotations

from collections.abc import Iterable, Sequence
from dataclasses import dataclass, field

from .px4 import MavResult, command_name, result_name


@dataclass(frozen=True)
class CommandRequest:
    """One transmission to make: COMMAND_LONG (``use_int`` False) or COMMAND_INT fields.

    For COMMAND_INT, ``params[4]``/``[5]`` are x/y (sent as int32, e.g. lat/lon e7) and
    ``params[6]`` is z; ``frame`` is its coordinate frame.
    """

    command: int
    target_system: int
    target_component: int
    params: tuple[float, float, float, float, float, float, float]
    confirmation: int = 0
    use_int: bool = False
    frame: int = 0
    attempt: int = 1


@dataclass(frozen=True)
class CommandOutcome:
    """How a command ended (``done``) or progressed (IN_PROGRESS, ``done`` False).

    ``result`` is a MAV_RESULT, or None when every attempt timed out.
    """

    command: int
    target_system: int
    target_component: int
    result: int | None
    attempts: int
    elapsed_s: float
    done: bool = True
    progress: int | None = None
    result_param2: int = 0

    @property
    def accepted(self) -> bool:
        return self.result == MavResult.ACCEPTED

    @property
    def timed_out(self) -> bool:
        return self.result is None

    def describe(self) -> str:
        what = "timed out" if self.result is None else result_name(self.result)
        return (f"{command_name(self.command)} to {self.target_system}/"
                f"{self.target_component}: {what} after {self.attempts} attempt(s)")


@dataclass
class _Pending:
    request: CommandRequest
    first_sent: float
    deadline: float
    attempts: int = 1
    progress: int | None = None


@dataclass
class TrackerPoll:
    """What :meth:`CommandTracker.poll` asks for: resend these, report these."""

    resend: list[CommandRequest] = field(default_factory=list)
    finished: list[CommandOutcome] = field(default_factory=list)


class CommandTracker:
    """Match COMMAND_ACKs to commands in flight; retry on timeout (MAVSDK's rules).

    ``submit`` returns the first transmission (confirmation 0); ``poll(now)`` returns the
    retransmissions due (confirmation incremented each time) and the commands that ran out
    of attempts; ``on_ack`` ends (or, for IN_PROGRESS, extends) the matching command. One
    command per (command id, target system, target component) may be in flight.

    A command is matched by the ACK's ``command`` and its *source* system/component: the
    source system must equal the target; a target component of 0 (broadcast) accepts any
    source component. ACKs addressed to someone else (``target_system``/``_component`` set
    and not ours) are ignored when ``own_system`` is given.
    """

    def __init__(self, timeout_s: float = 1.0, retries: int = 3, *,
                 in_progress_timeout_s: float = 3.0, own_system: int | None = None,
                 own_component: int | None = None) -> None:
        if timeout_s <= 0 or retries < 0:
            raise ValueError("timeout_s must be > 0 and retries >= 0")
        self.timeout_s = timeout_s
        self.retries = retries
        self.in_progress_timeout_s = in_progress_timeout_s
        self.own_system = own_system
        self.own_component = own_component
        self._pending: dict[tuple[int, int, int], _Pending] = {}
        self.unmatched_acks = 0

    def __len__(self) -> int:
        return len(self._pending)

    def in_flight(self, command: int, target_system: int, target_component: int) -> bool:
        return (int(command), target_system, target_component) in self._pending

    def submit(self, command: int, params: Sequence[float], target_system: int,
               target_component: int, now: float, *, use_int: bool = False,
               frame: int = 0) -> CommandRequest:
        """Start a command; returns the first transmission. ValueError if already in flight."""
        key = (int(command), int(target_system), int(target_component))
        if key in self._pending:
            raise ValueError(f"{command_name(command)} to {target_system}/{target_component} "
                             "is already in flight")
        p = tuple(float(x) for x in params) + (0.0,) * (7 - len(params))
        if len(p) != 7:
            raise ValueError("a command has at most 7 params")
        request = CommandRequest(int(command), int(target_system), int(target_component),
                                 (p[0], p[1], p[2], p[3], p[4], p[5], p[6]), 0, use_int, frame)
        self._pending[key] = _Pending(request, now, now + self.timeout_s)
        return request

    def cancel(self, command: int, target_system: int, target_component: int) -> bool:
        return self._pending.pop((int(command), target_system, target_component), None) \
            is not None

    def on_ack(self, command: int, result: int, src_system: int, src_component: int,
               now: float, *, progress: int | None = None, result_param2: int = 0,
               target_system: int = 0, target_component: int = 0) -> CommandOutcome | None:
        """Feed a COMMAND_ACK; the outcome of the command it answers, or None."""
        if self.own_system is not None and target_system not in (0, self.own_system):
            self.unmatched_acks += 1
            return None
        if self.own_component is not None and target_system != 0 \
                and target_component not in (0, self.own_component):
            self.unmatched_acks += 1
            return None
        key = (int(command), int(src_system), int(src_component))
        pending = self._pending.get(key)
        if pending is None:
            pending = self._pending.get((int(command), int(src_system), 0))
            key = (int(command), int(src_system), 0)
        if pending is None:
            self.unmatched_acks += 1
            return None
        req = pending.request
        if result == MavResult.IN_PROGRESS:
            pending.progress = progress
            pending.deadline = now + self.in_progress_timeout_s
            return CommandOutcome(req.command, req.target_system, req.target_component,
                                  int(result), pending.attempts, now - pending.first_sent,
                                  done=False, progress=progress, result_param2=result_param2)
        del self._pending[key]
        return CommandOutcome(req.command, req.target_system, req.target_component,
                              int(result), pending.attempts, now - pending.first_sent,
                              progress=progress, result_param2=result_param2)

    def next_deadline(self) -> float | None:
        return min((p.deadline for p in self._pending.values()), default=None)

    def poll(self, now: float) -> TrackerPoll:
        """Retransmissions due at ``now`` and commands that have run out of attempts."""
        out = TrackerPoll()
        for key, pending in list(self._pending.items()):
            if now < pending.deadline:
                continue
            req = pending.request
            if pending.progress is not None or pending.attempts > self.retries:
                # IN_PROGRESS went silent, or no attempts left: give up
                del self._pending[key]
                out.finished.append(CommandOutcome(
                    req.command, req.target_system, req.target_component, None,
                    pending.attempts, now - pending.first_sent, progress=pending.progress))
                continue
            pending.attempts += 1
            pending.deadline = now + self.timeout_s
            new = CommandRequest(req.command, req.target_system, req.target_component,
                                 req.params, min(req.confirmation + pending.attempts - 1, 255),
                                 req.use_int, req.frame, pending.attempts)
            out.resend.append(new)
        return out

    def pending(self) -> Iterable[CommandRequest]:
        return [p.request for p in self._pending.values()]
