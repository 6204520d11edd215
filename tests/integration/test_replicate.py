"""The paper's simulation (section 4.1): readings, figures, determinism, the CLI."""

from __future__ import annotations

import hashlib
import html
import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from ibsmc_offboard.cli.replicate import READING_CHOICES, main
from ibsmc_offboard.errors import UsageError
from ibsmc_offboard.replicate import (
    PAPER_ERROR_AT_5S_M,
    READING_NAMES,
    READINGS,
    ReplicationResult,
    config_for_reading,
    default_config,
    reading_of,
    run,
    write_outputs,
)
from ibsmc_offboard.replicate_page import COLUMNS, all_readings, markdown_table, table_row
from ibsmc_offboard.report import figures as plots
from ibsmc_offboard.trajectory.paper import PaperReference

ROOT = Path(__file__).resolve().parents[2]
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
    assert rows.shape == (len(result.t), 24)
    assert np.array_equal(rows[:, 21:24], rows[:, 7:10])    # literal: tracks eta_d itself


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
    ["--reading", "paper"],
    ["--all-readings", "--reading", "d2-acceleration"],
    ["--all-readings", "--rotor-limits", "on"],
    ["--all-readings", "--diff-tau", "0.01"],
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


# --- the readings ------------------------------------------------------------------------

BEFORE = json.loads((ROOT / "tests" / "data" / "replicate_seed0_before_readings.json")
                    .read_text(encoding="utf-8"))
SHORT_S = 5.2          # long enough for the torque disturbance (from 5 s) to act


def _digest(res: ReplicationResult, name: str) -> str:
    return hashlib.sha256(np.ascontiguousarray(getattr(res, name)).tobytes()).hexdigest()


@pytest.mark.parametrize("reading", ["literal", "rotor-limited"])
def test_reading_is_bit_identical_to_the_run_recorded_before_the_readings(
        reading: str, result: ReplicationResult) -> None:
    # tests/data/replicate_seed0_before_readings.json was written by the replication as it
    # was before the readings existed (the commit it names), seed 0, default options.
    rec = BEFORE["runs"][reading]
    res = result if reading == "literal" else run(config_for_reading(reading))
    assert reading_of(res.config) == reading
    assert len(res.t) == rec["rows"] and res.diverged_at_s == rec["diverged_at_s"]
    every = BEFORE["every"]
    for name, values in rec["samples"].items():
        assert np.array_equal(getattr(res, name)[::every], np.array(values)), name
    assert {n: _digest(res, n) for n in rec["sha256"]} == rec["sha256"]
    assert res.summary()["error_at_5s_m"] == rec["error_at_5s_m"]


@pytest.fixture(scope="module")
def short_runs() -> dict[str, ReplicationResult]:
    return {n: run(config_for_reading(n, seed=3, duration_s=SHORT_S)) for n in READING_NAMES}


@pytest.mark.parametrize("reading", READING_NAMES)
def test_each_reading_is_finite_deterministic_and_named(
        reading: str, short_runs: dict[str, ReplicationResult]) -> None:
    res = short_runs[reading]
    s = res.summary()
    assert s["reading"] == reading and s["finite"] and s["diverged_at_s"] is None
    assert len(res.t) == int(SHORT_S * 1000) + 1
    for name in ("p", "v", "eta", "eta_ref", "torque_cmd", "torque_applied", "thrust_cmd"):
        assert np.isfinite(getattr(res, name)).all(), name
    again = run(config_for_reading(reading, seed=3, duration_s=2.0))     # a prefix
    n = len(again.t)
    for name in ("p", "eta", "eta_ref", "torque_cmd", "thrust_applied"):
        assert np.array_equal(getattr(again, name), getattr(res, name)[:n]), name
    other = run(config_for_reading(reading, seed=4, duration_s=0.5))
    assert not np.array_equal(other.p, res.p[:len(other.t)])     # the seed matters
    assert json.loads(json.dumps(s)) == s
    assert READINGS[reading].statement and "\n" not in READINGS[reading].statement


def test_each_reading_changes_what_it_says_and_nothing_else(
        short_runs: dict[str, ReplicationResult]) -> None:
    lit = short_runs["literal"]
    k5 = int(5.0 * 1000)
    # d2 acts from 5 s only: identical before, different after
    d2 = short_runs["d2-acceleration"]
    assert np.array_equal(d2.p[:k5 + 1], lit.p[:k5 + 1])
    assert not np.array_equal(d2.p[k5 + 2:], lit.p[k5 + 2:])
    # the filter changes the run from the start; the output form tracks the filter's angle
    for name in ("command-filter", "command-filter-output", "combined"):
        assert not np.array_equal(short_runs[name].torque_cmd[1:100], lit.torque_cmd[1:100])
    assert np.array_equal(short_runs["command-filter"].eta_ref,
                          short_runs["command-filter"].eta_d)
    cfo = short_runs["command-filter-output"]
    assert not np.array_equal(cfo.eta_ref, cfo.eta_d)
    assert np.array_equal(short_runs["combined"].p[:k5 + 1],
                          short_runs["command-filter"].p[:k5 + 1])
    # the rotor limits clip the thrust: the applied never exceeds the rotors' maximum
    rl = short_runs["rotor-limited"]
    af = rl.config.airframe
    assert rl.thrust_applied.max() <= af.thrust_to_weight * af.mass_kg * af.gravity_m_s2 + 1e-9
    assert rl.thrust_cmd.max() > rl.thrust_applied.max()
    assert np.array_equal(lit.thrust_applied, lit.thrust_cmd)


def test_the_cli_lists_the_readings_the_library_has() -> None:
    assert READING_CHOICES == READING_NAMES


