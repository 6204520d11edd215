"""The codec's own frame decoder and encoder (``codec._decode_frame``, ``_encode_frame``)
against pymavlink's ``MAVLink.decode`` and generated ``pack``: every message type of the
dialect, random field values, MAVLink 1 and 2, trimmed payloads, signed frames; the same
bytes, fields, ids and buffers, and the same refusal of a bad CRC."""

from __future__ import annotations

import random
import struct

import pytest

from ibsmc_offboard.mavlink import codec
from ibsmc_offboard.mavlink.codec import mavlink2 as mav

_INT = {"int8_t": (-128, 127), "uint8_t": (0, 255), "int16_t": (-32768, 32767),
        "uint16_t": (0, 65535), "int32_t": (-2**31, 2**31 - 1), "uint32_t": (0, 2**32 - 1),
        "int64_t": (-2**63, 2**63 - 1), "uint64_t": (0, 2**64 - 1)}


def _value(rng: random.Random, ftype: str, n: int, zero: bool) -> object:
    if ftype == "char":
        return b"" if zero else bytes(rng.randrange(33, 127) for _ in range(rng.randrange(n + 1)))
    def one() -> object:
        if zero:
            return 0
        if ftype in ("float", "double"):
            return struct.unpack("<f", struct.pack("<f", rng.uniform(-1e4, 1e4)))[0]
        lo, hi = _INT[ftype]
        return rng.randint(lo, hi)
    return [one() for _ in range(n)] if n > 1 else one()


def _arguments(rng: random.Random, zero_tail: bool
               ) -> list[tuple[type[mav.MAVLink_message], list[object]]]:
    """Every message type with random field values (the second half zero if ``zero_tail``:
    what MAVLink 2 trims)."""
    out = []
    for cls in sorted(mav.mavlink_map.values(), key=lambda c: c.id):
        lengths = dict(zip(cls.ordered_fieldnames, cls.lengths, strict=True))
        args = []
        for k, (name, ftype) in enumerate(zip(cls.fieldnames, cls.fieldtypes, strict=True)):
            zero = zero_tail and k >= len(cls.fieldnames) // 2
            args.append(_value(rng, ftype, max(1, lengths[name]), zero))
        out.append((cls, args))
    return out


@pytest.mark.parametrize("zero_tail", [False, True])
@pytest.mark.parametrize("seed", [1, 2])
def test_encode_matches_pymavlink_on_every_message(seed: int, zero_tail: bool) -> None:
    m = mav.MAVLink(None, srcSystem=17, srcComponent=42)
    m.seq = 250
    for cls, args in _arguments(random.Random(seed), zero_tail):
        ours, theirs = cls(*args), cls(*args)
        want = bytes(theirs.pack(m))
        got = codec._encode_frame(ours, m)
        assert got == want, cls.msgname
        for attr in ("_payload", "_msgbuf", "_crc"):
            assert getattr(ours, attr) == getattr(theirs, attr), (cls.msgname, attr)
        assert vars(ours._header) == vars(theirs._header)
        m.seq = (m.seq + 1) % 256


def _messages(seed: int, zero_tail: bool) -> list[bytes]:
    rng = random.Random(seed)
    m = mav.MAVLink(None, srcSystem=rng.randrange(1, 255), srcComponent=rng.randrange(1, 255))
    frames = []
    for cls, args in _arguments(rng, zero_tail):
        frames.append(bytes(cls(*args).pack(m)))
        m.seq = (m.seq + 1) % 256
    return frames


def _same(a: object, b: object) -> None:
    assert type(a) is type(b)
    for f in a.fieldnames:                                # type: ignore[attr-defined]
        x, y = getattr(a, f), getattr(b, f)
        assert x == y or (x != x and y != y), f
    for attr in ("_msgbuf", "_payload", "_crc", "_signed"):
        assert getattr(a, attr) == getattr(b, attr), attr
    ha, hb = a._header, b._header                          # type: ignore[attr-defined]
    assert vars(ha) == vars(hb)


@pytest.mark.parametrize("zero_tail", [False, True])
@pytest.mark.parametrize("seed", [1, 2])
def test_decode_matches_pymavlink_on_every_message(seed: int, zero_tail: bool) -> None:
    ref = mav.MAVLink(None)
    frames = _messages(seed, zero_tail)
    assert len(frames) == len(mav.mavlink_map)
    for frame in frames:
        _same(codec._decode_frame(frame), ref.decode(bytearray(frame)))


def test_decode_mavlink1_and_signed_frames() -> None:
    ref = mav.MAVLink(None)
    m1 = mav.MAVLink(None, srcSystem=3, srcComponent=4)
    frame = bytes(m1.heartbeat_encode(2, 12, 81, 393216, 4, 3).pack(m1, force_mavlink1=True))
    assert frame[0] == codec.STX_V1
    _same(codec._decode_frame(frame), ref.decode(bytearray(frame)))
    m1.signing.secret_key = bytes(range(32))
    m1.signing.sign_outgoing = True
    signed = bytes(m1.attitude_encode(5, 0.1, 0.2, 0.3, 0.4, 0.5, 0.6).pack(m1))
    assert signed[2] & codec.IFLAG_SIGNED       # the signature is checked elsewhere
    _same(codec._decode_frame(signed), ref.decode(bytearray(signed)))


def test_decode_refuses_a_bad_crc_as_pymavlink_does() -> None:
    ref = mav.MAVLink(None)
    m = mav.MAVLink(None, srcSystem=1, srcComponent=1)
    frame = bytearray(m.timesync_encode(1, 2).pack(m))
    frame[-1] ^= 0x55
    with pytest.raises(mav.MAVError):
        ref.decode(bytearray(frame))
    with pytest.raises(mav.MAVError, match="CRC"):
        codec._decode_frame(bytes(frame))
