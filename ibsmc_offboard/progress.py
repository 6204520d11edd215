"""A progress display for long commands (``python -m bench.campaign``, ``ibsmc-replicate
--all-readings``, the fleet bench), on stderr.

On a terminal one line is rewritten in place (``\\r``) at every step: done/total, percent,
elapsed, an estimate of the time left, the last step's detail. Anywhere else (a log file,
CI) it prints whole lines, and only when another tenth of the work is done or
``every_s`` (30 s) have passed since the last line, and once at the end: a 200-flight
campaign writes a dozen lines, not 200.
"""

from __future__ import annotations

import sys
import time
from collections.abc import Callable
from typing import TextIO


def _clock(s: float) -> str:
    s = max(0.0, s)
    m, sec = divmod(int(round(s)), 60)
    h, m = divmod(m, 60)
    return f"{h}:{m:02d}:{sec:02d}" if h else f"{m}:{sec:02d}"


class Progress:
    """``total`` steps of ``what``; :meth:`step` after each, :meth:`close` at the end."""

    def __init__(self, total: int, what: str, stream: TextIO | None = None, *,
                 every_s: float = 30.0, clock: Callable[[], float] = time.monotonic) -> None:
        self.total = max(0, int(total))
        self.what = what
        self.stream = stream if stream is not None else sys.stderr
        self.every_s = every_s
        self.clock = clock
        self.done = 0
        self.t0 = clock()
        self._last_line_t = self.t0
        self._next_tenth = 1
        self._width = 0
        try:
            self.tty = bool(self.stream.isatty())
        except (AttributeError, ValueError):
            self.tty = False

    def line(self, detail: str = "") -> str:
        elapsed = self.clock() - self.t0
        pct = 100.0 * self.done / self.total if self.total else 100.0
        text = f"{self.what}: {self.done}/{self.total} ({pct:.0f} %), {_clock(elapsed)}"
        if 0 < self.done < self.total:
            text += f", about {_clock(elapsed / self.done * (self.total - self.done))} left"
        return text + (f": {detail}" if detail else "")

    def _write(self, text: str) -> None:
        try:
            self.stream.write(text)
            self.stream.flush()
        except (OSError, ValueError):   # a closed or full stderr never stops the work
            pass

    def step(self, detail: str = "", n: int = 1) -> None:
        self.done = min(self.total, self.done + n)
        now = self.clock()
        if self.tty:
            text = self.line(detail)
            pad = max(0, self._width - len(text))
            self._width = len(text)
            self._write("\r" + text + " " * pad)
            if self.done >= self.total:
                self._write("\n")
            return
        tenth = self.done * 10 // self.total if self.total else 10
        if tenth >= self._next_tenth or now - self._last_line_t >= self.every_s \
                or self.done >= self.total:
            self._next_tenth = tenth + 1
            self._last_line_t = now
            self._write(self.line(detail) + "\n")

    def close(self) -> None:
        """End the display (a terminal's line is ended if the steps fell short)."""
        if self.tty and 0 < self.done < self.total:
            self._write("\n")
