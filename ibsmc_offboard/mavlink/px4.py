"""PX4 specifics on the wire (v1.14-v1.16): custom modes, flags, command ids, params.

Pure values and pure logic; every number names its source in PX4 (file, function) or
MAVLink's ``common.xml`` (section numbers below). The command protocol's bookkeeping
(COMMAND_LONG/INT -> COMMAND_ACK with retries) is :mod:`.command_tracker`.
"""

from __future__ import annotations

import enum
import math
import struct

from pymavlink.dialects.v20 import common as mavlink2

# ------------------------------------------------------------------ custom modes (2.1)


class PX4MainMode(enum.IntEnum):
    """``px4_custom_mode.main_mode`` (src/modules/commander/px4_custom_mode.h)."""

    MANUAL = 1
    ALTCTL = 2
    POSCTL = 3
    AUTO = 4
    ACRO = 5
    OFFBOARD = 6
    STABILIZED = 7
    RATTITUDE_LEGACY = 8
    SIMPLE = 9
    TERMINATION = 10


class PX4AutoSubMode(enum.IntEnum):
    READY = 1
    TAKEOFF = 2
    LOITER = 3
    MISSION = 4
    RTL = 5
    LAND = 6
    FOLLOW_TARGET = 8
    PRECLAND = 9
    VTOL_TAKEOFF = 10


class PX4PosctlSubMode(enum.IntEnum):
    POSCTL = 0
    ORBIT = 1
    SLOW = 2  # after v1.14


def make_custom_mode(main: int, sub: int = 0) -> int:
    """``custom_mode = (main << 16) | (sub << 24)`` (little-endian {u16 reserved, u8, u8})."""
    if not (0 <= main <= 255 and 0 <= sub <= 255):
        raise ValueError(f"main {main} / sub {sub} mode outside 0..255")
    return (main << 16) | (sub << 24)


class PX4Mode(enum.IntEnum):
    """A PX4 flight mode; the value is the HEARTBEAT ``custom_mode`` (PX4 px4_custom_mode.h,
    streams/HEARTBEAT.hpp)."""

    MANUAL = make_custom_mode(PX4MainMode.MANUAL)                                  # 65536
    ALTCTL = make_custom_mode(PX4MainMode.ALTCTL)                                  # 131072
    POSCTL = make_custom_mode(PX4MainMode.POSCTL)                                  # 196608
    POSCTL_ORBIT = make_custom_mode(PX4MainMode.POSCTL, PX4PosctlSubMode.ORBIT)
    POSCTL_SLOW = make_custom_mode(PX4MainMode.POSCTL, PX4PosctlSubMode.SLOW)
    AUTO_READY = make_custom_mode(PX4MainMode.AUTO, PX4AutoSubMode.READY)
    AUTO_TAKEOFF = make_custom_mode(PX4MainMode.AUTO, PX4AutoSubMode.TAKEOFF)      # 33816576
    AUTO_LOITER = make_custom_mode(PX4MainMode.AUTO, PX4AutoSubMode.LOITER)        # 50593792
    AUTO_MISSION = make_custom_mode(PX4MainMode.AUTO, PX4AutoSubMode.MISSION)      # 67371008
    AUTO_RTL = make_custom_mode(PX4MainMode.AUTO, PX4AutoSubMode.RTL)              # 84148224
    AUTO_LAND = make_custom_mode(PX4MainMode.AUTO, PX4AutoSubMode.LAND)            # 100925440
    AUTO_FOLLOW_TARGET = make_custom_mode(PX4MainMode.AUTO, PX4AutoSubMode.FOLLOW_TARGET)
    AUTO_PRECLAND = make_custom_mode(PX4MainMode.AUTO, PX4AutoSubMode.PRECLAND)    # 151257088
    AUTO_VTOL_TAKEOFF = make_custom_mode(PX4MainMode.AUTO, PX4AutoSubMode.VTOL_TAKEOFF)
    ACRO = make_custom_mode(PX4MainMode.ACRO)                                      # 327680
    OFFBOARD = make_custom_mode(PX4MainMode.OFFBOARD)                              # 393216
    STABILIZED = make_custom_mode(PX4MainMode.STABILIZED)                          # 458752
    RATTITUDE_LEGACY = make_custom_mode(PX4MainMode.RATTITUDE_LEGACY)
    TERMINATION = make_custom_mode(PX4MainMode.TERMINATION)                        # 655360

    @property
    def main(self) -> int:
        return (int(self) >> 16) & 0xFF

    @property
    def sub(self) -> int:
        return (int(self) >> 24) & 0xFF

    @property
    def custom_mode(self) -> int:
        return int(self)

    @property
    def px4_name(self) -> str:
        """The name QGroundControl / the PX4 shell use, e.g. ``AUTO.LOITER``."""
        return _NAMES[self]


