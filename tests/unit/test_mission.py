"""Missions: the shipped files, PX4's projection of the stadium, plans, and every kind of
bad mission rejected with one error naming file:line: key."""

from __future__ import annotations

import dataclasses
import json
import math
import re

import numpy as np
import pytest

from ibsmc_offboard.errors import MissionError
from ibsmc_offboard.mission import MISSIONS_DIR, load_mission, parse_mission, plan
from ibsmc_offboard.trajectory import WaypointTrajectory

STADIUM = MISSIONS_DIR / "stadium.yaml"
SQUARE = MISSIONS_DIR / "paper_square.yaml"
HOVER = MISSIONS_DIR / "hover.yaml"


def dms(d: float, m: float, s: float) -> float:
    return d + m / 60.0 + s / 3600.0


# docs/math.md §7's table, decoded by hand (all N and E).
P = {"P1": (dms(24, 58, 5.9), dms(121, 11, 25.2)),
     "P2": (dms(24, 58, 6.9), dms(121, 11, 24.4)),
     "P3": (dms(24, 58, 6.1), dms(121, 11, 23.8)),
     "P4": (dms(24, 58, 5.5), dms(121, 11, 24.5))}


def px4_project(lat, lon, lat0, lon0):
    """docs/math.md §8, written out again here so the test does not trust geodesy.project."""
    R = 6_371_000.0
    la, lo, la0, lo0 = map(math.radians, (lat, lon, lat0, lon0))
    cos_c = min(1.0, max(-1.0, math.sin(la0) * math.sin(la)
                         + math.cos(la0) * math.cos(la) * math.cos(lo - lo0)))
    c = math.acos(cos_c)
    k = c / math.sin(c) if c > 0 else 1.0
    x = k * R * (math.cos(la0) * math.sin(la) - math.sin(la0) * math.cos(la) * math.cos(lo - lo0))
    y = k * R * math.cos(la) * math.sin(lo - lo0)
    return x, y


# ---------------------------------------------------------------------------------------
# The shipped missions


def test_stadium_loads_with_the_papers_coordinates():
    m = load_mission(STADIUM)
    assert m.kind == "geodetic"
    assert [w.name for w in m.waypoints] == ["P1", "P2", "P3", "P4", "P1_return"]
    for w in m.waypoints:
        lat, lon = P[w.name[:2]]
        assert w.lat_deg == pytest.approx(lat, abs=1e-12)
        assert w.lon_deg == pytest.approx(lon, abs=1e-12)
        assert w.height_m == 5.0
    assert m.takeoff_height_m == 5.0


def test_stadium_plan_matches_px4_projection_about_p1():
    m = load_mission(STADIUM)
    lat0, lon0 = P["P1"]
    pl = plan(m, lat0, lon0, 120.0)
    got = {name: (n, e, d) for name, n, e, d in pl.waypoints_ned}
    for name in ("P2", "P3", "P4"):
        gx, gy = px4_project(*P[name], lat0, lon0)
        n, e, d = got[name]
        assert math.hypot(n - gx, e - gy) < 0.01     # within 1 cm of PX4's projection
        assert d == -5.0
    # docs/math.md §7's rounded figures.
    for name, (n_ref, e_ref) in {"P2": (30.9, -22.4), "P3": (6.2, -39.2),
                                 "P4": (-12.4, -19.6)}.items():
        assert got[name][0] == pytest.approx(n_ref, abs=0.06)
        assert got[name][1] == pytest.approx(e_ref, abs=0.06)
    assert got["P1"] == (0.0, 0.0, -5.0) and got["P1_return"] == (0.0, 0.0, -5.0)


