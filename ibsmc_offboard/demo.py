"""The README's main command: fly the stadium mission against the mock, faster than real time.

    python -m ibsmc_offboard.demo --out out/demo        (what ``make demo`` runs)

Starts the mock PX4 (``python -m sitl_mock`` on its own instance, sensor noise on, at
``--speed``), flies ``missions/stadium.yaml`` with ``ibsmc-fly`` against it, and leaves in
``--out``: the flight log (``flight.csv``), the mock's ground truth (``truth.csv``), the
result (``summary.json``), the tracking plots (``tracking.png``: desired and flown per
axis and the error; ``track_3d.png``) and both programs' output. It prints the summary
and exits 0 only if the flight landed (and disarmed).

:func:`~ibsmc_offboard.simflight.run_flight` is the machinery (the tests, the gain sweep
and the benches run it from :mod:`ibsmc_offboard.simflight`; the names stay importable
from here for the campaign, which another change owns).
"""

from __future__ import annotations

import argparse
import sys
import time
from collections.abc import Sequence
from pathlib import Path

from .flight.controllers import CONTROLLERS
from .simflight import (
    FLY_NICE,
    STADIUM,
    STADIUM_HOME,
    contact_in_flight,
    contact_text,
    flight_outputs,
    flight_result,
    fly_command,
    mock_closing_line,
    mock_command,
    read_truth,
    run_flight,
    stop_process,
    truth_errors,
)

__all__ = ["FLY_NICE", "STADIUM", "STADIUM_HOME", "flight_outputs", "flight_result",
           "fly_command", "main", "mock_closing_line", "mock_command", "plot", "read_truth",
           "run_flight", "stop_process", "truth_errors"]

def plot(out: Path) -> list[Path]:
    """The tracking plots of ``out/flight.csv`` (the report's figures, reused)."""
    from .report import figure_position_error, figure_track_3d, load_flight

    flight = load_flight(out / "flight.csv")
    paths = []
    for name, fig in (("tracking.png", figure_position_error([flight])),
                      ("track_3d.png", figure_track_3d([flight]))):
        fig.savefig(out / name, dpi=110)
        paths.append(out / name)
    return paths


def main(argv: Sequence[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="python -m ibsmc_offboard.demo",
                                description="Fly the stadium mission against the mock PX4.")
    p.add_argument("--out", type=Path, default=Path("out/demo"))
    p.add_argument("--mission", type=Path, default=STADIUM)
    p.add_argument("--instance", type=int, default=0,
                   help="mock instance: its system id is I+1 (ports are free ones)")
    p.add_argument("--speed", type=float, default=5.0,
                   help="the mock's speed-up ceiling (default 5; 0: as fast as the host goes)")
    p.add_argument("--free-run", action="store_true",
                   help="no lockstep: the mock runs on the wall clock and the client keeps up "
                        "as it can (what a client that does not stamp its setpoints gets)")
    p.add_argument("--controller", choices=tuple(CONTROLLERS),
                   default="ibsmc")
    p.add_argument("--disturbance", action="store_true", help="the paper's d1/d2 (docs/math.md §6)")
    p.add_argument("--seed", type=int, default=1)
    args = p.parse_args(argv)
    t0 = time.monotonic()
    mock_args = ["--paper-disturbance"] if args.disturbance else []
    res = run_flight(args.mission, args.out, instance=args.instance, speed=args.speed,
                     lockstep=not args.free_run, controller=args.controller,
                     mock_args=mock_args, seed=args.seed)
    wall = time.monotonic() - t0
    truth = res.get("truth", {})
    if "tracking_vs_truth" in truth:
        t = truth["tracking_vs_truth"]
        e = truth["estimate_minus_truth"]
        print(f"against the mock's truth: tracking RMS 3-D {t['rms_3d_m']:.3f} m, max "
              f"{t['max_3d_m']:.3f} m (the estimate itself is off by {e['rms_3d_m']:.3f} m "
              "RMS: GPS)")
    if res.get("true_height_max_m") is not None:
        print(f"true height max {res['true_height_max_m']:.2f} m above home")
    if res.get("mock_clock"):
        print(f"mock: {res['mock_clock'].removeprefix('ibsmc-sim: ')}")
    if (args.out / "flight.csv").exists():
        try:
            for path in plot(args.out):
                print(f"plot: {path}")
        except Exception as exc:  # a plot failure must not hide the flight's outcome
            print(f"plot failed: {exc}", file=sys.stderr)
    print(f"outputs in {args.out} ({wall:.1f} s wall)")
    landed = bool(res.get("landed")) and res.get("exit_code") == 0
    if not landed:
        print(f"demo: the flight did not land (exit {res.get('exit_code')}); see "
              f"{args.out / 'fly.log'}", file=sys.stderr)
    crash = contact_in_flight(res)
    if crash is not None:
        print(f"demo: the vehicle {contact_text(crash)}, outside its landing: a crash on a "
              f"real airframe (the mock's ground let it fly on); see {args.out / 'truth.csv'}",
              file=sys.stderr)
    return 0 if landed and crash is None else 1


if __name__ == "__main__":
    sys.exit(main())
