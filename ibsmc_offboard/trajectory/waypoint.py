"""The smooth waypoint trajectory as planned: frozen pieces of constant jerk, a yaw
plan, and what is read off them (samples, exact peaks, phases). Built by
:func:`~ibsmc_offboard.trajectory.plan.plan_waypoints` (the method: the package
docstring)."""

from __future__ import annotations

import bisect
import functools
import math
from dataclasses import dataclass

import numpy as np

from .base import (
    STANDARD_GRAVITY_M_S2,
    FloatArray,
    MotionLimits,
    Peaks,
    Sample,
    WaypointPass,
    YawMode,
    tilt_deg,
)
from .yaw import YawPlan


def frozen_array(rows: list[FloatArray] | FloatArray, width: int = 3) -> FloatArray:
    """``rows`` as one read-only float array (``(0, width)`` when empty)."""
    out = np.array(rows, dtype=float) if len(rows) else np.zeros((0, width))
    out.flags.writeable = False
    return out


@dataclass(frozen=True, eq=False)
class WaypointTrajectory:
    """A smooth flight through NED waypoints, from rest to rest: see
    :func:`~ibsmc_offboard.trajectory.plan.plan_waypoints` for what is planned.

    ``t0``, ``p0``, ``v0``, ``a0``, ``jerk``, ``phase``, ``index``: each piece's start time,
    state, constant jerk, phase and waypoint index; ``p_end``, ``v_end``, ``a_end``: the state
    at ``duration_s``; ``start``: where it starts at rest. Frozen, its arrays read-only.
    """

    limits: MotionLimits
    yaw_mode: YawMode
    points_ned: FloatArray
    land_down_m: float | None
    waypoint_passes: tuple[WaypointPass, ...]
    t0: tuple[float, ...]
    p0: FloatArray
    v0: FloatArray
    a0: FloatArray
    jerk: FloatArray
    phase: tuple[str, ...]
    index: tuple[int, ...]
    duration_s: float               # time (s) from the start at rest to the end at rest
    p_end: FloatArray
    v_end: FloatArray
    a_end: FloatArray
    start: FloatArray
    first_phase: str
    last_phase: str
    last_index: int
    yaw: YawPlan

    # -- sampling -----------------------------------------------------------------------

    def sample(self, t: float) -> Sample:
        """The reference at time ``t`` (s since the start)."""
        if not math.isfinite(t):
            raise ValueError(f"t must be finite, got {t}")
        if t >= self.duration_s:
            yaw, rate = self.yaw.at(t)
            return Sample(float(t), self.p_end.copy(), np.zeros(3), np.zeros(3), yaw,
                          self.last_phase, self.last_index, rate)
        if t <= 0.0 or not self.t0:
            yaw, rate = self.yaw.at(0.0)
            return Sample(float(t), self.start.copy(), np.zeros(3), np.zeros(3), yaw,
                          self.first_phase, self.index[0] if self.index else 0, rate)
        i = bisect.bisect_right(self.t0, t) - 1
        tau = t - self.t0[i]
        p, v, a = [], [], []
        # per axis on plain floats (numpy's per-call cost dominates on 3-vectors), each
        # axis the same operations in the same order as the vector form:
        # p = p0 + tau (v0 + tau (a0 / 2 + tau j / 6)), v = v0 + tau (a0 + tau j / 2),
        # a = a0 + tau j
        for p0, v0, a0, jk in self._pieces[i]:
            p.append(p0 + tau * (v0 + tau * (a0 / 2.0 + tau * jk / 6.0)))
            v.append(v0 + tau * (a0 + tau * jk / 2.0))
            a.append(a0 + tau * jk)
        yaw, rate = self.yaw.at(t)
        return Sample(float(t), np.array(p), np.array(v), np.array(a), yaw, self.phase[i],
                      self.index[i], rate)

    @functools.cached_property
    def _pieces(self) -> tuple[tuple[tuple[float, float, float, float], ...], ...]:
        """Per piece, per axis (north, east, down): its start (p0, v0, a0) and jerk as
        plain floats, for :meth:`sample`."""
        return tuple(tuple(zip(p0, v0, a0, jk, strict=True))
                     for p0, v0, a0, jk in zip(self.p0.tolist(), self.v0.tolist(),
                                               self.a0.tolist(), self.jerk.tolist(),
                                               strict=True))

    # -- figures ------------------------------------------------------------------------

    def _boundary_states(self) -> tuple[FloatArray, FloatArray]:
        """Velocities and accelerations at every piece boundary (start of each + end)."""
        v = np.vstack([self.v0, self.v_end[None, :]])
        a = np.vstack([self.a0, self.a_end[None, :]])
        return v, a

    def peak_speed(self) -> float:
        """Largest speed |v| (m/s), exact (largest at a piece boundary)."""
        v, _ = self._boundary_states()
        return float(np.max(np.linalg.norm(v, axis=1)))

    def peak_accel(self) -> float:
        """Largest acceleration |a| (m/s^2), exact (a is linear within a piece)."""
        _, a = self._boundary_states()
        return float(np.max(np.linalg.norm(a, axis=1)))

    def peak_jerk(self) -> float:
        """Largest jerk |da/dt| (m/s^3), exact (constant within a piece)."""
        if len(self.jerk) == 0:
            return 0.0
        return float(np.max(np.linalg.norm(self.jerk, axis=1)))

    def peak_tilt_deg(self, gravity_m_s2: float = STANDARD_GRAVITY_M_S2) -> float:
        """Largest tilt (deg) the reference needs: max atan(|a_h| / (g - a_down)).

        Exact over the whole trajectory: within a piece a moves along a segment and the
        tilt's sub-level sets are convex cones, so the largest tilt is at a boundary.
        """
        _, a = self._boundary_states()
        return max(tilt_deg(row, gravity_m_s2) for row in a)

    def peak_yaw_rate(self) -> float:
        """Largest yaw rate (rad/s) of the yaw plan."""
        return self.yaw.peak_rate()

    def peaks(self, gravity_m_s2: float = STANDARD_GRAVITY_M_S2) -> Peaks:
        return Peaks(self.peak_speed(), self.peak_accel(), self.peak_jerk(),
                     self.peak_tilt_deg(gravity_m_s2))

    def piece_times(self) -> list[float]:
        """Start times (s) of the constant-jerk pieces, and the end time."""
        return [*self.t0, self.duration_s]

    def phase_intervals(self) -> list[tuple[str, int, float, float]]:
        """(phase, waypoint index, start s, end s), consecutive equal runs merged."""
        out: list[tuple[str, int, float, float]] = []
        ends = [*self.t0[1:], self.duration_s]
        for ph, idx, t0, t1 in zip(self.phase, self.index, self.t0, ends, strict=True):
            if out and out[-1][0] == ph and out[-1][1] == idx:
                out[-1] = (ph, idx, out[-1][2], t1)
            else:
                out.append((ph, idx, t0, t1))
        return out
