"""MAVLink 2 signing: vectors against pymavlink, the acceptance rules, the forged-timestamp
attack, key handling and timestamp persistence (reliability battery B1-B8, B10)."""

from __future__ import annotations

import logging
import os
import stat
import struct
from pathlib import Path

import numpy as np
import pytest

from ibsmc_offboard.errors import ConfigError
from ibsmc_offboard.mavlink.codec import MavCodec, crc_extra_of, mavlink2
from ibsmc_offboard.mavlink.signing import (
    MAX_TIMESTAMP,
    NEW_STREAM_WINDOW,
    SIGNING_EPOCH_UNIX_S,
    SigningConfig,
    TimestampStore,
    frame_signature_fields,
    generate_signing_key,
    load_signing_key,
    sign_frame,
    unix_to_signing_timestamp,
    verify_frame,
    write_signing_key,
)

KEY = bytes(range(1, 33))
OTHER_KEY = bytes(range(101, 133))
SEED = 6
NOW_UNIX = 1_750_000_000.0  # a fixed "now" (2025) for the tests' clocks


def fixed_clock(t: float = NOW_UNIX):  # type: ignore[no-untyped-def]
    return lambda: t


def signed_codec(sysid: int = 1, compid: int = 1, *, key: bytes = KEY, link_id: int = 0,
                 require: bool = True, clock_s: float = NOW_UNIX, **kw: object) -> MavCodec:
    cfg = SigningConfig(key, link_id=link_id, require=require, clock=fixed_clock(clock_s),
                        **kw)  # type: ignore[arg-type]
    return MavCodec(sysid, compid, signing=cfg)


def pymavlink_signer(key: bytes, link_id: int, timestamp: int, sysid: int,
                     compid: int) -> mavlink2.MAVLink:
    mav = mavlink2.MAVLink(None, srcSystem=sysid, srcComponent=compid)
    mav.signing.secret_key = key
    mav.signing.link_id = link_id
    mav.signing.timestamp = timestamp
    mav.signing.sign_outgoing = True
    return mav


def command_long(c: MavCodec, i: int = 0) -> bytes:
    return c.encode(c.mav.command_long_encode(1, 1, 400, 0, 1, i, 0, 0, 0, 0, 0))


# ---------------------------------------------------------------------- config and keys


@pytest.mark.parametrize("key, fragment", [
    ("k" * 32, "not a str"),
    (b"\x01" * 31, "exactly 32 bytes, got 31"),
    (b"\x01" * 33, "exactly 32 bytes, got 33"),
    (12345, "not int"),
])
def test_bad_keys_are_refused_at_configuration(key: object, fragment: str) -> None:
    with pytest.raises(ConfigError, match=fragment) as info:
        SigningConfig(key)  # type: ignore[arg-type]
    assert isinstance(info.value, ValueError)


@pytest.mark.parametrize("link_id", [-1, 256, 1.5, True])
def test_bad_link_id_is_refused(link_id: object) -> None:
    with pytest.raises(ConfigError, match="link_id"):
        SigningConfig(KEY, link_id=link_id)  # type: ignore[arg-type]


def test_key_never_in_repr_str_or_logs(caplog: pytest.LogCaptureFixture,
                                       tmp_path: Path) -> None:
    caplog.set_level(logging.DEBUG)
    cfg = SigningConfig(KEY, link_id=2, timestamp_store=tmp_path / "ts")
    tx = MavCodec(1, 1, signing=cfg)
    rx = signed_codec(2, 1)
    for i in range(5):
        rx.decode(command_long(tx, i))
    tx.close()
    texts = [repr(cfg), str(cfg), repr(tx), repr(tx.signing), caplog.text,
             (tmp_path / "ts").read_text()]
    for text in texts:
        assert KEY.hex() not in text and repr(KEY) not in text and str(list(KEY)) not in text
    assert "hidden" in repr(cfg)
    assert len(cfg.fingerprint) == 12 and cfg.fingerprint == SigningConfig(KEY).fingerprint
    assert cfg.fingerprint != SigningConfig(OTHER_KEY).fingerprint


