"""Link URLs as MAVSDK writes them, parsed into an :class:`Endpoint` (the links that
open them are :mod:`ibsmc_offboard.mavlink.transport`'s)::

    udp://:14540              listen on every interface, reply to the peer last heard
    udp://127.0.0.1:14540     listen on that address only (udpin:// is a synonym)
    udpout://host:port        send to host:port from an ephemeral port, receive its replies
    tcp://host:port           TCP client
    tcpserver://:port         TCP server, one client at a time (the newest wins)
    serial:///dev/ttyACM0:57600   serial port (pyserial-asyncio); a pty path works too

A bad URL is a :class:`~ibsmc_offboard.errors.UsageError` of one line naming it.
"""

from __future__ import annotations

import ipaddress
import re
from dataclasses import dataclass
from typing import Any, Literal

from ibsmc_offboard.errors import UsageError

Scheme = Literal["udp", "udpout", "tcp", "tcpserver", "serial"]

DEFAULT_BAUD = 57600  # MAVSDK's default and SiK radios' default
MIN_BAUD = 50
MAX_BAUD = 4_000_000


@dataclass(frozen=True)
class Endpoint:
    """A parsed link URL. ``host`` "" means every interface (listening schemes only).

    ``port`` 0 on a listening scheme (``udp``, ``tcpserver``) asks the OS for an ephemeral
    port (tests use it; read the bound port from ``Link.local_address``).
    """

    scheme: Scheme
    host: str = ""
    port: int = 0
    device: str = ""
    baud: int = 0
    url: str = ""

    @property
    def listening(self) -> bool:
        return self.scheme in ("udp", "tcpserver")

    def __str__(self) -> str:
        return self.url or self.scheme


_SCHEMES: dict[str, Scheme] = {
    "udp": "udp",
    "udpin": "udp",
    "udpout": "udpout",
    "tcp": "tcp",
    "tcpout": "tcp",
    "tcpserver": "tcpserver",
    "tcpin": "tcpserver",
    "serial": "serial",
}

_HOST_RE = re.compile(r"^[A-Za-z0-9]([A-Za-z0-9\-.]*[A-Za-z0-9])?$")


def _bad(url: str, what: str) -> UsageError:
    return UsageError(f"bad link URL {url!r}: {what}")


def _parse_port(url: str, text: str, *, allow_zero: bool) -> int:
    if not (text.isascii() and text.isdigit()):     # "¹" is a digit to isdigit(), not int()
        return _raise(_bad(url, f"port {text!r} is not a number"))
    port = int(text)
    low = 0 if allow_zero else 1
    if not low <= port <= 65535:
        return _raise(_bad(url, f"port {port} is outside {low}..65535"))
    return port


def _raise(err: Exception) -> Any:
    raise err


def _parse_host(url: str, text: str, *, listening: bool) -> str:
    if text.startswith("[") and text.endswith("]"):
        text = text[1:-1]
        try:
            ipaddress.IPv6Address(text)
        except ValueError:
            _raise(_bad(url, f"{text!r} is not an IPv6 address"))
        return text
    if text == "":
        if listening:
            return ""
        _raise(_bad(url, "a host is required (e.g. 127.0.0.1)"))
    if listening:
        # a local address to bind: an IP literal (or localhost), never a name to resolve
        if text == "localhost":
            return "127.0.0.1"
        try:
            ipaddress.ip_address(text)
        except ValueError:
            _raise(_bad(url, f"{text!r} is not an IP address to listen on"))
        return text
    try:
        ipaddress.ip_address(text)
        return text
    except ValueError:
        pass
    if not _HOST_RE.match(text):
        _raise(_bad(url, f"{text!r} is not a host name or IP address"))
    # what the resolver will be handed: labels of 1..63 characters, 253 in all (RFC 1035;
    # "a..b" would end in a UnicodeError from the IDNA codec)
    try:
        encoded = text.encode("idna")
    except UnicodeError:
        encoded = b""
    if not encoded or len(encoded) > 253:
        _raise(_bad(url, f"{text!r} is not a host name (empty or over-long label)"))
    return text


def parse_url(url: str) -> Endpoint:
    """Parse a MAVSDK-style link URL; :class:`UsageError` (one line naming the URL) if bad."""
    if not isinstance(url, str) or not url.strip():
        raise UsageError(f"bad link URL {url!r}: empty")
    url = url.strip()
    if "://" not in url:
        raise _bad(url, "expected scheme://..., one of udp, udpout, tcp, tcpserver, serial")
    raw_scheme, rest = url.split("://", 1)
    scheme = _SCHEMES.get(raw_scheme.lower())
    if scheme is None:
        raise _bad(
            url,
            f"unknown scheme {raw_scheme!r} (use udp, udpin, udpout, tcp, tcpserver, serial)",
        )
    if scheme == "serial":
        return _parse_serial(url, rest)
    if "/" in rest or "?" in rest:
        raise _bad(url, "expected host:port with nothing after it")
    if ":" not in rest:
        raise _bad(url, "missing :port")
    host_text, port_text = rest.rsplit(":", 1)
    listening = scheme in ("udp", "tcpserver")
    port = _parse_port(url, port_text, allow_zero=listening)
    host = _parse_host(url, host_text, listening=listening)
    if host in ("0.0.0.0", "::"):
        host = ""
    return Endpoint(scheme=scheme, host=host, port=port, url=url)


def _parse_serial(url: str, rest: str) -> Endpoint:
    # serial:///dev/ttyACM0:57600 -> rest "/dev/ttyACM0:57600"; serial://COM3:57600 on Windows
    if not rest:
        raise _bad(url, "missing device path (e.g. serial:///dev/ttyACM0:57600)")
    device, baud = rest, DEFAULT_BAUD
    if ":" in rest:
        device, baud_text = rest.rsplit(":", 1)
        if not (baud_text.isascii() and baud_text.isdigit()):
            raise _bad(url, f"baud {baud_text!r} is not a number")
        baud = int(baud_text)
        if not MIN_BAUD <= baud <= MAX_BAUD:
            raise _bad(url, f"baud {baud} is outside {MIN_BAUD}..{MAX_BAUD}")
    if not device or device.endswith("/"):
        raise _bad(url, "missing device path (e.g. serial:///dev/ttyACM0:57600)")
    if not (device.startswith("/") or re.match(r"^COM\d+$", device, re.IGNORECASE)):
        raise _bad(url, f"device {device!r} must be an absolute path like /dev/ttyACM0")
    return Endpoint(scheme="serial", device=device, baud=baud, url=url)
