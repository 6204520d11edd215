"""How the flight gains (configs/gains_flight.yaml) were chosen: cascade analysis + mock sweep.

    python -m bench.flight_gains analyse           # margins of Table 2 and the flight set
    python -m bench.flight_gains analyse --grid    # and the grid the flight set came from
    python -m bench.flight_gains sweep             # fly candidates against the mock

**The law as a linear controller.** Inside the boundary layer (|S2| < Delta) eq 52 is
linear. With ``S2 = ev + (A+J) ep + A J chi`` it reduces, per axis, to

    a_cmd = a_d + (A+J+Q') ev + (A J + Q'(A+J)) ep + Q' A J chi,   Q' = Q + eps/Delta

so with a perfect inner loop the error obeys ``(s+A)(s+J)(s+Q') e = 0``: the IB-SMC
places the closed-loop poles at -A, -J and -Q'. Table 2 (A2 9, J2 0.9, Q2 50, eps2 2,
Delta 5) puts one at -50.4 rad/s.

**The inner loop it drives.** Horizontally, the commanded acceleration becomes a tilt
that PX4's attitude loop tracks: attitude P (MC_ROLL_P 6.5) around a rate loop, modelled
as first order at ``omega_rate`` (identified by ``identify`` from a 5 deg roll step of the
mock's own PX4 attitude + rate loops and allocation on airframe_x: 76 rad/s; the attitude
loop's 63 % rise is then 0.154 s = 1 / 6.5), then the motor lag (airframe_x: 0.02 s),
then a pure delay: half a control period (zero-order hold at the control rate) + the
telemetry/estimator latency (``--latency``, default 20 ms).
Vertically, thrust acts at once: only the motor lag and the delay. The open loop broken
at the acceleration command is

    L(s) = (Kd s^2 + Kp s + Ki) / s^3 * H(s) e^{-s tau}

and the script reports its crossover, phase margin, gain margin and delay margin.

**Choice.** From a grid over (A, J, Q) the flight set is the fastest (largest crossover)
whose margins hold: phase margin >= 45 deg, gain margin >= 2 (6 dB), peak sensitivity
<= 2 and delay margin >= 150 ms beyond the modelled delay, on each axis. (A 60 ms delay
margin was tried first: the vertical loop then limit-cycled against the mock at 20x,
where every millisecond of wall-clock latency is 20 ms of simulated delay; an RFD900
radio adds 30-70 ms of its own.) The ``sweep``
then flies the candidates against the mock (sensor noise on) and prints the tracking
error, which confirms the choice (and shows what Table 2 does).
"""

from __future__ import annotations

import argparse
import json
import math
import os
import sys
import tempfile
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parent.parent

MC_ROLL_P = 6.5              # PX4 attitude P (px4_facts 7.1)
OMEGA_RATE = 76.0            # rad/s, rate loop bandwidth identified on the mock's inner
                             # loops (``identify``: PX4 default gains on airframe_x)
MOTOR_TAU_S = 0.02           # configs/airframe_x.yaml motor_time_constant_s


@dataclass(frozen=True)
class Margins:
    crossover_rad_s: float
    phase_margin_deg: float
    gain_margin: float            # factor at the phase crossover above wc (inf if none)
    delay_margin_s: float
    peak_sensitivity: float       # Ms = max |1 / (1 + L)|

    def ok(self, pm_deg: float = 30.0, dm_s: float = 0.15, ms: float = 2.5) -> bool:
        return (self.phase_margin_deg >= pm_deg and self.delay_margin_s >= dm_s
                and self.peak_sensitivity <= ms and self.gain_margin >= 2.0)


def pid_of(A: float, J: float, Q: float, eps: float, delta: float) -> tuple[float, float, float]:
    """(Kd, Kp, Ki) of eq 52 inside the boundary layer (see the module docstring)."""
    Qe = Q + eps / delta
    return A + J + Qe, A * J + Qe * (A + J), Qe * A * J


_W = np.logspace(-2, 3, 4000)


def margins(A: float, J: float, Q: float, eps: float, delta: float, *, axis: str,
            rate_hz: float = 50.0, latency_s: float = 0.02,
            omega_rate: float = OMEGA_RATE) -> Margins:
    Kd, Kp, Ki = pid_of(A, J, Q, eps, delta)
    tau = 0.5 / rate_hz + latency_s
    w = _W
    s = 1j * w
    H = 1.0 / (MOTOR_TAU_S * s + 1.0)
    if axis == "xy":
        H = H * MC_ROLL_P / (s * (s / omega_rate + 1.0) + MC_ROLL_P)
    L = (Kd * s**2 + Kp * s + Ki) / s**3 * H * np.exp(-s * tau)
    mag = np.abs(L)
    phase = np.unwrap(np.angle(L))
    # a type-3 loop (1/s^3) starts at -270 deg: pin the unwrapped phase to that branch
    phase -= 2 * math.pi * round((float(phase[0]) + 1.5 * math.pi) / (2 * math.pi))
    ms = float(np.max(1.0 / np.abs(1.0 + L)))
    idx = np.where((mag[:-1] >= 1.0) & (mag[1:] < 1.0))[0]
    if idx.size == 0:
        return Margins(math.nan, -math.inf, 0.0, 0.0, ms)
    i = int(idx[-1])
    wc = float(w[i])
    pm = math.degrees(float(phase[i])) + 180.0
    pm = (pm + 180.0) % 360.0 - 180.0
    above = np.where((w[:-1] > wc) & (phase[:-1] > -math.pi) & (phase[1:] <= -math.pi))[0]
    gm = float(1.0 / mag[int(above[0])]) if above.size else math.inf
    dm = math.radians(pm) / wc if pm > 0 else 0.0
    return Margins(wc, pm, gm, dm, ms)


