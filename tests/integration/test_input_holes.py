"""Holes of issue 26 in the input readers, each closed: a mission integer of 5,001 digits,
a ``version: 1.0``, YAML scalars PyYAML cannot build, a ULog whose bytes loop pyulog's
reader, and the mock's RTL heights (PX4's multicopter defaults)."""

from __future__ import annotations

import random
import subprocess
import sys
from pathlib import Path

import pytest

from ibsmc_offboard.errors import ConfigError, MissionError
from ibsmc_offboard.flightlog import FlightLogError
from ibsmc_offboard.mission import load_mission
from ibsmc_offboard.report.ulog import ULOG_MAGIC, read_ulog
from ibsmc_offboard.yamlio import parse_text
from sitl_mock.params import default_params

ROOT = Path(__file__).resolve().parents[2]
HOVER = (ROOT / "missions" / "hover.yaml").read_text()
BIN = Path(sys.executable).parent


def _mission(tmp_path: Path, text: str) -> Path:
    p = tmp_path / "m.yaml"
    p.write_text(text)
    return p


def test_a_5001_digit_geofence_is_one_error_naming_the_field(tmp_path: Path) -> None:
    text = HOVER.replace("geofence_radius_m: 10.0", "geofence_radius_m: " + "9" * 5001)
    assert text != HOVER
    line = text.splitlines().index(next(ln for ln in text.splitlines()
                                        if "geofence_radius_m" in ln)) + 1
    with pytest.raises(MissionError) as exc:
        load_mission(_mission(tmp_path, text))
    assert str(exc.value) == (f"{tmp_path / 'm.yaml'}:{line}: limits.geofence_radius_m: "
                              "an integer of 5001 digits (at most 400)")


def test_version_1_0_is_refused(tmp_path: Path) -> None:
    text = HOVER.replace("version: 1 ", "version: 1.0 ", 1)
    assert text != HOVER
    with pytest.raises(MissionError, match=r"version: must be an integer, got 1\.0"):
        load_mission(_mission(tmp_path, text))


@pytest.mark.parametrize("value,why", [
    ("2001-13-45", "timestamp (month must be in 1..12)"),
    ("2001-02-30 10:00:00", "timestamp (day is out of range for month)"),
    ("!!float abc", "float (could not convert"),
    ("!!int abc", "int (invalid literal"),
    ("!!timestamp x", "timestamp ("),
    ("0b" + "1" * 20000, "an integer of 20001 digits"),
])
def test_scalars_pyyaml_cannot_build_are_one_error_at_their_key(value: str, why: str) -> None:
    with pytest.raises(ConfigError) as exc:
        parse_text(f"type: x\nlimits:\n  a: [1, {value}]\n", "f.yaml")
    assert str(exc.value).startswith("f.yaml:3: limits.a: ")
    assert why in str(exc.value)


def test_ibsmc_fly_on_the_5001_digit_mission_is_one_line_exit_2(tmp_path: Path) -> None:
    text = HOVER.replace("geofence_radius_m: 10.0", "geofence_radius_m: " + "9" * 5001)
    r = subprocess.run([str(BIN / "ibsmc-fly"), str(_mission(tmp_path, text)),
                        "--timeout", "1"], capture_output=True, text=True, timeout=60)
    assert r.returncode == 2, r.stderr
    assert len(r.stderr.strip().splitlines()) == 1 and "geofence_radius_m" in r.stderr


def _random_ulog(seed: int, n: int) -> bytes:
    rng = random.Random(seed)
    return ULOG_MAGIC + bytes(rng.getrandbits(8) for _ in range(n))


def test_a_ulog_of_random_bytes_is_refused_not_looped_on() -> None:
    """pyulog loops for ever on some of these (3,000 random bytes after the magic: seed 1
    did); each must end in FlightLogError. Were the loop back, the test would hang until
    pytest-timeout ends it."""
    for seed in range(40):
        with pytest.raises(FlightLogError):
            read_ulog(Path("x.ulg"), _random_ulog(seed, 3000))


def test_ibsmc_report_on_a_malformed_ulog_is_one_line(tmp_path: Path) -> None:
    p = tmp_path / "bad.ulg"
    p.write_bytes(_random_ulog(1, 3000))
    r = subprocess.run([str(BIN / "ibsmc-report"), str(p), "--out", str(tmp_path / "o")],
                       capture_output=True, text=True, timeout=20)
    assert r.returncode == 2, r.stderr
    lines = r.stderr.strip().splitlines()
    assert len(lines) == 1 and "not a readable ULog" in lines[0], r.stderr


