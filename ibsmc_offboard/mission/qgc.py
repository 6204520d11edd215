"""QGroundControl missions in and out: a ``.plan`` (JSON) or a ``QGC WPL 110/120`` text
file read as a :class:`~.schema.Mission`, and a mission written as a ``.plan``.

The formats as QGroundControl documents and reads them (QGC
``docs/en/qgc-dev-guide/file_formats/plan.md``; ``MissionController::_loadTextMissionFile``
for the text format: ``QGC WPL 110`` holds the planned home as item 0, ``120`` none;
tab-separated ``INDEX CURRENT FRAME COMMAND P1 P2 P3 P4 LAT LON ALT AUTOCONTINUE``, as
mavlink.io "File Formats" gives it). A plan is turned into the mission document the YAML
loader validates (:func:`.load._mission_from_document`), so a plan meets every check a
YAML mission meets; an error names the plan item (``mission.items[3]``, QGC's item
number and the MAV_CMD), never the YAML key it became.

What each item means is PX4's multicopter reading of it (PX4
``src/modules/navigator/mission_block.cpp``, ``mission_base.cpp``; the mock's
:class:`sitl_mock.mission_flight.MissionFlight` cites the functions):

* ``NAV_TAKEOFF`` (22): the takeoff height (param7); PX4 climbs over where the vehicle
  stands, then flies to the item's position, so a position more than
  :data:`TAKEOFF_POSITION_TOL_M` from the plan's home becomes the first waypoint.
* ``NAV_WAYPOINT`` (16): a waypoint; param1 its hold (s), param2 its acceptance radius
  (used as the blend radius; 0: the mission default), param4 its yaw (NaN/null: heading
  along the leg, PX4's ``MPC_YAW_MODE`` 0).
* ``NAV_LOITER_TIME`` (19): a waypoint held param1 s. Its loiter radius (param3) is a
  fixed-wing orbit: PX4's ``MissionBlock::mission_item_to_position_setpoint`` copies it
  into the position setpoint's ``loiter_radius``, which fixed-wing position control
  circles and a multicopter's FlightTaskAuto does not (it holds the point), so it is
  read and not flown.
* ``NAV_LOITER_TO_ALT`` (31): a waypoint. ``NAV_DELAY`` (93): param1 s added to the hold
  of the waypoint before it (or to the takeoff hold).
* ``DO_CHANGE_SPEED`` (178): param2 (m/s, > 0) is the speed of the legs after it (speed
  types 0 and 1; climb and descent speeds, types 2 and 3, are refused).
* ``NAV_LAND`` (21): the end; a position given (not 0, 0) other than the last waypoint's
  becomes a last waypoint at the last height, then the descent. ``NAV_RETURN_TO_LAUNCH``
  (20): the end, a last waypoint over the plan's home at the last height (PX4's Return
  first climbs to ``RTL_RETURN_ALT``; ibsmc-fly does not: the plan's own heights), land.
* Camera, gimbal and ROI items (:data:`PASSED_COMMANDS`) are passed, as PX4 passes them
  without a camera. Anything else (LOITER_UNLIM, LOITER_TURNS, DO_JUMP, VTOL items,
  conditions, terrain or local frames) is one error naming the item.
* Complex items (survey, corridor scan) fly the simple items QGroundControl saved in
  their ``TransectStyleComplexItem.Items``.

Heights: frames ``GLOBAL_RELATIVE_ALT(_INT)`` (3, 6) are above home, taken as above the
vehicle's local origin (as for a YAML mission: PX4 sets both where it first arms); frames
``GLOBAL(_INT)`` (0, 5) are AMSL, made relative with the plan's ``plannedHomePosition``
altitude. A plan carries no limits: the geofence is the farthest waypoint from the plan's
home plus :data:`FENCE_MARGIN_M`, the height limit the highest plus
:data:`HEIGHT_MARGIN_M`, PX4's defaults for the rest; a ``.plan`` this module wrote keeps
the mission's own limits, takeoff and landing in its ``ibsmc`` key (QGroundControl
ignores keys it does not know).
"""

from __future__ import annotations

import json
import math
from pathlib import Path
from typing import Any

from ..errors import MissionError
from ..fileio import make_parent
from ..geodesy import project, reproject
from ..yamlio import Document, KeyPath, format_keypath, parse_text
from .schema import Mission