def test_stadium_projection_is_within_half_a_percent_of_wgs84():
    pymap3d = pytest.importorskip("pymap3d")
    m = load_mission(STADIUM)
    lat0, lon0 = P["P1"]
    pl = plan(m, lat0, lon0, 120.0)
    for name, n, e, _ in pl.waypoints_ned:
        if name.startswith("P1"):
            continue
        N, E, _ = pymap3d.geodetic2ned(*P[name], 125.0, lat0, lon0, 125.0)
        dist = math.hypot(N, E)
        # PX4's sphere differs from the WGS-84 ellipsoid by ~0.2-0.4 % here (docs/math.md §8).
        assert math.hypot(n - N, e - E) / dist < 0.005


def test_stadium_plan_figures_within_limits():
    m = load_mission(STADIUM)
    pl = plan(m, *P["P1"], 120.0)
    lim = m.limits
    assert pl.peak_speed_m_s <= 2.0 + 1e-9
    assert pl.peak_accel_m_s2 <= lim.max_accel_m_s2 + 1e-9
    assert pl.peak_jerk_m_s3 <= lim.max_jerk_m_s3 + 1e-9
    assert 0 < pl.peak_tilt_deg <= lim.max_tilt_deg
    assert pl.peak_yaw_rate_deg_s <= lim.max_yaw_rate_deg_s + 1e-9
    assert 60.0 < pl.duration_s < 120.0
    assert pl.max_distance_m <= lim.geofence_radius_m
    tr = pl.trajectory
    assert tr.sample(0.0).phase == "takeoff" and tr.sample(pl.duration_s).phase == "land"
    assert np.allclose(tr.sample(pl.duration_s).p, [0, 0, 0], atol=1e-9)
    # Corners P2, P3, P4 are blended within the mission's 2 m.
    for wp in tr.waypoint_passes[1:4]:
        assert not wp.stop and wp.radius_m <= 2.0 + 1e-9


def test_stadium_about_another_origin_shifts_the_waypoints():
    m = load_mission(STADIUM)
    lat0, lon0 = P["P1"]
    # An origin 10 m east of P1 (the vehicle's first GPS fix elsewhere).
    lon_shift = math.degrees(10.0 / (6_371_000.0 * math.cos(math.radians(lat0))))
    pl = plan(m, lat0, lon0 + lon_shift, 120.0, start_ned=(0.0, 0.0, 0.1))
    n, e = pl.waypoints_ned[0][1:3]
    assert n == pytest.approx(0.0, abs=1e-3) and e == pytest.approx(-10.0, abs=1e-3)
    assert pl.trajectory.sample(pl.duration_s).p[2] == pytest.approx(0.1)  # lands at its level


def test_paper_square_is_the_papers_square_lifted_to_5_m():
    m = load_mission(SQUARE)
    assert m.kind == "local"
    pl = plan(m, 24.97, 121.19, 100.0)
    # docs/math.md §6: (0,0), (3,4), (0,8), (-3,4), (0,0) in the paper's x, y; x -> north,
    # y -> east.
    assert [(n, e, d) for _, n, e, d in pl.waypoints_ned] == [
        (0.0, 0.0, -5.0), (3.0, 4.0, -5.0), (0.0, 8.0, -5.0), (-3.0, 4.0, -5.0),
        (0.0, 0.0, -5.0)]
    text = SQUARE.read_text(encoding="utf-8")
    assert "paper x -> north" in text and "paper y -> east" in text
    assert pl.peak_speed_m_s == pytest.approx(2.5)       # the paper's reference speed
    yaws = [pl.trajectory.sample(float(t)).yaw for t in np.linspace(0, pl.duration_s, 200)]
    assert max(abs(y) for y in yaws) < 1e-12             # yaw held at 0 as in the paper


def test_hover_mission():
    m = load_mission(HOVER)
    pl = plan(m, 24.97, 121.19, 100.0)
    phases = [iv[0] for iv in pl.trajectory.phase_intervals()]
    assert phases == ["takeoff", "hold", "land"]
    hold = pl.trajectory.phase_intervals()[1]
    assert hold[3] - hold[2] == pytest.approx(3.0)
    assert pl.trajectory.sample(0.5 * (hold[2] + hold[3])).p[2] == pytest.approx(-2.0)
    assert pl.duration_s < 15.0


