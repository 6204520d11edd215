"""The mock's MAVLink endpoints: a transport link, its codec, streams and link model.

Transports come from :mod:`sitl_mock.serverlinks`, on the project's one implementation of
links (:mod:`ibsmc_offboard.mavlink.transport`): :class:`UdpPeerEndpoint` behaves as PX4
SITL's UDP instances (bind
``14580+i``/``18570+i``, send to ``14540+i``/``14550`` until the first peer is heard, then
to it), :class:`TcpServerEndpoint` accepts one client at a time (a second one is refused while
the first is connected and talking), and a pseudo-terminal (:func:`open_pty_pair`) stands
in for a serial port (made exclusive, TIOCEXCL, once its client has spoken: a second
opener gets EBUSY).

Outgoing frames collect during a chunk of simulation and leave at its end, each in a
datagram of its own, as PX4 sends them (``Mavlink::send_finish`` in
src/modules/mavlink/mavlink_main.cpp, "send one MAVLink packet", called after every frame
by ``mavlink_end_uart_send``). Only the engaged lockstep link (the project's lockstep, not
PX4's) packs a tick's frames into datagrams of at most ``MTU`` bytes. With
a link model the frames first pass through its latency, loss and bandwidth, in vehicle
time; the receive direction likewise delays or loses whole messages.
"""

from __future__ import annotations

import logging
import time
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import numpy as np

from ibsmc_offboard.mavlink.codec import MavCodec
from ibsmc_offboard.mavlink.transport import Link

from .config import LinkSpec
from .linkmodel import LinkModel
from .streams import StreamState

log = logging.getLogger(__name__)

MTU = 1400                       # bytes per UDP datagram the mock sends at most
HEARTBEAT_TIMEOUT_S = 2.5        # PX4 TelemetryStatus HEARTBEAT_TIMEOUT_US
STATUSTEXT_MAX_AGE_S = 5.0       # PX4's STATUSTEXT stream drops older messages (wall s)


@dataclass
class EndpointStats:
    frames_in: int = 0
    frames_out: int = 0
    bad_frames: int = 0          # bad CRC, truncated, malformed
    unknown_ids: int = 0
    decode_errors: int = 0
    ignored: int = 0             # not for us (other system id / component)
    forwarded: int = 0
    fault_dropped_out: int = 0   # frames a link_drop fault swallowed (vehicle -> peer)
    fault_dropped_in: int = 0    # and (peer -> vehicle)
    bytes_in: int = 0            # as received (a radio's serial bytes, docs/reliability.md C8)
    bytes_out: int = 0           # as queued to send


