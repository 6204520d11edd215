"""``ibsmc-fly --gains auto``: design the position gains for the vehicle being flown.

Three steps, each printed (and the last one logged beside the flight log):

1. **Before OFFBOARD** (:meth:`AutoGains.prior`): PX4's ``MC_*`` attitude and rate
   parameters and the loop as the flight measures it (its TIMESYNC answers since the
   setpoint stream began, in vehicle time, and the telemetry-to-setpoint latency:
   :class:`~ibsmc_offboard.control.gain_design.MeasuredLoop`) give a first design, with
   the rate loop assumed slow (:data:`~ibsmc_offboard.identify.PRIOR_RATE_BW_RAD_S`),
   and its schedule along the delay (:mod:`ibsmc_offboard.control.gain_schedule`); it
   flies the take-off. If even it cannot keep the margins the flight is refused, nothing
   armed. ``ibsmc-fly --gains auto --show-design`` stops here: prints, exits 0.
2. **In the hover at the take-off height** (:class:`IdentifyingController`, which wraps
   the flight's controller): a small doublet on roll, then on pitch (3 deg, 0.4 s steps),
   is added to the attitude setpoints while the tilt PX4 reports flying
   (``ATTITUDE_TARGET``) and the tilt it measures are recorded; the attitude loop is
   fitted to them (:func:`~ibsmc_offboard.identify.fit_attitude_loop`).
3. **The design** (:func:`~ibsmc_offboard.control.gain_design.design_gains`) for the
   identified loop and the measured delay runs in a worker thread (0.1-0.5 s of numpy
   on large arrays, which releases the GIL: the control keeps running on the take-off
   gains meanwhile), and its gains
   replace the take-off gains before the first leg, blended in over
   :data:`~ibsmc_offboard.control.gain_schedule.BLEND_S`. A fit that does not explain
   the record or a design that cannot keep the margins ends the flight: PX4 lands it,
   and the reason is printed (exit 5).
4. **In flight** (:meth:`AutoGains.watch_delay`, from each TIMESYNC answer) the gains
   follow the link along the schedule: a delay out of the flown design's range moves to
   the rung that holds it, blended; no rung holding it for the grace time stops the
   flight.
"""

from __future__ import annotations

import asyncio
import contextlib
import json
import math
from collections.abc import Awaitable, Callable, Sequence
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any, TypeVar

from .control.gain_design import (
    GainDesign,
    InnerLoop,
    MarginRule,
    MeasuredLoop,
    pid_of,
)
from .control.gain_schedule import GainSchedule, build_schedule
from .errors import FlightAborted
from .frames import euler_to_quat, quat_multiply, quat_to_euler
from .identify import PARAM_DEFAULTS, PARAMS, excitation, fit_attitude_loop, loop_from_params
from .mission import Mission
from .params import Gains, LoopGains

T = TypeVar("T")

__all__ = ["AUTO_PARAMS", "AUTO_PARAM_DEFAULTS", "ID_HOLD_S", "AutoGains",
           "IdentifyingController", "design_schedule", "setup"]

#: The PX4 parameters read at start with ``--gains auto`` (and their PX4 defaults).
AUTO_PARAMS = PARAMS
AUTO_PARAM_DEFAULTS = PARAM_DEFAULTS

#: The take-off hover is made at least this long (s) so the identification fits in it:
#: settle, four excitation steps, a tail, the design.
ID_HOLD_S = 5.0
SETTLE_S = 0.8
STEP_S = 0.4
TAIL_S = 0.6
AMPLITUDE_RAD = math.radians(3.0)
#: The loop delay assumed when no TIMESYNC answer was seen to measure it (s).
DELAY_UNMEASURED_S = 0.05


def setup(mission: Mission, gains: Gains) -> tuple[Mission, Gains]:
    """The mission with a take-off hover long enough to identify in, and the gains file's
    set renamed ``auto`` without its own delay limit (the design checks the delay)."""
    if float(mission.takeoff_hold_s) < ID_HOLD_S:
        mission = replace(mission, takeoff_hold_s=ID_HOLD_S)
    return mission, replace(gains, name="auto", loop_delay_max_s=None)


