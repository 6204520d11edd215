"""The project's law on a simulator nobody here wrote: ``python -m bench --only rotorpy``.

rotorpy's AscTec Hummingbird (0.5 kg, rotor drag, parasitic drag, translational lift,
motor lag 5 ms) with its own attitude loop (``control_abstraction='cmd_ctatt'``:
``Multirotor.get_cmd_motor_speeds``, a PD on the attitude error, kp_att 544, kd_att
46.6), commanded collective thrust + attitude at 50 Hz, against rotorpy's own SE3
controller (``SE3Control``, its default gains) commanding the same at the same rate.

The IB-SMC side goes through the project's public library as a user would:
``translational_law`` + ``allocate_ned`` (NED/FRD, converted from rotorpy's z-up frame),
the hover thrust from the vehicle's thrust model, and the gains ``ibsmc-fly --gains
auto`` flies once it has identified the attitude loop:
:func:`ibsmc_offboard.autogains.design_schedule` (the one rule,
:class:`~ibsmc_offboard.control.gain_design.MarginRule`, and its schedule along the
delay) for rotorpy's attitude loop as :func:`ibsmc_offboard.identify.fit_attitude_loop`
identifies it from a hover with the doublets ``ibsmc-fly`` flies, behind the loop as the
bench measures it (:func:`measure_loop`: the age of the state each command is computed
from when it takes effect, as ``ibsmc-fly`` measures its loop delay by TIMESYNC; the
computation takes no simulated time, so no latency jitter). In flight the gains follow
the delay along the schedule as in ``ibsmc-fly`` (``GainSchedule.observe`` with each
delay measured every 0.1 s, ``GainSchedule.advance`` each control update). Nothing here
is designed to a rule of its own.

Cases (3-D RMS against the reference after the first second): a circle of radius 3 m at
0.1 Hz; a lemniscate (Gerono) of half-width 3 m at 0.1 Hz; the stadium mission's plan
(P1-P4, 2 m/s); the circle in a steady 3 m/s wind; the circle in gusts (:func:`gusts`:
1-cosine gusts of 4 m/s peak, 1 s long, every 2.5 s, each from a direction 100 deg on
from the last); the circle with the state reaching the controllers 150 ms late (both
designed for it: the IB-SMC's gains by the same design for the 150 ms measured); and the
circle whose state delay grows from 0 to 150 ms between 4 and 6 s (designed for the 0 ms
measured before it: the schedule follows). "steady" when the error's oscillation (its RMS
about a 2 s moving mean over the last half) stays under 5 cm.

The dynamics are rotorpy's own (``Multirotor._s_dot_fn``: its wrench, drag, motor lag and
attitude loop), integrated at 2 ms with a fixed-step midpoint rule: rotorpy's own
``step`` (an adaptive RK45 per call) costs 5 ms per 2 ms step on this machine.
"""

from __future__ import annotations

import math
import time
from collections import deque
from collections.abc import Callable
from typing import Any

import numpy as np

from ibsmc_offboard.autogains import design_schedule
from ibsmc_offboard.control.allocation import allocate_ned
from ibsmc_offboard.control.gain_design import GainDesign, MeasuredLoop
from ibsmc_offboard.control.gain_schedule import GainSchedule
from ibsmc_offboard.control.ibsmc import TranslationalState, translational_law
from ibsmc_offboard.identify import excitation, fit_attitude_loop

from .table import Row, missing, row

SECTION = "rotorpy"
CONTROL_HZ = 50.0
PHYS_DT = 0.002
#: the delay is measured every this long (s): ibsmc-fly's TIMESYNC period on a fast
#: link (ibsmc_offboard.flight.config.TIMESYNC_PERIOD_S)
WATCH_PERIOD_S = 0.1
Delay = Callable[[float], float]
T_FLIP = np.diag([1.0, -1.0, -1.0])     # rotorpy (x fwd/north, y left/west, z up) <-> NED/FRD


def _flat(x: np.ndarray, v: np.ndarray, a: np.ndarray, yaw: float = 0.0) -> dict[str, Any]:
    z = np.zeros(3)
    return {"x": x, "x_dot": v, "x_ddot": a, "x_dddot": z, "x_ddddot": z, "yaw": yaw,
            "yaw_dot": 0.0, "yaw_ddot": 0.0}


def circle(r: float = 3.0, f: float = 0.1) -> Callable[[float], dict[str, Any]]:
    w = 2 * math.pi * f

    def ref(t: float) -> dict[str, Any]:
        c, s = math.cos(w * t), math.sin(w * t)
        return _flat(np.array([r * c, r * s, 2.0]), np.array([-r * w * s, r * w * c, 0.0]),
                     np.array([-r * w * w * c, -r * w * w * s, 0.0]))
    return ref


