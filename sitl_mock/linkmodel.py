"""A radio-like link in vehicle time: latency, jitter, loss and a bandwidth cap.

Each direction of a link is a :class:`LinkModel` fed one MAVLink frame at a time
(``submit(t, frame)``) and drained with ``due(t)``. A frame

1. is lost with probability ``loss`` (seeded, independent per frame);
2. is serialised at ``baud`` / 10 bytes per second after the frames before it (a 57600
   baud radio such as the paper's RFD900 carries about 5.7 kB/s); when more than
   ``buffer_s`` seconds of traffic are queued, the frame is dropped (radio buffer full);
3. arrives ``latency`` + U(0, ``jitter``) after it was serialised, never before an
   earlier frame (a radio keeps order).

All times are vehicle (simulated) seconds, so a radio at ``--speed 10`` behaves in vehicle
time exactly as it would at real time. Counters: ``sent``, ``lost``, ``overflow``.
"""

from __future__ import annotations

from collections import deque
from typing import Any

import numpy as np

from .config import LinkSpec


class LinkModel:
    def __init__(self, spec: LinkSpec, rng: np.random.Generator) -> None:
        self.spec = spec
        self._rng = rng
        self._byte_time = 10.0 / spec.baud if spec.baud > 0 else 0.0
        self._busy_until = 0.0
        self._last_arrival = 0.0
        self._queue: deque[tuple[float, Any]] = deque()
        self._uniform: list[float] = []
        self.sent = 0
        self.lost = 0
        self.overflow = 0
        self.bytes = 0

    def set_spec(self, spec: LinkSpec) -> None:
        """New impairments from now on (fault injection); queued frames keep their times."""
        self.spec = spec
        self._byte_time = 10.0 / spec.baud if spec.baud > 0 else 0.0

    def _u(self) -> float:
        if not self._uniform:
            self._uniform = self._rng.random(1024).tolist()
        return self._uniform.pop()

    def submit(self, t: float, frame: bytes, item: Any = None) -> float | None:
        """Offer one frame at time ``t``; ``item`` (default: the frame) is what ``due``
        yields. Returns the frame's arrival time, or None when it is lost."""
        spec = self.spec
        if spec.loss > 0.0 and self._u() < spec.loss:
            self.lost += 1
            return None
        start = max(t, self._busy_until)
        if self._byte_time > 0.0:
            if start - t > spec.buffer_s:
                self.overflow += 1
                return None
            done = start + len(frame) * self._byte_time
            self._busy_until = done
        else:
            done = t
        arrival = done + spec.latency_s
        if spec.jitter_s > 0.0:
            arrival += spec.jitter_s * self._u()
        arrival = max(arrival, self._last_arrival)
        self._last_arrival = arrival
        self._queue.append((arrival, frame if item is None else item))
        self.sent += 1
        self.bytes += len(frame)
        return arrival

    def due(self, t: float) -> list[Any]:
        """Frames (or their items) whose arrival time has come, in order."""
        q = self._queue
        out: list[Any] = []
        while q and q[0][0] <= t + 1e-9:
            out.append(q.popleft()[1])
        return out

    @property
    def pending(self) -> int:
        return len(self._queue)
