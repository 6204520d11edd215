"""ibsmc-report: figures, metrics page and errors, on flight logs and on a ULog made here.

The ULog is written by a minimal writer in this file (header, 'F' formats, 'A'
subscriptions, 'D' data), independent of pyulog's own writer, so the reader is tested
against the file format and not against itself.
"""

from __future__ import annotations

import base64
import json
import math
import re
import subprocess
import sys
from collections.abc import Iterator, Sequence
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from ulog_writer import ULOG_OFFSET, ULogWriter, make_ulog

from ibsmc_offboard.cli.report import main as report_main
from ibsmc_offboard.flightlog import COLUMNS, FlightLogWriter, read_flight_log, summarize
from ibsmc_offboard.frames import euler_to_quat
from ibsmc_offboard.report import (
    FIGURES,
    ReportConfig,
    label_flights,
    load_flight,
    run,
)

FIG_KEYS = [k for k, _ in FIGURES]
VENV_BIN = Path(sys.executable).parent


# ------------------------------------------------------------------ synthetic flights


def _reference(t: float) -> tuple[str, tuple[float, float, float]]:
    """A little mission: 1 s preflight, 3 s climb to 5 m, a 4 x 4 m square, land."""
    if t < 1.0:
        return "preflight", (0.0, 0.0, 0.0)
    if t < 4.0:
        return "takeoff", (0.0, 0.0, -5.0 * (t - 1.0) / 3.0)
    if t < 12.0:
        s = (t - 4.0) / 2.0          # one side per 2 s
        side, f = int(s), s - int(s)
        corners = [(0, 0), (4, 0), (4, 4), (0, 4), (0, 0)]
        (n0, e0), (n1, e1) = corners[side], corners[side + 1]
        return "track", (n0 + f * (n1 - n0), e0 + f * (e1 - e0), -5.0)
    if t < 15.0:
        return "land", (0.0, 0.0, -5.0 + 5.0 * (t - 12.0) / 3.0)
    return "landed", (0.0, 0.0, 0.0)


def synthetic_rows(controller: str = "ibsmc", lag: float = 0.2,
                   duration_s: float = 16.0, rate_hz: float = 50.0) -> list[dict[str, Any]]:
    rows: list[dict[str, Any]] = []
    n = int(duration_s * rate_hz)
    rng = np.random.default_rng(3)
    for i in range(n):
        t = i / rate_hz
        phase, pd = _reference(t)
        _, pa = _reference(max(0.0, t - lag))   # the vehicle lags the reference
        noise = [float(x) for x in rng.normal(0.0, 0.01, 3)]
        p = [pa[k] + (noise[k] if phase not in ("preflight", "landed") else 0.0)
             for k in range(3)]
        roll, pitch, yaw = 0.05 * math.sin(t), -0.04 * math.cos(t), 0.1
        q = euler_to_quat(roll * 1.1, pitch * 1.1, yaw)
        row: dict[str, Any] = {c: 0.0 for c in COLUMNS}
        row.update({
            "time_s": t + 100.0, "time_boot_ms": int((t + 100.0) * 1000), "phase": phase,
            "waypoint_index": 0, "north_d_m": pd[0], "east_d_m": pd[1], "down_d_m": pd[2],
            "north_m": p[0], "east_m": p[1], "down_m": p[2],
            "roll_rad": roll, "pitch_rad": pitch, "yaw_rad": yaw,
            "roll_sp_rad": roll * 1.1, "pitch_sp_rad": pitch * 1.1, "yaw_sp_rad": yaw,
            "q_sp_w": q[0], "q_sp_x": q[1], "q_sp_y": q[2], "q_sp_z": q[3],
            "thrust_sp_norm": 0.5 + 0.05 * math.sin(2 * t),
            "thrust_sp_n": 4.9 + 0.5 * math.sin(2 * t), "hover_thrust_norm": 0.5,
            "saturated": 1 if i % 97 == 0 else 0, "controller": controller,
        })
        if phase == "preflight":
            for c in ("north_d_m", "east_d_m", "down_d_m"):
                row[c] = math.nan
        rows.append(row)
    return rows


def write_log(path: Path, rows: Sequence[dict[str, Any]], **meta: Any) -> Path:
    with FlightLogWriter(path, {"mission": "test_square", "version": "test", **meta}) as w:
        for r in rows:
            w.write(r)
    return path


@pytest.fixture(scope="module")
def flight_csv(tmp_path_factory: pytest.TempPathFactory) -> Path:
    return write_log(tmp_path_factory.mktemp("logs") / "ibsmc.csv", synthetic_rows())


