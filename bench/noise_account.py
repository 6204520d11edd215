"""How the IB-SMC keeps GPS noise out of the motion (``python -m bench.noise_account``).

Flies the stadium twice with ``ibsmc-fly`` against the mock in lockstep (real processes,
:func:`ibsmc_offboard.simflight.run_flight`, the path every user's flight takes), the
same seed and world, GPS noise off and on (the mock's NEO-M8N, ``--gps-noise``), and
reads each flight's own log and the mock's truth over the track phase:

* what the law sees: the estimate's error against the truth (PX4's estimator, fed the
  noisy GPS, errs by a slow, metre-level drift), and the translational sliding surface
  ``S2`` (eq 50, m/s) against the boundary layer ``delta`` (eq 41, the gains file's
  ``translational.delta``): the share of samples inside ``|S2| <= delta``, where the
  switching term ``eps sat(S2 / delta)`` is linear (a gain ``eps / delta``) and adds no
  switching;
* what a sign() would have done with the same ``S2`` (the law's own
  :func:`~ibsmc_offboard.control.ibsmc.sat` with the layer, against ``sign``): the RMS of
  the switching term's change from one control period to the next, m/s^2;
* what the command did: the RMS of the commanded acceleration's change per control
  period (its jitter, m/s^2), and the tracking error against the estimate and against
  the truth.

With the layer the noise in ``S2`` (centimetres per second) passes through the
switching term scaled by ``eps / delta``; a sign() would turn every zero crossing of
``S2`` into a jump of ``2 eps``. The slow drift is another matter: the law cannot tell
it from motion and follows it (the vehicle goes where the estimate says the path is),
so the error against the truth with GPS noise is the estimator's. Out: a table on
stdout and ``noise_account.png`` (``--out``): the ``S2`` histograms against the layer,
and the north error over time (the estimate's error, and the vehicle's true error).
Nothing here is tuned: the gains are the flight's (``configs/gains_flight.yaml``).
"""

from __future__ import annotations

import argparse
import math
import sys
import tempfile
from pathlib import Path
from typing import Any

import numpy as np

from ibsmc_offboard.control.ibsmc import sat
from ibsmc_offboard.flightlog import read_flight_log
from ibsmc_offboard.geodesy import project, reproject
from ibsmc_offboard.simflight import STADIUM, STADIUM_HOME, read_truth, run_flight

AXES = ("n", "e", "d")


def fly(out: Path, noise: bool, seed: int) -> dict[str, Any]:
    """One stadium flight, GPS noise ``noise``; the result dict with the paths."""
    out.mkdir(parents=True, exist_ok=True)
    return run_flight(STADIUM, out, speed=0.0, lockstep=True, seed=seed, quiet=True,
                      mock_args=["--gps-noise", "on" if noise else "off"])


def _true_local(log: Any, truth: dict[str, list[float]]) -> Any:
    """The truth in the flight's frame at a log time (as simflight.truth_errors)."""
    origin = log.metadata.get("origin") or {}
    lat0, lon0, alt0 = origin["lat_deg"], origin["lon_deg"], origin["alt_m"]
    ts = np.asarray(truth["time_s"])
    cols = {k: np.asarray(truth[k]) for k in ("north_m", "east_m", "down_m")}
    home = STADIUM_HOME

    def at(t: float) -> tuple[float, float, float]:
        n, e, d = (float(np.interp(t, ts, cols[k])) for k in ("north_m", "east_m", "down_m"))
        lat, lon = reproject(n, e, home[0], home[1])
        nl, el = project(lat, lon, lat0, lon0)
        return nl, el, -((home[2] - d) - alt0)
    return at


