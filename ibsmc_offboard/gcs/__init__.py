"""``ibsmc-gcs``: the ground-station companion, built on MAVSDK (native v4 API).

The package in rooms:

* :mod:`.state` -- pure: the abort actions, the IB-SMC status as ``ibsmc-fly`` publishes
  it, the link's health, the vehicle as heard, the warnings;
* :mod:`.screen` -- pure: the live view and the one-line status drawn from the state;
* :mod:`.recorder` -- the telemetry CSV;
* :mod:`.station` -- the I/O: the link, our codec and MAVSDK (:class:`GroundStation`), the
  mode commands and their outcome (how it is put together is told there);
* :mod:`.terminal` -- full-screen drawing and key input on a TTY;
* :mod:`.app` -- the entry points :func:`run_abort` and :func:`run_live`.

The names below are the package's interface (``from ibsmc_offboard.gcs import ...``).
"""

from __future__ import annotations

from .app import run_abort, run_live
from .recorder import RECORD_COLUMNS, TelemetryRecorder, record_row
from .screen import render, status_line
from .state import (
    FAILSAFE_MODES,
    FALLBACK_MODES,
    KEYS,
    Abort,
    IbStatus,
    LinkMonitor,
    VehicleView,
    WarningLimits,
    apply_status,
    warnings,
)
from .station import GCS_COMPONENT_ID, GCS_SYSTEM_ID, CommandOutcome, GcsConfig, GroundStation
from .terminal import Terminal

__all__ = [
    "FAILSAFE_MODES", "FALLBACK_MODES", "GCS_COMPONENT_ID", "GCS_SYSTEM_ID", "KEYS",
    "RECORD_COLUMNS", "Abort", "CommandOutcome", "GcsConfig", "GroundStation", "IbStatus",
    "LinkMonitor", "Terminal", "TelemetryRecorder", "VehicleView", "WarningLimits",
    "apply_status", "record_row", "render", "run_abort", "run_live", "status_line",
    "warnings",
]
