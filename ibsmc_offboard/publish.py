"""What ``ibsmc-fly`` tells the ground station: phase, tracking error, position setpoint.

The flight client sends these messages to the vehicle on its offboard link; PX4 (and the
mock) forward them to the GCS link (``-f`` forwarding, PX4 px4-rc.mavlink), where ``ibsmc-gcs``
decodes them (:func:`ibsmc_offboard.gcs.state.apply_status`). Pure: the caller encodes and
sends the messages, at about 5 Hz.

The encoding (names are at most 10 characters, MAVLink's ``char[10]``):

=================  ===========  =====================================================
message            name         fields
=================  ===========  =====================================================
NAMED_VALUE_FLOAT  ``ib_phase``  ``value`` = phase code (table below), ``time_boot_ms``
NAMED_VALUE_FLOAT  ``ib_err3d``  ``value`` = \\|p_d - p\\|, m
DEBUG_VECT         ``ib_err``    ``x, y, z`` = p_d - p, north / east / down, m
DEBUG_VECT         ``ib_sp``     ``x, y, z`` = desired position p_d, north / east / down, m
=================  ===========  =====================================================

``time_boot_ms`` (NAMED_VALUE_FLOAT) and ``time_usec = 1000 * time_boot_ms``
(DEBUG_VECT) carry the *vehicle's* time of the state the error was computed from, the
same clock as the flight log's ``time_boot_ms``, so a ground-station record can be matched
row by row against the flight log. The error is desired minus estimated (as in the
flight log). A non-finite error or setpoint is not sent (the phase still is).

Phase codes (the flight log's ``phase`` column):

====  =========
code  phase
====  =========
0     preflight
1     takeoff
2     track
3     hold
4     land
5     landed
6     failsafe
-1    anything else (never expected)
====  =========

Wire cost: at most 2 x 30 + 2 x 42 = 144 bytes per publication (MAVLink 2, unsigned;
MAVLink 2 trims trailing zero bytes, so usually about 130), at most 720 B/s at 5 Hz, about
an eighth of an RFD900 link at 57600 baud (docs/math.md §7).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import Any

NAME_PHASE = "ib_phase"
NAME_ERR3D = "ib_err3d"
NAME_ERR = "ib_err"
NAME_SP = "ib_sp"
STATUS_NAMES: frozenset[str] = frozenset({NAME_PHASE, NAME_ERR3D, NAME_ERR, NAME_SP})

PHASE_CODES: dict[str, int] = {
    "preflight": 0,
    "takeoff": 1,
    "track": 2,
    "hold": 3,
    "land": 4,
    "landed": 5,
    "failsafe": 6,
}
PHASE_UNKNOWN = -1
PHASE_NAMES: dict[int, str] = {code: name for name, code in PHASE_CODES.items()}

#: How often the flight client should publish (Hz); the GCS calls it silent after
#: :data:`STATUS_STALE_S` without a message.
PUBLISH_RATE_HZ = 5.0
STATUS_STALE_S = 2.0


def phase_code(phase: str) -> int:
    """The wire code of a flight-log phase name; :data:`PHASE_UNKNOWN` for others."""
    return PHASE_CODES.get(phase, PHASE_UNKNOWN)


def phase_name(code: float) -> str:
    """The phase name of a received code (a float on the wire); ``"?(code)"`` if unknown."""
    if not math.isfinite(code):
        return "?"
    key = int(round(code))
    return PHASE_NAMES.get(key, f"?({key})")


def _finite(values: Sequence[float]) -> bool:
    return len(values) == 3 and all(math.isfinite(float(v)) for v in values)


def status_messages(codec_mav: Any, time_boot_ms: int, phase: str,
                    err_ned: Sequence[float],
                    p_sp_ned: Sequence[float] | None = None) -> list[Any]:
    """The status messages for one publication, built with ``codec_mav`` (``MavCodec.mav``).

    ``time_boot_ms``: vehicle time of the state the error belongs to. ``err_ned``: desired
    minus estimated position, NED, m. ``p_sp_ned``: the desired position, NED, m (optional).
    Returns pymavlink messages to pass to ``MavCodec.encode``; see the module docstring.
    """
    t_ms = int(time_boot_ms) & 0xFFFFFFFF
    t_us = t_ms * 1000
    out: list[Any] = [
        codec_mav.named_value_float_encode(t_ms, NAME_PHASE.encode(), float(phase_code(phase))),
    ]
    if _finite(err_ned):
        en, ee, ed = (float(v) for v in err_ned)
        out.append(codec_mav.named_value_float_encode(
            t_ms, NAME_ERR3D.encode(), math.sqrt(en * en + ee * ee + ed * ed)))
        out.append(codec_mav.debug_vect_encode(NAME_ERR.encode(), t_us, en, ee, ed))
    if p_sp_ned is not None and _finite(p_sp_ned):
        sn, se, sd = (float(v) for v in p_sp_ned)
        out.append(codec_mav.debug_vect_encode(NAME_SP.encode(), t_us, sn, se, sd))
    return out