@dataclass
class AutoGains:
    """The design's state for one flight (see the module docstring)."""

    motor_tau_s: float
    rate_hz: float
    rule: MarginRule = field(default_factory=MarginRule)
    report: Callable[[str], None] = print
    params: dict[str, float] = field(default_factory=dict)
    measured: MeasuredLoop | None = None
    prior_design: GainDesign | None = None
    design: GainDesign | None = None
    #: the gains flown and the rungs they move along (the take-off's, then the design's)
    schedule: GainSchedule | None = None
    fit: Any = None
    failed: str = ""
    #: design in the calling thread (a lockstep flight: the vehicle waits for it, and the
    #: gains then act at the same vehicle time on any host), not in a worker thread
    inline: bool = False
    _written: Path | None = None          # the log the record is written beside

    @property
    def delay_s(self) -> float:
        return self.measured.delay_s if self.measured is not None else math.nan

    def take_params(self, values: dict[str, float]) -> None:
        for name in PARAMS:
            self.params[name] = values.get(name, PARAM_DEFAULTS[name])

    async def prior_apart(self, delays_s: Sequence[float], latencies_s: Sequence[float],
                          base: LoopGains) -> LoopGains:
        """:meth:`prior` with its designs computed in a worker thread (see
        :func:`run_apart`): the event loop keeps answering the vehicle meanwhile."""
        self._measure(delays_s, latencies_s)
        loop = loop_from_params(self.params, self.motor_tau_s)
        sched = await run_apart(design_schedule, loop, self.measured, self.rate_hz,
                                self.rule, base)
        return self._takeoff(sched, base)

    def prior(self, delays_s: Sequence[float], base: LoopGains,
              latencies_s: Sequence[float] = ()) -> LoopGains:
        """The take-off gains (FlightAborted with the reason when none keep the margins):
        per axis the softer (smaller position gain) of the design for the loop assumed
        from the parameters and ``base`` (the gains file's set): the take-off, with the
        motors spooling up under a climbing reference, drives the thrust into its limits,
        where the linear margins say little; it never flies stiffer than a proven set."""
        self._measure(delays_s, latencies_s)
        loop = loop_from_params(self.params, self.motor_tau_s)
        return self._takeoff(design_schedule(loop, self.measured, self.rate_hz, self.rule,
                                             base), base)

    def _measure(self, delays_s: Sequence[float], latencies_s: Sequence[float]) -> None:
        if len(delays_s):
            self.measured = MeasuredLoop.of(delays_s, latencies_s)
        else:
            self.measured = MeasuredLoop(DELAY_UNMEASURED_S)
            self.report(f"gains auto: loop delay not measured; assuming "
                        f"{DELAY_UNMEASURED_S * 1e3:.0f} ms")

    def _takeoff(self, sched: GainSchedule, base: LoopGains) -> LoopGains:
        d = sched.first
        self.prior_design = d
        for line in d.format().splitlines():
            self.report(f"gains auto (take-off): {line}")
        if not sched.ok:
            raise FlightAborted(f"gains auto: no gains keep the margins for this vehicle "
                                f"and link: {d.why}")
        self.schedule = sched
        self.report(f"gains auto (take-off): schedule of {len(sched.rungs)} designs for "
                    f"loop delays up to {sched.rungs[-1].worst_s * 1e3:.0f} ms")
        flown = sched.gains
        if flown != d.translational():
            self.report("gains auto (take-off): flying per axis the softer of that and the "
                        f"gains file's set: A {flown.A}, J {flown.J}, Q {flown.Q}")
        return flown

    def watch_delay(self, t_s: float, delay_s: float, wall_s: float, grace_s: float,
                    grace_wall_s: float) -> str:
        """One in-flight loop-delay measurement (vehicle time ``t_s``): the gains follow
        it along the schedule (said, and kept for the record); the reason the flight must
        stop when no design keeps the margins, else empty."""
        if self.schedule is None:
            return ""
        v = self.schedule.observe(t_s, delay_s, wall_s, grace_s=grace_s,
                                  grace_wall_s=grace_wall_s)
        if v.note:
            self.report(v.note)
        if v.stop:
            self.failed = v.stop
        if (v.note or v.stop) and self._written is not None:
            with contextlib.suppress(OSError):      # the switch beside the log too
                self.write(self._written)
        return v.stop

    def result(self) -> dict[str, Any]:
        """What was designed, for the flight's result, the log's header and the file
        beside the log."""
        out: dict[str, Any] = {"params": dict(self.params), "loop_delay_s": self.delay_s,
                               "rule": self.rule.describe()}
        if self.measured is not None:
            out["measured"] = self.measured.to_dict()
        if self.prior_design is not None:
            out["takeoff"] = self.prior_design.to_dict()
        if self.fit is not None:
            f = self.fit
            out["fit"] = {"r2": f.r2, "rms_rad": f.rms_rad, "samples": f.samples,
                          "span_s": f.span_s, "excitation_rad": f.excitation_rad}
        if self.design is not None:
            out["design"] = self.design.to_dict()
        if self.schedule is not None:
            out["schedule"] = self.schedule.summary()
            out["switches"] = list(self.schedule.events)
        if self.failed:
            out["failed"] = self.failed
        return out

    def write(self, log_path: Path | None) -> None:
        """``flight.csv`` -> ``flight.gains.json`` (nothing without a log)."""
        if log_path is None:
            return
        self._written = log_path
        path = log_path.with_suffix(".gains.json")
        path.write_text(json.dumps(self.result(), indent=2, default=float,
                                   allow_nan=True) + "\n")


