"""PX4 wire constants against PX4's px4_custom_mode.h and streams/HEARTBEAT.hpp, pymavlink's
tables, and the tracker logic."""

from __future__ import annotations

import math
import struct

import pytest
from hypothesis import given
from hypothesis import strategies as st

from ibsmc_offboard.mavlink import px4
from ibsmc_offboard.mavlink.command_tracker import CommandTracker
from ibsmc_offboard.mavlink.px4 import (
    ARM_FORCE_MAGIC,
    ATTITUDE_THRUST_MASK,
    RATES_THRUST_MASK,
    MavCmd,
    MavLandedState,
    MavParamType,
    MavResult,
    PX4Mode,
    decode_custom_mode,
    do_set_mode_params,
    float_to_param_value,
    mode_from_do_set_mode,
    mode_from_name,
    mode_name,
    param_value_from_bytes,
    param_value_to_float,
    param_value_to_int,
    reported_base_mode,
)

# PX4 src/modules/commander/px4_custom_mode.h, as a table
FACTS_TABLE = [
    ("MANUAL", 1, 0, 65536), ("ALTCTL", 2, 0, 131072), ("POSCTL", 3, 0, 196608),
    ("AUTO_TAKEOFF", 4, 2, 33816576), ("AUTO_LOITER", 4, 3, 50593792),
    ("AUTO_MISSION", 4, 4, 67371008), ("AUTO_RTL", 4, 5, 84148224),
    ("AUTO_LAND", 4, 6, 100925440), ("AUTO_PRECLAND", 4, 9, 151257088),
    ("ACRO", 5, 0, 327680), ("OFFBOARD", 6, 0, 393216), ("STABILIZED", 7, 0, 458752),
    ("TERMINATION", 10, 0, 655360),
]


@pytest.mark.parametrize("name, main, sub, custom", FACTS_TABLE)
def test_custom_modes_match_px4(name: str, main: int, sub: int, custom: int) -> None:
    mode = PX4Mode[name]
    assert (mode.main, mode.sub, mode.custom_mode, int(mode)) == (main, sub, custom, custom)
    assert decode_custom_mode(custom) is mode
    assert decode_custom_mode(custom | 0xBEEF) is mode  # reserved low bits ignored
    assert do_set_mode_params(mode) == (1.0, float(main), float(sub))


def test_spec_examples_and_pymavlink_agree() -> None:
    from pymavlink import mavutil

    assert do_set_mode_params(PX4Mode.OFFBOARD) == (1, 6, 0)
    assert do_set_mode_params(PX4Mode.AUTO_LOITER) == (1, 4, 3)
    assert do_set_mode_params(PX4Mode.AUTO_LAND) == (1, 4, 6)
    for name, (_, main, sub) in mavutil.px4_map.items():
        if name == "RTGS":
            continue  # sub mode 7, reserved since PX4 removed it
        mode = decode_custom_mode(px4.make_custom_mode(main, sub))
        assert mode is not None, name
        assert mavutil.interpret_px4_mode(0, mode.custom_mode) == name


def test_unknown_modes_decode_to_none_and_name_shows_the_numbers() -> None:
    assert decode_custom_mode(px4.make_custom_mode(4, 0)) is None   # AUTO without a sub mode
    assert decode_custom_mode(px4.make_custom_mode(4, 7)) is None   # reserved (RTGS)
    assert decode_custom_mode(0) is None
    assert mode_name(px4.make_custom_mode(4, 0)) == "UNKNOWN(main=4,sub=0)"
    assert mode_name(PX4Mode.AUTO_LOITER) == "AUTO.LOITER"
    assert mode_name(393216) == "OFFBOARD"


@pytest.mark.parametrize("text, mode", [
    ("offboard", PX4Mode.OFFBOARD), ("AUTO.LOITER", PX4Mode.AUTO_LOITER),
    ("hold", PX4Mode.AUTO_LOITER), ("auto_land", PX4Mode.AUTO_LAND),
    ("Position", PX4Mode.POSCTL), ("rtl", PX4Mode.AUTO_RTL),
])
def test_mode_from_name(text: str, mode: PX4Mode) -> None:
    assert mode_from_name(text) is mode


def test_mode_from_name_rejects_nonsense() -> None:
    with pytest.raises(ValueError, match="unknown PX4 mode 'warp'"):
        mode_from_name("warp")


