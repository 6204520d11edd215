"""A full disk under ``ibsmc-sim --truth`` and ``ibsmc-gcs --record`` (issue 26): one clear
line when it happens, the rows written before kept whole, the simulation and the ground
station going on to their end, and a closing line saying what was kept (exit 6, as
ibsmc-fly's flight log). The disk is made full for one process by RLIMIT_FSIZE (a write
past the limit fails with EFBIG), as the flight log's own test does
(tests/e2e/test_flight_failsafe.py), and by /dev/full (ENOSPC) for the writer itself.
"""

from __future__ import annotations

import csv
import os
import resource
import subprocess
import sys
from pathlib import Path

import pytest
from _mockproc import mock_process
from _reactions import observe
from _relrig import LOCAL, free_udp_port

from ibsmc_offboard.fileio import LineFile
from ibsmc_offboard.gcs import TelemetryRecorder
from sitl_mock import cli as sim_cli

ROOT = Path(__file__).resolve().parents[2]
BIN = Path(sys.executable).parent


def _limited(limit: int):  # type: ignore[no-untyped-def]
    def set_limit() -> None:
        resource.setrlimit(resource.RLIMIT_FSIZE, (limit, limit))
    return set_limit


def _whole_csv_rows(path: Path) -> list[dict[str, str]]:
    text = path.read_text()
    assert text.endswith("\n"), "the last row is cut"
    lines = [ln for ln in text.splitlines() if not ln.startswith("#")]
    rows = list(csv.DictReader(lines))
    n = len(rows[0])
    assert all(len(r) == n and None not in r.values() for r in rows)
    return rows


def test_line_file_on_a_full_device_keeps_nothing_and_never_raises() -> None:
    told: list[OSError] = []
    f = LineFile("/dev/full", on_error=told.append)
    for i in range(5):
        f.add(f"row {i}")
    f.flush()
    f.add("later")
    f.flush()
    f.close()
    assert len(told) == 1 and f.lines_kept == 0 and f.lines_lost == 6
    assert f.error is not None and f.error.errno == 28          # ENOSPC


def test_line_file_cut_mid_flush_keeps_the_whole_lines(tmp_path: Path) -> None:
    """RLIMIT_FSIZE of 1,000 bytes in a child: 30-byte lines, flushed in one write of 3 kB;
    the lines that fitted whole are kept, the file ends after the last of them."""
    path = tmp_path / "lines.txt"
    code = ("from ibsmc_offboard.fileio import LineFile\n"
            f"f = LineFile({str(path)!r})\n"
            "for i in range(100): f.add(f'{i:04d} ' + 'x' * 24)\n"
            "f.flush(); f.add('after'); f.close()\n"
            "print(f.lines_kept, f.lines_lost, f.error.errno)\n")
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                       timeout=30, preexec_fn=_limited(1000), cwd=ROOT)
    assert r.returncode == 0, r.stderr
    kept, lost, err = map(int, r.stdout.split())
    assert (kept, lost, err) == (33, 68, 27)                   # 33 x 30 B; EFBIG
    lines = path.read_text().splitlines(keepends=True)
    assert len(lines) == 33 and all(len(ln) == 30 for ln in lines)


def test_sim_truth_on_a_full_disk_keeps_its_rows_and_the_sim_runs_on(tmp_path: Path) -> None:
    truth = tmp_path / "truth.csv"
    limit = 20_000
    r = subprocess.run([str(BIN / "ibsmc-sim"), "--duration", "6", "--speed", "4", "--no-gcs",
                        "--offboard-port", "0", "--truth", str(truth), "--truth-rate", "500"],
                       capture_output=True, text=True, timeout=60,
                       preexec_fn=_limited(limit), cwd=ROOT)
    assert "Traceback" not in r.stderr
    assert r.returncode == 6, r.stderr
    assert r.stderr.count("cannot be written") == 1, r.stderr
    assert "the simulation goes on" in r.stderr
    assert "stopped at t=6.00 s" in r.stderr                 # ran to its end
    rows = _whole_csv_rows(truth)
    assert truth.stat().st_size <= limit and len(rows) > 50
    assert f"incomplete (File too large): {len(rows)} rows kept" in r.stderr
    assert float(rows[-1]["time_s"]) < 1.0
    observe("disk_truth", f"warned once; ran to t=6.00 s; {len(rows)} whole rows kept "
                          f"({truth.stat().st_size:,} B); exit {r.returncode}")


def test_gcs_record_on_a_full_disk_keeps_its_rows_and_the_view_runs_on(
        tmp_path: Path) -> None:
    record = tmp_path / "gcs.csv"
    limit = 8_000
    gport = free_udp_port()
    with mock_process(tmp_path, 24, 5.0, "--gcs-remote-port", str(gport)):
        r = subprocess.run([str(BIN / "ibsmc-gcs"), "--connect", f"udp://{LOCAL}:{gport}",
                            "--record", str(record), "--record-rate", "100",
                            "--duration", "4", "--timeout", "20"],
                           capture_output=True, text=True, timeout=90,
                           preexec_fn=_limited(limit), cwd=ROOT,
                           env=dict(os.environ, PYTHONUNBUFFERED="1"))
    assert "Traceback" not in r.stderr
    assert r.returncode == 6, (r.stdout[-500:], r.stderr)
    assert r.stderr.count("cannot be written") == 1, r.stderr
    assert "the ground station goes on" in r.stderr
    rows = _whole_csv_rows(record)
    assert record.stat().st_size <= limit and len(rows) >= 5
    assert f"incomplete (File too large): {len(rows)} rows kept" in r.stderr
    # the plain view (stdout is a pipe: one status line a second) went on to --duration
    assert len([ln for ln in r.stdout.splitlines() if ln.strip()]) >= 3, r.stdout
    observe("disk_record", f"warned once; the view ran its 4 s; {len(rows)} whole rows kept "
                           f"({record.stat().st_size:,} B); exit {r.returncode}")


def test_recorder_says_so_once_and_never_raises(tmp_path: Path) -> None:
    told: list[str] = []
    rec = TelemetryRecorder(tmp_path / "ok.csv", {}, flush_period_s=0.0,
                            on_error=told.append)
    assert rec.incomplete() is None
    rec._file = LineFile("/dev/full", on_error=rec._failed)       # the disk fills
    for _ in range(3):
        rec.write({"mode": "OFFBOARD"})
    rec.close()
    assert len(told) == 1 and "recording stops" in told[0]
    assert rec.incomplete() is not None and "3 lost" in str(rec.incomplete())


@pytest.mark.parametrize("host", ["999.1.1.1", "no-such-host.invalid"])
def test_sim_refuses_a_remote_host_that_does_not_resolve(host: str, capsys) -> None:
    code = sim_cli.main(["--remote-host", host, "--duration", "0.5", "--no-gcs",
                         "--offboard-port", "0"])
    err = capsys.readouterr()
    assert code == 3, err
    assert err.out == ""                                     # no ready line
    lines = err.err.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("ibsmc-sim: error: --remote-host: "
                                                   "cannot resolve"), lines
