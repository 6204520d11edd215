"""Sans-I/O MAVLink 2 codec over pymavlink's generated ``common`` dialect.

Bytes in, messages out; messages in, bytes out. No sockets, no ``mavutil``.
Bad-CRC, truncated, garbage and unknown-id frames are dropped and counted, never raised.
(Owner: the mavlink helper; extend, keep this API.)

Framing is our own, not pymavlink's ``parse_buffer``:

* after a bad CRC (or an unknown id, whose CRC cannot be checked) the parser re-scans from
  the byte after the bad frame's start marker, so a truncated frame no longer swallows the
  valid frame behind it (pymavlink loses both, docs/docs/reliability.md A3);
* ``decode(data, datagram=True)`` drops an incomplete frame at the end of a UDP datagram at
  once instead of letting it wait for (and eat into) the next datagram;
* one delimited frame becomes the message pymavlink's generated ``MAVLink.decode`` (with no
  signing key) would return, by :func:`_decode_frame`, which works out each message type's
  layout once instead of per frame (``tests/unit/test_codec_decode.py`` checks it against
  pymavlink's on every message type); signatures are checked here, never by pymavlink.

Signing (:mod:`ibsmc_offboard.mavlink.signing`): outgoing frames are signed when a
:class:`SigningConfig` is given; incoming signed frames are verified *before* any stream
state changes; with ``require=True`` unsigned (except HEARTBEAT and RADIO_STATUS), badly
signed, replayed, MAVLink 1 and unknown-id frames are rejected and counted.
"""

from __future__ import annotations

import operator
import struct
from collections.abc import Callable, Sequence
from dataclasses import dataclass, fields
from typing import Any, TypeAlias

# The MAVLink 2 dialect module itself: no MAVLINK20 in the environment (that variable only
# steers pymavlink's mavutil, which this codec does not use).
from pymavlink.dialects.v20 import common as mavlink2

from ibsmc_offboard.mavlink.signing import (
    DEFAULT_ALLOW_UNSIGNED,
    IFLAG_SIGNED,
    SigningConfig,
    SigningState,
    Verdict,
    generate_signing_key,
    load_signing_key,
)

MAVLinkMessage: TypeAlias = mavlink2.MAVLink_message

STX_V1 = 0xFE
STX_V2 = 0xFD
HEADER_LEN_V1 = 6
HEADER_LEN_V2 = 10
_MAP = mavlink2.mavlink_map
_HEADER_V2 = struct.Struct("<cBBBBBBHB")
_HEADER_V1 = struct.Struct("<cBBBBB")
_PACK_HEADER_V2 = struct.Struct("<BBBBBBBHB").pack
_mcrf4xx = mavlink2.mcrf4xx     # fastcrc's, as pymavlink's x25crc uses when it is there


class _Layout:
    """What pymavlink's ``MAVLink.decode`` works out for a message type on every frame,
    worked out once: its payload size, the field order, where the arrays are."""

    __slots__ = ("msgtype", "size", "unpack", "pack", "crc_extra", "extra_byte", "plain",
                 "fields", "getter", "arrays", "flat")

    def __init__(self, msgtype: Any) -> None:
        self.msgtype = msgtype
        self.unpack = msgtype.unpacker.unpack
        self.size = int(msgtype.unpacker.size)
        self.crc_extra = int(msgtype.crc_extra)
        self.extra_byte = bytes((self.crc_extra,))
        lengths = list(msgtype.lengths)
        orders = list(msgtype.orders)
        #: no arrays: the fields are the unpacked values in ``orders`` order
        self.plain = sum(lengths) == len(lengths)
        #: per field: (first index in the unpacked tuple, array length)
        self.fields = tuple((sum(lengths[:o]), lengths[o]) for o in orders)
        # encoding: the values the generated ``pack`` hands to the struct, in wire order
        # (a char array as its ``_<name>_raw`` bytes, another array element by element)
        self.pack = msgtype.unpacker.pack
        ftype = dict(zip(msgtype.fieldnames, msgtype.fieldtypes, strict=True))
        names = list(msgtype.ordered_fieldnames)
        wire = [f"_{n}_raw" if ftype[n] == "char" else n for n in names]
        self.arrays = tuple(1 if ftype[n] == "char" else k
                            for n, k in zip(names, msgtype.array_lengths or [0] * len(names),
                                            strict=True))
        getter: Callable[[Any], Any] = operator.attrgetter(*wire)
        if len(wire) == 1:
            one = getter
            getter = lambda m: (one(m),)   # noqa: E731
        self.getter = getter
        #: every value a scalar or bytes: the getter's tuple is the struct's arguments
        self.flat = all(n <= 1 for n in self.arrays)


