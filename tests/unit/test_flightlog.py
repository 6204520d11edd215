"""The flight log: columns exactly as the contract, flushed, readable after a crash, summary."""

from __future__ import annotations

import json
import math
import re
import time
from pathlib import Path

import pytest

from ibsmc_offboard.flightlog import (
    COLUMNS,
    FlightLogError,
    FlightLogWriter,
    _format,
    _format_row,
    parse_flight_log,
    read_flight_log,
    summarize,
)

ROOT = Path(__file__).resolve().parents[2]


def contract_columns() -> list[str]:
    """The column list as docs/contracts.md writes it (the seam with the report)."""
    text = (ROOT / "docs" / "contracts.md").read_text()
    section = text.split("## flight log CSV", 1)[1].split("\n## ", 1)[0]
    names: list[str] = []
    for line in section.splitlines():
        if line.startswith("    "):       # the indented column block
            names += [n.strip() for n in line.strip().split(",") if n.strip()]
    return names


def test_columns_are_the_contracts() -> None:
    assert list(COLUMNS) == contract_columns()
    assert len(set(COLUMNS)) == len(COLUMNS)


def row(t: float, phase: str, err: tuple[float, float, float] = (0.0, 0.0, 0.0),
        roll: float = 0.0, pitch: float = 0.0, thrust: float = 0.5) -> dict[str, object]:
    r: dict[str, object] = {c: 0.0 for c in COLUMNS}
    r.update({"time_s": t, "time_boot_ms": int(t * 1000), "phase": phase,
              "waypoint_index": 1, "north_d_m": 1.0 + err[0], "east_d_m": 2.0 + err[1],
              "down_d_m": -5.0 + err[2], "north_m": 1.0, "east_m": 2.0, "down_m": -5.0,
              "roll_rad": roll, "pitch_rad": pitch, "thrust_sp_norm": thrust,
              "thrust_sp_n": thrust * 9.81, "saturated": False, "controller": "ibsmc"})
    return r


def test_roundtrip_with_metadata(tmp_path: Path) -> None:
    path = tmp_path / "f.csv"
    meta = {"mission": "stadium", "origin": {"lat_deg": 24.9683}, "gains": {"A": [1, 2, 3]}}
    with FlightLogWriter(path, meta) as w:
        w.write(row(1.0, "preflight"))
        w.write(row(1.02, "track", (0.1, -0.2, 0.05)))
    first = path.read_text().splitlines()[0]
    assert first.startswith("# ")
    assert json.loads(first[2:])["mission"] == "stadium"
    log = read_flight_log(path)
    assert log.metadata["gains"] == {"A": [1, 2, 3]}
    assert len(log.rows) == 2
    r = log.rows[1]
    assert r["phase"] == "track" and r["controller"] == "ibsmc"
    assert r["time_boot_ms"] == 1020 and isinstance(r["time_boot_ms"], int)
    assert r["north_d_m"] - r["north_m"] == pytest.approx(0.1)
    assert r["saturated"] == 0


def test_unknown_column_is_an_error(tmp_path: Path) -> None:
    with FlightLogWriter(tmp_path / "f.csv", {}) as w, pytest.raises(KeyError):
        w.write({"north_m": 1.0, "nort_d_m": 2.0})


def test_flushed_so_a_crash_leaves_a_readable_log(tmp_path: Path) -> None:
    path = tmp_path / "f.csv"
    w = FlightLogWriter(path, {"m": 1}, flush_period_s=0.05).open()
    for i in range(50):
        w.write(row(i * 0.02, "track"))
    time.sleep(0.06)
    w.write(row(1.0, "track"))          # this write passes the flush period: flushed
    # the process "crashes" here: no close(); another reader opens the file
    log = read_flight_log(path)
    assert len(log.rows) == 51
    w.close()


