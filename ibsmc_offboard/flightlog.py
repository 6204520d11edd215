"""The flight log: one CSV row per control update, and the summary metrics.

The columns are fixed by ``docs/contracts.md`` (the report reads them). The first line is
``#`` followed by one JSON object of metadata (mission, origin, airframe, gains, version).
The writer flushes at least every second, so a crash leaves a readable log; a reader
tolerates a last line cut short by such a crash.

Errors are *desired minus estimated* (the vehicle's own position estimate, as PX4's
tests measure tracking), in metres, NED.
"""

from __future__ import annotations

import contextlib
import csv
import io
import json
import math
import time
from collections import deque
from collections.abc import Callable, Iterable, Mapping, Sequence
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any, TextIO

from .errors import ConfigError
from .fileio import MAX_FLIGHT_LOG_BYTES, read_text

COLUMNS: tuple[str, ...] = (
    "time_s", "time_boot_ms", "phase", "waypoint_index",
    "north_d_m", "east_d_m", "down_d_m", "north_m", "east_m", "down_m",
    "vn_d_m_s", "ve_d_m_s", "vd_d_m_s", "vn_m_s", "ve_m_s", "vd_m_s",
    "an_d_m_s2", "ae_d_m_s2", "ad_d_m_s2", "an_cmd_m_s2", "ae_cmd_m_s2", "ad_cmd_m_s2",
    "roll_rad", "pitch_rad", "yaw_rad", "roll_sp_rad", "pitch_sp_rad", "yaw_sp_rad",
    "q_sp_w", "q_sp_x", "q_sp_y", "q_sp_z", "thrust_sp_norm", "thrust_sp_n",
    "hover_thrust_norm",
    "s2_n", "s2_e", "s2_d", "chi_n", "chi_e", "chi_d", "saturated", "controller",
)
"""Column order of the flight log CSV (docs/contracts.md)."""

PHASES: tuple[str, ...] = ("preflight", "takeoff", "track", "hold", "land", "landed",
                           "failsafe")
FLIGHT_PHASES: frozenset[str] = frozenset({"takeoff", "track", "hold", "land"})
"""Phases in which the vehicle flies the reference ("overall" metrics)."""
TRACK_PHASE = "track"

_TEXT_COLUMNS = frozenset({"phase", "controller"})
_INT_COLUMNS = frozenset({"time_boot_ms", "waypoint_index", "saturated"})

FLUSH_PERIOD_S = 1.0
#: After a write fails (a full disk), at most this many rows wait in memory for the end of
#: the flight (about 17 minutes at 50 Hz, some 20 MB); older ones are dropped and counted.
MAX_BUFFERED_ROWS = 50_000


class FlightLogError(ConfigError):
    """A flight log that cannot be read (missing, not a flight log, bad values)."""


def _format(value: object) -> str:
    if value is None:
        return ""
    if isinstance(value, bool):
        return "1" if value else "0"
    if isinstance(value, float):
        if math.isnan(value):
            return "nan"
        return repr(round(value, 6)) if abs(value) < 1e9 else repr(value)
    return str(value)


def _format_row(values: list[object]) -> list[str]:
    """``[_format(v) for v in values]``, written out: the log's hot loop (43 columns a row).

    A float's ``repr(round(v, 6))`` is had as ``f"{v:.6f}"`` without its trailing zeros
    (about half the time): both round the same correctly (dtoa's fixed mode, 6 digits),
    and for ``1e-4 <= |v| < 1e9`` the shortest repr of the rounded double is that decimal
    (at most 15 significant digits, so no shorter one maps to the same double) in fixed
    notation; below 1e-4 repr switches to an exponent, so those go the old way.
    tests/unit/test_flightlog.py compares the two on 400,000 values and the edge cases."""
    out: list[str] = []
    ap = out.append
    for v in values:
        if type(v) is float:
            if -1e9 < v < 1e9:
                if -1e-4 < v < 1e-4:
                    ap(repr(round(v, 6)))
                else:
                    s = f"{v:.6f}".rstrip("0")
                    ap(s + "0" if s[-1] == "." else s)
            else:
                ap("nan" if v != v else repr(v))
        elif v is None:
            ap("")
        elif type(v) is bool:
            ap("1" if v else "0")
        else:
            ap(_format(v))
    return out


_COLUMN_SET = frozenset(COLUMNS)


