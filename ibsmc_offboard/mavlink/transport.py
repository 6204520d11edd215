"""Asyncio byte transports for MAVLink: UDP, TCP, serial and pty.

Bytes only: framing and parsing belong to :mod:`ibsmc_offboard.mavlink.codec`, which keeps
partial frames, so a stream link may hand over any split of the byte stream.

A link is named by a URL as MAVSDK writes them (:func:`~.urls.parse_url`, the grammar in
:mod:`ibsmc_offboard.mavlink.urls`, re-exported here).

Rules every link keeps:

* ``send(data)`` never blocks and never raises for a lost peer: when the peer is not known
  yet, the link is closed or the outgoing buffer is over its limit the data is dropped and
  counted in ``stats.drops_out``. A control loop can call it at any rate.
* ``await recv()`` returns the next chunk (one datagram for UDP, one read for streams) and
  raises :class:`~ibsmc_offboard.errors.LinkError` once the link is closed (by us or by the
  peer) and everything already received has been returned.
* Nothing is awaited in ``__init__``: construct, then ``await link.open()`` or use
  ``async with link``; :func:`open_link` does both for a URL.

The mock autopilot's own server-side links (a PX4 SITL style UDP endpoint, a pty's
master side) live in :mod:`sitl_mock.serverlinks`, built on :class:`UdpLinkBase` and
:class:`Link` here; :class:`TcpServerEndpoint` stays here, as ``tcpserver://`` is a URL any
client may listen on.

Size: about 700 lines, on purpose: every client link (the :class:`Link` base with its
inbox and counters, UDP, TCP, serial and the factory) in one module, as they share one
base and its rules (never block, never raise on send, drop and count), and a link is
checked against those rules in one place.
"""

from __future__ import annotations

import asyncio
import contextlib
import ipaddress
import logging
import math
import socket
import time
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass
from types import TracebackType
from typing import Any, Protocol, TypeVar, cast, runtime_checkable

from ibsmc_offboard.errors import LinkError

from .urls import DEFAULT_BAUD, MAX_BAUD, MIN_BAUD, Endpoint, Scheme, parse_url

log = logging.getLogger(__name__)

Address = tuple[str, int]

#: Outgoing bytes a link may hold before send() starts dropping (about 0.1 s at 4 Mbit/s).
DEFAULT_SEND_LIMIT = 64 * 1024
#: Received bytes held for recv() before datagrams are dropped / stream reading pauses.
DEFAULT_RECV_LIMIT = 1024 * 1024


# --------------------------------------------------------------------------- links


@dataclass
class LinkStats:
    """Counters of one link. For streams a "datagram" is one read or one send() call."""

    bytes_in: int = 0
    bytes_out: int = 0
    datagrams_in: int = 0
    datagrams_out: int = 0
    drops_out: int = 0      # send() calls dropped: peer unknown, closed, or buffer full
    drops_in: int = 0       # received datagrams dropped: recv() too slow, or not yet accepted
    foreign_in: int = 0     # datagrams from an address that is not the partner (counted, kept)
    errors: int = 0         # socket errors reported by the OS (e.g. ICMP port unreachable)
    peer_changes: int = 0


@runtime_checkable
class Transport(Protocol):
    """The role every link plays."""

    stats: LinkStats

    @property
    def peer(self) -> Address | str | None: ...

    @property
    def closed(self) -> bool: ...

    def send(self, data: bytes) -> None: ...

    async def recv(self) -> bytes: ...

    async def close(self) -> None: ...