@pytest.fixture(scope="module")
def baseline_csv(tmp_path_factory: pytest.TempPathFactory) -> Path:
    return write_log(tmp_path_factory.mktemp("logs") / "px4.csv",
                     synthetic_rows("px4", lag=0.6))


@pytest.fixture(scope="module")
def ulog_path(tmp_path_factory: pytest.TempPathFactory) -> Path:
    p = tmp_path_factory.mktemp("ulog") / "flight.ulg"
    p.write_bytes(make_ulog())
    return p


# ------------------------------------------------------------------------------ helpers


def _images_in(page: str) -> list[bytes]:
    return [base64.b64decode(m) for m in
            re.findall(r'src="data:image/png;base64,([A-Za-z0-9+/=]+)"', page)]


def _assert_report(out: Path, n_flights: int) -> dict[str, Any]:
    for key in FIG_KEYS:
        png = out / f"{key}.png"
        assert png.is_file(), key
        assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    page = (out / "report.html").read_text()
    images = _images_in(page)
    assert len(images) == len(FIG_KEYS)
    assert all(img[:8] == b"\x89PNG\r\n\x1a\n" for img in images)
    assert "<table>" in page and "RMS error 3-D" in page
    assert 'src="http' not in page and "<link" not in page and "<script" not in page
    metrics = json.loads((out / "metrics.json").read_text())
    assert len(metrics) == n_flights
    return metrics


def _same(a: Any, b: Any) -> None:
    """Equal, with NaN (None in JSON) equal to NaN."""
    if isinstance(a, dict):
        assert set(a) == set(b)
        for k in a:
            _same(a[k], b[k])
    elif isinstance(b, float) and math.isnan(b):
        assert a is None
    else:
        assert a == b


# -------------------------------------------------------------------------------- tests


@pytest.fixture(scope="module")
def single_report(flight_csv: Path, tmp_path_factory: pytest.TempPathFactory
                  ) -> tuple[Path, int, str]:
    out = tmp_path_factory.mktemp("single")
    import contextlib
    import io
    buf = io.StringIO()
    with contextlib.redirect_stdout(buf):
        code = report_main([str(flight_csv), "--out", str(out)])
    return out, code, buf.getvalue()


def test_flight_log_report_writes_every_figure_and_metrics_equal_summarize(
        flight_csv: Path, single_report: tuple[Path, int, str]) -> None:
    out, code, printed = single_report
    assert code == 0
    metrics = _assert_report(out, 1)
    expected = summarize(read_flight_log(flight_csv).rows)
    (label, got), = metrics.items()
    assert label == "IB-SMC"
    assert got.pop("file") == str(flight_csv)
    _same(got, expected.to_dict())
    # the printed table holds summarize()'s numbers
    assert f"{expected.tracking.rms_3d_m:.3f}" in printed
    assert f"{expected.overall.max_n_m:.3f}" in printed
    # and the numbers are right for this flight: a 0.2 s lag at 2 m/s along the square
    assert 0.3 < expected.tracking.rms_3d_m < 0.5
    assert expected.tracking.samples == 400


def test_two_flights_overlaid_and_side_by_side(flight_csv: Path, baseline_csv: Path,
                                               single_report: tuple[Path, int, str],
                                               tmp_path: Path) -> None:
    out = tmp_path / "cmp"
    result = run(ReportConfig(paths=(flight_csv, baseline_csv), out_dir=out, dpi=80))
    metrics = _assert_report(out, 2)
    assert list(metrics) == ["IB-SMC", "PX4 P-PID"]
    assert metrics["PX4 P-PID"]["tracking"]["rms_3d_m"] > metrics["IB-SMC"]["tracking"][
        "rms_3d_m"]
    page = result.html.read_text()
    assert "<th>IB-SMC</th><th>PX4 P-PID</th>" in page
    _same({k: v for k, v in metrics["PX4 P-PID"].items() if k != "file"},
          summarize(read_flight_log(baseline_csv).rows).to_dict())