@pytest.mark.parametrize("mode, armed, expected", [
    (PX4Mode.POSCTL, False, 81), (PX4Mode.MANUAL, False, 81), (PX4Mode.STABILIZED, False, 81),
    (PX4Mode.AUTO_LOITER, False, 29), (PX4Mode.AUTO_TAKEOFF, True, 29 + 128),
    (PX4Mode.OFFBOARD, False, 17), (PX4Mode.OFFBOARD, True, 145), (PX4Mode.POSCTL, True, 209),
])
def test_reported_base_mode_matches_px4(mode: PX4Mode, armed: bool, expected: int) -> None:
    assert reported_base_mode(mode, armed) == expected
    assert px4.is_armed(expected) is armed


def test_offboard_never_reports_guided_or_auto_and_body_rate_is_1() -> None:
    for armed in (False, True):
        bm = reported_base_mode(PX4Mode.OFFBOARD, armed)
        assert not bm & (px4.MavModeFlag.GUIDED_ENABLED | px4.MavModeFlag.AUTO_ENABLED)
    assert reported_base_mode(PX4Mode.OFFBOARD, False, offboard_body_rate=True) == 1
    assert all(reported_base_mode(m, False) & 1 for m in PX4Mode)


def test_do_set_mode_decoding_for_the_mock() -> None:
    assert mode_from_do_set_mode(1, 6, 0) is PX4Mode.OFFBOARD
    assert mode_from_do_set_mode(29, 4, 3) is PX4Mode.AUTO_LOITER   # pymavlink's base mode
    assert mode_from_do_set_mode(1, 4, 0) is PX4Mode.AUTO_MISSION   # AUTO sub 0 -> MISSION
    assert mode_from_do_set_mode(1, 6, 5) is PX4Mode.OFFBOARD       # sub ignored off AUTO
    assert mode_from_do_set_mode(0, 6, 0) is None                   # no custom-mode bit
    assert mode_from_do_set_mode(1, 4, 7) is None
    assert mode_from_do_set_mode(1, math.nan, 0) is None
    assert mode_from_do_set_mode(1, 300, 0) is None


def test_command_ids_and_enums_match_pymavlink() -> None:
    from pymavlink.dialects.v20 import common as m

    for cmd in MavCmd:
        assert getattr(m, f"MAV_CMD_{cmd.name}") == cmd, cmd
    assert (MavCmd.DO_SET_MODE, MavCmd.COMPONENT_ARM_DISARM, MavCmd.SET_MESSAGE_INTERVAL,
            MavCmd.REQUEST_MESSAGE, MavCmd.NAV_TAKEOFF, MavCmd.NAV_LAND,
            MavCmd.NAV_RETURN_TO_LAUNCH, MavCmd.REQUEST_AUTOPILOT_CAPABILITIES,
            MavCmd.PREFLIGHT_REBOOT_SHUTDOWN) == (176, 400, 511, 512, 22, 21, 20, 520, 246)
    for r in MavResult:
        # pymavlink 2.4.50's common.xml predates CANCELLED (6) and UNSUPPORTED_MAV_FRAME (9)
        assert getattr(m, f"MAV_RESULT_{r.name}", r) == r
    for s in MavLandedState:
        assert getattr(m, f"MAV_LANDED_STATE_{s.name}") == s
    for f in px4.MavModeFlag:
        assert getattr(m, f"MAV_MODE_FLAG_{f.name}") == f
    for s2 in px4.MavState:
        assert getattr(m, f"MAV_STATE_{s2.name}") == s2
    for pt in MavParamType:
        assert getattr(m, f"MAV_PARAM_TYPE_{pt.name}") == pt
    for fr in px4.MavFrame:
        assert getattr(m, f"MAV_FRAME_{fr.name}") == fr
    for bit in px4.AttitudeTargetMask:
        # THRUST_BODY_SET (32) is newer than pymavlink 2.4.50's common.xml
        assert getattr(m, f"ATTITUDE_TARGET_TYPEMASK_{bit.name}", bit) == bit
    assert m.ATTITUDE_TARGET_TYPEMASK_THROTTLE_IGNORE == 64
    for bit2 in px4.PositionTargetMask:
        assert getattr(m, f"POSITION_TARGET_TYPEMASK_{bit2.name}") == bit2
    assert m.MAV_AUTOPILOT_PX4 == px4.MAV_AUTOPILOT_PX4 == 12
    assert m.MAV_TYPE_GCS == px4.MAV_TYPE_GCS == 6
    assert m.MAV_SYS_STATUS_PREARM_CHECK == px4.MAV_SYS_STATUS_PREARM_CHECK
    assert ARM_FORCE_MAGIC == 21196


