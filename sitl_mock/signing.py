"""MAVLink 2 signing on the mock's side: the key store, one timestamp, ``SETUP_SIGNING``.

As PX4 v1.18 (PX4's docs/en/mavlink/message_signing.md):

* **Key file** (``--signing-key FILE``, PX4's ``mavlink-signing-key.bin``): read at start.
  A key means signing is on for every link (offboard, GCS, TCP, serial): outgoing frames
  are signed, and with ``require`` (the default) unsigned frames other than HEARTBEAT and
  RADIO_STATUS, badly signed, replayed, MAVLink 1 and unknown-id frames are rejected and
  counted by each link's codec. No file yet means signing is off until a
  ``SETUP_SIGNING`` provisions a key, which is then written to FILE (mode 0600).
* **Timestamp**: one for the vehicle, kept in ``FILE.ibsmc-sim.ts`` (or
  ``--signing-timestamp``): loaded as ``max(clock, stored + 60 s)`` at start, rewritten
  every 2 s of use and on shutdown, so a restart never goes back in time even with the
  clock at 1970, and no new stream may start at or below the loaded value: a frame of a
  previous run, replayed after a crash, is refused (PX4 writes the timestamp only on
  provisioning and on a graceful shutdown; ArduPilot every 30 s, loading it + 60 s, which
  with the spec's one-minute new-stream window still takes the last 30 s of frames).
* **SETUP_SIGNING** (msg 256): applied only if broadcast or addressed to this system
  (component 0 or 1); refused while armed; with a key in place it must be signed with
  that key (an all-zero key and zero timestamp, signed, turns signing off); with no key it
  is accepted on any link (first provisioning). It is never forwarded, and the key never
  appears in a log line, a parameter or an error: only its fingerprint does.

Each link keeps its own :class:`~ibsmc_offboard.mavlink.signing.SigningState` (its own
outgoing ``link_id``); this class keeps their outgoing timestamps in step with the one
persisted value, and gives them one incoming stream table, keyed by (link_id, system,
component) as the signing spec's streams are: a signed frame heard on one link and
replayed onto another is a replay (docs/reliability.md B11), not a new stream.
"""

from __future__ import annotations

import contextlib
import logging
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

from ibsmc_offboard.mavlink.signing import (
    KEY_LEN,
    MAX_TIMESTAMP,
    PERSIST_PERIOD,
    SigningConfig,
    SigningState,
    TimestampStore,
    atomic_write_text,
    key_fingerprint,
    load_signing_key,
    unix_to_signing_timestamp,
)

log = logging.getLogger(__name__)

#: link name -> our link_id on it (distinct per link, docs/reliability.md B11)
LINK_IDS = {"offboard": 0, "gcs": 1, "tcp": 2, "serial": 3}
ZERO_KEY = bytes(KEY_LEN)


@dataclass(frozen=True)
class SetupResult:
    """What a SETUP_SIGNING did: ``applied`` or not, and why (no key material)."""

    applied: bool
    reason: str


