"""The paper's reference trajectory (docs/math.md §6; paper section 4.1), z-up frame.

Piecewise linear over 10 s, visiting (0, 0, -5) at 0 s, (0, 0, 0) at 2 s, (3, 4, 0) at 4 s,
(0, 8, 0) at 6 s, (-3, 4, 0) at 8 s and (0, 0, 0) at 10 s (the printed "P4 = (3, 4, 0)"
lost its minus sign). Each segment is closed on the right (``2 < t <= 4`` etc.), so at a
corner the sample belongs to the segment that ends there. Velocity is piecewise constant
and the reference acceleration is zero (no impulses at the corners). Before 0 s the
reference is the start point at rest; after 10 s the end point at rest. Yaw is 0.

Its samples are :class:`~.base.Sample` values (``yaw_rate`` 0), like every reference's.
"""

from __future__ import annotations

from bisect import bisect_left

import numpy as np

from .base import FloatArray, Sample

# (time s, point m), paper section 4.1: P0(0) .. P5(10), z-up frame.
PAPER_WAYPOINTS: tuple[tuple[float, tuple[float, float, float]], ...] = (
    (0.0, (0.0, 0.0, -5.0)),
    (2.0, (0.0, 0.0, 0.0)),
    (4.0, (3.0, 4.0, 0.0)),
    (6.0, (0.0, 8.0, 0.0)),
    (8.0, (-3.0, 4.0, 0.0)),
    (10.0, (0.0, 0.0, 0.0)),
)


class PaperReference:
    """The reference of docs/math.md §6; ``sample(t)``: p, v, a (z-up frame); ``duration_s`` 10."""

    def __init__(self) -> None:
        self._times = [t for t, _ in PAPER_WAYPOINTS]
        self._points = [np.array(p, dtype=float) for _, p in PAPER_WAYPOINTS]
        self.duration_s = self._times[-1]

    @property
    def start(self) -> FloatArray:
        return self._points[0].copy()

    def sample(self, t: float) -> Sample:
        times = self._times
        zero = np.zeros(3)
        if t <= times[0]:
            # at t = 0 itself the first segment's velocity applies (0 <= t <= 2)
            v = ((self._points[1] - self._points[0]) / (times[1] - times[0])
                 if t == times[0] else zero)
            return Sample(t, self._points[0].copy(), v, zero, 0.0, "takeoff", 1)
        if t > times[-1]:
            return Sample(t, self._points[-1].copy(), zero, zero.copy(), 0.0, "hold",
                               len(times) - 1)
        i = bisect_left(times, t)          # times[i-1] < t <= times[i]
        t0, t1 = times[i - 1], times[i]
        p0, p1 = self._points[i - 1], self._points[i]
        v = (p1 - p0) / (t1 - t0)
        # the first segment is the climb to the square (docs/math.md §6): "takeoff"
        phase = "takeoff" if i == 1 else "track"
        return Sample(t, p0 + v * (t - t0), v, zero, 0.0, phase, i)
