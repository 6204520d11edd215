"""IB-SMC position gains designed for the inner loop and the delay they fly behind.

Pure functions of plain data (no file, clock or socket): ``design_gains(loop, delay_s)``
returns the stiffest translational gains per axis whose margins hold, with those margins,
or the reason none does. ``ibsmc-fly --gains auto`` calls it with the loop it identified
(:mod:`ibsmc_offboard.identify`) and the loop delay it measured; ``bench/flight_gains.py``
and the rotorpy bench call it offline. The method is docs/flight_gains.md's.

**The law as a linear controller.** Inside the boundary layer (|S2| < Delta) eq 52 is
linear. With ``S2 = ev + (A+J) ep + A J chi`` it reduces, per axis, to

    a_cmd = a_d + (A+J+Q') ev + (A J + Q'(A+J)) ep + Q' A J chi,   Q' = Q + eps/Delta

so with a perfect inner loop the error obeys ``(s+A)(s+J)(s+Q') e = 0``: the closed-loop
poles sit at -A, -J and -Q'.

**The inner loop.** Horizontally the commanded acceleration becomes a tilt that PX4's
attitude loop tracks: the attitude P (``MC_ROLL_P``/``MC_PITCH_P``,
``AttitudeControl::update`` in PX4's src/modules/mc_att_control/AttitudeControl) around the
rate loop (``RateControl``, src/lib/rate_control), modelled as a first order at
``rate_bw_rad_s``; then the motor lag and a pure delay. Vertically thrust acts at once:
the motor lag and the delay only. The delay is half a control period (zero-order hold)
plus the loop delay (a position sample to its setpoint taking effect). The open loop
broken at the acceleration command is

    L(s) = (Kd s^2 + Kp s + Ki) / s^3 * H(s) e^{-s tau}

**The rule** (:class:`MarginRule`, the one rule: ``ibsmc-fly --gains auto``, its
in-flight schedule and the benches design with it): per axis, the largest position gain
Kp on a grid over (A, J, Q) whose phase margin, gain margin, peak sensitivity Ms = max
|1/(1+L)| and delay margin hold. The delay margin comes from the loop as measured
(:class:`MeasuredLoop`): the design models the median delay, and must stay stable at
``delay_safety`` (1.5) times the worst delay measured, the 95th percentile of the
TIMESYNC delays plus the jitter of the telemetry-to-setpoint latency (its 99th
percentile less its median), each with the zero-order hold added. A link measured exactly
(no spread) asks for half the modelled delay; a jittery one for its spread on top.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, field

import numpy as np

from ..paramtypes import LoopGains

__all__ = [
    "AxisDesign",
    "GainDesign",
    "InnerLoop",
    "MarginRule",
    "MeasuredLoop",
    "Margins",
    "design_axis",
    "design_gains",
    "margins",
    "margins_many",
    "pid_of",
]

#: PX4's attitude P default (MC_ROLL_P = MC_PITCH_P = 6.5, mc_att_control_params.c).
MC_ROLL_P_DEFAULT = 6.5


@dataclass(frozen=True)
class InnerLoop:
    """What the position loop drives (rad/s, s).

    ``attitude_p`` is the attitude P gain (PX4 ``MC_ROLL_P``/``MC_PITCH_P``, 1/s); the
    rate loop is a first order at ``rate_bw_rad_s``; ``motor_tau_s`` the rotor lag;
    ``attitude_delay_s`` any further pure delay in the attitude response (identified).
    """

    attitude_p: float = MC_ROLL_P_DEFAULT
    rate_bw_rad_s: float = 76.0
    motor_tau_s: float = 0.02
    attitude_delay_s: float = 0.0
    source: str = "model"

    def __post_init__(self) -> None:
        for name in ("attitude_p", "rate_bw_rad_s"):
            v = getattr(self, name)
            if not (math.isfinite(v) and v > 0):
                raise ValueError(f"{name} must be > 0, got {v}")
        for name in ("motor_tau_s", "attitude_delay_s"):
            v = getattr(self, name)
            if not (math.isfinite(v) and v >= 0):
                raise ValueError(f"{name} must be >= 0, got {v}")

    def attitude_response(self, s: np.ndarray) -> np.ndarray:
        """Tilt / tilt setpoint at Laplace points ``s`` (attitude P around the rate loop)."""
        kp = self.attitude_p
        return kp / (s * (s / self.rate_bw_rad_s + 1.0) + kp) * np.exp(
            -s * self.attitude_delay_s)


#: The percentile of the measured loop delays a design must hold against.
DELAY_PERCENTILE = 95.0
#: The percentile of the telemetry-to-setpoint latency its jitter is read at.
JITTER_PERCENTILE = 99.0


@dataclass(frozen=True)
class MeasuredLoop:
    """The loop delay as measured before the flight (s).

    ``delay_s``: the median loop delay (TIMESYNC, vehicle time: a position sample's time
    to PX4 receiving the request sent after its setpoint); the design models it.
    ``high_s``: the 95th percentile of the same answers. ``jitter_s``: the
    telemetry-to-setpoint latency's 99th percentile less its median (the host's
    processing, wall time). ``samples``: the TIMESYNC answers it is made of (0: given).
    """

    delay_s: float
    high_s: float = math.nan             # NaN: the delay itself (measured exactly)
    jitter_s: float = 0.0
    samples: int = 0

    def __post_init__(self) -> None:
        if not math.isfinite(self.high_s):
            object.__setattr__(self, "high_s", self.delay_s)
        for name in ("delay_s", "high_s", "jitter_s"):
            v = getattr(self, name)
            if not (math.isfinite(v) and v >= 0):
                raise ValueError(f"{name} must be >= 0 s, got {v}")
        if self.high_s < self.delay_s:
            raise ValueError(f"high_s {self.high_s} below the median {self.delay_s}")

    @classmethod
    def of(cls, delays_s: Sequence[float], latencies_s: Sequence[float] = ()
           ) -> MeasuredLoop:
        """From TIMESYNC delays and telemetry-to-setpoint latencies (s)."""
        d = np.asarray(list(delays_s), dtype=float)
        if d.size == 0:
            raise ValueError("no delays measured")
        lat = np.asarray(list(latencies_s), dtype=float)
        jitter = (float(np.percentile(lat, JITTER_PERCENTILE) - np.median(lat))
                  if lat.size else 0.0)
        med = float(np.median(d))
        return cls(med, max(med, float(np.percentile(d, DELAY_PERCENTILE))),
                   max(0.0, jitter), int(d.size))

    @property
    def worst_s(self) -> float:
        """The worst loop delay measured: the high percentile plus the jitter."""
        return self.high_s + self.jitter_s

    def shifted(self, more_s: float) -> MeasuredLoop:
        """The same link ``more_s`` slower (the in-flight schedule's rungs)."""
        return MeasuredLoop(self.delay_s + more_s, self.high_s + more_s, self.jitter_s,
                            self.samples)

    def format(self) -> str:
        n = f" ({self.samples} samples)" if self.samples else ""
        return (f"loop delay median {self.delay_s * 1e3:.1f} ms, p95 {self.high_s * 1e3:.1f}"
                f" ms{n}, latency jitter {self.jitter_s * 1e3:.1f} ms")

    def to_dict(self) -> dict[str, float]:
        return {"delay_s": self.delay_s, "high_s": self.high_s, "jitter_s": self.jitter_s,
                "samples": self.samples}


@dataclass(frozen=True)
class MarginRule:
    """The margins every designed axis keeps (README, docs/flight_gains.md)."""

    phase_margin_deg: float = 30.0
    gain_margin: float = 2.0                 # factor (6 dB)
    peak_sensitivity: float = 2.5            # Ms
    #: stable at this many times the worst delay measured (docs/flight_gains.md)
    delay_safety: float = 1.5

    def hold_s(self, measured: MeasuredLoop, rate_hz: float) -> float:
        """The modelled delay a design for ``measured`` must stay stable at: the safety
        factor times the worst delay measured with the zero-order hold."""
        return self.delay_safety * (measured.worst_s + 0.5 / rate_hz)

    def delay_margin_s(self, measured: MeasuredLoop, rate_hz: float) -> float:
        """The delay margin asked for beyond the modelled (median) delay."""
        return max(0.0, self.hold_s(measured, rate_hz)
                   - (measured.delay_s + 0.5 / rate_hz))

    def describe(self) -> str:
        return (f"PM >= {self.phase_margin_deg:g} deg, GM >= {self.gain_margin:g}, "
                f"Ms <= {self.peak_sensitivity:g}, stable at {self.delay_safety:g} x "
                "(p95 delay + latency jitter + ZOH)")


@dataclass(frozen=True)
class Margins:
    crossover_rad_s: float
    phase_margin_deg: float
    gain_margin: float            # factor at the phase crossover above wc (inf if none)
    delay_margin_s: float
    peak_sensitivity: float       # Ms = max |1 / (1 + L)|

    def meets(self, rule: MarginRule, need_s: float) -> bool:
        """The rule's margins, with a delay margin of at least ``need_s``
        (:meth:`MarginRule.delay_margin_s`)."""
        return (self.phase_margin_deg >= rule.phase_margin_deg
                and self.gain_margin >= rule.gain_margin
                and self.peak_sensitivity <= rule.peak_sensitivity
                and self.delay_margin_s >= need_s)

    def shortfalls(self, rule: MarginRule, need_s: float) -> list[str]:
        """What this set misses, one phrase each (empty: it meets the rule)."""
        out = []
        if not self.phase_margin_deg >= rule.phase_margin_deg:
            out.append(f"phase margin {self.phase_margin_deg:.0f} < "
                       f"{rule.phase_margin_deg:g} deg")
        if not self.gain_margin >= rule.gain_margin:
            out.append(f"gain margin {self.gain_margin:.2f} < {rule.gain_margin:g}")
        if not self.peak_sensitivity <= rule.peak_sensitivity:
            out.append(f"Ms {self.peak_sensitivity:.2f} > {rule.peak_sensitivity:g}")
        need = need_s
        if not self.delay_margin_s >= need:
            out.append(f"delay margin {self.delay_margin_s * 1e3:.0f} < {need * 1e3:.0f} ms")
        return out

    def format(self) -> str:
        return (f"wc {self.crossover_rad_s:.2f} rad/s, PM {self.phase_margin_deg:.0f} deg, "
                f"GM {self.gain_margin:.2f}, DM {self.delay_margin_s * 1e3:.0f} ms, "
                f"Ms {self.peak_sensitivity:.2f}")


def pid_of(A: float, J: float, Q: float, eps: float, delta: float
           ) -> tuple[float, float, float]:
    """(Kd, Kp, Ki) of eq 52 inside the boundary layer (see the module docstring)."""
    Qe = Q + eps / delta
    return A + J + Qe, A * J + Qe * (A + J), Qe * A * J


#: Frequencies (rad/s) the margins are read on (interpolated between points): the
#: crossovers sit at 1-20 rad/s; up to 100 rad/s the phase of a 0.6 s delay turns by
#: under 1.5 rad between two points, so the unwrapped phase is right (a wider grid wraps
#: it wrongly for long delays).
_W = np.logspace(-2, 2, 300)


def _plant(loop: InnerLoop | None, motor_tau_s: float, tau_s: float) -> np.ndarray:
    s = 1j * _W
    H = 1.0 / (motor_tau_s * s + 1.0) * np.exp(-s * tau_s)
    if loop is not None:
        H = H * loop.attitude_response(s)
    return np.asarray(H)


def margins_many(Kd: np.ndarray, Kp: np.ndarray, Ki: np.ndarray, *,
                 loop: InnerLoop | None, motor_tau_s: float, tau_s: float
                 ) -> tuple[np.ndarray, ...]:
    """Margins of many (Kd, Kp, Ki) at once: (wc, pm_deg, gm, dm_s, ms) arrays.

    ``loop`` None is the vertical axis (thrust acts at once). ``tau_s``: the modelled
    pure delay (zero-order hold + loop delay).
    """
    s = 1j * _W
    H = _plant(loop, motor_tau_s, tau_s)
    kd, kp, ki = (np.asarray(x, dtype=float).reshape(-1, 1) for x in (Kd, Kp, Ki))
    L = (kd * s**2 + kp * s + ki) / s**3 * H
    mag = np.abs(L)
    phase = np.unwrap(np.angle(L), axis=1)
    # a type-3 loop (1/s^3) starts at -270 deg: pin the unwrapped phase to that branch
    phase -= 2 * math.pi * np.round((phase[:, :1] + 1.5 * math.pi) / (2 * math.pi))
    ms = np.max(1.0 / np.abs(1.0 + L), axis=1)
    n = _W.size
    cross = (mag[:, :-1] >= 1.0) & (mag[:, 1:] < 1.0)
    has = cross.any(axis=1)
    last = (n - 2) - np.argmax(cross[:, ::-1], axis=1)
    rows = np.arange(L.shape[0])
    # between two grid points: |L| and the phase interpolated linearly in log frequency
    # (log |L| for the gain), so a coarse grid reads the crossovers closely
    lw = np.log(_W)
    lm = np.log(np.maximum(mag, 1e-300))
    f = lm[rows, last] / np.where(has, lm[rows, last] - lm[rows, last + 1], 1.0)
    wc = np.where(has, np.exp(lw[last] + f * (lw[last + 1] - lw[last])), math.nan)
    ph_c = phase[rows, last] + f * (phase[rows, last + 1] - phase[rows, last])
    # on the pinned branch the phase margin is read as it is: a phase below -180 deg at
    # the crossover (a long delay) is a negative margin, not one wrapped to positive
    pm = np.degrees(ph_c) + 180.0
    pm = np.where(has, pm, -math.inf)
    above = ((_W[None, :-1] > wc[:, None]) & (phase[:, :-1] > -math.pi)
             & (phase[:, 1:] <= -math.pi))
    has_gm = above.any(axis=1)
    first = np.argmax(above, axis=1)
    p0, p1 = phase[rows, first], phase[rows, first + 1]
    g = (p0 + math.pi) / np.where(p0 != p1, p0 - p1, 1.0)
    gm = np.where(has_gm, np.exp(-(lm[rows, first] + g * (lm[rows, first + 1]
                                                             - lm[rows, first]))), math.inf)
    gm = np.where(has, gm, 0.0)
    with np.errstate(invalid="ignore"):
        dm = np.where(has & (pm > 0), np.radians(pm) / wc, 0.0)
    return wc, pm, gm, dm, ms


def margins(A: float, J: float, Q: float, eps: float, delta: float, *,
            loop: InnerLoop | None, motor_tau_s: float, tau_s: float) -> Margins:
    """Margins of one axis (``loop`` None: vertical)."""
    kd, kp, ki = pid_of(A, J, Q, eps, delta)
    wc, pm, gm, dm, ms = margins_many(np.array([kd]), np.array([kp]), np.array([ki]),
                                      loop=loop, motor_tau_s=motor_tau_s, tau_s=tau_s)
    return Margins(float(wc[0]), float(pm[0]), float(gm[0]), float(dm[0]), float(ms[0]))


@dataclass(frozen=True)
class AxisDesign:
    A: float
    J: float
    Q: float
    margins: Margins
    kp: float                     # position gain (1/s^2)


#: The grid the design searches (the one the flight set came from).
GRID_A = tuple(float(a) for a in np.arange(0.25, 8.01, 0.25))
GRID_Q = tuple(float(q) for q in np.arange(0.5, 16.01, 0.5))
GRID_J = (0.1, 0.2, 0.3, 0.5)


#: Candidates evaluated at a time, in ascending position gain (see :func:`design_axis`).
BATCH = 384


def design_axis(loop: InnerLoop | None, *, motor_tau_s: float, tau_s: float,
                rule: MarginRule, need_s: float, eps: float = 0.5, delta: float = 1.0
                ) -> tuple[AxisDesign | None, str]:
    """The stiffest (largest Kp) grid point meeting ``rule``; (None, why) if none does.

    The grid is walked in ascending Kp, a batch at a time, and the walk stops after two
    batches in a row without a point that meets the rule once one has: the margins fall
    as the loop stiffens, so the stiffer rest of the grid does not meet it either (a few
    hundred points are read instead of four thousand: the design runs in flight).
    """
    A, Q, J = np.meshgrid(np.array(GRID_A), np.array(GRID_Q), np.array(GRID_J),
                          indexing="ij")
    A, Q, J = A.ravel(), Q.ravel(), J.ravel()
    Qe = Q + eps / delta
    Kd, Kp, Ki = A + J + Qe, A * J + Qe * (A + J), Qe * A * J
    order = np.argsort(Kp, kind="stable")
    need = need_s
    best_i, best_m = -1, None
    tolerant: tuple[float, Margins] | None = None
    empty = 0
    for start in range(0, order.size, BATCH):
        idx = order[start:start + BATCH]
        wc, pm, gm, dm, ms = margins_many(Kd[idx], Kp[idx], Ki[idx], loop=loop,
                                          motor_tau_s=motor_tau_s, tau_s=tau_s)
        ok = ((pm >= rule.phase_margin_deg) & (gm >= rule.gain_margin)
              & (ms <= rule.peak_sensitivity) & (dm >= need))
        j = int(np.argmax(dm))
        if tolerant is None or dm[j] > tolerant[0]:
            tolerant = (float(dm[j]), Margins(float(wc[j]), float(pm[j]), float(gm[j]),
                                               float(dm[j]), float(ms[j])))
        if ok.any():
            empty = 0
            k = int(np.argmax(np.where(ok, Kp[idx], -np.inf)))
            if best_m is None or Kp[idx[k]] > Kp[best_i]:
                best_i = int(idx[k])
                best_m = Margins(float(wc[k]), float(pm[k]), float(gm[k]), float(dm[k]),
                                 float(ms[k]))
        elif best_m is not None:
            empty += 1
            if empty >= 2:
                break
    if best_m is None:
        # the most delay-tolerant point's shortfalls say why
        assert tolerant is not None
        return None, (f"no gains on the grid keep {rule.describe()} over a {tau_s * 1e3:.0f}"
                      f" ms delay (delay margin {need_s * 1e3:.0f} ms); the most "
                      "delay-tolerant set misses: "
                      + "; ".join(tolerant[1].shortfalls(rule, need_s) or ["(none)"]))
    i = best_i
    return AxisDesign(float(A[i]), float(J[i]), float(Q[i]), best_m, float(Kp[i])), ""


@dataclass(frozen=True)
class GainDesign:
    """The outcome of :func:`design_gains`: the gains and their margins, or why not."""

    loop: InnerLoop
    measured: MeasuredLoop         # the loop delay designed for
    tau_s: float                   # modelled pure delay: zero-order hold + median delay
    rate_hz: float
    rule: MarginRule
    xy: AxisDesign | None
    z: AxisDesign | None
    eps: float
    delta: float
    why: str = ""                  # empty when both axes met the rule
    notes: dict[str, str] = field(default_factory=dict)

    @property
    def ok(self) -> bool:
        return self.xy is not None and self.z is not None

    @property
    def delay_s(self) -> float:
        """The median loop delay designed for (s)."""
        return self.measured.delay_s

    @property
    def need_s(self) -> float:
        """The delay margin the rule asked for (s)."""
        return self.rule.delay_margin_s(self.measured, self.rate_hz)

    def translational(self) -> LoopGains:
        """The designed position-loop gains (NED: north, east from xy; down from z)."""
        if self.xy is None or self.z is None:
            raise ValueError(f"no design: {self.why}")
        xy, z = self.xy, self.z
        e = self.eps
        return LoopGains(A=(xy.A, xy.A, z.A), J=(xy.J, xy.J, z.J), Q=(xy.Q, xy.Q, z.Q),
                         eps=(e, e, e), delta=self.delta)

    @property
    def loop_delay_max_s(self) -> float:
        """The longest loop delay the design stays stable with (delay + the smaller
        margin)."""
        assert self.xy is not None and self.z is not None
        return self.delay_s + min(self.xy.margins.delay_margin_s,
                                  self.z.margins.delay_margin_s)

    def format(self) -> str:
        """Several lines: the loop, the delay, the gains and the margins per axis."""
        lp = self.loop
        lines = [f"inner loop ({lp.source}): attitude P {lp.attitude_p:.2f} 1/s, rate loop "
                 f"{lp.rate_bw_rad_s:.0f} rad/s, attitude delay "
                 f"{lp.attitude_delay_s * 1e3:.0f} ms, motor lag {lp.motor_tau_s * 1e3:.0f} ms",
                 f"measured: {self.measured.format()}",
                 f"delay modelled {self.tau_s * 1e3:.0f} ms (median + zero-order hold "
                 f"{0.5e3 / self.rate_hz:.0f} ms); rule {self.rule.describe()}: DM >= "
                 f"{self.need_s * 1e3:.0f} ms"]
        for name, ax in (("xy", self.xy), ("z", self.z)):
            if ax is None:
                continue
            lines.append(f"{name:2s} A {ax.A:g} J {ax.J:g} Q {ax.Q:g} eps {self.eps:g} "
                         f"Delta {self.delta:g} (Kp {ax.kp:.2f}): {ax.margins.format()}")
        if self.why:
            lines.append(f"no design: {self.why}")
        return "\n".join(lines)

    def to_dict(self) -> dict[str, object]:
        def ax(a: AxisDesign | None) -> object:
            if a is None:
                return None
            m = a.margins
            return {"A": a.A, "J": a.J, "Q": a.Q, "kp": a.kp,
                    "crossover_rad_s": m.crossover_rad_s,
                    "phase_margin_deg": m.phase_margin_deg, "gain_margin": m.gain_margin,
                    "delay_margin_s": m.delay_margin_s, "peak_sensitivity": m.peak_sensitivity}
        lp = self.loop
        return {"loop": {"attitude_p": lp.attitude_p, "rate_bw_rad_s": lp.rate_bw_rad_s,
                         "motor_tau_s": lp.motor_tau_s,
                         "attitude_delay_s": lp.attitude_delay_s, "source": lp.source},
                "measured": self.measured.to_dict(), "delay_s": self.delay_s,
                "tau_s": self.tau_s, "rate_hz": self.rate_hz, "rule": self.rule.describe(),
                "delay_margin_needed_s": self.need_s, "eps": self.eps, "delta": self.delta,
                "xy": ax(self.xy), "z": ax(self.z), "ok": self.ok, "why": self.why}


def design_gains(loop: InnerLoop, measured: MeasuredLoop | float, *, rate_hz: float = 50.0,
                 rule: MarginRule | None = None, eps: float = 0.5, delta: float = 1.0
                 ) -> GainDesign:
    """Design the translational gains for ``loop`` behind the loop delay ``measured``.

    ``measured``: the loop as measured (:class:`MeasuredLoop`), or a delay known exactly
    (s: from a position sample to its setpoint taking effect, vehicle time); half a
    control period at ``rate_hz`` is added for the zero-order hold. Never raises for an
    impossible loop: the result's ``ok`` is False and ``why`` says what the most
    delay-tolerant set misses.
    """
    if not isinstance(measured, MeasuredLoop):
        if not (math.isfinite(measured) and measured >= 0):
            raise ValueError(f"delay must be >= 0 s, got {measured}")
        measured = MeasuredLoop(float(measured))
    if not (math.isfinite(rate_hz) and rate_hz > 0):
        raise ValueError(f"rate must be > 0 Hz, got {rate_hz}")
    rule = rule or MarginRule()
    tau = measured.delay_s + 0.5 / rate_hz
    need = rule.delay_margin_s(measured, rate_hz)
    xy, why_xy = design_axis(loop, motor_tau_s=loop.motor_tau_s, tau_s=tau, rule=rule,
                             need_s=need, eps=eps, delta=delta)
    z, why_z = design_axis(None, motor_tau_s=loop.motor_tau_s, tau_s=tau, rule=rule,
                           need_s=need, eps=eps, delta=delta)
    why = "; ".join(f"{n}: {w}" for n, w in (("horizontal", why_xy), ("vertical", why_z))
                    if w)
    return GainDesign(loop, measured, tau, rate_hz, rule, xy, z, eps, delta, why)
