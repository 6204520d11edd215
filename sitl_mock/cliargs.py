"""The mock's command-line pieces: option types, the one-line error, the parser.

``ibsmc-sim`` reads like PX4's tools and like the project's other commands: a bad value is
refused by argparse as one line naming the option (exit 2) before anything runs, a usage
error is one line ending "(see --help)", and an error met later ends the command with one
line ``ibsmc-sim: error: ...`` and its exit code. The mock's own code, so that the mock
shares nothing with the client but the wire (docs/architecture.md).
"""

from __future__ import annotations

import argparse
import math
from collections.abc import Callable
from pathlib import Path
from typing import NoReturn, TextIO

from ibsmc_offboard.errors import IbsmcError, UsageError
from ibsmc_offboard.fileio import check_writable
from ibsmc_offboard.mavlink.transport import parse_url


class OneLineParser(argparse.ArgumentParser):
    """argparse with a usage error as one line (``prog: error: why (see --help)``), exit 2."""

    def error(self, message: str) -> NoReturn:
        self.exit(2, f"{self.prog}: error: {message} (see --help)\n")


def error_exit(prog: str, exc: BaseException, err: TextIO) -> int:
    """Print the one line ``exc`` ends ``prog`` with and return its exit code: the
    project's errors their own code (2 config or usage, 3 link, ...), a bare ValueError
    or OSError 2, an interrupt 130; anything else is raised again (a bug)."""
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


def number(option: str, lo: float, hi: float) -> Callable[[str], float]:
    """A finite float within ``lo..hi``."""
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
    """An integer within ``lo..hi`` (at most 12 digits read)."""
    def conv(text: str) -> int:
        t = text.strip()
        digits = t[1:] if t[:1] in "+-" else t
        if not (digits.isascii() and digits.isdigit()) or len(digits) > 12:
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
    """A file the mock will write, checked before any link opens (a device, a folder or
    an unwritable place refused)."""
    def conv(text: str) -> Path:
        try:
            check_writable(text, option)
        except UsageError as exc:
            raise argparse.ArgumentTypeError(str(exc)) from None
        return Path(text)
    conv.__name__ = "path"
    return conv


def host(option: str, *, bind: bool = False) -> Callable[[str], str]:
    """A host as the link URLs take it (the wire's grammar): with ``bind`` an address to
    listen on, else an address or a name to send to."""
    def conv(text: str) -> str:
        literal = f"[{text}]" if ":" in text else text
        try:
            parse_url(f"{'udp' if bind else 'udpout'}://{literal}:1")
        except UsageError as exc:
            why = str(exc).split(": ", 1)[-1]
            raise argparse.ArgumentTypeError(f"{option} {text[:60]!r}: {why}") from None
        return text
    conv.__name__ = "host"
    return conv


def add_signing_arguments(p: argparse.ArgumentParser, *, key_help: str,
                          require_help: str) -> None:
    """``--signing-key FILE``, ``--[no-]signing-require``, ``--signing-timestamp FILE``."""
    p.add_argument("--signing-key", type=Path, default=None, metavar="FILE", help=key_help)
    p.add_argument("--signing-require", action=argparse.BooleanOptionalAction, default=True,
                   help=require_help)
    p.add_argument("--signing-timestamp", type=Path, default=None, metavar="FILE",
                   help="where the signing timestamp persists (default: the key file + "
                        ".ibsmc-sim.ts)")
