"""``ibsmc-replicate``: the paper's simulation (section 4.1) offline, with its figures.

A thin argparse layer over ``ibsmc_offboard.replicate.run`` (one reading, ``--reading``)
and ``ibsmc_offboard.replicate_page.all_readings`` (``--all-readings``: every reading, one
table, one HTML page). Bad options or config files give one line on stderr and exit 2; no
traceback.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
from collections.abc import Sequence
from pathlib import Path
from typing import Any, NoReturn

from ..errors import IbsmcError, UsageError
from ..params import CONFIG_DIR, load_airframe, load_gains
from . import error_exit, integer, number, output_dir


class _Parser(argparse.ArgumentParser):
    def error(self, message: str) -> NoReturn:
        raise UsageError(message)


def _on_off(text: str) -> bool:
    v = text.strip().lower()
    if v in ("on", "yes", "true", "1"):
        return True
    if v in ("off", "no", "false", "0"):
        return False
    raise argparse.ArgumentTypeError(f"expected on or off, got {text!r}")


# The readings, by name (kept in step with replicate.READINGS by a test; listed here so
# that building the parser does not import the simulation).
READING_CHOICES = ("literal", "d2-acceleration", "command-filter", "combined",
                   "command-filter-output", "rotor-limited")


def build_parser() -> argparse.ArgumentParser:
    p = _Parser(prog="ibsmc-replicate",
                description="Reproduce the simulation of Tsai et al. (Processes 2021, "
                            "section 4.1): both IB-SMC loops, Tables 1-2, the paper's "
                            "reference and disturbances, in the paper's z-up frame.")
    p.add_argument("--airframe", default=str(CONFIG_DIR / "airframe_paper.yaml"),
                   help="airframe YAML (default: configs/airframe_paper.yaml, Table 1)")
    p.add_argument("--gains", default=str(CONFIG_DIR / "gains_paper.yaml"),
                   help="gains YAML (default: configs/gains_paper.yaml, Table 2)")
    p.add_argument("--reading", choices=READING_CHOICES, default="literal",
                   help="which reading of what the paper leaves open (default literal; "
                        "--list-readings says what each is)")
    p.add_argument("--all-readings", action="store_true",
                   help="run every reading: one table beside the paper's figures and "
                        "Figures 4-7 of each, in OUT/index.html")
    p.add_argument("--list-readings", action="store_true",
                   help="print each reading in one line and exit")
    p.add_argument("--seed", type=integer("--seed", 0, 2**32 - 1), default=0,
                   help="seed of the disturbance noise")
    p.add_argument("--out", type=output_dir("--out"), default="out/replicate",
                   help="directory for summary.json, timeseries.csv and the figures "
                        "(with --all-readings: one directory per reading, the table and "
                        "index.html)")
    p.add_argument("--no-figures", action="store_true", help="do not write the PNG figures")
    p.add_argument("--json", action="store_true",
                   help="print one JSON object on stdout instead of the table")
    p.add_argument("--control-rate", type=float, default=1000.0, metavar="HZ",
                   help="control rate of both loops (default 1000 Hz)")
    p.add_argument("--physics-substeps", type=int, default=4, metavar="N",
                   help="RK4 steps per control period (default 4: physics at 4 kHz)")
    p.add_argument("--duration", type=number("--duration", 0.001, 600.0), default=10.0,
                   metavar="S",
                   help="simulated time (default 10 s, the paper's)")
    p.add_argument("--rotor-limits", type=_on_off, default=None, metavar="on|off",
                   help="pass T and M through eq 30 and clamp rotor speeds to the "
                        "airframe's range (default: the reading's; off but for "
                        "rotor-limited)")
    p.add_argument("--disturbance", type=_on_off, default=True, metavar="on|off",
                   help="the paper's force and torque disturbances (default on)")
    p.add_argument("--diff-tau", type=float, default=0.0, metavar="S",
                   help="time constant of the first-order filter on the attitude-reference "
                        "differences (default 0: plain backward differences)")
    p.add_argument("--eta-dot", choices=("body", "euler"), default="body",
                   help="Euler rates fed to the attitude law: body rates w as the paper "
                        "(default) or W^-1 w (eq 3)")
    return p


def _fmt(v: Any, unit: str = "") -> str:
    if v is None:
        return "n/a"
    if isinstance(v, float):
        if not math.isfinite(v):
            return str(v)
        return f"{v:.6g}{unit}"
    return str(v)


def format_table(s: dict[str, Any]) -> str:
    """The summary as a readable table, the paper's figures beside ours."""
    lines = ["IB-SMC replication of Tsai et al. 2021, section 4.1 (paper z-up frame)", ""]
    o = s["options"]
    lines.append(f"reading: {o['reading']}; d2 as {o['d2']}")
    lines.append(f"options: control {o['control_rate_hz']:g} Hz, physics "
                 f"{o['physics_rate_hz']:g} Hz RK4, seed {o['seed']}, rotor limits "
                 f"{'on' if o['rotor_limits'] else 'off'}, disturbance "
                 f"{'on' if o['disturbance'] else 'off'}, eta_dot {o['eta_dot']}, "
                 f"differentiator: {o['differentiator']}")
    lines.append("")
    lines.append(f"{'quantity':<34}{'x':>13}{'y':>13}{'z':>13}")
    rows = [("error at 5 s (m), this run", s["error_at_5s_m"]),
            ("error at 5 s (m), paper", s["paper_error_at_5s_m"]),
            ("RMS error 0-10 s (m)", s["rms_error_m"]),
            ("max |error| 0-10 s (m)", s["max_abs_error_m"])]
    for w, vals in s.get("windows", {}).items():
        rows.append((f"max |error| {w} (m)", vals["max_abs_error_m"]))
    for name, vals in rows:
        lines.append(f"{name:<34}" + "".join(f"{_fmt(vals[a]):>13}" for a in "xyz"))
    lines.append("")
    lines.append(f"{'':<34}{'roll':>13}{'pitch':>13}{'yaw':>13}")
    pk = s["peak_attitude_deg"]
    lines.append(f"{'peak |attitude| (deg)':<34}"
                 + "".join(f"{_fmt(pk[a]):>13}" for a in ("roll", "pitch", "yaw")))
    for w, vals in s.get("windows", {}).items():
        pw = vals["peak_attitude_deg"]
        lines.append(f"{'peak |attitude| ' + w + ' (deg)':<34}"
                     + "".join(f"{_fmt(pw[a]):>13}" for a in ("roll", "pitch", "yaw")))
    lines.append("")
    lines.append(f"{'|M| (N m)':<34}{'roll':>22}{'pitch':>22}{'yaw':>22}")
    for kind in ("commanded", "applied"):
        tr = s["torque_abs_range_n_m"][kind]
        for lo, hi, label in (("min", "max", "min..max"), ("p05", "p95", "p5..p95")):
            lines.append(f"{kind + ' ' + label:<34}"
                         + "".join(f"{_fmt(tr[a][lo]) + '..' + _fmt(tr[a][hi]):>22}"
                                   for a in ("roll", "pitch", "yaw")))
    pr = s["paper_torque_range_n_m"]
    lines.append(f"{'torque range, paper (N m)':<34}{pr[0]:g}..{pr[1]:g}")
    th = s["thrust_range_n"]
    lines.append(f"thrust commanded {_fmt(th['commanded']['min'])} .. "
                 f"{_fmt(th['commanded']['max'])} N, applied {_fmt(th['applied']['min'])} .. "
                 f"{_fmt(th['applied']['max'])} N")
    lines.append("")
    for note in s["notes"]:
        lines.append(f"note: {note}")
    lines.append(f"wall time {s['wall_time_s']:.2f} s, real-time factor "
                 f"{s['real_time_factor']:.1f}")
    return "\n".join(lines)