def test_reading_of_a_changed_config_is_custom() -> None:
    assert reading_of(default_config()) == "literal"
    assert reading_of(default_config(eta_dot="euler")) == "custom"
    assert reading_of(default_config(d2="acceleration", rotor_limits=True)) == "custom"
    assert reading_of(config_for_reading("combined", seed=9)) == "combined"
    with pytest.raises(UsageError):
        config_for_reading("paper")
    with pytest.raises(UsageError):
        default_config(d2="force")
    with pytest.raises(UsageError):
        default_config(attitude_reference="zero")


def test_table_rows_say_what_each_run_did(short_runs: dict[str, ReplicationResult]) -> None:
    md = markdown_table([r.summary() for r in short_runs.values()])
    lines = md.strip().splitlines()
    assert len(lines) == 2 + 1 + len(READING_NAMES)          # header, rule, paper, runs
    assert lines[2].startswith("| paper (section 4.1) | -0.937 / -1.19 / -1.04 mm |")
    assert all(line.count("|") == len(COLUMNS) + 1 for line in lines)   # no stray pipes
    for name, res in short_runs.items():
        row = table_row(res.summary())
        assert len(row) == len(COLUMNS) and row[0] == name
        e5 = res.summary()["error_at_5s_m"]
        unit_mm = max(abs(v) for v in e5.values()) < 1.0
        first = float(row[1].split(" / ")[0])
        assert first == pytest.approx(e5["x"] * (1e3 if unit_mm else 1.0), rel=5e-3)
        assert row[-1].startswith("no / ")


def test_all_readings_writes_one_page_with_every_reading_and_its_figures(
        tmp_path: Path) -> None:
    summaries, files, wall = all_readings(tmp_path, figures=False, duration_s=0.3, jobs=1)
    assert [s["reading"] for s in summaries] == list(READING_NAMES) and wall > 0
    page = (tmp_path / "index.html").read_text(encoding="utf-8")
    for name in READING_NAMES:
        assert f'<h2 id="{name}">' in page and html.escape(READINGS[name].statement) in page
        assert (tmp_path / name / "summary.json").exists()
    assert "<img" not in page
    assert (tmp_path / "readings.md").read_text(encoding="utf-8") == markdown_table(summaries)
    data = json.loads((tmp_path / "readings.json").read_text(encoding="utf-8"))
    assert list(data) == list(READING_NAMES)
    # with figures (two readings, to keep the test short), in two worker processes
    names = ("literal", "command-filter-output")
    two, files, _ = all_readings(tmp_path / "two", duration_s=0.3, jobs=2, names=names)
    page = (tmp_path / "two" / "index.html").read_text(encoding="utf-8")
    for name in names:
        for fig in ("fig4_track_3d", "fig5_position_error", "fig6_attitude",
                    "fig7_thrust_torques"):
            png = tmp_path / "two" / name / f"{fig}.png"
            assert png.read_bytes()[:4] == b"\x89PNG" and str(png) in files
            assert f'src="{name}/{fig}.png"' in page
    assert page.count("<img") == 8
    # the workers give the same runs as one process
    assert [a["reading"] for a in two] == list(names)
    for a in two:
        b = data[a["reading"]]
        assert a["error_at_5s_m"] == b["error_at_5s_m"]
        assert a["torque_abs_range_n_m"] == b["torque_abs_range_n_m"]


def test_cli_all_readings_json(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["--all-readings", "--no-figures", "--json", "--duration", "0.2",
                 "--out", str(tmp_path)]) == 0
    data = json.loads(capsys.readouterr().out)
    assert list(data["readings"]) == list(READING_NAMES)
    assert (tmp_path / "index.html").exists() and not list(tmp_path.glob("*/*.png"))


def test_cli_reading_option_picks_the_reading(tmp_path: Path,
                                              capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["--reading", "rotor-limited", "--rotor-limits", "off", "--json",
                 "--no-figures", "--duration", "0.2", "--out", str(tmp_path)]) == 0
    assert json.loads(capsys.readouterr().out)["reading"] == "literal"    # off overrides
    assert main(["--reading", "combined", "--json", "--no-figures", "--duration", "0.2",
                 "--out", str(tmp_path)]) == 0
    o = json.loads(capsys.readouterr().out)["options"]
    assert o["reading"] == "combined" and "command filter" in o["differentiator"]
    assert main(["--list-readings"]) == 0
    out = capsys.readouterr().out.splitlines()
    assert [line.split(":")[0] for line in out] == list(READING_NAMES)


def test_angles_are_broken_at_wraps_not_drawn_across() -> None:
    t = np.arange(8.0)
    yaw = np.array([3.0, 3.1, -3.1, -3.0, -2.9, 0.1, 0.2, 0.3])   # a wrap, then a jump of 3
    tt, yy = plots.gap_at_wraps(t, yaw)
    assert np.isnan(yy).sum() == 2 and np.isnan(tt).sum() == 2
    assert np.isnan(yy[2]) and np.isnan(yy[6])        # between 3.1 | -3.1 and -2.9 | 0.1
    kept = yy[~np.isnan(yy)]
    assert np.array_equal(kept, yaw)
    _, smooth = plots.gap_at_wraps(t, np.linspace(0, 1, 8))
    assert not np.isnan(smooth).any()
    # the threshold is pi/2 per sample: a 1.5 rad step is drawn, a 1.6 rad one is not
    assert not np.isnan(plots.gap_at_wraps(t[:2], [0.0, 1.5])[1]).any()
    assert np.isnan(plots.gap_at_wraps(t[:2], [0.0, 1.6])[1]).any()
