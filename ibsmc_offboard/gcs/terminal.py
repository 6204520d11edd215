"""The terminal: full-screen drawing and single-key input on a TTY, plain lines otherwise."""

from __future__ import annotations

import os
from collections.abc import Sequence
from typing import IO, Any, TextIO


class Terminal:
    """Full-screen drawing and single-key input on a TTY; plain lines otherwise."""

    def __init__(self, out: TextIO, inp: IO[str] | None) -> None:
        self.out = out
        self.inp = inp
        self.tty_out = out.isatty()
        self.tty_in = inp is not None and inp.isatty()
        self._saved: Any = None

    def __enter__(self) -> Terminal:
        if self.tty_in and self.inp is not None:
            import termios
            import tty

            fd = self.inp.fileno()
            self._saved = termios.tcgetattr(fd)
            tty.setcbreak(fd)
        if self.tty_out:
            self.out.write("\x1b[?1049h\x1b[?25l")  # alternate screen, hide cursor
            self.out.flush()
        return self

    def __exit__(self, *exc: object) -> None:
        if self.tty_out:
            self.out.write("\x1b[?25h\x1b[?1049l")
            self.out.flush()
        if self._saved is not None and self.inp is not None:
            import termios

            termios.tcsetattr(self.inp.fileno(), termios.TCSADRAIN, self._saved)

    def size(self) -> tuple[int, int]:
        try:
            cols, rows = os.get_terminal_size(self.out.fileno())
        except (OSError, ValueError):
            cols, rows = 100, 40
        return cols, rows

    def draw(self, lines: Sequence[str], line: str = "") -> None:
        """The full screen on a TTY; otherwise ``line`` (one line per call)."""
        if self.tty_out:
            # every line placed by cursor address: no reliance on the tty's newline mode
            cols, rows = self.size()
            body = "".join(f"\x1b[{i + 1};1H{line[:cols - 1]}\x1b[K"
                           for i, line in enumerate(lines[:rows - 1]))
            self.out.write(body + f"\x1b[{min(len(lines), rows - 1) + 1};1H\x1b[J")
        else:
            self.out.write((line or " | ".join(lines[1:4])) + "\n")
        self.out.flush()

