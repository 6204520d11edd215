"""How a flight ended (:class:`FlightResult`, built by every controller's flight: the
offboard ones and PX4's own mission mode), the link's counters it carries
(:func:`link_stats`, a function of the counters each part of the flight keeps) and the
statistics of its timing samples."""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from ..estimate import EstimateGuard
from ..flightlog import FlightSummary
from ..mavlink.codec import CodecStats
from ..vehicle import TelemetryStats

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


def link_stats(*, link: Any, telemetry: TelemetryStats, guard: EstimateGuard,
               out_of_order: int, ticks_skipped: int, codec: CodecStats, signing: bool,
               texts_suppressed: int, preflight_rate_hz: float, loop_delay_s: float,
               loop_delay_max_s: float) -> dict[str, int]:
    """The counters of a flight's result (``FlightResult.link``), each from the part that
    keeps it: ``link`` the transport's (its ``LinkStats``), ``telemetry`` the vehicle
    state's, ``guard`` and ``out_of_order`` and ``ticks_skipped`` the tracker's, ``codec``
    the codec's (``signing``: the flight signs), ``texts_suppressed`` the vehicle texts the
    flight did not report, ``preflight_rate_hz`` the preflight's control rate, and the loop
    delays of :class:`~.timing.LoopDelay` (NaN: not measured, left out)."""
    out = {k: int(v) for k, v in vars(link).items()}
    out["telemetry_foreign"] = telemetry.foreign
    out["telemetry_non_finite"] = telemetry.non_finite
    # refused for their order: far behind by the telemetry's clock checks, behind the
    # estimate by the tracker's guard (Tracker.admit)
    out["telemetry_out_of_order"] = telemetry.out_of_order + out_of_order
    out["telemetry_reboots"] = telemetry.reboots
    out["telemetry_stale_dropped"] = telemetry.stale_dropped
    out["telemetry_ahead_held"] = telemetry.ahead_held
    out["telemetry_clock_jumps"] = telemetry.clock_jumps
    out["telemetry_unsigned_ignored"] = telemetry.unsigned_ignored
    out["telemetry_unsigned_heartbeats"] = telemetry.unsigned_heartbeats
    out["telemetry_implausible"] = telemetry.implausible + guard.implausible
    out["estimate_resets"] = guard.resets
    out["estimate_outliers"] = guard.outliers
    out["estimate_held"] = guard.held
    out["statustext_suppressed"] = texts_suppressed
    out["control_ticks_skipped_backlog"] = ticks_skipped
    if math.isfinite(preflight_rate_hz):
        out["preflight_rate_hz"] = round(preflight_rate_hz)
    if math.isfinite(loop_delay_s):
        out["loop_delay_ms"] = round(loop_delay_s * 1e3)   # measured before OFFBOARD
    if math.isfinite(loop_delay_max_s):
        out["loop_delay_max_ms"] = round(loop_delay_max_s * 1e3)   # in flight
    out["codec_bad_data"] = codec.bad_data
    out["codec_unknown_id"] = codec.unknown_id
    if signing:
        out["signing_sent_signed"] = codec.sent_signed
        out["signing_accepted"] = codec.signed_ok
        out["signing_rejected"] = codec.rejected
        out["signing_previous_run"] = codec.previous_run
    return out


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
