"""QGroundControl missions: .plan and QGC WPL read as missions, one error per item it
cannot fly, and YAML -> .plan -> YAML keeping the waypoints (ibsmc_offboard/mission/qgc.py)."""

from __future__ import annotations

import copy
import json
import math
import subprocess
import sys
from pathlib import Path
from typing import Any

import pytest

from ibsmc_offboard.errors import MissionError
from ibsmc_offboard.geodesy import project
from ibsmc_offboard.mission import load_mission, parse_mission, plan
from ibsmc_offboard.mission.dump import mission_yaml
from ibsmc_offboard.mission.qgc import export_plan

ROOT = Path(__file__).resolve().parents[2]
DOCS_PLAN = ROOT / "tests" / "data" / "qgc" / "qgc_docs_example.plan"
HOME = (47.3977419, 8.545594, 487.989)


def item(cmd: int, params: list[Any], frame: int = 3) -> dict[str, Any]:
    return {"autoContinue": True, "command": cmd, "doJumpId": 1, "frame": frame,
            "params": params, "type": "SimpleItem"}


def a_plan(*items: dict[str, Any]) -> dict[str, Any]:
    return {"fileType": "Plan", "geoFence": {"circles": [], "polygons": [], "version": 2},
            "groundStation": "QGroundControl", "rallyPoints": {"points": [], "version": 2},
            "version": 1,
            "mission": {"cruiseSpeed": 15, "firmwareType": 12, "globalPlanAltitudeMode": 1,
                        "hoverSpeed": 3, "items": list(items),
                        "plannedHomePosition": list(HOME), "vehicleType": 2, "version": 2}}


def north_of_home(m: float, east: float = 0.0) -> tuple[float, float]:
    from ibsmc_offboard.geodesy import reproject
    return reproject(m, east, HOME[0], HOME[1])


def parse(plan_doc: dict[str, Any]) -> Any:
    return parse_mission(json.dumps(plan_doc, indent=4), "p.plan")


def test_qgroundcontrols_documented_example_reads_as_takeoff_then_its_position() -> None:
    m = load_mission(DOCS_PLAN)
    assert m.takeoff_height_m == 50.0
    assert len(m.waypoints) == 1
    wp = m.waypoints[0]
    assert (wp.lat_deg, wp.lon_deg, wp.height_m) == (47.3985099, 8.5451002, 50.0)
    assert wp.speed_m_s == 5.0                         # hoverSpeed
    assert wp.lat_deg is not None and wp.lon_deg is not None
    n, e = project(wp.lat_deg, wp.lon_deg, HOME[0], HOME[1])
    assert m.limits.geofence_radius_m >= math.hypot(n, e) + 10
    assert m.limits.max_height_m >= 55


def test_items_read_as_px4_flies_them() -> None:
    a, b, c = north_of_home(10), north_of_home(10, 10), north_of_home(0, 10)
    m = parse(a_plan(
        item(22, [0, 0, 0, None, HOME[0], HOME[1], 5]),            # takeoff over home
        item(93, [2, -1, -1, -1, 0, 0, 0], frame=2),                # delay: takeoff hold
        item(16, [1.5, 2.0, 0, None, *a, 6]),
        item(178, [1, 4.0, -1, 0, 0, 0, 0], frame=2),               # legs after: 4 m/s
        item(19, [3, 0, 25, None, *b, HOME[2] + 7], frame=0),       # loiter, AMSL
        item(206, [5, 0, 1, 0, 0, 0, 0], frame=2),                  # camera: passed
        item(21, [0, 0, 0, None, *c, 0]),                           # land elsewhere
    ))
    assert m.takeoff_height_m == 5 and m.takeoff_hold_s == 2
    hs = [(w.name, round(w.height_m, 6), w.hold_s, w.speed_m_s, w.blend_radius_m)
          for w in m.waypoints]
    assert hs == [("item 3", 6.0, 1.5, 3.0, 2.0), ("item 5", 7.0, 3.0, 4.0, 1.0),
                  ("item 7", 7.0, 0.0, 4.0, 1.0)]
    assert m.yaw_mode == "track"