#: MAV_CMD numbers (MAVLink common.xml)
NAV_WAYPOINT, NAV_LOITER_UNLIM, NAV_LOITER_TURNS, NAV_LOITER_TIME = 16, 17, 18, 19
NAV_RETURN_TO_LAUNCH, NAV_LAND, NAV_TAKEOFF, NAV_LOITER_TO_ALT = 20, 21, 22, 31
NAV_DELAY, DO_CHANGE_SPEED = 93, 178
#: Items that do not move the vehicle, passed as PX4 passes them without a payload:
#: ROI (195, 197, 201), digicam / mount (202-205), camera trigger (206, 214), gimbal
#: manager (1000, 1001), image / video capture (2000, 2001, 2500, 2501), camera mode (530)
PASSED_COMMANDS = frozenset({195, 197, 201, 202, 203, 204, 205, 206, 214, 530, 1000, 1001,
                             2000, 2001, 2500, 2501})
_NAMES = {16: "NAV_WAYPOINT", 17: "NAV_LOITER_UNLIM", 18: "NAV_LOITER_TURNS",
          19: "NAV_LOITER_TIME", 20: "NAV_RETURN_TO_LAUNCH", 21: "NAV_LAND", 22: "NAV_TAKEOFF",
          31: "NAV_LOITER_TO_ALT", 82: "NAV_SPLINE_WAYPOINT", 84: "NAV_VTOL_TAKEOFF",
          85: "NAV_VTOL_LAND", 93: "NAV_DELAY", 112: "CONDITION_DELAY",
          115: "CONDITION_YAW", 177: "DO_JUMP", 178: "DO_CHANGE_SPEED",
          189: "DO_LAND_START", 3000: "DO_VTOL_TRANSITION"}
#: MAV_FRAME: heights above home / AMSL
REL_FRAMES = frozenset({3, 6})
AMSL_FRAMES = frozenset({0, 5})
MISSION_FRAME = 2
#: MAV_TYPE values of multicopters (quad, coax, heli, hexa, octo, tri, dodeca, decarotor)
MULTICOPTER_TYPES = frozenset({2, 3, 4, 13, 14, 15, 29, 35})
MAV_AUTOPILOT_PX4 = 12
MAV_TYPE_QUADROTOR = 2

FENCE_MARGIN_M = 20.0        # project rule: the fence of a plan without limits
HEIGHT_MARGIN_M = 10.0
TAKEOFF_POSITION_TOL_M = 0.5  # a takeoff item this close to home adds no waypoint
SAME_POINT_M = 0.01


def is_qgc(path: str, text: str) -> bool:
    """A QGroundControl mission, not a YAML mission: by its suffix, the ``QGC WPL``
    header, or JSON text holding a ``fileType`` (a YAML mission in flow style also starts
    with ``{``, and stays YAML)."""
    head = text.lstrip()[:16]
    if Path(path).suffix.lower() in (".plan", ".waypoints", ".mission") \
            or head.startswith("QGC WPL"):
        return True
    if not head.startswith("{"):
        return False
    try:
        data = json.loads(text)
    except (ValueError, RecursionError):
        return False
    return isinstance(data, dict) and "fileType" in data


def parse_qgc(text: str, path: str) -> tuple[Document, dict[int, _Item]]:
    """The plan as the mission document the YAML loader validates (its lines: the plan's),
    and the plan item behind each of its waypoints (for :func:`relabel`)."""
    if text.lstrip().startswith("QGC WPL"):
        items, home, lines = _read_wpl(text, path)
        plan_doc: dict[str, Any] = {}
        hover = None
    else:
        plan_doc, lines = _read_json(text, path)
        items, home, hover = _plan_items(plan_doc, path, lines)
    return _to_mission(items, home, hover, plan_doc.get("ibsmc"), path, lines)


class _Item:
    __slots__ = ("cmd", "frame", "p", "key", "seq")

    def __init__(self, cmd: int, frame: int, p: list[float], key: KeyPath, seq: int) -> None:
        self.cmd, self.frame, self.p, self.key, self.seq = cmd, frame, p, key, seq

    def label(self) -> str:
        name = _NAMES.get(self.cmd, f"MAV_CMD {self.cmd}")
        if self.key[0] == "line":          # QGC WPL: the file:line prefix says where
            return f"item {self.seq} ({name})"
        return f"{format_keypath(self.key)} (item {self.seq}, {name})"