@pytest.mark.parametrize("path", sorted(MISSIONS_DIR.glob("*.yaml")), ids=lambda p: p.name)
def test_every_line_of_the_shipped_missions_is_commented(path):
    for number, line in enumerate(path.read_text(encoding="utf-8").splitlines(), 1):
        if line.strip():
            assert "#" in line, f"{path.name}:{number} has no comment: {line!r}"
    load_mission(path)   # and each one loads


def test_plan_json_summary():
    pl = plan(load_mission(STADIUM), *P["P1"], 120.0)
    d = pl.to_json_dict()
    text = json.dumps(d, allow_nan=False)
    back = json.loads(text)
    for key in ("waypoints", "duration_s", "peak_speed_m_s", "peak_accel_m_s2",
                "peak_tilt_deg"):
        assert key in back
    assert list(back)[:5] == ["waypoints", "duration_s", "peak_speed_m_s",
                              "peak_accel_m_s2", "peak_tilt_deg"]
    assert [list(w) for w in back["waypoints"]] == [["name", "north_m", "east_m", "down_m"]] * 5
    assert back["waypoints"][1]["name"] == "P2"
    assert back["waypoints"][1]["north_m"] == pytest.approx(pl.waypoints_ned[1][1], abs=1e-4)
    assert back["duration_s"] == pytest.approx(pl.duration_s, abs=1e-3)
    assert back["peak_tilt_deg"] == pytest.approx(pl.peak_tilt_deg, abs=1e-3)


MINIMAL = """\
type: mission
version: 1
limits:
  geofence_radius_m: 30
  max_height_m: 10
waypoints:
  - north_m: 0
    east_m: 0
    height_m: 3
  - north_m: 20
    east_m: 0
    height_m: 3
"""


def test_defaults_of_a_minimal_mission():
    m = parse_mission(MINIMAL, "minimal.yaml")
    assert [w.name for w in m.waypoints] == ["WP1", "WP2"]
    assert m.waypoints[1].speed_m_s == 5.0          # PX4 MPC_XY_CRUISE
    assert m.waypoints[1].blend_radius_m == 1.0
    assert m.yaw_mode == "track" and m.takeoff_height_m == 3.0
    assert m.climb_speed_m_s == 1.5 and m.descent_speed_m_s == 0.7
    assert m.takeoff_hold_s == 1.0
    lim = m.limits
    assert (lim.max_speed_m_s, lim.max_accel_m_s2, lim.max_jerk_m_s3, lim.max_tilt_deg) == (
        12.0, 3.0, 4.0, 45.0)
    # The default cruise speed never exceeds a lower max speed.
    m2 = parse_mission(MINIMAL.replace("  max_height_m: 10\n",
                                       "  max_height_m: 10\n  max_speed_m_s: 3\n"), "m2.yaml")
    assert m2.waypoints[1].speed_m_s == 3.0


def test_decimal_degrees_and_dms_give_the_same_plan(tmp_path):
    def to_decimal(match: re.Match[str]) -> str:
        d, m_, s = (float(x) for x in match.groups()[:3])
        return repr(dms(d, m_, s))

    text = re.sub(r"(\d+)°(\d+)'([\d.]+)\"([NE])", to_decimal,
                  STADIUM.read_text(encoding="utf-8"))
    assert "°" not in text
    f = tmp_path / "stadium_decimal.yaml"
    f.write_text(text, encoding="utf-8")
    a = plan(load_mission(STADIUM), *P["P1"], 0.0)
    b = plan(load_mission(f), *P["P1"], 0.0)
    for wa, wb in zip(a.waypoints_ned, b.waypoints_ned, strict=True):
        assert wa[0] == wb[0] and np.allclose(wa[1:], wb[1:], atol=1e-9)


