"""Transports over real sockets and a real pty on 127.0.0.1 (ephemeral ports only)."""

from __future__ import annotations

import asyncio
import errno
import os
import socket
import time
from collections.abc import Awaitable, Callable
from typing import Any

import pytest

from ibsmc_offboard.errors import LinkError, UsageError
from ibsmc_offboard.mavlink.codec import MavCodec
from ibsmc_offboard.mavlink.transport import (
    Endpoint,
    Link,
    TcpServerEndpoint,
    Transport,
    open_link,
    parse_url,
)
from sitl_mock.serverlinks import PtyMasterLink, UdpPeerEndpoint, close_pty_pair, open_pty_pair

LOCAL = "127.0.0.1"


def run(coro_fn: Callable[[], Awaitable[Any]], timeout: float = 10.0) -> Any:
    async def main() -> Any:
        return await asyncio.wait_for(coro_fn(), timeout)

    return asyncio.run(main())


def heartbeat_bytes(codec: MavCodec) -> bytes:
    return codec.encode(codec.mav.heartbeat_encode(6, 8, 0, 0, 4))


# ------------------------------------------------------------------ URL parsing


@pytest.mark.parametrize("url, expected", [
    ("udp://:14540", Endpoint("udp", "", 14540, url="udp://:14540")),
    ("udp://0.0.0.0:14540", Endpoint("udp", "", 14540, url="udp://0.0.0.0:14540")),
    ("udpin://127.0.0.1:14540", Endpoint("udp", "127.0.0.1", 14540,
                                         url="udpin://127.0.0.1:14540")),
    ("udp://localhost:0", Endpoint("udp", "127.0.0.1", 0, url="udp://localhost:0")),
    ("udpout://127.0.0.1:14580", Endpoint("udpout", "127.0.0.1", 14580,
                                          url="udpout://127.0.0.1:14580")),
    ("udpout://vehicle.local:14580", Endpoint("udpout", "vehicle.local", 14580,
                                              url="udpout://vehicle.local:14580")),
    ("tcp://127.0.0.1:5760", Endpoint("tcp", "127.0.0.1", 5760, url="tcp://127.0.0.1:5760")),
    ("tcpserver://:5760", Endpoint("tcpserver", "", 5760, url="tcpserver://:5760")),
    ("serial:///dev/ttyACM0:57600", Endpoint("serial", device="/dev/ttyACM0", baud=57600,
                                             url="serial:///dev/ttyACM0:57600")),
    ("serial:///dev/pts/5:921600", Endpoint("serial", device="/dev/pts/5", baud=921600,
                                            url="serial:///dev/pts/5:921600")),
    ("serial:///dev/ttyUSB0", Endpoint("serial", device="/dev/ttyUSB0", baud=57600,
                                       url="serial:///dev/ttyUSB0")),
    ("udp://[::1]:14540", Endpoint("udp", "::1", 14540, url="udp://[::1]:14540")),
])
def test_parse_good_urls(url: str, expected: Endpoint) -> None:
    assert parse_url(url) == expected


@pytest.mark.parametrize("url, fragment", [
    ("", "empty"),
    ("14540", "scheme"),
    ("http://:14540", "unknown scheme 'http'"),
    ("udp://:70000", "port 70000 is outside 0..65535"),
    ("udpout://127.0.0.1:0", "port 0 is outside 1..65535"),
    ("tcp://127.0.0.1:-1", "not a number"),
    ("udp://:port", "not a number"),
    ("udp://127.0.0.1", "missing :port"),
    ("udpout://:14540", "a host is required"),
    ("udp://example.com:14540", "not an IP address to listen on"),
    ("tcp://bad_host!:5760", "not a host name"),
    ("udp://:14540/extra", "nothing after it"),
    ("serial://", "missing device path"),
    ("serial:///dev/ttyACM0:0", "baud 0 is outside"),
    ("serial:///dev/ttyACM0:9000000", "baud 9000000 is outside"),
    ("serial:///dev/ttyACM0:fast", "baud 'fast' is not a number"),
    ("serial://ttyACM0:57600", "absolute path"),
])
def test_parse_bad_urls(url: str, fragment: str) -> None:
    with pytest.raises(UsageError) as info:
        parse_url(url)
    text = str(info.value)
    assert fragment in text
    assert "\n" not in text
    if url:
        assert repr(url) in text  # the message names the URL


