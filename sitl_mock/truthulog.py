"""The ground truth as a PX4 ULog (``ibsmc-sim --truth-ulog``), for PlotJuggler, Flight
Review and pyulog: PX4 SITL's ground-truth topics, written from the truth CSV when the
mock stops (a crash that leaves the CSV leaves what the ULog needs).

The format is written from its specification (PX4 docs, "ULog File Format",
docs.px4.io/main/en/dev_log/ulog_file_format): the 16-byte header (magic ``ULog`` 01 12
35, version 1, start time in us), then messages ``uint16 size, uint8 type, payload``:
the flag bits ``B`` first (no appended data), information ``I``, formats ``F``
(``name:type field;...``), then the data section: subscriptions ``A`` (multi id, msg id,
name), data ``D`` (msg id, then the fields packed little-endian, no padding, the first
``uint64_t timestamp``) and logged text ``L``.

Why the mock has its own writer and does not share the client's (``ibsmc-fly --ulog``):
the wire is shared because the two sides must agree with each other on every byte; a
ULog is not exchanged between them, each is read by third-party tools, so each side
answers to the format's specification on its own (pyulog reads both in the tests), and
the wire package stays the wire. The topics and their numbers are PX4's, the mock's
knowledge: ``vehicle_local_position_groundtruth`` (msg/VehicleLocalPosition.msg's
fields, a subset), ``vehicle_attitude_groundtruth`` (msg/VehicleAttitude.msg),
``vehicle_angular_velocity_groundtruth`` (msg/VehicleAngularVelocity.msg),
``vehicle_status`` (msg/VehicleStatus.msg: ``nav_state`` NAVIGATION_STATE_*,
``arming_state`` ARMING_STATE_*), and the mock's ``ibsmc_rotors`` (rotor speeds).
"""

from __future__ import annotations

import csv
import math
import struct
from collections.abc import Sequence
from pathlib import Path
from typing import Any, BinaryIO

MAGIC = b"ULog\x01\x12\x35"
_CODES = {"uint8_t": "B", "uint64_t": "Q", "float": "f", "double": "d", "bool": "?"}

#: PX4 msg/VehicleStatus.msg NAVIGATION_STATE_* by the mode's PX4 name
NAV_STATE = {"MANUAL": 0, "ALTCTL": 1, "POSCTL": 2, "AUTO.MISSION": 3, "AUTO.LOITER": 4,
             "AUTO.RTL": 5, "POSCTL.SLOW": 6, "ACRO": 10, "TERMINATION": 13, "OFFBOARD": 14,
             "STABILIZED": 15, "AUTO.TAKEOFF": 17, "AUTO.LAND": 18,
             "AUTO.FOLLOW_TARGET": 19, "AUTO.PRECLAND": 20, "POSCTL.ORBIT": 21,
             "AUTO.VTOL_TAKEOFF": 22}
#: msg/VehicleStatus.msg ARMING_STATE_STANDBY, ARMING_STATE_ARMED
ARMING_STATE_STANDBY, ARMING_STATE_ARMED = 1, 2
#: a logged text's level: '6' (INFO, as PX4's ulog writes syslog levels)
LOG_INFO = ord("6")

Field = tuple[str, str]

TOPICS: dict[str, list[Field]] = {
    "vehicle_local_position_groundtruth": [
        ("uint64_t", "timestamp"), ("uint64_t", "timestamp_sample"), ("bool", "xy_valid"),
        ("bool", "z_valid"), ("bool", "v_xy_valid"), ("bool", "v_z_valid"), ("float", "x"),
        ("float", "y"), ("float", "z"), ("float", "vx"), ("float", "vy"), ("float", "vz"),
        ("float", "heading"), ("bool", "xy_global"), ("bool", "z_global"),
        ("double", "ref_lat"), ("double", "ref_lon"), ("float", "ref_alt")],
    "vehicle_attitude_groundtruth": [("uint64_t", "timestamp"),
                                     ("uint64_t", "timestamp_sample"), ("float[4]", "q")],
    "vehicle_angular_velocity_groundtruth": [("uint64_t", "timestamp"),
                                             ("uint64_t", "timestamp_sample"),
                                             ("float[3]", "xyz")],
    "vehicle_status": [("uint64_t", "timestamp"), ("uint8_t", "nav_state"),
                       ("uint8_t", "arming_state"), ("bool", "failsafe")],
    "ibsmc_rotors": [("uint64_t", "timestamp"), ("float[4]", "rotor_rad_s")],
}