def test_load_signing_key_raw_hex_and_errors(tmp_path: Path) -> None:
    raw = tmp_path / "raw.key"
    raw.write_bytes(KEY)
    assert load_signing_key(raw) == KEY
    hexfile = tmp_path / "hex.key"
    hexfile.write_text(KEY.hex().upper() + "\n")
    assert load_signing_key(hexfile) == KEY
    new = generate_signing_key()
    assert len(new) == 32 and new != generate_signing_key()
    out = tmp_path / "new.key"
    write_signing_key(out, new)
    assert load_signing_key(out) == new
    assert stat.S_IMODE(os.stat(out).st_mode) == 0o600
    with pytest.raises(FileExistsError):
        write_signing_key(out, new)

    bad = tmp_path / "bad.key"
    bad.write_text(KEY.hex()[:-2] + "zz")   # 64 chars, not hex
    with pytest.raises(ConfigError) as info:
        load_signing_key(bad)
    msg = str(info.value)
    assert str(bad) in msg and "64 hex" in msg and KEY.hex()[:20] not in msg
    short = tmp_path / "short.key"
    short.write_bytes(KEY[:31])
    with pytest.raises(ConfigError, match="holds 31 bytes"):
        load_signing_key(short)
    with pytest.raises(ConfigError, match="cannot read signing key"):
        load_signing_key(tmp_path / "missing.key")


def test_timestamp_units_and_epoch() -> None:
    assert unix_to_signing_timestamp(SIGNING_EPOCH_UNIX_S) == 0
    assert unix_to_signing_timestamp(SIGNING_EPOCH_UNIX_S + 1.5) == 150_000
    assert unix_to_signing_timestamp(0.0) == 0           # 1970: clamped, never negative
    assert NEW_STREAM_WINDOW == 6_000_000


# ------------------------------------------------------------------------ vectors (B1)


def _random_message(mav: mavlink2.MAVLink, rng: np.random.Generator,
                    kind: int) -> mavlink2.MAVLink_message:
    f = [float(x) for x in rng.normal(0, 100, 8)]
    u = [int(x) for x in rng.integers(0, 2**31, 4)]
    if kind == 0:
        return mav.heartbeat_encode(int(rng.integers(0, 30)), 12, u[0] & 0xFF, u[1], 4)
    if kind == 1:
        return mav.set_attitude_target_encode(u[0], 1, 1, 7, f[:4], f[4], f[5], f[6], 0.5)
    if kind == 2:
        return mav.command_long_encode(1, 1, u[0] & 0xFFFF, u[1] & 0xFF, *f[:7])
    if kind == 3:
        return mav.statustext_encode(u[0] % 8, bytes(rng.integers(65, 90, u[1] % 50 + 1,
                                                                   dtype=np.uint8)))
    if kind == 4:
        return mav.set_position_target_local_ned_encode(u[0], 1, 1, 1, 2552, *f[:3], 0, 0, 0,
                                                        0, 0, 0, f[3], 0)
    return mav.param_set_encode(1, 1, b"MPC_XY_P", f[0], 9)


def test_signed_frames_are_byte_identical_to_pymavlink() -> None:
    rng = np.random.default_rng(SEED)
    for i in range(1000):
        link_id = int(rng.integers(0, 256))
        ts = int(rng.integers(0, MAX_TIMESTAMP))
        sysid, compid, seq = (int(x) for x in rng.integers(1, 256, 3))
        ours = signed_codec(sysid, compid, link_id=link_id, clock_s=SIGNING_EPOCH_UNIX_S)
        assert ours.signing is not None
        ours.signing.timestamp = ts - 1          # so our next timestamp is ts
        ours.mav.seq = seq
        ref = pymavlink_signer(KEY, link_id, ts, sysid, compid)
        ref.seq = seq
        kind = i % 6
        state = rng.bit_generator.state
        ours_frame = ours.encode(_random_message(ours.mav, rng, kind))
        rng.bit_generator.state = state          # the same random fields for pymavlink
        ref_frame = _random_message(ref, rng, kind).pack(ref)
        assert ours_frame == ref_frame, i
        assert frame_signature_fields(ours_frame) == (link_id, ts)