def test_bad_url_is_a_value_error_with_exit_code_2() -> None:
    with pytest.raises(ValueError) as info:
        parse_url("udp://:99999")
    assert isinstance(info.value, UsageError) and info.value.exit_code == 2


# ---------------------------------------------------------------------------- UDP


def test_udp_listen_round_trip_with_mavutil_peer() -> None:
    """Our udp:// listener against pymavlink's mavutil on the other end, both directions."""
    from pymavlink import mavutil

    async def body() -> None:
        async with await open_link("udp://127.0.0.1:0") as link:
            assert isinstance(link, Transport)
            port = link.local_address[1]  # type: ignore[index]
            assert link.peer is None
            ours = MavCodec(255, 190)
            link.send(heartbeat_bytes(ours))  # peer unknown: dropped and counted
            assert link.stats.drops_out == 1

            other = mavutil.mavlink_connection(f"udpout:{LOCAL}:{port}", source_system=1,
                                               source_component=1)
            try:
                other.mav.heartbeat_send(2, 12, 81, 65536, 3)
                data = await link.recv()
                msgs = ours.decode(data)
                assert [m.get_type() for m in msgs] == ["HEARTBEAT"]
                assert msgs[0].autopilot == 12 and msgs[0].get_srcSystem() == 1
                assert link.peer is not None and link.peer[0] == LOCAL

                link.send(ours.encode(ours.mav.command_long_encode(
                    1, 1, 400, 0, 1, 0, 0, 0, 0, 0, 0)))
                got = None
                for _ in range(200):
                    got = other.recv_match(type="COMMAND_LONG", blocking=False)
                    if got is not None:
                        break
                    await asyncio.sleep(0.01)
                assert got is not None and got.command == 400 and got.param1 == 1
                assert got.get_srcSystem() == 255
            finally:
                other.close()
            assert link.stats.datagrams_in == 1 and link.stats.datagrams_out == 1
            assert link.stats.bytes_out > 0 and link.stats.bytes_in > 0

    run(body)


def test_udpout_round_trip_with_mavutil_listener() -> None:
    from pymavlink import mavutil

    async def body() -> None:
        other = mavutil.mavlink_connection(f"udpin:{LOCAL}:0", source_system=1,
                                           source_component=1)
        try:
            port = other.port.getsockname()[1]
            async with await open_link(f"udpout://{LOCAL}:{port}") as link:
                assert link.peer == (LOCAL, port)
                ours = MavCodec(255, 190)
                link.send(heartbeat_bytes(ours))
                hb = None
                for _ in range(200):
                    hb = other.recv_match(type="HEARTBEAT", blocking=False)
                    if hb is not None:
                        break
                    await asyncio.sleep(0.01)
                assert hb is not None and hb.type == 6 and hb.get_srcSystem() == 255
                # mavutil replies to the address it last heard from: our ephemeral port
                other.mav.heartbeat_send(2, 12, 29, 50593792, 3)
                msgs = ours.decode(await link.recv())
                assert msgs[0].custom_mode == 50593792
        finally:
            other.close()

    run(body)


def test_udpout_ignores_datagrams_from_strangers() -> None:
    async def body() -> None:
        server = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        stranger = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        server.bind((LOCAL, 0))
        try:
            async with await open_link(f"udpout://{LOCAL}:{server.getsockname()[1]}") as link:
                link.send(b"hello")
                data, addr = server.recvfrom(100)
                assert data == b"hello"
                stranger.sendto(b"intruder", addr)
                server.sendto(b"reply", addr)
                assert await link.recv() == b"reply"
                await asyncio.sleep(0.05)
                assert link.stats.datagrams_in == 1
        finally:
            server.close()
            stranger.close()

    run(body)


