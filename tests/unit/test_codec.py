"""The sans-I/O codec: compatibility with pymavlink, framing, and robustness
(docs/reliability.md A1-A3)."""

from __future__ import annotations

import struct
import time
from collections.abc import Callable

import numpy as np
import pytest

from ibsmc_offboard.mavlink.codec import (
    MavCodec,
    crc_extra_of,
    mavlink2,
    raw_payload,
)

SEED = 20210611


def sample_messages(c: MavCodec) -> list[mavlink2.MAVLink_message]:
    m = c.mav
    return [
        m.heartbeat_encode(2, 12, 81, 65536, 3),
        m.attitude_encode(1234, 0.1, -0.2, 3.0, 0.01, 0.02, 0.03),
        m.set_attitude_target_encode(55, 1, 1, 7, [1.0, 0.0, 0.0, 0.0], 0, 0, 0, 0.5),
        m.command_long_encode(1, 1, 176, 0, 1, 6, 0, 0, 0, 0, 0),
        m.statustext_encode(4, b"No offboard signal"),
        m.local_position_ned_encode(99, 1.0, 2.0, -3.0, 0.1, 0.2, 0.3),
        m.param_value_encode(b"MPC_XY_P", 0.95, 9, 900, 12),
        m.gps_global_origin_encode(473977418, 85455939, 488000, 0),
    ]


def frame_of(c: MavCodec, msg: mavlink2.MAVLink_message) -> bytes:
    return c.encode(msg)


def valid_frame(c: MavCodec, i: int = 0) -> bytes:
    return c.encode(c.mav.attitude_encode(i, 0.1, 0.2, 0.3, 0, 0, 0))


def test_round_trip_and_sequence() -> None:
    tx, rx = MavCodec(1, 1), MavCodec(255, 190)
    frames = [tx.encode(m) for m in sample_messages(tx)]
    msgs = rx.decode(b"".join(frames))
    assert [m.get_type() for m in msgs] == [m.get_type() for m in sample_messages(tx)]
    assert [m.get_seq() for m in msgs] == list(range(len(frames)))
    assert all(m.get_srcSystem() == 1 and m.get_srcComponent() == 1 for m in msgs)
    assert msgs[2].q == [1.0, 0.0, 0.0, 0.0] and msgs[2].type_mask == 7
    assert msgs[4].text == "No offboard signal"
    assert rx.stats.received == len(frames) and tx.stats.sent == len(frames)
    assert rx.stats.bad_data == 0 and rx.stats.unknown_id == 0


def test_sequence_wraps_at_256() -> None:
    tx, rx = MavCodec(1, 1), MavCodec(2, 1)
    seqs = [rx.decode(valid_frame(tx, i))[0].get_seq() for i in range(300)]
    assert seqs[255] == 255 and seqs[256] == 0 and seqs[299] == 43


def test_same_bytes_as_pymavlink_and_same_decode() -> None:
    ours = MavCodec(7, 9)
    theirs = mavlink2.MAVLink(None, srcSystem=7, srcComponent=9)
    for msg_ours, msg_theirs in zip(sample_messages(ours), sample_messages(ours), strict=True):
        assert ours.encode(msg_ours) == msg_theirs.pack(theirs)
        theirs.seq = (theirs.seq + 1) % 256
    blob = b"".join(MavCodec(7, 9).encode(m) for m in sample_messages(ours))
    ref = mavlink2.MAVLink(None)
    ref.robust_parsing = True
    expected = [m.to_dict() for m in ref.parse_buffer(blob) or []]
    assert [m.to_dict() for m in MavCodec(1, 1).decode(blob)] == expected


def test_byte_by_byte_partial_frames_are_kept() -> None:
    tx, rx = MavCodec(1, 1), MavCodec(2, 1)
    blob = b"".join(tx.encode(m) for m in sample_messages(tx))
    got = []
    for k in range(len(blob)):
        got += rx.decode(blob[k:k + 1])
    assert len(got) == len(sample_messages(tx)) and rx.stats.bad_data == 0


