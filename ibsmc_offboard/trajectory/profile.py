"""The jerk-limited velocity change in one direction (its time and distance) and the
piece list a trajectory is built from: constant-jerk pieces appended by
:class:`PieceBuilder`, which propagates the state exactly (the method: the package
docstring)."""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np

from .base import FloatArray, MotionLimits

EPS_LEN_M = 1e-9        # shorter legs are treated as zero length
_EPS_SPEED_M_S = 1e-12   # smaller velocity changes are snapped, not ramped
_BISECT_STEPS = 80


def transition_time_s(dv_m_s: float, max_accel_m_s2: float, max_jerk_m_s3: float) -> float:
    """Minimum time (s) for a velocity change of ``dv_m_s`` from and to zero acceleration.

    Trapezoidal acceleration: ``dv/a + a/j`` when the constant-acceleration phase exists
    (``dv >= a^2/j``), else the triangular ``2 sqrt(dv/j)``.
    """
    dv = abs(dv_m_s)
    if dv <= _EPS_SPEED_M_S:   # the builder snaps such changes: plan them as none
        return 0.0
    a, j = max_accel_m_s2, max_jerk_m_s3
    if dv >= a * a / j:
        return dv / a + a / j
    return 2.0 * math.sqrt(dv / j)


def _transition_phases(dv: float, a: float, j: float) -> tuple[float, float, float]:
    """(jerk time, constant-acceleration time, peak acceleration) of a velocity change."""
    if dv >= a * a / j:
        return a / j, dv / a - a / j, a
    t1 = math.sqrt(dv / j)
    return t1, 0.0, j * t1


def transition_distance_m(v_from_m_s: float, v_to_m_s: float, max_accel_m_s2: float,
                          max_jerk_m_s3: float) -> float:
    """Distance (m) covered while the speed changes from ``v_from`` to ``v_to`` (>= 0).

    The profile is point-symmetric about its middle, so the distance is T (v_from+v_to)/2.
    """
    T = transition_time_s(v_to_m_s - v_from_m_s, max_accel_m_s2, max_jerk_m_s3)
    return T * (v_from_m_s + v_to_m_s) / 2.0


def largest_feasible(ok: Callable[[float], bool], lo: float, hi: float) -> float:
    """Largest x in [lo, hi] with ok(x), for ok true at lo and monotone (true below)."""
    if ok(hi):
        return hi
    for _ in range(_BISECT_STEPS):
        mid = 0.5 * (lo + hi)
        if ok(mid):
            lo = mid
        else:
            hi = mid
    return lo


# ---------------------------------------------------------------------------------------
# The piece list


@dataclass
class PieceBuilder:
    """Appends constant-jerk pieces, propagating the state exactly."""

    p: FloatArray
    v: FloatArray = field(default_factory=lambda: np.zeros(3))
    a: FloatArray = field(default_factory=lambda: np.zeros(3))
    t: float = 0.0
    t0: list[float] = field(default_factory=list)
    p0: list[FloatArray] = field(default_factory=list)
    v0: list[FloatArray] = field(default_factory=list)
    a0: list[FloatArray] = field(default_factory=list)
    j: list[FloatArray] = field(default_factory=list)
    phase: list[str] = field(default_factory=list)
    index: list[int] = field(default_factory=list)

    def piece(self, duration: float, jerk: FloatArray, phase: str, index: int) -> None:
        if duration <= 0.0:
            return
        self.t0.append(self.t)
        self.p0.append(self.p.copy())
        self.v0.append(self.v.copy())
        self.a0.append(self.a.copy())
        self.j.append(jerk.copy())
        self.phase.append(phase)
        self.index.append(index)
        T = duration
        self.p = self.p + self.v * T + self.a * (T * T / 2.0) + jerk * (T**3 / 6.0)
        self.v = self.v + self.a * T + jerk * (T * T / 2.0)
        self.a = self.a + jerk * T
        self.t += T

    def cruise(self, duration: float, phase: str, index: int) -> None:
        self.piece(duration, np.zeros(3), phase, index)

    def transition(self, v_to: FloatArray, limits: MotionLimits, phase: str, index: int,
                   index_after: int | None = None, dv: float | None = None) -> float:
        """Jerk-limited change of velocity to ``v_to``; returns the time of its middle.

        ``dv`` is the planned size of the change (m/s): the timing uses it, so that the
        pieces cover exactly the distance the planner counted (the actual vector
        difference agrees with it to rounding). The samples' waypoint index switches to
        ``index_after`` at the middle.
        """
        after = index if index_after is None else index_after
        dv_vec = v_to - self.v
        size = float(np.linalg.norm(dv_vec))
        if dv is None:
            dv = size
        if dv <= _EPS_SPEED_M_S or size == 0.0:
            # Snap (a jump of at most ~1e-12 m/s): the planner counts no time or distance
            # for such a change (transition_time_s), and a jerk-limited ramp this small
            # would still last ~sqrt(dv/j).
            self.v = v_to.copy()
            return self.t
        e = dv_vec / size
        t1, t2, _ = _transition_phases(dv, limits.max_accel_m_s2, limits.max_jerk_m_s3)
        jerk = e * limits.max_jerk_m_s3
        zero = np.zeros(3)
        self.piece(t1, jerk, phase, index)
        self.piece(t2 / 2.0, zero, phase, index)
        middle = self.t
        self.piece(t2 / 2.0, zero, phase, after)
        self.piece(t1, -jerk, phase, after)
        return middle

    def rest_to_rest(self, target: FloatArray, speed: float, limits: MotionLimits,
                     phase: str, index: int) -> None:
        """Straight line from rest to rest at ``target``, cruising at most at ``speed``."""
        delta = target - self.p
        length = float(np.linalg.norm(delta))
        if length <= EPS_LEN_M:
            return
        u = delta / length
        straight(self, u, length, 0.0, 0.0, speed, limits, phase, index)


def straight(b: PieceBuilder, u: FloatArray, length: float, v_in: float, v_out: float,
              v_max: float, limits: MotionLimits, phase: str, index: int) -> None:
    """Speed profile v_in -> v_peak -> v_out along ``u`` over ``length`` (feasible input)."""
    a, j = limits.max_accel_m_s2, limits.max_jerk_m_s3
    floor = max(v_in, v_out)

    def needed(vp: float) -> float:
        return transition_distance_m(v_in, vp, a, j) + transition_distance_m(vp, v_out, a, j)

    vp = largest_feasible(lambda x: needed(x) <= length, floor, max(v_max, floor))
    cruise_len = max(0.0, length - needed(vp))
    b.transition(vp * u, limits, phase, index, dv=vp - v_in)
    if vp > 0.0:
        b.cruise(cruise_len / vp, phase, index)
    b.transition(v_out * u, limits, phase, index, dv=vp - v_out)

