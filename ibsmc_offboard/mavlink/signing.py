"""MAVLink 2 message signing, implemented here rather than trusted to pymavlink.

Spec: https://mavlink.io/en/guide/message_signing.html (MAVLink's guide). A signed frame
sets incompat flag 0x01 and carries 13 more bytes: ``link_id`` (u8), ``timestamp`` (u48 LE,
10 us units since 2015-01-01 00:00 UTC) and ``signature`` = the first 6 bytes of
``SHA-256(key + header + payload + crc + link_id + timestamp)``.

Why not pymavlink's check (measured on 2.4.50; docs/docs/reliability.md B5): ``check_signature``
records a frame's timestamp in the stream table *before* comparing the signature, so one
forged frame with timestamp 2^48-1 makes every later genuine frame of that stream look
like a replay. :func:`verify_frame` touches no state; :class:`SigningState` updates a
stream's timestamp only after the signature has verified (as the C library does).

The key is never printed, logged or put in a repr.
"""

from __future__ import annotations

import hashlib
import hmac
import logging
import os
import secrets
import struct
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

from ibsmc_offboard.errors import ConfigError

# atomic_write_text is the file layer's (fileio); named here too for the mock's key store
from ibsmc_offboard.fileio import (
    MAX_KEY_BYTES,
    MAX_TIMESTAMP_BYTES,
    atomic_write_text,
    read_bytes,
)

log = logging.getLogger(__name__)

KEY_LEN = 32
SIGNATURE_BLOCK_LEN = 13
IFLAG_SIGNED = 0x01
#: 2015-01-01 00:00:00 UTC in Unix seconds: the signing epoch.
SIGNING_EPOCH_UNIX_S = 1420070400
UNITS_PER_S = 100_000           # 10 us units
MAX_TIMESTAMP = (1 << 48) - 1
#: A new stream may lag our newest timestamp by at most one minute (spec replay rules).
NEW_STREAM_WINDOW = 60 * UNITS_PER_S   # 6,000,000
#: Rewrite the stored timestamp once it lags the one in use by this much (2 s)...
PERSIST_PERIOD = 2 * UNITS_PER_S
#: ... and start a new run at the stored value + this (60 s, as ArduPilot's
#: ``GCS_MAVLINK::load_signing_key`` in libraries/GCS_MAVLink/GCS_Signing.cpp; it stores
#: every 30 s), which must be larger than the period: the first timestamp of a run is then
#: above every timestamp the last run can have sent or accepted, even after a crash.
RESUME_MARGIN = 60 * UNITS_PER_S

#: Unsigned messages always accepted while signing is required: HEARTBEAT, RADIO_STATUS
#: (PX4 v1.18 also lets ADSB_VEHICLE 246 and COLLISION 247 through).
DEFAULT_ALLOW_UNSIGNED: frozenset[int] = frozenset({0, 109})


def unix_to_signing_timestamp(unix_s: float) -> int:
    """10 us units since 2015-01-01 UTC; 0 for clocks before 2015 (no RTC)."""
    units = int((unix_s - SIGNING_EPOCH_UNIX_S) * UNITS_PER_S)
    return min(max(units, 0), MAX_TIMESTAMP)


# ----------------------------------------------------------------------------- keys


def _check_key(key: object) -> bytes:
    if isinstance(key, str):
        raise ConfigError("signing key must be 32 raw bytes, not a str "
                          "(read a key file with load_signing_key)")
    if not isinstance(key, (bytes, bytearray, memoryview)):
        raise ConfigError(f"signing key must be 32 bytes, not {type(key).__name__}")
    raw = bytes(key)
    if len(raw) != KEY_LEN:
        raise ConfigError(f"signing key must be exactly {KEY_LEN} bytes, got {len(raw)}")
    return raw


def generate_signing_key() -> bytes:
    """32 bytes from the OS's CSPRNG."""
    return secrets.token_bytes(KEY_LEN)