def test_return_to_launch_flies_home_at_the_last_height() -> None:
    m = parse(a_plan(item(22, [0, 0, 0, None, 0, 0, 5]),
                     item(16, [0, 0, 0, 90, *north_of_home(20), 8]),
                     item(20, [0, 0, 0, 0, 0, 0, 0], frame=2)))
    assert m.yaw_mode == "waypoint" and m.waypoints[0].yaw_deg == 90
    last = m.waypoints[-1]
    assert (last.lat_deg, last.lon_deg, last.height_m) == (HOME[0], HOME[1], 8)


@pytest.mark.parametrize(("items", "needle"), [
    ([item(17, [0, 0, 0, None, *north_of_home(5), 5])], "items[0] (item 1, "
     "NAV_LOITER_UNLIM): NAV_LOITER_UNLIM: it loiters for ever"),
    ([item(16, [0, 0, 0, None, *north_of_home(5), 5], frame=10)],
     "items[0] (item 1, NAV_WAYPOINT): MAV_FRAME 10 is not flown"),
    ([item(16, [0, 0, 0, None, *north_of_home(5), 5]), item(177, [1, 2, 0, 0, 0, 0, 0], 2)],
     "items[1] (item 2, DO_JUMP): DO_JUMP: jumps are not flown"),
    ([item(16, [0, 0, 0, None, *north_of_home(5), 5]), item(21, [0] * 7),
      item(16, [0, 0, 0, None, *north_of_home(9), 5])],
     "items[2] (item 3, NAV_WAYPOINT): follows the mission's end"),
    ([item(16, [0, 0, 0, None, *north_of_home(5), 0.2])],
     "items[0] (item 1, NAV_WAYPOINT): waypoint 'item 1' height 0.2 m is below"),
    ([item(16, [-1, 0, 0, None, *north_of_home(5), 5])], "hold time (param1) -1 s"),
    ([item(16, [0, 0, 0, None, 0, 0, 5])], "has no position"),
    ([item(178, [2, 1.0, -1, 0, 0, 0, 0], 2)], "climb and descent speeds are not flown"),
    ([item(84, [0, 0, 0, None, *north_of_home(5), 5])], "NAV_VTOL_TAKEOFF: ibsmc-fly cannot"),
])
def test_an_item_it_cannot_fly_is_one_line_naming_the_item(items: list[Any], needle: str
                                                           ) -> None:
    with pytest.raises(MissionError) as ei:
        parse(a_plan(*items))
    text = str(ei.value)
    assert "\n" not in text and text.startswith("p.plan:")
    assert needle in text, text
    line = int(text.split(":")[1])
    assert line > 1                                 # the item's own line in the file


def test_an_integer_past_floats_range_is_one_line_naming_the_param() -> None:
    """Found by the fuzz bench's plan surface (an OverflowError traceback before)."""
    with pytest.raises(MissionError) as ei:
        parse(a_plan(item(16, [0, 0, 0, None, *north_of_home(5), 10**400])))
    text = str(ei.value)
    assert "\n" not in text and "items[0].params[6]: must be a number or null" in text, text


@pytest.mark.parametrize("where,value,needle", [
    ("vehicleType", {}, "vehicleType: MAV_TYPE {} is not a multicopter"),
    ("hoverSpeed", 10**400, "hoverSpeed: must be a speed > 0 m/s"),
    ("plannedHomePosition", [10**400, 8.5, 400.0], "plannedHomePosition: must be"),
])
def test_hostile_plan_fields_found_by_the_fuzz_bench_are_one_line(where: str, value: Any,
                                                                 needle: str) -> None:
    """A dict for vehicleType was a TypeError, a 401-digit number an OverflowError."""
    doc = a_plan(item(16, [0, 0, 0, None, *north_of_home(5), 5]))
    doc["mission"][where] = value
    with pytest.raises(MissionError) as ei:
        parse(doc)
    text = str(ei.value)
    assert "\n" not in text and needle in text, text


def test_bad_plan_files_are_one_line_errors() -> None:
    for text, needle in (("{", "not valid JSON"), ('{"fileType": "Mission"}', "fileType"),
                         (json.dumps({**a_plan(), "version": 3}), "plan file version 3"),
                         (json.dumps(a_plan()), "the plan has no mission items")):
        with pytest.raises(MissionError, match=needle):
            parse_mission(text, "p.plan")
    fixed_wing = a_plan(item(16, [0, 0, 0, None, *north_of_home(5), 5]))
    fixed_wing["mission"]["vehicleType"] = 1
    with pytest.raises(MissionError, match="vehicleType: MAV_TYPE 1 is not a multicopter"):
        parse(fixed_wing)


