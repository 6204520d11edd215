"""How a flight ended (:class:`FlightResult`, built by every controller's flight: the
offboard ones and PX4's own mission mode) and the statistics of its timing samples."""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from ..flightlog import FlightSummary

#: Exit code of a flight that landed and disarmed but whose flight log or summary could
#: not be written in full (a full disk): the flight itself was not cut short for it.
EXIT_LOG_INCOMPLETE = 6


@dataclass
class FlightResult:
    """How the flight ended. ``exit_code`` 0 only when it landed and disarmed as planned."""

    exit_code: int
    reason: str
    landed: bool = False
    disarmed: bool = False
    summary: FlightSummary | None = None
    waypoints: list[dict[str, Any]] = field(default_factory=list)
    log_path: Path | None = None
    latency_s: list[float] = field(default_factory=list)
    period_s: list[float] = field(default_factory=list)
    setpoints_sent: int = 0
    setpoints_refused: int = 0
    vehicle: str = ""
    rate_hz: float = math.nan
    link: dict[str, int] = field(default_factory=dict)   # the transport's counters
    # estimator resets re-based in flight: time_s, north_m, east_m, down_m (the step)
    resets: list[dict[str, float]] = field(default_factory=list)
    # --gains auto: the loop identified, the gains designed and their margins
    gain_design: dict[str, Any] = field(default_factory=dict)

    @property
    def all_waypoints_passed(self) -> bool:
        return bool(self.waypoints) and all(w["passed"] for w in self.waypoints)

    def to_dict(self) -> dict[str, Any]:
        d = {k: v for k, v in asdict(self).items() if k not in ("latency_s", "period_s")}
        d["log_path"] = str(self.log_path) if self.log_path else None
        d["all_waypoints_passed"] = self.all_waypoints_passed
        return d



def period_stats(values: list[float], rate_hz: float) -> dict[str, float]:
    """Control-period statistics (ms): median/p99/max and the jitter about 1/rate."""
    out = latency_stats(values)
    if values and math.isfinite(rate_hz):
        dev = np.abs(np.asarray(values) - 1.0 / rate_hz) * 1e3
        out.update({"nominal_ms": 1e3 / rate_hz,
                    "jitter_std_ms": float(np.std(np.asarray(values) * 1e3)),
                    "jitter_p99_ms": float(np.percentile(dev, 99)),
                    "jitter_max_ms": float(dev.max())})
    return out


def latency_stats(values: list[float]) -> dict[str, float]:
    """Median, quartiles, 5th/95th/99th percentiles and worst of a list of seconds, in
    milliseconds."""
    if not values:
        return {"n": 0, "median_ms": math.nan, "p99_ms": math.nan, "max_ms": math.nan}
    a = np.asarray(values) * 1e3
    p5, p25, p75, p95, p99 = np.percentile(a, (5, 25, 75, 95, 99))
    return {"n": int(a.size), "median_ms": float(np.median(a)), "p99_ms": float(p99),
            "max_ms": float(a.max()), "p5_ms": float(p5), "p25_ms": float(p25),
            "p75_ms": float(p75), "p95_ms": float(p95)}