class FlightLogWriter:
    """Writes the flight log CSV; use as a context manager.

    ``write(row)`` takes a mapping from column name to value; missing columns are left
    empty, unknown keys are an error (a typo would otherwise silently drop a column).
    The file is flushed when more than :data:`FLUSH_PERIOD_S` of monotonic time has
    passed since the last flush, and on close. Rows are formatted at the flush, a second's
    worth at a time (cheaper than one at a time between control ticks, and off the path
    from telemetry to setpoint).
    """

    def __init__(self, path: str | Path, metadata: Mapping[str, Any],
                 flush_period_s: float = FLUSH_PERIOD_S, *,
                 on_error: Callable[[OSError], None] | None = None,
                 max_buffered_rows: int = MAX_BUFFERED_ROWS,
                 header_later: bool = False) -> None:
        self.path = Path(path)
        #: the header (and so the rows) waits for :meth:`write_header`: metadata known
        #: only after the log opened (``--gains auto``'s design); close writes it anyway
        self._header_later = header_later
        self._header_done = False
        self._metadata = dict(metadata)
        self._flush_period_s = flush_period_s
        self._file: TextIO | None = None
        self._writer: Any = None
        self._last_flush = 0.0
        self._pending: list[list[object]] = []
        self.rows_written = 0
        #: the first write error (a full disk); from then on nothing more is written to
        #: ``path`` (its last line may be cut short: readers tolerate that), rows wait in
        #: a bounded buffer and go to :attr:`rest_path` on close, if that can be written
        self.error: OSError | None = None
        self.rows_lost = 0
        self.rest_path = self.path.with_name(self.path.stem + ".rest" + self.path.suffix)
        self.rest_written = False
        self._on_error = on_error
        self._backlog: deque[list[str]] = deque(maxlen=max_buffered_rows)

    def open(self) -> FlightLogWriter:
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self._file = open(self.path, "w", newline="", encoding="utf-8")  # noqa: SIM115
        self._writer = csv.writer(self._file, lineterminator="\n")
        if not self._header_later:
            self._write_header()
        self._last_flush = time.monotonic()
        return self

    def _write_header(self) -> None:
        assert self._file is not None
        self._header_done = True
        self._file.write("# " + json.dumps(self._metadata, sort_keys=True,
                                           default=_json_default) + "\n")
        self._writer.writerow(COLUMNS)
        self._file.flush()

    def write_header(self, extra: Mapping[str, Any]) -> None:
        """The metadata completed with ``extra`` and the header written now, then the
        rows held for it (``header_later``). A write error is kept as :meth:`flush`
        keeps one."""
        if self._file is None or self._header_done:
            raise RuntimeError("flight log header already written or log not open")
        self._metadata.update(extra)
        try:
            self._write_header()
        except OSError as exc:
            self._failed(exc)
            return
        self.flush()

    def __enter__(self) -> FlightLogWriter:
        return self.open()

    def __exit__(self, *exc: object) -> None:
        self.close()

    def write(self, row: Mapping[str, object]) -> None:
        if self._file is None:
            raise RuntimeError("flight log is not open")
        if not _COLUMN_SET.issuperset(row):
            raise KeyError(f"unknown flight log columns: {sorted(row.keys() - _COLUMN_SET)}")
        self._pending.append(list(map(row.get, COLUMNS)))
        self.rows_written += 1
        now = time.monotonic()
        if now - self._last_flush >= self._flush_period_s:
            self.flush()
            self._last_flush = now

    @property
    def complete(self) -> bool:
        """Every row reached a file (``path``, or ``rest_path`` after a write error)."""
        return self.error is None or (self.rest_written and self.rows_lost == 0)

    def _hold(self, rows: list[list[object]]) -> None:
        for v in rows:
            if len(self._backlog) == self._backlog.maxlen:
                self.rows_lost += 1
            self._backlog.append(_format_row(v))

    def flush(self) -> None:
        """Write the pending rows. A write error never escapes: it is kept in
        :attr:`error`, reported once to ``on_error``, and the flight goes on."""
        if self._file is None or not self._header_done:
            return
        if self.error is not None:
            self._hold(self._pending)
            self._pending.clear()
            return
        try:
            if self._pending:
                self._writer.writerows([_format_row(v) for v in self._pending])
                self._pending.clear()
            self._file.flush()
        except OSError as exc:
            self._failed(exc)

    def _failed(self, exc: OSError) -> None:
        self.error = exc
        self._hold(self._pending)
        self._pending.clear()
        if self._on_error is not None:
            self._on_error(exc)

    def close(self) -> None:
        if self._file is None:
            return
        if not self._header_done:
            try:
                self._write_header()
            except OSError as exc:
                self._failed(exc)
        self.flush()
        f, self._file = self._file, None
        try:
            f.close()
        except OSError as exc:            # the last buffered bytes could not be written
            if self.error is None:
                self.error = exc
                if self._on_error is not None:
                    self._on_error(exc)
        if self.error is not None and self._backlog:
            self._write_rest()

    def _write_rest(self) -> None:
        """What could not go to ``path``: one more flight log (same metadata, same
        columns) at :attr:`rest_path`, if the disk takes it now."""
        try:
            with open(self.rest_path, "w", newline="", encoding="utf-8") as f:
                f.write("# " + json.dumps(self._metadata, sort_keys=True,
                                          default=_json_default) + "\n")
                w = csv.writer(f, lineterminator="\n")
                w.writerow(COLUMNS)
                w.writerows(self._backlog)
            self.rest_written = True
        except OSError:
            self.rows_lost += len(self._backlog)
        self._backlog.clear()