def test_complex_items_fly_their_saved_simple_items() -> None:
    survey = {"type": "ComplexItem", "complexItemType": "survey", "version": 5,
              "TransectStyleComplexItem": {"Items": [
                  item(16, [0, 0, 0, None, *north_of_home(5), 5]),
                  item(206, [10, 0, 1, 0, 0, 0, 0], 2),
                  item(16, [0, 0, 0, None, *north_of_home(5, 5), 5])]}}
    m = parse(a_plan(item(22, [0, 0, 0, None, 0, 0, 5]), survey))
    assert [w.name for w in m.waypoints] == ["item 2", "item 4"]
    no_items = copy.deepcopy(survey)
    no_items["TransectStyleComplexItem"] = {}
    with pytest.raises(MissionError, match="holds no saved"):
        parse(a_plan(no_items))


def test_qgc_wpl_110_item_zero_is_home() -> None:
    a, b = north_of_home(10), north_of_home(10, 10)
    rows = ["QGC WPL 110",
            f"0\t1\t0\t16\t0\t0\t0\t0\t{HOME[0]}\t{HOME[1]}\t{HOME[2]}\t1",
            "1\t0\t3\t22\t0\t0\t0\t0\t0\t0\t4\t1",
            f"2\t0\t3\t16\t2\t0\t0\t0\t{a[0]}\t{a[1]}\t4\t1",
            f"3\t0\t0\t16\t0\t0\t0\t0\t{b[0]}\t{b[1]}\t{HOME[2] + 6}\t1",
            "4\t0\t3\t21\t0\t0\t0\t0\t0\t0\t0\t1"]
    m = parse_mission("\n".join(rows) + "\n", "m.waypoints")
    assert [(w.name, round(w.height_m, 6), w.hold_s) for w in m.waypoints] == [
        ("item 2", 4.0, 2.0), ("item 3", 6.0, 0.0)]
    with pytest.raises(MissionError, match=r"m.waypoints:3: item 1 \(NAV_LOITER_UNLIM\)"):
        parse_mission("\n".join(rows[:2] + [rows[2].replace("\t22\t", "\t17\t")]),
                      "m.waypoints")
    with pytest.raises(MissionError, match="m.waypoints:2: 3 fields"):
        parse_mission("QGC WPL 110\n0 1 0\n", "m.waypoints")


@pytest.mark.parametrize("name", ["stadium.yaml", "paper_square.yaml", "hover.yaml"])
def test_yaml_to_plan_to_yaml_keeps_the_waypoints_to_a_millimetre(name: str,
                                                                  tmp_path: Path) -> None:
    src = load_mission(ROOT / "missions" / name)
    origin = None if src.kind == "geodetic" else HOME
    plan_path = tmp_path / "m.plan"
    plan_path.write_text(json.dumps(export_plan(src, origin), indent=4))
    back = load_mission(plan_path)
    yaml_path = tmp_path / "m.yaml"
    yaml_path.write_text(mission_yaml(back))
    again = load_mission(yaml_path)
    w0 = src.waypoints[0]
    if origin is None:
        assert w0.lat_deg is not None and w0.lon_deg is not None
        o = (w0.lat_deg, w0.lon_deg, 30.0)
    else:
        o = origin
    p0, p2 = plan(src, *o), plan(again, *o)
    assert len(p0.waypoints_ned) == len(p2.waypoints_ned)
    for (_, *a), (_, *b) in zip(p0.waypoints_ned, p2.waypoints_ned, strict=True):
        assert max(abs(x - y) for x, y in zip(a, b, strict=True)) < 1e-3
    for w0, w2 in zip(src.waypoints, again.waypoints, strict=True):
        assert (w0.speed_m_s, w0.hold_s, w0.blend_radius_m) == (w2.speed_m_s, w2.hold_s,
                                                                w2.blend_radius_m)
    assert (again.limits, again.takeoff_height_m, again.takeoff_hold_s, again.yaw_mode) == (
        src.limits, src.takeoff_height_m, src.takeoff_hold_s, src.yaw_mode)
    assert abs(p0.duration_s - p2.duration_s) < 1e-6


