"""``ibsmc-fly`` as a user runs it: dry run, bad input, no vehicle (the installed script)."""

from __future__ import annotations

import json
import math
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[2]
FLY = Path(sys.executable).with_name("ibsmc-fly")
STADIUM = ROOT / "missions" / "stadium.yaml"
R_EARTH = 6_371_000.0


def fly(*args: str, timeout: float = 30.0) -> subprocess.CompletedProcess[str]:
    return subprocess.run([str(FLY), *args], capture_output=True, text=True, timeout=timeout,
                          cwd=ROOT)


def dms(d: int, m: int, s: float) -> float:
    return d + m / 60 + s / 3600


def px4_project(lat: float, lon: float, lat0: float, lon0: float) -> tuple[float, float]:
    """PX4's MapProjection::project (src/lib/geo/geo.cpp), written out independently."""
    la, lo, la0, lo0 = map(math.radians, (lat, lon, lat0, lon0))
    arg = max(-1.0, min(1.0, math.sin(la0) * math.sin(la)
                        + math.cos(la0) * math.cos(la) * math.cos(lo - lo0)))
    c = math.acos(arg)
    k = 1.0 if c == 0 else c / math.sin(c)
    x = k * (math.cos(la0) * math.sin(la) - math.sin(la0) * math.cos(la) * math.cos(lo - lo0))
    y = k * math.cos(la) * math.sin(lo - lo0)
    return x * R_EARTH, y * R_EARTH


# docs/math.md §7, the paper's section 4.2
P = {"P1": (dms(24, 58, 5.9), dms(121, 11, 25.2)), "P2": (dms(24, 58, 6.9), dms(121, 11, 24.4)),
     "P3": (dms(24, 58, 6.1), dms(121, 11, 23.8)), "P4": (dms(24, 58, 5.5), dms(121, 11, 24.5))}


def test_dry_run_projects_the_stadium_like_px4_about_p1() -> None:
    lat0, lon0 = P["P1"]
    r = fly(str(STADIUM), "--dry-run", "--origin", f"{lat0!r},{lon0!r},120.0")
    assert r.returncode == 0, r.stderr
    out = r.stdout.strip().splitlines()
    assert len(out) == 1                                   # one JSON object
    plan = json.loads(out[0])
    got = {w["name"]: w for w in plan["waypoints"]}
    for name in ("P2", "P3", "P4"):
        n, e = px4_project(*P[name], lat0, lon0)
        assert abs(got[name]["north_m"] - n) < 0.01, name
        assert abs(got[name]["east_m"] - e) < 0.01, name
        assert got[name]["down_m"] == pytest.approx(-5.0)
    # and docs/math.md §7's rounded figures
    assert (got["P2"]["north_m"], got["P2"]["east_m"]) == (pytest.approx(30.9, abs=0.05),
                                                           pytest.approx(-22.4, abs=0.05))
    assert (got["P3"]["north_m"], got["P3"]["east_m"]) == (pytest.approx(6.2, abs=0.05),
                                                           pytest.approx(-39.2, abs=0.05))
    assert (got["P4"]["north_m"], got["P4"]["east_m"]) == (pytest.approx(-12.4, abs=0.05),
                                                           pytest.approx(-19.6, abs=0.05))
    for key in ("duration_s", "peak_speed_m_s", "peak_accel_m_s2", "peak_tilt_deg"):
        assert plan[key] > 0


def test_dry_run_accepts_the_papers_dms_origin() -> None:
    r = fly(str(STADIUM), "--dry-run", "--origin", "24°58'05.9\"N,121°11'25.2\"E,120")
    assert r.returncode == 0, r.stderr
    p1 = json.loads(r.stdout)["waypoints"][0]
    assert abs(p1["north_m"]) < 1e-6 and abs(p1["east_m"]) < 1e-6


def one_line_error(r: subprocess.CompletedProcess[str], code: int, *needles: str) -> None:
    assert r.returncode == code, (r.returncode, r.stdout, r.stderr)
    assert "Traceback" not in r.stderr
    lines = [ln for ln in r.stderr.splitlines() if ln.strip()]
    assert len(lines) == 1, r.stderr
    for needle in needles:
        assert needle in lines[0], lines[0]


@pytest.mark.parametrize("url, needle", [
    ("udp//:14540", "scheme"),
    ("http://:14540", "unknown scheme"),
    ("udp://:99999", "outside"),
    ("udpout://:14540", "host is required"),
    ("tcp://127.0.0.1", "missing :port"),
    ("serial://", "device"),
])
def test_bad_urls_are_one_clear_error(url: str, needle: str) -> None:
    one_line_error(fly(str(STADIUM), "--connect", url), 2, url, needle)


def test_bad_mission_names_file_line_and_key(tmp_path: Path) -> None:
    bad = tmp_path / "bad.yaml"
    bad.write_text(STADIUM.read_text().replace("speed_m_s: 2.0", "sped_m_s: 2.0", 1))
    one_line_error(fly(str(bad), "--connect", "udp://127.0.0.1:0"), 2, "bad.yaml:",
                   "sped_m_s")


def test_waypoint_outside_the_geofence_is_refused_before_any_link(tmp_path: Path) -> None:
    bad = tmp_path / "far.yaml"
    bad.write_text(STADIUM.read_text().replace("geofence_radius_m: 80.0",
                                               "geofence_radius_m: 20.0"))
    one_line_error(fly(str(bad), "--dry-run", "--origin", "24.968305,121.190333,0"), 2,
                   "far.yaml:")


def test_missing_mission_file(tmp_path: Path) -> None:
    one_line_error(fly(str(tmp_path / "nope.yaml")), 2, "nope.yaml")


@pytest.mark.parametrize("args, needle", [
    (["--rate", "0"], "--rate"),
    (["--rate", "fast"], "--rate"),
    (["--controller", "pid"], "--controller"),
    (["--dry-run"], "--origin"),
    (["--dry-run", "--origin", "24.9,121.1"], "lat,lon,alt"),
    (["--dry-run", "--origin", "99,121.1,0"], "--origin"),
    (["--origin", "24.9,121.1,0"], "--dry-run"),
    (["--telemetry-timeout", "-1"], "--telemetry-timeout"),
    (["--bogus"], "unrecognized"),
])
def test_bad_options_are_one_clear_error(args: list[str], needle: str) -> None:
    one_line_error(fly(str(STADIUM), *args), 2, needle)


def test_no_vehicle_is_a_link_error_exit_3() -> None:
    r = fly(str(STADIUM), "--connect", "udp://127.0.0.1:0", "--timeout", "0.5")
    assert r.returncode == 3, r.stderr
    assert "no PX4 heartbeat" in r.stderr and "Traceback" not in r.stderr


def test_unwritable_log_is_a_usage_error_before_any_link(tmp_path: Path) -> None:
    blocker = tmp_path / "file"
    blocker.write_text("")
    r = fly(str(STADIUM), "--connect", "udp://127.0.0.1:0", "--timeout", "30",
            "--log", str(blocker / "flight.csv"))
    one_line_error(r, 2)
