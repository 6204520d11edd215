"""The lockstep pair's speed: ``python -m bench.bench_lockstep [--runs 3] [--mission M]``.

One flight as the campaign flies it (:func:`bench.campaign.run_flight_client_first`: a
real ``ibsmc-fly --lockstep`` and a real ``ibsmc-sim --lockstep --speed 0`` on free ports,
the stadium mission, GPS noise on), ``--runs`` times with one seed. Per run: the vehicle
time flown (the mock's closing line), the wall time, the CPU seconds of the mock (its
own, read before it stops) and of the whole pair (this process's children: the mock and
``ibsmc-fly``), and a digest of the truth and the flight log (the same seed must give the
same bytes). Printed: the medians, and the real-time factor per core = vehicle time / CPU
seconds of the pair (what one core flies when the pair fills it; a campaign with one
pair per core flies that much per core).
"""

from __future__ import annotations

import argparse
import hashlib
import resource
import statistics
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

from .campaign import STADIUM, _stopped_at, run_flight_client_first


def _children_cpu_s() -> float:
    c = resource.getrusage(resource.RUSAGE_CHILDREN)
    return c.ru_utime + c.ru_stime


def fly_once(mission: Path, out: Path, seed: int) -> dict[str, Any]:
    cpu0, t0 = _children_cpu_s(), time.monotonic()
    res = run_flight_client_first(mission, out, speed=0.0, controller="ibsmc", seed=seed,
                                  timeout_s=600.0, mock_args=[], fly_args=["--quiet"])
    wall, cpu = time.monotonic() - t0, _children_cpu_s() - cpu0
    sim = _stopped_at(str(res.get("mock_clock") or ""))
    digest = hashlib.blake2b(digest_size=8)
    for name in ("truth.csv", "flight.csv"):
        digest.update((out / name).read_bytes())
    return {"exit": res.get("exit_code"), "sim_s": sim, "wall_s": wall, "cpu_s": cpu,
            "mock_cpu_s": float(res.get("mock_cpu_s", float("nan"))),
            "digest": digest.hexdigest(), "clock": res.get("mock_clock", "")}


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="python -m bench.bench_lockstep",
                                description=__doc__.split("\n\n")[0])
    p.add_argument("--runs", type=int, default=3)
    p.add_argument("--seed", type=int, default=7)
    p.add_argument("--mission", type=Path, default=STADIUM)
    args = p.parse_args(argv)
    runs = []
    with tempfile.TemporaryDirectory() as tmp:
        for k in range(args.runs):
            r = fly_once(args.mission, Path(tmp) / f"r{k}", args.seed)
            runs.append(r)
            print(f"run {k + 1}: exit {r['exit']}, {r['sim_s']:.1f} s of vehicle time in "
                  f"{r['wall_s']:.1f} s wall, CPU {r['cpu_s']:.2f} s (mock "
                  f"{r['mock_cpu_s']:.2f} s, ibsmc-fly {r['cpu_s'] - r['mock_cpu_s']:.2f} s),"
                  f" per core {r['sim_s'] / r['cpu_s']:.1f}x, bytes {r['digest']}",
                  flush=True)
    med = {k: statistics.median(r[k] for r in runs)
           for k in ("sim_s", "wall_s", "cpu_s", "mock_cpu_s")}
    same = len({r["digest"] for r in runs}) == 1
    print(f"lockstep pair, {args.mission.name}, seed {args.seed}, {len(runs)} runs (medians):"
          f" vehicle {med['sim_s']:.1f} s, wall {med['wall_s']:.1f} s (real-time factor "
          f"{med['sim_s'] / med['wall_s']:.1f}), CPU {med['cpu_s']:.2f} s (mock "
          f"{med['mock_cpu_s']:.2f} s, ibsmc-fly {med['cpu_s'] - med['mock_cpu_s']:.2f} s): "
          f"real-time factor per core {med['sim_s'] / med['cpu_s']:.1f}x; truth and log "
          f"{'the same bytes in every run' if same else 'DIFFER between runs'}")
    return 0 if same and all(r["exit"] == 0 for r in runs) else 1


if __name__ == "__main__":
    sys.exit(main())