def test_export_plan_cli_writes_what_qgroundcontrol_documents(tmp_path: Path) -> None:
    out = tmp_path / "s.plan"
    fly = Path(sys.executable).with_name("ibsmc-fly")
    r = subprocess.run([str(fly), str(ROOT / "missions" / "stadium.yaml"), "--export-plan",
                        str(out)], capture_output=True, text=True, timeout=60)
    assert r.returncode == 0, r.stderr
    doc = json.loads(out.read_text())
    assert (doc["fileType"], doc["version"], doc["mission"]["version"]) == ("Plan", 1, 2)
    assert {"geoFence", "rallyPoints", "groundStation"} <= set(doc)
    cmds = [it["command"] for it in doc["mission"]["items"]]
    assert cmds[0] == 22 and cmds[-1] == 21 and cmds.count(16) == 5
    for it in doc["mission"]["items"]:
        assert it["type"] == "SimpleItem" and len(it["params"]) == 7
    r = subprocess.run([str(fly), str(ROOT / "missions" / "hover.yaml"), "--export-plan",
                        str(out)], capture_output=True, text=True, timeout=60)
    assert r.returncode == 2 and "needs --origin" in r.stderr and "Traceback" not in r.stderr


def test_a_home_altitude_of_null_as_qgroundcontrol_saves_it_without_a_vehicle() -> None:
    doc = a_plan(item(22, [0, 0, 0, None, 0, 0, 10]),
                 item(16, [0, 0, 0, None, *north_of_home(30), 10]),
                 item(20, [0, 0, 0, 0, 0, 0, 0], frame=2))
    doc["mission"]["plannedHomePosition"] = [HOME[0], HOME[1], None]
    m = parse(doc)
    assert [w.name for w in m.waypoints] == ["item 2", "item 3"]
    doc["mission"]["items"][1]["frame"] = 0           # AMSL needs the home's altitude
    with pytest.raises(MissionError, match=r"items\[1\].*needs the plan's home altitude"):
        parse(doc)


def test_a_yaml_mission_in_flow_style_stays_yaml() -> None:
    text = ("{type: mission, version: 1, limits: {geofence_radius_m: 10, max_height_m: 5},"
            " waypoints: [{north_m: 0, east_m: 0, height_m: 2}]}")
    assert parse_mission(text, "flow.yaml").waypoints[0].height_m == 2.0
    assert parse(a_plan(item(16, [0, 0, 0, None, *north_of_home(5), 5]))).kind == "geodetic"
    as_json = json.dumps(a_plan(item(16, [0, 0, 0, None, *north_of_home(5), 5])))
    assert parse_mission(as_json, "no_suffix").waypoints[0].name == "item 1"


@pytest.mark.parametrize("mutate", [
    lambda d: d["mission"].__setitem__("plannedHomePosition", [1e9, 8.5, 400]),
    lambda d: d["mission"].__setitem__("plannedHomePosition", [47.0, 8.5, 1e300]),
    lambda d: d["mission"].__setitem__("hoverSpeed", 1e308),
    lambda d: d["mission"]["items"][1]["params"].__setitem__(6, 1e308),
    lambda d: d["mission"]["items"][1]["params"].__setitem__(4, float("nan")),
    lambda d: d["mission"]["items"][1]["params"].__setitem__(0, float("inf")),
    lambda d: d["mission"]["items"][1].__setitem__("params", [0] * 6),
    lambda d: d["mission"]["items"][1].__setitem__("command", "16"),
    lambda d: d["mission"]["items"].append({"type": "SimpleItem"}),
    lambda d: d["mission"]["items"].insert(1, item(178, [1, float("inf"), 0, 0, 0, 0, 0], 2)),
])
def test_hostile_values_are_one_line_errors_or_harmless(mutate: Any) -> None:
    doc = a_plan(item(22, [0, 0, 0, None, 0, 0, 5]),
                 item(16, [0, 0, 0, None, *north_of_home(20), 5]))
    mutate(doc)
    try:
        m = parse_mission(json.dumps(doc), "p.plan")     # json writes NaN/Infinity
    except MissionError as exc:
        assert "\n" not in str(exc) and str(exc).startswith("p.plan:")
    else:
        assert all(math.isfinite(w.speed_m_s) and math.isfinite(w.height_m)
                   for w in m.waypoints)