def test_per_leg_speed_in_the_plan():
    text = MINIMAL.replace("  - north_m: 20\n", "  - north_m: 20\n    speed_m_s: 1.25\n")
    text += "takeoff:\n  climb_speed_m_s: 1.0\n"
    pl = plan(parse_mission(text, "speed.yaml"), 0.0, 0.0, 0.0)
    assert pl.peak_speed_m_s == pytest.approx(1.25)


# ---------------------------------------------------------------------------------------
# Bad missions: one MissionError naming file:line: key

BASE = """\
type: mission
version: 1
name: base
speed_m_s: 2.0
blend_radius_m: 1.0
yaw_mode: track
takeoff:
  height_m: 5.0
  climb_speed_m_s: 1.0
  hold_s: 1.0
land:
  descent_speed_m_s: 0.7
limits:
  max_speed_m_s: 5.0
  max_climb_m_s: 2.0
  max_descent_m_s: 1.0
  max_accel_m_s2: 2.0
  max_jerk_m_s3: 3.0
  max_tilt_deg: 30.0
  geofence_radius_m: 50.0
  max_height_m: 20.0
  min_height_m: 1.0
waypoints:
  - name: A
    north_m: 0.0
    east_m: 0.0
    height_m: 5.0
  - name: B
    north_m: 10.0
    east_m: 0.0
    height_m: 5.0
  - name: C
    north_m: 10.0
    east_m: 10.0
    height_m: 5.0
"""

GEO = """\
type: mission
version: 1
limits:
  geofence_radius_m: 80.0
  max_height_m: 20.0
waypoints:
  - name: P1
    lat_deg: 24°58'05.9"N
    lon_deg: 121°11'25.2"E
    height_m: 5.0
  - name: P2
    lat_deg: 24°58'06.9"N
    lon_deg: 121°11'24.4"E
    height_m: 5.0
"""

E = "  #ERR"
WAYPOINTS_BLOCK = BASE[BASE.index("waypoints:"):]
WP_B = "  - name: B\n    north_m: 10.0\n    east_m: 0.0\n    height_m: 5.0\n"
WP_C = "  - name: C\n    north_m: 10.0\n    east_m: 10.0\n    height_m: 5.0\n"
TAKEOFF = "takeoff:\n  height_m: 5.0\n  climb_speed_m_s: 1.0\n  hold_s: 1.0\n"
ACCEL_TILT = "  max_accel_m_s2: 2.0\n  max_jerk_m_s3: 3.0\n  max_tilt_deg: 30.0\n"
GEO_LAT2 = "    lat_deg: 24°58'06.9\"N\n"
GEO_LON2 = "    lon_deg: 121°11'24.4\"E\n"