def softer(a: LoopGains, b: LoopGains) -> LoopGains:
    """Per axis, the gains of ``a`` or ``b`` with the smaller position gain Kp (eq 52
    inside the boundary layer, :func:`~ibsmc_offboard.control.gain_design.pid_of`); two
    sets with different boundary layers are not mixed: the one softer on more axes."""
    pick = [pid_of(a.A[i], a.J[i], a.Q[i], a.eps[i], a.delta)[1]
            <= pid_of(b.A[i], b.J[i], b.Q[i], b.eps[i], b.delta)[1] for i in range(3)]
    if a.delta != b.delta:
        return a if sum(pick) >= 2 else b

    def mix(name: str) -> tuple[float, float, float]:
        va, vb = getattr(a, name), getattr(b, name)
        return (va[0] if pick[0] else vb[0], va[1] if pick[1] else vb[1],
                va[2] if pick[2] else vb[2])

    return replace(a, A=mix("A"), J=mix("J"), Q=mix("Q"), eps=mix("eps"))


class IdentifyingController:
    """Wraps the flight's IB-SMC controller: same ``update``/``idle``/``reset_integral``,
    plus the identification in the take-off hover and the switch to the designed gains.

    ``target`` and ``attitude`` return the latest ATTITUDE_TARGET and attitude samples
    (vehicle time s, quaternion); ``on_done(why)`` is called once: ``why`` empty when the
    designed gains are in use, else the reason the flight must end.
    """

    def __init__(self, inner: Any, auto: AutoGains,
                 samples: Callable[[], tuple[Any, Any]],
                 on_done: Callable[[str], None]) -> None:
        self.inner = inner
        self.auto = auto
        self._samples = samples
        self._on_done = on_done
        self._t_start: float | None = None
        self._rec_t: list[float] = []
        self._rec_r: list[tuple[float, float]] = []
        self._att_t: list[float] = []
        self._att_y: list[tuple[float, float]] = []
        self._last_tgt = -math.inf
        self._last_att = -math.inf
        self._job: asyncio.Future[Any] | None = None
        self.state_name = "wait"        # wait, excite, design, done

    def __getattr__(self, name: str) -> Any:   # hover_thrust_norm, gains, state, ...
        return getattr(self.inner, name)

    def reset_integral(self) -> None:
        self.inner.reset_integral()

    def idle(self, yaw_rad: float) -> Any:
        return self.inner.idle(yaw_rad)

    def update(self, ref: Any, p_ned: Sequence[float], v_ned: Sequence[float],
               R_ned_frd: Any, tilt_rad: float, dt: float, *, airborne: bool,
               **kwargs: Any) -> Any:
        if self.auto.schedule is not None:      # the gains along the link, blended
            self.inner.gains = self.auto.schedule.advance(dt)
        # every other option of the flight's controller passes through as it is
        sp = self.inner.update(ref, p_ned, v_ned, R_ned_frd, tilt_rad, dt,
                               airborne=airborne, **kwargs)
        if self.state_name in ("design", "done"):
            return sp
        t = float(ref.t)
        still = (str(ref.phase) == "takeoff" and airborne
                 and max(abs(float(c)) for c in ref.v) < 0.02
                 and max(abs(float(c)) for c in ref.a) < 0.02)
        if self.state_name == "wait":
            if not still:
                self._t_start = None
                return sp
            if self._t_start is None:
                self._t_start = t
            if t - self._t_start < SETTLE_S:
                return sp
            self.state_name = "excite"
            self._t_start = t
            self.auto.report("gains auto: identifying the attitude loop in the hover "
                             f"({math.degrees(AMPLITUDE_RAD):.0f} deg doublets on roll and "
                             "pitch)")
        assert self._t_start is not None
        tau = t - self._t_start
        self._record()
        if tau >= 4 * STEP_S + TAIL_S or str(ref.phase) != "takeoff":
            self._start_design()
            return sp
        droll, dpitch = excitation(tau, AMPLITUDE_RAD, STEP_S)
        if droll or dpitch:
            # a small rotation about the body axes applied on top of the setpoint
            q = quat_multiply(sp.q_ned_frd, euler_to_quat(droll, dpitch, 0.0))
            r, p, y = quat_to_euler(q)
            sp = replace(sp, q_ned_frd=q, roll_rad=r, pitch_rad=p, yaw_rad=y)
        return sp

    def _record(self) -> None:
        tgt, att = self._samples()
        if tgt is not None and tgt.time_s > self._last_tgt:
            self._last_tgt = tgt.time_s
            r, p, _ = quat_to_euler(tgt.q_ned_frd)
            self._rec_t.append(tgt.time_s)
            self._rec_r.append((r, p))
        if att is not None and att.time_s > self._last_att:
            self._last_att = att.time_s
            self._att_t.append(att.time_s)
            self._att_y.append((att.roll_rad, att.pitch_rad))

    def _start_design(self) -> None:
        self.state_name = "design"
        auto = self.auto
        kp = min(auto.params["MC_ROLL_P"], auto.params["MC_PITCH_P"])
        args = (list(self._rec_t), list(self._rec_r), list(self._att_t), list(self._att_y),
                kp, auto.motor_tau_s, auto.measured, auto.rate_hz, auto.rule)
        if auto.inline:
            fut: asyncio.Future[Any] = asyncio.get_running_loop().create_future()
            try:
                fut.set_result(_identify_and_design(*args))
            except Exception as exc:  # reported as the worker thread's would be
                fut.set_exception(exc)
            self._job = fut
            self._designed(fut)
            return
        self._job = asyncio.ensure_future(run_apart(_identify_and_design, *args))
        self._job.add_done_callback(self._designed)

    def _designed(self, fut: asyncio.Future[Any]) -> None:
        self.state_name = "done"
        if fut.cancelled():             # the flight ended first
            return
        auto = self.auto
        exc = fut.exception()
        if exc is not None:
            auto.failed = f"gains auto: identification failed: {exc}"
            self._on_done(auto.failed)
            return
        fit, sched = fut.result()
        design = sched.first
        auto.fit = fit
        self.auto.report(f"gains auto: {fit.format()}")
        if not fit.trusted:
            auto.failed = (f"gains auto: the attitude loop fit explains too little of the "
                           f"hover (R^2 {fit.r2:.2f}): not designing on it")
            self._on_done(auto.failed)
            return
        auto.design = design
        for line in design.format().splitlines():
            auto.report(f"gains auto (designed): {line}")
        if not design.ok:
            auto.failed = (f"gains auto: no gains keep the margins for the identified loop: "
                           f"{design.why}")
            self._on_done(auto.failed)
            return
        old = auto.schedule
        seen = old.observed_s() if old is not None else math.nan
        at = sched.fitting(seen) if math.isfinite(seen) else 0
        sched.index = at if at is not None else len(sched.rungs) - 1
        if old is not None:      # the delays seen so far judge the new rungs too
            sched.carry_on_from(old)
        sched.start_from(self.inner.gains)
        auto.schedule = sched
        if sched.index:
            auto.report(f"gains auto: the loop delay now ({seen * 1e3:.0f} ms) is out of "
                        f"that design's range: flying rung {sched.index} of the schedule")
        self._on_done("")


