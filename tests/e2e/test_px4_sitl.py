"""The end-to-end flights against a real PX4 SITL, opt in: ``-m px4_sitl`` with
``IBSMC_PX4_SITL`` naming a PX4 SITL build (``PX4-Autopilot/build/px4_sitl_default``,
PX4 v1.15, run as the SIH quadrotor; docs/px4_sitl.md). Without it every test here is
skipped saying so (no PX4 build is part of this project's set-up).

Each test starts its own PX4 instance (``px4 -d -i N``: ports 14580+N / 14540+N) with the
parameters scripts/px4_sitl.sh sets, and flies what the mock's end-to-end tests fly:
the hover with the IB-SMC and with PX4's own P-PID (``--controller px4``), its ULog read
back by the report, and the MAVSDK 4.x takeoff script.
"""

from __future__ import annotations

import os
import socket
import subprocess
import sys
import time
from collections.abc import Iterator
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[2]
BUILD = os.environ.get("IBSMC_PX4_SITL", "")
PARAMS = (("COM_RC_IN_MODE", "4"), ("NAV_DLL_ACT", "0"), ("COM_OBL_RC_ACT", "5"))

pytestmark = [
    pytest.mark.e2e, pytest.mark.px4_sitl,
    pytest.mark.skipif(not BUILD or not (Path(BUILD) / "bin" / "px4").exists(),
                       reason="PX4 SITL not present: set IBSMC_PX4_SITL to a PX4 v1.15 "
                              "build/px4_sitl_default (docs/px4_sitl.md) and run -m px4_sitl"),
]


def port_bound(port: int) -> bool:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        try:
            s.bind(("127.0.0.1", port))
        except OSError:
            return True
    return False


@pytest.fixture()
def px4(request: pytest.FixtureRequest, tmp_path: Path) -> Iterator[int]:
    """A PX4 SITL (SIH quadrotor) on its own instance; yields the offboard client port."""
    instance = 3 + int(os.environ.get("PYTEST_XDIST_WORKER", "gw0").lstrip("gw") or 0)
    bin_dir = Path(BUILD) / "bin"
    log = open(tmp_path / "px4.log", "w")  # noqa: SIM115
    proc = subprocess.Popen([str(bin_dir / "px4"), "-d", "-i", str(instance)],
                            stdout=log, stderr=subprocess.STDOUT, stdin=subprocess.DEVNULL,
                            env=dict(os.environ, PX4_SIM_MODEL="sihsim_quadx",
                                     HEADLESS="1"))
    try:
        end = time.monotonic() + 60
        while not port_bound(14580 + instance):
            assert proc.poll() is None, (tmp_path / "px4.log").read_text()[-2000:]
            assert time.monotonic() < end, "PX4 SITL did not open its offboard port"
            time.sleep(0.5)
        for name, value in PARAMS:
            subprocess.run([str(bin_dir / "px4-param"), "--instance", str(instance), "set",
                            name, value], check=True, capture_output=True, timeout=30)
        time.sleep(5.0)              # the EKF's origin and a GPS-quality estimate
        yield 14540 + instance
    finally:
        proc.send_signal(2)
        try:
            proc.wait(timeout=20)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait()
        log.close()


def fly(tmp_path: Path, port: int, *args: str) -> subprocess.CompletedProcess[str]:
    return subprocess.run([sys.executable, "-m", "ibsmc_offboard.cli.fly",
                           str(ROOT / "missions" / "hover.yaml"), "--connect",
                           f"udp://:{port}", "--log", str(tmp_path / "fly.csv"),
                           "--ulog", str(tmp_path / "fly.ulg"), "--summary-json",
                           str(tmp_path / "fly.json"), "--timeout", "120", *args],
                          capture_output=True, text=True, timeout=300, cwd=ROOT)


@pytest.mark.parametrize("controller", ["ibsmc", "px4"])
def test_hover_against_px4_sitl(px4: int, tmp_path: Path, controller: str) -> None:
    from ibsmc_offboard.report import load_flight

    r = fly(tmp_path, px4, "--controller", controller)
    assert r.returncode == 0, r.stderr[-3000:]
    csv_flight, ulog_flight = load_flight(tmp_path / "fly.csv"), load_flight(tmp_path / "fly.ulg")
    assert csv_flight.summary.tracking.rms_3d_m < 0.3
    assert abs(csv_flight.summary.tracking.rms_3d_m - ulog_flight.summary.tracking.rms_3d_m) \
        < 1e-5


def test_mavsdk4_takeoff_and_land_against_px4_sitl(px4: int) -> None:
    r = subprocess.run([sys.executable, str(ROOT / "examples" / "mavsdk4_takeoff_and_land.py"),
                        f"udpin://0.0.0.0:{px4}"], capture_output=True, text=True,
                       timeout=180, cwd=ROOT)
    assert r.returncode == 0 and "-- Landed and disarmed" in r.stdout, r.stdout + r.stderr