# (id, base text, old, new, key): ``old`` occurs once in the base; the line of the result
# holding "#ERR" is the one the error must name.
BAD = [
    # unknown keys
    ("unknown_top_key", BASE, "blend_radius_m: 1.0\n",
     f"blend_radius_m: 1.0\nspeeed_m_s: 2{E}\n", "speeed_m_s"),
    ("unknown_waypoint_key", BASE, "  - name: B\n", f"  - name: B\n    heigth_m: 5{E}\n",
     "waypoints[1].heigth_m"),
    ("unknown_limits_key", BASE, "  min_height_m: 1.0\n",
     f"  min_height_m: 1.0\n  max_alt_m: 3{E}\n", "limits.max_alt_m"),
    ("unknown_takeoff_key", BASE, "  hold_s: 1.0\n", f"  hold_s: 1.0\n  height_ft: 3{E}\n",
     "takeoff.height_ft"),
    ("duplicate_yaml_key", BASE, "  - name: B\n    north_m: 10.0\n",
     f"  - name: B\n    north_m: 10.0\n    north_m: 11.0{E}\n", "waypoints[1].north_m"),
    # wrong types
    ("wrong_type_speed", BASE, "speed_m_s: 2.0\n", f"speed_m_s: fast{E}\n", "speed_m_s"),
    ("wrong_type_waypoints", BASE, WAYPOINTS_BLOCK, f"waypoints: 5{E}\n", "waypoints"),
    ("wrong_type_takeoff", BASE, TAKEOFF, f"takeoff: 3{E}\n", "takeoff"),
    ("wrong_type_bool_hold", BASE, "  - name: B\n", f"  - name: B\n    hold_s: yes{E}\n",
     "waypoints[1].hold_s"),
    ("wrong_type_name", BASE, "  - name: B\n", f"  - name: [1, 2]{E}\n", "waypoints[1].name"),
    ("wrong_type_waypoint_item", BASE, WP_C, f"  - just a string{E}\n", "waypoints[2]"),
    ("wrong_file_type", BASE, "type: mission\n", f"type: airframe{E}\n", "type"),
    ("unsupported_version", BASE, "version: 1\n", f"version: 2{E}\n", "version"),
    ("boolean_version", BASE, "version: 1\n", f"version: true{E}\n", "version"),
    ("bad_yaw_mode", BASE, "yaw_mode: track\n", f"yaw_mode: spin{E}\n", "yaw_mode"),
    # impossible values
    ("not_finite", BASE, "speed_m_s: 2.0\n", f"speed_m_s: .nan{E}\n", "speed_m_s"),
    ("exponent_read_as_text", BASE, "  - name: B\n", f"  - name: B\n    hold_s: 1e-3{E}\n",
     "waypoints[1].hold_s"),
    ("negative_hold", BASE, "  - name: B\n", f"  - name: B\n    hold_s: -1{E}\n",
     "waypoints[1].hold_s"),
    ("zero_speed", BASE, "  - name: B\n", f"  - name: B\n    speed_m_s: 0{E}\n",
     "waypoints[1].speed_m_s"),
    ("negative_blend", BASE, "blend_radius_m: 1.0\n", f"blend_radius_m: -1{E}\n",
     "blend_radius_m"),
    ("tilt_above_px4_cap", BASE, "  max_tilt_deg: 30.0\n", f"  max_tilt_deg: 95{E}\n",
     "limits.max_tilt_deg"),
    ("min_height_above_max", BASE, "  min_height_m: 1.0\n", f"  min_height_m: 30{E}\n",
     "limits.min_height_m"),
    ("down_and_height", BASE, "  - name: B\n    north_m: 10.0\n",
     f"  - name: B{E}\n    north_m: 10.0\n    down_m: -5.0\n", "waypoints[1]"),
    ("missing_position", BASE, "  - name: C\n    north_m: 10.0\n    east_m: 10.0\n",
     f"  - name: C{E}\n", "waypoints[2]"),
    ("missing_east", BASE, "  - name: C\n    north_m: 10.0\n    east_m: 10.0\n",
     f"  - name: C{E}\n    north_m: 10.0\n", "waypoints[2].east_m"),
    ("fixed_yaw_without_yaw", BASE, "yaw_mode: track\n", f"yaw_mode: fixed{E}\n", "yaw_mode"),
    ("mission_yaw_in_track_mode", BASE, "yaw_mode: track\n",
     f"yaw_mode: track\nyaw_deg: 10{E}\n", "yaw_deg"),
    ("waypoint_yaw_in_track_mode", BASE, "  - name: B\n", f"  - name: B\n    yaw_deg: 90{E}\n",
     "waypoints[1].yaw_deg"),
    ("mixed_kinds", BASE, "  - name: C\n    north_m: 10.0\n    east_m: 10.0\n",
     f"  - name: C{E}\n    lat_deg: 24.9\n    lon_deg: 121.1\n", "waypoints[2]"),
    ("bad_dms", GEO, GEO_LAT2, f"    lat_deg: 24°58'06.9\"Q{E}\n", "waypoints[1].lat_deg"),
    ("dms_seconds_60", GEO, GEO_LAT2, f"    lat_deg: 24°58'61.0\"N{E}\n",
     "waypoints[1].lat_deg"),
    ("latitude_out_of_range", GEO, GEO_LAT2, f"    lat_deg: 95.0{E}\n",
     "waypoints[1].lat_deg"),
    ("longitude_hemisphere", GEO, GEO_LON2, f"    lon_deg: 121°11'24.4\"N{E}\n",
     "waypoints[1].lon_deg"),
    ("geodetic_with_down", GEO, "    height_m: 5.0\n  - name: P2\n",
     f"    down_m: -5.0{E}\n  - name: P2\n", "waypoints[0].down_m"),
    # zero waypoints, missing sections, duplicate names
    ("zero_waypoints", BASE, WAYPOINTS_BLOCK, f"waypoints: []{E}\n", "waypoints"),
    ("missing_waypoints", BASE.replace(WAYPOINTS_BLOCK, ""), "type: mission\n",
     f"type: mission{E}\n", "waypoints"),
    ("missing_geofence", BASE.replace("  geofence_radius_m: 50.0\n", ""), "limits:\n",
     f"limits:{E}\n", "limits.geofence_radius_m"),
    ("missing_limits", BASE[:BASE.index("limits:")] + WAYPOINTS_BLOCK, "type: mission\n",
     f"type: mission{E}\n", "limits"),
    ("duplicate_names", BASE, "  - name: C\n", f"  - name: A{E}\n", "waypoints[2].name"),
    # geofence and heights
    ("outside_geofence", BASE, "  - name: B\n    north_m: 10.0\n",
     f"  - name: B{E}\n    north_m: 60.0\n", "waypoints[1]"),
    ("height_above_max", BASE, WP_C, WP_C.replace("height_m: 5.0", f"height_m: 25.0{E}"),
     "waypoints[2].height_m"),
    ("height_below_min", BASE, WP_C, WP_C.replace("height_m: 5.0", f"height_m: 0.5{E}"),
     "waypoints[2].height_m"),
    ("down_below_ground", BASE, WP_B, WP_B.replace("height_m: 5.0", f"down_m: 2.0{E}"),
     "waypoints[1].down_m"),
    ("takeoff_above_max", BASE, "takeoff:\n  height_m: 5.0\n",
     f"takeoff:\n  height_m: 30{E}\n", "takeoff.height_m"),
    ("geodetic_spread_beyond_fence", GEO, "  - name: P2\n" + GEO_LAT2,
     f"  - name: P2{E}\n    lat_deg: 24°59'06.9\"N\n", "waypoints[1]"),
    # legs and limits the vehicle cannot fly
    ("speed_above_max", BASE, "  - name: B\n", f"  - name: B\n    speed_m_s: 6.0{E}\n",
     "waypoints[1].speed_m_s"),
    ("mission_speed_above_max", BASE, "speed_m_s: 2.0\n", f"speed_m_s: 7.0{E}\n",
     "speed_m_s"),
    ("accel_needs_too_much_tilt", BASE, "  max_accel_m_s2: 2.0\n",
     f"  max_accel_m_s2: 6.0{E}\n", "limits.max_accel_m_s2"),
    ("accel_above_g", BASE, ACCEL_TILT,   # even at a tilt limit of 89 deg
     ACCEL_TILT.replace("2.0", f"10.0{E}").replace("30.0", "89.0"), "limits.max_accel_m_s2"),
    ("climb_above_max", BASE, "  climb_speed_m_s: 1.0\n", f"  climb_speed_m_s: 2.5{E}\n",
     "takeoff.climb_speed_m_s"),
    ("descent_above_max", BASE, "  descent_speed_m_s: 0.7\n",
     f"  descent_speed_m_s: 1.2{E}\n", "land.descent_speed_m_s"),
    ("leg_climbs_too_fast", BASE, WP_C,   # 14 m up over 17.2 m at 4 m/s: 3.3 m/s > 2
     WP_C.replace("height_m: 5.0", f"height_m: 19.0\n    speed_m_s: 4.0{E}"),
     "waypoints[2].speed_m_s"),
    ("leg_descends_too_fast", BASE, WP_B + "  - name: C\n",   # 10 m down over 14.1 m at 2 m/s
     WP_B.replace("5.0", "15.0") + f"  - name: C{E}\n", "waypoints[2]"),
]