class VehicleSigning:
    """The vehicle's signing key (or none), its persisted timestamp and its policy."""

    def __init__(self, key_path: Path | None, *, require: bool = True,
                 timestamp_path: Path | None = None,
                 clock: Callable[[], float] | None = None) -> None:
        self.key_path = key_path
        self.require = require
        self._clock: Callable[[], float] = clock if clock is not None else time.time
        self.key: bytes | None = None
        if key_path is not None and key_path.exists():
            self.key = load_signing_key(key_path)
        ts_path = timestamp_path
        if ts_path is None and key_path is not None:
            ts_path = key_path.with_name(key_path.name + ".ibsmc-sim.ts")
        self.store = TimestampStore(ts_path) if ts_path is not None else None
        now = self.clock_timestamp()
        # the last timestamp used (or reserved)
        self.timestamp = self.store.resume(now) if self.store is not None \
            else max(now - 1, 0)
        self._saved: int | None = self.timestamp if self.store is not None else None
        #: no new stream may start at or below this: the resumed timestamp (see
        #: SigningState.floor), so no frame of a previous run is taken after a restart
        self.floor = self.timestamp if self.store is not None else 0
        self.states: dict[str, SigningState] = {}
        #: the incoming streams of every link: (link_id, sysid, compid) -> last timestamp
        self.streams: dict[tuple[int, int, int], int] = {}
        self.setups_applied = 0
        self.setups_refused = 0

    # ------------------------------------------------------------------ queries

    @property
    def enabled(self) -> bool:
        return self.key is not None

    @property
    def fingerprint(self) -> str | None:
        return key_fingerprint(self.key) if self.key is not None else None

    def describe(self) -> str:
        """For the ready line: never the key, only its fingerprint."""
        if self.key is None:
            where = f" (SETUP_SIGNING provisions {self.key_path})" if self.key_path else ""
            return "signing off" + where
        return (f"signing {'required' if self.require else 'on (unsigned accepted)'} "
                f"(key {self.fingerprint})")

    def clock_timestamp(self) -> int:
        return unix_to_signing_timestamp(float(self._clock()))

    # --------------------------------------------------------------- link states

    def config_for(self, link: str) -> SigningConfig | None:
        """A codec's signing config for ``link`` (None while the vehicle has no key)."""
        if self.key is None:
            return None
        return SigningConfig(self.key, link_id=LINK_IDS.get(link, 4), require=self.require,
                             clock=self._clock)

    def attach(self, link: str, state: SigningState | None) -> None:
        """Register a link's state (its outgoing timestamps continue the vehicle's)."""
        if state is None:
            self.states.pop(link, None)
            return
        state.timestamp = max(state.timestamp, self.timestamp)
        state.floor = max(state.floor, self.floor)
        state.streams = self.streams         # one table for all links (B11)
        self.states[link] = state

    def sync(self) -> None:
        """Keep every link at or above the newest timestamp, and persist ahead of use.

        Called often (every simulation chunk): the store is rewritten once the newest
        timestamp is PERSIST_PERIOD (2 s) past the stored one, so the value loaded after
        any stop, a SIGKILL included (stored + RESUME_MARGIN, 60 s), is above every
        timestamp already sent or accepted.
        """
        newest = max([self.timestamp, *(s.timestamp for s in self.states.values())])
        self.timestamp = newest
        for s in self.states.values():
            if s.timestamp < newest:
                s.timestamp = newest
        if self.store is not None and self._saved is not None \
                and newest >= self._saved + PERSIST_PERIOD:
            self.store.save_soon(newest)   # a background write: the sim never waits
            self._saved = newest

    @property
    def store_errors(self) -> int:
        return self.store.errors if self.store is not None else 0

    def close(self) -> None:
        self.sync()
        if self.store is not None:
            self.store.drain()
            try:
                self._save(self.timestamp)
            except OSError as exc:
                self.store.errors += 1
                log.warning("cannot persist signing timestamp: %s", exc)

    def _save(self, ts: int) -> None:
        assert self.store is not None
        self.store.save(ts)
        self._saved = ts

    # --------------------------------------------------------------- SETUP_SIGNING

    def setup(self, *, key: bytes, initial_timestamp: int, signed: bool, armed: bool,
              target_system: int, target_component: int, own_system: int) -> SetupResult:
        """Decide on (and apply) one SETUP_SIGNING; the caller rebuilds the link codecs."""
        if target_system not in (0, own_system) or target_component not in (0, 1):
            self.setups_refused += 1     # another vehicle's: not worth a log line each
            return SetupResult(False, "not addressed to this vehicle")
        if armed:
            return self._refuse("refused while armed")
        if len(key) != KEY_LEN:
            return self._refuse("key is not 32 bytes")
        if self.key is not None and not signed:
            return self._refuse("a key is in place: SETUP_SIGNING must be signed with it")
        disable = key == ZERO_KEY and initial_timestamp == 0
        if disable:
            if self.key is None:
                return self._refuse("signing is already off")
            self.key = None
            self._remove_key_file()
            self.setups_applied += 1
            log.warning("signing disabled by a signed SETUP_SIGNING")
            return SetupResult(True, "signing disabled")
        if key == ZERO_KEY:
            return self._refuse("an all-zero key is not a key")
        self.key = bytes(key)
        if 0 < initial_timestamp <= MAX_TIMESTAMP:
            self.timestamp = max(self.timestamp, int(initial_timestamp))
        self._write_key_file()
        if self.store is not None:
            with contextlib.suppress(OSError):
                self._save(self.timestamp)
        self.setups_applied += 1
        log.warning("signing key provisioned by SETUP_SIGNING (key %s)", self.fingerprint)
        return SetupResult(True, f"key {self.fingerprint} provisioned")

    def _refuse(self, why: str) -> SetupResult:
        self.setups_refused += 1
        log.info("SETUP_SIGNING refused: %s", why)
        return SetupResult(False, why)

    def _write_key_file(self) -> None:
        if self.key_path is None or self.key is None:
            return
        try:
            atomic_write_text(self.key_path, self.key.hex() + "\n", mode=0o600)
        except OSError as exc:
            log.warning("cannot store the provisioned key in %s: %s", self.key_path,
                        exc.strerror or exc)

    def _remove_key_file(self) -> None:
        if self.key_path is not None:
            with contextlib.suppress(FileNotFoundError):
                self.key_path.unlink()
