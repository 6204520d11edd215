"""The entry points of ``ibsmc-gcs``: the one-shot abort and the live view."""

from __future__ import annotations

import asyncio
import contextlib
import math
import os
import signal
import sys
import time
from typing import IO, Any, TextIO

from .. import __version__
from .recorder import TelemetryRecorder
from .state import KEYS
from .station import CommandOutcome, GcsConfig, GroundStation
from .terminal import Terminal

# ------------------------------------------------------------------------- entry points


async def run_abort(cfg: GcsConfig) -> CommandOutcome:
    """One-shot abort: find the vehicle, set the mode, wait for the ack (and heartbeat).

    Raises :class:`~ibsmc_offboard.errors.LinkTimeout` if no vehicle is heard in time.
    """
    from ..errors import LinkTimeout

    assert cfg.abort is not None
    async with GroundStation(cfg) as gs:
        if not await gs.wait_vehicle(cfg.timeout_s):
            raise LinkTimeout(f"no vehicle heard on {cfg.url} within {cfg.timeout_s:g} s")
        return await gs.set_mode(cfg.abort)



async def run_live(cfg: GcsConfig, out: TextIO, inp: IO[str] | None) -> int:
    """The live view until ``q``, Ctrl-C (exit 130) or ``cfg.duration_s``; returns the exit
    code."""
    loop = asyncio.get_running_loop()
    stop = asyncio.Event()
    recorder: TelemetryRecorder | None = None
    if cfg.record is not None:
        recorder = TelemetryRecorder(cfg.record, {"url": cfg.url, "version": __version__,
                                                  "started_unix_s": round(time.time(), 3)},
                                     on_error=_say)
    pending: set[asyncio.Task[Any]] = set()
    interrupted = False

    def on_interrupt() -> None:
        nonlocal interrupted
        interrupted = True
        stop.set()

    try:
        async with GroundStation(cfg) as gs:
            # Ctrl-C is the stop event's (exit 130), installed once MAVSDK's core is up:
            # not a cancellation of the main task, which once, beside two CPU hogs, left
            # the view running after a Ctrl-C (cause not found)
            with contextlib.suppress(NotImplementedError, RuntimeError, ValueError):
                loop.add_signal_handler(signal.SIGINT, on_interrupt)
            with Terminal(out, inp) as term:

                def key(ch: str) -> None:
                    ch = ch.lower()
                    if ch == "q":
                        stop.set()
                    elif ch in KEYS:
                        t = asyncio.create_task(gs.set_mode(KEYS[ch]))
                        pending.add(t)
                        t.add_done_callback(pending.discard)

                reading = False
                if term.tty_in and inp is not None:
                    fd = inp.fileno()

                    def readable() -> None:
                        try:
                            data = os.read(fd, 64).decode("utf-8", "ignore")
                        except OSError:
                            data = ""
                        for ch in data:
                            key(ch)

                    loop.add_reader(fd, readable)
                    reading = True
                # asyncio.wait, not wait_for, around the stop event: on Python 3.11
                # wait_for in a loop can lose a cancellation (Ctrl-C) (CPython gh-86296)
                stopped = asyncio.ensure_future(stop.wait())
                try:
                    end = None if cfg.duration_s is None else gs.clock() + cfg.duration_s
                    period = 1.0 / cfg.refresh_hz
                    plain_period = 1.0
                    last_plain = -math.inf
                    next_rec = gs.clock()
                    while not stop.is_set():
                        now = gs.clock()
                        if term.tty_out or now - last_plain >= plain_period:
                            cols, _rows = term.size()
                            term.draw(gs.screen(keys=term.tty_in, width=max(40, cols)),
                                      "" if term.tty_out else gs.status_line())
                            last_plain = now
                        if recorder is not None and now >= next_rec:
                            recorder.write(gs.record_row())
                            next_rec = max(next_rec + 1.0 / cfg.record_rate_hz, now)
                        if end is not None and now >= end:
                            break
                        wait = period if recorder is None else min(
                            period, max(0.0, next_rec - gs.clock()))
                        await asyncio.wait({stopped}, timeout=max(0.01, wait))
                    if pending:  # let an abort in flight finish
                        await asyncio.wait(set(pending), timeout=cfg.ack_timeout_s + 4.0)
                finally:
                    stopped.cancel()
                    if reading and inp is not None:
                        loop.remove_reader(inp.fileno())
    finally:
        with contextlib.suppress(NotImplementedError, RuntimeError, ValueError):
            loop.remove_signal_handler(signal.SIGINT)
        if recorder is not None:
            recorder.close()
    incomplete = recorder.incomplete() if recorder is not None else None
    if incomplete:
        _say(incomplete)
    if interrupted:
        return 130
    return EXIT_RECORD_INCOMPLETE if incomplete else 0


#: ``ibsmc-gcs`` ran to its end but the ``--record`` file could not be written in full (a
#: full disk), as ibsmc-fly's exit 6 for its flight log.
EXIT_RECORD_INCOMPLETE = 6


def _say(text: str) -> None:
    """One line on stderr (the live view draws on stdout); never raises."""
    with contextlib.suppress(OSError, ValueError):
        print(f"ibsmc-gcs: {text}", file=sys.stderr, flush=True)
