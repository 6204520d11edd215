"""The checks and type_mask rules of the offboard setpoints, as pure functions.

PX4 mavlink_receiver.cpp (``handle_message_set_attitude_target``,
``handle_message_set_position_target_local_ned``): a type_mask bit set means "ignore this
field" (NaN here). The mock rejects and counts setpoints that are non-finite or out of
range: |position| > 1e4 m, |velocity| > 100 m/s, |acceleration| > 100 m/s^2, |rate| >
50 rad/s (:mod:`sitl_mock.handlers` applies them).
"""

from __future__ import annotations

import math
import struct
from typing import Any

from .position_control import setpoint_valid

NAN = float("nan")
MAX_POS_M = 1e4
MAX_VEL_M_S = 100.0
MAX_ACC_M_S2 = 100.0
MAX_RATE_RAD_S = 50.0
_SET_ATT_BASE_LEN = 39      # SET_ATTITUDE_TARGET payload before the thrust_body extension

Vec = tuple[float, ...]


def all_finite(*xs: float) -> bool:
    return all(math.isfinite(x) for x in xs)


def no_inf(*xs: float) -> bool:
    return not any(x in (math.inf, -math.inf) for x in xs)


def thrust_body(msg: Any) -> tuple[float, float, float]:
    """SET_ATTITUDE_TARGET's thrust_body extension (zeros when absent)."""
    tb = getattr(msg, "thrust_body", None)
    if tb is not None:
        return (float(tb[0]), float(tb[1]), float(tb[2]))
    # this pymavlink's dialect predates the extension: read it from the raw payload
    buf = bytes(msg.get_msgbuf())
    if not buf or buf[0] != 0xFD:
        return (0.0, 0.0, 0.0)
    payload = buf[10:10 + buf[1]].ljust(_SET_ATT_BASE_LEN + 12, b"\0")
    x, y, z = struct.unpack_from("<3f", payload, _SET_ATT_BASE_LEN)
    return (x, y, z)


def trajectory_from_masks(mask: int, p: tuple[float, float, float],
                          vel: tuple[float, float, float],
                          acc: tuple[float, float, float]) -> tuple[Vec, Vec, Vec]:
    """Position, velocity and acceleration with the fields the mask ignores as NaN."""
    pp = tuple(NAN if mask & (1 << k) else p[k] for k in range(3))
    vv = tuple(NAN if mask & (8 << k) else vel[k] for k in range(3))
    aa = tuple(NAN if mask & (64 << k) else acc[k] for k in range(3))
    return pp, vv, aa


def check_trajectory(p: Vec, vel: Vec, acc: Vec, yaw: float, yaw_rate: float) -> str | None:
    """Why a trajectory setpoint is rejected, or None if it is used."""
    if not no_inf(*p, *vel, *acc, yaw, yaw_rate):
        return "infinite value"
    if any(abs(x) > MAX_POS_M for x in p if x == x):
        return f"position {p} beyond {MAX_POS_M:g} m"
    if any(abs(x) > MAX_VEL_M_S for x in vel if x == x):
        return f"velocity {vel}"
    if any(abs(x) > MAX_ACC_M_S2 for x in acc if x == x):
        return f"acceleration {acc}"
    if yaw == yaw and abs(yaw) > 4 * math.pi:
        return f"yaw {yaw}"
    if yaw_rate == yaw_rate and abs(yaw_rate) > MAX_RATE_RAD_S:
        return f"yaw rate {yaw_rate}"
    if all(x != x for x in (*p, *vel, *acc)):
        return "no position, velocity or acceleration set"
    if not setpoint_valid(p, vel, acc):
        return "an axis without setpoint, or x and y not in pairs"
    return None