@pytest.mark.parametrize("case, base, old, new, key", BAD, ids=[c[0] for c in BAD])
def test_bad_mission_is_rejected_naming_file_line_and_key(tmp_path, case, base, old, new, key):
    assert base.count(old) == 1, "test case must change exactly one place"
    text = base.replace(old, new)
    line = next(i for i, ln in enumerate(text.splitlines(), 1) if "#ERR" in ln)
    path = tmp_path / f"{case}.yaml"
    path.write_text(text, encoding="utf-8")
    with pytest.raises(MissionError) as info:
        load_mission(path)
    msg = str(info.value)
    assert msg.startswith(f"{path}:{line}: {key}: "), msg
    assert "\n" not in msg
    assert info.value.file == str(path) and info.value.line == line and info.value.key == key


def test_the_good_bases_load():
    parse_mission(BASE, "base.yaml")
    parse_mission(GEO, "geo.yaml")


def test_yaml_syntax_error_names_file_and_line(tmp_path):
    path = tmp_path / "syntax.yaml"
    path.write_text(BASE.replace("speed_m_s: 2.0\n", "speed_m_s: [2.0\n"), encoding="utf-8")
    with pytest.raises(MissionError) as info:
        load_mission(path)
    assert str(info.value).startswith(f"{path}:") and info.value.line is not None