class _Inbox:
    """Received chunks waiting for recv(); a byte budget, a wake-up future, an end marker,
    and each chunk's arrival (monotonic s, when the event loop handed it over)."""

    def __init__(self, limit_bytes: int) -> None:
        self.limit = limit_bytes
        self._chunks: deque[bytes] = deque()
        self._arrivals: deque[float] = deque()
        self.last_arrival_s = math.nan      # of the chunk get() returned last
        self.size = 0
        self._waiter: asyncio.Future[None] | None = None
        self._end: LinkError | None = None
        #: called after each chunk is queued (the mock's run loop waits on it in lockstep)
        self.notify: Callable[[], None] | None = None

    def full(self) -> bool:
        return self.size >= self.limit

    def put(self, data: bytes, arrival: float | None = None) -> None:
        self._chunks.append(data)
        self._arrivals.append(time.monotonic() if arrival is None else arrival)
        self.size += len(data)
        self._wake()
        if self.notify is not None:
            self.notify()

    def take_all(self) -> list[tuple[bytes, float]]:
        """Everything queued with its arrival, oldest first, without waiting."""
        if not self._chunks:
            return []
        out = list(zip(self._chunks, self._arrivals, strict=True))
        self.last_arrival_s = self._arrivals[-1]
        self._chunks.clear()
        self._arrivals.clear()
        self.size = 0
        return out

    def end(self, err: LinkError) -> None:
        if self._end is None:
            self._end = err
        self._wake()

    def discard(self) -> None:
        self._chunks.clear()
        self._arrivals.clear()
        self.size = 0

    def _wake(self) -> None:
        if self._waiter is not None and not self._waiter.done():
            self._waiter.set_result(None)

    async def get(self) -> bytes:
        while not self._chunks:
            if self._end is not None:
                raise self._end
            self._waiter = asyncio.get_running_loop().create_future()
            try:
                await self._waiter
            finally:
                self._waiter = None
        data = self._chunks.popleft()
        self.last_arrival_s = self._arrivals.popleft()
        self.size -= len(data)
        return data


#: a link of whatever kind: ``open`` and ``async with`` give back the link itself
_L = TypeVar("_L", bound="Link")


class Link:
    """Base of every link: counters, inbox, context manager. Subclasses do the I/O.

    ``datagram`` is True when each recv() chunk holds whole MAVLink frames (UDP): pass it
    to ``MavCodec.decode(data, datagram=link.datagram)`` so a cut frame is dropped at once.
    """

    datagram: bool = False

    def __init__(self, name: str, *, send_limit: int = DEFAULT_SEND_LIMIT,
                 recv_limit: int = DEFAULT_RECV_LIMIT) -> None:
        self.name = name
        self.stats = LinkStats()
        self.send_limit = send_limit
        self._inbox = _Inbox(recv_limit)
        self._opened = False
        self._closed = False

    # -- role
    @property
    def peer(self) -> Address | str | None:
        """Where send() goes: an (ip, port), a device path, or None while unknown."""
        return None

    @property
    def local_address(self) -> Address | str | None:
        return None

    @property
    def closed(self) -> bool:
        return self._closed

    def send(self, data: bytes) -> None:
        if self._closed or not self._opened or not data:
            self.stats.drops_out += 1
            return
        if self._send(bytes(data)):
            self.stats.datagrams_out += 1
            self.stats.bytes_out += len(data)
        else:
            self.stats.drops_out += 1

    @property
    def backlog(self) -> int:
        """Chunks received and not yet returned by recv(): a reader that falls behind
        sees it grow (a flight client then controls on the newest sample only)."""
        return len(self._inbox._chunks)

    def queued(self) -> tuple[bytes, ...]:
        """The chunks received and not yet returned by recv(), oldest first (a look: they
        stay queued)."""
        return tuple(self._inbox._chunks)

    @property
    def last_arrival_s(self) -> float:
        """When the chunk the last recv() returned arrived (monotonic s; NaN before one):
        the moment the event loop read it from the socket, so that a client serving
        several links counts the time a datagram waited behind the others."""
        return self._inbox.last_arrival_s

    def take_all(self) -> list[tuple[bytes, float]]:
        """Every chunk received and not yet returned, oldest first, with its arrival
        (monotonic s), without waiting: a loop that must act on all of its inputs before
        its next step (the mock) reads so. Stream links then resume reading (their reading
        pauses while the inbox is full)."""
        chunks = self._inbox.take_all()
        if chunks:
            self._after_get()
        return chunks

    def on_received(self, callback: Callable[[], None] | None) -> None:
        """Call ``callback`` (no arguments) each time a chunk is queued for recv()."""
        self._inbox.notify = callback

    async def recv(self) -> bytes:
        if self._closed:
            raise LinkError(f"{self.name}: link is closed")
        if not self._opened:
            raise LinkError(f"{self.name}: link is not open")
        data = await self._inbox.get()
        self._after_get()
        return data

    async def open(self: _L) -> _L:
        if self._closed:
            raise LinkError(f"{self.name}: link is closed")
        if not self._opened:
            await self._open()
            self._opened = True
        return self

    async def close(self) -> None:
        if self._closed:
            return
        self._closed = True
        self._inbox.end(LinkError(f"{self.name}: link is closed"))
        self._inbox.discard()
        await self._close()

    async def __aenter__(self: _L) -> _L:
        return await self.open()

    async def __aexit__(self, exc_type: type[BaseException] | None,
                        exc: BaseException | None, tb: TracebackType | None) -> None:
        await self.close()

    def __repr__(self) -> str:
        state = "closed" if self._closed else ("open" if self._opened else "new")
        return f"<{type(self).__name__} {self.name} {state} peer={self.peer}>"

    # -- for subclasses
    def _received(self, data: bytes, *, droppable: bool, arrival: float | None = None) -> bool:
        """Queue received bytes; a datagram is dropped when the inbox is full."""
        if self._closed:
            return False
        if droppable and self._inbox.full():
            self.stats.drops_in += 1
            return False
        self.stats.datagrams_in += 1
        self.stats.bytes_in += len(data)
        self._inbox.put(data, arrival)
        return True

    def _lost(self, why: str) -> None:
        """The peer went away: recv() returns what is queued, then raises LinkError."""
        self._inbox.end(LinkError(f"{self.name}: {why}"))

    def _after_get(self) -> None:
        """Hook for stream links to resume reading once the inbox has drained."""

    async def _open(self) -> None:
        raise NotImplementedError

    def _send(self, data: bytes) -> bool:
        raise NotImplementedError

    async def _close(self) -> None:
        raise NotImplementedError