def test_truncated_last_line_is_dropped_but_bad_middle_is_an_error(tmp_path: Path) -> None:
    path = tmp_path / "f.csv"
    with FlightLogWriter(path, {}) as w:
        for i in range(3):
            w.write(row(i, "track"))
    text = path.read_text()
    cut = text[: len(text) - 40]        # a crash in the middle of the last row
    assert len(parse_flight_log(cut).rows) == 2
    lines = text.splitlines(keepends=True)
    lines[3] = "1,2,3\n"
    with pytest.raises(FlightLogError, match=r":4: row has 3 fields"):
        parse_flight_log("".join(lines), "x.csv")


@pytest.mark.parametrize("text, why", [
    ("", "first line"),
    ("time_s,phase\n", "first line"),
    ("# [1]\n", "JSON object"),
    ("# {bad\n", "not JSON"),
    ("# {}\ntime_s,phase\n", "header"),
])
def test_not_a_flight_log(text: str, why: str) -> None:
    with pytest.raises(FlightLogError, match=why):
        parse_flight_log(text, "x.csv")


def test_missing_file_is_one_clear_error(tmp_path: Path) -> None:
    with pytest.raises(FlightLogError, match="cannot read"):
        read_flight_log(tmp_path / "nope.csv")


def test_summary_metrics() -> None:
    rows = [row(0.0, "preflight", (9.0, 9.0, 9.0)),          # not in flight: ignored
            row(1.0, "takeoff", (0.0, 0.0, 0.4)),
            row(2.0, "track", (0.3, 0.0, 0.0), roll=math.radians(10), thrust=0.4),
            row(3.0, "track", (0.0, -0.4, 0.0), pitch=math.radians(-20), thrust=0.7),
            row(4.0, "land", (0.0, 0.0, -0.1)),
            row(5.0, "landed", (5.0, 0.0, 0.0), thrust=0.0)]
    s = summarize(rows)
    t = s.tracking
    assert t.samples == 2
    assert t.rms_n_m == pytest.approx(math.sqrt(0.09 / 2))
    assert t.rms_e_m == pytest.approx(math.sqrt(0.16 / 2))
    assert t.rms_d_m == pytest.approx(0.0)
    assert t.rms_3d_m == pytest.approx(math.sqrt(0.25 / 2))
    assert t.max_3d_m == pytest.approx(0.4)
    o = s.overall
    assert o.samples == 4
    assert o.max_d_m == pytest.approx(0.4)
    assert o.rms_3d_m == pytest.approx(math.sqrt((0.16 + 0.09 + 0.16 + 0.01) / 4))
    assert s.duration_s == pytest.approx(5.0)
    assert s.flight_duration_s == pytest.approx(3.0)
    assert s.peak_tilt_deg == pytest.approx(20.0)
    assert (s.thrust_min_norm, s.thrust_max_norm) == (pytest.approx(0.4), pytest.approx(0.7))
    assert s.phases == {"preflight": 1, "takeoff": 1, "track": 2, "land": 1, "landed": 1}
    text = s.format()
    assert "tracking RMS" in text and re.search(r"0\.354\s*$", text.splitlines()[2])


def test_summary_of_read_rows_equals_summary_of_written(tmp_path: Path) -> None:
    rows = [row(i * 0.02, "track", (0.01 * i, -0.02, 0.005 * (i % 3))) for i in range(20)]
    path = tmp_path / "f.csv"
    with FlightLogWriter(path, {}) as w:
        for r in rows:
            w.write(r)
    a = summarize(rows)
    b = summarize(read_flight_log(path).rows)
    assert b.tracking.rms_3d_m == pytest.approx(a.tracking.rms_3d_m, abs=1e-6)
    assert b.tracking.max_3d_m == pytest.approx(a.tracking.max_3d_m, abs=1e-6)


