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

import contextlib
import errno
import os
import stat
import tempfile
from collections.abc import Callable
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

    ``option`` names the command-line option in the :class:`UsageError`. Nothing is
    created or changed: a missing folder must be creatable (:func:`check_creatable_dir`),
    and the writer creates it when it writes (:func:`make_parent`).
    """
    p = Path(path)
    try:
        st = p.stat()
    except (FileNotFoundError, NotADirectoryError):    # the folder's check says which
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
    check_creatable_dir(p.parent, f"{option} {p}")


def check_creatable_dir(folder: str | os.PathLike[str], what: str) -> None:
    """Refuse a folder that can neither be written nor created, without creating it.

    The check has no side effect: a command refused later (a bad mission, a bad link) leaves
    no folder behind. The writers create the folder when they first write
    (:func:`make_parent`). ``what`` starts the :class:`UsageError`'s message.
    """
    folder = Path(folder)
    probe = folder
    while True:
        try:
            st = probe.stat()
            break
        except (FileNotFoundError, NotADirectoryError):
            if probe.parent == probe:
                raise UsageError(f"{what}: no such folder {folder}") from None
            probe = probe.parent
        except OSError as exc:
            raise UsageError(f"{what}: {probe}: {exc.strerror or exc}") from None
    if not stat.S_ISDIR(st.st_mode):
        raise UsageError(f"{what}: {probe} is not a folder")
    if not os.access(probe, os.W_OK | os.X_OK):
        raise UsageError(f"{what}: folder {probe} is not writable")


def make_parent(path: str | os.PathLike[str]) -> Path:
    """Create the folder a file is about to be written into (what a writer calls first)."""
    p = Path(path)
    p.parent.mkdir(parents=True, exist_ok=True)
    return p


class LineFile:
    """Text lines appended to a file that a full disk cannot break (``ibsmc-sim --truth``,
    ``ibsmc-gcs --record``).

    Lines wait in memory and go out whole at :meth:`flush`. A write that fails (ENOSPC, or
    EFBIG past RLIMIT_FSIZE) never escapes: the file is cut back to the end of the last
    whole line written (so it holds whole lines only, each as written), the error is kept in
    :attr:`error` and told once to ``on_error``, and every line after it is counted in
    :attr:`lines_lost`, not written (the lines of the failing flush that went out whole
    are kept). Opening raises ``OSError`` (the caller says which
    option failed)."""

    def __init__(self, path: str | os.PathLike[str],
                 on_error: Callable[[OSError], None] | None = None) -> None:
        self.path = make_parent(path)
        self._fd: int | None = os.open(self.path, os.O_WRONLY | os.O_CREAT | os.O_TRUNC,
                                       0o644)
        self._pending: list[str] = []
        self._good = 0                  # bytes of whole flushes on disk
        self.lines_kept = 0
        self.lines_lost = 0
        self.last_kept: str | None = None       # the last line on disk
        self.error: OSError | None = None
        self._on_error = on_error

    def add(self, line: str) -> None:
        """One line (without its newline)."""
        if self.error is not None:
            self.lines_lost += 1
        else:
            self._pending.append(line)

    def flush(self) -> None:
        if self._fd is None or not self._pending:
            return
        lines, self._pending = self._pending, []
        data = ("\n".join(lines) + "\n").encode("utf-8")
        view = memoryview(data)
        try:
            while view:
                n = os.write(self._fd, view)
                view = view[n:]
        except OSError as exc:
            # the lines that went out whole stay; the file is cut after the last of them
            whole = data.rfind(b"\n", 0, len(data) - len(view)) + 1
            kept = data.count(b"\n", 0, whole)
            self.lines_kept += kept
            if kept:
                self.last_kept = lines[kept - 1]
            self.lines_lost += len(lines) - kept
            self._good += whole
            self.error = exc
            with contextlib.suppress(OSError):
                os.ftruncate(self._fd, self._good)
                os.lseek(self._fd, self._good, os.SEEK_SET)
            if self._on_error is not None:
                self._on_error(exc)
            return
        self._good += len(data)
        self.lines_kept += len(lines)
        self.last_kept = lines[-1]

    def close(self) -> None:
        if self._fd is None:
            return
        self.flush()
        fd, self._fd = self._fd, None
        with contextlib.suppress(OSError):
            os.close(fd)


def atomic_write_text(path: str | os.PathLike[str], text: str, *, mode: int | None = None
                      ) -> None:
    """Replace ``path`` with ``text`` atomically (temporary file in the same folder,
    fsync, rename): a power cut leaves the old or the new content, never a torn one.
    ``mode``: the new file's permissions (set before any byte is written)."""
    target = Path(path)
    fd, tmp = tempfile.mkstemp(prefix=".tmp-", dir=target.parent)
    try:
        if mode is not None:
            os.fchmod(fd, mode)
        with os.fdopen(fd, "w", encoding="ascii") as f:
            f.write(text)
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, target)
    except BaseException:
        with contextlib.suppress(OSError):
            os.unlink(tmp)
        raise