_NAMES: dict[PX4Mode, str] = {m: m.name.replace("AUTO_", "AUTO.").replace("POSCTL_", "POSCTL.")
                              for m in PX4Mode}

#: Friendly names accepted by :func:`mode_from_name` besides the enum and PX4 names.
_ALIASES: dict[str, PX4Mode] = {
    "HOLD": PX4Mode.AUTO_LOITER, "LOITER": PX4Mode.AUTO_LOITER, "POSITION": PX4Mode.POSCTL,
    "ALTITUDE": PX4Mode.ALTCTL, "LAND": PX4Mode.AUTO_LAND, "RTL": PX4Mode.AUTO_RTL,
    "RETURN": PX4Mode.AUTO_RTL, "TAKEOFF": PX4Mode.AUTO_TAKEOFF, "MISSION": PX4Mode.AUTO_MISSION,
    "STABILIZE": PX4Mode.STABILIZED, "STAB": PX4Mode.STABILIZED,
}


def decode_custom_mode(custom_mode: int) -> PX4Mode | None:
    """The mode a HEARTBEAT's ``custom_mode`` names, or None if PX4 has no such mode.

    The reserved low 16 bits are ignored. AUTO with sub 0 is not a mode PX4 reports
    (DO_SET_MODE maps it to MISSION), so it decodes to None.
    """
    value = int(custom_mode) & 0xFFFF0000
    try:
        return PX4Mode(value)
    except ValueError:
        return None


def mode_name(mode: PX4Mode | int) -> str:
    """``"OFFBOARD"``, ``"AUTO.LOITER"``; ``"UNKNOWN(main=4,sub=0)"`` for anything else."""
    decoded = mode if isinstance(mode, PX4Mode) else decode_custom_mode(int(mode))
    if decoded is not None:
        return decoded.px4_name
    value = int(mode)
    return f"UNKNOWN(main={(value >> 16) & 0xFF},sub={(value >> 24) & 0xFF})"


def mode_from_name(name: str) -> PX4Mode:
    """Parse ``offboard``, ``AUTO.LOITER``, ``auto_loiter``, ``hold``...; ValueError if not."""
    key = name.strip().upper().replace("-", "_").replace(" ", "_")
    if key in _ALIASES:
        return _ALIASES[key]
    key = key.replace(".", "_")
    try:
        return PX4Mode[key]
    except KeyError:
        known = ", ".join(m.px4_name for m in PX4Mode)
        raise ValueError(f"unknown PX4 mode {name!r} (known: {known})") from None


# --------------------------------------------------------------------- base_mode (2.1)


class MavModeFlag(enum.IntFlag):
    """MAV_MODE_FLAG (common.xml)."""

    CUSTOM_MODE_ENABLED = 1
    TEST_ENABLED = 2
    AUTO_ENABLED = 4
    GUIDED_ENABLED = 8
    STABILIZE_ENABLED = 16
    HIL_ENABLED = 32
    MANUAL_INPUT_ENABLED = 64
    SAFETY_ARMED = 128


_BM_MANUAL_STAB = (MavModeFlag.CUSTOM_MODE_ENABLED | MavModeFlag.MANUAL_INPUT_ENABLED
                   | MavModeFlag.STABILIZE_ENABLED)                                # 81
_BM_AUTO = (MavModeFlag.CUSTOM_MODE_ENABLED | MavModeFlag.AUTO_ENABLED
            | MavModeFlag.GUIDED_ENABLED | MavModeFlag.STABILIZE_ENABLED)         # 29
_BM_OFFBOARD = MavModeFlag.CUSTOM_MODE_ENABLED | MavModeFlag.STABILIZE_ENABLED     # 17


