"""The paper's simulation (SPEC 6): figures, determinism, the CLI."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from ibsmc_offboard.cli.replicate import main
from ibsmc_offboard.errors import UsageError
from ibsmc_offboard.replicate import (
    PAPER_ERROR_AT_5S_M,
    ReplicationResult,
    default_config,
    run,
    write_outputs,
)
from ibsmc_offboard.trajectory_paper import PaperReference

ROOT = Path(__file__).resolve().parent.parent
SCRIPT = Path(sys.executable).parent / "ibsmc-replicate"


@pytest.fixture(scope="module")
def result() -> ReplicationResult:
    return run(default_config(seed=0))


def test_paper_reference_visits_the_points_on_time() -> None:
    ref = PaperReference()
    pts = {0.0: (0, 0, -5), 2.0: (0, 0, 0), 4.0: (3, 4, 0), 6.0: (0, 8, 0),
           8.0: (-3, 4, 0), 10.0: (0, 0, 0)}
    for t, p in pts.items():
        assert np.allclose(ref.sample(t).p, p)
    assert np.allclose(ref.sample(1.0).v, (0, 0, 2.5))
    assert np.allclose(ref.sample(3.0).v, (1.5, 2.0, 0))
    assert np.allclose(ref.sample(9.0).v, (1.5, -2.0, 0))
    assert np.allclose(ref.sample(5.0).a, 0.0)
    assert np.allclose(ref.sample(12.0).v, 0.0) and ref.duration_s == 10.0


def test_error_at_5s_is_millimetres(result: ReplicationResult) -> None:
    s = result.summary()
    assert s["time_of_error_sample_s"] == pytest.approx(5.0)
    for axis in "xyz":
        assert abs(s["error_at_5s_m"][axis]) < 5e-3
    assert s["paper_error_at_5s_m"] == PAPER_ERROR_AT_5S_M
    assert s["diverged_at_s"] is None and s["finite"]
    # the first half (force disturbance, corners at 2 s and 4 s) stays within centimetres
    assert max(s["windows"]["0-5s"]["max_abs_error_m"].values()) < 0.1


def test_replication_is_deterministic_for_a_seed(result: ReplicationResult) -> None:
    short = run(default_config(seed=0, duration_s=5.0))
    n = len(short.t)
    assert np.array_equal(short.p, result.p[:n])
    assert np.array_equal(short.torque_cmd, result.torque_cmd[:n])
    other = run(default_config(seed=1, duration_s=1.0))
    m = len(other.t)
    assert not np.array_equal(other.p, result.p[:m])       # the noise depends on the seed


def test_summary_reports_the_options_used(result: ReplicationResult) -> None:
    s = result.summary()
    o = s["options"]
    assert o["rotor_limits"] is False and o["control_rate_hz"] == 1000.0
    assert o["physics_rate_hz"] == 4000.0 and o["anti_windup"] is False
    assert any("rotor limits off" in n for n in s["notes"])
    tr = s["torque_abs_range_n_m"]["commanded"]["overall"]
    assert tr["min"] <= tr["p05"] <= tr["p95"] <= tr["max"]
    assert json.loads(json.dumps(s)) == s


def test_figures_are_written(result: ReplicationResult, tmp_path: Path) -> None:
    files = write_outputs(result, str(tmp_path))
    names = {Path(f).name for f in files}
    assert {"fig4_track_3d.png", "fig5_position_error.png", "fig6_attitude.png",
            "fig7_thrust_torques.png", "summary.json", "timeseries.csv"} <= names
    for f in files:
        assert Path(f).stat().st_size > 1000
    assert (tmp_path / "fig4_track_3d.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    rows = np.loadtxt(tmp_path / "timeseries.csv", delimiter=",", skiprows=1)
    assert rows.shape == (len(result.t), 21)


def test_cli_json_as_a_subprocess(tmp_path: Path) -> None:
    cmd = [str(SCRIPT)] if SCRIPT.exists() else [sys.executable, "-m",
                                                  "ibsmc_offboard.cli.replicate"]
    proc = subprocess.run(cmd + ["--json", "--no-figures", "--duration", "5.5",
                                 "--out", str(tmp_path)],
                          capture_output=True, text=True, timeout=120, cwd=ROOT)
    assert proc.returncode == 0, proc.stderr
    data = json.loads(proc.stdout)
    assert set(data["error_at_5s_m"]) == {"x", "y", "z"}
    assert all(abs(v) < 5e-3 for v in data["error_at_5s_m"].values())
    assert "rms_error_m" in data and "peak_attitude_deg" in data
    assert data["paper_torque_range_n_m"] == [0.05, 0.15]


def test_bad_config_is_one_line_and_exit_2_as_a_subprocess(tmp_path: Path) -> None:
    bad = tmp_path / "gains.yaml"
    bad.write_text("type: gains\nversion: 1\ntranslational:\n  A: -1\n  J: 0.9\n  Q: 50\n"
                   "  eps: 2\n  delta: 5\nrotational:\n  A: 1.5\n  J: 3\n  Q: 5\n  eps: 10\n"
                   "  delta: 5\n", encoding="utf-8")
    cmd = [str(SCRIPT)] if SCRIPT.exists() else [sys.executable, "-m",
                                                  "ibsmc_offboard.cli.replicate"]
    proc = subprocess.run(cmd + ["--gains", str(bad), "--out", str(tmp_path)],
                          capture_output=True, text=True, timeout=60, cwd=ROOT)
    assert proc.returncode == 2
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 1 and "gains.yaml:4" in lines[0] and "translational.A" in lines[0]
    assert "Traceback" not in proc.stderr and proc.stdout == ""


@pytest.mark.parametrize("argv", [
    ["--control-rate", "abc"],
    ["--control-rate", "0"],
    ["--physics-substeps", "0"],
    ["--duration", "-1"],
    ["--diff-tau", "-0.1"],
    ["--rotor-limits", "maybe"],
    ["--eta-dot", "quaternion"],
    ["--airframe", "/nonexistent/airframe.yaml"],
    ["--no-such-option"],
])
def test_bad_options_are_one_line_and_exit_2(argv: list[str], capsys: pytest.CaptureFixture[str]
                                             ) -> None:
    assert main(argv) == 2
    err = capsys.readouterr().err
    assert len(err.strip().splitlines()) == 1 and err.startswith("ibsmc-replicate: error:")


def test_config_validation_raises_usage_errors() -> None:
    with pytest.raises(UsageError):
        default_config(control_rate_hz=float("nan"))
