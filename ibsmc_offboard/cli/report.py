"""``ibsmc-report FLIGHT [OTHER] --out DIR``: the paper's figures and metrics of a flight.

A thin argparse layer over :func:`ibsmc_offboard.report.run`.
"""

from __future__ import annotations

import argparse
import sys
from collections.abc import Sequence
from pathlib import Path

from ..errors import IbsmcError
from . import OneLineParser, error_exit, integer, output_dir


def build_parser() -> argparse.ArgumentParser:
    p = OneLineParser(
        prog="ibsmc-report",
        description="Figures (paper Figures 4-7 and 11) and metrics of one flight, or of "
                    "two or three overlaid (e.g. IB-SMC, the --controller px4 baseline "
                    "and PX4's own mission, --controller px4-mission). "
                    "Reads ibsmc-fly flight logs (CSV) and PX4 ULogs (.ulg).")
    p.add_argument("flights", nargs="+", metavar="FLIGHT",
                   help="flight log CSV or PX4 ULog; give two or three to compare")
    p.add_argument("--out", type=output_dir("--out"), default="report", metavar="DIR",
                   help="output directory for the PNGs, metrics.json and report.html "
                        "(default: ./report)")
    p.add_argument("--label", action="append", default=[], metavar="TEXT",
                   help="label of a flight in figures and tables (repeat for the others); "
                        "default: from the log's controller column")
    p.add_argument("--title", default="", help="page title")
    p.add_argument("--dpi", type=integer("--dpi", 20, 600), default=110,
                   help="PNG resolution (default 110)")
    p.add_argument("-q", "--quiet", action="store_true", help="do not print the metrics")
    return p


def main(argv: Sequence[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    if len(args.flights) > 3:
        print("ibsmc-report: error: give one flight, or two or three to compare",
              file=sys.stderr)
        return 2
    # Imported here so that --help is quick and needs no matplotlib.
    from ..report import ReportConfig, format_metrics, run

    cfg = ReportConfig(paths=tuple(Path(f) for f in args.flights), out_dir=Path(args.out),
                       labels=tuple(args.label), title=args.title, dpi=args.dpi)
    try:
        result = run(cfg)
    except IbsmcError as exc:
        print(f"ibsmc-report: {exc}", file=sys.stderr)
        return exc.exit_code
    except OSError as exc:              # an output that cannot be written (a full disk)
        return error_exit("ibsmc-report", exc, sys.stderr)
    for note in result.notes:
        print(f"ibsmc-report: note: {note}", file=sys.stderr)
    if not args.quiet:
        print(format_metrics(result.flights))
    print(f"wrote {result.html} ({len(result.figures)} figures, {result.metrics_json.name})")
    return 0


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