def _error(path: str, lines: dict[KeyPath, int], key: KeyPath | None, label: str,
           message: str) -> MissionError:
    line = None
    if key is not None:
        kp = tuple(key)
        while kp and kp not in lines:
            kp = kp[:-1]
        line = lines.get(kp)
    return MissionError(message, file=path, line=line or 1, key=label or None)


# ----------------------------------------------------------------------------- reading


def _read_json(text: str, path: str) -> tuple[dict[str, Any], dict[KeyPath, int]]:
    try:
        data = json.loads(text)
    except json.JSONDecodeError as exc:
        raise MissionError(f"not valid JSON: {exc.msg}", file=path, line=exc.lineno) from None
    except RecursionError:
        raise MissionError("not valid JSON: nested too deeply", file=path) from None
    if not isinstance(data, dict):
        raise MissionError("a .plan holds a JSON object", file=path, line=1)
    try:      # JSON is YAML: the YAML reader gives each key's line (none if it cannot)
        lines = parse_text(text, path, error_type=MissionError).lines
    except MissionError:
        lines = {}
    return data, lines


def _plan_items(data: dict[str, Any], path: str, lines: dict[KeyPath, int]
                ) -> tuple[list[_Item], tuple[float, float, float] | None, float | None]:
    def err(key: KeyPath, message: str) -> MissionError:
        return _error(path, lines, key, format_keypath(key), message)

    if data.get("fileType") != "Plan":
        raise err(("fileType",), f"must be \"Plan\" (QGroundControl plan), got "
                  f"{data.get('fileType')!r}")
    if data.get("version") != 1:
        raise err(("version",), f"plan file version {data.get('version')!r}: QGroundControl "
                  "writes version 1")
    m = data.get("mission")
    if not isinstance(m, dict):
        raise err(("mission",), "missing mission object")
    if m.get("version") != 2:
        raise err(("mission", "version"), f"mission version {m.get('version')!r}: "
                  "QGroundControl writes version 2")
    vt = m.get("vehicleType", MAV_TYPE_QUADROTOR)
    if not isinstance(vt, int) or isinstance(vt, bool) or vt not in MULTICOPTER_TYPES:
        raise err(("mission", "vehicleType"), f"MAV_TYPE {vt!r} is not a multicopter: "
                  "ibsmc-fly flies multicopters")
    home = None
    hp = m.get("plannedHomePosition")
    if hp is not None:
        # QGroundControl writes the altitude as null when it has none (no vehicle, no
        # terrain data): heights above home need none, AMSL ones are then refused
        if (not isinstance(hp, list) or len(hp) != 3 or not all(_finite(v) for v in hp[:2])
                or not (hp[2] is None or _finite(hp[2])) or not -90 <= hp[0] <= 90
                or not -180 <= hp[1] <= 180 or not (hp[2] is None or abs(hp[2]) < 1e5)):
            raise err(("mission", "plannedHomePosition"), "must be [lat, lon, alt AMSL "
                      "or null]")
        home = (float(hp[0]), float(hp[1]), math.nan if hp[2] is None else float(hp[2]))
    hover = m.get("hoverSpeed")
    if hover is not None and not (_finite(hover) and hover > 0):
        raise err(("mission", "hoverSpeed"), f"must be a speed > 0 m/s, got {hover!r}")
    raw = m.get("items")
    if not isinstance(raw, list) or not raw:
        raise err(("mission", "items"), "the plan has no mission items")
    items: list[_Item] = []
    for i, it in enumerate(raw):
        key: KeyPath = ("mission", "items", i)
        if not isinstance(it, dict):
            raise err(key, "must be an object")
        if it.get("type") == "ComplexItem":
            sub = (it.get("TransectStyleComplexItem") or {}).get("Items") \
                if isinstance(it.get("TransectStyleComplexItem"), dict) else None
            if not isinstance(sub, list) or not sub:
                raise err(key, f"complex item {it.get('complexItemType')!r} holds no saved "
                          "TransectStyleComplexItem.Items to fly")
            for j, s in enumerate(sub):
                items.append(_simple(s, (*key, "TransectStyleComplexItem", "Items", j),
                                     len(items) + 1, err))
        elif it.get("type") == "SimpleItem":
            items.append(_simple(it, key, len(items) + 1, err))
        else:
            raise err((*key, "type"), f"must be SimpleItem or ComplexItem, got "
                      f"{it.get('type')!r}")
    return items, home, float(hover) if hover is not None else None


