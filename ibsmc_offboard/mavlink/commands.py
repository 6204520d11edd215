"""A COMMAND_LONG client for asyncio: one future per command, retries at their deadlines,
and retries that may be gated (held back until the caller says they are still wanted).

The bookkeeping (confirmation numbers, ACK matching, IN_PROGRESS, time-outs) is the
sans-I/O :class:`~ibsmc_offboard.mavlink.command_tracker.CommandTracker`; this module adds what an
asyncio caller needs around it: :meth:`CommandClient.submit` sends a command and returns a
future of its :class:`~ibsmc_offboard.mavlink.command_tracker.CommandOutcome`, :meth:`on_ack` and
:meth:`poll` (the caller's receive path and timer) complete the futures, and
:meth:`call` turns the outcome into the project's errors (``CommandRejected``,
``LinkTimeout``). A gated command (:meth:`gate`) is resent only when its gate allows:
a failsafe mode command must not be repeated from a stale picture of the vehicle
(PX4's Commander.cpp ``handle_command`` acts on every DO_SET_MODE it receives, a late
one included).
"""

from __future__ import annotations

import asyncio
from collections.abc import Awaitable, Callable
from typing import Any

from ..errors import CommandRejected, LinkTimeout
from .command_tracker import CommandOutcome, CommandRequest, CommandTracker
from .px4 import command_name

#: (command, target system, target component): one command of a kind per target at a time
CommandKey = tuple[int, int, int]


def command_long(mav: Any, req: CommandRequest) -> Any:
    """The COMMAND_LONG message of ``req`` (pymavlink's ``MAVLink`` object ``mav``)."""
    p = req.params
    return mav.command_long_encode(req.target_system, req.target_component, req.command,
                                   req.confirmation, p[0], p[1], p[2], p[3], p[4], p[5], p[6])


class CommandClient:
    """Commands in flight and their futures. ``send`` transmits one request (the first
    transmission and every retry); ``wake`` is called after a submission, whose retry
    deadline may be earlier than the caller's timer (:meth:`next_deadline`)."""

    def __init__(self, send: Callable[[CommandRequest], None], *, timeout_s: float,
                 retries: int, own_system: int, wake: Callable[[], None] | None = None
                 ) -> None:
        self.tracker = CommandTracker(timeout_s, retries, own_system=own_system)
        self._send = send
        self._wake = wake or (lambda: None)
        self._futures: dict[CommandKey, asyncio.Future[CommandOutcome]] = {}
        #: gated commands: key -> (allow(last sent, monotonic) -> bool, last sent)
        self._gated: dict[CommandKey, tuple[Callable[[float], bool], float]] = {}

    @property
    def own_system(self) -> int | None:
        return self.tracker.own_system

    @own_system.setter
    def own_system(self, sysid: int) -> None:
        self.tracker.own_system = sysid

    def next_deadline(self) -> float | None:
        """When :meth:`poll` must run next (monotonic), or None with nothing in flight."""
        return self.tracker.next_deadline()

    def pending(self, key: CommandKey) -> bool:
        return key in self._futures

    def submit(self, command: int, params: tuple[float, ...], sysid: int, compid: int,
               now: float) -> asyncio.Future[CommandOutcome]:
        """Send ``command`` now; the future completes with its outcome (ACK or time-out).
        A command of the same kind still in flight to the same target is withdrawn."""
        key = (int(command), sysid, compid)
        self.withdraw(key)
        req = self.tracker.submit(command, params, sysid, compid, now)
        fut: asyncio.Future[CommandOutcome] = asyncio.get_running_loop().create_future()
        self._futures[key] = fut
        self._send(req)
        self._wake()
        return fut

    def gate(self, key: CommandKey, allow: Callable[[float], bool], now: float) -> None:
        """Resend the command ``key`` only when ``allow(last_sent)`` holds."""
        self._gated[key] = (allow, now)

    def ungate(self, key: CommandKey) -> None:
        self._gated.pop(key, None)

    def _retry_allowed(self, req: CommandRequest, now: float) -> bool:
        key = (req.command, req.target_system, req.target_component)
        gate = self._gated.get(key)
        if gate is None:
            return True
        allow, sent = gate
        if not allow(sent):
            return False
        self._gated[key] = (allow, now)
        return True

    def _finish(self, outcome: CommandOutcome) -> None:
        key = (outcome.command, outcome.target_system, outcome.target_component)
        fut = self._futures.pop(key, None)
        if fut is not None and not fut.done():
            fut.set_result(outcome)

    def poll(self, now: float) -> None:
        """The retries due (the gated ones if allowed) and the commands timed out."""
        poll = self.tracker.poll(now)
        for req in poll.resend:
            if self._retry_allowed(req, now):
                self._send(req)
        for outcome in poll.finished:
            self._finish(outcome)

    def on_ack(self, msg: Any, t: float) -> None:
        """A COMMAND_ACK received at ``t``: completes its command's future when final."""
        outcome = self.tracker.on_ack(
            int(msg.command), int(msg.result), msg.get_srcSystem(), msg.get_srcComponent(), t,
            progress=int(getattr(msg, "progress", 0) or 0),
            result_param2=int(getattr(msg, "result_param2", 0) or 0),
            target_system=int(getattr(msg, "target_system", 0) or 0),
            target_component=int(getattr(msg, "target_component", 0) or 0))
        if outcome is None or not outcome.done:
            return
        self._finish(outcome)

    def withdraw(self, key: CommandKey) -> None:
        """Forget the command ``key``: no retry of it is ever sent; its future is
        cancelled."""
        fut = self._futures.pop(key, None)
        if fut is not None:
            self.tracker.cancel(*key)
            if not fut.done():
                fut.cancel()

    def withdraw_all(self) -> None:
        """Forget every command awaiting its ACK."""
        for key, fut in list(self._futures.items()):
            self.tracker.cancel(*key)
            if not fut.done():
                fut.cancel()
        self._futures.clear()

    def abandon_all(self, exc: BaseException) -> None:
        """End every command awaiting its ACK with ``exc``: the vehicle is gone (in
        lockstep its clock, by which the retries and the time-out run, has stopped)."""
        for key, fut in list(self._futures.items()):
            self.tracker.cancel(*key)
            if not fut.done():
                fut.set_exception(exc)
        self._futures.clear()

    async def call(self, command: int, params: tuple[float, ...], sysid: int, compid: int,
                   what: str, now: float, *,
                   reason: Callable[[], Awaitable[str]] | None = None) -> CommandOutcome:
        """:meth:`submit` and wait: the outcome if ACCEPTED; LinkTimeout if never
        acknowledged; CommandRejected otherwise, with the text ``reason()`` gives (the
        vehicle's STATUSTEXT) and a message that names the command."""
        outcome = await self.submit(command, params, sysid, compid, now)
        if outcome.timed_out:
            raise LinkTimeout(f"{what}: no COMMAND_ACK for {command_name(command)} after "
                              f"{outcome.attempts} attempts")
        if not outcome.accepted:
            text = await reason() if reason is not None else ""
            assert outcome.result is not None
            err = CommandRejected(command, outcome.result, text)
            # one line that names the command: "arm: MAV_CMD_COMPONENT_ARM_DISARM (400)
            # refused: TEMPORARILY_REJECTED (No offboard signal; ...)"
            err.args = (f"{what}: {command_name(command)} ({int(command)}) "
                        + str(err).replace(f"command {int(command)} ", "", 1),)
            raise err
        return outcome
