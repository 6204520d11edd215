"""The mock autopilot's server-side byte links, as PX4 SITL has them (bytes only).

:class:`UdpPeerEndpoint` binds a port and sends to a default remote until the first
datagram arrives, then to that peer (PX4 init.d-posix/px4-rc.mavlink; mavlink_receiver.cpp
``MavlinkReceiver::run``); :func:`open_pty_pair` + :class:`PtyMasterLink` are a
serial-like link over a pseudo-terminal (a flight controller's TELEM UART). Both keep the
rules of :mod:`ibsmc_offboard.mavlink.transport`'s links (``send`` never blocks nor
raises, ``recv``/``take_all``), and are built on its :class:`~ibsmc_offboard.mavlink.
transport.Link` and :class:`~ibsmc_offboard.mavlink.transport.UdpLinkBase`; no client
uses them, so they live with the mock (``tcpserver://``'s :class:`~ibsmc_offboard.mavlink.
transport.TcpServerEndpoint` is a URL clients may use too, and stays there).
"""

from __future__ import annotations

import asyncio
import contextlib
import errno
import fcntl
import ipaddress
import logging
import os
import socket
import struct
import termios
import time
import tty
from typing import Any, NamedTuple

from ibsmc_offboard.errors import LinkError, UsageError
from ibsmc_offboard.mavlink.transport import (
    Address,
    Link,
    UdpLinkBase,
    UdpProtocol,
    socket_family,
)

log = logging.getLogger(__name__)

#: PX4 waits this long before adopting a non-localhost partner (MavlinkReceiver::run).
PX4_PARTNER_DELAY_S = 3.0
#: Linux's SO_TIMESTAMPNS (asm-generic/socket.h; Python's socket module does not name it)
#: and room for its struct timespec in recvmsg's ancillary data
_SO_TIMESTAMPNS = 35
_CMSG_TIMESPEC = socket.CMSG_SPACE(16)


# ----------------------------------------------------------------------------- UDP


def _is_loopback(host: str) -> bool:
    try:
        return ipaddress.ip_address(host).is_loopback
    except ValueError:
        return host == "localhost"