def test_type_masks() -> None:
    assert ATTITUDE_THRUST_MASK == 7
    assert px4.ATTITUDE_YAWRATE_THRUST_MASK == 3
    assert RATES_THRUST_MASK == 128
    assert not ATTITUDE_THRUST_MASK & px4.AttitudeTargetMask.THROTTLE_IGNORE
    assert px4.POSITION_YAW_MASK == 2552
    assert px4.POSITION_VELOCITY_YAW_MASK == 2496
    assert px4.POSITION_VELOCITY_ACCEL_YAW_MASK == 2048
    assert px4.VELOCITY_YAW_MASK == 2503
    assert px4.ACCEL_YAW_MASK == 2111


def test_result_and_command_names() -> None:
    assert px4.result_name(1) == "TEMPORARILY_REJECTED"
    assert px4.result_name(99) == "UNKNOWN(99)"
    assert px4.command_name(176) == "MAV_CMD_DO_SET_MODE"
    assert px4.command_name(31337) == "MAV_CMD(31337)"


# ----------------------------------------------------------------------------- params


def test_int32_param_is_sent_as_raw_bits() -> None:
    wire = float_to_param_value(1, MavParamType.INT32)
    assert wire == struct.unpack("<f", struct.pack("<i", 1))[0] and wire < 1e-44  # 1.4e-45
    assert param_value_to_float(wire, MavParamType.INT32) == 1.0
    assert param_value_to_int(wire, 6) == 1
    assert param_value_to_float(float_to_param_value(-1, 6), 6) == -1.0  # a quiet NaN, intact
    assert float_to_param_value(0.95, MavParamType.REAL32) == pytest.approx(0.95)
    assert param_value_to_float(float_to_param_value(0.95, 9), 9) == \
        struct.unpack("<f", struct.pack("<f", 0.95))[0]


def test_param_through_pymavlink_encoding() -> None:
    """PARAM_VALUE with an INT32 value packed and parsed by pymavlink keeps its bits."""
    from ibsmc_offboard.mavlink.codec import MavCodec

    vehicle, gcs = MavCodec(1, 1), MavCodec(255, 190)
    wire = float_to_param_value(21196, MavParamType.INT32)
    frame = vehicle.encode(vehicle.mav.param_value_encode(b"COM_RC_IN_MODE", wire, 6, 900, 12))
    (msg,) = gcs.decode(frame)
    assert param_value_to_int(msg.param_value, msg.param_type) == 21196
    assert px4.param_id_str(msg.param_id) == "COM_RC_IN_MODE"
    # the payload starts after the 10-byte v2 header (pymavlink's get_payload() assumes 6)
    assert param_value_from_bytes(msg.get_msgbuf()[10:14], 6) == 21196


@given(st.integers(min_value=-(2**31), max_value=2**31 - 1))
def test_int32_round_trip_or_clear_refusal(value: int) -> None:
    raw = struct.pack("<i", value)
    assert param_value_from_bytes(raw, 6) == value  # the exact byte path always works
    try:
        wire = float_to_param_value(value, 6)
    except ValueError as err:
        assert "signalling NaN" in str(err)
        bits = struct.unpack("<I", raw)[0]
        assert (bits & 0x7F800000) == 0x7F800000 and not bits & 0x400000
        return
    assert param_value_to_int(wire, 6) == value


@pytest.mark.parametrize("value", [-5_000_000, 2_139_095_041])
def test_signalling_nan_ints_are_refused(value: int) -> None:
    with pytest.raises(ValueError, match="signalling NaN"):
        float_to_param_value(value, MavParamType.INT32)


def test_bad_param_values_are_refused() -> None:
    with pytest.raises(ValueError, match="not an integer"):
        float_to_param_value(1.5, 6)
    with pytest.raises(ValueError, match="out of range"):
        float_to_param_value(2**31, 6)
    with pytest.raises(ValueError, match="4-byte"):
        float_to_param_value(1, MavParamType.INT64)
    with pytest.raises(ValueError, match="not an integer type"):
        param_value_to_int(1.0, 9)


def test_small_int_types_use_low_bytes() -> None:
    wire = float_to_param_value(200, MavParamType.UINT8)
    assert struct.pack("<f", wire) == b"\xc8\0\0\0"
    assert param_value_to_float(wire, MavParamType.UINT8) == 200
    assert param_value_to_float(float_to_param_value(-3, MavParamType.INT16), 4) == -3