def test_encode_message_by_name() -> None:
    tx, rx = MavCodec(1, 1), MavCodec(2, 1)
    data = tx.encode_message("HEARTBEAT", type=6, autopilot=8, base_mode=0, custom_mode=0,
                             system_status=4)
    assert rx.decode(data)[0].type == 6
    with pytest.raises(ValueError, match="unknown MAVLink message 'NOPE'"):
        tx.encode_message("NOPE")


def test_raw_payload_is_right_for_v2() -> None:
    tx, rx = MavCodec(1, 1), MavCodec(2, 1)
    (msg,) = rx.decode(tx.encode(tx.mav.param_value_encode(b"X", 1.5, 9, 1, 0)))
    assert raw_payload(msg)[:4] == struct.pack("<f", 1.5)


def test_mavlink1_frames_decode_and_are_counted() -> None:
    v1 = mavlink2.MAVLink(None, srcSystem=1, srcComponent=1)
    frame = v1.heartbeat_encode(2, 12, 81, 65536, 3).pack(v1, force_mavlink1=True)
    assert frame[0] == 0xFE
    rx = MavCodec(2, 1)
    (msg,) = rx.decode(frame)
    assert msg.get_type() == "HEARTBEAT" and rx.stats.mavlink1 == 1


def test_unknown_id_is_dropped_and_counted() -> None:
    body = bytes([0xFD, 4, 0, 0, 0, 1, 1]) + (40000).to_bytes(3, "little") + b"\x01\x02\x03\x04"
    frame = body + b"\x00\x00"
    tx, rx = MavCodec(1, 1), MavCodec(2, 1)
    msgs = rx.decode(frame + valid_frame(tx))
    assert [m.get_type() for m in msgs] == ["ATTITUDE"]
    assert rx.stats.unknown_id == 1


def test_truncated_frame_does_not_swallow_the_next_one() -> None:
    """docs/reliability.md A3: pymavlink loses both frames here; we lose only the cut one."""
    tx, rx = MavCodec(1, 1), MavCodec(2, 1)
    cut = valid_frame(tx, 1)[:-9]
    good = valid_frame(tx, 2)
    msgs = rx.decode(cut + good)
    assert [m.time_boot_ms for m in msgs] == [2]
    assert rx.stats.bad_crc == 1

    ref = mavlink2.MAVLink(None)
    ref.robust_parsing = True
    theirs = [m for m in ref.parse_buffer(cut + good) or [] if m.get_type() == "ATTITUDE"]
    assert theirs == []  # evidence: pymavlink 2.4.50 drops the good frame too


def test_garbage_burst_then_valid_frame() -> None:
    rng = np.random.default_rng(SEED)
    tx, rx = MavCodec(1, 1), MavCodec(2, 1)
    garbage = rng.integers(0, 256, 40, dtype=np.uint8).tobytes()
    msgs = rx.decode(garbage + valid_frame(tx, 7))
    # a 0xFD in the garbage may announce a long frame; it is resolved when more data arrives
    msgs += rx.decode(valid_frame(tx, 8) * 3)
    assert [m.time_boot_ms for m in msgs][:2] == [7, 8]
    assert rx.stats.bad_data >= 1


def test_datagram_mode_drops_a_cut_frame_at_once() -> None:
    tx, rx = MavCodec(1, 1), MavCodec(2, 1)
    assert rx.decode(valid_frame(tx)[:-3], datagram=True) == []
    assert rx.stats.truncated == 1
    assert len(rx.decode(valid_frame(tx), datagram=True)) == 1
    # a stray start byte at the end of a datagram does not hold back the next datagram
    assert rx.decode(b"\x00\xfd\x40", datagram=True) == []
    assert len(rx.decode(valid_frame(tx), datagram=True)) == 1