def run_apart(fn: Callable[..., T], *args: Any) -> Awaitable[T]:
    """``fn(*args)`` in a worker thread: a design is about 0.1-0.5 s of numpy on arrays
    large enough to release the GIL, so the event loop keeps answering the vehicle."""
    return asyncio.get_running_loop().run_in_executor(None, fn, *args)


def design_schedule(loop: InnerLoop, measured: MeasuredLoop | None, rate_hz: float,
                    rule: MarginRule | None = None, base: LoopGains | None = None
                    ) -> GainSchedule:
    """What ``--gains auto`` flies for ``loop`` behind the loop as ``measured``: the
    design and its schedule along the delay under the one rule (the rotorpy bench flies
    it too); ``base``: per axis never stiffer than this set (the take-off)."""
    assert measured is not None
    cap = (lambda g: softer(g, base)) if base is not None else None
    return build_schedule(loop, measured, rate_hz=rate_hz, rule=rule or MarginRule(),
                          cap=cap)



def _identify_and_design(t_tgt: list[float], tgt: list[tuple[float, float]],
                         t_att: list[float], att: list[tuple[float, float]], kp: float,
                         motor_tau_s: float, measured: MeasuredLoop | None, rate_hz: float,
                         rule: MarginRule) -> tuple[Any, GainSchedule]:
    fit = fit_attitude_loop(t_tgt, tgt, t_att, att, attitude_p=kp, motor_tau_s=motor_tau_s)
    return fit, design_schedule(fit.loop, measured, rate_hz, rule)