class UdpPeerEndpoint(UdpLinkBase):
    """A PX4 SITL style UDP endpoint, for the mock autopilot.

    Binds ``host:bind_port`` (default 127.0.0.1) and sends to ``default_remote`` until a
    partner is known. The first datagram received sets the partner at once when the
    current partner is a loopback address, otherwise only once ``partner_delay_s`` (3 s,
    PX4 ``MavlinkReceiver::run``) has passed since open; before that, datagrams are dropped
    (PX4 accepts messages only once the partner is initialised). The partner is then kept
    for the life of the endpoint; datagrams from other addresses are still received (PX4
    parses everything on its socket) and counted in ``stats.foreign_in``.

    Example (PX4 instance 0's offboard link): ``UdpPeerEndpoint(14580, ("127.0.0.1", 14540))``.
    """

    def __init__(self, bind_port: int, default_remote: Address | None = ("127.0.0.1", 14540),
                 host: str = "127.0.0.1", *, partner_delay_s: float = PX4_PARTNER_DELAY_S,
                 **kw: Any) -> None:
        super().__init__(f"udp-peer://{host}:{bind_port}", **kw)
        if not 0 <= bind_port <= 65535:
            raise UsageError(f"UdpPeerEndpoint: bind port {bind_port} is outside 0..65535")
        self.host = host
        self.bind_port = bind_port
        self.default_remote = default_remote
        self.partner_delay_s = partner_delay_s
        self._peer = default_remote
        self.partner_initialized = False
        self._opened_at = 0.0
        self._sock: socket.socket | None = None
        self._stamped = False

    async def _open(self) -> None:
        loop = asyncio.get_running_loop()
        sock = socket.socket(socket_family(self.host), socket.SOCK_DGRAM)
        try:
            sock.setblocking(False)
            # the socket holds what arrives while a physics step runs (the mock reads it
            # before every step): room for the recv() budget, as the inbox has, so that a
            # burst is not lost in the kernel (SO_RCVBUFFORCE needs CAP_NET_ADMIN; else
            # SO_RCVBUF, which the kernel caps at net.core.rmem_max)
            for opt in (getattr(socket, "SO_RCVBUFFORCE", None), socket.SO_RCVBUF):
                if opt is None:
                    continue
                try:
                    sock.setsockopt(socket.SOL_SOCKET, opt, self._inbox.limit)
                    break
                except OSError:
                    continue
            sock.bind((self.host, self.bind_port))
            transport, _ = await loop.create_datagram_endpoint(
                lambda: UdpProtocol(self), sock=sock)
        except OSError as exc:
            sock.close()
            raise LinkError(f"{self.name}: cannot bind: {exc.strerror or exc}") from exc
        self._sock = sock
        self._transport = transport
        self._opened_at = loop.time()
        # the kernel's receive time of each datagram (Linux): how long it waited for us
        try:
            sock.setsockopt(socket.SOL_SOCKET, _SO_TIMESTAMPNS, 1)
            self._stamped = True
        except OSError:
            self._stamped = False

    def poll(self, limit: int = 256) -> int:
        """Read up to ``limit`` datagrams waiting in the socket now, without the event
        loop (queued for :meth:`take_all` as if the loop had read them, with the kernel's
        receive time as their arrival where the kernel gives it). The mock reads its
        sockets so before every physics step: what it acts on at a vehicle time is what
        had arrived by then, however busy the host or its event loop."""
        sock = self._sock
        if sock is None or self._closed:
            return 0
        n = 0
        while n < limit:
            try:
                if self._stamped:
                    data, anc, _, addr = sock.recvmsg(65536, _CMSG_TIMESPEC)
                else:
                    data, addr = sock.recvfrom(65536)
                    anc = []
            except (BlockingIOError, InterruptedError):
                break
            except OSError:              # e.g. ECONNREFUSED from an earlier send's ICMP
                self.stats.errors += 1
                n += 1
                continue
            n += 1
            arrival = None
            for level, kind, raw in anc:
                if level == socket.SOL_SOCKET and kind == _SO_TIMESTAMPNS and len(raw) >= 16:
                    sec, nsec = struct.unpack_from("qq", raw)
                    waited = time.time() - (sec + nsec * 1e-9)
                    arrival = time.monotonic() - max(0.0, waited)
            self._datagram(data, (str(addr[0]), int(addr[1])), arrival)
        return n

    def _datagram(self, data: bytes, addr: Address, arrival: float | None = None) -> None:
        if not self.partner_initialized:
            current = self._peer
            waited = asyncio.get_running_loop().time() - self._opened_at
            if current is None or _is_loopback(current[0]) or waited > self.partner_delay_s:
                if addr != current:
                    self.stats.peer_changes += 1
                self._peer = addr
                self.partner_initialized = True
                log.debug("%s: partner is now %s:%d", self.name, addr[0], addr[1])
            else:
                self.stats.drops_in += 1
                return
        elif addr != self._peer:
            self.stats.foreign_in += 1
        self._received(data, droppable=True, arrival=arrival)


#: The name docs/contracts.md first gave this endpoint.
UdpServerEndpoint = UdpPeerEndpoint


# --------------------------------------------------------------------------------- pty


class PtyPair(NamedTuple):
    """A pseudo-terminal: the mock holds ``master_fd``, a client opens ``slave_path``.

    ``keeper_fd`` is a raw-mode descriptor on the slave side that we keep open so that
    the master neither reads EIO nor spins on HUP while no client has the slave open, and
    so the raw settings (no echo, no CR/LF translation) persist. Close with
    :func:`close_pty_pair`.
    """

    master_fd: int
    slave_path: str
    keeper_fd: int


def open_pty_pair() -> PtyPair:
    """Create a raw pty for a serial-like link: ``master_fd, slave_path, _ = open_pty_pair()``."""
    master_fd, slave_fd = os.openpty()
    tty.setraw(slave_fd, termios.TCSANOW)
    attrs = termios.tcgetattr(slave_fd)
    attrs[3] &= ~(termios.ECHO | termios.ECHONL | termios.ICANON | termios.ISIG | termios.IEXTEN)
    termios.tcsetattr(slave_fd, termios.TCSANOW, attrs)
    os.set_blocking(master_fd, False)
    return PtyPair(master_fd, os.ttyname(slave_fd), slave_fd)


def close_pty_pair(pair: PtyPair) -> None:
    for fd in (pair.keeper_fd, pair.master_fd):
        with contextlib.suppress(OSError):
            os.close(fd)