def _struct_of(fields: Sequence[Field]) -> struct.Struct:
    code = "<"
    for typ, _ in fields:
        base, _, rest = typ.partition("[")
        code += (rest[:-1] if rest else "") + _CODES[base]
    return struct.Struct(code)


class _Writer:
    def __init__(self, out: BinaryIO, start_us: int) -> None:
        self.out = out
        out.write(MAGIC + bytes([1]) + struct.pack("<Q", start_us))
        self._msg(b"B", bytes(16) + struct.pack("<3Q", 0, 0, 0))
        self.ids: dict[str, tuple[int, struct.Struct]] = {}

    def _msg(self, kind: bytes, payload: bytes) -> None:
        self.out.write(struct.pack("<H", len(payload)) + kind + payload)

    def info(self, key: str, text: str) -> None:
        data = text.encode("utf-8")[:60000]
        kk = f"char[{len(data)}] {key}".encode()
        self._msg(b"I", bytes([len(kk)]) + kk + data)

    def topics(self, topics: dict[str, list[Field]]) -> None:
        for name, fields in topics.items():
            self._msg(b"F", (name + ":" + "".join(f"{t} {n};" for t, n in fields)).encode())
            self.ids[name] = (len(self.ids), _struct_of(fields))
        for name, (msg_id, _) in self.ids.items():
            self._msg(b"A", struct.pack("<BH", 0, msg_id) + name.encode())

    def data(self, name: str, *values: Any) -> None:
        msg_id, st = self.ids[name]
        self._msg(b"D", struct.pack("<H", msg_id) + st.pack(*values))

    def text(self, t_us: int, message: str) -> None:
        self._msg(b"L", struct.pack("<BQ", LOG_INFO, t_us) + message.encode("utf-8"))


def _floats(row: dict[str, str], *keys: str) -> list[float]:
    out = []
    for k in keys:
        try:
            out.append(float(row[k]))
        except (KeyError, TypeError, ValueError):
            out.append(math.nan)
    return out


def truth_to_ulog(csv_path: str | Path, ulog_path: str | Path,
                  home: tuple[float, float, float] | None = None) -> int:
    """Convert the truth CSV (:mod:`sitl_mock.truth`'s columns) to a ULog; the rows
    written."""
    with open(csv_path, encoding="utf-8", newline="") as f:
        rows = [r for r in csv.DictReader(f) if r.get("armed") not in (None, "")]
    t0 = int(round(float(rows[0]["time_s"]) * 1e6)) if rows else 0
    ref = home if home is not None else (math.nan, math.nan, math.nan)
    has_ref = home is not None
    with open(ulog_path, "wb") as out:
        w = _Writer(out, t0)
        w.info("sys_name", "ibsmc-sim")
        w.info("ver_hw", "IBSMC_MOCK")
        w.info("ibsmc_log", "truth")
        w.topics(TOPICS)
        last = None
        for r in rows:
            t = int(round(float(r["time_s"]) * 1e6))
            q = _floats(r, "q_w", "q_x", "q_y", "q_z")
            yaw = math.atan2(2 * (q[0] * q[3] + q[1] * q[2]), 1 - 2 * (q[2] ** 2 + q[3] ** 2))
            w.data("vehicle_local_position_groundtruth", t, t, True, True, True, True,
                   *_floats(r, "north_m", "east_m", "down_m"),
                   *_floats(r, "vn_m_s", "ve_m_s", "vd_m_s"), yaw, has_ref, has_ref, *ref)
            w.data("vehicle_attitude_groundtruth", t, t, *q)
            w.data("vehicle_angular_velocity_groundtruth", t, t,
                   *_floats(r, "p_rad_s", "q_rad_s", "r_rad_s"))
            mode, armed = r["mode"], r["armed"] == "1"
            if (mode, armed) != last:
                w.data("vehicle_status", t, NAV_STATE.get(mode, 255),
                       ARMING_STATE_ARMED if armed else ARMING_STATE_STANDBY, False)
                w.text(t, f"mode {mode}, {'armed' if armed else 'disarmed'}")
                last = (mode, armed)
            w.data("ibsmc_rotors", t, *_floats(r, "rotor0_rad_s", "rotor1_rad_s",
                                               "rotor2_rad_s", "rotor3_rad_s"))
    return len(rows)
