"""How the flight gains (configs/gains_flight.yaml) were chosen: cascade analysis + mock sweep.

    python -m bench.flight_gains analyse           # margins of Table 2 and the flight set
    python -m bench.flight_gains analyse --grid    # and the design the library makes
    python -m bench.flight_gains analyse --identify   # re-identify the mock's inner loop
    python -m bench.flight_gains sweep             # fly candidates against the mock

The design math (the law as a linear controller, the cascade model, the margins and the
grid search) is the library's: :mod:`ibsmc_offboard.control.gain_design`, which
``ibsmc-fly --gains auto`` runs in flight with the loop it identifies. This script runs it
offline on the mock's loop: attitude P (MC_ROLL_P 6.5) around the rate loop, identified
from the mock's own PX4 attitude + rate loops and allocation on airframe_x (``identify``,
a 5 deg roll step: 76 rad/s), the motor lag of airframe_x (20 ms), a 50 Hz zero-order
hold and 20 ms of telemetry/estimator latency (``--latency``, the median loop delay) with
its 95th percentile at 110 ms (``--p95``: a radio's jitter and a loaded host's stalls).

**Rule** (the library's one :class:`~ibsmc_offboard.control.gain_design.MarginRule`): per
axis the stiffest grid point (largest position gain Kp) with phase margin >= 30 deg, gain
margin >= 2, peak sensitivity <= 2.5, stable at 1.5 times the worst delay measured (p95
+ latency jitter + zero-order hold): for that link a delay margin of 150 ms beyond the
modelled 30 ms. The flight set is that design. (A 60 ms delay margin was tried first: the
vertical loop then limit-cycled against the mock at 20x, where every millisecond of
wall-clock latency is 20 ms of simulated delay; an RFD900 radio adds 30-70 ms of its own.)
The ``sweep`` then flies the candidates against the mock (sensor noise on) and prints the
tracking error, which confirms the choice (and shows what Table 2 does).
"""

from __future__ import annotations

import argparse
import json
import math
import os
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

from ibsmc_offboard.control.gain_design import (
    InnerLoop,
    MarginRule,
    Margins,
    MeasuredLoop,
    design_gains,
    pid_of,
)
from ibsmc_offboard.control.gain_design import margins as loop_margins

ROOT = Path(__file__).resolve().parent.parent

MC_ROLL_P = 6.5              # PX4 attitude P, MC_ROLL_P default (mc_att_control_params.c)
OMEGA_RATE = 76.0            # rad/s, rate loop bandwidth identified on the mock's inner
                             # loops (``identify``: PX4 default gains on airframe_x)
MOTOR_TAU_S = 0.02           # configs/airframe_x.yaml motor_time_constant_s


def mock_loop(omega_rate: float = OMEGA_RATE) -> InnerLoop:
    return InnerLoop(attitude_p=MC_ROLL_P, rate_bw_rad_s=omega_rate, motor_tau_s=MOTOR_TAU_S,
                     source="the mock's PX4 loops (bench.flight_gains identify)")


def margins(A: float, J: float, Q: float, eps: float, delta: float, *, axis: str,
            rate_hz: float = 50.0, latency_s: float = 0.02,
            omega_rate: float = OMEGA_RATE) -> Margins:
    """One axis's margins behind the mock's loop (``axis`` "xy" or "z")."""
    return loop_margins(A, J, Q, eps, delta, loop=mock_loop(omega_rate) if axis == "xy"
                        else None, motor_tau_s=MOTOR_TAU_S, tau_s=0.5 / rate_hz + latency_s)


def describe(name: str, A: float, J: float, Q: float, eps: float, delta: float,
             axis: str, rate_hz: float, latency_s: float, p95_s: float) -> str:
    m = margins(A, J, Q, eps, delta, axis=axis, rate_hz=rate_hz, latency_s=latency_s)
    Kd, Kp, Ki = pid_of(A, J, Q, eps, delta)
    rule = MarginRule()
    ok = m.meets(rule, rule.delay_margin_s(MeasuredLoop(latency_s, p95_s), rate_hz))
    verdict = "OK" if ok else ("UNSTABLE" if m.phase_margin_deg <= 0 or m.gain_margin < 1
                               else "thin margins")
    A, J, Q = (float(x) for x in (A, J, Q))
    return (f"{name:14s} {axis:2s} A={A:<5g} J={J:<5g} Q={Q:<5g} eps/D={eps / delta:<5.2g} "
            f"poles -{A:g},-{J:g},-{Q + eps / delta:.3g}  Kd={Kd:6.2f} Kp={Kp:7.2f} "
            f"Ki={Ki:7.2f} | {m.format()}  {verdict}")


