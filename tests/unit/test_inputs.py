"""One way to read a file, one YAML rule set: the hostile inputs of every file kind.

Each bad input must end in one ConfigError (a one-line message naming the file and,
where there is one, the key), fast, without a traceback of another kind.
"""

from __future__ import annotations

import os
import re
import time
from pathlib import Path

import pytest

from ibsmc_offboard.errors import ConfigError, MissionError
from ibsmc_offboard.fileio import MAX_YAML_BYTES, LineFile, check_writable, read_bytes
from ibsmc_offboard.flightlog import read_flight_log
from ibsmc_offboard.mavlink.signing import TimestampStore, load_signing_key
from ibsmc_offboard.mission import (
    MAX_PLAN_DURATION_S,
    MAX_WAYPOINTS,
    RANGES,
    load_mission,
    parse_mission,
)
from ibsmc_offboard.params import (
    AIRFRAME_RANGES,
    CONFIG_DIR,
    GAINS_RANGES,
    load_airframe,
    load_gains,
)
from ibsmc_offboard.report import load_flight

ROOT = Path(__file__).resolve().parents[2]
STADIUM = ROOT / "missions" / "stadium.yaml"

MISSION = """\
type: mission
version: 1
speed_m_s: 2.0
limits:
  geofence_radius_m: 50
  max_height_m: 20
  max_jerk_m_s3: 2.0
waypoints:
  - north_m: 0.0
    east_m: 0.0
    height_m: 5.0
  - north_m: 10.0
    east_m: 0.0
    height_m: 5.0
    hold_s: 1.0
"""

BOMB = """\
type: mission
version: 1
a: &a ["lol","lol","lol","lol","lol","lol","lol","lol","lol"]
b: &b [*a,*a,*a,*a,*a,*a,*a,*a,*a]
c: &c [*b,*b,*b,*b,*b,*b,*b,*b,*b]
d: &d [*c,*c,*c,*c,*c,*c,*c,*c,*c]
e: &e [*d,*d,*d,*d,*d,*d,*d,*d,*d]
f: &f [*e,*e,*e,*e,*e,*e,*e,*e,*e]
g: &g [*f,*f,*f,*f,*f,*f,*f,*f,*f]
h: &h [*g,*g,*g,*g,*g,*g,*g,*g,*g]
i: &i [*h,*h,*h,*h,*h,*h,*h,*h,*h]
"""


def _one_line(exc: BaseException) -> str:
    text = str(exc)
    assert "\n" not in text and "Traceback" not in text
    return text


def _write(tmp_path: Path, name: str, text: str) -> Path:
    p = tmp_path / name
    p.write_text(text)
    return p


# ----------------------------------------------------------------------------- files

LOADERS = {
    "mission": load_mission,
    "airframe": load_airframe,
    "gains": load_gains,
    "key": load_signing_key,
    "flight log": read_flight_log,
    "report input": load_flight,
}


@pytest.mark.parametrize("kind", sorted(LOADERS))
def test_dev_zero_is_refused_at_once_for_every_file_kind(kind):
    t0 = time.monotonic()
    with pytest.raises(ConfigError) as info:
        LOADERS[kind]("/dev/zero")
    assert time.monotonic() - t0 < 1.0
    text = _one_line(info.value)
    assert text.startswith("/dev/zero: ") and "not a regular file (a device)" in text


@pytest.mark.parametrize("kind", sorted(LOADERS))
def test_a_fifo_or_a_directory_is_refused_without_blocking(kind, tmp_path):
    fifo = tmp_path / "pipe"
    os.mkfifo(fifo)                      # nobody writes: a plain open() would block
    for path, what in ((fifo, "a FIFO"), (tmp_path, "a directory")):
        with pytest.raises(ConfigError) as info:
            LOADERS[kind](path)
        assert what in _one_line(info.value)


def test_a_50_mb_mission_is_refused_fast_by_its_size(tmp_path):
    big = tmp_path / "big.yaml"
    with open(big, "wb") as f:           # a real 50 MB file (not sparse)
        chunk = MISSION.encode() + b"#" * (1 << 20)
        while f.tell() < 50 * (1 << 20):
            f.write(chunk)
    t0 = time.monotonic()
    with pytest.raises(MissionError) as info:
        load_mission(big)
    assert time.monotonic() - t0 < 1.0
    assert "above the 1 MiB cap" in _one_line(info.value)


