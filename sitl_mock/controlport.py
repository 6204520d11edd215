"""The mock's control channel: JSON over UDP on the loopback, for tests and scripts.

``ibsmc-sim --control-port P`` (0: an ephemeral port, printed in the ready line as
``control udp 127.0.0.1:P``) answers each datagram holding one JSON object with one JSON
object sent back to the sender. It is a test hook, not MAVLink: it binds the mock's
``--host`` (127.0.0.1 by default) and takes no part in the vehicle's links.

Requests::

    {"fault": "link_drop=1.5s,link=offboard"}   -> {"ok": true, "t": 12.34, "fault": {...}}
    {"cmd": "status"}                           -> {"ok": true, "t": ..., "mode": ..., ...}
    {"cmd": "ping"}                             -> {"ok": true, "t": ...}

A bad request gets ``{"ok": false, "error": "..."}``; the mock never stops for one. Fault
texts use the grammar of :mod:`sitl_mock.faults` (``t=now+2:...`` schedules ahead).
"""

from __future__ import annotations

import asyncio
import json
import logging
from collections.abc import Callable
from typing import Any

log = logging.getLogger(__name__)

MAX_REQUEST_BYTES = 4096


class ControlProtocol(asyncio.DatagramProtocol):
    """Hands each JSON request to ``handler`` and sends its answer back."""

    def __init__(self, handler: Callable[[dict[str, Any]], dict[str, Any]]) -> None:
        self.handler = handler
        self.transport: asyncio.DatagramTransport | None = None
        self.requests = 0
        self.errors = 0

    def connection_made(self, transport: asyncio.BaseTransport) -> None:
        self.transport = transport  # type: ignore[assignment]  # a datagram transport

    def datagram_received(self, data: bytes, addr: Any) -> None:
        self.requests += 1
        reply: dict[str, Any]
        if len(data) > MAX_REQUEST_BYTES:
            reply = {"ok": False, "error": f"request over {MAX_REQUEST_BYTES} bytes"}
        else:
            try:
                req = json.loads(data.decode("utf-8"))
                if not isinstance(req, dict):
                    raise ValueError("expected a JSON object")
                reply = self.handler(req)
            except (ValueError, UnicodeDecodeError) as exc:
                reply = {"ok": False, "error": str(exc)}
            except Exception as exc:  # never let a test hook take the mock down
                self.errors += 1
                log.warning("control request failed", exc_info=True)
                reply = {"ok": False, "error": f"internal: {exc!r}"}
        if self.transport is not None and not self.transport.is_closing():
            self.transport.sendto(json.dumps(reply, allow_nan=False,
                                             default=_jsonable).encode(), addr)


def _jsonable(obj: Any) -> Any:
    if isinstance(obj, (set, frozenset, tuple)):
        return list(obj)
    return str(obj)


async def open_control_port(host: str, port: int,
                            handler: Callable[[dict[str, Any]], dict[str, Any]]
                            ) -> tuple[asyncio.DatagramTransport, ControlProtocol]:
    loop = asyncio.get_running_loop()
    transport, proto = await loop.create_datagram_endpoint(
        lambda: ControlProtocol(handler), local_addr=(host, port))
    return transport, proto


def finite(x: float) -> float | None:
    """JSON has no NaN or infinity: those go out as null."""
    return x if x == x and x not in (float("inf"), float("-inf")) else None