class PtyMasterLink(Link):
    """The master side of a pty as a link (the mock's end of a simulated serial port).

    Non-blocking reads with ``loop.add_reader``; writes that do not fit are buffered up to
    ``send_limit`` bytes and flushed with ``add_writer``; beyond that send() drops.
    The link does not own the fd unless ``owns_fd`` is set (then close() closes it).

    With ``exclusive_fd`` (a descriptor of the slave side, e.g. :class:`PtyPair`'s
    ``keeper_fd``) the slave is put in exclusive mode (``TIOCEXCL``) as soon as a client
    has spoken on it, so a second opener gets EBUSY instead of sharing (and splitting) the
    client's byte stream, as a serial port opened exclusively does; after
    ``release_after_s`` without a byte from the client the mode is lifted (``TIOCNXCL``)
    so that the next client can open it. (The kernel lets a process with CAP_SYS_ADMIN,
    such as root, open an exclusive tty all the same.)
    """

    def __init__(self, master_fd: int, name: str = "pty", *, owns_fd: bool = False,
                 exclusive_fd: int | None = None, release_after_s: float = 5.0,
                 **kw: Any) -> None:
        super().__init__(name, **kw)
        self.fd = master_fd
        self.owns_fd = owns_fd
        self.exclusive_fd = exclusive_fd
        self.release_after_s = release_after_s
        self.exclusive = False
        self._last_rx_wall = 0.0
        self._out = bytearray()
        self._loop: asyncio.AbstractEventLoop | None = None
        self._writing = False
        self._reading = False

    @property
    def peer(self) -> str:
        return self.name

    async def _open(self) -> None:
        self._loop = asyncio.get_running_loop()
        os.set_blocking(self.fd, False)
        self._loop.add_reader(self.fd, self._readable)
        self._reading = True

    def _readable(self) -> None:
        try:
            data = os.read(self.fd, 65536)
        except BlockingIOError:
            return
        except OSError as exc:
            if exc.errno == errno.EIO:  # no slave open (keeper closed): treat as hang-up
                self._stop_reading()
                self._lost("pty hung up")
                return
            self.stats.errors += 1
            self._stop_reading()
            self._lost(f"pty read failed: {exc.strerror or exc}")
            return
        if not data:
            self._stop_reading()
            self._lost("pty closed")
            return
        self._last_rx_wall = time.monotonic()
        if self.exclusive_fd is not None and not self.exclusive:
            self._set_exclusive(True)
        self._received(data, droppable=False)
        if self._inbox.full():
            self._stop_reading()

    def _stop_reading(self) -> None:
        if self._reading and self._loop is not None:
            self._loop.remove_reader(self.fd)
            self._reading = False

    def _after_get(self) -> None:
        if not self._reading and not self._closed and self._loop is not None \
                and self._inbox.size < self._inbox.limit // 2:
            self._loop.add_reader(self.fd, self._readable)
            self._reading = True

    def _set_exclusive(self, on: bool) -> None:
        assert self.exclusive_fd is not None
        try:
            fcntl.ioctl(self.exclusive_fd, termios.TIOCEXCL if on else termios.TIOCNXCL)
        except OSError:
            self.stats.errors += 1
            return
        self.exclusive = on

    def _send(self, data: bytes) -> bool:
        if self.exclusive and time.monotonic() - self._last_rx_wall > self.release_after_s:
            self._set_exclusive(False)          # the client has gone quiet: let the next in
        if len(self._out) + len(data) > self.send_limit:
            return False
        if not self._out:
            try:
                n = os.write(self.fd, data)
            except BlockingIOError:
                n = 0
            except OSError:
                self.stats.errors += 1
                return False
            data = data[n:]
        if data:
            self._out += data
            if not self._writing and self._loop is not None:
                self._loop.add_writer(self.fd, self._writable)
                self._writing = True
        return True

    def _writable(self) -> None:
        try:
            n = os.write(self.fd, self._out)
        except BlockingIOError:
            return
        except OSError:
            self.stats.errors += 1
            n = len(self._out)
        del self._out[:n]
        if not self._out and self._loop is not None:
            self._loop.remove_writer(self.fd)
            self._writing = False

    async def _close(self) -> None:
        self._stop_reading()
        if self._writing and self._loop is not None:
            self._loop.remove_writer(self.fd)
            self._writing = False
        if self.owns_fd:
            with contextlib.suppress(OSError):
                os.close(self.fd)