def test_unknown_incompat_flag_is_bad_data() -> None:
    tx, rx = MavCodec(1, 1), MavCodec(2, 1)
    f = bytearray(valid_frame(tx))
    f[2] = 0x02
    assert rx.decode(bytes(f) + valid_frame(tx, 5))[0].time_boot_ms == 5
    assert rx.stats.bad_data >= 1


# ------------------------------------------------------------------------ fuzzing


def _valid_crc_random_frame(rng: np.random.Generator, msgid: int, seq: int) -> bytes:
    plen = int(rng.integers(1, 256))
    payload = rng.integers(0, 256, plen, dtype=np.uint8).tobytes()
    header = bytes([0xFD, plen, 0, 0, seq & 0xFF, int(rng.integers(1, 256)),
                    int(rng.integers(0, 256))]) + msgid.to_bytes(3, "little")
    crc = mavlink2.x25crc(header[1:] + payload + bytes([crc_extra_of(msgid)])).crc
    return header + payload + struct.pack("<H", crc)


def _corpora(rng: np.random.Generator, n: int) -> dict[str, Callable[[int], bytes]]:
    tx = MavCodec(1, 1)
    known = sorted(mavlink2.mavlink_map)
    clean = [tx.encode(m) for m in sample_messages(tx)]

    def bitflip(i: int) -> bytes:
        f = bytearray(clean[i % len(clean)])
        bit = int(rng.integers(0, len(f) * 8))
        f[bit // 8] ^= 1 << (bit % 8)
        return bytes(f)

    def truncated(i: int) -> bytes:
        f = clean[i % len(clean)]
        return f[:int(rng.integers(1, len(f)))]

    def random_bytes(i: int) -> bytes:
        return rng.integers(0, 256, int(rng.integers(1, 300)), dtype=np.uint8).tobytes()

    def valid_crc_garbage(i: int) -> bytes:
        return _valid_crc_random_frame(rng, known[int(rng.integers(0, len(known)))], i)

    def random_msgid(i: int) -> bytes:
        mid = int(rng.integers(0, 1 << 24))
        plen = int(rng.integers(0, 256))
        return bytes([0xFD, plen, 0, 0, i & 0xFF, 1, 1]) + mid.to_bytes(3, "little") + \
            rng.integers(0, 256, plen + 2, dtype=np.uint8).tobytes()

    return {"bitflip": bitflip, "truncated": truncated, "random_bytes": random_bytes,
            "valid_crc_garbage": valid_crc_garbage, "random_msgid": random_msgid}


def test_fuzz_10000_frames_no_exception_all_counted_and_recovery(
        capsys: pytest.CaptureFixture[str]) -> None:
    rng = np.random.default_rng(SEED)
    n_per = 2000
    tx = MavCodec(1, 1)
    report = []
    for name, make in _corpora(rng, n_per).items():
        rx = MavCodec(2, 1)
        recovered = 0
        t0 = time.perf_counter()
        for i in range(n_per):
            rx.decode(make(i), datagram=(i % 2 == 0))
            if i % 100 == 99:
                # a few valid frames after the junk: they must come through. In stream mode
                # an announced-but-incomplete junk frame may first need more bytes (< 280).
                good = rx.decode(valid_frame(tx, i) * 3, datagram=True)
                recovered += any(m.get_type() == "ATTITUDE" and m.time_boot_ms == i
                                 for m in good)
        dt = time.perf_counter() - t0
        s = rx.stats
        assert recovered == n_per // 100, name
        handled = s.received + s.bad_data + s.unknown_id
        assert handled > 0
        report.append(f"{name}: received={s.received} bad_data={s.bad_data} "
                      f"bad_crc={s.bad_crc} unknown_id={s.unknown_id} truncated={s.truncated} "
                      f"({dt / n_per * 1e6:.1f} us/frame)")
        if name == "valid_crc_garbage":
            # known ids with a good CRC are indistinguishable from real messages
            # (docs/reliability.md A2)
            assert s.received >= n_per
        if name == "random_msgid":
            assert s.unknown_id > n_per * 0.9
        if name in ("bitflip", "truncated"):
            # CRC-16 catches every single-bit error: not one damaged frame gets through
            assert s.received == 3 * (n_per // 100), name
            assert s.bad_crc + s.unknown_id + s.bad_data >= n_per * 0.9
    with capsys.disabled():
        print("\n  fuzz: " + "\n  fuzz: ".join(report))


def test_throughput_vs_pymavlink(capsys: pytest.CaptureFixture[str]) -> None:
    """docs/reliability.md A6 asks >= 20k frames/s; report ours next to pymavlink's parse_buffer."""
    tx = MavCodec(1, 1)
    msgs = sample_messages(tx)
    n = 6000
    frames = [tx.encode(msgs[i % len(msgs)]) for i in range(n)]
    blob = b"".join(frames)

    def ours_decode() -> int:
        rx = MavCodec(2, 1)
        return sum(len(rx.decode(f)) for f in frames)

    def pym_decode() -> int:
        ref = mavlink2.MAVLink(None)
        ref.robust_parsing = True
        return sum(len(ref.parse_buffer(f) or []) for f in frames)

    def ours_encode() -> int:
        c = MavCodec(1, 1)
        for i in range(n):
            c.encode(c.mav.attitude_encode(i, 0.1, 0.2, 0.3, 0, 0, 0))
        return n

    def pym_encode() -> int:
        ref = mavlink2.MAVLink(None, 1, 1)
        for i in range(n):
            ref.attitude_encode(i, 0.1, 0.2, 0.3, 0, 0, 0).pack(ref)
            ref.seq = (ref.seq + 1) % 256
        return n

    def rate(fn: Callable[[], int]) -> float:
        best = 0.0
        for _ in range(2):
            t0 = time.perf_counter()
            count = fn()
            best = max(best, count / (time.perf_counter() - t0))
        return best

    r = {name: rate(fn) for name, fn in [("ours decode", ours_decode), ("pymavlink decode",
                                          pym_decode), ("ours encode", ours_encode),
                                         ("pymavlink encode", pym_encode)]}
    assert len(MavCodec(2, 1).decode(blob)) == n     # the rates: printed, not judged
    with capsys.disabled():
        print("\n  throughput (msgs/s): " + ", ".join(f"{k} {v:,.0f}" for k, v in r.items()))


def test_datagrams_holding_finds_a_message_in_a_queue_without_decoding_it() -> None:
    """framing.datagrams_holding: the datagrams (whole frames each) that hold a frame of
    a message id, MAVLink 2 (signed too) and 1 alike; a datagram of other messages, or a
    cut one, does not count."""
    from ibsmc_offboard.mavlink.framing import datagrams_holding
    from ibsmc_offboard.mavlink.signing import SigningConfig, SigningState

    c = MavCodec(1, 1)
    pos = c.encode(c.mav.local_position_ned_encode(99, 1.0, 2.0, -3.0, 0.1, 0.2, 0.3))
    att = valid_frame(c)
    signed = SigningState(SigningConfig(bytes(range(32)), link_id=1, clock=lambda: 1e9)
                          ).sign(pos, crc_extra_of(32))
    assert signed is not None and len(signed) == len(pos) + 13
    v1 = mavlink2.MAVLink(None, srcSystem=1, srcComponent=1)
    pos_v1 = v1.local_position_ned_encode(1, 0, 0, 0, 0, 0, 0).pack(v1, force_mavlink1=True)
    assert pos_v1[0] == 0xFE
    queue = [att, att + pos, signed, pos[:-3], att + att, pos_v1]
    assert datagrams_holding(queue, 32) == 3           # the cut one does not count
    assert datagrams_holding(queue, 30) == 3           # ATTITUDE
    assert datagrams_holding([], 32) == 0