def test_missing_file():
    with pytest.raises(MissionError, match="file not found"):
        load_mission("/nonexistent/mission.yaml")


# ---------------------------------------------------------------------------------------
# Plan-time checks (need the vehicle's origin and position)


def line_of(text: str, needle: str) -> int:
    return next(i for i, ln in enumerate(text.splitlines(), 1) if needle in ln)


def test_geodetic_waypoint_outside_the_fence_about_the_vehicles_origin(tmp_path):
    path = tmp_path / "geo.yaml"
    path.write_text(GEO, encoding="utf-8")
    m = load_mission(path)
    lat0, lon0 = P["P1"]
    plan(m, lat0, lon0, 0.0)                     # fine about P1
    far_lat = lat0 - math.degrees(60.0 / 6_371_000.0)   # origin 60 m south of P1
    with pytest.raises(MissionError) as info:
        plan(m, far_lat, lon0, 0.0)
    # P2 is ~91 m from that origin, outside the 80 m fence; P1 (60 m) is inside.
    assert str(info.value).startswith(f"{path}:{line_of(GEO, '- name: P2')}: waypoints[1]: ")


def test_start_outside_the_fence(tmp_path):
    path = tmp_path / "base.yaml"
    path.write_text(BASE, encoding="utf-8")
    m = load_mission(path)
    with pytest.raises(MissionError) as info:
        plan(m, 0.0, 0.0, 0.0, start_ned=(60.0, 0.0, 0.0))
    assert str(info.value).startswith(
        f"{path}:{line_of(BASE, 'geofence_radius_m')}: limits.geofence_radius_m: ")


def test_start_above_the_takeoff_height(tmp_path):
    path = tmp_path / "base.yaml"
    path.write_text(BASE, encoding="utf-8")
    with pytest.raises(MissionError) as info:
        plan(load_mission(path), 0.0, 0.0, 0.0, start_ned=(0.0, 0.0, -6.0))
    assert str(info.value).startswith(f"{path}:{line_of(BASE, '  height_m: 5.0')}: "
                                      "takeoff.height_m: ")