def test_pymavlink_accepts_ours_and_we_accept_pymavlinks() -> None:
    tx = signed_codec(1, 1, link_id=4)
    ref_rx = mavlink2.MAVLink(None, 2, 1)
    ref_rx.signing.secret_key = KEY
    got = ref_rx.parse_buffer(b"".join(command_long(tx, i) for i in range(20))) or []
    assert [m.get_type() for m in got] == ["COMMAND_LONG"] * 20
    assert ref_rx.signing.goodsig_count == 20

    ts0 = unix_to_signing_timestamp(NOW_UNIX)
    ref_tx = pymavlink_signer(KEY, 7, ts0, 3, 1)
    rx = signed_codec(2, 1)
    blob = b"".join(ref_tx.command_long_encode(2, 1, 400, 0, 1, 0, 0, 0, 0, 0, 0).pack(ref_tx)
                    for _ in range(20))
    assert len(rx.decode(blob)) == 20 and rx.stats.signed_ok == 20


def test_sign_frame_rejects_v1_and_verify_is_pure() -> None:
    v1 = mavlink2.MAVLink(None, 1, 1)
    frame = v1.heartbeat_encode(2, 12, 81, 0, 3).pack(v1, force_mavlink1=True)
    with pytest.raises(ValueError, match="MAVLink 2"):
        sign_frame(KEY, frame, 0, 1, crc_extra_of(0))
    tx = signed_codec()
    f = command_long(tx)
    assert verify_frame(KEY, f) and verify_frame(KEY, f)
    assert not verify_frame(OTHER_KEY, f)


# ---------------------------------------------------------------- acceptance (B2-B7)


def test_unsigned_commands_are_rejected_when_required() -> None:
    """B2: 10,000 unsigned commands of six kinds, 0 accepted; HEARTBEAT/RADIO_STATUS pass."""
    plain = MavCodec(1, 1)
    m = plain.mav
    makers = [
        lambda i: m.command_long_encode(1, 1, 400, 0, 1, 0, 0, 0, 0, 0, 0),
        lambda i: m.command_int_encode(1, 1, 1, 176, 0, 0, 1, 6, 0, 0, 0, 0, 0),
        lambda i: m.set_mode_encode(1, 1, 393216),
        lambda i: m.set_position_target_local_ned_encode(i, 1, 1, 1, 2552, 0, 0, -5, 0, 0, 0,
                                                         0, 0, 0, 0, 0),
        lambda i: m.setup_signing_encode(1, 1, [0] * 32, 0),
        lambda i: m.param_set_encode(1, 1, b"COM_OF_LOSS_T", 60.0, 9),
    ]
    rx = signed_codec(2, 1)
    accepted = 0
    for i in range(10_000):
        accepted += len(rx.decode(plain.encode(makers[i % len(makers)](i))))
    assert accepted == 0 and rx.stats.rejected_unsigned == 10_000
    hb = plain.encode(m.heartbeat_encode(2, 12, 81, 0, 3))
    radio = plain.encode(m.radio_status_encode(200, 180, 90, 50, 40, 0, 0))
    assert [x.get_type() for x in rx.decode(hb + radio)] == ["HEARTBEAT", "RADIO_STATUS"]


