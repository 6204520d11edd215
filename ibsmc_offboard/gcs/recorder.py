"""The ground station's telemetry CSV: one row of the state per record period."""

from __future__ import annotations

import csv
import io
import json
import math
import time
from collections.abc import Callable, Mapping, Sequence
from pathlib import Path
from typing import Any

from ..errors import UsageError
from ..fileio import LineFile
from .state import IbStatus, LinkMonitor, VehicleView

nan = math.nan

# ---------------------------------------------------------------------------- recording

RECORD_COLUMNS: tuple[str, ...] = (
    "time_s", "unix_time_s", "time_boot_ms", "mode", "custom_mode", "armed",
    "system_status", "lat_deg", "lon_deg", "alt_amsl_m", "rel_alt_m",
    "north_m", "east_m", "down_m", "vn_m_s", "ve_m_s", "vd_m_s",
    "roll_rad", "pitch_rad", "yaw_rad", "battery_v", "battery_pct", "gps_fix", "gps_sats",
    "link_rate_hz", "link_age_s", "drops",
    "ib_time_boot_ms", "ib_phase", "ib_err3d_time_boot_ms", "ib_err3d_m",
    "ib_err_time_boot_ms", "ib_err_n_m", "ib_err_e_m", "ib_err_d_m",
    "ib_sp_time_boot_ms", "ib_sp_n_m", "ib_sp_e_m", "ib_sp_d_m", "ib_age_s",
)
"""Columns of the ground station's own telemetry CSV (``--record``)."""


def _cell(value: Any) -> str:
    if value is None:
        return ""
    if isinstance(value, bool):
        return "1" if value else "0"
    if isinstance(value, float):
        return "nan" if not math.isfinite(value) else repr(round(value, 6))
    return str(value)


def record_row(view: VehicleView, link: LinkMonitor, ib: IbStatus, now_s: float,
               start_s: float) -> dict[str, Any]:
    e = ib.err_ned_m or (nan, nan, nan)
    s = ib.sp_ned_m or (nan, nan, nan)
    return {
        "time_s": now_s - start_s, "unix_time_s": round(time.time(), 3),
        "time_boot_ms": view.time_boot_ms, "mode": view.mode,
        "custom_mode": view.custom_mode, "armed": view.armed,
        "system_status": view.system_status, "lat_deg": view.lat_deg,
        "lon_deg": view.lon_deg, "alt_amsl_m": view.alt_amsl_m, "rel_alt_m": view.rel_alt_m,
        "north_m": view.north_m, "east_m": view.east_m, "down_m": view.down_m,
        "vn_m_s": view.vn_m_s, "ve_m_s": view.ve_m_s, "vd_m_s": view.vd_m_s,
        "roll_rad": view.roll_rad, "pitch_rad": view.pitch_rad, "yaw_rad": view.yaw_rad,
        "battery_v": view.battery_v, "battery_pct": view.battery_pct,
        "gps_fix": view.gps_fix, "gps_sats": view.gps_sats,
        "link_rate_hz": link.rate(now_s), "link_age_s": link.age_s(now_s),
        "drops": link.drops, "ib_time_boot_ms": ib.time_boot_ms, "ib_phase": ib.phase,
        "ib_err3d_time_boot_ms": ib.err3d_time_boot_ms, "ib_err3d_m": ib.err3d_m,
        "ib_err_time_boot_ms": ib.err_time_boot_ms,
        "ib_err_n_m": e[0], "ib_err_e_m": e[1], "ib_err_d_m": e[2],
        "ib_sp_time_boot_ms": ib.sp_time_boot_ms,
        "ib_sp_n_m": s[0], "ib_sp_e_m": s[1], "ib_sp_d_m": s[2], "ib_age_s": ib.age_s(now_s),
    }


class TelemetryRecorder:
    """The GCS's telemetry CSV: a ``#`` JSON metadata line, the header, one row per call;
    flushed at least every ``flush_period_s`` (monotonic), so a crash loses at most that.

    A full disk never stops the ground station: the file keeps every whole row written
    before the failing write (:class:`ibsmc_offboard.fileio.LineFile`), ``on_error`` is told
    once, later rows are counted as lost; :meth:`incomplete` says what to tell the user at
    the end (``ibsmc-gcs`` then exits 6)."""

    def __init__(self, path: str | Path, metadata: Mapping[str, Any],
                 flush_period_s: float = 1.0,
                 on_error: Callable[[str], None] | None = None) -> None:
        self.path = Path(path)
        self.flush_period_s = flush_period_s
        self._on_error = on_error
        try:
            self.path.parent.mkdir(parents=True, exist_ok=True)
            self._file: LineFile | None = LineFile(self.path, on_error=self._failed)
        except OSError as exc:
            raise UsageError(f"{self.path}: cannot record: {exc.strerror or exc}") from None
        self._buf = io.StringIO()
        self._writer = csv.writer(self._buf, lineterminator="")
        self._file.add("# " + json.dumps(dict(metadata), sort_keys=True))
        self._add(RECORD_COLUMNS)
        self._file.flush()
        self._last_flush = time.monotonic()
        self.rows = 0

    def _add(self, cells: Sequence[str]) -> None:
        assert self._file is not None
        self._buf.seek(0)
        self._buf.truncate()
        self._writer.writerow(cells)
        self._file.add(self._buf.getvalue())

    @property
    def error(self) -> OSError | None:
        return None if self._file is None else self._file.error

    def _kept(self) -> int:
        return 0 if self._file is None else max(0, self._file.lines_kept - 2)

    def _failed(self, exc: OSError) -> None:
        if self._on_error is not None:
            self._on_error(f"warning: --record {self.path} cannot be written "
                           f"({exc.strerror or exc}): recording stops after {self._kept()} "
                           "rows; the ground station goes on")

    def write(self, row: Mapping[str, Any]) -> None:
        if self._file is None:
            return
        self._add([_cell(row.get(c)) for c in RECORD_COLUMNS])
        self.rows += 1
        now = time.monotonic()
        if now - self._last_flush >= self.flush_period_s:
            self._file.flush()
            self._last_flush = now

    def incomplete(self) -> str | None:
        """None if every row reached the file, else the closing line's text."""
        if self._file is None or self._file.error is None:
            return None
        err = self._file.error
        return (f"--record {self.path} incomplete ({err.strerror or err}): "
                f"{self._kept()} rows kept, {self._file.lines_lost} lost")

    def close(self) -> None:
        if self._file is not None:
            self._file.close()
