"""Yaw on its own timeline: rate-limited moves toward targets, each a quintic
"smootherstep" (yaw rate and yaw acceleration continuous, peak rate ``15/8 |dpsi| / T``
set to the limit), taking the short way round and wrapped to (-pi, pi] on output."""

from __future__ import annotations

import bisect
import math
from dataclasses import dataclass

from ..frames import wrap_pi

# Smootherstep s(x) = 10x^3 - 15x^4 + 6x^5: peak of s'(x) = 30 x^2 (1-x)^2 at x = 1/2.
_SMOOTHERSTEP_PEAK_RATE = 15.0 / 8.0


@dataclass(frozen=True)
class YawPlan:
    """The yaw moves planned so far (frozen: :meth:`moved` returns a new plan)."""

    start: float                      # unwrapped yaw before the first move (rad)
    t0: tuple[float, ...] = ()
    duration: tuple[float, ...] = ()
    psi0: tuple[float, ...] = ()
    delta: tuple[float, ...] = ()

    @property
    def current(self) -> float:
        return self.psi0[-1] + self.delta[-1] if self.psi0 else self.start

    @property
    def end_time(self) -> float:
        return self.t0[-1] + self.duration[-1] if self.t0 else -math.inf

    def moved(self, t_event: float, target: float, rate: float, centred: bool = False
              ) -> YawPlan:
        """This plan with one more move toward ``target`` from ``t_event`` (or centred on
        it), after the moves before it."""
        psi = self.current
        delta = wrap_pi(target - psi)
        if abs(delta) < 1e-12:
            return self
        T = _SMOOTHERSTEP_PEAK_RATE * abs(delta) / rate
        t0 = t_event - T / 2.0 if centred else t_event
        t0 = max(t0, self.end_time, 0.0)
        return YawPlan(self.start, (*self.t0, t0), (*self.duration, T), (*self.psi0, psi),
                       (*self.delta, delta))

    def at(self, t: float) -> tuple[float, float]:
        """(yaw wrapped to (-pi, pi], yaw rate) at time t."""
        i = bisect.bisect_right(self.t0, t) - 1
        if i < 0:
            return wrap_pi(self.start), 0.0
        T = self.duration[i]
        x = (t - self.t0[i]) / T
        if x >= 1.0:
            return wrap_pi(self.psi0[i] + self.delta[i]), 0.0
        s = x * x * x * (10.0 + x * (-15.0 + 6.0 * x))
        ds = 30.0 * x * x * (1.0 - x) ** 2
        return wrap_pi(self.psi0[i] + self.delta[i] * s), self.delta[i] * ds / T

    def peak_rate(self) -> float:
        if not self.t0:
            return 0.0
        return max(_SMOOTHERSTEP_PEAK_RATE * abs(d) / T
                   for d, T in zip(self.delta, self.duration, strict=True))

