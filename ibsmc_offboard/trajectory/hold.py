"""References that are not planned ahead: :class:`HoldReference` (hover at a point) and
:class:`DescentPlan` (a vertical descent with a smooth start, for the controlled landing
and for pressing onto the ground until touchdown is seen). Both give samples shaped like
:class:`~.base.Sample` (``t``, ``p``, ``v``, ``a``, ``yaw``, ``phase``,
``waypoint_index``) in PX4's local NED frame."""

from __future__ import annotations

import math
from dataclasses import dataclass

from ..paramtypes import Vec3


@dataclass(frozen=True)
class HoldReference:
    """A constant reference (hover at a point), shaped like ``trajectory.Sample``."""

    t: float
    p: Vec3
    v: Vec3 = (0.0, 0.0, 0.0)
    a: Vec3 = (0.0, 0.0, 0.0)
    yaw: float = 0.0
    phase: str = "hold"
    waypoint_index: int = -1


@dataclass(frozen=True)
class DescentPlan:
    """A vertical descent from a point to below the ground, with a smooth start.

    Used for the controlled landing (Ctrl-C, low battery) and, past the end of the
    mission's own descent, to press gently onto the ground until touchdown is seen.
    Velocity rises as a cosine ramp over ``ramp_s`` to ``speed_m_s`` and the descent
    continues ``overshoot_m`` below ``ground_down_m`` so the vehicle settles with a
    low thrust that the land detector accepts.
    """

    t0: float
    start_ned: Vec3
    yaw: float
    ground_down_m: float
    speed_m_s: float = 0.5
    ramp_s: float = 1.0
    overshoot_m: float = 0.6
    v0_down_m_s: float = 0.0

    def sample(self, t: float) -> HoldReference:
        tau = max(0.0, t - self.t0)
        n, e, d0 = self.start_ned
        v, r = self.speed_m_s, self.ramp_s
        v0 = self.v0_down_m_s
        if tau < r:
            # v(tau) = v0 + (v - v0) (1 - cos(pi tau / r)) / 2, integrated
            s = v0 * tau + (v - v0) * (tau / 2 - r / (2 * math.pi) * math.sin(math.pi * tau / r))
            vel = v0 + (v - v0) * (1 - math.cos(math.pi * tau / r)) / 2
            acc = (v - v0) * math.pi / (2 * r) * math.sin(math.pi * tau / r)
        else:
            s = v0 * r + (v - v0) * r / 2 + v * (tau - r)
            vel, acc = v, 0.0
        d = d0 + s
        bottom = self.ground_down_m + self.overshoot_m
        if d >= bottom:
            return HoldReference(t, (n, e, bottom), yaw=self.yaw, phase="land")
        return HoldReference(t, (n, e, d), (0.0, 0.0, vel), (0.0, 0.0, acc), self.yaw, "land")