_LAYOUTS: dict[int, _Layout] = {}


def _decode_frame(frame: bytes) -> MAVLinkMessage:
    """One delimited frame as pymavlink's ``MAVLink.decode`` (with no signing key) returns
    it, the same message object and fields, without redoing per frame what depends only on
    the message type (:class:`_Layout`). Raises :class:`mavlink2.MAVError` as it does."""
    if frame[0] == STX_V2:
        headerlen = HEADER_LEN_V2
        try:
            _, mlen, incompat, compat, seq, sysid, compid, lo, hi = _HEADER_V2.unpack_from(frame)
        except struct.error as emsg:
            raise mavlink2.MAVError(f"Unable to unpack MAVLink header: {emsg}") from None
        msgid = lo | (hi << 16)
    else:
        headerlen = HEADER_LEN_V1
        try:
            _, mlen, seq, sysid, compid, msgid = _HEADER_V1.unpack_from(frame)
        except struct.error as emsg:
            raise mavlink2.MAVError(f"Unable to unpack MAVLink header: {emsg}") from None
        incompat = compat = 0
    sig_len = 13 if incompat & IFLAG_SIGNED else 0
    end = len(frame) - 2 - sig_len
    if mlen != end - headerlen:
        raise mavlink2.MAVError("invalid MAVLink message length")
    lay = _layout(msgid)
    crc = frame[end] | (frame[end + 1] << 8)
    if _mcrf4xx is not None:
        crc2 = _mcrf4xx(frame[1:end] + lay.extra_byte, 0xFFFF)
    else:
        crcbuf = bytearray(frame[1:end])
        crcbuf.append(lay.crc_extra)
        crc2 = mavlink2.x25crc(crcbuf).crc
    if crc != crc2:
        raise mavlink2.MAVError(f"invalid MAVLink CRC in msgID {msgid}")
    payload = frame[headerlen:end]
    if len(payload) < lay.size:
        payload += bytes(lay.size - len(payload))   # MAVLink 2 trims trailing zeros
    t = lay.unpack(payload[:lay.size])
    if lay.plain:
        vals: list[Any] = [t[i] for i, _ in lay.fields]
    else:
        vals = []
        for i, n in lay.fields:
            x = t[i]
            vals.append(x if n == 1 or isinstance(x, bytes) else list(t[i:i + n]))
    for k, x in enumerate(vals):
        if isinstance(x, bytes):
            vals[k] = x.rstrip(b"\x00")
    try:
        m = lay.msgtype(*vals)
    except Exception as emsg:
        raise mavlink2.MAVError(f"Unable to instantiate MAVLink message: {emsg}") from None
    msgbuf = bytearray(frame)
    m._signed = False
    m._msgbuf = msgbuf
    m._payload = msgbuf[6:end]
    m._crc = crc
    m._header = mavlink2.MAVLink_header(msgid, incompat, compat, mlen, seq, sysid, compid)
    return m


def _layout(msgid: int) -> _Layout:
    lay = _LAYOUTS.get(msgid)
    if lay is None:
        lay = _LAYOUTS[msgid] = _Layout(_MAP[msgid])
    return lay


def _encode_frame(msg: MAVLinkMessage, mav: Any) -> bytes:
    """``msg.pack(mav)`` (MAVLink 2, no pymavlink signing) as pymavlink's generated
    ``pack`` and ``MAVLink_message._pack`` build it: the payload with its trailing zeros
    trimmed (one byte kept), the header with ``mav``'s sequence and ids, the CRC with
    CRC_EXTRA; the message keeps ``_payload``, ``_header``, ``_msgbuf`` and ``_crc`` as
    there. Falls back to pymavlink where fastcrc is missing."""
    if _mcrf4xx is None:
        return bytes(msg.pack(mav))
    msgid = type(msg).id      # the class's: a field may be called "id" (STATUSTEXT)
    lay = _layout(msgid)
    vals: Sequence[Any] = lay.getter(msg)
    if not lay.flat:
        flat: list[Any] = []
        for x, n in zip(vals, lay.arrays, strict=True):
            if n > 1:
                flat.extend(x[k] for k in range(n))
            else:
                flat.append(x)
        vals = flat
    payload = lay.pack(*vals)
    trimmed = payload.rstrip(b"\x00") or payload[:1]
    seq, sysid, compid = mav.seq, mav.srcSystem, mav.srcComponent
    head = _PACK_HEADER_V2(STX_V2, len(trimmed), 0, 0, seq, sysid, compid, msgid & 0xFFFF,
                           msgid >> 16)
    body = head + trimmed
    crc = _mcrf4xx(body[1:] + lay.extra_byte, 0xFFFF)
    frame = body + struct.pack("<H", crc)
    msg._payload = trimmed
    msg._header = mavlink2.MAVLink_header(msgid, 0, 0, len(trimmed), seq, sysid, compid)
    msg._msgbuf = bytearray(frame)
    msg._crc = crc
    return frame


