"""Flights read for the report: a flight log CSV (``ibsmc-fly``'s, docs/contracts.md) or a
PX4 ULog (``.ulg``, through :mod:`.ulog`), each a :class:`LoadedFlight`.

Bad input raises :class:`~ibsmc_offboard.flightlog.FlightLogError` (one line naming the
file and, where it helps, the line); a last line cut short by a crash is tolerated and
said in :attr:`LoadedFlight.notes`.
"""

from __future__ import annotations

import contextlib
import json
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from ..fileio import MAX_FLIGHT_LOG_BYTES, MAX_ULOG_BYTES, read_bytes
from ..flight.controllers import CONTROLLERS
from ..flightlog import (
    COLUMNS,
    FLIGHT_PHASES,
    PHASES,
    FlightLog,
    FlightLogError,
    FlightSummary,
    parse_flight_log,
    summarize,
)
from .ulog import ULOG_MAGIC, FloatArray, read_ulog

#: a PX4 ULog's label (the flight logs' labels are the controller registry's)
ULOG_LABEL = "PX4 ULog"


def controller_label(name: str | None) -> str | None:
    """A controller's label in the figures (:data:`~ibsmc_offboard.flight.controllers.
    CONTROLLERS`), ``ulog``'s, or None for a name no law has."""
    if name == "ulog":
        return ULOG_LABEL
    kind = CONTROLLERS.get(name or "")
    return None if kind is None else kind.label


@dataclass
class LoadedFlight:
    """One flight read for the report: its rows (flight-log columns) and summary."""

    path: Path
    kind: str                      # "csv" or "ulog"
    label: str
    metadata: dict[str, Any]
    rows: list[dict[str, Any]]
    summary: FlightSummary
    notes: list[str] = field(default_factory=list)

    def column(self, name: str) -> FloatArray:
        return np.array([float(r[name]) for r in self.rows], dtype=float)

    @property
    def phases(self) -> list[str]:
        return [str(r["phase"]) for r in self.rows]

    def time_since_start(self) -> FloatArray:
        """Seconds since the first in-flight row (else the first row)."""
        t = self.column("time_s")
        in_flight = [i for i, p in enumerate(self.phases) if p in FLIGHT_PHASES]
        t0 = t[in_flight[0]] if in_flight else (t[0] if len(t) else 0.0)
        return np.asarray(t - t0, dtype=float)


def _is_ulog(path: Path, head: bytes) -> bool:
    return head.startswith(ULOG_MAGIC) or path.suffix.lower() == ".ulg"


def load_flight(path: str | Path) -> LoadedFlight:
    """Read a flight log CSV or a PX4 ULog; :class:`FlightLogError` if it is unusable."""
    p = Path(path)
    name = str(p)
    data = read_bytes(p, max_bytes=MAX_ULOG_BYTES, what="flight log or ULog",
                      error_type=FlightLogError)
    if not data:
        raise FlightLogError("empty file", file=name)
    if _is_ulog(p, data[:8]):
        return _load_ulog(p, data)
    if len(data) > MAX_FLIGHT_LOG_BYTES:
        raise FlightLogError(f"{len(data)} bytes, above the {MAX_FLIGHT_LOG_BYTES} cap for a "
                             "flight log CSV", file=name)
    return _load_csv(p, data)


def _load_csv(p: Path, data: bytes) -> LoadedFlight:
    name = str(p)
    try:
        text = data.decode("utf-8")
    except UnicodeDecodeError:
        raise FlightLogError("not a text file (and not a ULog)", file=name) from None
    log: FlightLog = parse_flight_log(text, name)
    notes: list[str] = []
    lines = text.splitlines()
    n_data_lines = sum(1 for line in lines[2:] if line.strip())
    if not log.rows:
        raise FlightLogError("no data rows", file=name, line=3)
    if not text.endswith("\n") and len(log.rows) < n_data_lines:
        fields = len(lines[-1].split(","))
        notes.append(f"{name}:{len(lines)}: last line cut short ({fields} of "
                     f"{len(COLUMNS)} fields), ignored")
    _check_phases(log.rows, name)
    summary = summarize(log.rows)
    label = controller_label(summary.controller) or summary.controller or p.stem
    return LoadedFlight(path=p, kind="csv", label=label, metadata=log.metadata, rows=log.rows,
                        summary=summary, notes=notes)


def _load_ulog(p: Path, data: bytes) -> LoadedFlight:
    read = read_ulog(p, data)
    meta = dict(read.metadata)
    own = read.metadata.get("ulog_info", {}).get("ibsmc_metadata")
    if own:                           # written by ibsmc-fly --ulog: the CSV's metadata line
        with contextlib.suppress(ValueError):
            meta = {**json.loads(own), **meta}
    return LoadedFlight(path=p, kind="ulog", label=f"{p.name} (PX4 ULog)",
                        metadata=meta, rows=read.rows, summary=summarize(read.rows),
                        notes=read.notes)


def _check_phases(rows: Sequence[Mapping[str, Any]], name: str) -> None:
    known = set(PHASES)
    for i, row in enumerate(rows):
        if row["phase"] not in known:
            raise FlightLogError(f"unknown phase {row['phase']!r} (expected one of "
                                 f"{', '.join(PHASES)})", file=name, line=i + 3)


def label_flights(flights: Sequence[LoadedFlight], labels: Sequence[str] = ()) -> None:
    """Apply user labels; make equal labels distinct (file name, else A/B/C)."""
    for i, label in enumerate(labels[:len(flights)]):
        flights[i].label = label
    for label in {f.label for f in flights}:
        same = [f for f in flights if f.label == label]
        if len(same) < 2:
            continue
        names = [f.path.name for f in same]
        if len(set(names)) == len(names):
            for f in same:
                f.label = f"{f.label} ({f.path.name})"
        else:
            for k, f in enumerate(same):
                f.label = f"{f.label} ({'ABC'[k]})"

