"""The campaign's draws told apart: which could any controller fly, and the figures per class.

Every draw is judged before it flies, from the airframe, the draw's payload, its weak
motor, its wind and gusts and the paper's disturbances, by
:func:`ibsmc_offboard.feasibility.assess` on the mission's planned reference:

* ``infeasible``: the rotors cannot hover the vehicle, or the path asks more of some rotor
  than it gives for long enough to leave the vehicle more than :data:`LAG_MAX_M` behind
  (the lag of :class:`~ibsmc_offboard.feasibility.Feasibility`): no controller flies
  this path at its planned speed and stays on it;
* ``marginal``: within the rotors (or above them only briefly), but with less than
  :data:`MARGIN` of headroom for the feedback, or needing more tilt than the mission's
  ``limits.max_tilt_deg`` (the limit the IB-SMC keeps; PX4's own position controller
  keeps MPC_TILTMAX_AIR, 45 deg), or a yaw torque (the paper's d2) the rotors cannot
  cancel: with no yaw drag the vehicle spins up while d2 acts (``feas_binding`` "yaw");
* ``flyable``: the rest.

A failure on an infeasible draw is the draw's; on a flyable or marginal one it is the
controller's (the table shows the two apart). Also here: the median tracking error with a
bootstrap interval per controller, and the IB-SMC/P-PID ratios per GPS-noise class with
the estimator's own error beside them (with GPS noise the error against the truth is
mostly the estimator's, not the law's).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from functools import lru_cache
from pathlib import Path
from typing import Any

import numpy as np

CLASSES = ("flyable", "marginal", "infeasible")
#: the feedback's headroom asked of a flyable draw: a tenth of the rotors' capacity (the
#: project's choice; the stadium's corrections at 1.5 m/s^2 use less than that)
MARGIN = 0.1
#: a path whose over-demand leaves the vehicle this far behind (m) is infeasible: the
#: IB-SMC's reference starts slowing down there (ibsmc_offboard.trajectory.pacing)
LAG_MAX_M = 1.0
#: the estimator errors of a pair's two flights agree within this share (issue 22)
PAIR_ESTIMATE_TOL = 0.02
#: the feasibility columns of results.csv
FIELDS = ["feas_class", "feas_util", "feas_tilt_deg", "feas_binding", "feas_segment",
          "feas_time_scale", "feas_lag_m"]

ROOT = Path(__file__).resolve().parent.parent


@lru_cache(maxsize=8)
def _planned(mission: str) -> tuple[Any, Any, list[str], float]:
    from ibsmc_offboard.mission import load_mission, plan
    from ibsmc_offboard.params import load_airframe
    from ibsmc_offboard.simflight import STADIUM_HOME

    m = load_mission(Path(mission))
    p = plan(m, *STADIUM_HOME)
    af = load_airframe(ROOT / "configs" / "airframe_x.yaml")
    return p.trajectory, af, [w[0] for w in p.waypoints_ned], float(m.limits.max_tilt_deg)


@lru_cache(maxsize=512)
def draw_feasibility(draw: Any, mission: Path) -> dict[str, Any]:
    """The draw's class and the figures behind it (the :data:`FIELDS` columns)."""
    from ibsmc_offboard.feasibility import Conditions, assess, max_time_scale, segment_name

    traj, af, names, tilt_deg = _planned(str(mission))
    eff = [1.0, 1.0, 1.0, 1.0]
    eff[int(draw.motor_index)] = float(draw.motor_eff)
    cond = Conditions(mass_kg=af.mass_kg * float(draw.mass_scale),
                      motor_eff=(eff[0], eff[1], eff[2], eff[3]),
                      wind_ned_m_s=draw.wind_ned(), gust_sigma_m_s=float(draw.gust_sigma_m_s),
                      paper_disturbances=bool(draw.paper_disturbances),
                      tilt_max_rad=math.radians(tilt_deg))
    f = assess(traj, af, cond)
    if f.hover_utilisation > 1.0 or f.lag_m > LAG_MAX_M:
        cls = "infeasible"
    elif not f.ok(MARGIN) or not f.yaw_held():
        # under the headroom, above the tilt limit, or d2's yaw beyond the rotors (the
        # vehicle spins up while d2 acts)
        cls = "marginal"
    else:
        cls = "flyable"
    binding = "yaw" if f.ok(MARGIN) and not f.yaw_held() else f.binding
    scale = 1.0 if cls == "flyable" else max_time_scale(traj, af, cond, margin=MARGIN)
    return {"feas_class": cls, "feas_util": round(f.utilisation, 4),
            "feas_tilt_deg": round(f.tilt_deg, 2), "feas_binding": binding,
            "feas_segment": segment_name(f.phase, f.waypoint_index, names),
            "feas_time_scale": round(scale, 3), "feas_lag_m": round(f.lag_m, 3)}