def lemniscate(r: float = 3.0, f: float = 0.1) -> Callable[[float], dict[str, Any]]:
    w = 2 * math.pi * f

    def ref(t: float) -> dict[str, Any]:
        # Gerono: x = r sin(wt), y = r sin(wt) cos(wt) = r/2 sin(2wt)
        s, c = math.sin(w * t), math.cos(w * t)
        s2, c2 = math.sin(2 * w * t), math.cos(2 * w * t)
        return _flat(np.array([r * s, 0.5 * r * s2, 2.0]),
                     np.array([r * w * c, r * w * c2, 0.0]),
                     np.array([-r * w * w * s, -2 * r * w * w * s2, 0.0]))
    return ref


def stadium() -> tuple[Callable[[float], dict[str, Any]], float]:
    from ibsmc_offboard.mission import load_mission, plan
    from ibsmc_offboard.simflight import STADIUM, STADIUM_HOME

    tr = plan(load_mission(STADIUM), *STADIUM_HOME, start_ned=(0.0, 0.0, 0.0),
              start_yaw_rad=0.0).trajectory

    def ref(t: float) -> dict[str, Any]:
        s = tr.sample(t)
        # rotorpy's yaw is about z up: NED yaw negated
        return _flat(T_FLIP @ np.asarray(s.p, float), T_FLIP @ np.asarray(s.v, float),
                     T_FLIP @ np.asarray(s.a, float), -float(s.yaw))
    return ref, float(tr.duration_s)


def gusts(peak_m_s: float = 4.0, length_s: float = 1.0, every_s: float = 2.5,
          turn_deg: float = 100.0) -> Callable[[float], np.ndarray]:
    """1-cosine gusts (the discrete gust shape of the gust-load standards: the speed
    rises and falls as 1 - cos over the gust's length), horizontal, each from a
    direction ``turn_deg`` on from the last (world frame, m/s)."""
    def wind(t: float) -> np.ndarray:
        k, tau = divmod(t, every_s)
        if tau >= length_s:
            return np.zeros(3)
        a = math.radians(turn_deg) * k
        v = 0.5 * peak_m_s * (1.0 - math.cos(2 * math.pi * tau / length_s))
        return np.array([v * math.cos(a), v * math.sin(a), 0.0])
    return wind


def delay_ramp(start_s: float = 4.0, end_s: float = 6.0, to_s: float = 0.150) -> Delay:
    """A state delay of 0 until ``start_s``, growing linearly to ``to_s`` at ``end_s``."""
    def d(t: float) -> float:
        return to_s * min(1.0, max(0.0, (t - start_s) / (end_s - start_s)))
    return d


class _Sim:
    """rotorpy's Hummingbird with its cmd_ctatt attitude loop, fixed-step midpoint."""

    def __init__(self, x0: np.ndarray, v0: np.ndarray, wind: np.ndarray) -> None:
        from rotorpy.vehicles.hummingbird_params import quad_params
        from rotorpy.vehicles.multirotor import Multirotor

        self.params = quad_params
        hover_w = math.sqrt(quad_params["mass"] * 9.81 / (4 * quad_params["k_eta"]))
        self.state = {"x": x0.astype(float), "v": v0.astype(float),
                      "q": np.array([0.0, 0.0, 0.0, 1.0]), "w": np.zeros(3),
                      "wind": wind.astype(float), "rotor_speeds": np.full(4, hover_w)}
        self.v = Multirotor(quad_params, initial_state=self.state,
                            control_abstraction="cmd_ctatt")
        self.pack, self.unpack = Multirotor._pack_state, Multirotor._unpack_state

    def step(self, control: dict[str, Any], dt: float) -> None:
        v = self.v
        cmd = np.clip(v.get_cmd_motor_speeds(self.state, control), v.rotor_speed_min,
                      v.rotor_speed_max)
        s = self.pack(self.state)
        k1 = v._s_dot_fn(0.0, s, cmd)
        s = s + dt * v._s_dot_fn(0.0, s + 0.5 * dt * k1, cmd)
        st = self.unpack(s)
        st["q"] = st["q"] / np.linalg.norm(st["q"])
        st["wind"] = self.state["wind"]
        self.state = st

    @property
    def max_thrust_n(self) -> float:
        p = self.params
        return 4.0 * p["k_eta"] * p["rotor_speed_max"] ** 2


