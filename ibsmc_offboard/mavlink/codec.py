"""Sans-I/O MAVLink 2 codec over pymavlink's generated ``common`` dialect (STYLE 2).

Bytes in, messages out; messages in, bytes out. No sockets, no clocks, no ``mavutil``.
Bad-CRC, truncated and unknown-id frames are dropped and counted, never raised.
(Owner: the mavlink helper; extend, keep this API.)
"""

from __future__ import annotations

import os
from dataclasses import dataclass

os.environ.setdefault("MAVLINK20", "1")

from pymavlink.dialects.v20 import common as mavlink2  # noqa: E402

MAVLinkMessage = mavlink2.MAVLink_message


@dataclass
class CodecStats:
    received: int = 0
    bad_data: int = 0
    unknown_id: int = 0
    sent: int = 0


class MavCodec:
    """One MAVLink endpoint's framing state: our ids and sequence, the parse buffer."""

    def __init__(self, system_id: int, component_id: int) -> None:
        self.mav = mavlink2.MAVLink(None, srcSystem=system_id, srcComponent=component_id)
        self.mav.robust_parsing = True
        self.stats = CodecStats()

    def encode(self, msg: MAVLinkMessage) -> bytes:
        """Pack ``msg`` with our system/component ids and the next sequence number."""
        data: bytes = msg.pack(self.mav)
        self.mav.seq = (self.mav.seq + 1) % 256
        self.stats.sent += 1
        return data

    def decode(self, data: bytes) -> list[MAVLinkMessage]:
        """Every good message in ``data`` (partial frames are kept for the next call)."""
        out: list[MAVLinkMessage] = []
        try:
            msgs = self.mav.parse_buffer(data) or []
        except mavlink2.MAVError:
            self.stats.bad_data += 1
            return out
        for m in msgs:
            kind = m.get_type()
            if kind == "BAD_DATA":
                self.stats.bad_data += 1
            elif kind.startswith("UNKNOWN_"):
                self.stats.unknown_id += 1
            else:
                self.stats.received += 1
                out.append(m)
        return out
