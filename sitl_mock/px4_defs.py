"""PX4's numbers and rules on the wire, as the mock autopilot knows them.

The mock's own table, written from PX4's sources, not imported from the client: a wrong
mode number, base_mode rule or parameter encoding in the client must show up as a
disagreement in an end-to-end test, not be reproduced by the mock (issue 25;
docs/architecture.md). MAVLink's own enums come from the dialect (pymavlink's
``common.xml``), which both sides read.

Sources (PX4-Autopilot v1.14-v1.16):

* ``src/modules/commander/px4_custom_mode.h``: ``PX4_CUSTOM_MAIN_MODE``,
  ``PX4_CUSTOM_SUB_MODE_AUTO``, ``PX4_CUSTOM_SUB_MODE_POSCTL`` and ``union px4_custom_mode``
  (``{uint16 reserved; uint8 main_mode; uint8 sub_mode}`` over a ``uint32``);
* ``src/modules/mavlink/streams/HEARTBEAT.hpp``: the ``base_mode`` flags;
* ``src/modules/commander/Commander.cpp`` ``Commander::handle_command``,
  ``VEHICLE_CMD_DO_SET_MODE``: how a requested mode is read;
* ``src/modules/mavlink/mavlink_parameters.cpp``: parameters encoded byte-wise (the int32
  in the bytes of the float field, ``MAV_PROTOCOL_CAPABILITY_PARAM_ENCODE_BYTEWISE``).
"""

from __future__ import annotations

import enum
import math
import struct

from pymavlink.dialects.v20 import common as mav

# ------------------------------------------------------------------ px4_custom_mode.h

#: enum PX4_CUSTOM_MAIN_MODE
MAIN_MANUAL = 1
MAIN_ALTCTL = 2
MAIN_POSCTL = 3
MAIN_AUTO = 4
MAIN_ACRO = 5
MAIN_OFFBOARD = 6
MAIN_STABILIZED = 7
MAIN_RATTITUDE_LEGACY = 8
MAIN_SIMPLE = 9                 # reserved, no multicopter mode
MAIN_TERMINATION = 10
#: enum PX4_CUSTOM_SUB_MODE_AUTO
AUTO_READY = 1
AUTO_TAKEOFF = 2
AUTO_LOITER = 3
AUTO_MISSION = 4
AUTO_RTL = 5
AUTO_LAND = 6
AUTO_FOLLOW_TARGET = 8          # 7 is RESERVED_DO_NOT_USE
AUTO_PRECLAND = 9
AUTO_VTOL_TAKEOFF = 10
#: enum PX4_CUSTOM_SUB_MODE_POSCTL
POSCTL_POSCTL = 0
POSCTL_ORBIT = 1
POSCTL_SLOW = 2


def custom_mode(main: int, sub: int = 0) -> int:
    """``px4_custom_mode.data`` for a main/sub pair: little-endian, the reserved uint16 in
    the low bytes, then ``main_mode`` (byte 2) and ``sub_mode`` (byte 3)."""
    return int(struct.unpack("<I", struct.pack("<HBB", 0, main, sub))[0])