def test_planned_path_is_checked_against_the_fence(tmp_path, monkeypatch):
    """The planner keeps blends inside the waypoints' hull, so the path check cannot fire
    on its own; a planner fault (simulated) must still be caught, naming the waypoint."""
    path = tmp_path / "base.yaml"
    path.write_text(BASE, encoding="utf-8")
    m = load_mission(path)
    original = WaypointTrajectory.sample

    def faulty(self, t):
        s = original(self, t)
        if s.phase == "track" and s.waypoint_index == 2:
            return dataclasses.replace(s, p=s.p + np.array([45.0, 0.0, 0.0]))
        return s

    monkeypatch.setattr(WaypointTrajectory, "sample", faulty)
    with pytest.raises(MissionError) as info:
        plan(m, 0.0, 0.0, 0.0)
    assert str(info.value).startswith(f"{path}:{line_of(BASE, '- name: C')}: waypoints[2]: ")
    assert "planned path" in str(info.value)


def test_bad_origin_is_a_value_error():
    m = load_mission(STADIUM)
    with pytest.raises(ValueError):
        plan(m, 95.0, 0.0, 0.0)
    with pytest.raises(ValueError):
        plan(m, float("nan"), 0.0, 0.0)
    with pytest.raises(ValueError):
        plan(m, *P["P1"], 0.0, start_ned=(0.0, 0.0))


# ---------------------------------------------------------------------------------------
# Property: any local mission either fails with a located error or plans within limits

hyp = pytest.importorskip("hypothesis")
st = hyp.strategies


@hyp.settings(max_examples=30, deadline=None,
              suppress_health_check=[hyp.HealthCheck.too_slow])
@hyp.given(wps=st.lists(st.tuples(st.floats(-35, 35), st.floats(-35, 35), st.floats(2, 15),
                                  st.floats(0.5, 5.0), st.floats(0, 3), st.sampled_from([0, 0, 1])),
                        min_size=1, max_size=5),
           accel=st.floats(0.5, 3.0), jerk=st.floats(0.5, 5.0),
           start=st.tuples(st.floats(-5, 5), st.floats(-5, 5), st.floats(-0.5, 0.5)))
def test_property_local_missions(wps, accel, jerk, start):
    lines = ["type: mission", "version: 1", "limits:", "  geofence_radius_m: 50",
             "  max_height_m: 20", "  max_speed_m_s: 5", f"  max_accel_m_s2: {accel:.9f}",
             f"  max_jerk_m_s3: {jerk:.9f}", "  max_tilt_deg: 30", "waypoints:"]
    for n, e, h, v, r, hold in wps:
        lines += [f"  - north_m: {n:.9f}", f"    east_m: {e:.9f}", f"    height_m: {h:.9f}",
                  f"    speed_m_s: {v:.9f}", f"    blend_radius_m: {r:.9f}",
                  f"    hold_s: {hold}"]
    text = "\n".join(lines) + "\n"
    try:
        m = parse_mission(text, "prop.yaml")
        pl = plan(m, 0.0, 0.0, 0.0, start_ned=start)
    except MissionError as exc:
        # Only a leg too steep for the climb/descent limits may be refused here.
        assert re.match(r"prop\.yaml:\d+: waypoints\[\d+\](\.speed_m_s)?: the leg to ", str(exc))
        return
    lim = m.limits
    # Legs at their speeds; takeoff and landing at the default climb and descent speeds.
    assert pl.peak_speed_m_s <= max(*(w[3] for w in wps), 1.5, 0.7) * (1 + 1e-9)
    assert pl.peak_accel_m_s2 <= lim.max_accel_m_s2 * (1 + 1e-9)
    assert pl.peak_jerk_m_s3 <= lim.max_jerk_m_s3 * (1 + 1e-9)
    assert pl.peak_tilt_deg <= lim.max_tilt_deg
    assert pl.max_distance_m <= lim.geofence_radius_m + 1e-6
    assert pl.max_height_m <= lim.max_height_m + 1e-6
    end = pl.trajectory.sample(pl.duration_s)
    assert np.allclose(end.p[2], start[2], atol=1e-6)
    assert [iv[0] for iv in pl.trajectory.phase_intervals()][-1] == "land"
