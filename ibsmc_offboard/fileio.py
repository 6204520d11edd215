"""The one way the project reads a file, and checks a file it will write.

Every file a user can point a command at (missions, airframe and gains configs, signing
keys and their timestamp files, flight logs, PX4 ULogs, report inputs) is read by
:func:`read_bytes` / :func:`read_text`: the path must name a *regular* file (not a
device such as ``/dev/zero``, a FIFO or a directory, which could be read for ever or
block), no larger than the cap of its kind, and the cap is enforced on what is read, not
only on what ``stat`` says (a file that grows while it is read). Anything else is one
:class:`~ibsmc_offboard.errors.ConfigError` naming the file, before any parsing.

The caps (``docs/inputs.md``):

=================  ==========  ==================================================
kind               cap         why
=================  ==========  ==================================================
YAML (missions,    1 MiB       the stadium mission is 3 kB; 1,000 waypoints fit
configs)                       in ~200 kB
signing key        4 KiB       32 bytes or 64 hex characters
signing timestamp  4 KiB       one decimal integer
flight log CSV     256 MiB     ~400 B a row at 50 Hz: 3.5 h of flight
PX4 ULog           1 GiB       a long real flight logs a few hundred MB
=================  ==========  ==================================================

:func:`check_writable` is the check of an output path (``--log``, ``--summary-json``,
``--truth``, ``--record``) made before any link opens: it must be a regular file or
not exist yet, in a folder that exists or can be created, and writable. Devices are
refused (``/dev/full`` would accept the open and fail every write).
"""

from __future__ import annotations

import errno
import os
import stat
from pathlib import Path

from .errors import ConfigError, UsageError

KiB = 1024
MiB = 1024 * KiB
GiB = 1024 * MiB

MAX_YAML_BYTES = 1 * MiB
MAX_KEY_BYTES = 4 * KiB
MAX_TIMESTAMP_BYTES = 4 * KiB
MAX_FLIGHT_LOG_BYTES = 256 * MiB
MAX_ULOG_BYTES = 1 * GiB


def _size(n: int) -> str:
    for unit, scale in (("GiB", GiB), ("MiB", MiB), ("KiB", KiB)):
        if n >= scale:
            return f"{n / scale:g} {unit}"
    return f"{n} bytes"


def read_bytes(path: str | os.PathLike[str], *, max_bytes: int, what: str = "file",
               error_type: type[ConfigError] = ConfigError) -> bytes:
    """The content of the regular file ``path``, at most ``max_bytes`` long.

    ``what`` names the kind in the error (``mission``, ``signing key``...). Raises
    ``error_type`` naming the file if it is missing, not a regular file, over the cap or
    unreadable; never blocks on a FIFO (opened non-blocking, then refused).
    """
    name = os.fspath(path)
    try:
        fd = os.open(name, os.O_RDONLY | os.O_NONBLOCK | getattr(os, "O_CLOEXEC", 0))
    except FileNotFoundError:
        raise error_type(f"cannot read {what}: file not found", file=name) from None
    except OSError as exc:
        raise error_type(f"cannot read {what}: {exc.strerror or exc}", file=name) from None
    try:
        st = os.fstat(fd)
        if not stat.S_ISREG(st.st_mode):
            kind = ("a directory" if stat.S_ISDIR(st.st_mode) else
                    "a device" if stat.S_ISCHR(st.st_mode) or stat.S_ISBLK(st.st_mode) else
                    "a FIFO" if stat.S_ISFIFO(st.st_mode) else
                    "a socket" if stat.S_ISSOCK(st.st_mode) else "not a file")
            raise error_type(f"not a regular file ({kind}): a {what} must be a file",
                             file=name)
        if st.st_size > max_bytes:
            raise error_type(f"{_size(st.st_size)}, above the {_size(max_bytes)} cap for "
                             f"a {what}", file=name)
        chunks: list[bytes] = []
        total = 0
        while True:
            chunk = os.read(fd, min(1 * MiB, max_bytes + 1 - total))
            if not chunk:
                break
            chunks.append(chunk)
            total += len(chunk)
            if total > max_bytes:
                raise error_type(f"grew above the {_size(max_bytes)} cap for a {what} "
                                 "while being read", file=name)
        return b"".join(chunks)
    except OSError as exc:
        raise error_type(f"cannot read {what}: {exc.strerror or exc}", file=name) from None
    finally:
        os.close(fd)


def read_text(path: str | os.PathLike[str], *, max_bytes: int, what: str = "file",
              error_type: type[ConfigError] = ConfigError) -> str:
    """:func:`read_bytes` decoded as UTF-8 (``error_type`` if it is not)."""
    data = read_bytes(path, max_bytes=max_bytes, what=what, error_type=error_type)
    try:
        return data.decode("utf-8")
    except UnicodeDecodeError as exc:
        raise error_type(f"not a UTF-8 text file (byte {exc.start})",
                         file=os.fspath(path)) from None


def check_writable(path: str | os.PathLike[str], option: str) -> None:
    """Refuse an output path that cannot be written, before anything runs.

    ``option`` names the command-line option in the :class:`UsageError`. The folder is
    created if missing (as the writers do); the file itself is not created or changed.
    """
    p = Path(path)
    try:
        st = p.stat()
    except FileNotFoundError:
        st = None
    except OSError as exc:
        raise UsageError(f"{option} {p}: {exc.strerror or exc}") from None
    if st is not None:
        if stat.S_ISDIR(st.st_mode):
            raise UsageError(f"{option} {p}: is a directory")
        if not stat.S_ISREG(st.st_mode):
            raise UsageError(f"{option} {p}: not a regular file (devices, FIFOs and "
                             "sockets are refused)")
        if not os.access(p, os.W_OK):
            raise UsageError(f"{option} {p}: {os.strerror(errno.EACCES)}")
        return
    parent = p.parent
    try:
        parent.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise UsageError(f"{option} {p}: cannot create its folder: "
                         f"{exc.strerror or exc}") from None
    if not parent.is_dir():
        raise UsageError(f"{option} {p}: {parent} is not a folder")
    if not os.access(parent, os.W_OK | os.X_OK):
        raise UsageError(f"{option} {p}: folder {parent} is not writable")