class MavEndpoint:
    """One MAVLink link of the mock (offboard, gcs, tcp or serial)."""

    def __init__(self, name: str, link: Link, codec: MavCodec, rates: dict[str, float],
                 spec: LinkSpec | None, rng: np.random.Generator, *, datagram: bool,
                 forwarding: bool) -> None:
        self.name = name
        self.link = link
        self.codec = codec
        #: the clock of the heartbeat rule (the simulator sets it: sitl_mock.sim)
        self.link_clock: Callable[[], float] = time.monotonic
        # a radio-like link (baud set): PX4 uses half the baud rate as its data rate
        # (MAV_x_RATE 0) and slows its streams to fit it
        datarate = spec.baud / 10.0 / 2.0 if spec is not None and spec.baud > 0 else 0.0
        self.streams = StreamState(rates, datarate=datarate)
        self.tx = LinkModel(spec, rng) if spec is not None and spec.active else None
        self.rx = LinkModel(spec, rng) if spec is not None and spec.active else None
        self.link_spec = spec
        self._rng = rng
        # link_drop faults: nothing passes either way while blocked_from <= t < blocked_until
        self.blocked_from = self.blocked_until = -1.0
        self.datagram = datagram
        self.forwarding = forwarding
        self.stats = EndpointStats()
        self._out: list[bytes] = []
        #: the engaged lockstep link (sitl_mock.sim): what the steps send waits for the
        #: next tick's wait (:meth:`flush` with ``force``), one datagram a tick, not one a
        #: step; only without a link model (whose in-flight frames a flush judges)
        self.deferred = False
        # wall-clock time of the last GCS / onboard-computer HEARTBEAT: clients beat at 1 Hz
        # of wall time whatever --speed is, so liveness is judged on the wall clock
        self.gcs_heartbeat_wall = -1e9
        self.texts: deque[tuple[float, int, str]] = deque(maxlen=8)   # ORB queue of 8
        self.param_queue: deque[int] = deque()

    # ------------------------------------------------------------------ sending

    def send(self, msg: Any, t: float) -> float | None:
        """Encode with this link's sequence and queue it (through the link model); the
        vehicle time it reaches the peer, or None when it is lost on the way."""
        frame = self.codec.encode(msg)
        return self.send_frame(frame, t)

    # ------------------------------------------------------------------- faults

    def block(self, t0: float, t1: float) -> None:
        """A link drop: nothing gets through, either way, in vehicle time [t0, t1)."""
        self.blocked_from, self.blocked_until = t0, t1

    def blocked(self, t: float) -> bool:
        return self.blocked_from <= t < self.blocked_until

    def set_link_spec(self, spec: LinkSpec) -> None:
        """New impairments from now on (the link model is created on first use)."""
        self.link_spec = spec
        if self.tx is None or self.rx is None:
            self.tx = LinkModel(spec, self._rng)
            self.rx = LinkModel(spec, self._rng)
        else:
            self.tx.set_spec(spec)
            self.rx.set_spec(spec)

    def send_now(self, msg: Any) -> None:
        """Encode and hand to the transport at once, outside vehicle time and the link
        model (the lockstep's hello, sent while vehicle time stands at 0)."""
        frame = self.codec.encode(msg)
        self.stats.frames_out += 1
        self.stats.bytes_out += len(frame)
        self.link.send(frame)

    def send_frame(self, frame: bytes, t: float) -> float | None:
        self.stats.frames_out += 1
        self.stats.bytes_out += len(frame)
        if t < self.blocked_until and self.blocked(t):
            self.stats.fault_dropped_out += 1
            return None
        if self.tx is not None:
            return self.tx.submit(t, frame)
        self._out.append(frame)
        return t

    def flush(self, t: float, *, force: bool = False) -> None:
        """Hand everything due to the transport (never blocks; the link drops if full);
        on a :attr:`deferred` link only with ``force``."""
        if self.deferred and not force and self.tx is None:
            return
        frames = self._out
        if self.tx is not None:
            due = self.tx.due(t)
            if due and self.blocked(t):      # in flight when the link went down: lost
                self.stats.fault_dropped_out += len(due)
                due = []
            frames = frames + due
        if not frames:
            return
        self._out = []
        if not self.datagram:
            self.link.send(b"".join(frames))
            return
        if not self.deferred:
            for f in frames:            # one message a datagram: PX4's send_finish
                self.link.send(f)
            return
        batch: list[bytes] = []
        size = 0
        for f in frames:
            if size + len(f) > MTU and batch:
                self.link.send(b"".join(batch))
                batch, size = [], 0
            batch.append(f)
            size += len(f)
        if batch:
            self.link.send(b"".join(batch))

    # ---------------------------------------------------------------- receiving

    def decode(self, data: bytes) -> list[Any]:
        """Every good message in ``data``; bad and unknown frames are counted, not raised.

        On datagram links a frame cut off at the end of a datagram is dropped at once
        (UDP never splits a frame), so it cannot swallow the next datagram.
        """
        stats = self.codec.stats
        self.stats.bytes_in += len(data)
        bad0, unk0 = stats.bad_data, stats.unknown_id
        try:
            msgs = self.codec.decode(data, datagram=self.datagram)
        except Exception:  # the codec promises not to raise; never crash if it does
            self.stats.decode_errors += 1
            return []
        self.stats.bad_frames += stats.bad_data - bad0
        self.stats.unknown_ids += stats.unknown_id - unk0
        self.stats.frames_in += len(msgs)
        return msgs

    def gcs_connected(self) -> bool:
        return self.link_clock() - self.gcs_heartbeat_wall < HEARTBEAT_TIMEOUT_S
