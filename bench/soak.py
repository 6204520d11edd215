"""Soak: a long flight over a lossy, slow link (docs/reliability.md C7): ``python -m bench.soak``.

The stadium mission flown ``--laps`` times over (default 60: about an hour of simulated
flight) by ``ibsmc-fly`` against the mock at ``--speed`` (default 5) with both of the
mock's links impaired as a SiK radio is (default ``latency=20ms,jitter=130ms,loss=5%``:
one way 20-150 ms, order kept, 5 % of frames lost each way), while a ground station on
the GCS link sends a COMMAND_LONG every 0.5 s wall and resends it up to 5 times.

Prints: hours of simulated flight, the flight's end (goal: landed and disarmed, no
failsafe on either side), the commands acknowledged within their retries (goal 100 %),
and the resident memory of ibsmc-fly and the mock over the flight (peak, and the growth
over the second half: goal none beyond noise). The default gains are the radio set
(``configs/gains_radio.yaml``): the flight gains are unstable over 300 ms of loop delay
(docs/reliability_results.md). Mock instance 37. Faster than about 5x on a loaded
2-core machine, a scheduling hiccup of 0.15 s of wall time is 1.2 s of vehicle time at 8x
(the mock measures the loop delay: up to 1.5 s seen), beyond what any controller behind
a 300 ms radio absorbs: the soak then tests the host, not the link.
"""

from __future__ import annotations

import argparse
import json
import sys
import tempfile
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "tests"))

from _relrig import soak  # noqa: E402


def growth_kb_per_h(samples: list[tuple[float, int | None]], sim_per_wall: float) -> float:
    """Least-squares slope of RSS over the second half of the flight, kB per simulated
    hour (the first half includes start-up and the bounded buffers filling)."""
    pts = [(t, v) for t, v in samples if v is not None]
    pts = pts[len(pts) // 2:]
    if len(pts) < 3:
        return float("nan")
    n = len(pts)
    mt = sum(t for t, _ in pts) / n
    mv = sum(v for _, v in pts) / n
    num = sum((t - mt) * (v - mv) for t, v in pts)
    den = sum((t - mt) ** 2 for t, _ in pts)
    slope_kb_per_wall_s = num / den if den > 0 else 0.0
    return slope_kb_per_wall_s * 3600.0 / sim_per_wall


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--laps", type=int, default=60)
    ap.add_argument("--speed", type=float, default=5.0)
    ap.add_argument("--link", default="latency=20ms,jitter=130ms,loss=5%")
    ap.add_argument("--mission", type=Path, default=ROOT / "missions" / "stadium.yaml")
    ap.add_argument("--gains", type=Path, default=ROOT / "configs" / "gains_radio.yaml")
    ap.add_argument("--json", type=Path, help="write the figures here")
    ap.add_argument("--keep", type=Path, help="keep the logs in this directory")
    args = ap.parse_args(argv)
    with tempfile.TemporaryDirectory(prefix="bench-soak-") as d:
        tmp = Path(d) if args.keep is None else args.keep
        tmp.mkdir(parents=True, exist_ok=True)
        r = soak(tmp, mission=args.mission, laps=args.laps, speed=args.speed,
                 instance=37, link=args.link, gains=args.gains,
                 timeout_s=36_000.0)
    rss = r["rss"]
    ratio = r["sim_s"] / r["wall_s"] if r["wall_s"] > 0 else args.speed
    fly_peak = max((v for _, v, _ in rss if v), default=0)
    mock_peak = max((v for _, _, v in rss if v), default=0)
    fly_growth = growth_kb_per_h([(t, v) for t, v, _ in rss], ratio)
    mock_growth = growth_kb_per_h([(t, v) for t, _, v in rss], ratio)
    p = r["pings"]
    attempts = p["attempts"]
    flight_s = r["flight_s"] or 0.0
    tk = (r["summary"] or {}).get("tracking", {})
    print(f"soak: {args.laps} laps of {args.mission.name} at {args.speed:g}x over "
          f"'{args.link}', gains {args.gains.name}")
    print(f"  simulated flight {flight_s / 3600:.2f} h ({flight_s:.0f} s; vehicle up "
          f"{r['sim_s']:.0f} s) in {r['wall_s'] / 60:.1f} min wall")
    ms = r["mock_stats"]
    mc = r["mock_clock"]
    print(f"  end: exit {r['exit_code']} ({r['reason']}); vehicle failsafes "
          f"{len(r['failsafes'])}; mock clock gave way {mc['gave_way']} times "
          f"({mc['yielded_s']:.2f} s), real-time factor {mc['rtf']:.2f}")
    print(f"  loop delay (sample to setpoint arrival, vehicle time, measured by the mock): "
          f"mean {ms.get('loop_delay_mean_s', float('nan')) * 1e3:.0f} ms, max "
          f"{ms.get('loop_delay_max_s', float('nan')) * 1e3:.0f} ms, "
          f"{ms.get('loop_delay_over_500ms', 0)} setpoints over 500 ms")
    print(f"  tracking RMS {tk.get('rms_3d_m', float('nan')):.3f} m, max "
          f"{tk.get('max_3d_m', float('nan')):.3f} m ({tk.get('samples', 0)} rows)")
    print(f"  GCS commands: {p['acked']} of {p['sent']} acknowledged within 5 retries; "
          f"retries needed: {sum(a > 1 for a in attempts)} "
          f"(max attempts {max(attempts, default=0)})")
    print(f"  memory: ibsmc-fly peak RSS {fly_peak / 1024:.1f} MB, growth over the second "
          f"half {fly_growth / 1024:+.2f} MB per simulated hour; mock peak "
          f"{mock_peak / 1024:.1f} MB, {mock_growth / 1024:+.2f} MB/h")
    if args.json is not None:
        r2 = {k: v for k, v in r.items() if k not in ("out", "err")}
        r2.update({"fly_peak_rss_kb": fly_peak, "mock_peak_rss_kb": mock_peak,
                   "fly_growth_kb_per_h": fly_growth, "mock_growth_kb_per_h": mock_growth})
        args.json.write_text(json.dumps(r2, indent=2, default=str))
    ok = (r["exit_code"] == 0 and not r["failsafes"] and p["acked"] == p["sent"])
    return 0 if ok else 1


if __name__ == "__main__":
    sys.exit(main())
