"""Both MAVSDK-Python generations fly the mock, as real processes over UDP.

* 3.x (gRPC ``System()``): the project's equivalents of MAVSDK-Python's published
  ``takeoff_and_land.py`` and ``offboard_position_ned.py`` (examples/mavsdk3/: the
  published files are not in the wheel, and code from elsewhere is not copied), run with
  ``mavsdk>=3,<4`` from ``.venv-mavsdk3`` (``make venv-mavsdk3``, part of ``make test``);
  only the URL (and the waits, divided by the mock's speed) differ from the published ones.
* 4.x (the native binding, this venv): examples/mavsdk4_takeoff_and_land.py.

Judged on the mock's ground truth. PX4's behaviour the mock must show (PX4 SITL with its
simulated GPS: the mock's default ``--gps-noise sitl``): the takeoff reaches
``MIS_TAKEOFF_ALT`` (2.5 m) within 0.25 m and holds it; the hover in Hold stays within
centimetres horizontally (RMS < 6 cm, max < 15 cm about its mean; PX4 SensorGpsSim's GPS
error is about 2.5 cm per axis).
"""

from __future__ import annotations

import csv
import math
import subprocess
import sys
import time
from pathlib import Path

import pytest
from _mockproc import mock_process

ROOT = Path(__file__).resolve().parents[2]
VENV3 = ROOT / ".venv-mavsdk3" / "bin" / "python"
SPEED = 5.0
#: the scripts' waits are wall time: divided by less than the mock's speed, so that a mock
#: slowed by a busy host (it gives way rather than run ahead) still hovers long enough
TIME_SCALE = 2.5
MIS_TAKEOFF_ALT_M = 2.5      # PX4 navigator_params.c default

pytestmark = pytest.mark.e2e


def truth(path: Path) -> list[dict[str, float | str]]:
    with open(path, encoding="utf-8", newline="") as f:
        return [{k: (v if k == "mode" else float(v)) for k, v in r.items()}
                for r in csv.DictReader(f) if r.get("armed") not in (None, "")]


def wait_disarmed(path: Path, timeout_s: float) -> list[dict[str, float | str]]:
    """The truth rows once the vehicle armed and disarmed again (bounded wall time)."""
    end = time.monotonic() + timeout_s
    while time.monotonic() < end:
        rows = truth(path) if path.exists() else []
        armed = [i for i, r in enumerate(rows) if r["armed"] == 1.0]
        if armed and any(r["armed"] == 0.0 for r in rows[armed[-1]:]):
            return rows
        time.sleep(0.2)
    raise AssertionError(f"the vehicle did not land and disarm in {timeout_s} s")


def run_script(python: Path | str, script: Path, port: int, timeout_s: float = 90.0) -> str:
    r = subprocess.run([str(python), "-W", "ignore", str(script), f"udpin://0.0.0.0:{port}",
                        "--time-scale", str(TIME_SCALE)], capture_output=True, text=True,
                       timeout=timeout_s, cwd=ROOT)
    assert r.returncode == 0, r.stdout + r.stderr
    return r.stdout


def check_takeoff_and_hover(rows: list[dict[str, float | str]]) -> tuple[float, float]:
    took_off = [i for i, r in enumerate(rows) if r["mode"] == "AUTO.TAKEOFF"]
    assert took_off, "never in Takeoff"
    hold = [r for r in rows[took_off[-1]:] if r["mode"] == "AUTO.LOITER" and r["armed"] == 1.0]
    assert hold, "never in Hold after the takeoff"
    t0 = float(hold[0]["time_s"])
    settled = [r for r in hold if float(r["time_s"]) > t0 + 2.0]   # the climb has ended
    assert len(settled) >= 50, f"{len(settled)} settled Hold rows (50 Hz): hover too short"
    heights = [-float(r["down_m"]) for r in settled]
    peak = max(-float(r["down_m"]) for r in rows)
    assert abs(peak - MIS_TAKEOFF_ALT_M) < 0.25, peak
    assert all(abs(h - MIS_TAKEOFF_ALT_M) < 0.25 for h in heights), (min(heights), max(heights))
    n0 = sum(float(r["north_m"]) for r in settled) / len(settled)
    e0 = sum(float(r["east_m"]) for r in settled) / len(settled)
    dist = [math.hypot(float(r["north_m"]) - n0, float(r["east_m"]) - e0) for r in settled]
    drift, rms = max(dist), math.sqrt(sum(d * d for d in dist) / len(dist))
    # PX4 SITL holds within centimetres (its GPS error is ~2.5 cm per axis); the mock's old
    # M8N-level estimate wandered 0.3-0.55 m
    assert drift < 0.15 and rms < 0.06, (drift, rms)
    print(f"\n[takeoff] peak {peak:.3f} m (MIS_TAKEOFF_ALT {MIS_TAKEOFF_ALT_M}), hover "
          f"{min(heights):.3f}-{max(heights):.3f} m, horizontal: max {drift:.3f} m, RMS "
          f"{rms:.3f} m about its mean")
    return peak, drift


@pytest.fixture()
def venv3() -> Path:
    if not VENV3.exists():
        pytest.skip("no .venv-mavsdk3: run 'make venv-mavsdk3' (MAVSDK-Python 3.x in a venv "
                    "of its own; make test makes it)")
    return VENV3


def test_mavsdk3_takeoff_and_land_example(tmp_path: Path, venv3: Path) -> None:
    path = tmp_path / "truth.csv"
    with mock_process(tmp_path, 0, SPEED, "--truth", str(path), "--truth-rate", "50") as m:
        out = run_script(venv3, ROOT / "examples" / "mavsdk3" / "takeoff_and_land.py",
                         m.client_port)
        rows = wait_disarmed(path, 60)
    assert "-- Landing" in out and "Using minimum takeoff altitude: 2.50 m" in out
    check_takeoff_and_hover(rows)
    assert abs(float(rows[-1]["down_m"])) < 0.1         # on the ground


def test_mavsdk3_offboard_position_ned_example(tmp_path: Path, venv3: Path) -> None:
    path = tmp_path / "truth.csv"
    with mock_process(tmp_path, 1, SPEED, "--truth", str(path), "--truth-rate", "50") as m:
        out = run_script(venv3, ROOT / "examples" / "mavsdk3" / "offboard_position_ned.py",
                         m.client_port)
    assert "Starting offboard mode failed" not in out and "-- Stopping offboard" in out
    rows = [r for r in truth(path) if r["mode"] == "OFFBOARD"]

    def closest(n: float, e: float, d: float) -> float:
        return min(math.dist((n, e, d), (float(r["north_m"]), float(r["east_m"]),
                                         float(r["down_m"]))) for r in rows)

    for point in ((0.0, 0.0, -5.0), (5.0, 0.0, -5.0), (5.0, 10.0, -5.0)):
        assert closest(*point) < 0.3, point
    assert closest(0.0, 10.0, 0.0) < 0.5                # back down at the last setpoint


def test_mavsdk4_native_takeoff_and_land(tmp_path: Path) -> None:
    path = tmp_path / "truth.csv"
    with mock_process(tmp_path, 2, SPEED, "--truth", str(path), "--truth-rate", "50") as m:
        out = run_script(sys.executable, ROOT / "examples" / "mavsdk4_takeoff_and_land.py",
                         m.client_port)
        rows = wait_disarmed(path, 30)
    assert "-- Landed and disarmed" in out
    check_takeoff_and_hover(rows)