class PX4Mode(enum.IntEnum):
    """A PX4 mode by the HEARTBEAT ``custom_mode`` it is reported with."""

    MANUAL = custom_mode(MAIN_MANUAL)
    ALTCTL = custom_mode(MAIN_ALTCTL)
    POSCTL = custom_mode(MAIN_POSCTL, POSCTL_POSCTL)
    POSCTL_ORBIT = custom_mode(MAIN_POSCTL, POSCTL_ORBIT)
    POSCTL_SLOW = custom_mode(MAIN_POSCTL, POSCTL_SLOW)
    AUTO_READY = custom_mode(MAIN_AUTO, AUTO_READY)
    AUTO_TAKEOFF = custom_mode(MAIN_AUTO, AUTO_TAKEOFF)
    AUTO_LOITER = custom_mode(MAIN_AUTO, AUTO_LOITER)
    AUTO_MISSION = custom_mode(MAIN_AUTO, AUTO_MISSION)
    AUTO_RTL = custom_mode(MAIN_AUTO, AUTO_RTL)
    AUTO_LAND = custom_mode(MAIN_AUTO, AUTO_LAND)
    AUTO_FOLLOW_TARGET = custom_mode(MAIN_AUTO, AUTO_FOLLOW_TARGET)
    AUTO_PRECLAND = custom_mode(MAIN_AUTO, AUTO_PRECLAND)
    AUTO_VTOL_TAKEOFF = custom_mode(MAIN_AUTO, AUTO_VTOL_TAKEOFF)
    ACRO = custom_mode(MAIN_ACRO)
    OFFBOARD = custom_mode(MAIN_OFFBOARD)
    STABILIZED = custom_mode(MAIN_STABILIZED)
    RATTITUDE_LEGACY = custom_mode(MAIN_RATTITUDE_LEGACY)
    TERMINATION = custom_mode(MAIN_TERMINATION)

    @property
    def main(self) -> int:
        return struct.pack("<I", int(self))[2]

    @property
    def sub(self) -> int:
        return struct.pack("<I", int(self))[3]

    @property
    def custom_mode(self) -> int:
        return int(self)

    @property
    def px4_name(self) -> str:
        """The name PX4's shell and QGroundControl show, e.g. ``AUTO.LOITER``."""
        for prefix in ("AUTO", "POSCTL"):
            if self.name.startswith(prefix + "_"):
                return prefix + "." + self.name[len(prefix) + 1:]
        return self.name


def decode_custom_mode(value: int) -> PX4Mode | None:
    """The mode of a ``custom_mode`` (reserved bytes ignored), None if PX4 has none."""
    b = struct.pack("<I", int(value) & 0xFFFFFFFF)
    try:
        return PX4Mode(custom_mode(b[2], b[3]))
    except ValueError:
        return None


#: the names the mock's fault scripts accept besides the enum and PX4 names
_ALIASES = {"HOLD": PX4Mode.AUTO_LOITER, "LOITER": PX4Mode.AUTO_LOITER,
            "POSITION": PX4Mode.POSCTL, "ALTITUDE": PX4Mode.ALTCTL, "LAND": PX4Mode.AUTO_LAND,
            "RTL": PX4Mode.AUTO_RTL, "RETURN": PX4Mode.AUTO_RTL,
            "TAKEOFF": PX4Mode.AUTO_TAKEOFF, "MISSION": PX4Mode.AUTO_MISSION,
            "STABILIZE": PX4Mode.STABILIZED, "STAB": PX4Mode.STABILIZED}


def mode_from_name(name: str) -> PX4Mode:
    """``offboard``, ``AUTO.LOITER``, ``auto_loiter``, ``hold``...; ValueError if none."""
    key = name.strip().upper().replace("-", "_").replace(" ", "_")
    if key in _ALIASES:
        return _ALIASES[key]
    try:
        return PX4Mode[key.replace(".", "_")]
    except KeyError:
        known = ", ".join(m.px4_name for m in PX4Mode)
        raise ValueError(f"unknown PX4 mode {name!r} (known: {known})") from None


# ------------------------------------------------------------------ MAVLink enums (common.xml)

class MavModeFlag(enum.IntFlag):
    CUSTOM_MODE_ENABLED = mav.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED
    TEST_ENABLED = mav.MAV_MODE_FLAG_TEST_ENABLED
    AUTO_ENABLED = mav.MAV_MODE_FLAG_AUTO_ENABLED
    GUIDED_ENABLED = mav.MAV_MODE_FLAG_GUIDED_ENABLED
    STABILIZE_ENABLED = mav.MAV_MODE_FLAG_STABILIZE_ENABLED
    HIL_ENABLED = mav.MAV_MODE_FLAG_HIL_ENABLED
    MANUAL_INPUT_ENABLED = mav.MAV_MODE_FLAG_MANUAL_INPUT_ENABLED
    SAFETY_ARMED = mav.MAV_MODE_FLAG_SAFETY_ARMED