def reported_base_mode(mode: PX4Mode, armed: bool, *, offboard_body_rate: bool = False,
                       hil: bool = False) -> int:
    """HEARTBEAT ``base_mode`` PX4 sends for a multicopter in ``mode`` (PX4 streams/HEARTBEAT.hpp).

    From HEARTBEAT.hpp: CUSTOM_MODE always; +MANUAL_INPUT when manual control is on;
    +STABILIZE when attitude control is on; AUTO modes AUTO|GUIDED|STABILIZE; +128 armed.
    POSCTL/MANUAL/STAB/ALTCTL 81, AUTO.* 29, OFFBOARD 17 (1 in the body-rate sub-mode).
    ACRO (rates only, manual) gives 65 and TERMINATION 1: derived from control_mode.cpp,
    not among PX4's multicopter modes.
    """
    if mode.main == PX4MainMode.AUTO:
        flags = _BM_AUTO
    elif mode == PX4Mode.OFFBOARD:
        flags = MavModeFlag.CUSTOM_MODE_ENABLED if offboard_body_rate else _BM_OFFBOARD
    elif mode == PX4Mode.ACRO:
        flags = MavModeFlag.CUSTOM_MODE_ENABLED | MavModeFlag.MANUAL_INPUT_ENABLED
    elif mode == PX4Mode.TERMINATION:
        flags = MavModeFlag.CUSTOM_MODE_ENABLED
    else:
        flags = _BM_MANUAL_STAB
    if armed:
        flags |= MavModeFlag.SAFETY_ARMED
    if hil:
        flags |= MavModeFlag.HIL_ENABLED
    return int(flags)


def is_armed(base_mode: int) -> bool:
    return bool(int(base_mode) & MavModeFlag.SAFETY_ARMED)


def do_set_mode_params(mode: PX4Mode) -> tuple[float, float, float]:
    """MAV_CMD_DO_SET_MODE params 1-3: (1 = custom mode enabled, main, sub) (PX4
    Commander::handle_command, VEHICLE_CMD_DO_SET_MODE)."""
    return (float(MavModeFlag.CUSTOM_MODE_ENABLED), float(mode.main), float(mode.sub))


def mode_from_do_set_mode(param1: float, param2: float, param3: float) -> PX4Mode | None:
    """The mode a DO_SET_MODE asks for, as PX4's Commander reads it (for the mock).

    None if param1 lacks the custom-mode bit (PX4 would use its legacy mapping) or the
    main/sub pair is not a PX4 mode. AUTO with sub 0 means MISSION.
    """
    if not (math.isfinite(param1) and math.isfinite(param2) and math.isfinite(param3)):
        return None
    if not int(param1) & MavModeFlag.CUSTOM_MODE_ENABLED:
        return None
    main, sub = int(param2), int(param3)
    if not (0 <= main <= 255 and 0 <= sub <= 255):
        return None
    if main == PX4MainMode.AUTO and sub == 0:
        return PX4Mode.AUTO_MISSION
    if main != PX4MainMode.AUTO and main != PX4MainMode.POSCTL:
        sub = 0  # PX4 ignores the sub mode outside AUTO and POSCTL
    return decode_custom_mode(make_custom_mode(main, sub))


# ---------------------------------------------------------------- identity and states


# The dialect's own values (MAV_AUTOPILOT, MAV_TYPE, MAV_COMPONENT of common.xml), one name each.
MAV_AUTOPILOT_GENERIC = mavlink2.MAV_AUTOPILOT_GENERIC                # 0
MAV_AUTOPILOT_INVALID = mavlink2.MAV_AUTOPILOT_INVALID                # 8
MAV_AUTOPILOT_PX4 = mavlink2.MAV_AUTOPILOT_PX4                        # 12
MAV_TYPE_GENERIC = mavlink2.MAV_TYPE_GENERIC                          # 0
MAV_TYPE_QUADROTOR = mavlink2.MAV_TYPE_QUADROTOR                      # 2
MAV_TYPE_GCS = mavlink2.MAV_TYPE_GCS                                  # 6
MAV_TYPE_ONBOARD_CONTROLLER = mavlink2.MAV_TYPE_ONBOARD_CONTROLLER    # 18
MAV_COMP_ID_AUTOPILOT1 = mavlink2.MAV_COMP_ID_AUTOPILOT1              # 1
MAV_COMP_ID_MISSIONPLANNER = mavlink2.MAV_COMP_ID_MISSIONPLANNER      # 190
MAV_COMP_ID_ONBOARD_COMPUTER = mavlink2.MAV_COMP_ID_ONBOARD_COMPUTER  # 191