def identify_loop() -> Any:
    """rotorpy's attitude loop as ``ibsmc-fly --gains auto`` would identify it: a hover
    with the identification's doublets, the target and the attitude sampled at 50 Hz."""
    from scipy.spatial.transform import Rotation

    sim = _Sim(np.zeros(3), np.zeros(3), np.zeros(3))
    mg = sim.params["mass"] * 9.81
    tt, tg, ya = [], [], []
    n_ctrl = int(round(1.0 / CONTROL_HZ / PHYS_DT))
    control: dict[str, Any] = {"cmd_thrust": mg, "cmd_q": np.array([0.0, 0.0, 0.0, 1.0])}
    for k in range(int(2.6 / PHYS_DT)):
        t = k * PHYS_DT
        if k % n_ctrl == 0:
            r, p = excitation(t - 0.3, math.radians(3.0), 0.4)
            # the doublet in FRD (roll right, pitch up) as rotorpy's FLU attitude
            control = {"cmd_thrust": mg, "cmd_q": Rotation.from_euler(
                "xyz", [r, -p, 0.0]).as_quat()}
            e = Rotation.from_quat(sim.state["q"]).as_euler("xyz")
            tt.append(t)
            tg.append((r, p))
            ya.append((float(e[0]), float(-e[1])))
        sim.step(control, PHYS_DT)
    return _fit(tt, tg, ya, sim.params["tau_m"])


def _fit(tt: list[float], tg: list[tuple[float, float]], ya: list[tuple[float, float]],
         tau_m: float) -> Any:
    """The attitude P is not a parameter rotorpy publishes as PX4 does (its loop is a PD):
    fit it too, the best of a few values, each with its best bandwidth and delay."""
    best = None
    for kp in (4.0, 6.0, 8.0, 10.0, 12.0, 15.0, 20.0):
        f = fit_attitude_loop(tt, tg, tt, ya, attitude_p=kp, motor_tau_s=tau_m)
        if best is None or f.rms_rad < best.rms_rad:
            best = f
    return best


def measure_loop(delay_s: float, seconds: float = 1.0) -> MeasuredLoop:
    """The loop of a case with ``delay_s`` of state delay, measured as ``ibsmc-fly``
    measures its own before OFFBOARD: the age (vehicle time) of the state a command was
    computed from when the command takes effect, every WATCH_PERIOD_S over ``seconds``
    of an SE3 hover."""
    return MeasuredLoop.of(fly("se3", circle(), seconds, delay_s=delay_s)["ages"])


