"""The stadium three ways against the mock: the IB-SMC, PX4's offboard P-PID
(``--controller px4``) and PX4's own mission mode (``--controller px4-mission``).

    python examples/three_way.py [--speed 1] [--out out/three_way]

Each flight gets its own mock (same seed, so the same GPS noise), starts at vehicle time
12 s, and is written to ``OUT/<controller>/flight.csv``; then ``ibsmc-report`` puts the
three side by side in ``OUT/report``. A loaded host should fly at ``--speed 1``.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from ibsmc_offboard.report import ReportConfig, format_metrics, run
from ibsmc_offboard.simflight import run_flight

ROOT = Path(__file__).resolve().parent.parent
CONTROLLERS = ("ibsmc", "px4", "px4-mission")


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--speed", type=float, default=1.0)
    p.add_argument("--out", type=Path, default=Path("out/three_way"))
    p.add_argument("--seed", type=int, default=7)
    args = p.parse_args()
    logs = []
    for k, controller in enumerate(CONTROLLERS):
        res = run_flight(ROOT / "missions" / "stadium.yaml", args.out / controller,
                         instance=20 + k, speed=args.speed, controller=controller,
                         seed=args.seed, quiet=True, timeout_s=600.0,
                         fly_args=["--start-at", "12", "--telemetry-timeout", "2"])
        truth = (res.get("truth") or {}).get("tracking_vs_truth") or {}
        print(f"{controller}: exit {res['exit_code']} ({res.get('reason')}); against the "
              f"truth RMS 3-D {truth.get('rms_3d_m', float('nan')):.3f} m")
        if res["exit_code"] != 0:
            return 1
        logs.append(Path(res["paths"]["log"]))
    result = run(ReportConfig(paths=tuple(logs), out_dir=args.out / "report"))
    print(format_metrics(result.flights))
    print(f"report: {result.html}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