def test_udp_listen_replies_to_the_peer_last_heard() -> None:
    async def body() -> None:
        async with await open_link("udp://127.0.0.1:0") as link:
            addr = link.local_address
            assert isinstance(addr, tuple)
            a = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
            b = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
            a.bind((LOCAL, 0))
            b.bind((LOCAL, 0))
            a.settimeout(2)
            b.settimeout(2)
            try:
                a.sendto(b"from a", addr)
                assert await link.recv() == b"from a"
                link.send(b"to a")
                assert a.recvfrom(100)[0] == b"to a"
                b.sendto(b"from b", addr)
                assert await link.recv() == b"from b"
                assert link.peer == b.getsockname()
                link.send(b"to b")
                assert b.recvfrom(100)[0] == b"to b"
                assert link.stats.peer_changes == 1
            finally:
                a.close()
                b.close()

    run(body)


def test_udp_peer_endpoint_switches_to_first_peer_heard() -> None:
    """PX4 SITL rule: default remote until the first datagram, then that peer for good."""

    async def body() -> None:
        default = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        client = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        late = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        for s in (default, client, late):
            s.bind((LOCAL, 0))
            s.settimeout(2)
        try:
            ep = UdpPeerEndpoint(0, default_remote=default.getsockname())
            assert ep.peer == default.getsockname()  # nothing is opened in __init__
            async with ep:
                here = ep.local_address
                assert here is not None and here[0] == LOCAL and here[1] != 0
                ep.send(b"hb1")
                assert default.recvfrom(100)[0] == b"hb1"   # before any peer: default remote
                assert not ep.partner_initialized

                client.sendto(b"hello", here)
                assert await ep.recv() == b"hello"
                assert ep.partner_initialized and ep.peer == client.getsockname()
                ep.send(b"hb2")
                assert client.recvfrom(100)[0] == b"hb2"

                late.sendto(b"other", here)              # still received (PX4 parses it) ...
                assert await ep.recv() == b"other"
                ep.send(b"hb3")                          # ... but replies stay with the partner
                assert client.recvfrom(100)[0] == b"hb3"
                assert ep.stats.foreign_in == 1 and ep.stats.peer_changes == 1
                default.settimeout(0.05)
                with pytest.raises(socket.timeout):
                    default.recvfrom(100)
        finally:
            for s in (default, client, late):
                s.close()

    run(body)


def test_udp_peer_endpoint_with_remote_elsewhere_waits_before_adopting() -> None:
    """A non-loopback default partner is replaced only after partner_delay_s (PX4: 3 s)."""

    async def body() -> None:
        client = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        client.bind((LOCAL, 0))
        try:
            async with UdpPeerEndpoint(0, default_remote=("192.0.2.1", 14540),
                                       partner_delay_s=0.2) as ep:
                here = ep.local_address
                assert here is not None
                client.sendto(b"too early", here)
                await asyncio.sleep(0.05)
                assert not ep.partner_initialized and ep.stats.drops_in == 1
                await asyncio.sleep(0.2)
                client.sendto(b"now", here)
                assert await ep.recv() == b"now"
                assert ep.peer == client.getsockname()
        finally:
            client.close()

    run(body)


def test_send_never_blocks_and_counts_drops_when_buffer_full() -> None:
    async def body() -> None:
        sink = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        sink.bind((LOCAL, 0))
        try:
            async with await open_link(f"udpout://{LOCAL}:{sink.getsockname()[1]}",
                                       send_limit=1) as link:
                t0 = time.perf_counter()
                for _ in range(5000):
                    link.send(b"x" * 200)
                elapsed = time.perf_counter() - t0
                assert elapsed < 1.0
                st = link.stats
                assert st.datagrams_out + st.drops_out == 5000
                assert st.datagrams_out > 0
        finally:
            sink.close()

    run(body)


def test_recv_raises_link_error_after_close() -> None:
    async def body() -> None:
        link = await open_link("udp://127.0.0.1:0")
        waiter = asyncio.ensure_future(link.recv())
        await asyncio.sleep(0.01)
        await link.close()
        with pytest.raises(LinkError):
            await waiter
        with pytest.raises(LinkError):
            await link.recv()
        link.send(b"late")  # no exception
        assert link.stats.drops_out == 1

    run(body)