def _json_default(value: object) -> object:
    if hasattr(value, "tolist"):
        return value.tolist()
    if isinstance(value, Path):
        return str(value)
    if hasattr(value, "__dataclass_fields__"):
        return asdict(value)  # type: ignore[call-overload]
    return str(value)


@dataclass(frozen=True)
class FlightLog:
    """A flight log read back: its metadata and its rows (numbers as float, ints as int)."""

    metadata: dict[str, Any]
    rows: list[dict[str, Any]]


def _parse_value(column: str, text: str) -> Any:
    if column in _TEXT_COLUMNS:
        return text
    if text == "":
        return math.nan if column not in _INT_COLUMNS else -1
    if column in _INT_COLUMNS:
        if len(text) < 30:
            with contextlib.suppress(ValueError):
                return int(text)            # exact (float() rounds beyond 2**53)
        v = float(text)
        if not math.isfinite(v):            # int(inf) would be an OverflowError
            raise ValueError(f"{column} {text[:20]!r} is not an integer")
        return int(v)
    return float(text)


def parse_flight_log(text: str, name: str = "<flight log>") -> FlightLog:
    """Parse the text of a flight log; a cut-short last line (a crash) is dropped."""
    lines = text.splitlines(keepends=True)
    if not lines or not lines[0].startswith("#"):
        raise FlightLogError("not a flight log: the first line must be '#' + JSON metadata",
                             file=name, line=1)
    try:
        metadata = json.loads(lines[0][1:])
    except json.JSONDecodeError as exc:
        raise FlightLogError(f"metadata line is not JSON: {exc.msg}", file=name,
                             line=1) from None
    if not isinstance(metadata, dict):
        raise FlightLogError("metadata line must hold a JSON object", file=name, line=1)
    truncated = bool(lines) and not lines[-1].endswith("\n")
    reader = csv.reader(io.StringIO("".join(lines[1:])))
    try:
        header = next(reader)
    except StopIteration:
        raise FlightLogError("no header row", file=name, line=2) from None
    except csv.Error as exc:
        raise FlightLogError(f"not a flight log CSV: {exc}", file=name, line=2) from None
    if tuple(header) != COLUMNS:
        missing = [c for c in COLUMNS if c not in header]
        raise FlightLogError(
            "header does not match the flight log columns"
            + (f" (missing {', '.join(missing[:4])})" if missing else " (order differs)"),
            file=name, line=2)
    rows: list[dict[str, Any]] = []
    try:
        records = list(reader)
    except csv.Error as exc:                # a field over the csv module's size limit
        raise FlightLogError(f"not a flight log CSV: {exc}", file=name,
                             line=reader.line_num + 1) from None
    for i, record in enumerate(records):
        lineno = i + 3
        last = i == len(records) - 1
        if len(record) != len(COLUMNS):
            if last and truncated:
                break
            raise FlightLogError(f"row has {len(record)} fields, expected {len(COLUMNS)}",
                                 file=name, line=lineno)
        try:
            rows.append({c: _parse_value(c, v) for c, v in zip(COLUMNS, record, strict=True)})
        except ValueError as exc:
            if last and truncated:
                break
            raise FlightLogError(f"bad value: {exc}", file=name, line=lineno) from None
    return FlightLog(metadata=metadata, rows=rows)


