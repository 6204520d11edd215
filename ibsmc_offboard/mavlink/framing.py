"""Raw MAVLink frames for programs that relay bytes they did not encode (pure, sans-I/O).

``ibsmc-gcs`` hands MAVSDK's bytes to the link and the link's bytes to MAVSDK. With
signing on, MAVSDK's frames must be signed on the way out (:func:`sign_raw`) and only
frames our codec verified may reach MAVSDK, without their signature block
(:func:`strip_signature`; MAVSDK is given no key). A flight client looks at its link's
queue for a newer position sample (:func:`datagrams_holding`).
"""

from __future__ import annotations

import struct
from collections.abc import Iterable, Iterator

from ibsmc_offboard.mavlink.codec import crc_extra_of
from ibsmc_offboard.mavlink.signing import IFLAG_SIGNED, SIGNATURE_BLOCK_LEN, SigningState

STX_V1 = 0xFE
STX_V2 = 0xFD


def split_frames(data: bytes) -> Iterator[bytes]:
    """The complete frames in ``data`` by their length fields (a sender's own output:
    well formed; anything that does not frame is skipped byte by byte)."""
    i, n = 0, len(data)
    while i < n:
        stx = data[i]
        if stx == STX_V2 and i + 3 <= n:
            flen = 12 + data[i + 1] + (SIGNATURE_BLOCK_LEN if data[i + 2] & IFLAG_SIGNED else 0)
        elif stx == STX_V1 and i + 2 <= n:
            flen = 8 + data[i + 1]
        else:
            i += 1
            continue
        if i + flen > n:
            return
        yield data[i:i + flen]
        i += flen


def msgid_of(frame: bytes) -> int:
    if frame[0] == STX_V2:
        return frame[7] | (frame[8] << 8) | (frame[9] << 16)
    return frame[5]


def datagrams_holding(datagrams: Iterable[bytes], msgid: int) -> int:
    """How many of ``datagrams`` (each whole frames, as UDP gives them) hold a frame of
    ``msgid``: a look at a link's queue without decoding it."""
    return sum(1 for d in datagrams if any(msgid_of(f) == msgid for f in split_frames(d)))


def _crc(body_after_stx: bytes, crc_extra: int) -> int:
    from pymavlink.dialects.v20.common import x25crc

    return int(x25crc(body_after_stx + bytes((crc_extra,))).crc)


def strip_signature(frame: bytes) -> bytes:
    """A signed MAVLink 2 frame as the unsigned frame it was (flag cleared, CRC redone).
    Unsigned and MAVLink 1 frames come back unchanged."""
    if frame[0] != STX_V2 or not frame[2] & IFLAG_SIGNED:
        return frame
    body = bytearray(frame[:-(SIGNATURE_BLOCK_LEN + 2)])
    body[2] &= ~IFLAG_SIGNED & 0xFF
    return bytes(body) + struct.pack("<H", _crc(bytes(body[1:]), crc_extra_of(msgid_of(frame))))


def sign_raw(state: SigningState, frame: bytes) -> bytes | None:
    """Sign an unsigned MAVLink 2 frame with ``state``; None for a frame that cannot be
    signed (MAVLink 1, an id unknown to our dialect). An already signed frame is
    re-signed (its old signature block is dropped first)."""
    if frame[0] != STX_V2:
        return None
    try:
        crc_extra = crc_extra_of(msgid_of(frame))
    except KeyError:
        return None
    return state.sign(strip_signature(frame), crc_extra)
