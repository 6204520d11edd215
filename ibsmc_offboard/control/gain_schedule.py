"""Gains that follow the link in flight: a schedule of designs along the loop delay.

A pure object (no clock, socket or thread of its own): :func:`build_schedule` designs,
with the one rule (:func:`~.gain_design.design_gains`, :class:`~.gain_design.MarginRule`),
the gains for the loop as measured before the flight and for the same link slower and
slower (each rung designed for a worst delay 1.4 times the one before, plus 5 ms), until
no gains keep the margins. A rung's *range* reaches halfway from the worst loop delay
it was designed for (:attr:`~.gain_design.MeasuredLoop.worst_s`) to the next rung's;
being designed to stay stable at 1.5 times its worst delay, a rung still flies while the
next one blends in.

In flight, :meth:`GainSchedule.observe` takes each loop-delay measurement (``ibsmc-fly``:
each TIMESYNC answer, :meth:`ibsmc_offboard.flight.timing.LoopDelay.on_timesync`) and
judges the 95th percentile of the last :data:`WINDOW_S` of them:

* above the flown rung's range: at once, the stiffest rung whose range holds it;
* every delay of the window within the worst delay a stiffer rung was designed for,
  for :data:`RELAX_S`: that rung (between the two: no switch either way);
* above the last rung's range for the caller's grace time: no design keeps the margins,
  the flight must stop (the reason is returned).

A switch never jumps the command: :meth:`GainSchedule.advance` (each control update)
moves the flown gains linearly from where they were to the new rung's over
:data:`BLEND_S`, and the law's integral state is left as it is (continuous). Every switch
is kept in :attr:`GainSchedule.events` and said once (the returned note).
"""

from __future__ import annotations

import math
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass, field, fields, replace
from typing import Any

import numpy as np

from ..paramtypes import LoopGains
from .gain_design import (
    DELAY_PERCENTILE,
    GainDesign,
    InnerLoop,
    MarginRule,
    MeasuredLoop,
    design_gains,
)

__all__ = ["BLEND_S", "RELAX_S", "WINDOW_S", "GainSchedule", "Rung", "Verdict",
           "blend", "build_schedule"]

#: The flown gains move to a new rung's over this long (s of vehicle time).
BLEND_S = 1.0
#: The delays judged in flight: those of the last WINDOW_S (s, vehicle time).
WINDOW_S = 2.0
#: A stiffer rung is taken back once every delay of the window has stayed within its
#: range this long (s, vehicle time).
RELAX_S = 3.0
#: The rungs: each designed for a worst delay RUNG_RATIO times the last plus RUNG_STEP_S,
#: at most MAX_RUNGS of them.
RUNG_RATIO = 1.4
RUNG_STEP_S = 0.005
MAX_RUNGS = 14


@dataclass(frozen=True)
class Rung:
    design: GainDesign
    gains: LoopGains              # what is flown on it (the design's, or capped)
    #: the top of its range: halfway to the next rung's worst delay (the last: its own)
    upper_s: float = math.nan

    @property
    def worst_s(self) -> float:
        """The worst loop delay this rung was designed for."""
        return self.design.measured.worst_s


@dataclass(frozen=True)
class Verdict:
    """What one observation changed: a note to log (a switch), and the reason to stop
    when no design keeps the margins (else empty)."""

    note: str = ""
    stop: str = ""


def blend(a: LoopGains, b: LoopGains, f: float) -> LoopGains:
    """``a`` moved a fraction ``f`` (0..1) of the way to ``b``, every gain linearly."""
    f = min(1.0, max(0.0, f))
    out: dict[str, Any] = {}
    for fl in fields(LoopGains):
        va, vb = getattr(a, fl.name), getattr(b, fl.name)
        if isinstance(va, tuple):
            out[fl.name] = tuple(x + f * (y - x) for x, y in zip(va, vb, strict=True))
        elif isinstance(va, float) and isinstance(vb, float):
            out[fl.name] = va + f * (vb - va)
    return replace(a, **out)


def build_schedule(loop: InnerLoop, measured: MeasuredLoop, *, rate_hz: float,
                   rule: MarginRule | None = None,
                   cap: Callable[[LoopGains], LoopGains] | None = None) -> GainSchedule:
    """The rungs for ``loop`` from the link as ``measured`` (see the module docstring).
    The first rung is exactly ``design_gains(loop, measured)``; an empty schedule
    (``ok`` False) when even it cannot keep the margins. ``cap``: a map applied to each
    rung's gains (the take-off flies per axis the softer of a rung and the file's set)."""
    rule = rule or MarginRule()
    rungs: list[Rung] = []
    first = design_gains(loop, measured, rate_hz=rate_hz, rule=rule)
    d = first
    while d.ok and len(rungs) < MAX_RUNGS:
        g = d.translational()
        rungs.append(Rung(d, cap(g) if cap is not None else g))
        more = RUNG_RATIO * rungs[-1].worst_s + RUNG_STEP_S - measured.worst_s
        d = design_gains(loop, measured.shifted(more), rate_hz=rate_hz, rule=rule)
    rungs = [replace(r, upper_s=0.5 * (r.worst_s + nxt.worst_s))
             for r, nxt in zip(rungs, rungs[1:], strict=False)] + [
                 replace(r, upper_s=r.worst_s) for r in rungs[-1:]]
    return GainSchedule(rungs, first)


