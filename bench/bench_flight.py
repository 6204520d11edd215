"""Flight client benchmark against the mock on loopback (``python -m bench.bench_flight``).

For each control rate (50 Hz and 250 Hz by default) it flies a hover mission in real time
(mock ``--speed 1``, so wall-clock periods mean what they say) and prints:

* **latency**: from a LOCAL_POSITION_NED datagram's arrival in ``ibsmc-fly`` (its
  ``recv()`` returning) to the setpoint it causes leaving through ``send()``: median,
  99th percentile, worst. Measured inside ``ibsmc-fly`` with the monotonic clock;
  kernel socket queues on either side are not included.
* **period jitter**: the wall-clock interval between successive setpoints, against the
  nominal control period: standard deviation, 99th percentile of |dev|, worst.
* **CPU**: user + system CPU time of the ``ibsmc-fly`` process (``os.wait4`` rusage)
  over its wall time, as a share of one core, and its peak resident memory.

Aim (issue 4): p99 latency < 2 ms, CPU < 10 % of one core at 50 Hz.
"""

from __future__ import annotations

import argparse
import contextlib
import json
import math
import os
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path
from typing import Any

from ibsmc_offboard.simflight import FLY_NICE, mock_command, stop_process
from ibsmc_offboard.simproc import free_udp_port

ROOT = Path(__file__).resolve().parent.parent


def hover_mission(tmp: Path, hold_s: float) -> Path:
    text = (ROOT / "missions" / "hover.yaml").read_text().replace("hold_s: 3.0",
                                                                  f"hold_s: {hold_s}")
    path = tmp / "bench_hover.yaml"
    path.write_text(text)
    return path


def _proc_sample(pid: int) -> tuple[float, float] | None:
    """(user + system CPU seconds, resident MB) of a live process, from /proc (Linux)."""
    try:
        with open(f"/proc/{pid}/stat") as f:
            fields = f.read().rsplit(")", 1)[1].split()
    except OSError:
        return None
    tick = os.sysconf("SC_CLK_TCK")
    return ((int(fields[11]) + int(fields[12])) / tick,
            int(fields[21]) * os.sysconf("SC_PAGE_SIZE") / 2**20)


def _pinned(core: int | None, fifo: int | None = None) -> Any:
    """A ``preexec_fn`` pinning the child to ``core`` and, with ``fifo``, giving it that
    SCHED_FIFO priority (as ``taskset -c CORE chrt -f FIFO``; needs root or
    CAP_SYS_NICE, silently skipped without). None when there is nothing to do."""
    if not hasattr(os, "sched_setaffinity"):
        return None
    pin_core = core if core is not None and core < (os.cpu_count() or 1) else None
    if pin_core is None and fifo is None:
        return None

    def pin() -> None:
        if pin_core is not None:
            os.sched_setaffinity(0, {pin_core})
        if fifo is not None:
            with contextlib.suppress(OSError):
                os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(fifo))
    return pin


def wait_sampling(proc: subprocess.Popen[Any], every_s: float, when: Any,
                  samples: list[tuple[float, float, float]]) -> tuple[int, Any]:
    """Wait for ``proc`` (reaping it with its rusage); meanwhile append (monotonic time,
    CPU s, RSS MB) every ``every_s`` while ``when()`` holds. Returns (status, rusage)."""
    while True:
        pid, status, usage = os.wait4(proc.pid, os.WNOHANG)
        if pid == proc.pid:
            proc.returncode = os.waitstatus_to_exitcode(status)
            return status, usage
        time.sleep(every_s)
        got = _proc_sample(proc.pid)
        if got is not None and when():
            samples.append((time.monotonic(), *got))