def _bool(x: Any) -> bool:
    return x is True or str(x).lower() in ("true", "1")


def _num(x: Any) -> float:
    try:
        return float(x)
    except (TypeError, ValueError):
        return math.nan


def median_ci(values: Sequence[float], *, n_boot: int = 2000, seed: int = 0,
              level: float = 0.95) -> tuple[float, float, float]:
    """The median and its bootstrap percentile interval (inf, a failed flight, ranks above
    every number); NaN for no values."""
    v = np.asarray([x for x in values if x == x], dtype=float)
    if v.size == 0:
        return math.nan, math.nan, math.nan
    rng = np.random.default_rng(seed)
    boot = np.median(v[rng.integers(0, v.size, size=(n_boot, v.size))], axis=1)
    lo, hi = np.percentile(boot, [100 * (1 - level) / 2, 100 * (1 + level) / 2],
                           method="lower")
    return float(np.median(v)), float(lo), float(hi)


def by_class(rows: Sequence[dict[str, Any]], controllers: Sequence[str], seed: int = 0
             ) -> dict[str, Any]:
    """Per controller: flights, successes, failures by the draw's class (``unknown``: a
    row without one), controller failures (on flyable and marginal draws), and the median
    tracking RMS against the truth with its bootstrap interval (a failed flight as inf)."""
    out: dict[str, Any] = {}
    for c in controllers:
        rs = [r for r in rows if r["controller"] == c]
        fails: dict[str, int] = {k: 0 for k in (*CLASSES, "unknown")}
        flights: dict[str, int] = {k: 0 for k in (*CLASSES, "unknown")}
        for r in rs:
            k = str(r.get("feas_class") or "unknown")
            k = k if k in fails else "unknown"
            flights[k] += 1
            if _bool(r["failed"]):
                fails[k] += 1
        judged = [math.inf if _bool(r["failed"]) else _num(r.get("rms_3d_m")) for r in rs]
        med, lo, hi = median_ci(judged, seed=seed)
        out[c] = {"flights": len(rs), "successes": len(rs) - sum(fails.values()),
                  "flights_by_class": flights, "failures_by_class": fails,
                  "controller_failures": fails["flyable"] + fails["marginal"],
                  "rms_3d_m_median": med, "rms_3d_m_median_lo": lo,
                  "rms_3d_m_median_hi": hi}
    return out


def _estimate_pairs(rows: Sequence[dict[str, Any]]) -> list[tuple[float, float]]:
    """Per draw flown by both controllers, their estimator error RMS over the same
    vehicle time (:func:`ibsmc_offboard.simflight.estimate_error_common`: the bins both flew);
    a row without bins (an older results.csv) gives its own track-phase RMS."""
    from ibsmc_offboard.simflight import estimate_error_common

    by = {(int(r["index"]), r["controller"]): r for r in rows}
    out = []
    for (i, c), ra in sorted(by.items()):
        rb = by.get((i, "px4"))
        if c != "ibsmc" or rb is None:
            continue
        a, b = str(ra.get("estimate_error_bins") or ""), str(rb.get("estimate_error_bins") or "")
        if a and b:
            ea, eb, _ = estimate_error_common(a, b)
        else:
            ea, eb = _num(ra.get("estimate_error_rms_m")), _num(rb.get("estimate_error_rms_m"))
        if math.isfinite(ea) and math.isfinite(eb):
            out.append((ea, eb))
    return out