@dataclass
class CodecStats:
    """Counters. ``bad_data`` is every dropped piece of non-message input (a run of
    garbage bytes, a bad CRC, bad flags, an undecodable payload, a frame cut off at the end
    of a datagram); ``bad_crc`` is the subset with a bad checksum."""

    received: int = 0
    bad_data: int = 0
    unknown_id: int = 0
    sent: int = 0
    bad_crc: int = 0
    garbage_bytes: int = 0
    truncated: int = 0
    mavlink1: int = 0             # MAVLink 1 frames seen (accepted unless signing required)
    signed_ok: int = 0            # correctly signed frames accepted
    unsigned_accepted: int = 0    # unsigned frames accepted while a key is configured
    signed_unverified: int = 0    # signed frames accepted with no key configured
    bad_signature: int = 0
    replayed: int = 0
    old_stream: int = 0           # new stream more than 60 s behind our timestamp
    previous_run: int = 0         # new stream from before this run (a replay after a restart)
    rejected_unsigned: int = 0
    rejected_v1: int = 0
    rejected_unknown: int = 0     # unknown-id frames while signing is required
    sent_signed: int = 0

    @property
    def signature_failures(self) -> int:
        return self.bad_signature + self.replayed + self.old_stream

    @property
    def rejected(self) -> int:
        """Frames with a good CRC refused by the signing policy."""
        return (self.signature_failures + self.previous_run + self.rejected_unsigned
                + self.rejected_v1 + self.rejected_unknown)

    def as_dict(self) -> dict[str, int]:
        return {f.name: getattr(self, f.name) for f in fields(self)}