# Ground-station system ids: two conventions, each used where its client's is meant.
#: QGroundControl's default system id (QGC's MAVLink protocol settings), taken by
#: ``ibsmc-fly --identity gcs`` and the PX4-mission uploader.
QGC_SYSTEM_ID = 255
#: MAVSDK's ground-station identity (``MavsdkImpl::DEFAULT_SYSTEM_ID_GCS`` = 245 with
#: ``MAV_COMP_ID_MISSIONPLANNER``, MAVSDK ``src/mavsdk/core/mavsdk_impl.h``), taken by
#: ``ibsmc-gcs`` (a MAVSDK client) and the key tool.
MAVSDK_GCS_SYSTEM_ID = 245


class MavState(enum.IntEnum):
    """HEARTBEAT ``system_status`` (MAV_STATE)."""

    UNINIT = 0
    BOOT = 1
    CALIBRATING = 2
    STANDBY = 3
    ACTIVE = 4
    CRITICAL = 5
    EMERGENCY = 6
    POWEROFF = 7
    FLIGHT_TERMINATION = 8


class MavLandedState(enum.IntEnum):
    """EXTENDED_SYS_STATE ``landed_state`` (MAV_LANDED_STATE)."""

    UNDEFINED = 0
    ON_GROUND = 1
    IN_AIR = 2
    TAKEOFF = 3
    LANDING = 4


class MavFrame(enum.IntEnum):
    GLOBAL = 0
    LOCAL_NED = 1
    MISSION = 2
    GLOBAL_RELATIVE_ALT = 3
    GLOBAL_INT = 5
    GLOBAL_RELATIVE_ALT_INT = 6
    BODY_NED = 8
    GLOBAL_TERRAIN_ALT_INT = 11
    BODY_FRD = 12
    LOCAL_FRD = 20


MAV_SYS_STATUS_PREARM_CHECK = 268435456  # SYS_STATUS health bit (MAV_SYS_STATUS_SENSOR, common.xml)


# ------------------------------------------------------------------------- commands


class MavCmd(enum.IntEnum):
    """MAV_CMD ids the project sends or the mock handles (common.xml)."""

    NAV_WAYPOINT = 16
    NAV_LOITER_UNLIM = 17
    NAV_RETURN_TO_LAUNCH = 20
    NAV_LAND = 21
    NAV_TAKEOFF = 22
    DO_SET_MODE = 176
    DO_CHANGE_SPEED = 178
    DO_SET_HOME = 179
    DO_FLIGHTTERMINATION = 185
    DO_REPOSITION = 192
    PREFLIGHT_REBOOT_SHUTDOWN = 246
    MISSION_START = 300
    COMPONENT_ARM_DISARM = 400
    INJECT_FAILURE = 420
    GET_HOME_POSITION = 410
    SET_MESSAGE_INTERVAL = 511
    REQUEST_MESSAGE = 512
    REQUEST_PROTOCOL_VERSION = 519
    REQUEST_AUTOPILOT_CAPABILITIES = 520


#: MAV_CMD_COMPONENT_ARM_DISARM param2 that asks for a forced arm/disarm. Over MAVLink PX4
#: still runs its preflight checks when arming; it only skips "not landed" when disarming.
ARM_FORCE_MAGIC = 21196


class MavResult(enum.IntEnum):
    """COMMAND_ACK ``result`` (MAV_RESULT; equal to PX4's uORB values, VehicleCommandAck.msg)."""

    ACCEPTED = 0
    TEMPORARILY_REJECTED = 1
    DENIED = 2
    UNSUPPORTED = 3
    FAILED = 4
    IN_PROGRESS = 5
    CANCELLED = 6
    COMMAND_LONG_ONLY = 7
    COMMAND_INT_ONLY = 8
    COMMAND_UNSUPPORTED_MAV_FRAME = 9


