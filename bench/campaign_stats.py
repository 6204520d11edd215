"""The campaign's statistics (:mod:`bench.campaign`): percentiles with failed flights
ranked last, the pairing of a draw's two flights, the paired IB-SMC/P-PID ratio with its
bootstrap interval, and the summary the table and ``campaign.json`` print.

Pure functions of the result rows (``results.csv``'s, as dicts: numbers or the CSV's
strings); nothing here flies or writes. The figures per draw class and noise class are
:mod:`bench.campaign_classes`' (it gets :func:`ratio_ci` and :func:`pairs` from
:func:`summarize`).
"""

from __future__ import annotations

import math
from collections.abc import Iterable, Sequence
from typing import Any

import numpy as np
from numpy.typing import ArrayLike

from . import campaign_classes as classes

#: the two controllers of a pair, the ratio's numerator first (``ibsmc-fly --controller``)
CONTROLLERS = ("ibsmc", "px4")


def as_float(x: Any) -> float:
    """A result cell as a float (NaN: empty or not a number)."""
    try:
        v = float(x)
    except (TypeError, ValueError):
        return math.nan
    return v


def as_bool(x: Any) -> bool:
    """A result cell as a bool (``True``, ``"True"``, ``"1"``)."""
    return x is True or str(x).lower() in ("true", "1")


def streams_agree(a: str, b: str) -> bool | None:
    """Whether two flights met the same random streams: their digests at every vehicle
    time both reached agree (None: a flight without the mock's streams line)."""
    da = dict(x.split(":", 1) for x in a.split() if ":" in x)
    db = dict(x.split(":", 1) for x in b.split() if ":" in x)
    common = set(da) & set(db)
    if not common:
        return None
    return all(da[t] == db[t] for t in common)


# ------------------------------------------------------------------------ statistics
def percentile(values: Sequence[float], q: float) -> float:
    """The ``q`` percentile (0-100) of the values that are not NaN, linear between order
    statistics (numpy's default); +inf (a failed flight) ranks above every number, and a
    percentile that reaches one is inf. NaN when there are no values."""
    v = sorted(x for x in values if x == x)
    if not v:
        return math.nan
    pos = q / 100.0 * (len(v) - 1)
    lo, hi = math.floor(pos), math.ceil(pos)
    if lo == hi or v[hi] == v[lo]:
        return float(v[lo])
    if math.isinf(v[hi]):
        return math.inf
    return float(v[lo] + (v[hi] - v[lo]) * (pos - lo))


def describe(values: Sequence[float]) -> dict[str, float]:
    """Median, 95th percentile and worst of the values that are not NaN (inf: a failed
    flight), and how many there were."""
    v = [x for x in values if x == x]
    return {"n": len(v), "median": percentile(v, 50), "p95": percentile(v, 95),
            "worst": max(v) if v else math.nan}


def pairs(rows: Iterable[dict[str, Any]], key: str, a: str = "ibsmc", b: str = "px4"
          ) -> list[tuple[int, float, float]]:
    """(draw, a's value, b's value) for every draw both controllers flew with a finite
    ``key``, in draw order."""
    by: dict[tuple[int, str], float] = {}
    for r in rows:
        by[(int(r["index"]), str(r["controller"]))] = as_float(r.get(key))
    out = []
    for i in sorted({k[0] for k in by}):
        va, vb = by.get((i, a), math.nan), by.get((i, b), math.nan)
        if math.isfinite(va) and math.isfinite(vb) and va > 0 and vb > 0:
            out.append((i, va, vb))
    return out


def ratio_ci(a: ArrayLike, b: ArrayLike, *, n_boot: int = 5000, seed: int = 0,
             level: float = 0.95) -> tuple[float, float, float]:
    """The paired ratio a/b as the geometric mean of the per-draw ratios, and its bootstrap
    percentile interval (draws resampled with replacement, ``n_boot`` times)."""
    la = np.log(np.asarray(a, dtype=float))
    lb = np.log(np.asarray(b, dtype=float))
    if la.shape != lb.shape:
        raise ValueError("ratio_ci needs paired samples of one length")
    d = la - lb
    if d.size == 0:
        return math.nan, math.nan, math.nan
    rng = np.random.default_rng(seed)
    idx = rng.integers(0, d.size, size=(n_boot, d.size))
    boot = d[idx].mean(axis=1)
    lo, hi = np.percentile(boot, [100 * (1 - level) / 2, 100 * (1 + level) / 2])
    return float(np.exp(d.mean())), float(np.exp(lo)), float(np.exp(hi))


def summarize(rows: Sequence[dict[str, Any]], seed: int = 0) -> dict[str, Any]:
    """The table's figures from the rows."""
    out: dict[str, Any] = {"controllers": {}}
    def judged(r: dict[str, Any], key: str) -> float:
        # a failed flight ranks as the worst (its partial figures would flatter it)
        return math.inf if as_bool(r["failed"]) else as_float(r[key])

    for c in CONTROLLERS:
        rs = [r for r in rows if r["controller"] == c]
        out["controllers"][c] = {
            "flights": len(rs),
            "rms_3d_m": describe([judged(r, "rms_3d_m") for r in rs]),
            "max_3d_m": describe([judged(r, "max_3d_m") for r in rs]),
            "est_rms_3d_m": describe([judged(r, "est_rms_3d_m") for r in rs]),
            "failsafes": sum(1 for r in rs if as_bool(r["failsafe"])),
            "failures": sum(1 for r in rs if as_bool(r["failed"])),
        }
    # the pairs whose flights did not start at the same vehicle time (a handshake that
    # ran past --start-at): they met different noise
    starts = pairs(rows, "offboard_t_s")
    out["pairs_started_apart"] = sum(1 for _, a, b in starts if abs(a - b) > 0.05)
    by = {(int(r["index"]), str(r["controller"])): r for r in rows}
    agree = [streams_agree(str(by[(i, "ibsmc")].get("streams") or ""),
                           str(by[(i, "px4")].get("streams") or ""))
             for i in sorted({k[0] for k in by}) if (i, "ibsmc") in by and (i, "px4") in by]
    out["pairs_streams"] = {"pairs": len(agree), "equal": sum(1 for x in agree if x),
                            "differ": sum(1 for x in agree if x is False),
                            "unknown": sum(1 for x in agree if x is None)}
    out["left_lockstep"] = sum(1 for r in rows if not as_bool(r.get("lockstep_held", True)))
    # the ratios over the pairs both flew through (as per noise class: a failed flight's
    # figures are of part of the path, or of a path that ended on the ground)
    failed = {int(r["index"]) for r in rows if as_bool(r["failed"])}
    through = [r for r in rows if int(r["index"]) not in failed]
    for key in ("rms_3d_m", "est_rms_3d_m"):
        p = pairs(through, key)
        g, lo, hi = ratio_ci([x[1] for x in p], [x[2] for x in p], seed=seed)
        wins = sum(1 for _, va, vb in p if va < vb)
        out[f"ratio_{key}"] = {"pairs": len(p), "geomean": g, "lo": lo, "hi": hi,
                               "ibsmc_better": wins}
    # the draws told apart (infeasible / marginal / flyable) and the noise classes
    out["classes"] = classes.by_class(rows, CONTROLLERS, seed=seed)
    out["noise"] = classes.by_noise(rows, ratio_ci, pairs, seed=seed)
    return out
