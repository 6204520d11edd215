"""The mock's physics step and the flight log's row formatting, before and after the
campaign's speed-up: ``python -m bench.bench_physics`` from the repo root.

Before is the code as it was (bench/physics_reference.py: ``rk4_step`` on arrays with its
generator expressions, ``World.step`` building a PlantState of five arrays each step;
the log's ``repr(round(v, 6))`` per value); after is the code in use (plain floats
written out; the fixed-point shortcut). Batches of each are interleaved (A B A B ...),
so a machine busy for a moment slows both alike; printed: the median time per call,
before / after, and their ratio, one run. Each pair is first checked to give the same
result (the same floats, the same text), else the figures would mean nothing.
"""

from __future__ import annotations

import argparse
import random
from collections.abc import Callable, Sequence

import numpy as np

from bench.bench_core import time_interleaved_us
from bench.physics_reference import ReferenceWorld, ref_rk4_step, reference_world
from ibsmc_offboard.flightlog import _format, _format_row
from ibsmc_offboard.model import hover_state, rk4_step
from ibsmc_offboard.params import load_airframe
from sitl_mock.config import DEFAULT_AIRFRAME
from sitl_mock.world import NoiseStreams, WindConfig, World

AIRFRAME = load_airframe(DEFAULT_AIRFRAME)
DT = 0.002      # the mock's 500 Hz (sitl_mock/config.py physics_rate_hz)


def _worlds() -> tuple[ReferenceWorld, World]:
    """Both worlds airborne in a campaign-like draw: wind, turbulence, a weak motor, the
    paper's disturbances on."""
    kw = {"wind": WindConfig((3.0, -2.0, 0.0), 0.6), "paper_disturbances": True}
    a = reference_world(AIRFRAME, DT, 5, **kw)
    b = World(AIRFRAME, DT, NoiseStreams(5), **kw)  # type: ignore[arg-type]
    climb = (AIRFRAME.hover_rotor_speed_rad_s * 1.15,) * 4
    for w in (a, b):
        w.set_motor_efficiency(1, 0.85)
        for i in range(500):
            w.step(climb, i * DT)
        w.paper_t0 = 500 * DT
    return a, b


def _stepper(w: ReferenceWorld | World) -> Callable[[], None]:
    """One step of ``w`` near hover, reading the state every fifth step (the mock's
    100 Hz estimator does)."""
    h = AIRFRAME.hover_rotor_speed_rad_s
    cmd = (h * 1.02, h * 1.05, h * 1.01, h * 1.02)
    k = [0]

    def step() -> None:
        k[0] += 1
        w.step(cmd, 1.0 + k[0] * DT)
        if k[0] % 5 == 0:
            w.state.p.tolist()
    return step


def _log_row(rnd: random.Random) -> list[object]:
    """A flight log row's values as ibsmc-fly hands them over (full-precision floats,
    a few ints, text, a flag)."""
    return [*(rnd.uniform(-30.0, 30.0) for _ in range(36)), 0.0, 1e-5, 4, "track", False,
            None, 1234]


def check() -> None:
    """Raise AssertionError unless before and after agree."""
    s = hover_state(AIRFRAME)
    cmd = [150.0, 160.0, 140.0, 155.0]
    a = ref_rk4_step(s, cmd, DT, AIRFRAME, "ned", (0.1, -0.2, 0.0), (0.0, 1e-3, 0.0))
    b = rk4_step(s, cmd, DT, AIRFRAME, "ned", (0.1, -0.2, 0.0), (0.0, 1e-3, 0.0))
    for name in ("p", "v", "q", "w", "rotor"):
        assert getattr(a, name).tolist() == getattr(b, name).tolist(), name
    wa, wb = _worlds()
    fa, fb = _stepper(wa), _stepper(wb)
    for _ in range(2000):
        fa()
        fb()
    for name in ("p", "v", "q", "w", "rotor"):
        assert getattr(wa.state, name).tolist() == getattr(wb.state, name).tolist(), name
    assert not wb.on_ground
    row = _log_row(random.Random(1))
    assert _format_row(row) == [_format(v) for v in row]


def main(argv: Sequence[str] | None = None) -> None:
    p = argparse.ArgumentParser(prog="python -m bench.bench_physics", description=__doc__,
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("-n", type=int, default=20000, help="calls of each (default 20000)")
    args = p.parse_args(argv)
    check()
    s = hover_state(AIRFRAME)
    cmd = [150.0, 160.0, 140.0, 155.0]
    f, t = (0.1, -0.2, 0.0), (0.0, 1e-3, 0.0)
    wa, wb = _worlds()
    row = _log_row(random.Random(1))
    cases: list[tuple[str, Callable[[], object], Callable[[], object]]] = [
        ("rk4_step (PlantState in and out)",
         lambda: ref_rk4_step(s, cmd, DT, AIRFRAME, "ned", f, t),
         lambda: rk4_step(s, cmd, DT, AIRFRAME, "ned", f, t)),
        ("World.step (airborne, wind, gusts, weak motor, d1/d2)", _stepper(wa), _stepper(wb)),
        ("flight log row (43 values)", lambda: [_format(v) for v in row],
         lambda: _format_row(row)),
    ]
    print(f"{'':56s} {'before us':>10s} {'after us':>10s} {'ratio':>6s}")
    for name, before, after in cases:
        tb, ta = time_interleaved_us([before, after], n=args.n)
        mb, ma = float(np.median(tb)), float(np.median(ta))
        print(f"{name:56s} {mb:10.2f} {ma:10.2f} {mb / ma:6.2f}")
    steps = 500 * 110     # a stadium flight: about 110 s of vehicle time at 500 Hz
    print(f"(a stadium flight steps the world about {steps} times, some of them resting)")


if __name__ == "__main__":
    main()