def result_name(result: int) -> str:
    try:
        return MavResult(result).name
    except ValueError:
        return f"UNKNOWN({result})"


def command_name(command: int) -> str:
    try:
        return "MAV_CMD_" + MavCmd(command).name
    except ValueError:
        return f"MAV_CMD({command})"


# ----------------------------------------------------------------------- type masks (3.1)


class AttitudeTargetMask(enum.IntFlag):
    """SET_ATTITUDE_TARGET ``type_mask`` (ATTITUDE_TARGET_TYPEMASK)."""

    BODY_ROLL_RATE_IGNORE = 1
    BODY_PITCH_RATE_IGNORE = 2
    BODY_YAW_RATE_IGNORE = 4
    THRUST_BODY_SET = 32
    # never set it: PX4 then flies with zero thrust (mavlink_receiver.cpp
    # handle_message_set_attitude_target)
    THROTTLE_IGNORE = 64
    ATTITUDE_IGNORE = 128


#: Attitude + collective thrust, all body rates ignored: 7 (PX4 mavlink_receiver.cpp
#: handle_message_set_attitude_target).
ATTITUDE_THRUST_MASK = int(AttitudeTargetMask.BODY_ROLL_RATE_IGNORE
                           | AttitudeTargetMask.BODY_PITCH_RATE_IGNORE
                           | AttitudeTargetMask.BODY_YAW_RATE_IGNORE)
#: Attitude + thrust, keeping the yaw-rate feed-forward: 3.
ATTITUDE_YAWRATE_THRUST_MASK = int(AttitudeTargetMask.BODY_ROLL_RATE_IGNORE
                                   | AttitudeTargetMask.BODY_PITCH_RATE_IGNORE)
#: Body rates + thrust, attitude ignored: 128.
RATES_THRUST_MASK = int(AttitudeTargetMask.ATTITUDE_IGNORE)


class PositionTargetMask(enum.IntFlag):
    """SET_POSITION_TARGET_* ``type_mask`` (POSITION_TARGET_TYPEMASK)."""

    X_IGNORE = 1
    Y_IGNORE = 2
    Z_IGNORE = 4
    VX_IGNORE = 8
    VY_IGNORE = 16
    VZ_IGNORE = 32
    AX_IGNORE = 64
    AY_IGNORE = 128
    AZ_IGNORE = 256
    FORCE_SET = 512
    YAW_IGNORE = 1024
    YAW_RATE_IGNORE = 2048


_P = PositionTargetMask
_POS_IGNORE = _P.X_IGNORE | _P.Y_IGNORE | _P.Z_IGNORE
_VEL_IGNORE = _P.VX_IGNORE | _P.VY_IGNORE | _P.VZ_IGNORE
_ACC_IGNORE = _P.AX_IGNORE | _P.AY_IGNORE | _P.AZ_IGNORE
#: Position + yaw: 2552.  Position + velocity + yaw: 2496.  Pos + vel + acc + yaw: 2048.
POSITION_YAW_MASK = int(_VEL_IGNORE | _ACC_IGNORE | _P.YAW_RATE_IGNORE)
POSITION_VELOCITY_YAW_MASK = int(_ACC_IGNORE | _P.YAW_RATE_IGNORE)
POSITION_VELOCITY_ACCEL_YAW_MASK = int(_P.YAW_RATE_IGNORE)
#: Velocity + yaw: 2503.  Velocity + yaw rate: 1479.  Acceleration + yaw: 2111.
VELOCITY_YAW_MASK = int(_POS_IGNORE | _ACC_IGNORE | _P.YAW_RATE_IGNORE)
VELOCITY_YAWRATE_MASK = int(_POS_IGNORE | _ACC_IGNORE | _P.YAW_IGNORE)
ACCEL_YAW_MASK = int(_POS_IGNORE | _VEL_IGNORE | _P.YAW_RATE_IGNORE)


# ----------------------------------------------------------------------------- params


class MavParamType(enum.IntEnum):
    """MAV_PARAM_TYPE; PX4 uses INT32 and REAL32 only."""

    UINT8 = 1
    INT8 = 2
    UINT16 = 3
    INT16 = 4
    UINT32 = 5
    INT32 = 6
    UINT64 = 7
    INT64 = 8
    REAL32 = 9
    REAL64 = 10


