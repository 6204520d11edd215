"""Reaction figures of ibsmc-fly + the mock: ``python -m bench.reactions``.

1. **Link-drop ride-through limit**: one hover, link drops of growing length (0.5 s,
   then +0.05 s each, 3 s apart, vehicle time) on the offboard link until one ends the
   flight; the longest that rode through (no failsafe on either side) and what ended it.
   Run at ``--speeds`` (default 10 and 2: at real time ibsmc-fly's own wall-clock
   telemetry timeout, 0.75 s, is the tighter limit).
2. **Offboard-loss reaction** (PX4 side) for COM_OF_LOSS_T 0.5, 1, 2 s: a 3 x
   COM_OF_LOSS_T drop mid-hover; the mock's time from the last setpoint to its failsafe.
3. **Reset and glitch displacement**: the estimator reset (2, -1.5, 0.4) m, a single
   15 m GPS glitch and a held (-8, 6) m one, with GPS noise off and on; the largest true
   displacement of the vehicle within 2 s of each (goal <= 0.3 m; with noise on the
   estimate's own wander is included).

Mock instance 36, free ports.
"""

from __future__ import annotations

import argparse
import math
import sys
import tempfile
from pathlib import Path
from typing import Any

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "tests"))

from _relrig import fly_hover, rel_mock  # noqa: E402
from flight_rig import finish, summary  # noqa: E402

from ibsmc_offboard.simflight import read_truth  # noqa: E402

INSTANCE = 36


def ride_through(tmp: Path, speed: float) -> dict[str, Any]:
    drops = [round(0.5 + 0.05 * k, 2) for k in range(14)]       # 0.5 .. 1.15 s
    args: list[str] = []
    for k, d in enumerate(drops):
        args += ["--fault", f"t=arm+{6 + 3 * k}:link_drop={d}s,link=offboard"]
    with rel_mock(tmp, INSTANCE, speed, "--gps-noise", "off", *args) as mock:
        fly = fly_hover(tmp, mock.client_port, hold_s=6 + 3 * len(drops) + 5, name="ride")
        rc, out, err = finish(fly, 600)
        st = mock.ctl.status()
    starts = [e["t"] for e in st["faults"] if e["kind"] == "link_drop" and e["what"] == "start"]
    fs = [e for e in st["nav_events"] if e["failsafe"]]
    reason = err.strip().splitlines()[-1] if err.strip() else ""
    # ibsmc-fly's last setpoint: where the flight ended (the drop it fell in)
    t_end = float(st["offboard_setpoint_t"] or math.inf) if rc != 0 else math.inf
    ended_by = next((d for d, t in zip(drops, starts, strict=False)
                     if t - 0.05 <= t_end <= t + d + 1.0), None)
    survived = [d for d, t in zip(drops, starts, strict=False) if t + d + 1.0 < t_end]
    return {"speed": speed, "rode_through_s": max(survived) if survived else 0.0,
            "ended_by_drop_s": ended_by, "exit": rc, "reason": reason,
            "px4_failsafe": fs[0] if fs else None}


def reaction(tmp: Path, loss_t: float) -> float:
    with rel_mock(tmp, INSTANCE, 10.0, "--param", f"COM_OF_LOSS_T={loss_t}", "--fault",
                  f"t=arm+6:link_drop={3 * loss_t}s,link=offboard") as mock:
        fly = fly_hover(tmp, mock.client_port, hold_s=12.0, name=f"loss{loss_t}")
        finish(fly, 120)
        st = mock.ctl.status()
    fs = [e for e in st["nav_events"] if e["failsafe"]]
    return float(fs[0]["t"] - fs[0]["last_setpoint_t"]) if fs else math.nan


def displacement(tmp: Path, noise: str) -> dict[str, float]:
    truth_path = tmp / f"truth_{noise}.csv"
    faults = ["t=arm+9:gps_glitch,n=15,e=-5", "t=arm+11:estimator_reset,n=2,e=-1.5,d=0.4",
              "t=arm+14:gps_glitch,n=-8,e=6,for=9s"]
    args = ["--gps-noise", noise, "--truth", str(truth_path), "--truth-rate", "50"]
    for f in faults:
        args += ["--fault", f]
    name = f"disp_{noise}"
    with rel_mock(tmp, INSTANCE, 10.0, *args) as mock:
        fly = fly_hover(tmp, mock.client_port, hold_s=32.0, name=name)
        rc, _, err = finish(fly, 120)
        st = mock.ctl.status()
    res = summary(tmp, name)
    truth = read_truth(truth_path)
    ts = truth["time_s"]

    def moved(t_ref: float) -> float:
        i0 = min(range(len(ts)), key=lambda i: abs(ts[i] - t_ref))
        p0 = [truth[k][i0] for k in ("north_m", "east_m", "down_m")]
        return max(math.dist(p0, [truth[k][i] for k in ("north_m", "east_m", "down_m")])
                   for i in range(len(ts)) if t_ref <= ts[i] <= t_ref + 2.1)

    starts = {e["kind"] + str(i): e["t"] for i, e in enumerate(st["faults"])
              if e["what"] == "start"}
    glitch1 = min(t for k, t in starts.items() if k.startswith("gps_glitch"))
    reset = next(t for k, t in starts.items() if k.startswith("estimator_reset"))
    resets = [r["time_s"] for r in res.get("resets", [])]
    out = {"exit": float(rc), "single glitch": moved(glitch1 - 0.1),
           "estimator reset": moved(reset - 0.1)}
    if len(resets) >= 3:
        out["held glitch (reset)"] = moved(resets[1] - 0.1)
        out["glitch end (reset back)"] = moved(resets[2] - 0.1)
    out["resets re-based"] = float(len(resets))
    return out


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--speeds", type=float, nargs="+", default=[10.0, 2.0])
    args = ap.parse_args(argv)
    with tempfile.TemporaryDirectory(prefix="bench-react-") as d:
        tmp = Path(d)
        print("1. link-drop ride-through (offboard link, both ways, vehicle time)")
        for speed in args.speeds:
            r = ride_through(tmp, speed)
            print(f"   {speed:g}x: rode through up to {r['rode_through_s']:.2f} s; ended by the "
                  f"{r['ended_by_drop_s']} s drop: exit {r['exit']}: {r['reason']}")
        print("2. PX4 offboard-loss reaction (last setpoint -> failsafe, mock)")
        for loss_t in (0.5, 1.0, 2.0):
            print(f"   COM_OF_LOSS_T {loss_t:g} s: {reaction(tmp, loss_t):.3f} s")
        print("3. true displacement within 2 s of each fault (m)")
        for noise in ("off", "on"):
            r2 = displacement(tmp, noise)
            print(f"   GPS noise {noise}: " + ", ".join(f"{k} {v:.3f}" for k, v in r2.items()))
    return 0


if __name__ == "__main__":
    sys.exit(main())
