"""The lockstep pair's speed: ``python -m bench.bench_lockstep [--runs 3] [--mission M]``.

One flight as the campaign flies it (:func:`bench.campaign.run_flight_client_first`: a
real ``ibsmc-fly --lockstep`` and a real ``ibsmc-sim --lockstep --speed 0`` on free ports,
the stadium mission, GPS noise on), ``--runs`` times with one seed. Per run: the vehicle
time flown (the mock's closing line), the wall time, the CPU seconds of the mock (its
own, read before it stops) and of the whole pair (this process's children: the mock and
``ibsmc-fly``), and a digest of the truth and the flight log (the same seed must give the
same bytes). Printed: the medians, and the real-time factor per core = vehicle time / CPU
seconds of the pair (what one core flies when the pair fills it; a campaign with one
pair per core flies that much per core), with its split: the mock, ``ibsmc-fly``, and the
start-up inside each (the CPU of a process that only imports what the command imports:
``import sitl_mock.cli``, ``import ibsmc_offboard.cli.fly``; the interpreter's own start
included; in the environment the flights' processes get,
:func:`ibsmc_offboard.simproc.child_env`).

Before the runs the two packages are byte-compiled (``compileall``, as ``make venv`` and
an installed wheel have them), so that a ``PYTHONDONTWRITEBYTECODE`` environment does not
make every process compile its modules again (some 0.1-0.2 s of CPU a process).
"""

from __future__ import annotations

import argparse
import compileall
import hashlib
import resource
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

from ibsmc_offboard.simproc import child_env

from .campaign import STADIUM, _stopped_at, run_flight_client_first


def _children_cpu_s() -> float:
    c = resource.getrusage(resource.RUSAGE_CHILDREN)
    return c.ru_utime + c.ru_stime


ROOT = Path(__file__).resolve().parent.parent
STARTUP = {"mock": "import sitl_mock.cli", "fly": "import ibsmc_offboard.cli.fly"}


def startup_cpu_s(code: str) -> float:
    """CPU seconds (user + system) of a fresh interpreter running ``code``, in the
    environment the flights' processes get (:func:`ibsmc_offboard.simproc.child_env`)."""
    cpu0 = _children_cpu_s()
    subprocess.run([sys.executable, "-c", code], check=True, cwd=ROOT, env=child_env())
    return _children_cpu_s() - cpu0


def fly_once(mission: Path, out: Path, seed: int) -> dict[str, Any]:
    cpu0, t0 = _children_cpu_s(), time.monotonic()
    res = run_flight_client_first(mission, out, speed=0.0, controller="ibsmc", seed=seed,
                                  timeout_s=600.0, mock_args=[], fly_args=["--quiet"])
    wall, cpu = time.monotonic() - t0, _children_cpu_s() - cpu0
    sim = _stopped_at(str(res.get("mock_clock") or ""))
    digest = hashlib.blake2b(digest_size=8)
    for name in ("truth.csv", "flight.csv"):
        digest.update((out / name).read_bytes())
    out_ = {"exit": res.get("exit_code"), "sim_s": sim, "wall_s": wall, "cpu_s": cpu,
            "mock_cpu_s": float(res.get("mock_cpu_s", float("nan"))),
            "digest": digest.hexdigest(), "clock": res.get("mock_clock", "")}
    out_["fly_cpu_s"] = out_["cpu_s"] - out_["mock_cpu_s"]
    for name, code in STARTUP.items():
        out_[f"{name}_start_s"] = startup_cpu_s(code)
    return out_


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="python -m bench.bench_lockstep",
                                description=__doc__.split("\n\n")[0])
    p.add_argument("--runs", type=int, default=3)
    p.add_argument("--seed", type=int, default=7)
    p.add_argument("--mission", type=Path, default=STADIUM)
    args = p.parse_args(argv)
    for pkg in ("ibsmc_offboard", "sitl_mock"):
        compileall.compile_dir(ROOT / pkg, quiet=1)
    runs = []
    with tempfile.TemporaryDirectory() as tmp:
        for k in range(args.runs):
            r = fly_once(args.mission, Path(tmp) / f"r{k}", args.seed)
            runs.append(r)
            print(f"run {k + 1}: exit {r['exit']}, {r['sim_s']:.1f} s of vehicle time in "
                  f"{r['wall_s']:.1f} s wall, CPU {r['cpu_s']:.2f} s (mock "
                  f"{r['mock_cpu_s']:.2f} s, ibsmc-fly {r['fly_cpu_s']:.2f} s; start-up "
                  f"{r['mock_start_s']:.2f} + {r['fly_start_s']:.2f} s), per core "
                  f"{r['sim_s'] / r['cpu_s']:.1f}x, bytes {r['digest']}", flush=True)
    med = {k: statistics.median(r[k] for r in runs)
           for k in ("sim_s", "wall_s", "cpu_s", "mock_cpu_s", "fly_cpu_s", "mock_start_s",
                     "fly_start_s")}
    factors = sorted(r["sim_s"] / r["cpu_s"] for r in runs)
    same = len({r["digest"] for r in runs}) == 1
    print(f"lockstep pair, {args.mission.name}, seed {args.seed}, {len(runs)} runs (medians):"
          f" vehicle {med['sim_s']:.1f} s, wall {med['wall_s']:.1f} s (real-time factor "
          f"{med['sim_s'] / med['wall_s']:.1f}), CPU {med['cpu_s']:.2f} s = mock "
          f"{med['mock_cpu_s']:.2f} s (start-up {med['mock_start_s']:.2f} s) + ibsmc-fly "
          f"{med['fly_cpu_s']:.2f} s (start-up {med['fly_start_s']:.2f} s): real-time "
          f"factor per core {med['sim_s'] / med['cpu_s']:.1f}x (runs {factors[0]:.1f}-"
          f"{factors[-1]:.1f}x); truth and log "
          f"{'the same bytes in every run' if same else 'DIFFER between runs'}")
    return 0 if same and all(r["exit"] == 0 for r in runs) else 1


if __name__ == "__main__":
    sys.exit(main())