# ----------------------------------------------------------------------------- UDP


class UdpProtocol(asyncio.DatagramProtocol):
    """The event loop's side of a :class:`UdpLinkBase`: datagrams to ``link._datagram``."""

    def __init__(self, link: UdpLinkBase) -> None:
        self.link = link

    def datagram_received(self, data: bytes, addr: Any) -> None:
        self.link._datagram(data, (str(addr[0]), int(addr[1])))

    def error_received(self, exc: Exception) -> None:
        # e.g. ECONNREFUSED when nobody listens yet: keep the link, count it
        self.link.stats.errors += 1

    def connection_lost(self, exc: Exception | None) -> None:
        self.link._lost("socket closed")


class UdpLinkBase(Link):
    """Base of the UDP links (here and the mock's ``sitl_mock.serverlinks``): the asyncio
    transport, the peer, the send buffer's limit; a subclass binds and picks its peer."""

    datagram = True

    def __init__(self, name: str, **kw: Any) -> None:
        super().__init__(name, **kw)
        self._transport: asyncio.DatagramTransport | None = None
        self._peer: Address | None = None

    @property
    def peer(self) -> Address | None:
        return self._peer

    @property
    def local_address(self) -> Address | None:
        if self._transport is None:
            return None
        sockname = self._transport.get_extra_info("sockname")
        return (str(sockname[0]), int(sockname[1])) if sockname else None

    def _datagram(self, data: bytes, addr: Address) -> None:
        raise NotImplementedError

    def _send(self, data: bytes) -> bool:
        """To the peer (none known yet, or the buffer over its limit: not sent)."""
        if self._peer is None or not self._buffer_ok():
            return False
        assert self._transport is not None
        self._transport.sendto(data, self._peer)
        return True

    def _buffer_ok(self) -> bool:
        t = self._transport
        if t is None or t.is_closing():
            return False
        size = getattr(t, "get_write_buffer_size", None)  # selector transports have it
        return size is None or int(size()) < self.send_limit

    async def _close(self) -> None:
        if self._transport is not None:
            self._transport.close()
            # let connection_lost run so the socket is really released
            await asyncio.sleep(0)


def socket_family(host: str) -> int:
    """AF_INET6 for an IPv6 literal, else AF_INET."""
    with contextlib.suppress(ValueError):
        if ipaddress.ip_address(host).version == 6:
            return socket.AF_INET6
    return socket.AF_INET