def _simple(it: Any, key: KeyPath, seq: int, err: Any) -> _Item:
    if not isinstance(it, dict):
        raise err(key, "must be an object")
    cmd, frame, params = it.get("command"), it.get("frame"), it.get("params")
    if not isinstance(cmd, int) or isinstance(cmd, bool):
        raise err((*key, "command"), f"must be a MAV_CMD number, got {cmd!r}")
    if not isinstance(frame, int) or isinstance(frame, bool):
        raise err((*key, "frame"), f"must be a MAV_FRAME number, got {frame!r}")
    if not isinstance(params, list) or len(params) != 7:
        raise err((*key, "params"), "must be a list of 7 numbers (null: NaN)")
    p: list[float] = []
    for k, v in enumerate(params):
        if v is None:
            p.append(math.nan)
        elif _finite(v) or (isinstance(v, float) and not isinstance(v, bool)):
            p.append(float(v))       # (NaN and infinities pass: checked per command)
        else:
            raise err((*key, "params", k), f"must be a number or null, got {v!r}")
    return _Item(cmd, frame, p, key, seq)


def _read_wpl(text: str, path: str
              ) -> tuple[list[_Item], tuple[float, float, float] | None, dict[KeyPath, int]]:
    rows = text.splitlines()
    head = rows[0].split()
    if len(head) != 3 or head[:2] != ["QGC", "WPL"] or head[2] not in ("110", "120"):
        raise MissionError(f"unknown header {rows[0].strip()!r}: QGC WPL 110 or 120",
                           file=path, line=1)
    items: list[_Item] = []
    home = None
    lines: dict[KeyPath, int] = {}
    for n, row in enumerate(rows[1:], start=2):
        if not row.strip():
            continue
        f = row.split()
        key: KeyPath = ("line", n)
        lines[key] = n
        if len(f) != 12:
            raise MissionError(f"{len(f)} fields, a QGC WPL item has 12 (index, current, "
                               "frame, command, param1-4, lat, lon, alt, autocontinue)",
                               file=path, line=n)
        try:
            seq, frame, cmd = int(f[0]), int(f[2]), int(f[3])
            p = [float(x) for x in f[4:11]]
        except ValueError:
            raise MissionError("index, frame and command must be integers, params numbers",
                               file=path, line=n) from None
        if head[2] == "110" and home is None and not items:
            home = (p[4], p[5], p[6])       # ArduPilot / QGC: item 0 is the planned home
            continue
        items.append(_Item(cmd, frame, p, key, seq))      # QGC numbers items so too
    if not items:
        raise MissionError("the file holds no mission items", file=path, line=1)
    return items, home, lines


def _finite(v: Any) -> bool:
    """A JSON number a float holds (an integer past float's range is not: JSON has no
    limit, and math.isfinite would raise on it)."""
    if isinstance(v, bool) or not isinstance(v, (int, float)):
        return False
    return math.isfinite(v) if isinstance(v, float) else abs(v) < 10**300


# ------------------------------------------------------------------- items -> mission