def test_wrong_key_and_corrupted_signature_are_rejected() -> None:
    """B3."""
    rx = signed_codec(2, 1)
    wrong = signed_codec(1, 1, key=OTHER_KEY)
    right = signed_codec(1, 1)
    accepted = 0
    for i in range(2000):
        accepted += len(rx.decode(command_long(wrong, i)))
        f = bytearray(command_long(right, i))
        f[-1 - i % 6] ^= 0x01 << (i % 8)          # damage the signature (CRC still good)
        accepted += len(rx.decode(bytes(f)))
    assert accepted == 0 and rx.stats.bad_signature == 4000
    assert len(rx.decode(command_long(right, 1))) == 1  # the stream was not poisoned


def test_replay_rules() -> None:
    """B4: identical frame, older timestamp, new stream 61 s behind (rejected), 59 s behind."""
    rx = signed_codec(2, 1)
    tx = signed_codec(1, 1)
    first = command_long(tx, 1)
    second = command_long(tx, 2)
    assert len(rx.decode(second)) == 1
    assert rx.decode(second) == [] and rx.stats.replayed == 1      # identical frame
    assert rx.decode(first) == [] and rx.stats.replayed == 2       # older timestamp
    now_ts = unix_to_signing_timestamp(NOW_UNIX)
    for sysid, behind_s, ok in [(10, 61, False), (11, 59, True)]:
        old = signed_codec(sysid, 1, clock_s=SIGNING_EPOCH_UNIX_S)
        assert old.signing is not None
        old.signing.timestamp = now_ts - behind_s * 100_000
        assert len(rx.decode(command_long(old))) == (1 if ok else 0), behind_s
    assert rx.stats.old_stream == 1


def test_mavlink1_and_unknown_ids_are_rejected_when_required() -> None:
    """B6, B7."""
    rx = signed_codec(2, 1)
    v1 = mavlink2.MAVLink(None, 1, 1)
    frames = [v1.autopilot_version_encode(0, 1, 0, 0, 0, [0] * 8, [0] * 8, [0] * 8, 0, 0, 0)
              .pack(v1, force_mavlink1=True),
              v1.heartbeat_encode(2, 12, 81, 0, 3).pack(v1, force_mavlink1=True),
              v1.command_long_encode(2, 1, 400, 0, 1, 0, 0, 0, 0, 0, 0).pack(v1,
                                                                            force_mavlink1=True)]
    unknown = bytes([0xFD, 4, 0, 0, 0, 1, 1]) + (42424).to_bytes(3, "little") + b"abcd\x00\x00"
    assert rx.decode(b"".join(frames) + unknown) == []
    assert rx.stats.rejected_v1 == 3 and rx.stats.rejected_unknown == 1


def test_optional_signing_accepts_unsigned_but_not_bad_signatures() -> None:
    rx = signed_codec(2, 1, require=False)
    plain = MavCodec(1, 1)
    assert len(rx.decode(command_long(plain))) == 1
    assert rx.decode(command_long(signed_codec(1, 1, key=OTHER_KEY))) == []
    assert rx.stats.unsigned_accepted == 1 and rx.stats.bad_signature == 1


def test_no_key_accepts_signed_frames_unverified() -> None:
    rx = MavCodec(2, 1)
    assert len(rx.decode(command_long(signed_codec()))) == 1
    assert rx.stats.signed_unverified == 1


# --------------------------------------------------------------- the forged timestamp (B5)


def _forged_frame(sysid: int, compid: int, link_id: int) -> bytes:
    """A frame flagged as signed, with the genuine sender's (link, sys, comp), timestamp
    2^48-1 and a garbage signature. The CRC is correct, so it reaches the signature check."""
    mav = mavlink2.MAVLink(None, sysid, compid)
    unsigned = mav.command_long_encode(2, 1, 400, 0, 0, 21196, 0, 0, 0, 0, 0).pack(mav)
    body = bytearray(unsigned[:-2])
    body[2] |= 0x01
    crc = mavlink2.x25crc(bytes(body[1:]) + bytes([crc_extra_of(76)])).crc
    return bytes(body) + struct.pack("<H", crc) + struct.pack("<BQ", link_id, MAX_TIMESTAMP)[:7] \
        + b"\xde\xad\xbe\xef\x00\x01"