def test_the_cap_holds_on_what_is_read(tmp_path):
    p = tmp_path / "f"
    p.write_bytes(b"x" * 10)
    assert read_bytes(p, max_bytes=10) == b"x" * 10
    with pytest.raises(ConfigError, match="above the 9 bytes cap"):
        read_bytes(p, max_bytes=9)
    assert MAX_YAML_BYTES == 1 << 20


def test_signing_timestamp_file_from_dev_zero_is_refused(tmp_path):
    link = tmp_path / "ts"
    link.symlink_to("/dev/zero")
    with pytest.raises(ConfigError, match="not a regular file"):
        TimestampStore(link).load()
    assert TimestampStore(tmp_path / "missing").load() is None


def test_output_paths_are_checked_before_anything_runs(tmp_path):
    check_writable(tmp_path / "new" / "deeper" / "log.csv", "--log")   # creatable: fine
    assert not (tmp_path / "new").exists()                              # and not created
    for path, why in (("/dev/full", "not a regular file"), (tmp_path, "is a directory")):
        with pytest.raises(ValueError, match=why):
            check_writable(path, "--summary-json")
    blocker = tmp_path / "file"
    blocker.write_text("")
    with pytest.raises(ValueError, match=r"--truth .*file is not a folder"):
        check_writable(blocker / "x.csv", "--truth")
    with pytest.raises(ValueError, match=r"--truth .*file is not a folder"):
        check_writable(blocker / "sub" / "x.csv", "--truth")
    ro = tmp_path / "ro"
    ro.mkdir()
    ro.chmod(0o500)
    try:
        if not os.access(ro, os.W_OK):                  # root writes anywhere
            with pytest.raises(ValueError, match="not writable"):
                check_writable(ro / "a" / "x.csv", "--log")
    finally:
        ro.chmod(0o700)


def test_a_refused_command_leaves_no_folder_behind(tmp_path, monkeypatch):
    """Arguments are checked with no side effect: the folders of --log, --summary-json,
    --out ... appear only when something is written into them."""
    from ibsmc_offboard.cli.fly import main as fly_main
    from ibsmc_offboard.cli.report import main as report_main

    monkeypatch.chdir(tmp_path)
    bad = tmp_path / "bad.yaml"
    bad.write_text("type: mission\nversion: 1\nwaypoints: 3\n")
    assert fly_main([str(bad), "--log", "a/b/log.csv", "--summary-json", "c/s.json",
                     "--ulog", "d/f.ulg"]) != 0
    assert report_main(["missing.csv", "--out", "e/f"]) != 0
    assert sorted(p.name for p in tmp_path.iterdir()) == ["bad.yaml"]


def test_writers_create_their_folder(tmp_path):
    lf = LineFile(tmp_path / "x" / "y" / "t.csv")
    lf.add("a")
    lf.close()
    assert (tmp_path / "x" / "y" / "t.csv").read_text() == "a\n"


# ------------------------------------------------------------------------------ YAML

def test_billion_laughs_is_refused_at_once():
    t0 = time.monotonic()
    with pytest.raises(MissionError) as info:
        parse_mission(BOMB, "bomb.yaml")
    assert time.monotonic() - t0 < 1.0
    assert re.match(r"bomb\.yaml:4: not valid YAML: aliases", _one_line(info.value))


@pytest.mark.parametrize("style", ["flow", "block"])
def test_deep_nesting_is_one_error_not_a_recursion_error(style):
    n = 50_000
    if style == "flow":
        text = "type: mission\nversion: 1\nx: " + "[" * n + "]" * n + "\n"
    else:
        text = "type: mission\nversion: 1\nx:\n" + "".join(
            " " * i + f"k{i}:\n" for i in range(1, 2000))
    with pytest.raises(MissionError) as info:
        parse_mission(text, "deep.yaml")
    assert "nested more than 32 levels deep" in _one_line(info.value)