def _to_mission(items: list[_Item], home: tuple[float, float, float] | None,
                hover: float | None, extra: Any, path: str,
                lines: dict[KeyPath, int]) -> tuple[Document, dict[int, _Item]]:
    def err(it: _Item, message: str) -> MissionError:
        return _error(path, lines, it.key, it.label(), message)

    wps: list[dict[str, Any]] = []
    src: dict[int, _Item] = {}
    wp_lines: dict[KeyPath, int] = {}
    takeoff: dict[str, Any] = {}
    speed = hover
    ended: _Item | None = None
    last_h: float | None = None

    def height(it: _Item) -> float:
        if it.frame in REL_FRAMES:
            return it.p[6]
        if it.frame in AMSL_FRAMES:
            if home is None or not math.isfinite(home[2]):
                raise err(it, f"MAV_FRAME {it.frame} (AMSL) needs the plan's home altitude "
                          "(plannedHomePosition)")
            return it.p[6] - home[2]
        raise err(it, f"MAV_FRAME {it.frame} is not flown: give heights above home "
                  "(GLOBAL_RELATIVE_ALT, 3) or AMSL (GLOBAL, 0); terrain and local frames "
                  "are not")

    def latlon(it: _Item) -> tuple[float, float]:
        lat, lon = it.p[4], it.p[5]
        if not (math.isfinite(lat) and math.isfinite(lon)) or not (
                -90 <= lat <= 90 and -180 <= lon <= 180) or (lat == 0 and lon == 0):
            raise err(it, f"has no position (lat {lat:g}, lon {lon:g})")
        return lat, lon

    def add(it: _Item, lat: float, lon: float, h: float, hold: float = 0.0,
            radius: float = math.nan, yaw: float = math.nan) -> None:
        nonlocal last_h
        if not math.isfinite(h):
            raise err(it, "altitude (param7) must be a number")
        wp: dict[str, Any] = {"name": f"item {it.seq}", "lat_deg": lat, "lon_deg": lon,
                              "height_m": h, "hold_s": hold}
        if speed is not None:
            wp["speed_m_s"] = speed
        if math.isfinite(radius) and radius > 0:
            wp["blend_radius_m"] = radius
        if math.isfinite(yaw):
            wp["yaw_deg"] = yaw
        i = len(wps)
        src[i] = it
        wp_lines[("waypoints", i)] = _error(path, lines, it.key, "", "").line or 1
        wps.append(wp)
        last_h = h

    for it in items:
        c, p = it.cmd, it.p
        if ended is not None and c not in PASSED_COMMANDS:
            raise err(it, f"follows the mission's end ({ended.label()}): nothing is flown "
                      "after a LAND or RETURN_TO_LAUNCH")
        if c in PASSED_COMMANDS:
            continue
        if c == NAV_TAKEOFF:
            if wps or takeoff:
                raise err(it, "a takeoff that is not the first item: ibsmc-fly takes off "
                          "once, from the ground")
            takeoff = {"height_m": height(it), "hold_s": 0.0}
            last_h = takeoff["height_m"]
            if math.isfinite(p[4]) and math.isfinite(p[5]) and not (p[4] == 0 and p[5] == 0):
                lat, lon = latlon(it)
                if home is None or math.hypot(*project(lat, lon, home[0], home[1])) \
                        > TAKEOFF_POSITION_TOL_M:
                    add(it, lat, lon, takeoff["height_m"])
        elif c in (NAV_WAYPOINT, NAV_LOITER_TIME, NAV_LOITER_TO_ALT):
            hold = p[0] if c in (NAV_WAYPOINT, NAV_LOITER_TIME) else 0.0
            if not math.isfinite(hold) or hold < 0:
                raise err(it, f"hold time (param1) {hold:g} s must be >= 0")
            radius = p[1] if c == NAV_WAYPOINT else math.nan
            yaw = p[3] if c in (NAV_WAYPOINT, NAV_LOITER_TIME) else math.nan
            add(it, *latlon(it), height(it), hold, radius, yaw)
        elif c == NAV_DELAY:
            if not math.isfinite(p[0]) or p[0] < 0:
                raise err(it, f"delay (param1) {p[0]:g} s must be >= 0 (a time of day is "
                          "not flown)")
            if wps:
                wps[-1]["hold_s"] += p[0]
            elif takeoff:
                takeoff["hold_s"] += p[0]
            else:
                raise err(it, "a delay before the takeoff: nothing to hold")
        elif c == DO_CHANGE_SPEED:
            if math.isfinite(p[0]) and int(p[0]) not in (0, 1):
                raise err(it, f"speed type (param1) {p[0]:g}: only ground/air speed (0, 1) "
                          "sets the legs' speed; climb and descent speeds are not flown")
            if math.isfinite(p[1]) and p[1] > 0:
                speed = p[1]
        elif c == NAV_LAND:
            ended = it
            if math.isfinite(p[4]) and math.isfinite(p[5]) and not (p[4] == 0 and p[5] == 0):
                lat, lon = latlon(it)
                if not wps or math.hypot(*project(lat, lon, wps[-1]["lat_deg"],
                                                  wps[-1]["lon_deg"])) > SAME_POINT_M:
                    if last_h is None:
                        raise err(it, "a landing before any takeoff or waypoint")
                    add(it, lat, lon, last_h)
        elif c == NAV_RETURN_TO_LAUNCH:
            ended = it
            if home is None:
                raise err(it, "RETURN_TO_LAUNCH needs the plan's home (plannedHomePosition)")
            if last_h is None:
                raise err(it, "a return before any takeoff or waypoint")
            add(it, home[0], home[1], last_h)
        else:
            name = _NAMES.get(c, f"MAV_CMD {c}")
            why = {NAV_LOITER_UNLIM: "it loiters for ever: ibsmc-fly flies missions that end",
                   NAV_LOITER_TURNS: "a multicopter does not fly loiter turns: use "
                                     "NAV_LOITER_TIME",
                   177: "jumps are not flown: write the waypoints out"}.get(
                       c, "ibsmc-fly cannot fly this item")
            raise err(it, f"{name}: {why}")
    if not wps:
        raise _error(path, lines, items[0].key, items[0].label(),
                     "the plan has no waypoint (nor a takeoff with a position) to fly")
    return _document(wps, takeoff, speed, home, extra, path, lines, wp_lines), src


