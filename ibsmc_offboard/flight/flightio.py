"""The flight's link and clock, a collaborator :class:`~ibsmc_offboard.flight.base.FlightBase`
builds and holds as ``io``: its clock (the monotonic clock, in lockstep the vehicle's),
sending (in lockstep gathered into one datagram per answer), and the waits on updates
(:meth:`FlightIO.until`). It is given what it reads (the link, the codec, the telemetry,
the lockstep switch, the stall watch whose ``clock0`` the clock runs on after a stall) and
shares no other state with the flight.
"""

from __future__ import annotations

import asyncio
import math
import time
from collections.abc import Callable
from typing import Any

from ..errors import LinkTimeout
from ..mavlink.codec import MavCodec
from ..mavlink.transport import Link
from ..vehicle import VehicleState
from .config import CORK_BYTES, LOCKSTEP_SILENCE_S
from .timing import StallWatch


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


class FlightIO:
    """The link, the clock and the waits of a flight (the module's docstring). ``stall``
    is set by the flight once built (its clock is this one): until then the clock has
    seen no stall."""

    def __init__(self, *, lockstep: bool, link: Link, codec: MavCodec,
                 state: VehicleState) -> None:
        self.lockstep = lockstep
        self.link, self.codec, self.state = link, codec, state
        self.stall: StallWatch | None = None
        #: frames gathered while the lockstep reader takes a datagram (None: send at once)
        self.corked: list[bytes] | None = None
        #: the waits of until: (future, predicate in lockstep, deadline on the clock)
        self._waiters: list[tuple[asyncio.Future[None], Callable[[], bool] | None,
                                  float]] = []
        self._clock_last = 0.0              # the lockstep clock (:meth:`clock`)
        self._clock_offset = 0.0
        #: when the last datagram came (monotonic: the lockstep's one wall-clock rule, a
        #: silent vehicle); the reader sets it
        self.last_rx_wall = time.monotonic()

    def clock(self) -> float:
        """The flight's clock (s): the monotonic clock; in lockstep the vehicle's time (the
        newest ``time_boot_ms`` held), so that every timeout, retry and watchdog of a
        lockstep flight runs on what the vehicle did, not on how fast the host was."""
        if not self.lockstep:
            return time.monotonic()
        clock0 = self.stall.clock0 if self.stall is not None else None
        if clock0 is not None:
            # after a stall the simulator has left the lockstep: the flight's clock runs
            # on at the wall's rate from the vehicle time it had, so what was held ages
            c0, w0 = clock0
            return c0 + (time.monotonic() - w0)
        t = self.state.newest_time_s()
        t = t if t > 0.0 else 0.0
        if t < self._clock_last - 1.0:       # a reboot: the clock runs on from where it was
            self._clock_offset += self._clock_last
        self._clock_last = t
        return self._clock_offset + t

    def send(self, msg: Any) -> None:
        self.send_bytes(self.codec.encode(msg))

    def send_bytes(self, data: bytes) -> None:
        """To the vehicle at once, or, while the lockstep reader takes a datagram
        (:attr:`corked`), with the rest of its answer: the frames one datagram, the tick's
        answer last (the vehicle holds them all to that answer anyway; one datagram
        instead of two or three wakes its process once)."""
        if self.corked is not None:
            self.corked.append(data)
            if sum(len(b) for b in self.corked) < CORK_BYTES:
                return
            data = b"".join(self.corked)
            self.corked.clear()
        self.link.send(data)

    def uncork(self, *, keep: bool = False) -> None:
        """Send what the lockstep reader gathered (:meth:`send_bytes`); ``keep``: and go
        on gathering."""
        corked = self.corked
        self.corked = [] if keep and corked is not None else None
        if corked:
            self.link.send(b"".join(corked))

    def notify(self, *, all_waiters: bool = False) -> None:
        """Wake the waits of :meth:`until`. In lockstep only those whose predicate now
        holds or whose deadline has passed (``all_waiters``: every one, for its wall-clock
        checks): a wait woken to find its predicate still false would cost an event-loop
        round per message, most of a lockstep flight's CPU."""
        waiters, self._waiters = self._waiters, []
        keep = self._waiters
        now = math.nan
        for w, predicate, deadline in waiters:
            if w.done():
                continue
            if predicate is not None and not all_waiters:
                if now != now:
                    now = self.clock()
                if now < deadline and not predicate():
                    keep.append((w, predicate, deadline))
                    continue
            w.set_result(None)

    async def until(self, predicate: Callable[[], bool], timeout_s: float, what: str) -> None:
        """Wait (``timeout_s`` of the flight's :meth:`clock`) until ``predicate()`` holds
        after some update. In lockstep a vehicle silent for LOCKSTEP_SILENCE_S of wall time
        ends the wait too: its clock has stopped."""
        deadline = self.clock() + timeout_s
        loop = asyncio.get_running_loop()
        while not predicate():
            remaining = deadline - self.clock()
            if remaining <= 0:
                raise LinkTimeout(f"timed out after {timeout_s:.1f} s waiting for {what}")
            if self.lockstep:
                silent = time.monotonic() - self.last_rx_wall
                if silent > LOCKSTEP_SILENCE_S:
                    raise LinkTimeout(f"the lockstep vehicle has sent nothing for "
                                      f"{silent:.0f} s (wall) while waiting for {what}")
            # a plain future and a timer, not asyncio.wait_for: on Python 3.11 wait_for
            # loses a cancellation that arrives as its future completes, and notify
            # completes these futures on every datagram (in lockstep no timer: the
            # lockstep watch wakes them on the wall clock, _lockstep_watch)
            fut: asyncio.Future[None] = loop.create_future()
            self._waiters.append((fut, predicate if self.lockstep else None,
                                  deadline))
            timer = None if self.lockstep else \
                loop.call_later(min(remaining, 0.1), _resolve, fut)
            try:
                await fut
            finally:
                if timer is not None:
                    timer.cancel()