@pytest.mark.parametrize("loader,kind", [(load_gains, "gains"), (load_airframe, "airframe")])
def test_duplicate_keys_are_refused_in_configs_too(tmp_path, loader, kind):
    src = (CONFIG_DIR / f"{kind}_{'flight' if kind == 'gains' else 'x'}.yaml").read_text()
    key = "name:" if kind == "gains" else "mass_kg:"
    line = next(ln for ln in src.splitlines() if ln.startswith(key))
    p = _write(tmp_path, f"{kind}.yaml", src + line + "\n")
    with pytest.raises(ConfigError) as info:
        loader(p)
    text = _one_line(info.value)
    first = src.splitlines().index(line) + 1
    assert re.match(rf".*{kind}\.yaml:\d+: {key[:-1]}: duplicate key \(first at line "
                    rf"{first}\)", text), text


def test_equal_keys_written_differently_are_duplicates():
    text = MISSION.replace("speed_m_s: 2.0\n", "speed_m_s: 2.0\n1: a\n1.0: b\n")
    with pytest.raises(MissionError, match="duplicate key"):
        parse_mission(text, "m.yaml")


# ---------------------------------------------------------------------------- numbers

@pytest.mark.parametrize("old,new,key", [
    ("speed_m_s: 2.0", "speed_m_s: 1.0e-300", "speed_m_s"),
    ("hold_s: 1.0", "hold_s: 1.0e+300", "waypoints[1].hold_s"),
    ("north_m: 10.0", "north_m: 1.0e+300", "waypoints[1].north_m"),
    ("north_m: 10.0", "north_m: " + "9" * 400, "waypoints[1].north_m"),
    ("max_jerk_m_s3: 2.0", "max_jerk_m_s3: 1.0e-300", "limits.max_jerk_m_s3"),
    ("geofence_radius_m: 50", "geofence_radius_m: " + "1" * 400, "limits.geofence_radius_m"),
    ("height_m: 5.0\n  - north_m: 10.0", "height_m: .nan\n  - north_m: 10.0",
     "waypoints[0].height_m"),
])
def test_tiny_huge_and_long_numbers_are_refused_by_name(old, new, key):
    assert old in MISSION
    with pytest.raises(MissionError) as info:
        parse_mission(MISSION.replace(old, new, 1), "m.yaml")
    text = _one_line(info.value)
    assert re.match(rf"m\.yaml:\d+: {re.escape(key)}: ", text), text


def test_a_400_digit_latitude_is_one_error():
    text = MISSION.replace("north_m: 0.0\n    east_m: 0.0",
                           "lat_deg: " + "1" * 400 + "\n    lon_deg: 0.0", 1)
    with pytest.raises(MissionError, match=r"waypoints\[0\]\.lat_deg: lat must be finite"):
        parse_mission(text, "m.yaml")


@pytest.mark.parametrize("loader,src,old,new,key", [
    (load_gains, "gains_flight.yaml", "delta: 1.0 ", "delta: 1.0e-300 ",
     "translational.delta"),
    (load_gains, "gains_flight.yaml", "A: [2.25, 2.25, 2.75]", "A: [2.25, 1.0e+300, 2.75]",
     "translational.A.1"),
    (load_airframe, "airframe_x.yaml", "mass_kg: 0.5", "mass_kg: " + "7" * 400, "mass_kg"),
    (load_airframe, "airframe_x.yaml", "mass_kg: 0.5", "mass_kg: 1.0e-300", "mass_kg"),
])
def test_config_numbers_have_ranges_too(tmp_path, loader, src, old, new, key):
    text = (CONFIG_DIR / src).read_text()
    assert old in text
    p = _write(tmp_path, src, text.replace(old, new, 1))
    with pytest.raises(ConfigError) as info:
        loader(p)
    assert re.match(rf".*{src}:\d+: {re.escape(key)}: ", _one_line(info.value))