def read_flight_log(path: str | Path) -> FlightLog:
    """Read a flight log CSV written by :class:`FlightLogWriter`."""
    p = Path(path)
    text = read_text(p, max_bytes=MAX_FLIGHT_LOG_BYTES, what="flight log",
                     error_type=FlightLogError)
    return parse_flight_log(text, str(p))


# --------------------------------------------------------------------------- summary

@dataclass(frozen=True)
class ErrorStats:
    """RMS and max of the tracking error (desired minus estimated), metres."""

    samples: int
    rms_n_m: float
    rms_e_m: float
    rms_d_m: float
    rms_3d_m: float
    max_n_m: float
    max_e_m: float
    max_d_m: float
    max_3d_m: float

    @staticmethod
    def of(errors: Sequence[tuple[float, float, float]]) -> ErrorStats:
        n = len(errors)
        if n == 0:
            nan = math.nan
            return ErrorStats(0, nan, nan, nan, nan, nan, nan, nan, nan)
        sn = se = sd = 0.0
        mn = me = md = m3 = 0.0
        for en, ee, ed in errors:
            sn += en * en
            se += ee * ee
            sd += ed * ed
            mn = max(mn, abs(en))
            me = max(me, abs(ee))
            md = max(md, abs(ed))
            m3 = max(m3, math.sqrt(en * en + ee * ee + ed * ed))
        return ErrorStats(n, math.sqrt(sn / n), math.sqrt(se / n), math.sqrt(sd / n),
                          math.sqrt((sn + se + sd) / n), mn, me, md, m3)


@dataclass(frozen=True)
class FlightSummary:
    """The flight's summary metrics (docs/contracts.md)."""

    controller: str
    tracking: ErrorStats          # phase == "track" only
    overall: ErrorStats           # takeoff, track, hold, land
    duration_s: float             # first to last row, vehicle time
    flight_duration_s: float      # first to last in-flight row, vehicle time
    peak_tilt_deg: float          # of the vehicle's attitude, in flight
    thrust_min_norm: float        # of the setpoint, in flight
    thrust_max_norm: float
    thrust_min_n: float
    thrust_max_n: float
    saturated_fraction: float     # of in-flight rows
    phases: dict[str, int] = field(default_factory=dict)   # rows per phase

    def to_dict(self) -> dict[str, Any]:
        return asdict(self)

    def format(self) -> str:
        """A short human-readable block (what ``ibsmc-fly`` prints)."""
        t, o = self.tracking, self.overall
        lines = [
            f"controller {self.controller}: flight {self.flight_duration_s:.1f} s "
            f"(log {self.duration_s:.1f} s), peak tilt {self.peak_tilt_deg:.1f} deg, "
            f"thrust {self.thrust_min_norm:.3f}..{self.thrust_max_norm:.3f} "
            f"({self.thrust_min_n:.2f}..{self.thrust_max_n:.2f} N), "
            f"saturated {100 * self.saturated_fraction:.1f} %",
            "error (desired - estimate) [m]     N       E       D      3-D",
            f"  tracking RMS ({t.samples:5d} rows) {t.rms_n_m:7.3f} {t.rms_e_m:7.3f} "
            f"{t.rms_d_m:7.3f} {t.rms_3d_m:7.3f}",
            f"  tracking max                  {t.max_n_m:7.3f} {t.max_e_m:7.3f} "
            f"{t.max_d_m:7.3f} {t.max_3d_m:7.3f}",
            f"  overall  RMS ({o.samples:5d} rows) {o.rms_n_m:7.3f} {o.rms_e_m:7.3f} "
            f"{o.rms_d_m:7.3f} {o.rms_3d_m:7.3f}",
            f"  overall  max                  {o.max_n_m:7.3f} {o.max_e_m:7.3f} "
            f"{o.max_d_m:7.3f} {o.max_3d_m:7.3f}",
        ]
        return "\n".join(lines)


def _error(row: Mapping[str, Any]) -> tuple[float, float, float]:
    return (float(row["north_d_m"]) - float(row["north_m"]),
            float(row["east_d_m"]) - float(row["east_m"]),
            float(row["down_d_m"]) - float(row["down_m"]))


def _finite(*values: float) -> bool:
    return all(math.isfinite(v) for v in values)