def test_the_mock_rtl_heights_are_px4s_multicopter_defaults() -> None:
    """ROMFS/px4fmu_common/init.d/rc.mc_defaults: ``param set-default RTL_RETURN_ALT 30``,
    ``RTL_DESCEND_ALT 10`` (the parameters' own defaults, 60 and 30 m, are for any
    vehicle; a multicopter boots with these)."""
    p = {x.name: x.value for x in default_params(1, 0.5)}
    assert (p["RTL_RETURN_ALT"], p["RTL_DESCEND_ALT"], p["NAV_ACC_RAD"]) == (30.0, 10.0, 2.0)


# ------------------------------------------------- found by the fuzzing (tests/fuzz_*.py)


def test_a_control_character_in_a_yaml_file_is_one_error(tmp_path: Path) -> None:
    """PyYAML's Reader refuses it in the loader's constructor, before any parsing: that
    ReaderError (two lines) escaped as a traceback."""
    text = HOVER.replace("name: hover", "name: hov\x1fer")
    with pytest.raises(MissionError) as exc:
        load_mission(_mission(tmp_path, text))
    assert "\n" not in str(exc.value)
    assert "character #x001f is not allowed" in str(exc.value) and ":5:" in str(exc.value)


@pytest.mark.parametrize("cell", ["inf", "1e999", "9" * 5000])
def test_a_flight_log_with_an_infinite_integer_is_one_error(cell: str) -> None:
    """int(float('inf')) of time_boot_ms was an OverflowError: ibsmc-report's traceback."""
    from ibsmc_offboard.flightlog import COLUMNS, parse_flight_log

    cells = ["0.0", cell, "track", "0"] + ["0.0"] * (len(COLUMNS) - 4)
    text = "# {}\n" + ",".join(COLUMNS) + "\n" + ",".join(cells) + "\n"
    with pytest.raises(FlightLogError, match="time_boot_ms .* is not an integer"):
        parse_flight_log(text, "f.csv")


def test_a_flight_log_field_over_the_csv_limit_is_one_error() -> None:
    from ibsmc_offboard.flightlog import COLUMNS, parse_flight_log

    text = "# {}\n" + ",".join(COLUMNS) + "\n" + '"' + "a" * 200_000 + '"\n'
    with pytest.raises(FlightLogError, match="field larger than field limit"):
        parse_flight_log(text, "f.csv")


def test_a_flight_log_integer_reads_back_exactly(tmp_path: Path) -> None:
    """Found by the log_write surface: int(float(text)) rounded 2**53 + 1."""
    from ibsmc_offboard.flightlog import FlightLogWriter, read_flight_log

    p = tmp_path / "log.csv"
    with FlightLogWriter(p, {}) as w:
        w.write({"time_s": 0.0, "time_boot_ms": 2**53 + 1, "phase": "track"})
    assert read_flight_log(p).rows[0]["time_boot_ms"] == 2**53 + 1


@pytest.mark.parametrize("url", ["udp://:\u00b9", "udpout://127.0.0.1:\u0661\u0664",
                                 "serial:///dev/ttyUSB0:\uff15\uff17\uff16\uff10\uff10"])
def test_a_port_or_baud_of_non_ascii_digits_is_a_bad_url(url: str) -> None:
    """Found by the url surface: str.isdigit() takes '¹' and Arabic-Indic or full-width
    digits, int() does not (a bare ValueError)."""
    from ibsmc_offboard.errors import UsageError
    from ibsmc_offboard.mavlink.transport import parse_url

    with pytest.raises(UsageError, match="is not a number"):
        parse_url(url)


@pytest.mark.parametrize("extra,key", [("[1, 2]: 3", ""), ("? {a: 1}\n: 2", ""),
                                       ("x: {[1]: 2}", "x: "), ("x: !!omap [[1]: 2]", "x[0]: ")])
def test_a_list_or_mapping_as_a_key_is_one_error(extra: str, key: str) -> None:
    """Found by the fuzz bench (bench.fuzz --minutes 10): a YAML key that is a list or a
    mapping was a TypeError (unhashable type) in the key-path walk."""
    text = HOVER + "\n" + extra + "\n"
    line = len(HOVER.splitlines()) + 2
    with pytest.raises(ConfigError) as exc:
        parse_text(text, "m.yaml")
    assert str(exc.value) == f"m.yaml:{line}: {key}a key must be a plain name, not a list " \
                             "or a mapping"