def identify() -> tuple[float, float]:
    """Fit omega_rate to a 5 deg roll step of the mock's inner loops; (omega, 63 % rise s)."""
    from scipy.signal import lti, step

    from ibsmc_offboard.frames import euler_to_quat, quat_to_euler
    from ibsmc_offboard.model import hover_state, rk4_step
    from ibsmc_offboard.params import CONFIG_DIR, load_airframe
    from sitl_mock.airframe import load_airframe as mock_airframe
    from sitl_mock.control import Allocator, AttitudeControl, RateControl

    af = load_airframe(CONFIG_DIR / "airframe_x.yaml")
    # the mock's allocator on the mock's reading of the same file
    alloc = Allocator(mock_airframe(CONFIG_DIR / "airframe_x.yaml"))
    att, rc = AttitudeControl(), RateControl()
    hover = af.weight_n / alloc.max_thrust_n
    st = hover_state(af, frame="ned")
    dt, step_deg = 1.0 / 500, 5.0
    q_sp = euler_to_quat(math.radians(step_deg), 0.0, 0.0)
    rate_sp = (0.0, 0.0, 0.0)
    ys = []
    for k in range(1000):
        q = st.q.tolist()
        if k % 2 == 0:
            rate_sp = att.update((q[0], q[1], q[2], q[3]), q_sp)
        w = st.w.tolist()
        u = alloc.allocate(rc.update((w[0], w[1], w[2]), rate_sp, dt, landed=False), hover)
        rc.sat_pos, rc.sat_neg = alloc.saturation_flags()
        st = rk4_step(st, alloc.rotor_speeds(u), dt, af, "ned")
        ys.append(math.degrees(quat_to_euler(st.q.tolist())[0]) / step_deg)
    y = np.asarray(ys)
    t = np.arange(1, y.size + 1) * dt
    best = (math.inf, math.nan)
    for wr in np.arange(5.0, 200.0, 1.0):
        den = np.polymul([1.0 / wr, 1.0, MC_ROLL_P], [MOTOR_TAU_S, 1.0])
        _, yy = step(lti([MC_ROLL_P], den), T=t)
        err = float(np.sum((yy - y) ** 2))
        if err < best[0]:
            best = (err, float(wr))
    return best[1], float(t[int(np.argmax(y >= 1 - math.exp(-1)))])


def load_loop(path: Path) -> list[tuple[float, float, float, float, float]]:
    from ibsmc_offboard.params import load_gains

    t = load_gains(path).translational
    return [(t.A[i], t.J[i], t.Q[i], t.eps[i], t.delta) for i in range(3)]


def analyse(args: argparse.Namespace) -> None:
    omega = OMEGA_RATE
    if args.identify:
        omega, rise = identify()
        print(f"identified on the mock's inner loops: omega_rate {omega:.0f} rad/s, attitude "
              f"63 % rise {rise * 1e3:.0f} ms")
    print(f"model: attitude P {MC_ROLL_P}, rate loop {omega:.0f} rad/s, motor lag "
          f"{MOTOR_TAU_S * 1e3:.0f} ms, ZOH {0.5e3 / args.rate:.0f} ms + latency "
          f"{args.latency * 1e3:.0f} ms (p95 {args.p95 * 1e3:.0f} ms); rule "
          f"{MarginRule().describe()}")
    for name, path in (("Table 2", ROOT / "configs" / "gains_paper.yaml"),
                       ("flight", ROOT / "configs" / "gains_flight.yaml")):
        if not path.exists():
            continue
        loops = load_loop(path)
        for i, axis in ((0, "xy"), (2, "z")):
            print(describe(name, *loops[i], axis=axis, rate_hz=args.rate,
                           latency_s=args.latency, p95_s=args.p95))
    if args.grid:
        d = design_gains(mock_loop(omega), MeasuredLoop(args.latency, args.p95),
                         rate_hz=args.rate, eps=args.eps, delta=args.delta)
        print("design (ibsmc_offboard.control.gain_design.design_gains):")
        print("  " + d.format().replace("\n", "\n  "))


# ----------------------------------------------------------------------- sweep