MAV_PARAM_TYPE_INT32 = int(MavParamType.INT32)
MAV_PARAM_TYPE_REAL32 = int(MavParamType.REAL32)

#: Byte-wise encoding (PX4's): the integer sits in the low bytes of the 4-byte float field.
_BYTEWISE_FORMAT: dict[int, str] = {
    MavParamType.UINT8: "<B", MavParamType.INT8: "<b", MavParamType.UINT16: "<H",
    MavParamType.INT16: "<h", MavParamType.UINT32: "<I", MavParamType.INT32: "<i",
}


def _is_signalling_nan_bits(bits: int) -> bool:
    # float32 exponent all ones, quiet bit 22 clear, mantissa nonzero. Python floats are
    # doubles; x86 quiets a signalling NaN on conversion, so these bit patterns cannot
    # survive a trip through a Python float (and so through pymavlink's float field).
    return (bits & 0x7F800000) == 0x7F800000 and not bits & 0x00400000 and bool(bits & 0x007FFFFF)


def param_value_to_float(wire_value: float, param_type: int) -> float:
    """The parameter's value from PARAM_VALUE.param_value (PX4's byte-wise encoding).

    REAL32: the float itself. INT32 (6) and the other integer types: the float's bits are
    the integer's (e.g. 1 arrives as 1.4e-45), returned as a float holding the integer.
    """
    return float(param_value_to_int(wire_value, param_type)) \
        if int(param_type) in _BYTEWISE_FORMAT else float(wire_value)


def param_value_to_int(wire_value: float, param_type: int) -> int:
    """Like :func:`param_value_to_float` but an int, for the integer parameter types."""
    fmt = _BYTEWISE_FORMAT.get(int(param_type))
    if fmt is None:
        raise ValueError(f"param type {param_type} is not an integer type")
    raw = struct.pack("<f", wire_value)
    size = struct.calcsize(fmt)
    return int(struct.unpack(fmt, raw[:size])[0])


def param_value_from_bytes(raw4: bytes, param_type: int) -> float:
    """Exact decode from the 4 payload bytes of ``param_value`` (no float round trip)."""
    raw4 = bytes(raw4[:4]).ljust(4, b"\0")
    fmt = _BYTEWISE_FORMAT.get(int(param_type))
    if fmt is None:
        return float(struct.unpack("<f", raw4)[0])
    return float(struct.unpack(fmt, raw4[:struct.calcsize(fmt)])[0])


def float_to_param_value(value: float, param_type: int) -> float:
    """The float to put in PARAM_SET.param_value for ``value`` of ``param_type``.

    INT32 (and the other integer types) are packed byte-wise. ValueError if the value is
    not an integer of the type's range, or (INT32/UINT32 only) if its bits are a float32
    signalling NaN, which no Python float can carry (ints in -8388607..-4194305 and
    2139095041..2143289343); REAL32 values must be finite-or-NaN floats.
    """
    ptype = int(param_type)
    fmt = _BYTEWISE_FORMAT.get(ptype)
    if fmt is None:
        if ptype in (MavParamType.UINT64, MavParamType.INT64, MavParamType.REAL64):
            raise ValueError(f"param type {ptype} does not fit the 4-byte param_value field")
        return float(struct.unpack("<f", struct.pack("<f", float(value)))[0])
    if isinstance(value, float):
        if not value.is_integer():
            raise ValueError(f"param value {value!r} is not an integer (type {ptype})")
        value = int(value)
    try:
        raw = struct.pack(fmt, int(value)).ljust(4, b"\0")
    except struct.error:
        raise ValueError(f"param value {value} is out of range for type {ptype}") from None
    bits = struct.unpack("<I", raw)[0]
    if _is_signalling_nan_bits(bits):
        raise ValueError(f"int param value {value} maps to a float32 signalling NaN and "
                         "cannot be sent exactly through a Python float")
    return float(struct.unpack("<f", raw)[0])


def param_id_str(param_id: bytes | str) -> str:
    """PARAM_VALUE.param_id (16 chars, NUL-padded unless 16 long) as a str."""
    if isinstance(param_id, bytes):
        param_id = param_id.split(b"\0", 1)[0].decode("ascii", "replace")
    return param_id.split("\0", 1)[0]
