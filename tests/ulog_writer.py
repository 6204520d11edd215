"""A minimal ULog writer (header, 'F' formats, 'A' subscriptions, 'D' data), independent
of pyulog's own writer, so the reader is tested against the file format and not against
itself; :func:`make_ulog` is a 12 s flight. Shared by tests/integration/test_report.py, the
ULog fuzzing (tests/property/test_fuzz_inputs.py) and ``bench/fuzz.py``."""

from __future__ import annotations

import math
import re
import struct
from collections.abc import Sequence
from typing import Any

from ibsmc_offboard.frames import euler_to_quat


class ULogWriter:
    """Writes a ULog file: header, format/subscription definitions, then data messages."""

    _TYPES = {"uint64_t": "Q", "float": "f", "uint8_t": "B", "bool": "?", "int32_t": "i"}

    def __init__(self, start_us: int = 0) -> None:
        self.defs = bytearray()
        self.data = bytearray()
        self.start_us = start_us
        self.topics: dict[str, tuple[int, str]] = {}   # name -> (msg_id, struct format)

    @staticmethod
    def _msg(kind: str, payload: bytes) -> bytes:
        return struct.pack("<HB", len(payload), ord(kind)) + payload

    def info(self, key: str, value: str) -> None:
        raw = value.encode()
        k = f"char[{len(raw)}] {key}".encode()
        self.defs += self._msg("I", bytes([len(k)]) + k + raw)

    def topic(self, name: str, fields: Sequence[tuple[str, str]]) -> None:
        """``fields``: (type, name) pairs, arrays as ("float[3]", "position")."""
        text = name + ":" + "".join(f"{t} {n};" for t, n in fields)
        self.defs += self._msg("F", text.encode())
        fmt = "<"
        for t, _n in fields:
            m = re.match(r"(\w+)(?:\[(\d+)\])?$", t)
            assert m
            fmt += self._TYPES[m.group(1)] * int(m.group(2) or 1)
        msg_id = len(self.topics)
        self.topics[name] = (msg_id, fmt)

    def add(self, name: str, *values: Any) -> None:
        msg_id, fmt = self.topics[name]
        self.data += self._msg("D", struct.pack("<H", msg_id) + struct.pack(fmt, *values))

    def to_bytes(self) -> bytes:
        header = b"ULog\x01\x12\x35" + bytes([1]) + struct.pack("<Q", self.start_us)
        subs = bytearray()
        for name, (msg_id, _fmt) in self.topics.items():
            subs += self._msg("A", struct.pack("<BH", 0, msg_id) + name.encode())
        return header + bytes(self.defs) + bytes(subs) + bytes(self.data)


ULOG_OFFSET = (0.1, -0.2, 0.05)   # desired minus flown while in OFFBOARD


def make_ulog(legacy_setpoint: bool = False) -> bytes:
    """A 12 s flight at 50 Hz: takeoff (nav 17) 3 s, OFFBOARD (14) 6 s, land (18) 3 s."""
    w = ULogWriter(start_us=5_000_000)
    w.info("sys_name", "PX4")
    w.topic("vehicle_local_position", [("uint64_t", "timestamp"), ("float", "x"),
            ("float", "y"), ("float", "z"), ("float", "vx"), ("float", "vy"),
            ("float", "vz")])
    if legacy_setpoint:
        w.topic("vehicle_local_position_setpoint", [("uint64_t", "timestamp"),
                ("float", "x"), ("float", "y"), ("float", "z"), ("float", "vx"),
                ("float", "vy"), ("float", "vz")])
    else:
        w.topic("trajectory_setpoint", [("uint64_t", "timestamp"), ("float[3]", "position"),
                ("float[3]", "velocity"), ("float[3]", "acceleration"), ("float", "yaw")])
    w.topic("vehicle_attitude", [("uint64_t", "timestamp"), ("float[4]", "q")])
    w.topic("vehicle_attitude_setpoint", [("uint64_t", "timestamp"), ("float[4]", "q_d"),
            ("float[3]", "thrust_body")])
    w.topic("vehicle_status", [("uint64_t", "timestamp"), ("uint8_t", "nav_state"),
            ("uint8_t", "arming_state"), ("bool", "failsafe")])
    t0 = 10_000_000
    for i in range(600):
        ts = t0 + i * 20_000
        t = i / 50.0
        if i % 50 == 0:
            nav = 17 if t < 3 else (14 if t < 9 else 18)
            w.add("vehicle_status", ts, nav, 2, False)
        sp = (t, 0.5 * t, -3.0)
        off = ULOG_OFFSET if 3.0 <= t < 9.0 else (0.0, 0.0, 0.0)
        p = tuple(sp[k] - off[k] for k in range(3))
        if legacy_setpoint:
            w.add("vehicle_local_position_setpoint", ts, *sp, 1.0, 0.5, 0.0)
        else:
            w.add("trajectory_setpoint", ts, *sp, 1.0, 0.5, 0.0, 0.0, 0.0, 0.0, 0.0)
        w.add("vehicle_local_position", ts, *p, 1.0, 0.5, 0.0)
        roll = 0.1 * math.sin(t)
        w.add("vehicle_attitude", ts, *euler_to_quat(roll, 0.0, 0.2))
        w.add("vehicle_attitude_setpoint", ts, *euler_to_quat(roll * 1.2, 0.0, 0.2),
              0.0, 0.0, -0.55)
    return w.to_bytes()