def load_signing_key(path: str | os.PathLike[str]) -> bytes:
    """Read a key file: exactly 32 raw bytes, or 64 hex characters (whitespace ignored).

    One :class:`ConfigError` naming the file otherwise; the message never shows the key.
    """
    p = Path(path)
    data = read_bytes(p, max_bytes=MAX_KEY_BYTES, what="signing key")
    if len(data) == KEY_LEN:
        return data
    text = b"".join(data.split())
    if len(text) == 2 * KEY_LEN:
        try:
            return bytes.fromhex(text.decode("ascii"))
        except (ValueError, UnicodeDecodeError):
            pass
    raise ConfigError(f"signing key file must hold {KEY_LEN} raw bytes or {2 * KEY_LEN} hex "
                      f"characters (it holds {len(data)} bytes)", file=str(p))


def write_signing_key(path: str | os.PathLike[str], key: bytes) -> None:
    """Write ``key`` as 64 hex characters and a newline, mode 0600, refusing to overwrite."""
    raw = _check_key(key)
    fd = os.open(os.fspath(path), os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o600)
    with os.fdopen(fd, "w") as f:
        f.write(raw.hex() + "\n")


def key_fingerprint(key: bytes) -> str:
    """A short, non-reversible id to check two sides hold the same key (not the key)."""
    return hashlib.sha256(b"ibsmc-signing-key-id:" + _check_key(key)).hexdigest()[:12]


# ---------------------------------------------------------------------- timestamps


class TimestampStore:
    """The last signing timestamp, kept in a small text file (one decimal integer).

    Written atomically (temporary file + fsync + rename), so a power cut leaves the old or
    the new value, never a torn one.
    """

    def __init__(self, path: str | os.PathLike[str]) -> None:
        self.path = Path(path)
        self.errors = 0                 # background writes that failed (a full disk)
        self._cond = threading.Condition()
        self._pending: int | None = None
        self._writer: threading.Thread | None = None
        self._stop = False

    def save_soon(self, timestamp: int) -> None:
        """Have ``timestamp`` written by a background thread (the latest one wins): the
        control loop never waits for the disk (an fsync took 410 ms on a loaded VM). A
        crash loses at most the write in progress, far inside the 60 s resume margin."""
        with self._cond:
            self._pending = timestamp if self._pending is None \
                else max(self._pending, timestamp)
            if self._writer is None:
                self._writer = threading.Thread(target=self._write_loop, daemon=True,
                                                name="signing-timestamp")
                self._writer.start()
            self._cond.notify()

    def _write_loop(self) -> None:
        while True:
            with self._cond:
                while self._pending is None and not self._stop:
                    self._cond.wait()
                if self._pending is None:
                    return
                ts, self._pending = self._pending, None
            try:
                self.save(ts)
            except OSError as exc:
                self.errors += 1
                log.warning("cannot persist signing timestamp: %s", exc)

    def drain(self, timeout_s: float = 5.0) -> None:
        """Let the background writer finish what is pending, and stop it."""
        with self._cond:
            writer, self._stop = self._writer, True
            self._cond.notify()
        if writer is not None:
            writer.join(timeout_s)
        with self._cond:
            self._writer, self._stop = None, False

    def load(self) -> int | None:
        if not os.path.lexists(self.path):
            return None
        raw = read_bytes(self.path, max_bytes=MAX_TIMESTAMP_BYTES, what="signing timestamp")
        text = raw.decode("ascii", errors="replace").strip()
        if not (text.isascii() and text.isdigit()) or len(text) > 16 \
                or int(text) > MAX_TIMESTAMP:
            raise ConfigError("signing timestamp file must hold one integer "
                              f"0..{MAX_TIMESTAMP}", file=str(self.path))
        return int(text)

    def save(self, timestamp: int) -> None:
        atomic_write_text(self.path, f"{int(timestamp)}\n")

    def resume(self, now: int) -> int:
        """The last timestamp to count as used after a restart, written back at once:
        ``max(now, stored + 60 s) - 1`` (a clock at 1970 never goes back), ConfigError
        naming the file if it cannot be read or written."""
        stored = self.load()
        start = now if stored is None else max(now, min(stored + RESUME_MARGIN,
                                                        MAX_TIMESTAMP))
        ts = max(start - 1, 0)
        try:
            self.save(ts)
        except OSError as exc:
            raise ConfigError(f"cannot write signing timestamp: {exc.strerror or exc}",
                              file=str(self.path)) from None
        return ts