def run(rate_hz: float, *, instance: int, hold_s: float, speed: float,
        sample_s: float = 1.0, fly_core: int | None = None, mock_core: int | None = None,
        fifo: int | None = None) -> dict[str, Any]:
    """Fly the hover mission at ``rate_hz`` against the mock; the figures (module doc).

    Besides the whole-process CPU share (``cpu_share``, start-up included), the client's
    CPU and RSS are sampled every ``sample_s`` from /proc while it is airborne (between
    its "taking off" and "touchdown" reports): ``cpu_flight`` (shares of one core),
    ``rss_mb`` (resident memory at touchdown). ``fly_core``/``mock_core`` pin the two
    processes (None: not pinned); ``fifo`` runs the client at that SCHED_FIFO priority.
    """
    with tempfile.TemporaryDirectory() as tmpdir:
        tmp = Path(tmpdir)
        mission = hover_mission(tmp, hold_s)
        env = dict(os.environ, PYTHONUNBUFFERED="1")
        with open(tmp / "mock.log", "w") as mlog:
            port = free_udp_port()
            mock = subprocess.Popen(mock_command(instance, speed, None, remote_port=port,
                                                 gcs=False), stdout=mlog,
                                    stderr=subprocess.STDOUT, env=env, cwd=ROOT,
                                    preexec_fn=_pinned(mock_core))
            try:
                cmd = [sys.executable, "-m", "ibsmc_offboard.cli.fly", str(mission),
                       "--connect", f"udp://127.0.0.1:{port}",
                       "--rate", f"{rate_hz:g}", "--summary-json", str(tmp / "s.json"),
                       "--nice", str(FLY_NICE)]
                t0 = time.monotonic()
                fly = subprocess.Popen(cmd, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE,
                                       text=True, env=env, cwd=ROOT,
                                       preexec_fn=_pinned(fly_core, fifo))
                phase = {"air": False, "done": False}

                def watch() -> None:
                    assert fly.stderr is not None
                    for line in fly.stderr:
                        if "taking off" in line:
                            phase["air"] = True
                        elif "touchdown" in line:
                            phase["done"] = True

                reader = threading.Thread(target=watch, daemon=True)
                reader.start()
                samples: list[tuple[float, float, float]] = []
                rss = math.nan
                status, usage = wait_sampling(fly, sample_s, lambda: phase["air"]
                                              and not phase["done"], samples)
                if samples:
                    rss = samples[-1][2]
                wall = time.monotonic() - t0
                reader.join(2.0)
            finally:
                stop_process(mock)
        res = json.loads((tmp / "s.json").read_text())
    cpu = usage.ru_utime + usage.ru_stime
    shares = [(c1 - c0) / (t1 - t0)
              for (t0, c0, _), (t1, c1, _) in zip(samples, samples[1:], strict=False)]
    return {"rate_hz": rate_hz, "exit_code": fly.returncode, "wall_s": wall,
            "cpu_s": cpu, "cpu_share": cpu / wall, "maxrss_mb": usage.ru_maxrss / 1024,
            "cpu_flight": shares, "rss_mb": rss,
            "cpu_airborne": ((samples[-1][1] - samples[0][1]) / (samples[-1][0] - samples[0][0])
                             if len(samples) > 1 else math.nan),
            "latency": res["latency"], "period": res["period"],
            "setpoints": res["setpoints_sent"]}


def jitter(period: dict[str, Any], rate_hz: float) -> str:
    return (f"period median {period['median_ms']:.2f} ms (nominal {1e3 / rate_hz:.2f}); "
            f"jitter std {period['jitter_std_ms']:.2f} ms, p99 |dev| "
            f"{period['jitter_p99_ms']:.2f} ms, worst {period['jitter_max_ms']:.2f} ms")


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="python -m bench.bench_flight")
    p.add_argument("--rates", default="50,250", help="control rates, Hz (comma separated)")
    p.add_argument("--hold", type=float, default=20.0, help="hover time, s")
    p.add_argument("--speed", type=float, default=1.0, help="mock speed (1 = real time)")
    p.add_argument("--instance", type=int, default=67, help="mock instance; the client "
                   "listens on 24500 + instance")
    p.add_argument("--json", action="store_true")
    args = p.parse_args(argv)
    results = []
    for rate in (float(r) for r in args.rates.split(",")):
        r = run(rate, instance=args.instance, hold_s=args.hold, speed=args.speed)
        results.append(r)
        lat = r["latency"]
        print(f"{rate:5.0f} Hz: exit {r['exit_code']}, {r['setpoints']} setpoints in "
              f"{r['wall_s']:.1f} s wall")
        print(f"         latency median {lat['median_ms']:.3f} ms, p99 {lat['p99_ms']:.3f} ms, "
              f"worst {lat['max_ms']:.3f} ms (n={lat['n']})")
        print(f"         {jitter(r['period'], rate)}")
        air = r["cpu_flight"]
        steady = f", {100 * sorted(air)[len(air) // 2]:.1f} % airborne" if air else ""
        print(f"         CPU {100 * r['cpu_share']:.1f} % of one core ({r['cpu_s']:.2f} s, "
              f"start-up included){steady}, peak RSS {r['maxrss_mb']:.0f} MB")
    if args.json:
        print(json.dumps(results, indent=2))
    return 0


if __name__ == "__main__":
    sys.exit(main())