def test_forged_timestamp_does_not_poison_the_stream_but_does_in_pymavlink() -> None:
    link_id = 3
    sender = signed_codec(1, 1, link_id=link_id)
    forged = _forged_frame(1, 1, link_id)
    assert frame_signature_fields(forged) == (link_id, 2**48 - 1)
    genuine = [command_long(sender, i) for i in range(101)]

    # ours: the stream is set up by a first genuine frame, then the forgery, then 100 more
    rx = signed_codec(2, 1)
    assert len(rx.decode(genuine[0])) == 1
    assert rx.decode(forged) == [] and rx.stats.bad_signature == 1
    accepted = sum(len(rx.decode(f)) for f in genuine[1:])
    assert accepted == 100
    assert rx.signing is not None and rx.signing.timestamp < MAX_TIMESTAMP
    # the forgery first, on a fresh receiver, as well
    rx2 = signed_codec(2, 1)
    rx2.decode(forged)
    assert sum(len(rx2.decode(f)) for f in genuine[1:]) == 100

    # evidence: pymavlink 2.4.50 records the forged timestamp before checking the signature
    ref = mavlink2.MAVLink(None, 2, 1)
    ref.robust_parsing = True
    ref.signing.secret_key = KEY
    first = ref.parse_buffer(genuine[0]) or []
    assert [m.get_type() for m in first] == ["COMMAND_LONG"]
    ref.parse_buffer(forged)
    theirs = [m for f in genuine[1:] for m in (ref.parse_buffer(f) or [])
              if m.get_type() == "COMMAND_LONG"]
    assert len(theirs) == 0, "pymavlink no longer poisoned? then this evidence is out of date"
    assert ref.signing.stream_timestamps[(link_id, 1, 1)] == MAX_TIMESTAMP


# ------------------------------------------------------------------ timestamps (B8)


def test_outgoing_timestamps_follow_the_clock_and_never_repeat() -> None:
    t = [NOW_UNIX]
    tx = MavCodec(1, 1, signing=SigningConfig(KEY, clock=lambda: t[0]))
    stamps = []
    for step in [0, 0, 0, 1.0, -3600.0, 0, 5.0]:
        t[0] += step
        stamps.append(frame_signature_fields(command_long(tx))[1])
    assert all(b > a for a, b in zip(stamps, stamps[1:], strict=False))
    base = unix_to_signing_timestamp(NOW_UNIX)
    assert stamps[0] == base and stamps[1] == base + 1 and stamps[3] == base + 100_000
    assert stamps[4] == stamps[3] + 1        # clock stepped back an hour: still increasing


def test_correctly_signed_newer_timestamp_advances_ours() -> None:
    rx = signed_codec(2, 1)
    ahead = signed_codec(1, 1, clock_s=NOW_UNIX + 1000)
    rx.decode(command_long(ahead))
    reply_ts = frame_signature_fields(command_long(rx))[1]
    assert reply_ts > unix_to_signing_timestamp(NOW_UNIX + 1000)


def test_timestamp_persists_across_a_restart_with_the_clock_at_1970(tmp_path: Path) -> None:
    store = tmp_path / "signing.ts"
    vehicle = signed_codec(1, 1)        # the peer: clock right, keeps its stream table

    run1 = MavCodec(255, 190, signing=SigningConfig(
        KEY, timestamp_store=store, clock=fixed_clock(NOW_UNIX)))
    for i in range(50):
        assert len(vehicle.decode(command_long(run1, i))) == 1
    last_run1 = frame_signature_fields(command_long(run1, 99))[1]
    vehicle.decode(command_long(run1, 100))
    run1.close()
    assert int(store.read_text()) >= last_run1

    # restart on a computer without RTC: the clock says 1970
    run2 = MavCodec(255, 190, signing=SigningConfig(
        KEY, timestamp_store=store, clock=fixed_clock(0.0)))
    first_run2 = frame_signature_fields(command_long(run2))[1]
    assert first_run2 >= last_run1 + NEW_STREAM_WINDOW
    accepted = sum(len(vehicle.decode(command_long(run2, i))) for i in range(100))
    assert accepted == 100

    # what a clock-only sender (pymavlink's default) would do: timestamp 0, all rejected
    naive = MavCodec(255, 190, signing=SigningConfig(KEY, clock=fixed_clock(0.0)))
    assert sum(len(vehicle.decode(command_long(naive, i))) for i in range(100)) == 0
    assert vehicle.stats.replayed >= 100