class UdpListenLink(UdpLinkBase):
    """``udp://[host]:port``: bind, receive from anyone, reply to the peer last heard."""

    def __init__(self, host: str, port: int, **kw: Any) -> None:
        super().__init__(f"udp://{host}:{port}", **kw)
        self.host = host
        self.port = port
        self.peer_locked = False

    async def _open(self) -> None:
        loop = asyncio.get_running_loop()
        family = socket_family(self.host)
        bind = self.host or ("::" if family == socket.AF_INET6 else "0.0.0.0")
        try:
            transport, _ = await loop.create_datagram_endpoint(
                lambda: UdpProtocol(self), local_addr=(bind, self.port), family=family)
        except OSError as exc:
            raise LinkError(f"{self.name}: cannot listen: {exc.strerror or exc}") from exc
        self._transport = transport

    def lock_peer(self) -> None:
        """Keep the current peer for good: datagrams from any other address are dropped
        and counted in ``stats.foreign_in`` (a flight client calls this once it has pinned
        its vehicle, so a stranger on the port can neither feed it nor divert its
        setpoints -- "reply to the peer last heard" would let any datagram do both)."""
        if self._peer is not None:
            self.peer_locked = True

    def _datagram(self, data: bytes, addr: Address) -> None:
        if self.peer_locked:
            if addr != self._peer:
                self.stats.foreign_in += 1
                return
            self._received(data, droppable=True)
            return
        if self._received(data, droppable=True) and addr != self._peer:
            if self._peer is not None:
                self.stats.peer_changes += 1
            self._peer = addr


class UdpOutLink(UdpLinkBase):
    """``udpout://host:port``: a connected UDP socket on an ephemeral port.

    The kernel delivers only datagrams from host:port (the peer's replies).
    """

    def __init__(self, host: str, port: int, **kw: Any) -> None:
        super().__init__(f"udpout://{host}:{port}", **kw)
        self.host = host
        self.port = port

    async def _open(self) -> None:
        loop = asyncio.get_running_loop()
        try:
            infos = await loop.getaddrinfo(self.host, self.port, type=socket.SOCK_DGRAM)
        except OSError as exc:
            raise LinkError(f"{self.name}: cannot resolve {self.host!r}: {exc}") from exc
        infos.sort(key=lambda i: i[0] != socket.AF_INET)  # prefer IPv4, as PX4 is IPv4 only
        family, _, _, _, sockaddr = infos[0]
        try:
            transport, _ = await loop.create_datagram_endpoint(
                lambda: UdpProtocol(self), remote_addr=(str(sockaddr[0]), int(sockaddr[1])),
                family=family)
        except OSError as exc:
            raise LinkError(f"{self.name}: cannot open: {exc.strerror or exc}") from exc
        self._transport = transport
        self._peer = (str(sockaddr[0]), int(sockaddr[1]))

    def _datagram(self, data: bytes, addr: Address) -> None:
        self._received(data, droppable=True)

    def _send(self, data: bytes) -> bool:
        if not self._buffer_ok():
            return False
        assert self._transport is not None
        self._transport.sendto(data)
        return True



# ------------------------------------------------------------------- streams (TCP, serial)


class _StreamProtocol(asyncio.Protocol):
    def __init__(self, link: _StreamLink) -> None:
        self.link = link
        self.transport: asyncio.Transport | None = None

    def connection_made(self, transport: asyncio.BaseTransport) -> None:
        assert isinstance(transport, asyncio.Transport)
        self.transport = transport
        self.link._connected(self)

    def data_received(self, data: bytes) -> None:
        self.link._stream_data(self, data)

    def eof_received(self) -> bool | None:
        return None  # close our side too

    def connection_lost(self, exc: Exception | None) -> None:
        self.link._disconnected(self, exc)