def _document(wps: list[dict[str, Any]], takeoff: dict[str, Any], speed: float | None,
              home: tuple[float, float, float] | None, extra: Any, path: str,
              lines: dict[KeyPath, int], wp_lines: dict[KeyPath, int]) -> Document:
    ref = home[:2] if home is not None else (wps[0]["lat_deg"], wps[0]["lon_deg"])
    far = max(math.hypot(*project(w["lat_deg"], w["lon_deg"], *ref)) for w in wps)
    top = max(w["height_m"] for w in wps)
    limits: dict[str, Any] = {"geofence_radius_m": math.ceil(far + FENCE_MARGIN_M),
                              "max_height_m": math.ceil(top + HEIGHT_MARGIN_M)}
    if any(w.get("speed_m_s", 0) > 12.0 for w in wps):
        limits["max_speed_m_s"] = max(w.get("speed_m_s", 0) for w in wps)
    data: dict[str, Any] = {"type": "mission", "version": 1, "name": Path(path).stem,
                            "limits": limits, "waypoints": wps}
    if any("yaw_deg" in w for w in wps):
        data["yaw_mode"] = "waypoint"
    if speed is not None:
        data["speed_m_s"] = wps[0].get("speed_m_s", speed)
    if takeoff:
        data["takeoff"] = dict(takeoff)
    if isinstance(extra, dict):     # written by export_plan: the mission's own settings
        for k in ("limits", "takeoff", "land"):
            if isinstance(extra.get(k), dict):
                base = data.get(k, {})
                data[k] = {**base, **extra[k]} if k != "limits" else dict(extra[k])
        for k in ("name", "description", "yaw_mode", "yaw_deg", "blend_radius_m"):
            if k in extra:
                data[k] = extra[k]
        if data.get("yaw_mode") != "waypoint":
            for w in wps:
                w.pop("yaw_deg", None)
    all_lines = {kp: ln for kp, ln in lines.items() if kp and kp[0] == "ibsmc"}
    all_lines.update({(kp[1:]): ln for kp, ln in all_lines.items()})
    all_lines.update(wp_lines)
    return Document(path=path, data=data, lines=all_lines, error_type=MissionError)


def relabel(src: dict[int, _Item], exc: MissionError) -> MissionError:
    """A validation error of a plan's mission document, naming the plan item."""
    key = exc.key or ""
    if key.startswith("waypoints["):
        i = int(key[len("waypoints["):key.index("]")])
        if i in src:
            msg = str(exc).split(f"{key}: ", 1)[-1]
            return MissionError(msg, file=exc.file, line=exc.line, key=src[i].label())
    return exc


# ----------------------------------------------------------------------------- writing