def test_timestamp_is_persisted_while_running_without_close(tmp_path: Path) -> None:
    """A crash (no close) after more than 60 s of use still restarts above every sent stamp."""
    store = tmp_path / "ts"
    t = [NOW_UNIX]
    tx = MavCodec(1, 1, signing=SigningConfig(KEY, timestamp_store=store, clock=lambda: t[0]))
    sent = []
    for _ in range(300):                  # 300 s at one frame per second
        t[0] += 1.0
        sent.append(frame_signature_fields(command_long(tx))[1])
    assert tx.signing is not None and tx.signing.store is not None
    tx.signing.store.drain()              # the background write in progress lands (ms)
    stored = TimestampStore(store).load()
    assert stored is not None and stored + NEW_STREAM_WINDOW > max(sent)
    assert stored > sent[0] + 4 * 6_000_000  # it was rewritten along the way, not only at start
    # ... and with the clock stuck (no RTC), frame counts alone trigger the rewrite
    t2 = [0.0]
    tx2 = MavCodec(1, 1, signing=SigningConfig(KEY, timestamp_store=tmp_path / "ts2",
                                               clock=lambda: t2[0]))
    assert tx2.signing is not None
    tx2.signing.timestamp = 5_999_990
    stamps = [frame_signature_fields(command_long(tx2))[1] for _ in range(20)]
    assert tx2.signing.store is not None
    tx2.signing.store.drain()
    again = TimestampStore(tmp_path / "ts2").load()
    assert again is not None and again + NEW_STREAM_WINDOW > max(stamps)


def test_bad_timestamp_store_is_a_config_error(tmp_path: Path) -> None:
    bad = tmp_path / "ts"
    bad.write_text("soon\n")
    with pytest.raises(ConfigError, match="one integer"):
        MavCodec(1, 1, signing=SigningConfig(KEY, timestamp_store=bad))
    with pytest.raises(ConfigError, match="cannot write signing timestamp"):
        MavCodec(1, 1, signing=SigningConfig(KEY, timestamp_store=tmp_path / "no" / "dir"))


def test_the_timestamp_is_written_off_the_control_loop(tmp_path: Path,
                                                        monkeypatch: pytest.MonkeyPatch) -> None:
    """The periodic rewrite (every 2 s of use) runs in a background thread: signing goes
    on while the disk is stuck in a write (an fsync once took 410 ms on the build VM)."""
    import threading

    from ibsmc_offboard.mavlink.signing import SigningState

    entered, release = threading.Event(), threading.Event()
    real = TimestampStore.save

    def stuck(self: TimestampStore, ts: int) -> None:
        if threading.current_thread() is not threading.main_thread():
            entered.set()
            release.wait(10)
        real(self, ts)

    monkeypatch.setattr(TimestampStore, "save", stuck)
    t = [NOW_UNIX]
    st = SigningState(SigningConfig(KEY, timestamp_store=tmp_path / "ts", clock=lambda: t[0]))
    t[0] += 3.0
    first = st.next_timestamp()               # hands the rewrite to the writer thread
    assert entered.wait(5)                    # the writer is stuck in the disk
    t[0] += 3.0
    later = [st.next_timestamp() for _ in range(100)]   # the control loop is not
    assert later[0] > first and later == sorted(set(later))
    release.set()
    st.close()
    assert TimestampStore(tmp_path / "ts").load() == later[-1]