# --------------------------------------------------------------------------- config


@dataclass(frozen=True)
class SigningConfig:
    """How a codec signs and which incoming frames it accepts.

    key: exactly 32 bytes (``str`` refused). link_id: ours, 0..255, distinct per link.
    require: reject unsigned frames except ``allow_unsigned_ids``, badly signed, replayed
    and stale-new-stream frames, MAVLink 1 frames and unknown-id frames. With
    ``require=False`` unsigned frames are accepted, but a frame that claims a signature
    must still verify. timestamp_store: a file keeping the last timestamp across restarts
    (None: clock only). clock: Unix seconds (injectable for tests).
    """

    key: bytes = field(repr=False)
    link_id: int = 0
    require: bool = True
    allow_unsigned_ids: frozenset[int] = DEFAULT_ALLOW_UNSIGNED
    timestamp_store: str | os.PathLike[str] | None = None
    sign_outgoing: bool = True
    clock: Callable[[], float] = field(default=time.time, repr=False, compare=False)

    def __post_init__(self) -> None:
        object.__setattr__(self, "key", _check_key(self.key))
        if isinstance(self.link_id, bool) or not isinstance(self.link_id, int) \
                or not 0 <= self.link_id <= 255:
            raise ConfigError(f"signing link_id must be an integer 0..255, got {self.link_id!r}")
        object.__setattr__(self, "allow_unsigned_ids",
                           frozenset(int(i) for i in self.allow_unsigned_ids))

    def __repr__(self) -> str:
        return (f"SigningConfig(key=<{KEY_LEN} bytes, hidden>, link_id={self.link_id}, "
                f"require={self.require}, allow_unsigned_ids={sorted(self.allow_unsigned_ids)}, "
                f"timestamp_store={self.timestamp_store!r})")

    __str__ = __repr__

    @property
    def fingerprint(self) -> str:
        return key_fingerprint(self.key)


# ------------------------------------------------------------------ frame functions


def signature_for(key: bytes, signed_part: bytes) -> bytes:
    """First 6 bytes of SHA-256(key + frame up to and including link_id and timestamp)."""
    return hashlib.sha256(key + signed_part).digest()[:6]


def sign_frame(key: bytes, unsigned_frame: bytes, link_id: int, timestamp: int,
               crc_extra: int) -> bytes:
    """Turn an unsigned MAVLink 2 frame into a signed one.

    The incompat flag is part of the CRC'd header, so the CRC is recomputed (with the
    message's CRC_EXTRA) before the 13-byte signature block is appended.
    """
    from pymavlink.dialects.v20.common import x25crc  # fastcrc-backed when installed

    if unsigned_frame[0] != 0xFD:
        raise ValueError("only MAVLink 2 frames can be signed")
    body = bytearray(unsigned_frame[:-2])
    body[2] |= IFLAG_SIGNED
    crc = x25crc(bytes(body[1:]) + bytes((crc_extra,))).crc
    signed = bytes(body) + struct.pack("<H", crc) + struct.pack("<BQ", link_id, timestamp)[:7]
    return signed + signature_for(key, signed)


def frame_signature_fields(frame: bytes) -> tuple[int, int]:
    """(link_id, timestamp) of a signed frame."""
    link_id = frame[-13]
    tlow, thigh = struct.unpack("<IH", frame[-12:-6])
    return link_id, tlow | (thigh << 32)


def verify_frame(key: bytes, frame: bytes) -> bool:
    """True if a signed frame's 6-byte signature matches. Pure: no state is touched."""
    if len(frame) < 12 + SIGNATURE_BLOCK_LEN:
        return False
    return hmac.compare_digest(signature_for(key, bytes(frame[:-6])), bytes(frame[-6:]))


# ------------------------------------------------------------------------- state


class Verdict:
    """Why a signed-or-unsigned frame was accepted or refused (string constants)."""

    ACCEPT_SIGNED = "signed"
    ACCEPT_UNSIGNED = "unsigned"
    BAD_SIGNATURE = "bad_signature"
    REPLAY = "replay"
    OLD_STREAM = "old_stream"
    PREVIOUS_RUN = "previous_run"   # a new stream at or below the resumed timestamp
    UNSIGNED = "unsigned_rejected"