# ---------------------------------------------------------------------- CommandTracker


def test_tracker_accepts_first_ack() -> None:
    t = CommandTracker()
    req = t.submit(400, [1, 0], 1, 1, now=0.0)
    assert req.confirmation == 0 and req.params == (1, 0, 0, 0, 0, 0, 0) and req.attempt == 1
    assert t.poll(0.5).resend == []
    out = t.on_ack(400, 0, 1, 1, now=0.7)
    assert out is not None and out.accepted and out.done and out.attempts == 1
    assert out.elapsed_s == pytest.approx(0.7)
    assert len(t) == 0


def test_tracker_retries_with_incrementing_confirmation_then_times_out() -> None:
    t = CommandTracker(timeout_s=1.0, retries=3)
    t.submit(176, do_set_mode_params(PX4Mode.OFFBOARD), 1, 1, now=10.0)
    confirmations = []
    now = 10.0
    finished = []
    for _ in range(10):
        now += 1.0
        p = t.poll(now)
        confirmations += [r.confirmation for r in p.resend]
        finished += p.finished
    assert confirmations == [1, 2, 3]
    assert len(finished) == 1 and finished[0].timed_out and finished[0].attempts == 4
    assert "timed out after 4 attempt(s)" in finished[0].describe()
    assert t.next_deadline() is None


def test_tracker_ack_after_a_retry_reports_the_attempts() -> None:
    t = CommandTracker(timeout_s=1.0, retries=5)
    t.submit(400, [1], 1, 1, now=0.0)
    assert t.poll(0.99).resend == []           # not before the timeout
    (r,) = t.poll(1.0).resend
    assert r.confirmation == 1 and r.attempt == 2
    out = t.on_ack(400, MavResult.TEMPORARILY_REJECTED, 1, 1, now=1.2)
    assert out is not None and out.result == 1 and not out.accepted and out.attempts == 2


def test_tracker_matching_rules() -> None:
    t = CommandTracker(own_system=255, own_component=190)
    t.submit(400, [1], 1, 1, now=0.0)
    assert t.on_ack(176, 0, 1, 1, now=0.1) is None          # other command
    assert t.on_ack(400, 0, 2, 1, now=0.1) is None          # other vehicle
    assert t.on_ack(400, 0, 1, 1, now=0.1, target_system=7) is None  # addressed elsewhere
    assert t.unmatched_acks == 3
    assert t.on_ack(400, 0, 1, 1, now=0.1, target_system=255, target_component=190) is not None
    t.submit(512, [33], 1, 0, now=1.0)                       # broadcast component
    assert t.on_ack(512, 0, 1, 1, now=1.1) is not None
    with pytest.raises(ValueError, match="already in flight"):
        t.submit(400, [1], 1, 1, now=2.0)
        t.submit(400, [1], 1, 1, now=2.0)


def test_tracker_in_progress_extends_without_resending() -> None:
    t = CommandTracker(timeout_s=1.0, retries=3, in_progress_timeout_s=3.0)
    t.submit(246, [1], 1, 1, now=0.0)
    prog = t.on_ack(246, MavResult.IN_PROGRESS, 1, 1, now=0.5, progress=40)
    assert prog is not None and not prog.done and prog.progress == 40
    assert t.poll(2.0).resend == []                           # deadline moved to 3.5
    done = t.on_ack(246, MavResult.ACCEPTED, 1, 1, now=3.0)
    assert done is not None and done.done and done.accepted
    t.submit(246, [1], 1, 1, now=10.0)
    t.on_ack(246, MavResult.IN_PROGRESS, 1, 1, now=10.1, progress=1)
    p = t.poll(13.2)
    assert p.resend == [] and len(p.finished) == 1 and p.finished[0].timed_out


def test_tracker_requests_feed_pymavlink_encoders() -> None:
    from ibsmc_offboard.mavlink.codec import MavCodec

    gcs, vehicle = MavCodec(255, 190), MavCodec(1, 1)
    t = CommandTracker()
    first = t.submit(MavCmd.DO_SET_MODE, do_set_mode_params(PX4Mode.OFFBOARD), 1, 1, now=0)
    (retry,) = t.poll(1.0).resend
    frames = b"".join(gcs.encode(gcs.mav.command_long_encode(
        r.target_system, r.target_component, r.command, r.confirmation, *r.params))
        for r in (first, retry))
    msgs = vehicle.decode(frames)
    assert [(m.command, m.confirmation, m.param2) for m in msgs] == [(176, 0, 6), (176, 1, 6)]