def by_noise(rows: Sequence[dict[str, Any]], ratio_ci: Any, pairs: Any, seed: int = 0
             ) -> dict[str, Any]:
    """Per GPS-noise class ("off", "on"): the IB-SMC/P-PID ratio of the tracking RMS
    against the truth and against the estimate (``ratio_ci`` over ``pairs``, the
    campaign's own; the pairs whose two flights both went through: a failed flight's
    figures are of part of the path), the median estimator error (estimate minus truth, RMS) of each
    controller's flights, and how many pairs saw the same estimator error (within
    :data:`PAIR_ESTIMATE_TOL`)."""
    out: dict[str, Any] = {}
    for label, noisy in (("off", False), ("on", True)):
        rs = [r for r in rows if _bool(r.get("gps_noise")) == noisy]
        d: dict[str, Any] = {"flights": len(rs)}
        failed = {int(r["index"]) for r in rs if _bool(r["failed"])}
        ok = [r for r in rs if int(r["index"]) not in failed]   # pairs both flew through
        for key in ("rms_3d_m", "est_rms_3d_m"):
            p = pairs(ok, key)
            g, lo, hi = ratio_ci([x[1] for x in p], [x[2] for x in p], seed=seed)
            d[f"ratio_{key}"] = {"pairs": len(p), "geomean": g, "lo": lo, "hi": hi}
        for c in ("ibsmc", "px4"):
            e = [_num(r.get("estimate_error_rms_m")) for r in rs if r["controller"] == c]
            e = [x for x in e if math.isfinite(x)]
            d[f"estimate_error_median_m_{c}"] = float(np.median(e)) if e else math.nan
        pe = _estimate_pairs(ok)
        d["pairs_same_estimate"] = sum(1 for a, b in pe
                                       if abs(a - b) <= PAIR_ESTIMATE_TOL * max(a, b))
        d["pairs_estimate"] = len(pe)
        out[label] = d
    return out


def _f(x: float, fmt: str = ".3f") -> str:
    if x == math.inf:
        return "failed"
    return "-" if not math.isfinite(x) else format(x, fmt)


def format_classes(s: dict[str, Any]) -> str:
    """The class table and the noise-class ratios as Markdown (after the main table)."""
    names = {"ibsmc": "IB-SMC", "px4": "P-PID (PX4)"}
    lines = ["| controller | flights | successes | failed, infeasible draw | failed, "
             "marginal draw | failed, flyable draw | controller failures | RMS median "
             "vs truth (m) [95 % bootstrap] |",
             "|---|---|---|---|---|---|---|---|"]
    cls = s.get("classes") or {}
    for c, d in cls.items():
        f, n = d["failures_by_class"], d["flights_by_class"]
        lines.append(
            f"| {names.get(c, c)} | {d['flights']} | {d['successes']} | "
            f"{f['infeasible']} of {n['infeasible']} | {f['marginal']} of {n['marginal']} | "
            f"{f['flyable']} of {n['flyable']} | {d['controller_failures']} | "
            f"{_f(d['rms_3d_m_median'])} [{_f(d['rms_3d_m_median_lo'])}-"
            f"{_f(d['rms_3d_m_median_hi'])}] |")
    lines += ["", "Draw classes (ibsmc_offboard/feasibility.py, bench/campaign_classes.py): "
              "infeasible = the rotors cannot hover it, or the planned path asks more of a "
              f"rotor than it gives for long enough to fall {LAG_MAX_M:g} m behind; "
              f"marginal = under {MARGIN:.0%} headroom (or above the rotors only briefly), "
              "or more tilt than the mission's limit, or a d2 yaw the rotors cannot "
              "cancel (it spins the vehicle up); flyable = the rest.", ""]
    noise = s.get("noise") or {}
    if noise:
        lines += ["| GPS noise | flights | IB-SMC/P-PID vs truth [95 %] | IB-SMC/P-PID vs "
                  "estimate [95 %] | estimator error median (m), IB-SMC / P-PID | pairs "
                  "with the same estimator error (2 %) |",
                  "|---|---|---|---|---|---|"]
        for label, d in noise.items():
            rt, re = d["ratio_rms_3d_m"], d["ratio_est_rms_3d_m"]
            lines.append(
                f"| {label} | {d['flights']} | {_f(rt['geomean'])} [{_f(rt['lo'])}-"
                f"{_f(rt['hi'])}] ({rt['pairs']} pairs) | {_f(re['geomean'])} "
                f"[{_f(re['lo'])}-{_f(re['hi'])}] | {_f(d['estimate_error_median_m_ibsmc'])}"
                f" / {_f(d['estimate_error_median_m_px4'])} | {d['pairs_same_estimate']} of "
                f"{d['pairs_estimate']} |")
        lines.append("")
    return "\n".join(lines)
