"""The console scripts, one module each, and the little they share.

What lives here is what more than one CLI does the same way: the one line and exit code an
error ends a command with (STYLE 11), progress lines, and the MAVLink 2 signing options
(``ibsmc-fly``, ``ibsmc-gcs`` and the mock's ``ibsmc-sim`` take the same three). Kept free
of heavy imports: every CLI imports this before it parses its options.
"""

from __future__ import annotations

import argparse
from collections.abc import Callable
from pathlib import Path
from typing import TextIO

from ..errors import IbsmcError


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


def progress_printer(prog: str, err: TextIO, *, quiet: bool = False) -> Callable[[str], None]:
    """A ``report(text)`` callback printing ``prog: text`` lines on ``err`` (none if quiet)."""
    def report(text: str) -> None:
        if not quiet:
            print(f"{prog}: {text}", file=err, flush=True)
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