def main(argv: Sequence[str] | None = None) -> int:
    try:
        return _main(argv)
    except (IbsmcError, KeyboardInterrupt) as exc:
        return error_exit("ibsmc-replicate", exc, sys.stderr)


def _main(argv: Sequence[str] | None) -> int:
    from ..replicate import READINGS, config_for_reading, run, write_outputs

    args = build_parser().parse_args(argv)
    if args.list_readings:
        for r in READINGS.values():
            print(f"{r.name}: {r.statement}")
        return 0
    common: dict[str, Any] = {
        "airframe": load_airframe(args.airframe), "gains": load_gains(args.gains),
        "duration_s": args.duration, "control_rate_hz": args.control_rate,
        "physics_substeps": args.physics_substeps, "seed": args.seed,
        "disturbance": args.disturbance}
    if args.all_readings:
        return _all_readings(args, common)
    extra: dict[str, Any] = {"diff_tau_s": args.diff_tau, "eta_dot": args.eta_dot}
    if args.rotor_limits is not None:
        extra["rotor_limits"] = args.rotor_limits
    config = config_for_reading(args.reading, **common, **extra)
    result = run(config)
    try:
        files = write_outputs(result, args.out, figures=not args.no_figures)
    except OSError as exc:
        raise UsageError(f"cannot write to {args.out}: {exc}") from None
    summary = result.summary()
    summary["files"] = files
    if args.json:
        print(json.dumps(summary))
    else:
        print(format_table(summary))
        print(f"wrote {', '.join(files)}")
    return 0


def _all_readings(args: argparse.Namespace, common: dict[str, Any]) -> int:
    from ..replicate_page import all_readings, markdown_table

    given = [opt for opt, on in (("--reading", args.reading != "literal"),
                                 ("--rotor-limits", args.rotor_limits is not None),
                                 ("--diff-tau", args.diff_tau != 0.0),
                                 ("--eta-dot", args.eta_dot != "body")) if on]
    if given:
        raise UsageError(f"--all-readings runs each reading with its own options; "
                         f"{', '.join(given)} does not apply")
    summaries, files, wall = all_readings(args.out, figures=not args.no_figures,
                                          **common)
    if args.json:
        print(json.dumps({"readings": {s["reading"]: s for s in summaries},
                          "files": files, "wall_time_s": wall}))
    else:
        print(markdown_table(summaries), end="")
        print(f"{len(summaries)} readings, runs and figures in {wall:.1f} s wall time; "
              f"wrote {Path(args.out) / 'index.html'} and {len(files) - 1} other files")
    return 0


if __name__ == "__main__":
    sys.exit(main())