class _ErrorAcc:
    """Running sums and maxima of errors: the same numbers as :meth:`ErrorStats.of`."""

    __slots__ = ("n", "sn", "se", "sd", "mn", "me", "md", "m3")

    def __init__(self) -> None:
        self.n = 0
        self.sn = self.se = self.sd = 0.0
        self.mn = self.me = self.md = self.m3 = 0.0

    def add(self, en: float, ee: float, ed: float) -> None:
        self.n += 1
        self.sn += en * en
        self.se += ee * ee
        self.sd += ed * ed
        self.mn = max(self.mn, abs(en))
        self.me = max(self.me, abs(ee))
        self.md = max(self.md, abs(ed))
        self.m3 = max(self.m3, math.sqrt(en * en + ee * ee + ed * ed))

    def stats(self) -> ErrorStats:
        n = self.n
        if n == 0:
            nan = math.nan
            return ErrorStats(0, nan, nan, nan, nan, nan, nan, nan, nan)
        return ErrorStats(n, math.sqrt(self.sn / n), math.sqrt(self.se / n),
                          math.sqrt(self.sd / n), math.sqrt((self.sn + self.se + self.sd) / n),
                          self.mn, self.me, self.md, self.m3)


class SummaryAccumulator:
    """:func:`summarize` one row at a time, in constant memory (a flight of any length
    keeps no rows: ``ibsmc-fly`` feeds each row as it is written)."""

    def __init__(self) -> None:
        self.rows = 0
        self._track = _ErrorAcc()
        self._overall = _ErrorAcc()
        self._phases: dict[str, int] = {}
        self._t_first = self._t_last = math.nan
        self._f_first = self._f_last = math.nan
        self._peak_tilt = 0.0
        self._thr = [math.nan, math.nan, math.nan, math.nan]   # min, max, min N, max N
        self._saturated = 0
        self._controller = ""

    def __len__(self) -> int:
        return self.rows

    def add(self, row: Mapping[str, Any]) -> None:
        self.rows += 1
        phase = str(row["phase"])
        self._phases[phase] = self._phases.get(phase, 0) + 1
        t = float(row["time_s"])
        if math.isfinite(t):
            self._t_first = t if math.isnan(self._t_first) else self._t_first
            self._t_last = t
        self._controller = self._controller or str(row.get("controller") or "")
        if phase not in FLIGHT_PHASES:
            return
        if math.isfinite(t):
            self._f_first = t if math.isnan(self._f_first) else self._f_first
            self._f_last = t
        err = _error(row)
        if _finite(*err):
            self._overall.add(*err)
            if phase == TRACK_PHASE:
                self._track.add(*err)
        roll, pitch = float(row["roll_rad"]), float(row["pitch_rad"])
        if _finite(roll, pitch):
            c = max(-1.0, min(1.0, math.cos(roll) * math.cos(pitch)))
            self._peak_tilt = max(self._peak_tilt, math.degrees(math.acos(c)))
        thr = self._thr
        for k, key in ((0, "thrust_sp_norm"), (2, "thrust_sp_n")):
            x = float(row[key])
            if math.isfinite(x):
                thr[k] = x if math.isnan(thr[k]) else min(thr[k], x)
                thr[k + 1] = x if math.isnan(thr[k + 1]) else max(thr[k + 1], x)
        if int(row.get("saturated") or 0) > 0:
            self._saturated += 1

    def result(self) -> FlightSummary:
        n_flight = self._overall.n
        t_first, f_first = self._t_first, self._f_first
        return FlightSummary(
            controller=self._controller,
            tracking=self._track.stats(),
            overall=self._overall.stats(),
            duration_s=(self._t_last - t_first) if math.isfinite(t_first) else 0.0,
            flight_duration_s=(self._f_last - f_first) if math.isfinite(f_first) else 0.0,
            peak_tilt_deg=self._peak_tilt,
            thrust_min_norm=self._thr[0],
            thrust_max_norm=self._thr[1],
            thrust_min_n=self._thr[2],
            thrust_max_n=self._thr[3],
            saturated_fraction=self._saturated / n_flight if n_flight else 0.0,
            phases=dict(self._phases),
        )


def summarize(rows: Iterable[Mapping[str, Any]]) -> FlightSummary:
    """Summary metrics of a flight log's rows (as read by :func:`read_flight_log`,
    or as written: mappings from column name to value)."""
    acc = SummaryAccumulator()
    for row in rows:
        acc.add(row)
    return acc.result()