class MavCodec:
    """One MAVLink endpoint's framing state: our ids and sequence, the parse buffer,
    and (optionally) the signing state.

    ``mav`` is pymavlink's ``MAVLink`` object, for the ``*_encode`` constructors only; it is
    never given the signing key.
    """

    def __init__(self, system_id: int, component_id: int,
                 signing: SigningConfig | None = None) -> None:
        self.mav = mavlink2.MAVLink(None, srcSystem=system_id, srcComponent=component_id)
        self.mav.robust_parsing = True
        self.stats = CodecStats()
        self._buf = bytearray()
        self.signing: SigningState | None = SigningState(signing) if signing else None

    def __repr__(self) -> str:
        return (f"<MavCodec {self.mav.srcSystem}/{self.mav.srcComponent} "
                f"signing={'on' if self.signing else 'off'}>")

    @property
    def system_id(self) -> int:
        return int(self.mav.srcSystem)

    @property
    def component_id(self) -> int:
        return int(self.mav.srcComponent)

    # ---------------------------------------------------------------------- encoding

    def encode(self, msg: MAVLinkMessage) -> bytes:
        """Pack ``msg`` with our system/component ids and the next sequence number
        (signed when signing is configured with ``sign_outgoing``)."""
        data = _encode_frame(msg, self.mav)
        self.mav.seq = (self.mav.seq + 1) % 256
        if self.signing is not None and self.signing.config.sign_outgoing:
            data = self.signing.sign(data, msg.crc_extra)
            self.stats.sent_signed += 1
        self.stats.sent += 1
        return data

    def encode_message(self, name: str, **fields: Any) -> bytes:
        """``encode_message("HEARTBEAT", type=6, autopilot=8, ...)`` (fields by name)."""
        ctor = getattr(self.mav, f"{name.lower()}_encode", None)
        if ctor is None:
            raise ValueError(f"unknown MAVLink message {name!r}")
        return self.encode(ctor(**fields))

    def close(self) -> None:
        """Persist the signing timestamp (if a store is configured)."""
        if self.signing is not None:
            self.signing.close()

    # ---------------------------------------------------------------------- decoding

    def decode(self, data: bytes, *, datagram: bool = False) -> list[MAVLinkMessage]:
        """Every good message in ``data``; partial frames are kept for the next call
        (dropped instead when ``datagram`` is set: UDP never splits a frame)."""
        buf = self._buf
        buf += data
        out: list[MAVLinkMessage] = []
        n = len(buf)
        i = 0
        stats = self.stats
        while i < n:
            a = buf.find(b"\xfd", i)
            b = buf.find(b"\xfe", i)
            j = a if b < 0 else (b if a < 0 else min(a, b))
            if j < 0:
                self._garbage(n - i)
                i = n
                break
            if j > i:
                self._garbage(j - i)
                i = j
            if buf[i] == STX_V2:
                if n - i < 3:
                    break  # (datagram mode drops the tail below)
                flags = buf[i + 2]
                if flags & ~IFLAG_SIGNED:
                    stats.bad_data += 1     # unknown incompat flag: not a frame we may parse
                    i += 1
                    continue
                flen = HEADER_LEN_V2 + buf[i + 1] + 2 + (13 if flags & IFLAG_SIGNED else 0)
            else:
                if n - i < 2:
                    break
                flen = HEADER_LEN_V1 + buf[i + 1] + 2
            if n - i < flen:
                if not datagram:
                    break  # wait for the rest of the frame
                # UDP never splits a frame: this start marker was not one; scan on
                stats.truncated += 1
                stats.bad_data += 1
                i += 1
                continue
            msg, skip = self._frame(bytes(buf[i:i + flen]))
            if msg is not None:
                out.append(msg)
            i += flen if skip else 1
        if datagram and i < n:
            stats.truncated += 1
            stats.bad_data += 1
            i = n
        del buf[:i]
        return out

    def _garbage(self, count: int) -> None:
        self.stats.bad_data += 1
        self.stats.garbage_bytes += count

    def _frame(self, frame: bytes) -> tuple[MAVLinkMessage | None, bool]:
        """Decode one delimited frame: (message or None, whether to skip the whole frame).

        A frame with a good CRC is skipped whole even when refused; a bad CRC or an
        unknown id (unverifiable) only moves the scan on by one byte.
        """
        stats = self.stats
        v2 = frame[0] == STX_V2
        if v2:
            msgid = frame[7] | (frame[8] << 8) | (frame[9] << 16)
            signed = bool(frame[2] & IFLAG_SIGNED)
        else:
            msgid = frame[5]
            signed = False
        signing = self.signing
        if msgid not in _MAP:
            stats.unknown_id += 1
            if signing is not None and signing.config.require:
                stats.rejected_unknown += 1
            return None, False
        try:
            msg = _decode_frame(frame)
        except mavlink2.MAVError as err:
            stats.bad_data += 1
            if "CRC" in str(err):
                stats.bad_crc += 1
            return None, False
        except Exception:  # pymavlink raising something else on hostile input
            stats.bad_data += 1
            return None, False
        if not v2:
            stats.mavlink1 += 1
        if signing is None:
            if signed:
                stats.signed_unverified += 1
            stats.received += 1
            return msg, True
        config = signing.config
        if signed:
            verdict = signing.check(frame, frame[5], frame[6])
            if verdict != Verdict.ACCEPT_SIGNED:
                if verdict == Verdict.BAD_SIGNATURE:
                    stats.bad_signature += 1
                elif verdict == Verdict.REPLAY:
                    stats.replayed += 1
                elif verdict == Verdict.PREVIOUS_RUN:
                    # not a signature failure: the peer catches up once it hears ours
                    stats.previous_run += 1
                else:
                    stats.old_stream += 1
                return None, True
            msg._signed = True
            msg._link_id = frame[-13]
            stats.signed_ok += 1
        elif config.require:
            if not v2:
                stats.rejected_v1 += 1
                return None, True
            if msgid not in config.allow_unsigned_ids:
                stats.rejected_unsigned += 1
                return None, True
            stats.unsigned_accepted += 1
        else:
            stats.unsigned_accepted += 1
        stats.received += 1
        return msg, True


def raw_payload(msg: MAVLinkMessage) -> bytes:
    """A decoded message's payload bytes as on the wire (MAVLink 1 or 2).

    pymavlink's ``get_payload()`` assumes a 6-byte header and is wrong for MAVLink 2.
    """
    buf = bytes(msg.get_msgbuf())
    header = HEADER_LEN_V2 if buf[:1] == b"\xfd" else HEADER_LEN_V1
    return buf[header:header + buf[1]]


def crc_extra_of(msgid: int) -> int:
    """CRC_EXTRA of a known message id (KeyError if unknown)."""
    return int(_MAP[msgid].crc_extra)


__all__ = [
    "DEFAULT_ALLOW_UNSIGNED", "CodecStats", "MAVLinkMessage", "MavCodec", "SigningConfig",
    "crc_extra_of", "generate_signing_key", "load_signing_key", "mavlink2", "raw_payload",
]
