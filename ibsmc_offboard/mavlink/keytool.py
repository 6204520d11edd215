"""Signing keys: generate one, show its fingerprint, provision a vehicle with SETUP_SIGNING.

Its command line is :mod:`ibsmc_offboard.cli.keytool` (``python -m
ibsmc_offboard.cli.keytool gen|fingerprint|provision|disable``); ``ibsmc-sim --gen-key
FILE`` and ``ibsmc-gcs --setup-signing FILE`` run the same code.
The key itself is never printed: only its fingerprint (a hash of it, 12 hex digits).

Provisioning (the devguide's rule: over a secure channel, usually a wire): heartbeat as a
ground station, find the autopilot, send it ``SETUP_SIGNING`` (signed with the current
key if the vehicle has one; never broadcast), then wait until its HEARTBEAT arrives signed
with the new key. Exit codes: 0 confirmed, 2 usage, 3 no vehicle / no confirmation, 4 the
vehicle refused (its STATUSTEXT is shown).
"""

from __future__ import annotations

import asyncio
import time
from dataclasses import dataclass
from pathlib import Path

from ..errors import UsageError
from .codec import MavCodec
from .px4 import (
    MAV_AUTOPILOT_INVALID,
    MAV_COMP_ID_MISSIONPLANNER,
    MAV_TYPE_GCS,
    MAVSDK_GCS_SYSTEM_ID,
)
from .signing import (
    KEY_LEN,
    SigningConfig,
    generate_signing_key,
    key_fingerprint,
    unix_to_signing_timestamp,
    write_signing_key,
)
from .transport import open_link

TOOL_SYSTEM_ID = MAVSDK_GCS_SYSTEM_ID      # a ground station's id (MAVSDK's default)
TOOL_COMPONENT_ID = MAV_COMP_ID_MISSIONPLANNER


@dataclass(frozen=True)
class ProvisionOutcome:
    confirmed: bool
    system_id: int | None
    reason: str

    @property
    def exit_code(self) -> int:
        if self.confirmed:
            return 0
        return 4 if self.reason.startswith("refused") else 3


def gen_key(path: Path) -> str:
    """Write a new key to ``path`` (0600, never overwrites); returns its fingerprint."""
    key = generate_signing_key()
    try:
        write_signing_key(path, key)
    except FileExistsError:
        raise UsageError(f"{path}: the file exists (a key is never overwritten)") from None
    except OSError as exc:
        raise UsageError(f"{path}: {exc.strerror or exc}") from None
    return key_fingerprint(key)


async def provision(url: str, new_key: bytes | None, *, current_key: bytes | None = None,
                    target_system: int | None = None, timeout_s: float = 10.0
                    ) -> ProvisionOutcome:
    """Send SETUP_SIGNING (``new_key`` None: disable) and wait for the vehicle to confirm.

    Confirmation: a HEARTBEAT from the vehicle signed with the new key (for a disable, an
    unsigned one). A STATUSTEXT "SETUP_SIGNING rejected: ..." ends it as refused.
    """
    disable = new_key is None
    key = bytes(KEY_LEN) if new_key is None else new_key
    old_cfg = SigningConfig(current_key, require=False) if current_key is not None else None
    tx = MavCodec(TOOL_SYSTEM_ID, TOOL_COMPONENT_ID, signing=old_cfg)
    # hears the vehicle before the change: unsigned or old-key frames
    rx_old = MavCodec(TOOL_SYSTEM_ID, TOOL_COMPONENT_ID,
                      signing=SigningConfig(current_key, require=False)
                      if current_key is not None else None)
    rx_new = MavCodec(TOOL_SYSTEM_ID, TOOL_COMPONENT_ID,
                      signing=None if disable else SigningConfig(key, require=True))
    link = await open_link(url)
    sysid: int | None = target_system
    deadline = time.monotonic() + timeout_s
    last_beat = last_send = -1e9
    refused = ""
    try:
        while time.monotonic() < deadline:
            now = time.monotonic()
            if now - last_beat >= 0.5:
                link.send(tx.encode(tx.mav.heartbeat_encode(MAV_TYPE_GCS, MAV_AUTOPILOT_INVALID,
                                                             0, 0, 4)))
                last_beat = now
            if sysid is not None and now - last_send >= 1.0:
                ts = 0 if disable else unix_to_signing_timestamp(time.time())
                link.send(tx.encode(tx.mav.setup_signing_encode(sysid, 1, list(key), ts)))
                last_send = now
            try:
                data = await asyncio.wait_for(link.recv(), 0.1)
            except asyncio.TimeoutError:
                continue
            for m in rx_new.decode(data, datagram=link.datagram):
                if m.get_type() == "HEARTBEAT" and m.get_srcComponent() == 1 \
                        and m.autopilot != MAV_AUTOPILOT_INVALID \
                        and (sysid is None or m.get_srcSystem() == sysid) \
                        and last_send > 0 and (disable or getattr(m, "_signed", False)):
                    return ProvisionOutcome(True, m.get_srcSystem(),
                                            "signing disabled" if disable else
                                            f"vehicle signs with key {key_fingerprint(key)}")
            for m in rx_old.decode(data, datagram=link.datagram):
                kind = m.get_type()
                if kind == "HEARTBEAT" and sysid is None and m.get_srcComponent() == 1 \
                        and m.autopilot != MAV_AUTOPILOT_INVALID:
                    sysid = m.get_srcSystem()
                elif kind == "STATUSTEXT" and "SETUP_SIGNING rejected" in str(m.text):
                    refused = str(m.text).rstrip("\x00")
            if refused:
                return ProvisionOutcome(False, sysid, f"refused: {refused}")
        if sysid is None:
            return ProvisionOutcome(False, None, f"no vehicle heard on {url} in {timeout_s:g} s")
        return ProvisionOutcome(False, sysid, f"vehicle {sysid} did not confirm in "
                                              f"{timeout_s:g} s")
    finally:
        await link.close()
