"""The console scripts, one module each, and the little they share.

What lives here is what more than one CLI does the same way: the one line and exit code an
error ends a command with, progress lines, and the MAVLink 2 signing options
(``ibsmc-fly``, ``ibsmc-gcs`` and the mock's ``ibsmc-sim`` take the same three). Kept free
of heavy imports: every CLI imports this before it parses its options.
"""

from __future__ import annotations

import argparse
import math
from collections.abc import Callable
from pathlib import Path
from typing import NoReturn, TextIO

from ..errors import IbsmcError, UsageError


def error_exit(prog: str, exc: BaseException, err: TextIO) -> int:
    """Print the one line that ``exc`` ends the command ``prog`` with; its exit code.

    * :class:`~ibsmc_offboard.errors.IbsmcError`: ``prog: error: message``, the error's
      own ``exit_code`` (2 config/mission/usage, 3 link, 4 refused, 5 aborted);
    * :class:`KeyboardInterrupt`: ``prog: interrupted``, 130;
    * :class:`ValueError` (a bad value the project did not wrap): ``prog: error: message``, 2;
    * :class:`OSError` (a file that cannot be read or written): ``prog: error: reason:
      file``, 2.

    The caller's ``except`` names which of these it turns into an exit code; anything
    else is raised again (a bug: a traceback and exit 1).
    """
    if isinstance(exc, IbsmcError):
        text, code = f"error: {exc}", exc.exit_code
    elif isinstance(exc, KeyboardInterrupt):
        text, code = "interrupted", 130
    elif isinstance(exc, ValueError):
        text, code = f"error: {exc}", 2
    elif isinstance(exc, OSError):
        text = f"error: {exc.strerror or exc}" + (f": {exc.filename}" if exc.filename else "")
        code = 2
    else:
        raise exc
    print(f"{prog}: {text}", file=err, flush=True)
    return code


class OneLineParser(argparse.ArgumentParser):
    """argparse that reports a usage error as one line (``prog: error: why (see
    --help)``) and exit code 2, instead of the usage block and the message."""

    def error(self, message: str) -> NoReturn:
        self.exit(2, f"{self.prog}: error: {message} (see --help)\n")


def progress_printer(prog: str, err: TextIO, *, quiet: bool = False) -> Callable[[str], None]:
    """A ``report(text)`` callback printing ``prog: text`` lines on ``err`` (none if quiet).

    A stream that cannot be written any more (the terminal hung up, SIGHUP: EIO; a closed
    pipe) silences it instead of raising into the flight, which goes on (and lands)."""
    dead = False

    def report(text: str) -> None:
        nonlocal dead
        if quiet or dead:
            return
        try:
            print(f"{prog}: {text}", file=err, flush=True)
        except (OSError, ValueError):     # EIO, EPIPE; ValueError: the stream was closed
            dead = True
    return report


def add_signing_arguments(p: argparse.ArgumentParser, *, prog: str, key_help: str,
                          require_help: str) -> None:
    """``--signing-key FILE``, ``--[no-]signing-require`` and ``--signing-timestamp FILE``.

    The help of the first two is the caller's (what a key means differs between the
    vehicle and its clients); the timestamp file defaults to the key file + ``.PROG.ts``.
    """
    p.add_argument("--signing-key", type=Path, default=None, metavar="FILE", help=key_help)
    p.add_argument("--signing-require", action=argparse.BooleanOptionalAction, default=True,
                   help=require_help)
    p.add_argument("--signing-timestamp", type=Path, default=None, metavar="FILE",
                   help=f"where the signing timestamp persists (default: the key file + "
                        f".{prog}.ts)")


# ------------------------------------------------------------------ option types
# argparse ``type=`` callables shared by every command: a value outside its range, NaN,
# an infinity or a number too long to hold is refused by argparse as one line naming the
# option (exit 2), before anything runs. New options take one of these.


def number(option: str, lo: float, hi: float) -> Callable[[str], float]:
    """A finite float in ``lo..hi`` (inclusive)."""
    def conv(text: str) -> float:
        try:
            v = float(text)
        except (ValueError, OverflowError):
            raise argparse.ArgumentTypeError(f"{option} must be a number, got {text!r}") \
                from None
        if not (math.isfinite(v) and lo <= v <= hi):
            raise argparse.ArgumentTypeError(f"{option} must be in {lo:g}..{hi:g}, got "
                                             f"{text}")
        return v
    conv.__name__ = "number"
    return conv


def integer(option: str, lo: int, hi: int) -> Callable[[str], int]:
    """An integer in ``lo..hi`` (inclusive); at most 12 digits read."""
    def conv(text: str) -> int:
        t = text.strip()
        digits = t.lstrip("+-")
        if not digits.isdigit() or not digits.isascii() or len(digits) > 12:
            raise argparse.ArgumentTypeError(f"{option} must be an integer in {lo}..{hi}, "
                                             f"got {text[:40]!r}")
        v = int(t)
        if not lo <= v <= hi:
            raise argparse.ArgumentTypeError(f"{option} must be in {lo}..{hi}, got {v}")
        return v
    conv.__name__ = "integer"
    return conv


def port(option: str, *, zero_ok: bool = False) -> Callable[[str], int]:
    """A UDP/TCP port, 1..65535 (0 too with ``zero_ok``: the OS picks one)."""
    return integer(option, 0 if zero_ok else 1, 65535)


def output_path(option: str) -> Callable[[str], Path]:
    """A file the command will write: checked now, before any link opens
    (:func:`ibsmc_offboard.fileio.check_writable`: devices such as /dev/full refused)."""
    def conv(text: str) -> Path:
        from ..fileio import check_writable

        try:
            check_writable(text, option)
        except UsageError as exc:
            raise argparse.ArgumentTypeError(str(exc)) from None
        return Path(text)
    conv.__name__ = "path"
    return conv


def output_dir(option: str) -> Callable[[str], Path]:
    """A folder the command will write into: an existing writable folder, or one that
    can be created; it is not created here (a command refused later leaves nothing
    behind): the writers create it."""
    def conv(text: str) -> Path:
        from ..fileio import check_creatable_dir

        try:
            check_creatable_dir(text, f"{option} {text}")
        except UsageError as exc:
            raise argparse.ArgumentTypeError(str(exc)) from None
        return Path(text)
    conv.__name__ = "folder"
    return conv


def host(option: str, *, bind: bool = False) -> Callable[[str], str]:
    """A host: with ``bind``, an address to listen on (an IP literal, or localhost);
    else an IP literal or a host name the resolver can be handed. The rules of the link
    URLs (:func:`ibsmc_offboard.mavlink.transport.parse_url`)."""
    def conv(text: str) -> str:
        from ..mavlink.transport import parse_url

        literal = f"[{text}]" if ":" in text else text
        try:
            parse_url(f"{'udp' if bind else 'udpout'}://{literal}:1")
        except UsageError as exc:
            why = str(exc).split(": ", 1)[-1]
            raise argparse.ArgumentTypeError(f"{option} {text[:60]!r}: {why}") from None
        return text
    conv.__name__ = "host"
    return conv