def test_listen_on_a_port_in_use_is_a_link_error() -> None:
    async def body() -> None:
        async with await open_link("udp://127.0.0.1:0") as first:
            port = first.local_address[1]  # type: ignore[index]
            with pytest.raises(LinkError, match="cannot listen"):
                await open_link(f"udp://127.0.0.1:{port}")

    run(body)


# ---------------------------------------------------------------------------- TCP


def test_tcp_frames_split_across_writes_are_reassembled() -> None:
    async def body() -> None:
        received = bytearray()
        writer_box: list[asyncio.StreamWriter] = []

        async def handle(reader: asyncio.StreamReader, writer: asyncio.StreamWriter) -> None:
            writer_box.append(writer)
            while chunk := await reader.read(1000):
                received.extend(chunk)

        server = await asyncio.start_server(handle, LOCAL, 0)
        port = server.sockets[0].getsockname()[1]
        vehicle = MavCodec(1, 1)
        frames = [vehicle.encode(vehicle.mav.attitude_encode(i, 0.1 * i, 0.2, 0.3, 0, 0, 0))
                  for i in range(20)]
        blob = b"".join(frames)
        try:
            async with await open_link(f"tcp://{LOCAL}:{port}") as link:
                for _ in range(100):
                    if writer_box:
                        break
                    await asyncio.sleep(0.01)
                w = writer_box[0]
                # write in awkward pieces, 7 bytes at a time, with pauses to defeat coalescing
                for i in range(0, len(blob), 7):
                    w.write(blob[i:i + 7])
                    await w.drain()
                    if i % 70 == 0:
                        await asyncio.sleep(0.001)
                ours = MavCodec(255, 190)
                got: list[Any] = []
                while len(got) < 20:
                    got.extend(ours.decode(await link.recv()))
                assert [m.time_boot_ms for m in got] == list(range(20))
                assert link.stats.datagrams_in > 1  # it really arrived in several reads
                link.send(heartbeat_bytes(ours))
                for _ in range(100):
                    if received:
                        break
                    await asyncio.sleep(0.01)
                assert MavCodec(1, 1).decode(bytes(received))[0].get_type() == "HEARTBEAT"
                w.close()
                with pytest.raises(LinkError, match="closed by peer"):
                    while True:
                        await link.recv()
        finally:
            server.close()
            await server.wait_closed()

    run(body)


def test_tcp_connect_refused_is_a_link_error() -> None:
    async def body() -> None:
        s = socket.socket()
        s.bind((LOCAL, 0))
        port = s.getsockname()[1]
        s.close()  # nothing listens there now
        with pytest.raises(LinkError, match="cannot connect"):
            await open_link(f"tcp://{LOCAL}:{port}")

    run(body)


def test_tcpserver_endpoint_with_our_tcp_client() -> None:
    async def body() -> None:
        async with TcpServerEndpoint(0) as server:
            port = server.local_address[1]  # type: ignore[index]
            server.send(b"nobody")  # no client yet
            assert server.stats.drops_out == 1
            async with await open_link(f"tcp://{LOCAL}:{port}") as client:
                client.send(b"ping")
                assert await server.recv() == b"ping"
                server.send(b"pong")
                assert await client.recv() == b"pong"
            # the client left; a new one replaces it and recv() keeps working
            async with await open_link(f"tcp://{LOCAL}:{port}") as client2:
                client2.send(b"again")
                assert await server.recv() == b"again"
                assert server.clients_accepted == 2

    run(body)


def test_tcpserver_keeps_its_client_and_refuses_a_second() -> None:
    """A stranger connecting while the client talks is refused; the client keeps the
    link. Once the client has been silent for ``takeover_after_s`` a newcomer gets it."""

    async def body() -> None:
        async with TcpServerEndpoint(0, takeover_after_s=0.5) as server:
            port = server.local_address[1]  # type: ignore[index]
            async with await open_link(f"tcp://{LOCAL}:{port}") as first:
                first.send(b"one")
                assert await server.recv() == b"one"
                async with await open_link(f"tcp://{LOCAL}:{port}") as second:
                    second.send(b"take over")
                    with pytest.raises(LinkError):         # closed by the server
                        await asyncio.wait_for(second.recv(), 2.0)
                    assert server.clients_refused == 1
                    server.send(b"still yours")
                    assert await first.recv() == b"still yours"
                    first.send(b"two")
                    assert await server.recv() == b"two"
                await asyncio.sleep(0.7)          # the first client goes quiet
                async with await open_link(f"tcp://{LOCAL}:{port}") as third:
                    third.send(b"three")
                    assert await server.recv() == b"three"
                    assert server.clients_accepted == 2

    run(body)