def test_a_write_error_is_kept_not_raised_and_the_rest_goes_to_a_second_log(tmp_path):
    """A full disk mid-flight: no exception reaches the flight; the error is told once;
    the rows wait (bounded) and go to LOG.rest.csv at close if the disk takes them."""
    import errno

    from ibsmc_offboard.flightlog import FlightLogWriter

    errors: list[OSError] = []
    path = tmp_path / "f.csv"
    w = FlightLogWriter(path, {"type": "ibsmc-flight-log"}, flush_period_s=0.0,
                        on_error=errors.append, max_buffered_rows=5).open()
    w.write({"time_s": 0.0, "phase": "track"})
    real = w._writer

    class FullDisk:
        def writerows(self, rows):
            raise OSError(errno.ENOSPC, "No space left on device")
    w._writer = FullDisk()
    for i in range(1, 8):
        w.write({"time_s": float(i), "phase": "track"})   # never raises
    assert len(errors) == 1 and w.error is not None
    w._writer = real
    w.close()
    assert w.rows_lost == 2 and not w.complete           # 7 rows after the error, 5 kept
    rest = read_flight_log(w.rest_path)
    assert [r["time_s"] for r in rest.rows] == [3.0, 4.0, 5.0, 6.0, 7.0]
    assert [r["time_s"] for r in read_flight_log(path).rows] == [0.0]


def test_row_formatting_is_the_plain_format_of_every_value() -> None:
    """_format_row's fixed-point shortcut writes exactly what ``_format`` (``repr(round(v,
    6))``) writes: random doubles of every size and bit pattern, values a half-unit from
    a rounding step, the boundaries of the shortcut (1e-4, 1e9), zeros, signs, specials."""
    import random
    import struct

    rnd = random.Random(11)
    values: list[object] = [0.0, -0.0, 1e-4, -1e-4, 1.00005e-4, 9.9995e-5, 5e-5, 4.99999e-5,
                            5e-7, -5e-7, 1.5e-6, 2.5e-6, 1e9, -1e9, 999999999.9999996,
                            -999999999.9999996, 123456789.123456, 1e300, math.inf, -math.inf,
                            math.nan, 0.1, 1 / 3, -2 / 3, 1.0000005, 2.0, -3.0, None, True,
                            False, 7, "track"]
    for _ in range(100_000):
        values.append(rnd.choice((-1.0, 1.0)) * 10.0 ** rnd.uniform(-10.0, 10.0))
        values.append(round(rnd.uniform(-100.0, 100.0), rnd.randint(0, 8)))
        values.append(rnd.randint(-10**8, 10**8) / 1e6 + rnd.choice((0.0, 5e-7, -5e-7)))
        values.append(struct.unpack("d", struct.pack("Q", rnd.getrandbits(64)))[0])
    assert _format_row(values) == [_format(v) for v in values]
    assert _format_row([12.5, 1e-5, 3.0]) == ["12.5", "1e-05", "3.0"]


def test_a_header_made_later_comes_first_and_keeps_every_row(tmp_path: Path) -> None:
    # --gains auto designs after the log opened: the header waits for the design
    path = tmp_path / "f.csv"
    w = FlightLogWriter(path, {"m": 1}, flush_period_s=0.0, header_later=True).open()
    for i in range(5):
        w.write(row(i * 0.02, "preflight"))
    assert path.read_text() == ""                  # nothing before the header
    w.write_header({"gain_design": {"xy": {"A": 2.25}}})
    w.write(row(0.1, "preflight"))
    log = read_flight_log(path)
    assert log.metadata == {"m": 1, "gain_design": {"xy": {"A": 2.25}}}
    assert len(log.rows) == 6
    with pytest.raises(RuntimeError):
        w.write_header({})
    w.close()
    # never given: close writes the header as it is, with the rows
    path2 = tmp_path / "g.csv"
    w2 = FlightLogWriter(path2, {"m": 2}, header_later=True).open()
    w2.write(row(0.0, "preflight"))
    w2.close()
    log2 = read_flight_log(path2)
    assert log2.metadata == {"m": 2} and len(log2.rows) == 1