class MavResult(enum.IntEnum):
    ACCEPTED = mav.MAV_RESULT_ACCEPTED
    TEMPORARILY_REJECTED = mav.MAV_RESULT_TEMPORARILY_REJECTED
    DENIED = mav.MAV_RESULT_DENIED
    UNSUPPORTED = mav.MAV_RESULT_UNSUPPORTED
    FAILED = mav.MAV_RESULT_FAILED
    IN_PROGRESS = mav.MAV_RESULT_IN_PROGRESS


class MavCmd(enum.IntEnum):
    """The MAV_CMD ids the mock handles."""

    NAV_WAYPOINT = mav.MAV_CMD_NAV_WAYPOINT
    NAV_LOITER_UNLIM = mav.MAV_CMD_NAV_LOITER_UNLIM
    NAV_RETURN_TO_LAUNCH = mav.MAV_CMD_NAV_RETURN_TO_LAUNCH
    NAV_LAND = mav.MAV_CMD_NAV_LAND
    NAV_TAKEOFF = mav.MAV_CMD_NAV_TAKEOFF
    DO_SET_MODE = mav.MAV_CMD_DO_SET_MODE
    DO_CHANGE_SPEED = mav.MAV_CMD_DO_CHANGE_SPEED
    DO_SET_HOME = mav.MAV_CMD_DO_SET_HOME
    DO_FLIGHTTERMINATION = mav.MAV_CMD_DO_FLIGHTTERMINATION
    DO_REPOSITION = mav.MAV_CMD_DO_REPOSITION
    PREFLIGHT_REBOOT_SHUTDOWN = mav.MAV_CMD_PREFLIGHT_REBOOT_SHUTDOWN
    MISSION_START = mav.MAV_CMD_MISSION_START
    COMPONENT_ARM_DISARM = mav.MAV_CMD_COMPONENT_ARM_DISARM
    INJECT_FAILURE = mav.MAV_CMD_INJECT_FAILURE
    GET_HOME_POSITION = mav.MAV_CMD_GET_HOME_POSITION
    SET_MESSAGE_INTERVAL = mav.MAV_CMD_SET_MESSAGE_INTERVAL
    REQUEST_MESSAGE = mav.MAV_CMD_REQUEST_MESSAGE
    REQUEST_PROTOCOL_VERSION = mav.MAV_CMD_REQUEST_PROTOCOL_VERSION
    REQUEST_AUTOPILOT_CAPABILITIES = mav.MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES


class MavState(enum.IntEnum):
    UNINIT = mav.MAV_STATE_UNINIT
    STANDBY = mav.MAV_STATE_STANDBY
    ACTIVE = mav.MAV_STATE_ACTIVE
    CRITICAL = mav.MAV_STATE_CRITICAL
    FLIGHT_TERMINATION = mav.MAV_STATE_FLIGHT_TERMINATION


class MavLandedState(enum.IntEnum):
    UNDEFINED = mav.MAV_LANDED_STATE_UNDEFINED
    ON_GROUND = mav.MAV_LANDED_STATE_ON_GROUND
    IN_AIR = mav.MAV_LANDED_STATE_IN_AIR
    TAKEOFF = mav.MAV_LANDED_STATE_TAKEOFF
    LANDING = mav.MAV_LANDED_STATE_LANDING


MAV_AUTOPILOT_PX4 = mav.MAV_AUTOPILOT_PX4
MAV_TYPE_QUADROTOR = mav.MAV_TYPE_QUADROTOR
MAV_TYPE_GCS = mav.MAV_TYPE_GCS
MAV_TYPE_ONBOARD_CONTROLLER = mav.MAV_TYPE_ONBOARD_CONTROLLER
MAV_COMP_ID_MISSIONPLANNER = mav.MAV_COMP_ID_MISSIONPLANNER
MAV_PARAM_TYPE_INT32 = mav.MAV_PARAM_TYPE_INT32
MAV_PARAM_TYPE_REAL32 = mav.MAV_PARAM_TYPE_REAL32
#: Commander.cpp, VEHICLE_CMD_COMPONENT_ARM_DISARM: param2 21196 forces (arm or disarm)
ARM_FORCE_MAGIC = 21196


# ------------------------------------------------------------------ HEARTBEAT.hpp

