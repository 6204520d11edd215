"""Flight reports: the paper's figures and the summary metrics of one or two flights.

Reads a flight log CSV (``ibsmc-fly``'s, docs/contracts.md) or a PX4 ULog (``.ulg``)
and writes, headless (matplotlib's Agg canvas, no pyplot state):

* ``fig4_track_3d.png``: the 3-D track, desired and flown (paper Figure 4);
* ``fig5_position_error.png``: position and error per axis (Figure 5);
* ``fig6_attitude.png``: attitude and its setpoint (Figure 6);
* ``fig7_thrust.png``: the thrust setpoint (Figure 7);
* ``fig11_position_response.png``: north, east and height against time, desired and
  flown (the experiment's Figure 11);
* ``metrics.json`` and ``report.html``: the metrics table (from
  :func:`ibsmc_offboard.flightlog.summarize`, the one implementation) and every figure,
  embedded, in one self-contained page.

Given two or three flights (IB-SMC, the ``--controller px4`` baseline and PX4's own
mission, ``--controller px4-mission``) every figure overlays them and the table puts
their metrics side by side. Times are seconds since
each flight's first in-flight row, so two flights of one mission line up.

A ULog is turned into flight-log rows (:func:`.ulog.ulog_to_rows`):
``vehicle_local_position`` against ``trajectory_setpoint`` (else
``vehicle_local_position_setpoint``), ``vehicle_attitude`` against
``vehicle_attitude_setpoint``, ``vehicle_status`` for the phase (armed and ``nav_state``
14, OFFBOARD, is the tracking phase), so a real PX4 flight is judged by the same code as a
simulated one.

The package in rooms: :mod:`.load` (a flight log CSV or a ULog read into a
:class:`LoadedFlight`), :mod:`.ulog` (the ULog conversion), :mod:`.figures` (every figure,
the report's and ``ibsmc-replicate``'s, one implementation), :mod:`.metrics` (the table),
:mod:`.page` (the files written, :func:`run`). Bad input raises
:class:`~ibsmc_offboard.flightlog.FlightLogError` (one line naming the file and, where it
helps, the line).
"""

from __future__ import annotations

from .figures import (
    FIGURE_FUNCS,
    FIGURES,
    POSITION_AXES,
    figure_attitude,
    figure_position_error,
    figure_position_response,
    figure_thrust,
    figure_track_3d,
)
from .load import LoadedFlight, controller_label, label_flights, load_flight
from .metrics import format_metrics, metrics_table
from .page import ReportConfig, ReportResult, run
from .ulog import ULOG_MAGIC, ULogRows, ulog_cut_at, ulog_to_rows

__all__ = [
    "FIGURES", "FIGURE_FUNCS", "POSITION_AXES", "ULOG_MAGIC",
    "LoadedFlight", "ReportConfig", "ReportResult", "ULogRows", "controller_label",
    "figure_attitude",
    "figure_position_error", "figure_position_response", "figure_thrust", "figure_track_3d",
    "format_metrics", "label_flights", "load_flight", "metrics_table", "run", "ulog_cut_at",
    "ulog_to_rows",
]