def export_plan(mission: Mission, origin: tuple[float, float, float] | None = None
                ) -> dict[str, Any]:
    """``mission`` as a QGroundControl plan (a JSON-ready dict, the documented format).

    Geodetic waypoints are written as they are; local ones need ``origin`` (lat, lon, alt
    AMSL), about which they are placed with PX4's projection. Items: TAKEOFF over the
    plan's home (the origin, else the first waypoint) to the takeoff height, NAV_DELAY for
    the takeoff hold, per waypoint a DO_CHANGE_SPEED when its leg's speed changes and a
    WAYPOINT (hold, blend radius as acceptance radius, yaw in ``waypoint`` yaw mode), LAND
    at the last waypoint; heights above home (``MAV_FRAME_GLOBAL_RELATIVE_ALT``)."""
    if mission.kind == "local" and origin is None:
        raise MissionError("a mission of local waypoints needs --origin LAT,LON,ALT to be "
                           "written as a plan (QGroundControl plans are geodetic)",
                           file=mission.source, line=1)
    pts: list[tuple[float, float]] = []
    for w in mission.waypoints:
        if w.kind == "geodetic":
            assert w.lat_deg is not None and w.lon_deg is not None
            pts.append((w.lat_deg, w.lon_deg))
        else:
            assert origin is not None and w.north_m is not None and w.east_m is not None
            pts.append(reproject(w.north_m, w.east_m, origin[0], origin[1]))
    # no origin: home at the first waypoint, its altitude unknown (null, as QGroundControl
    # writes it without a vehicle)
    home: tuple[float, float, float | None] = origin if origin is not None else (
        pts[0][0], pts[0][1], None)
    items: list[dict[str, Any]] = []

    def item(cmd: int, frame: int, params: list[float | None], alt: float | None = None
             ) -> None:
        d: dict[str, Any] = {"autoContinue": True, "command": cmd, "doJumpId": len(items) + 1,
                             "frame": frame, "params": params, "type": "SimpleItem"}
        if alt is not None:
            d.update({"AMSLAltAboveTerrain": None, "Altitude": alt, "AltitudeMode": 1})
        items.append(d)

    item(NAV_TAKEOFF, 3, [0, 0, 0, None, home[0], home[1], mission.takeoff_height_m],
         mission.takeoff_height_m)
    if mission.takeoff_hold_s > 0:
        item(NAV_DELAY, MISSION_FRAME, [mission.takeoff_hold_s, -1, -1, -1, 0, 0, 0])
    speed = mission.waypoints[0].speed_m_s
    for w, (lat, lon) in zip(mission.waypoints, pts, strict=True):
        if w.speed_m_s != speed:
            speed = w.speed_m_s
            item(DO_CHANGE_SPEED, MISSION_FRAME, [1, speed, -1, 0, 0, 0, 0])
        yaw = w.yaw_deg if mission.yaw_mode == "waypoint" and w.yaw_deg is not None else None
        item(NAV_WAYPOINT, 3, [w.hold_s, w.blend_radius_m, 0, yaw, lat, lon, w.height_m],
             w.height_m)
    item(NAV_LAND, 3, [0, 0, 0, None, pts[-1][0], pts[-1][1], 0], 0.0)
    lim = mission.limits
    extra: dict[str, Any] = {"name": mission.name, "description": mission.description,
             "yaw_mode": mission.yaw_mode,
             "takeoff": {"climb_speed_m_s": mission.climb_speed_m_s},
             "land": {"descent_speed_m_s": mission.descent_speed_m_s},
             "limits": {k: getattr(lim, k) for k in (
                 "geofence_radius_m", "max_height_m", "min_height_m", "max_speed_m_s",
                 "max_climb_m_s", "max_descent_m_s", "max_accel_m_s2", "max_jerk_m_s3",
                 "max_tilt_deg", "max_yaw_rate_deg_s")}}
    if mission.yaw_mode == "fixed":
        extra["yaw_deg"] = mission.yaw_deg
    return {
        "fileType": "Plan",
        "geoFence": {"circles": [], "polygons": [], "version": 2},
        "groundStation": "QGroundControl",
        "mission": {"cruiseSpeed": 15, "firmwareType": MAV_AUTOPILOT_PX4,
                    "globalPlanAltitudeMode": 1, "hoverSpeed": mission.waypoints[0].speed_m_s,
                    "items": items, "plannedHomePosition": [home[0], home[1], home[2]],
                    "vehicleType": MAV_TYPE_QUADROTOR, "version": 2},
        "rallyPoints": {"points": [], "version": 2},
        "version": 1,
        "ibsmc": extra,
    }


def write_plan(mission: Mission, out: str | Path,
               origin: tuple[float, float, float] | None = None) -> None:
    """Write :func:`export_plan` to ``out`` (JSON, indented as QGroundControl writes it)."""
    make_parent(out).write_text(json.dumps(export_plan(mission, origin), indent=4) + "\n",
                         encoding="utf-8")