def reported_base_mode(mode: PX4Mode, armed: bool, *, offboard_body_rate: bool = False
                       ) -> int:
    """HEARTBEAT ``base_mode`` of a multicopter in ``mode``: CUSTOM_MODE_ENABLED always;
    MANUAL_INPUT with ``flag_control_manual_enabled``; STABILIZE with attitude control;
    AUTO modes AUTO | GUIDED | STABILIZE; SAFETY_ARMED when armed. Offboard body-rate
    control has no attitude control (CUSTOM only). ACRO is manual without attitude
    control; TERMINATION has no control flag (from commander's control_mode.cpp)."""
    f = MavModeFlag
    flags = f.CUSTOM_MODE_ENABLED
    if mode.main == MAIN_AUTO:
        flags |= f.AUTO_ENABLED | f.GUIDED_ENABLED | f.STABILIZE_ENABLED
    elif mode == PX4Mode.OFFBOARD:
        if not offboard_body_rate:
            flags |= f.STABILIZE_ENABLED
    elif mode == PX4Mode.ACRO:
        flags |= f.MANUAL_INPUT_ENABLED
    elif mode != PX4Mode.TERMINATION:
        flags |= f.MANUAL_INPUT_ENABLED | f.STABILIZE_ENABLED
    if armed:
        flags |= f.SAFETY_ARMED
    return int(flags)


# ------------------------------------------------------------------ Commander.cpp

def mode_from_do_set_mode(param1: float, param2: float, param3: float) -> PX4Mode | None:
    """The mode DO_SET_MODE asks for (Commander::handle_command): param1 carries
    ``MAV_MODE_FLAG_CUSTOM_MODE_ENABLED``, param2 the main and param3 the sub mode. AUTO
    without a sub mode is MISSION; the sub mode counts only in AUTO and POSCTL. None for
    a non-custom request (PX4's legacy base_mode mapping, left to the caller) or a pair
    that is not a PX4 mode."""
    if not all(math.isfinite(x) for x in (param1, param2, param3)):
        return None
    if not int(param1) & MavModeFlag.CUSTOM_MODE_ENABLED:
        return None
    main, sub = int(param2), int(param3)
    if not (0 <= main <= 0xFF and 0 <= sub <= 0xFF):
        return None
    if main == MAIN_AUTO and sub == 0:
        return PX4Mode.AUTO_MISSION
    if main not in (MAIN_AUTO, MAIN_POSCTL):
        sub = 0
    return decode_custom_mode(custom_mode(main, sub))


# ------------------------------------------------------------------ mavlink_parameters.cpp

def param_to_wire(value: float, ptype: int) -> float:
    """PARAM_VALUE.param_value for a parameter: REAL32 as float32, INT32 byte-wise (the
    int32's bytes read as a float32, as PX4's ``MavlinkParametersManager::send_param``
    copies them)."""
    if ptype == MAV_PARAM_TYPE_INT32:
        return float(struct.unpack("<f", struct.pack("<i", int(value)))[0])
    return float(struct.unpack("<f", struct.pack("<f", float(value)))[0])


def param_from_wire(wire_value: float, ptype: int) -> float:
    """A PARAM_SET's value: the int32 in the float's bytes for INT32 (and the other
    byte-wise integer types, read in their width), else the float."""
    widths = {mav.MAV_PARAM_TYPE_UINT8: "<B", mav.MAV_PARAM_TYPE_INT8: "<b",
              mav.MAV_PARAM_TYPE_UINT16: "<H", mav.MAV_PARAM_TYPE_INT16: "<h",
              mav.MAV_PARAM_TYPE_UINT32: "<I", mav.MAV_PARAM_TYPE_INT32: "<i"}
    fmt = widths.get(int(ptype))
    if fmt is None:
        return float(wire_value)
    raw = struct.pack("<f", wire_value)
    return float(struct.unpack(fmt, raw[:struct.calcsize(fmt)])[0])


def param_id_str(param_id: bytes | str) -> str:
    """PARAM_SET/REQUEST_READ ``param_id`` (16 chars, NUL-padded unless 16 long)."""
    if isinstance(param_id, bytes):
        param_id = param_id.split(b"\0", 1)[0].decode("ascii", "replace")
    return param_id.split("\0", 1)[0]