def test_three_flights_ibsmc_p_pid_and_px4_mission(flight_csv: Path, baseline_csv: Path,
                                                    tmp_path: Path) -> None:
    mission = write_log(tmp_path / "mission.csv", synthetic_rows("px4-mission", lag=0.4))
    out = tmp_path / "three"
    result = run(ReportConfig(paths=(flight_csv, baseline_csv, mission), out_dir=out, dpi=60))
    metrics = _assert_report(out, 3)
    assert list(metrics) == ["IB-SMC", "PX4 P-PID", "PX4 mission"]
    assert "<th>IB-SMC</th><th>PX4 P-PID</th><th>PX4 mission</th>" in result.html.read_text()
    r = [metrics[k]["tracking"]["rms_3d_m"] for k in metrics]
    assert r[0] < r[2] < r[1]                    # lags 0.2, 0.4 and 0.6 s
    flights = [load_flight(flight_csv) for _ in range(3)]
    label_flights(flights)
    assert [f.label for f in flights] == ["IB-SMC (A)", "IB-SMC (B)", "IB-SMC (C)"]


def test_same_controller_twice_gets_distinct_labels(flight_csv: Path, tmp_path: Path) -> None:
    other = write_log(tmp_path / "again.csv", synthetic_rows(lag=0.3))
    flights = [load_flight(flight_csv), load_flight(other)]
    label_flights(flights)
    assert [f.label for f in flights] == ["IB-SMC (ibsmc.csv)", "IB-SMC (again.csv)"]
    flights = [load_flight(flight_csv), load_flight(flight_csv)]
    label_flights(flights)
    assert [f.label for f in flights] == ["IB-SMC (A)", "IB-SMC (B)"]
    label_flights(flights, ["tuned", "stock"])
    assert [f.label for f in flights] == ["tuned", "stock"]


def test_ulog_report_same_figures_and_known_errors(ulog_path: Path, tmp_path: Path) -> None:
    out = tmp_path / "u"
    assert report_main([str(ulog_path), "--out", str(out), "-q", "--dpi", "80"]) == 0
    metrics = _assert_report(out, 1)
    (m,) = metrics.values()
    tr = m["tracking"]
    assert tr["samples"] == 300                     # 6 s of OFFBOARD at 50 Hz
    for axis, off in zip(("n", "e", "d"), ULOG_OFFSET, strict=True):
        assert tr[f"rms_{axis}_m"] == pytest.approx(abs(off), abs=1e-5)
        assert tr[f"max_{axis}_m"] == pytest.approx(abs(off), abs=1e-5)
    assert tr["rms_3d_m"] == pytest.approx(math.hypot(*ULOG_OFFSET), abs=1e-5)
    assert m["overall"]["samples"] == 600
    assert m["phases"] == {"takeoff": 150, "track": 300, "land": 150}
    assert m["thrust_min_norm"] == pytest.approx(0.55, abs=1e-6)
    assert m["peak_tilt_deg"] == pytest.approx(math.degrees(0.1), abs=0.05)
    assert m["flight_duration_s"] == pytest.approx(11.98)


def test_ulog_rows_match_flight_log_columns_and_attitude(ulog_path: Path) -> None:
    f = load_flight(ulog_path)
    assert set(f.rows[0]) == set(COLUMNS)
    roll_sp = f.column("roll_sp_rad")
    roll = f.column("roll_rad")
    np.testing.assert_allclose(roll_sp, 1.2 * roll, atol=1e-5)
    assert f.metadata["setpoint_topic"] == "trajectory_setpoint"
    assert f.summary == summarize(f.rows)


def test_ulog_with_legacy_position_setpoint_topic(tmp_path: Path) -> None:
    p = tmp_path / "old.ulg"
    p.write_bytes(make_ulog(legacy_setpoint=True))
    f = load_flight(p)
    assert f.metadata["setpoint_topic"] == "vehicle_local_position_setpoint"
    assert f.summary.tracking.rms_n_m == pytest.approx(0.1, abs=1e-5)


def test_truncated_ulog_is_read_and_said(ulog_path: Path, tmp_path: Path) -> None:
    data = ulog_path.read_bytes()
    p = tmp_path / "cut.ulg"
    p.write_bytes(data[:-307])   # a few samples and half a message
    f = load_flight(p)
    assert f.notes and f.notes[0].startswith(f"{p}: ULog truncated")
    assert 590 <= len(f.rows) < 600
    assert not load_flight(ulog_path).notes


# ------------------------------------------------------------------------------ errors