def fly(ctrl: str, ref: Callable[[float], dict[str, Any]], duration_s: float, *,
        schedule: GainSchedule | None = None, delay_s: float | Delay = 0.0,
        wind: Callable[[float], np.ndarray] | tuple[float, float, float] = (0.0, 0.0, 0.0)
        ) -> dict[str, Any]:
    """One flight; 3-D RMS after the first second, its oscillation, peak tilt, the loop
    delays measured (the age of the state each command used when it took effect, every
    WATCH_PERIOD_S), and for the IB-SMC the schedule's switches (``schedule``: the gains
    flown, following the delays measured, as in ``ibsmc-fly``)."""
    from rotorpy.controllers.quadrotor_control import SE3Control
    from scipy.spatial.transform import Rotation

    delay = delay_s if callable(delay_s) else (lambda t, d=float(delay_s): d)
    gust = wind if callable(wind) else None
    r0 = ref(0.0)
    sim = _Sim(r0["x"], r0["x_dot"], np.array(wind if gust is None else gust(0.0), float))
    p = sim.params
    mg = p["mass"] * 9.81
    hover_norm = mg / sim.max_thrust_n
    n_ctrl = int(round(1.0 / CONTROL_HZ / PHYS_DT))
    n_watch = int(round(WATCH_PERIOD_S / PHYS_DT))
    most = max(int(round(delay(t) / PHYS_DT)) for t in np.arange(0.0, duration_s, 0.1))
    past: deque[tuple[float, dict[str, Any]]] = deque(maxlen=most + 1)
    ages: list[float] = []
    se3 = SE3Control(p) if ctrl == "se3" else None
    ist = TranslationalState.zero()
    control: dict[str, Any] = {"cmd_thrust": mg, "cmd_q": np.array([0.0, 0.0, 0.0, 1.0])}
    errs, tilts = [], []
    dt_c = 1.0 / CONTROL_HZ
    stop = ""
    for k in range(int(duration_s / PHYS_DT)):
        t = k * PHYS_DT
        if gust is not None:
            sim.state["wind"] = gust(t)
        past.append((t, sim.state))
        if k % n_ctrl == 0:
            lag = min(len(past) - 1, int(round(delay(t) / PHYS_DT)))
            t_seen, seen = past[-1 - lag]        # the state delay(t) ago (or the oldest)
            if k % n_watch == 0:                 # the command acts in this step
                ages.append(t - t_seen)
                if schedule is not None and not stop:
                    stop = schedule.observe(t, t - t_seen, t).stop
            fo = ref(t)
            if se3 is not None:
                out = se3.update(t, seen, fo)
                control = {"cmd_thrust": out["cmd_thrust"], "cmd_q": out["cmd_q"]}
            else:
                assert schedule is not None
                gains = schedule.advance(dt_c)
                R = T_FLIP @ Rotation.from_quat(seen["q"]).as_matrix() @ T_FLIP
                o = translational_law(gains, ist, T_FLIP @ fo["x"], T_FLIP @ fo["x_dot"],
                                      T_FLIP @ fo["x_ddot"], T_FLIP @ seen["x"],
                                      T_FLIP @ seen["v"], dt_c)
                cmd = allocate_ned(o.alpha4, -float(fo["yaw"]), R, p["mass"], 9.81,
                                   hover_norm, tilt_max_rad=math.radians(35.0))
                ist = o.next_state()
                qw, qx, qy, qz = (float(c) for c in cmd.q_d)
                R_des = T_FLIP @ Rotation.from_quat([qx, qy, qz, qw]).as_matrix() @ T_FLIP
                control = {"cmd_thrust": float(cmd.thrust_n),
                           "cmd_q": Rotation.from_matrix(R_des).as_quat()}
            if t >= 1.0:
                errs.append(np.linalg.norm(fo["x"] - sim.state["x"]))
                zb = Rotation.from_quat(sim.state["q"]).as_matrix()[:, 2]
                tilts.append(math.degrees(math.acos(max(-1.0, min(1.0, float(zb[2]))))))
        sim.step(control, PHYS_DT)
        if not np.all(np.isfinite(sim.state["x"])) or np.linalg.norm(sim.state["x"]) > 1e3:
            return {"rms_m": math.inf, "osc_m": math.inf, "tilt_deg": math.inf,
                    "ages": ages, "stop": stop}
    e = np.asarray(errs)
    half = e[e.size // 2:]
    win = int(2.0 * CONTROL_HZ)
    if half.size <= win:              # too short to judge (measure_loop's probe)
        return {"rms_m": math.nan, "osc_m": math.nan, "tilt_deg": math.nan, "ages": ages,
                "stop": stop}
    mean = np.convolve(half, np.ones(win) / win, mode="same")
    core = slice(win // 2, max(win // 2 + 1, half.size - win // 2))
    return {"rms_m": float(np.sqrt(np.mean(e**2))),
            "osc_m": float(np.sqrt(np.mean((half - mean)[core] ** 2))),
            "tilt_deg": float(max(tilts)), "ages": ages, "stop": stop}


def design_for(loop: Any, measured: MeasuredLoop) -> GainSchedule:
    """The gains ``ibsmc-fly --gains auto`` flies for ``loop`` behind ``measured``, once
    it has identified the loop: the library's own function, nothing of the bench's."""
    return design_schedule(loop, measured, CONTROL_HZ)


def _design_text(d: GainDesign) -> str:
    xy, z = d.xy, d.z
    return (f"{d.measured.format()}; DM asked {d.need_s * 1e3:.0f} ms; "
            + (f"xy A {xy.A:g} J {xy.J:g} Q {xy.Q:g}: {xy.margins.format()}; z A {z.A:g} "
               f"J {z.J:g} Q {z.Q:g}: {z.margins.format()}" if xy and z else d.why))


def run(quick: bool = False) -> list[Row]:
    try:
        import rotorpy  # noqa: F401
    except ImportError as exc:
        return [missing(SECTION, "IB-SMC (auto gains) vs rotorpy SE3", "x",
                        f"rotorpy not importable ({exc.name or exc}): pip install '.[bench]'")]
    t0 = time.monotonic()
    fit = identify_loop()
    loop = fit.loop
    # each case's loop as measured before it (a state delay of 0 and of 150 ms)
    measured = {delay: measure_loop(delay) for delay in (0.0, 0.150)}
    first = {delay: design_for(loop, m).first for delay, m in measured.items()}
    out = [row(SECTION, "rotorpy attitude loop identified (hover doublets)",
               [loop.rate_bw_rad_s], "rad/s", spread="min-max", detail=(
                   f"attitude P {loop.attitude_p:g}, delay {loop.attitude_delay_s * 1e3:.0f} "
                   f"ms, R^2 {fit.r2:.2f}; rotorpy's own PD: kd_att 46.6 (bandwidth), "
                   "kp_att/kd_att 11.7 (P)"))]
    for name, d in (("no delay", first[0.0]), ("150 ms", first[0.150])):
        out.append(row(SECTION, f"auto gains for rotorpy's loop, {name}: position gain xy",
                       [d.xy.kp if d.xy else math.nan], "1/s^2", spread="min-max",
                       detail=f"rule {d.rule.describe()}; " + _design_text(d)))
    dur = 13.0 if not quick else 11.0
    still = (0.0, 0.0, 0.0)
    cases: list[tuple[str, Callable[[float], dict[str, Any]], float, float | Delay, Any,
                      float]] = [
        ("circle r 3 m, 0.1 Hz", circle(), dur, 0.0, still, 0.0),
        ("lemniscate r 3 m, 0.1 Hz", lemniscate(), dur, 0.0, still, 0.0),
        ("circle + 3 m/s wind", circle(), dur, 0.0, (3.0, 0.0, 0.0), 0.0),
        ("circle + gusts (4 m/s 1-cos, every 2.5 s)", circle(), dur, 0.0, gusts(), 0.0),
        ("circle, 150 ms state delay", circle(), dur, 0.150, still, 0.150),
        ("circle, delay 0 -> 150 ms at 4-6 s", circle(), dur + 3.0, delay_ramp(), still,
         0.0),
    ]
    if not quick:
        ref, duration = stadium()
        cases.insert(2, ("stadium (the project's plan)", ref, duration, 0.0, still, 0.0))
    for name, ref, duration, delay, wind, designed in cases:
        se3 = fly("se3", ref, duration, delay_s=delay, wind=wind)
        sched = design_for(loop, measured[designed])
        ib = fly("ibsmc", ref, duration, schedule=sched, delay_s=delay, wind=wind)
        ratio = ib["rms_m"] / se3["rms_m"]
        steady = ib["osc_m"] < OSC_STEADY_M and not ib["stop"]
        if callable(delay):
            goal = "IB-SMC steady"
            ok = steady
        else:
            goal = "<= 0.5, IB-SMC steady"
            ok = ratio <= 0.5 and steady
        switches = "; ".join(f"{float(e['time_s']):.1f} s: {float(e['delay_s']) * 1e3:.0f}"
                             f" ms -> rung {e['to']}" for e in sched.events)
        detail = (f"IB-SMC {ib['rms_m']:.3f} m {_steady(ib)}, tilt {ib['tilt_deg']:.0f} "
                  f"deg; SE3 {se3['rms_m']:.3f} m {_steady(se3)}, tilt "
                  f"{se3['tilt_deg']:.0f} deg"
                  + (f"; gains switched {switches}; ended on rung {sched.index} (designed "
                     f"for {sched.rungs[sched.index].worst_s * 1e3:.0f} ms, flown "
                     f"{_lower_s(sched) * 1e3:.0f}-{sched.rungs[sched.index].upper_s * 1e3:.0f}"
                     f" ms, xy position gain {_kp(sched):.2f})" if switches else "")
                  + (f"; STOPPED: {ib['stop']}" if ib["stop"] else ""))
        what = f"{name}: IB-SMC (auto gains) / rotorpy SE3, 3-D RMS"
        # a flight that diverged is a row that failed, not one without samples
        def met(_r: float, ok: bool = ok) -> bool:
            return ok
        out.append(row(SECTION, what, [ratio], "x", spread="min-max", goal=goal,
                       check=met, detail=detail)
                   if math.isfinite(ratio) else
                   Row(SECTION, what, ratio, ratio, ratio, "min-max", "x", 1, detail, goal,
                       False))
    first_row = out[0]
    out[0] = Row(**{**first_row.__dict__, "detail": first_row.detail
                    + f"; section {time.monotonic() - t0:.0f} s"})
    return out


OSC_STEADY_M = 0.05


def _lower_s(sched: GainSchedule) -> float:
    return sched.rungs[sched.index - 1].upper_s if sched.index else 0.0


def _kp(sched: GainSchedule) -> float:
    xy = sched.rungs[sched.index].design.xy
    return xy.kp if xy is not None else math.nan


def _steady(r: dict[str, float]) -> str:
    return "steady" if r["osc_m"] < OSC_STEADY_M else f"oscillating ({r['osc_m']:.2f} m)"


if __name__ == "__main__":
    import sys

    from .table import format_table

    print(format_table(run("--quick" in sys.argv)))