class _StreamLink(Link):
    """Byte-stream link: the inbox never drops; reading pauses while it is full."""

    def __init__(self, name: str, **kw: Any) -> None:
        super().__init__(name, **kw)
        self._proto: _StreamProtocol | None = None
        self._paused = False

    @property
    def peer(self) -> Address | str | None:
        if self._proto is None or self._proto.transport is None:
            return None
        addr = self._proto.transport.get_extra_info("peername")
        if isinstance(addr, tuple):
            return (str(addr[0]), int(addr[1]))
        return str(addr) if addr else None

    @property
    def local_address(self) -> Address | str | None:
        if self._proto is None or self._proto.transport is None:
            return None
        addr = self._proto.transport.get_extra_info("sockname")
        return (str(addr[0]), int(addr[1])) if isinstance(addr, tuple) else None

    def _connected(self, proto: _StreamProtocol) -> None:
        self._proto = proto

    def _stream_data(self, proto: _StreamProtocol, data: bytes) -> None:
        if proto is not self._proto:
            return
        self._received(data, droppable=False)
        if self._inbox.full() and not self._paused and proto.transport is not None:
            proto.transport.pause_reading()
            self._paused = True

    def _after_get(self) -> None:
        if self._paused and self._inbox.size < self._inbox.limit // 2:
            self._paused = False
            if self._proto is not None and self._proto.transport is not None:
                self._proto.transport.resume_reading()

    def _disconnected(self, proto: _StreamProtocol, exc: Exception | None) -> None:
        if proto is self._proto:
            self._lost(f"connection lost ({exc})" if exc else "closed by peer")

    def _send(self, data: bytes) -> bool:
        proto = self._proto
        if proto is None or proto.transport is None or proto.transport.is_closing():
            return False
        if proto.transport.get_write_buffer_size() + len(data) > self.send_limit:
            return False  # drop whole messages only, so the stream keeps its framing
        proto.transport.write(data)
        return True

    async def _close(self) -> None:
        if self._proto is not None and self._proto.transport is not None:
            self._proto.transport.close()
            await asyncio.sleep(0)


class TcpClientLink(_StreamLink):
    """``tcp://host:port``: a TCP client."""

    def __init__(self, host: str, port: int, *, connect_timeout_s: float = 5.0,
                 **kw: Any) -> None:
        super().__init__(f"tcp://{host}:{port}", **kw)
        self.host = host
        self.port = port
        self.connect_timeout_s = connect_timeout_s

    async def _open(self) -> None:
        loop = asyncio.get_running_loop()
        try:
            transport, _ = await asyncio.wait_for(
                loop.create_connection(lambda: _StreamProtocol(self), self.host, self.port),
                self.connect_timeout_s)
        except (OSError, asyncio.TimeoutError) as exc:
            why = "timed out" if isinstance(exc, asyncio.TimeoutError) else \
                (exc.strerror or str(exc))
            raise LinkError(f"{self.name}: cannot connect: {why}") from exc
        sock = transport.get_extra_info("socket")
        if sock is not None:
            with contextlib.suppress(OSError):
                sock.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)


