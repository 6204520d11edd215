"""The one table ``python -m bench`` prints: a row per figure, a median with its spread.

A :class:`Row` is built from samples with :func:`row` (median and the interquartile range
by default; ``spread="p5-p95"`` or ``"min-max"`` where the samples are few) or, for a
figure that could not be measured, with :func:`missing` (the row says why).
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass

import numpy as np

SPREADS: dict[str, tuple[float, float]] = {"IQR": (25.0, 75.0), "p5-p95": (5.0, 95.0),
                                           "min-max": (0.0, 100.0)}


@dataclass
class Row:
    section: str
    name: str
    median: float
    lo: float
    hi: float
    spread: str               # "IQR", "p5-p95", "min-max"
    unit: str
    n: int = 0                # samples behind the median
    detail: str = ""          # e.g. "p99 1.2, worst 9.8" or "5.1x the IB-SMC law"
    goal: str = ""            # e.g. "< 20"
    ok: bool | None = None    # goal met (None: no goal, or not measured)
    note: str = ""            # why a figure is missing

    @property
    def measured(self) -> bool:
        return math.isfinite(self.median)


def row(section: str, name: str, samples: Sequence[float] | np.ndarray, unit: str, *,
        spread: str = "IQR", detail: str = "", goal: str = "",
        check: Callable[[float], bool] | None = None, scale: float = 1.0) -> Row:
    """A row from samples (multiplied by ``scale``); ``check(median)`` says if the goal is met."""
    a = np.asarray(samples, dtype=float) * scale
    a = a[np.isfinite(a)]
    if a.size == 0:
        return missing(section, name, unit, "no samples", goal=goal)
    lo_q, hi_q = SPREADS[spread]
    med = float(np.median(a))
    return Row(section, name, med, float(np.percentile(a, lo_q)), float(np.percentile(a, hi_q)),
               spread, unit, int(a.size), detail, goal,
               None if check is None else bool(check(med)))


def missing(section: str, name: str, unit: str, why: str, *, goal: str = "") -> Row:
    return Row(section, name, math.nan, math.nan, math.nan, "", unit, 0, "", goal, None, why)


def _num(x: float) -> str:
    if not math.isfinite(x):
        return "-"
    ax = abs(x)
    if ax >= 1e5:
        return f"{x:,.0f}"
    if ax >= 100:
        return f"{x:.0f}"
    if ax >= 10:
        return f"{x:.1f}"
    if ax >= 1:
        return f"{x:.2f}"
    return f"{x:.3f}"


def format_table(rows: Sequence[Row], *, markdown: bool = False) -> str:
    """The rows as one aligned text table (or a Markdown table for the README)."""
    head = ["section", "measurement", "median", "spread", "unit", "n", "detail", "goal", ""]
    body = []
    for r in rows:
        if r.measured:
            spread = "-" if r.spread == "-" else f"{_num(r.lo)}..{_num(r.hi)} ({r.spread})"
            cells = [r.section, r.name, _num(r.median), spread, r.unit, str(r.n), r.detail,
                     r.goal, "" if r.ok is None else ("met" if r.ok else "MISSED")]
        else:
            cells = [r.section, r.name, "-", "-", r.unit, "0", f"not measured: {r.note}",
                     r.goal, ""]
        body.append(cells)
    if markdown:
        lines = ["| " + " | ".join(head[:-1] + ["goal met"]) + " |",
                 "|" + "|".join(["---"] * len(head)) + "|"]
        lines += ["| " + " | ".join(c.replace("|", "/") for c in cells) + " |"
                  for cells in body]
        return "\n".join(lines)
    widths = [max(len(c[i]) for c in [head, *body]) for i in range(len(head))]
    fmt = "  ".join(f"{{:<{w}}}" if i not in (2, 5) else f"{{:>{w}}}"
                    for i, w in enumerate(widths))
    sep = "  ".join("-" * w for w in widths)
    return "\n".join([fmt.format(*head), sep] + [fmt.format(*c) for c in body])