def test_pty_made_exclusive_once_its_client_spoke() -> None:
    """TIOCEXCL on the slave after the first byte from the client: a second opener (not
    root: the kernel lets CAP_SYS_ADMIN through) gets EBUSY; after the client's silence
    the next one may open it."""

    def open_as_nobody(path: str) -> int:
        pid = os.fork()
        if pid == 0:                      # child: drop root, try to open the tty
            code = 0
            try:
                os.setgid(65534)
                os.setuid(65534)
                os.close(os.open(path, os.O_RDWR | os.O_NOCTTY | os.O_NONBLOCK))
            except OSError as exc:
                code = exc.errno or 1
            os._exit(code)
        _, status = os.waitpid(pid, 0)
        return os.waitstatus_to_exitcode(status)

    async def body() -> None:
        pair = open_pty_pair()
        try:
            os.chmod(pair.slave_path, 0o666)      # let an unprivileged opener try
            async with PtyMasterLink(pair.master_fd, exclusive_fd=pair.keeper_fd,
                                     release_after_s=0.5) as master:
                if os.geteuid() == 0:
                    assert open_as_nobody(pair.slave_path) == 0     # free before
                fd = os.open(pair.slave_path, os.O_RDWR | os.O_NOCTTY)
                try:
                    os.write(fd, b"hello")
                    assert await master.recv() == b"hello"
                    assert master.exclusive
                    if os.geteuid() == 0:
                        assert open_as_nobody(pair.slave_path) == errno.EBUSY
                    else:
                        with pytest.raises(OSError) as err:
                            os.open(pair.slave_path, os.O_RDWR | os.O_NOCTTY)
                        assert err.value.errno == errno.EBUSY
                    await asyncio.sleep(0.7)
                    master.send(b"x")          # the link notices the silence
                    assert not master.exclusive
                    if os.geteuid() == 0:
                        assert open_as_nobody(pair.slave_path) == 0
                finally:
                    os.close(fd)
        finally:
            close_pty_pair(pair)

    run(body)


# ------------------------------------------------------------------------ serial/pty


def test_pty_serial_round_trip() -> None:
    """The mock's pty master vs our serial:// client (pyserial-asyncio) on the slave."""

    async def body() -> None:
        pair = open_pty_pair()
        try:
            assert pair.slave_path.startswith("/dev/")
            async with PtyMasterLink(pair.master_fd) as master, \
                    await open_link(f"serial://{pair.slave_path}:115200") as client:
                assert client.peer == pair.slave_path
                vehicle, gcs = MavCodec(1, 1), MavCodec(255, 190)
                for i in range(50):
                    master.send(vehicle.encode(vehicle.mav.attitude_encode(i, 0, 0, 0, 0, 0, 0)))
                got: list[Any] = []
                while len(got) < 50:
                    got.extend(gcs.decode(await client.recv()))
                assert [m.time_boot_ms for m in got] == list(range(50))
                client.send(heartbeat_bytes(gcs))
                hb = vehicle.decode(await master.recv())
                assert hb[0].get_type() == "HEARTBEAT" and hb[0].get_srcSystem() == 255
                # raw mode: nothing we wrote came back to us as an echo
                assert vehicle.stats.received == 1
        finally:
            close_pty_pair(pair)

    run(body)


def test_serial_open_failure_is_a_link_error(tmp_path: Any) -> None:
    missing = os.path.join(str(tmp_path), "no-such-tty")

    async def body() -> None:
        with pytest.raises(LinkError, match="cannot open"):
            await open_link(f"serial://{missing}:57600")

    run(body)


def test_link_is_usable_as_protocol_type() -> None:
    link: Link = UdpPeerEndpoint(0)
    assert isinstance(link, Transport)
    assert link.datagram and not TcpServerEndpoint(0).datagram
    assert "UdpPeerEndpoint" in repr(link)