def account(res: dict[str, Any]) -> dict[str, Any]:
    """The figures of one flight (module docstring), over its track phase."""
    log = read_flight_log(Path(res["paths"]["log"]))
    truth = read_truth(Path(res["paths"]["truth"]))
    g = log.metadata["gains"]["translational"]
    delta, eps = float(g["delta"]), [float(x) for x in g["eps"]]
    rows = [r for r in log.rows if r["phase"] == "track"]
    at = _true_local(log, truth)
    t = np.array([float(r["time_s"]) for r in rows])
    s2 = np.array([[float(r[f"s2_{a}"]) for a in AXES] for r in rows])
    a_cmd = np.array([[float(r[c]) for c in ("an_cmd_m_s2", "ae_cmd_m_s2", "ad_cmd_m_s2")]
                      for r in rows])
    est = np.array([[float(r["north_m"]), float(r["east_m"]), float(r["down_m"])]
                    for r in rows])
    des = np.array([[float(r["north_d_m"]), float(r["east_d_m"]), float(r["down_d_m"])]
                    for r in rows])
    tru = np.array([at(x) for x in t])
    layer = np.array([eps[i] * np.array([sat((v, 0.0, 0.0), delta)[0] for v in s2[:, i]])
                      for i in range(3)]).T
    sign = np.sign(s2) * np.asarray(eps)

    def jitter(x: np.ndarray) -> float:
        d = np.diff(x, axis=0)
        return float(np.sqrt(np.mean(np.sum(d * d, axis=1)))) if len(d) else math.nan

    def rms(x: np.ndarray) -> float:
        return float(np.sqrt(np.mean(np.sum(x * x, axis=1)))) if len(x) else math.nan

    inside = np.abs(s2) <= delta
    return {
        "exit_code": res.get("exit_code"), "samples": len(rows), "delta": delta,
        "estimate_error_rms_m": rms(est - tru),
        "tracking_vs_estimate_rms_m": rms(des - est),
        "tracking_vs_truth_rms_m": rms(des - tru),
        "s2_inside_share": float(np.mean(np.all(inside, axis=1))) if len(rows) else math.nan,
        "s2_p95_m_s": [float(np.percentile(np.abs(s2[:, i]), 95)) for i in range(3)],
        "switch_jitter_layer_m_s2": jitter(layer),
        "switch_jitter_sign_m_s2": jitter(sign),
        "command_jitter_m_s2": jitter(a_cmd),
        "_t": t, "_s2": s2, "_est_n": est[:, 0] - tru[:, 0], "_true_n": des[:, 0] - tru[:, 0],
    }


def table(acc: dict[str, dict[str, Any]]) -> str:
    head = ("| GPS noise | estimate error RMS (m) | tracking vs estimate RMS (m) | "
            "tracking vs truth RMS (m) | samples with all |S2| <= delta | |S2| p95 n/e/d "
            "(m/s) | switching term's jitter: layer / sign() (m/s^2) | command jitter "
            "(m/s^2) |")
    lines = [head, "|" + "---|" * 8]
    for name, a in acc.items():
        p = "/".join(f"{v:.3f}" for v in a["s2_p95_m_s"])
        lines.append(
            f"| {name} | {a['estimate_error_rms_m']:.3f} | "
            f"{a['tracking_vs_estimate_rms_m']:.3f} | {a['tracking_vs_truth_rms_m']:.3f} | "
            f"{a['s2_inside_share']:.1%} | {p} | {a['switch_jitter_layer_m_s2']:.4f} / "
            f"{a['switch_jitter_sign_m_s2']:.3f} | {a['command_jitter_m_s2']:.4f} |")
    d = next(iter(acc.values()))["delta"]
    lines.append("")
    lines.append(f"Boundary layer delta = {d:g} m/s (configs/gains_flight.yaml, "
                 "translational.delta); the track phase of each flight; jitter: the RMS of "
                 "the change from one control period (50 Hz) to the next.")
    return "\n".join(lines)


def figure(acc: dict[str, dict[str, Any]], path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, (ax1, ax2) = plt.subplots(1, 2, figsize=(11, 4))
    d = next(iter(acc.values()))["delta"]
    bins = np.linspace(-1.5 * d, 1.5 * d, 61)
    for name, a in acc.items():
        ax1.hist(a["_s2"][:, 0], bins=bins, histtype="step", density=True,
                 label=f"GPS noise {name}")
    for x in (-d, d):
        ax1.axvline(x, color="k", ls="--", lw=0.8)
    ax1.set_xlabel("S2 north (m/s); dashed: the boundary layer +-delta")
    ax1.set_ylabel("density")
    ax1.set_title("what the switching term sees")
    ax1.legend()
    a = acc["on"]
    t0 = a["_t"][0] if len(a["_t"]) else 0.0
    ax2.plot(a["_t"] - t0, a["_est_n"], label="estimate - truth (the estimator's error)")
    ax2.plot(a["_t"] - t0, a["_true_n"], label="desired - truth (the vehicle's error)",
             lw=0.8)
    ax2.set_xlabel("track time (s)")
    ax2.set_ylabel("north (m)")
    ax2.set_title("GPS noise on: the vehicle follows the estimate's drift")
    ax2.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--out", type=Path, default=Path("out/noise_account"))
    ap.add_argument("--seed", type=int, default=3)
    args = ap.parse_args(argv)
    args.out.mkdir(parents=True, exist_ok=True)
    acc: dict[str, dict[str, Any]] = {}
    with tempfile.TemporaryDirectory() as tmp:
        for name, noise in (("off", False), ("on", True)):
            res = fly(Path(tmp) / name, noise, args.seed)
            if res.get("exit_code") != 0:
                print(f"noise_account: the flight with GPS noise {name} failed "
                      f"(exit {res.get('exit_code')}): {res.get('reason', '')}",
                      file=sys.stderr)
                return 1
            acc[name] = account(res)
    print(table(acc))
    figure(acc, args.out / "noise_account.png")
    print(f"\nfigure: {args.out / 'noise_account.png'}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