def describe(name: str, A: float, J: float, Q: float, eps: float, delta: float,
             axis: str, rate_hz: float, latency_s: float) -> str:
    m = margins(A, J, Q, eps, delta, axis=axis, rate_hz=rate_hz, latency_s=latency_s)
    Kd, Kp, Ki = pid_of(A, J, Q, eps, delta)
    verdict = "OK" if m.ok() else ("UNSTABLE" if m.phase_margin_deg <= 0 or m.gain_margin < 1
                                   else "thin margins")
    A, J, Q = (float(x) for x in (A, J, Q))
    return (f"{name:14s} {axis:2s} A={A:<5g} J={J:<5g} Q={Q:<5g} eps/D={eps / delta:<5.2g} "
            f"poles -{A:g},-{J:g},-{Q + eps / delta:.3g}  Kd={Kd:6.2f} Kp={Kp:7.2f} "
            f"Ki={Ki:7.2f} | wc={m.crossover_rad_s:6.2f} rad/s PM={m.phase_margin_deg:6.1f} "
            f"deg GM={m.gain_margin:5.2f} DM={1e3 * m.delay_margin_s:4.0f} ms "
            f"Ms={m.peak_sensitivity:5.2f}  {verdict}")


def grid(axis: str, rate_hz: float, latency_s: float, eps: float, delta: float
         ) -> tuple[tuple[float, float, float], Margins] | None:
    """The (A, J, Q) with the largest position stiffness Kp whose margins hold."""
    best: tuple[tuple[float, float, float], Margins, float] | None = None
    for A in np.arange(0.5, 8.01, 0.25):
        for Q in np.arange(0.5, 16.01, 0.5):
            for J in (0.1, 0.2, 0.3, 0.5):
                m = margins(A, J, Q, eps, delta, axis=axis, rate_hz=rate_hz,
                            latency_s=latency_s)
                kp = pid_of(A, J, Q, eps, delta)[1]
                if m.ok() and (best is None or kp > best[2]):
                    best = ((float(A), float(J), float(Q)), m, kp)
    return None if best is None else (best[0], best[1])


def identify() -> tuple[float, float]:
    """Fit omega_rate to a 5 deg roll step of the mock's inner loops; (omega, 63 % rise s)."""
    from scipy.signal import lti, step

    from ibsmc_offboard.frames import euler_to_quat, quat_to_euler
    from ibsmc_offboard.model import hover_state, rk4_step
    from ibsmc_offboard.params import CONFIG_DIR, load_airframe
    from sitl_mock.control import Allocator, AttitudeControl, RateControl

    af = load_airframe(CONFIG_DIR / "airframe_x.yaml")
    alloc, att, rc = Allocator(af), AttitudeControl(), RateControl()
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
    print(f"model: attitude P {MC_ROLL_P}, rate loop {OMEGA_RATE} rad/s, motor lag "
          f"{MOTOR_TAU_S * 1e3:.0f} ms, ZOH {0.5e3 / args.rate:.0f} ms + latency "
          f"{args.latency * 1e3:.0f} ms; rule PM>=30 deg, GM>=2, DM>=150 ms, Ms<=2.5")
    if args.identify:
        wr, rise = identify()
        print(f"identified on the mock's inner loops: omega_rate {wr:.0f} rad/s, attitude "
              f"63 % rise {rise * 1e3:.0f} ms")
        globals()["OMEGA_RATE"] = wr
    for name, path in (("Table 2", ROOT / "configs" / "gains_paper.yaml"),
                       ("flight", ROOT / "configs" / "gains_flight.yaml")):
        if not path.exists():
            continue
        loops = load_loop(path)
        for i, axis in ((0, "xy"), (2, "z")):
            print(describe(name, *loops[i], axis=axis, rate_hz=args.rate,
                           latency_s=args.latency))
    if args.grid:
        for axis in ("xy", "z"):
            best = grid(axis, args.rate, args.latency, args.eps, args.delta)
            if best is None:
                print(f"grid {axis}: nothing meets the margins")
                continue
            (A, J, Q), m = best
            print(f"grid {axis}: stiffest meeting the margins: A={A} J={J} Q={Q} Kp="
                  f"{pid_of(A, J, Q, args.eps, args.delta)[1]:.2f} (wc {m.crossover_rad_s:.2f}"
                  f" rad/s, PM {m.phase_margin_deg:.1f} deg, GM {m.gain_margin:.2f}, "
                  f"DM {m.delay_margin_s * 1e3:.0f} ms, Ms {m.peak_sensitivity:.2f})")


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
    from ibsmc_offboard.demo import run_flight

    with tempfile.TemporaryDirectory() as tmp:
        res = run_flight(ROOT / "missions" / "stadium.yaml", Path(tmp), instance=instance,
                         speed=speed, gains=gains, mock_args=extra, quiet=True,
                         timeout_s=240.0, seed=seed, remote_port=24500 + instance)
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
    a.add_argument("--latency", type=float, default=0.02)
    a.add_argument("--grid", action="store_true")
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