class TcpServerEndpoint(_StreamLink):
    """``tcpserver://[host]:port``: accept TCP clients, one at a time.

    The client that has the link keeps it: a second client that connects while the first
    is connected and has sent something within ``takeover_after_s`` (wall clock) is
    refused (its connection is closed at once and counted in ``clients_refused``), so a
    stranger cannot take a flying client's link; interleaving two byte streams into one
    would corrupt frames anyway. A client that has been silent that long (a half-open
    connection after a crash, a cable pulled) is replaced by the newcomer. ``recv()``
    does not end when a client leaves; it waits for the next one. ``send()`` drops while
    no client is connected.
    """

    def __init__(self, port: int, host: str = "127.0.0.1", *, takeover_after_s: float = 5.0,
                 **kw: Any) -> None:
        super().__init__(f"tcpserver://{host}:{port}", **kw)
        self.host = host
        self.port = port
        self.takeover_after_s = takeover_after_s
        self._server: asyncio.Server | None = None
        self.clients_accepted = 0
        self.clients_refused = 0
        self._last_rx_wall = 0.0

    @property
    def local_address(self) -> Address | None:
        if self._server is None or not self._server.sockets:
            return None
        name = self._server.sockets[0].getsockname()
        return (str(name[0]), int(name[1]))

    async def _open(self) -> None:
        loop = asyncio.get_running_loop()
        try:
            self._server = cast(asyncio.Server, await loop.create_server(
                lambda: _StreamProtocol(self), self.host or None, self.port,
                reuse_address=True))
        except OSError as exc:
            raise LinkError(f"{self.name}: cannot listen: {exc.strerror or exc}") from exc

    def _connected(self, proto: _StreamProtocol) -> None:
        old = self._proto
        now = time.monotonic()
        if old is not None and old.transport is not None and not old.transport.is_closing() \
                and now - self._last_rx_wall < self.takeover_after_s:
            self.clients_refused += 1            # the current client keeps its link
            if proto.transport is not None:
                proto.transport.close()
            log.info("%s: second client refused; the connected one keeps the link",
                     self.name)
            return
        self._proto = proto
        self._paused = False
        self._last_rx_wall = now
        self.clients_accepted += 1
        self.stats.peer_changes += 1
        if old is not None and old.transport is not None:
            old.transport.close()
        if proto.transport is not None:
            sock = proto.transport.get_extra_info("socket")
            if sock is not None:
                with contextlib.suppress(OSError):
                    sock.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)

    def _stream_data(self, proto: _StreamProtocol, data: bytes) -> None:
        if proto is self._proto:
            self._last_rx_wall = time.monotonic()
        super()._stream_data(proto, data)

    def _disconnected(self, proto: _StreamProtocol, exc: Exception | None) -> None:
        if proto is self._proto:
            self._proto = None  # wait for the next client; recv() keeps waiting

    async def _close(self) -> None:
        await super()._close()
        if self._server is not None:
            self._server.close()
            with contextlib.suppress(Exception):
                await asyncio.wait_for(self._server.wait_closed(), 1.0)


class SerialLink(_StreamLink):
    """``serial:///dev/ttyX:baud`` via pyserial-asyncio (raw 8N1, no flow control)."""

    def __init__(self, device: str, baud: int = DEFAULT_BAUD, **kw: Any) -> None:
        super().__init__(f"serial://{device}:{baud}", **kw)
        self.device = device
        self.baud = baud

    @property
    def peer(self) -> str | None:
        return self.device if self._proto is not None else None

    @property
    def local_address(self) -> str:
        return self.device

    async def _open(self) -> None:
        import serial_asyncio  # local import: serial support is optional at runtime

        loop = asyncio.get_running_loop()
        try:
            await serial_asyncio.create_serial_connection(
                loop, lambda: _StreamProtocol(self), self.device, baudrate=self.baud)
        except Exception as exc:  # serial.SerialException subclasses IOError, others vary
            raise LinkError(f"{self.name}: cannot open: {exc}") from exc
        # connection_made runs via call_soon: wait for it so send() works once open returns
        for _ in range(100):
            if self._proto is not None:
                break
            await asyncio.sleep(0)


# ----------------------------------------------------------------------------- factory


def link_for(endpoint: Endpoint | str, **kw: Any) -> Link:
    """The (not yet opened) link for an endpoint or URL."""
    ep = parse_url(endpoint) if isinstance(endpoint, str) else endpoint
    if ep.scheme == "udp":
        return UdpListenLink(ep.host, ep.port, **kw)
    if ep.scheme == "udpout":
        return UdpOutLink(ep.host, ep.port, **kw)
    if ep.scheme == "tcp":
        return TcpClientLink(ep.host, ep.port, **kw)
    if ep.scheme == "tcpserver":
        return TcpServerEndpoint(ep.port, ep.host, **kw)
    return SerialLink(ep.device, ep.baud, **kw)


async def open_link(url: str | Endpoint, **kw: Any) -> Link:
    """Parse ``url`` and open the link (UsageError for a bad URL, LinkError if it fails)."""
    return await link_for(url, **kw).open()


__all__ = [
    "DEFAULT_BAUD", "MAX_BAUD", "MIN_BAUD", "Endpoint", "Link", "LinkStats", "Scheme",
    "SerialLink", "TcpClientLink", "TcpServerEndpoint", "Transport", "UdpLinkBase",
    "UdpListenLink", "UdpOutLink", "UdpProtocol", "link_for", "open_link", "parse_url",
    "socket_family",
]