@dataclass
class GainSchedule:
    """The rungs and which one flies (see the module docstring)."""

    rungs: list[Rung]
    first: GainDesign                 # the design for the loop as measured
    index: int = 0                    # the rung flown (or blended towards)
    events: list[dict[str, float | str]] = field(default_factory=list)
    _delays: deque[tuple[float, float]] = field(default_factory=deque)
    _from: LoopGains | None = None
    _blend: float = 1.0               # fraction of the way from _from to the rung
    _relax_since: float | None = None
    _over_since: tuple[float, float] | None = None    # (vehicle s, wall s)

    @property
    def ok(self) -> bool:
        return bool(self.rungs)

    @property
    def design(self) -> GainDesign:
        return self.rungs[self.index].design

    @property
    def gains(self) -> LoopGains:
        """The gains flown now (mid-blend: between the last ones and the rung's)."""
        target = self.rungs[self.index].gains
        if self._from is None or self._blend >= 1.0:
            return target
        return blend(self._from, target, self._blend)

    def start_from(self, gains: LoopGains) -> None:
        """Blend from ``gains`` (flown so far) to the current rung's."""
        self._from, self._blend = gains, 0.0

    def carry_on_from(self, other: GainSchedule) -> None:
        """Replacing ``other`` (a design for a newly identified loop): the delays it has
        seen are judged by this schedule from now on, and its switches kept."""
        self._delays = deque(other._delays)
        self.events = list(other.events) + self.events

    def advance(self, dt_s: float) -> LoopGains:
        """One control update of ``dt_s``: the gains to fly, the blend moved on."""
        if self._from is not None and self._blend < 1.0:
            self._blend = min(1.0, self._blend + max(0.0, dt_s) / BLEND_S)
        return self.gains

    def observed_s(self) -> float:
        """The delay judged: the 95th percentile of the window's measurements."""
        if not self._delays:
            return math.nan
        return float(np.percentile([d for _, d in self._delays], DELAY_PERCENTILE))

    def fitting(self, delay_s: float, *, designed: bool = False) -> int | None:
        """The stiffest rung whose range (``designed``: whose worst delay designed for)
        holds ``delay_s`` (None: none does)."""
        for i, r in enumerate(self.rungs):
            if delay_s <= (r.worst_s if designed else r.upper_s):
                return i
        return None

    def observe(self, t_s: float, delay_s: float, wall_s: float, *,
                grace_s: float = 0.3, grace_wall_s: float = 0.5) -> Verdict:
        """One loop-delay measurement at vehicle time ``t_s`` (``wall_s``: the caller's
        monotonic clock, for the grace before a stop; both must pass)."""
        q = self._delays
        q.append((t_s, delay_s))
        while q and q[0][0] < t_s - WINDOW_S:
            q.popleft()
        if not self.rungs:
            return Verdict()
        seen = self.observed_s()
        want = self.fitting(seen)
        if want is None:
            if self._over_since is None:
                self._over_since = (t_s, wall_s)
            since_v, since_w = self._over_since
            note = self._switch(len(self.rungs) - 1, t_s, seen, "softest")
            if t_s - since_v >= grace_s and wall_s - since_w >= grace_wall_s:
                last = self.rungs[-1]
                return Verdict(note, (
                    f"gains auto: loop delay {seen * 1e3:.0f} ms (p95 of the last "
                    f"{WINDOW_S:g} s) over the {last.upper_s * 1e3:.0f} ms the softest "
                    f"design keeps the margins for, for {t_s - since_v:.1f} s: no gains "
                    "keep the margins"))
            return Verdict(note)
        self._over_since = None
        if want > self.index:
            self._relax_since = None
            return Verdict(self._switch(want, t_s, seen, "softer"))
        relaxed = self.fitting(max(d for _, d in q), designed=True)
        if relaxed is not None and relaxed < self.index:
            if self._relax_since is None:
                self._relax_since = t_s
            elif t_s - self._relax_since >= RELAX_S:
                self._relax_since = None
                return Verdict(self._switch(relaxed, t_s, seen, "stiffer"))
        else:
            self._relax_since = None
        return Verdict()

    def _switch(self, to: int, t_s: float, seen_s: float, why: str) -> str:
        if to == self.index:
            return ""
        self._from, self._blend = self.gains, 0.0
        frm, self.index = self.index, to
        r = self.rungs[to]
        g = r.gains
        self.events.append({"time_s": t_s, "delay_s": seen_s, "from": frm, "to": to,
                            "worst_s": r.worst_s, "upper_s": r.upper_s, "why": why})
        xy, z = r.design.xy, r.design.z
        margins = (f"; xy {xy.margins.format()}; z {z.margins.format()}"
                   if xy is not None and z is not None else "")
        return (f"gains auto: loop delay {seen_s * 1e3:.0f} ms (p95 of the last "
                f"{WINDOW_S:g} s): {why} gains, rung {to} of {len(self.rungs)} (designed "
                f"for {r.worst_s * 1e3:.0f} ms, flown up to {r.upper_s * 1e3:.0f} ms): xy A "
                f"{g.A[0]:g} J {g.J[0]:g} Q {g.Q[0]:g}, z A {g.A[2]:g} J {g.J[2]:g} Q "
                f"{g.Q[2]:g}, blended over {BLEND_S:g} s{margins}")

    def summary(self) -> list[dict[str, float]]:
        """The rungs, for the record: the delay range and the gains of each."""
        out = []
        for r in self.rungs:
            g = r.gains
            out.append({"worst_s": r.worst_s, "upper_s": r.upper_s, "xy_A": g.A[0],
                        "xy_J": g.J[0], "xy_Q": g.Q[0], "z_A": g.A[2], "z_J": g.J[2],
                        "z_Q": g.Q[2]})
        return out