def write_gains(path: Path, name: str, xy: tuple[float, float, float],
                z: tuple[float, float, float], eps: float, delta: float) -> None:
    path.write_text(
        f"type: gains\nversion: 1\nname: {name}\ntranslational:\n"
        f"  A: [{xy[0]}, {xy[0]}, {z[0]}]\n  J: [{xy[1]}, {xy[1]}, {z[1]}]\n"
        f"  Q: [{xy[2]}, {xy[2]}, {z[2]}]\n  eps: {eps}\n  delta: {delta}\n"
        "rotational:\n  A: 1.5\n  J: 3.0\n  Q: 5.0\n  eps: 10.0\n  delta: 5.0\n")


def fly_once(gains: Path, instance: int, speed: float, extra: list[str], seed: int
             ) -> dict[str, object]:
    from ibsmc_offboard.simflight import run_flight

    with tempfile.TemporaryDirectory() as tmp:
        res = run_flight(ROOT / "missions" / "stadium.yaml", Path(tmp), instance=instance,
                         speed=speed, gains=gains, mock_args=extra, quiet=True,
                         timeout_s=240.0, seed=seed)
    summ = res.get("summary") or {}
    tk = summ.get("tracking", {})
    return {"exit": res["exit_code"], "reason": res.get("reason"),
            "rms_3d_m": tk.get("rms_3d_m"), "max_3d_m": tk.get("max_3d_m"),
            "rms_n_m": tk.get("rms_n_m"), "rms_e_m": tk.get("rms_e_m"),
            "rms_d_m": tk.get("rms_d_m"), "saturated": summ.get("saturated_fraction"),
            "peak_tilt_deg": summ.get("peak_tilt_deg")}


CANDIDATES: list[tuple[str, tuple[float, float, float], tuple[float, float, float], float,
                       float]] = [
    ("table2", (9.0, 0.9, 50.0), (9.0, 0.9, 50.0), 2.0, 5.0),
    ("pm45", (0.5, 0.2, 2.0), (2.75, 0.5, 2.5), 0.5, 1.0),
    ("mid", (1.0, 0.3, 2.0), (2.75, 0.5, 2.5), 0.5, 1.0),
    ("flight", (2.25, 0.3, 1.0), (2.75, 0.5, 2.5), 0.5, 1.0),
    ("stiffer", (3.0, 0.3, 3.0), (2.75, 0.5, 2.5), 0.5, 1.0),
    ("z_dm74", (2.25, 0.3, 1.0), (5.25, 0.3, 4.5), 0.5, 1.0),
]


def sweep(args: argparse.Namespace) -> None:
    """Fly each candidate on the stadium against the mock (noise on), same seed."""
    with tempfile.TemporaryDirectory() as tmp:
        for name, xy, z, eps, delta in CANDIDATES:
            path = Path(tmp) / f"{name}.yaml"
            write_gains(path, name, xy, z, eps, delta)
            m_xy = margins(*xy, eps, delta, axis="xy")
            m_z = margins(*z, eps, delta, axis="z")
            t0 = time.monotonic()
            res = fly_once(path, args.instance, args.speed, args.mock_args, args.seed)
            print(json.dumps({"gains": name, "xy": xy, "z": z,
                              "pm_xy_deg": round(m_xy.phase_margin_deg, 1),
                              "dm_xy_ms": round(1e3 * m_xy.delay_margin_s),
                              "pm_z_deg": round(m_z.phase_margin_deg, 1),
                              "dm_z_ms": round(1e3 * m_z.delay_margin_s),
                              "wall_s": round(time.monotonic() - t0, 1), **res}), flush=True)


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="python -m bench.flight_gains")
    sub = p.add_subparsers(dest="cmd", required=True)
    a = sub.add_parser("analyse")
    a.add_argument("--rate", type=float, default=50.0)
    a.add_argument("--latency", type=float, default=0.02, help="median loop delay, s")
    a.add_argument("--p95", type=float, default=0.11, help="its 95th percentile, s")
    a.add_argument("--grid", action="store_true", help="and the library's design for it")
    a.add_argument("--identify", action="store_true",
                   help="re-identify omega_rate from the mock's inner loops first")
    a.add_argument("--eps", type=float, default=0.5)
    a.add_argument("--delta", type=float, default=1.0)
    s = sub.add_parser("sweep")
    s.add_argument("--instance", type=int, default=66, help="mock instance; the client "
                   "listens on 24500 + instance")
    s.add_argument("--speed", type=float, default=10.0)
    s.add_argument("--seed", type=int, default=8)
    s.add_argument("mock_args", nargs="*", help="extra mock options, after --")
    args = p.parse_args(argv)
    os.environ.setdefault("PYTHONUNBUFFERED", "1")
    if args.cmd == "analyse":
        analyse(args)
    else:
        sweep(args)
    return 0


if __name__ == "__main__":
    sys.exit(main())
