"""Guarding the position estimate the flight controls on: resets, steps and outliers.

Pure (sans-I/O): :meth:`EstimateGuard.update` takes each LOCAL_POSITION_NED sample
(vehicle time, position, velocity, and the latest ``ODOMETRY.reset_counter``) and says
whether to control on it, and whether the estimator's frame has just moved.

Why (docs/docs/reliability.md D1-D3): when EKF2 resets its position (a GPS glitch held past
its gate, GPS regained after a loss) the estimate steps while the vehicle does not move.
A controller that chases the step flies the vehicle the same distance the other way.
PX4's own flight tasks re-base their setpoints by the reset's delta; LOCAL_POSITION_NED
carries no reset counter or delta, ODOMETRY carries only the counter. So:

* a sample that departs from the prediction ``p + v dt`` of the last one by more than
  ``tolerance_m + accel_max dt^2 / 2`` is **held** (not controlled on);
* if the departure persists (``confirm_samples`` in a row, or ``reset_counter`` changes),
  it is an estimator reset: the observed step is added to :attr:`offset` and the flight
  keeps flying in its own frame (``estimate - offset``), so the vehicle does not move;
  a ``reset_counter`` change with a step confirms it at once;
* if the next sample is back on the prediction, the held one was an outlier (a corrupted
  or forged frame) and is dropped;
* held longer than ``max_hold_s`` (vehicle time) with neither: the estimate cannot be
  trusted (:attr:`GuardResult.failed`).

A step smaller than the tolerance (a glitch EKF2 fuses gradually) is indistinguishable
from motion and is flown, as PX4 would fly it.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

Vec3 = tuple[float, float, float]

#: values no estimate of a multicopter holds: beyond them a sample is refused outright
MAX_POSITION_M = 1e4       # the mock's (and PX4's setpoint) validation range
MAX_SPEED_M_S = 100.0


@dataclass(frozen=True)
class GuardConfig:
    tolerance_m: float = 0.3           # noise and quantisation between two samples
    accel_max_m_s2: float = 10.0       # what the vehicle can do between two samples
    confirm_samples: int = 2           # a departure lasting this long is a reset
    max_hold_s: float = 0.5            # vehicle time a departure may stay unexplained

    def __post_init__(self) -> None:
        if not (self.tolerance_m > 0 and self.accel_max_m_s2 > 0 and self.max_hold_s > 0
                and self.confirm_samples >= 1):
            raise ValueError("estimate guard: tolerances must be positive")


@dataclass(frozen=True)
class GuardResult:
    use: bool                          # control on this sample
    step: Vec3 | None = None           # an estimator reset seen now: its step, m NED
    why: str = ""
    failed: bool = False               # unexplained for too long: stop trusting it


def plausible(p: Vec3, v: Vec3) -> bool:
    """Finite, and within what a multicopter's estimate can hold (plain comparisons: a
    NaN fails every one, an infinity the bound)."""
    x, y, z = p
    vx, vy, vz = v
    lp, lv = MAX_POSITION_M, MAX_SPEED_M_S
    return (-lp <= x <= lp and -lp <= y <= lp and -lp <= z <= lp
            and -lv <= vx <= lv and -lv <= vy <= lv and -lv <= vz <= lv)


@dataclass
class _Sample:
    t: float
    p: Vec3
    v: Vec3
    counter: int


class EstimateGuard:
    """See the module docstring. ``offset``: estimator frame minus the flight's frame."""

    def __init__(self, config: GuardConfig | None = None) -> None:
        self.config = config or GuardConfig()
        self.offset: Vec3 = (0.0, 0.0, 0.0)
        self._last: _Sample | None = None
        self._pending: tuple[Vec3, float, int] | None = None   # (step, since t, count)
        self.resets = 0
        self.outliers = 0
        self.held = 0
        self.implausible = 0

    def corrected(self, p: Vec3) -> Vec3:
        """An estimate in the flight's own frame."""
        o = self.offset
        return (p[0] - o[0], p[1] - o[1], p[2] - o[2])

    def _tol(self, dt: float) -> float:
        c = self.config
        return c.tolerance_m + 0.5 * c.accel_max_m_s2 * dt * dt

    def update(self, t: float, p: Vec3, v: Vec3, reset_counter: int) -> GuardResult:
        if not plausible(p, v):
            self.implausible += 1
            return GuardResult(False, why="implausible sample")
        last = self._last
        if last is None or t <= last.t:
            self._last = _Sample(t, p, v, reset_counter)
            return GuardResult(True)
        dt = t - last.t
        pred = (last.p[0] + last.v[0] * dt, last.p[1] + last.v[1] * dt,
                last.p[2] + last.v[2] * dt)
        innov = (p[0] - pred[0], p[1] - pred[1], p[2] - pred[2])
        mag = math.sqrt(innov[0] ** 2 + innov[1] ** 2 + innov[2] ** 2)
        tol = self._tol(dt)
        counter_changed = reset_counter != last.counter
        pending = self._pending
        if pending is None:
            if mag <= tol and not (counter_changed and mag > 0.05):
                self._last = _Sample(t, p, v, reset_counter)
                return GuardResult(True)
            if counter_changed:                   # announced by ODOMETRY: take it now
                return self._reset(innov, t, p, v, reset_counter, "reset_counter")
            self._pending = (innov, t, 1)
            self.held += 1
            return GuardResult(False, why=f"departure of {mag:.2f} m held")
        step0, since, count = pending
        dev = math.sqrt(sum((a - b) ** 2 for a, b in zip(innov, step0, strict=True)))
        if counter_changed or dev <= tol:
            count += 1
            if counter_changed or count >= self.config.confirm_samples:
                return self._reset(innov, t, p, v, reset_counter,
                                   "reset_counter" if counter_changed else "persistent step")
            self._pending = (step0, since, count)
            self.held += 1
            return GuardResult(False, why="departure persists")
        if mag <= tol:
            self.outliers += 1                    # the held sample was a stray
            self._pending = None
            self._last = _Sample(t, p, v, reset_counter)
            return GuardResult(True, why="outlier dropped")
        self._pending = (innov, since, 1)         # another wild one: keep holding
        self.held += 1
        if t - since > self.config.max_hold_s:
            return GuardResult(False, why=f"estimate departs by {mag:.2f} m without a "
                               "reset for too long", failed=True)
        return GuardResult(False, why="departure changed")

    def _reset(self, step: Vec3, t: float, p: Vec3, v: Vec3, counter: int, why: str
               ) -> GuardResult:
        o = self.offset
        self.offset = (o[0] + step[0], o[1] + step[1], o[2] + step[2])
        self.resets += 1
        self._pending = None
        self._last = _Sample(t, p, v, counter)
        return GuardResult(True, step=step, why=why)
