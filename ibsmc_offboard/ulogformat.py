"""The ULog file format, written: one encoder for both sides (the client's flight log,
:mod:`ibsmc_offboard.ulogwrite`, and the mock's ground truth, ``sitl_mock/truthulog.py``).

Written from its specification (PX4 docs, "ULog File Format",
docs.px4.io/main/en/dev_log/ulog_file_format): a 16-byte header (magic ``ULog`` 01 12 35,
version 1, start time in microseconds), then messages of ``uint16 size, uint8 type``:
the flag bits ``B`` (first, all zero: no appended data), formats ``F``
(``name:type field;...``), information ``I`` / ``M`` (multi, for text over one message)
and parameters ``P`` (``float NAME`` / ``int32_t NAME``), subscriptions ``A`` (multi id,
msg id, name), then data ``D`` (msg id, the fields packed little-endian, no padding;
the first field ``uint64_t timestamp``) and logged text ``L`` (level, timestamp, text).
Everything is little-endian.

A format, as the MAVLink wire is: part of the wire package the mock may import
(docs/architecture.md). What is logged (the topics, their fields, the mode numbers) is
each side's own and stays there.
"""

from __future__ import annotations

import struct
from collections.abc import Sequence
from typing import Any, BinaryIO

MAGIC = b"ULog\x01\x12\x35"
VERSION = 1
_CODES = {"uint8_t": "B", "int8_t": "b", "uint16_t": "H", "int16_t": "h", "uint32_t": "I",
          "int32_t": "i", "uint64_t": "Q", "int64_t": "q", "float": "f", "double": "d",
          "bool": "?", "char": "c"}
#: a logged text's level: '6', INFO (ULog's levels are syslog's, as ASCII digits)
LOG_INFO = ord("6")

Field = tuple[str, str]          # (type, name), type possibly "float[3]"


def _struct_of(fields: Sequence[Field]) -> struct.Struct:
    code = "<"
    for typ, _ in fields:
        base, _, rest = typ.partition("[")
        n = int(rest[:-1]) if rest else 1
        code += (str(n) if n > 1 else "") + _CODES[base]
    return struct.Struct(code)


class ULogWriter:
    """A ULog written message by message to a binary stream (the module docstring)."""

    def __init__(self, out: BinaryIO, start_us: int = 0) -> None:
        self.out = out
        self._ids: dict[str, tuple[int, struct.Struct]] = {}
        self._subs: list[bytes] = []
        out.write(MAGIC + bytes([VERSION]) + struct.pack("<Q", start_us))
        self._msg(b"B", bytes(16) + struct.pack("<3Q", 0, 0, 0))
        self._data_started = False

    def _msg(self, kind: bytes, payload: bytes) -> None:
        if len(payload) > 0xFFFF:
            raise ValueError(f"ULog message of {len(payload)} bytes, above 65535")
        self.out.write(struct.pack("<H", len(payload)) + kind + payload)

    def info(self, typ: str, key: str, value: Any) -> None:
        """An information message ``I`` (``typ`` like ``char[N]``, ``int32_t``); text
        over 60000 bytes goes as continued ``M`` messages."""
        if typ == "char":
            data = str(value).encode("utf-8")
            if len(data) > 60000:
                for k in range(0, len(data), 60000):
                    chunk = data[k:k + 60000]
                    kk = f"char[{len(chunk)}] {key}".encode()
                    self._msg(b"M", bytes([1 if k else 0, len(kk)]) + kk + chunk)
                return
            kk = f"char[{len(data)}] {key}".encode()
            self._msg(b"I", bytes([len(kk)]) + kk + data)
            return
        kk = f"{typ} {key}".encode()
        self._msg(b"I", bytes([len(kk)]) + kk + struct.pack("<" + _CODES[typ], value))

    def param(self, name: str, value: float | int) -> None:
        """A parameter ``P``: int32 for integers, float otherwise (as PX4 stores them)."""
        if isinstance(value, int) and not isinstance(value, bool):
            kk, data = f"int32_t {name}".encode(), struct.pack("<i", value)
        else:
            kk, data = f"float {name}".encode(), struct.pack("<f", float(value))
        self._msg(b"P", bytes([len(kk)]) + kk + data)

    def topic(self, name: str, fields: Sequence[Field], multi_id: int = 0) -> None:
        """Define topic ``name`` (its format ``F``, in the definitions section); its
        subscription (``A``) opens the data section, before the first data."""
        if self._data_started:
            raise ValueError("topics are defined before the first data")
        fmt = name + ":" + "".join(f"{t} {n};" for t, n in fields)
        self._msg(b"F", fmt.encode())
        msg_id = len(self._ids)
        self._ids[name] = (msg_id, _struct_of(fields))
        self._subs.append(struct.pack("<BH", multi_id, msg_id) + name.encode())

    def start_data(self) -> None:
        """End the definitions: the subscriptions (``A``) of every topic defined. The first
        data or text does it too; a file with no data calls it to subscribe all the same."""
        if self._data_started:
            return
        self._data_started = True
        for sub in self._subs:
            self._msg(b"A", sub)

    def data(self, name: str, *values: Any) -> None:
        """A sample ``D`` of topic ``name``, its fields in their defined order."""
        if not self._data_started:
            self.start_data()
        msg_id, st = self._ids[name]
        self._msg(b"D", struct.pack("<H", msg_id) + st.pack(*values))

    def text(self, t_us: int, message: str, level: int = LOG_INFO) -> None:
        """A logged text ``L`` at vehicle time ``t_us``."""
        if not self._data_started:
            self.start_data()
        self._msg(b"L", struct.pack("<BQ", level, t_us) + message.encode("utf-8"))