class SigningState:
    """Our outgoing timestamp and the per-(link_id, sysid, compid) incoming stream table.

    Outgoing timestamps are ``max(last + 1, clock)``, so they follow the clock and never
    repeat. With a store, the first timestamp is ``max(clock, stored + 60 s)`` and the store
    is rewritten whenever the timestamp in use is 2 s past the stored value, so after any
    restart (a crash, SIGKILL, a power cut), even with the clock at 1970, the loaded value
    is above every timestamp already sent or accepted; it is also written on
    :meth:`close`. New streams must start above that value (:attr:`floor`): frames
    captured from a previous run and replayed are refused.
    """

    def __init__(self, config: SigningConfig) -> None:
        self.config = config
        self._key = config.key
        self.streams: dict[tuple[int, int, int], int] = {}
        self.store = TimestampStore(config.timestamp_store) \
            if config.timestamp_store is not None else None
        now = self.clock_timestamp()
        previous_run = self.store is not None and self.store.load() is not None
        #: the last timestamp used or accepted (the next frame gets at least this + 1)
        self.timestamp = self.store.resume(now) if self.store is not None \
            else max(now - 1, 0)
        self._saved: int | None = self.timestamp if self.store is not None else None
        #: a new stream's first frame must be newer than this: after a previous run (a
        #: stored timestamp), the resumed timestamp, above anything that run sent or
        #: accepted (so no frame of it, replayed after a crash, is taken as a new stream);
        #: 0 without one (a first run: a peer's frames signed just before this process
        #: started, waiting in its socket, are not a previous run's)
        self.floor = self.timestamp if previous_run else 0
        self.previous_run_rejected = 0

    def __repr__(self) -> str:
        return (f"<SigningState link_id={self.config.link_id} timestamp={self.timestamp} "
                f"streams={len(self.streams)}>")

    def clock_timestamp(self) -> int:
        return unix_to_signing_timestamp(self.config.clock())

    def _save(self, ts: int) -> None:
        assert self.store is not None
        self.store.save(ts)
        self._saved = ts

    def next_timestamp(self) -> int:
        ts = max(self.timestamp + 1, self.clock_timestamp())
        ts = min(ts, MAX_TIMESTAMP)
        if self.store is not None and self._saved is not None \
                and ts >= self._saved + PERSIST_PERIOD:
            self.store.save_soon(ts)     # off the control loop: never waits for the disk
            self._saved = ts
        self.timestamp = ts
        return ts

    def sign(self, unsigned_frame: bytes, crc_extra: int) -> bytes:
        return sign_frame(self._key, unsigned_frame, self.config.link_id,
                          self.next_timestamp(), crc_extra)

    def check(self, frame: bytes, src_system: int, src_component: int) -> str:
        """Verdict for a signed frame whose CRC is already good. Signature first, state last."""
        if not verify_frame(self._key, frame):
            return Verdict.BAD_SIGNATURE
        link_id, ts = frame_signature_fields(frame)
        stream = (link_id, src_system, src_component)
        last = self.streams.get(stream)
        if last is not None:
            if ts <= last:
                return Verdict.REPLAY
        elif ts <= self.floor:
            # from before this run started: a replay of a previous run's frame (the spec's
            # one-minute window for new streams would let the last minute's through)
            self.previous_run_rejected += 1
            return Verdict.PREVIOUS_RUN
        elif ts + NEW_STREAM_WINDOW < max(self.timestamp, self.clock_timestamp()):
            return Verdict.OLD_STREAM
        self.streams[stream] = ts
        if ts > self.timestamp:
            self.timestamp = ts  # a correctly signed newer timestamp advances ours (spec)
        return Verdict.ACCEPT_SIGNED

    @property
    def store_errors(self) -> int:
        return self.store.errors if self.store is not None else 0

    def close(self) -> None:
        """Persist the current timestamp (call on shutdown)."""
        if self.store is not None:
            self.store.drain()
            try:
                self._save(self.timestamp)
            except OSError as exc:
                self.store.errors += 1
                log.warning("cannot persist signing timestamp: %s", exc)