def _bad_cases(tmp: Path, good: Path) -> Iterator[tuple[Path, str]]:
    text = good.read_text()
    lines = text.splitlines(keepends=True)

    p = tmp / "empty.csv"
    p.write_text("")
    yield p, "empty file"

    p = tmp / "missing.csv"
    yield p, "cannot read"

    p = tmp / "nocols.csv"
    header = lines[1].replace("north_m,", "")
    p.write_text(lines[0] + header + "".join(lines[2:5]))
    yield p, "missing north_m"

    p = tmp / "nonnumeric.csv"
    row = lines[10].split(",")
    row[7] = "abc"
    p.write_text("".join(lines[:10]) + ",".join(row) + "".join(lines[11:20]))
    yield p, ":11: bad value"

    p = tmp / "short_row.csv"
    p.write_text("".join(lines[:10]) + ",".join(lines[10].split(",")[:9]) + "\n"
                 + "".join(lines[11:20]))
    yield p, ":11: row has 9 fields"

    p = tmp / "headeronly.csv"
    p.write_text("".join(lines[:2]))
    yield p, "no data rows"

    p = tmp / "nometa.csv"
    p.write_text("".join(lines[1:]))
    yield p, "not a flight log"

    p = tmp / "notulog.ulg"
    p.write_text("this is not a ulog\n")
    yield p, "not a ULog"

    p = tmp / "binary.csv"
    p.write_bytes(b"\x00\xff\xfe" * 50)
    yield p, "not a text file"

    p = tmp / "badphase.csv"
    p.write_text("".join(lines[:5]) + lines[5].replace(",preflight,", ",cruise,", 1)
                 + "".join(lines[6:9]))
    yield p, ":6: unknown phase 'cruise'"

    w = ULogWriter()
    w.topic("vehicle_attitude", [("uint64_t", "timestamp"), ("float[4]", "q")])
    w.add("vehicle_attitude", 1, 1.0, 0.0, 0.0, 0.0)
    p = tmp / "nopos.ulg"
    p.write_bytes(w.to_bytes())
    yield p, "no vehicle_local_position"

    p = tmp / "nosp.ulg"
    w = ULogWriter()
    w.topic("vehicle_local_position", [("uint64_t", "timestamp"), ("float", "x"),
            ("float", "y"), ("float", "z"), ("float", "vx"), ("float", "vy"),
            ("float", "vz")])
    w.add("vehicle_local_position", 1, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0)
    p.write_bytes(w.to_bytes())
    yield p, "no position setpoint"

    p = tmp / "header.ulg"
    p.write_bytes(b"ULog\x01\x12\x35\x01\x00")
    yield p, "not a readable ULog"


def test_bad_logs_give_one_clear_line_and_exit_2(flight_csv: Path, tmp_path: Path,
                                                 capsys: pytest.CaptureFixture[str]) -> None:
    for path, expected in _bad_cases(tmp_path, flight_csv):
        code = report_main([str(path), "--out", str(tmp_path / "out")])
        captured = capsys.readouterr()
        lines = captured.err.strip().splitlines()
        assert code == 2, (path, captured.err)
        assert len(lines) == 1, (path, captured.err)
        assert str(path) in lines[0] and expected in lines[0], (path, lines[0])
        assert "Traceback" not in captured.err and captured.out == ""


def test_truncated_last_line_is_tolerated_and_said(flight_csv: Path, tmp_path: Path,
                                                   capsys: pytest.CaptureFixture[str]) -> None:
    text = flight_csv.read_text()
    cut = text[: text.rstrip("\n").rfind("\n") + 1] + text.rstrip("\n").splitlines()[-1][:40]
    p = tmp_path / "crashed.csv"
    p.write_text(cut)
    n_lines = len(cut.splitlines())
    assert report_main([str(p), "--out", str(tmp_path / "o"), "-q", "--dpi", "60"]) == 0
    err = capsys.readouterr().err
    assert f"{p}:{n_lines}: last line cut short" in err
    f = load_flight(p)
    assert len(f.rows) == n_lines - 3
    page = (tmp_path / "o" / "report.html").read_text()
    assert "last line cut short" in page


def test_installed_console_script(flight_csv: Path, tmp_path: Path) -> None:
    exe = VENV_BIN / "ibsmc-report"
    ok = subprocess.run([str(exe), str(flight_csv), "--out", str(tmp_path / "o"), "--dpi", "60"],
                        capture_output=True, text=True, timeout=60)
    assert ok.returncode == 0, ok.stderr
    assert "report.html" in ok.stdout
    bad = subprocess.run([str(exe), str(tmp_path / "nope.csv"), "--out", str(tmp_path)],
                         capture_output=True, text=True, timeout=60)
    assert bad.returncode == 2
    assert bad.stderr.strip().count("\n") == 0 and "nope.csv" in bad.stderr
