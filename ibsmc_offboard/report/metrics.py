"""The report's metrics table (from :func:`ibsmc_offboard.flightlog.summarize`, the one
implementation), as rows, as plain text, and made JSON-safe."""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import Any

from .load import LoadedFlight

_PHASE_ROWS = "rows per phase"


def _fmt(value: float, digits: int = 3) -> str:
    return "n/a" if not math.isfinite(value) else f"{value:.{digits}f}"


def metrics_table(flights: Sequence[LoadedFlight]) -> list[tuple[str, list[str]]]:
    """Rows of (metric, one cell per flight), in display order."""
    rows: list[tuple[str, list[str]]] = []
    for section, attr in (("tracking phase", "tracking"), ("overall (in flight)", "overall")):
        stats = [getattr(f.summary, attr) for f in flights]
        rows.append((f"{section}: samples", [str(s.samples) for s in stats]))
        for kind in ("rms", "max"):
            for axis, key in (("N", "n"), ("E", "e"), ("D", "d"), ("3-D", "3d")):
                rows.append((f"{section}: {kind.upper()} error {axis} (m)",
                             [_fmt(getattr(s, f"{kind}_{key}_m")) for s in stats]))
    s = [f.summary for f in flights]
    rows.append(("peak tilt (deg)", [_fmt(x.peak_tilt_deg, 1) for x in s]))
    rows.append(("thrust range (normalised)",
                 [f"{_fmt(x.thrust_min_norm)} .. {_fmt(x.thrust_max_norm)}" for x in s]))
    rows.append(("thrust range (N)",
                 [f"{_fmt(x.thrust_min_n, 2)} .. {_fmt(x.thrust_max_n, 2)}" for x in s]))
    rows.append(("saturated (% of in-flight rows)",
                 [_fmt(100 * x.saturated_fraction, 1) for x in s]))
    rows.append(("flight duration (s)", [_fmt(x.flight_duration_s, 1) for x in s]))
    rows.append(("log duration (s)", [_fmt(x.duration_s, 1) for x in s]))
    rows.append((_PHASE_ROWS, [", ".join(f"{k} {v}" for k, v in x.phases.items())
                               for x in s]))
    return rows


def format_metrics(flights: Sequence[LoadedFlight]) -> str:
    """The metrics table as plain text (what ``ibsmc-report`` prints)."""
    table = [(n, c) for n, c in metrics_table(flights) if n != _PHASE_ROWS]
    width = max(len(name) for name, _ in table)
    cols = [max([len(f.label)] + [len(cells[i]) for _, cells in table])
            for i, f in enumerate(flights)]
    lines = [" " * width + "  " + "  ".join(f.label.rjust(cols[i])
                                           for i, f in enumerate(flights))]
    for name, cells in table:
        lines.append(name.ljust(width) + "  " + "  ".join(c.rjust(cols[i])
                                                           for i, c in enumerate(cells)))
    for f in flights:   # too wide for a column
        lines.append(f"{_PHASE_ROWS} ({f.label}): "
                     + ", ".join(f"{k} {v}" for k, v in f.summary.phases.items()))
    return "\n".join(lines)


def json_safe(value: Any) -> Any:
    if isinstance(value, float) and not math.isfinite(value):
        return None
    if isinstance(value, dict):
        return {k: json_safe(v) for k, v in value.items()}
    if isinstance(value, list | tuple):
        return [json_safe(v) for v in value]
    return value