def test_waypoint_count_and_plan_duration_are_bounded():
    wp = "  - north_m: {n}.0\n    east_m: 0.0\n    height_m: 5.0\n"
    head = MISSION.split("waypoints:\n")[0] + "waypoints:\n"
    many = head + "".join(wp.format(n=i % 40)
                          for i in range(MAX_WAYPOINTS + 1))
    with pytest.raises(MissionError, match=rf"waypoints: {MAX_WAYPOINTS + 1} waypoints, "
                       rf"above the bound of {MAX_WAYPOINTS}"):
        parse_mission(many, "m.yaml")
    holds = head + "".join(wp.format(n=i) + "    hold_s: 3600\n" for i in range(5))
    with pytest.raises(MissionError) as info:
        parse_mission(holds, "m.yaml")
    assert re.search(r"waypoints\[4\]\.hold_s: the holds add up to 18000 s, above the bound "
                     rf"of {MAX_PLAN_DURATION_S:g} s", _one_line(info.value))
    slow = head + wp.format(n=0) + "  - north_m: 9000.0\n    east_m: 0.0\n    height_m: 5.0\n" \
        "    speed_m_s: 0.1\n"
    slow = slow.replace("geofence_radius_m: 50", "geofence_radius_m: 9500")
    with pytest.raises(MissionError, match=r"waypoints: the plan lasts \d+ s, above the bound"):
        parse_mission(slow, "m.yaml")


def test_shipped_files_load():
    assert load_mission(STADIUM).name == "stadium"
    for name in ("airframe_paper", "airframe_x"):
        load_airframe(CONFIG_DIR / f"{name}.yaml")
    for name in ("gains_paper", "gains_flight", "gains_radio"):
        load_gains(CONFIG_DIR / f"{name}.yaml")


def test_docs_list_every_range_the_code_holds():
    doc = (ROOT / "docs" / "inputs.md").read_text()
    for table in (RANGES, AIRFRAME_RANGES, GAINS_RANGES):
        for key, (lo, hi, unit) in table.items():
            assert f"| `{key}` | {lo:g} | {hi:g} | {unit} |" in doc, key
    assert f"at most {MAX_WAYPOINTS} waypoints" in doc


@pytest.mark.parametrize("src,old,new,pattern", [
    ("gains_flight.yaml", "version: 1", "version: true",
     r"gains_flight\.yaml:\d+: version: must be an integer, got True"),
    ("gains_flight.yaml", "name: flight-px4-cascade", "name: 42",
     r"gains_flight\.yaml:\d+: name: must be a non-empty string, got 42"),
    ("airframe_x.yaml", "name: table1-x", "name: ''",
     r"airframe_x\.yaml:\d+: name: must be a non-empty string, got ''"),
])
def test_configs_keep_the_rules_missions_keep(tmp_path, src, old, new, pattern):
    """One set of YAML validators (yamlio) for missions and configs: a boolean version, an
    empty or non-text name are refused in a config as in a mission (configs accepted
    them before)."""
    text = (CONFIG_DIR / src).read_text()
    assert old in text
    p = _write(tmp_path, src, text.replace(old, new, 1))
    loader = load_gains if src.startswith("gains") else load_airframe
    with pytest.raises(ConfigError) as info:
        loader(p)
    assert re.match(rf".*{pattern}", _one_line(info.value)), _one_line(info.value)


def test_a_missing_config_section_is_named_with_a_line(tmp_path):
    text = (CONFIG_DIR / "gains_flight.yaml").read_text()
    cut = text.index("rotational:")
    p = _write(tmp_path, "g.yaml", text[:cut])
    with pytest.raises(ConfigError) as info:
        load_gains(p)
    assert re.match(r".*g\.yaml:1: rotational: missing required section \(keys: A, J, Q, ",
                    _one_line(info.value)), _one_line(info.value)


def test_one_number_rule_for_missions_and_configs(tmp_path):
    """The same number read the same way in a mission and in a gains file: YAML 1.1's
    "1e-3 is text" trap is named in both."""
    text = (CONFIG_DIR / "gains_flight.yaml").read_text().replace("delta: 1.0 ", "delta: 1e-3 ", 1)
    p = _write(tmp_path, "g.yaml", text)
    with pytest.raises(ConfigError, match=r"translational\.delta: must be a number, got the "
                       r"text '1e-3' \(YAML reads exponents"):
        load_gains(p)
    with pytest.raises(MissionError, match=r"speed_m_s: must be a number, got the text "
                       r"'2e0' \(YAML reads exponents"):
        parse_mission(MISSION.replace("speed_m_s: 2.0", "speed_m_s: 2e0"), "m.yaml")
