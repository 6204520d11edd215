"""Every input surface a user or a link can reach, as a hypothesis strategy and a property.

Shared by the suite (tests/property/test_fuzz_inputs.py: a few dozen examples each) and
the timed bench (``python -m bench.fuzz --minutes 10``: the same properties for as long as
it is given). The property, for every surface: **a one-line error or a documented
reaction, never a traceback, never a setpoint from bad data, never a lost log**. A
:class:`Surface`'s ``check`` runs one input through the code path users run (in process)
and returns ``"accepted"`` or ``"refused"``; it raises :class:`Violation` (an
``AssertionError``) when the property breaks, and any other exception is a failure too.

Surfaces (:data:`SURFACES`): ``mission``, ``gains``, ``airframe`` (YAML files, hostile
edits of the shipped ones), ``flight_log`` (CSV read by ibsmc-report), ``log_write``
(ibsmc-fly's flight log written with hostile values and read back: no row lost), ``ulog`` (ULog
files read by ibsmc-report: hostile edits of a valid one), ``key`` (signing key files),
``url`` (link URLs), ``cli`` (every option of every command, parsed and, for ibsmc-sim,
turned into its configuration), ``frames_client`` (MAVLink frames with a valid CRC and
hostile fields from the vehicle's ids into ibsmc-fly's codec and VehicleState),
``frames_mock`` (the same toward the mock, in process, flying OFFBOARD) and ``envelope``
(the last gate before a setpoint is sent), ``plan`` (QGroundControl ``.plan`` JSON and
``QGC WPL`` text: hostile edits of QGroundControl's documented example plan, read by the
mission loader every command uses).
"""

from __future__ import annotations

import contextlib
import copy
import io
import math
import tempfile
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from hypothesis import strategies as st

ROOT = Path(__file__).resolve().parents[1]
MISSIONS = sorted((ROOT / "missions").glob("*.yaml"))
GAINS = sorted((ROOT / "configs").glob("gains_*.yaml"))
AIRFRAMES = sorted((ROOT / "configs").glob("airframe_*.yaml"))


class Violation(AssertionError):
    """The property broke for this input."""


def one_line(exc: BaseException, what: str) -> None:
    text = str(exc)
    if not text.strip() or "\n" in text.strip() or "Traceback" in text:
        raise Violation(f"{what}: not one clear line: {text[:300]!r}")


@dataclass(frozen=True)
class Surface:
    name: str
    strategy: st.SearchStrategy[Any]
    check: Callable[[Any], str]


# ------------------------------------------------------------------- hostile scalars

HOSTILE_TEXT = [
    "nan", ".nan", "-.inf", ".inf", "1e999", "1.0e+308", "-1.0e+308", "1.0e-320", "0", "-0",
    "-1", "1e-3", "9" * 400, "9" * 401, "9" * 5001, "0x" + "f" * 50, "0b" + "1" * 2000,
    "0o777", "1_000", "190:20:30", "2001-13-45", "2001-02-30 10:00:00", "!!float abc",
    "!!int abc", "!!timestamp x", "!!binary x", "!!python/object:os.system x", "~", "null",
    "true", "no", "''", '"\\x00"', "[]", "{}", "[1, 2, 3]", "[.nan, .inf, 1]", "{a: 1}",
    "&a 1", "*a", "[" * 40 + "]" * 40, "é" * 3, "\t", "'" + "a" * 10000 + "'",
    "1.0", "1", "2", "1.5", "100000", "-100000", "3.4028235e+38",
]


def _yaml_value() -> st.SearchStrategy[str]:
    return st.one_of(st.sampled_from(HOSTILE_TEXT),
                     st.floats(allow_nan=False).map(repr),
                     st.integers(min_value=-10**30, max_value=10**30).map(str),
                     st.text(max_size=20).map(lambda s: s.replace("\n", " ")))


@st.composite
def yaml_edit(draw: Any, bases: list[Path]) -> str:
    """A shipped YAML file with a few hostile edits: values replaced, lines dropped,
    doubled or moved, keys renamed, the text cut short or given garbage."""
    lines = draw(st.sampled_from(bases)).read_text().splitlines()
    for _ in range(draw(st.integers(1, 4))):
        if not lines:
            break
        i = draw(st.integers(0, len(lines) - 1))
        op = draw(st.sampled_from(["value", "value", "value", "drop", "dup", "key", "cut",
                                   "garbage", "indent"]))
        line = lines[i].split("#", 1)[0].rstrip()
        if op == "value" and ":" in line:
            key = line.split(":", 1)[0]
            lines[i] = f"{key}: {draw(_yaml_value())}"
        elif op == "drop":
            del lines[i]
        elif op == "dup":
            lines.insert(i, lines[i])
        elif op == "key" and ":" in line:
            lines[i] = line.replace(":", "x:", 1)
        elif op == "cut":
            lines = lines[:i] + [lines[i][:draw(st.integers(0, max(0, len(lines[i]))))]]
        elif op == "garbage":
            lines.insert(i, draw(st.text(max_size=40)))
        elif op == "indent":
            lines[i] = " " * draw(st.integers(1, 7)) + lines[i]
    return "\n".join(lines) + "\n"


# ------------------------------------------------------------------------ YAML files

_TMP = Path(tempfile.mkdtemp(prefix="fuzz-surfaces-"))


def _file(name: str, data: str | bytes) -> Path:
    p = _TMP / name
    if isinstance(data, bytes):
        p.write_bytes(data)
    else:
        p.write_text(data, encoding="utf-8", errors="surrogatepass")
    return p


def _finite(*xs: float) -> bool:
    return all(isinstance(x, (int, float)) and math.isfinite(x) for x in xs)


def check_mission(text: str, name: str = "mission.yaml",
                  origin: tuple[float, float, float] = (24.9683056, 121.1903333, 30.0)
                  ) -> str:
    from ibsmc_offboard.errors import ConfigError
    from ibsmc_offboard.mission import load_mission, plan

    path = _file(name, text)
    try:
        mission = load_mission(path)
        p = plan(mission, *origin, (0.0, 0.0, 0.0))
    except ConfigError as exc:           # MissionError included
        one_line(exc, "mission")
        return "refused"
    for _name, n, e, d in p.waypoints_ned:
        if not _finite(n, e, d):
            raise Violation(f"mission accepted with a non-finite waypoint {n, e, d}")
    ref = p.trajectory
    for t in (0.0, p.duration_s / 3, p.duration_s / 2, p.duration_s):
        s = ref.sample(t)
        if not _finite(*s.p, *s.v, *s.a, s.yaw):
            raise Violation(f"mission accepted with a non-finite reference at {t} s")
    return "accepted"


def _check_config(text: str, kind: str) -> str:
    from ibsmc_offboard.errors import ConfigError
    from ibsmc_offboard.params import load_airframe, load_gains

    path = _file(f"{kind}.yaml", text)
    try:
        value = (load_gains if kind == "gains" else load_airframe)(path)
    except ConfigError as exc:
        one_line(exc, kind)
        return "refused"
    bad = [k for k, v in vars(value).items()
           if isinstance(v, float) and not math.isfinite(v)]
    if bad:
        raise Violation(f"{kind} accepted with non-finite {bad}")
    return "accepted"


# ------------------------------------------------------- QGroundControl plans

QGC_PLAN = ROOT / "tests" / "data" / "qgc" / "qgc_docs_example.plan"
HOSTILE_JSON: list[Any] = [
    math.nan, math.inf, -math.inf, 1e308, -1e308, 5e-324, 0, -1, 2**63, -(2**63), 10**400,
    "", "x", "1", None, True, False, [], {}, [1, 2], [None] * 7, [math.nan] * 7,
    {"a": 1}, 16, 22, 21, 20, 178, 2000, 3, 10, 65535,
]


def _json_value() -> st.SearchStrategy[Any]:
    return st.one_of(st.sampled_from(HOSTILE_JSON), st.floats(),
                     st.integers(min_value=-10**20, max_value=10**20), st.text(max_size=12))


def _paths(node: Any) -> list[tuple[Any, ...]]:
    """Every path into a JSON tree, depth first (iterative: no recursion limit)."""
    out: list[tuple[Any, ...]] = []
    stack: list[tuple[Any, tuple[Any, ...]]] = [(node, ())]
    while stack:
        n, at = stack.pop()
        out.append(at)
        items = n.items() if isinstance(n, dict) else enumerate(n) \
            if isinstance(n, list) else ()
        stack.extend((v, at + (k,)) for k, v in reversed(list(items)))
    return out


@st.composite
def plan_text(draw: Any) -> tuple[str, str]:
    """QGroundControl's example plan with a few hostile edits (a value replaced, a key
    dropped, an item doubled, the text cut), as ``.plan`` JSON or, one time in three, as
    ``QGC WPL 110`` text with hostile fields; (text, file name)."""
    import json

    data = json.loads(QGC_PLAN.read_text())
    if draw(st.integers(0, 2)) == 0:
        items = data["mission"]["items"]
        rows = ["QGC WPL 110", "0\t1\t0\t16\t0\t0\t0\t0\t47.3977419\t8.545594\t488\t1"]
        for i, it in enumerate(it for it in items if "command" in it):
            f = [i + 1, 0, it.get("frame", 3), it["command"], *it.get("params", [0] * 7), 1]
            if draw(st.booleans()):
                f[draw(st.integers(0, len(f) - 1))] = draw(st.sampled_from(
                    HOSTILE_TEXT + ["nan", "inf", "-inf", ""]))
            rows.append("\t".join(str(x) for x in f))
        if draw(st.booleans()):
            rows.insert(draw(st.integers(0, len(rows))), draw(st.text(max_size=30)))
        return "\n".join(rows) + "\n", "mission.waypoints"
    for _ in range(draw(st.integers(1, 4))):
        paths = _paths(data)[1:]
        if not paths:
            break
        at = draw(st.sampled_from(paths))
        parent = data
        for k in at[:-1]:
            parent = parent[k]
        op = draw(st.sampled_from(["value", "value", "value", "drop", "dup"]))
        # copies: a value shared with HOSTILE_JSON (or a duplicated item) edited later
        # would change the next example's input, or make the tree a cycle
        if op == "value":
            parent[at[-1]] = copy.deepcopy(draw(_json_value()))
        elif op == "drop":
            del parent[at[-1]]
        elif isinstance(parent, list):
            parent.insert(at[-1], copy.deepcopy(parent[at[-1]]))
    text = json.dumps(data, indent=4)
    if draw(st.integers(0, 5)) == 0:
        text = text[:draw(st.integers(0, len(text)))]
    return text, "mission.plan"


def check_plan(case: tuple[str, str]) -> str:
    """Loaded and planned about the example plan's own home (Zurich) as the origin."""
    return check_mission(case[0], case[1], origin=(47.3977419, 8.545594, 487.989))


# ------------------------------------------------------------------------- logs


@st.composite
def flight_log_text(draw: Any) -> str:
    from ibsmc_offboard.flightlog import COLUMNS

    rows = ["# {\"mission\": \"m\"}", ",".join(COLUMNS)]
    for i in range(draw(st.integers(0, 6))):
        cells = [repr(i * 0.02), str(i * 20), "track", "0"] + ["0.0"] * (len(COLUMNS) - 4)
        for _ in range(draw(st.integers(0, 3))):
            j = draw(st.integers(0, len(cells) - 1))
            cells[j] = draw(st.sampled_from(["nan", "inf", "-inf", "", "x", "1e999", "9" * 5000,
                                             "cruise", "-1", '"', "1,2"]))
        if draw(st.booleans()) and cells:
            cells = cells[:draw(st.integers(0, len(cells)))]
        rows.append(",".join(cells))
    text = "\n".join(rows) + "\n"
    if draw(st.booleans()):
        text = text[:draw(st.integers(0, len(text)))]
    return text


def check_flight_log(text: str) -> str:
    from ibsmc_offboard.flightlog import FlightLogError, parse_flight_log, summarize

    try:
        log = parse_flight_log(text, "f.csv")
        summarize(log.rows)
    except FlightLogError as exc:
        one_line(exc, "flight log")
        return "refused"
    return "accepted"


@st.composite
def log_rows(draw: Any) -> list[dict[str, Any]]:
    """Rows for ibsmc-fly's flight log: any float (NaN, infinities, 1e308, -0.0,
    subnormals), any int of the integer columns, the phases."""
    from ibsmc_offboard.flightlog import COLUMNS

    ints = {"time_boot_ms", "waypoint_index", "saturated"}
    out = []
    for _ in range(draw(st.integers(1, 5))):
        row: dict[str, Any] = {}
        for c in COLUMNS:
            if c == "phase":
                row[c] = draw(st.sampled_from(["takeoff", "track", "hold", "land",
                                               "landed", "failsafe", "preflight"]))
            elif c == "controller":
                row[c] = draw(st.sampled_from(["ibsmc", "px4", "px4-mission"]))
            elif c in ints:
                row[c] = draw(st.integers(-2**63, 2**63 - 1))
            else:
                row[c] = draw(st.floats())
        out.append(row)
    return out


def check_log_write(rows: list[dict[str, Any]]) -> str:
    """What ibsmc-fly writes, ibsmc-report reads back: every row, every value (floats to
    the log's 6 decimals), none lost."""
    from ibsmc_offboard.flightlog import FlightLogWriter, read_flight_log

    path = _TMP / "log.csv"
    with FlightLogWriter(path, {"mission": "fuzz"}) as w:
        for r in rows:
            w.write(r)
    back = read_flight_log(path).rows
    if len(back) != len(rows):
        raise Violation(f"{len(rows)} rows written, {len(back)} read back")
    for a, b in zip(rows, back, strict=True):
        for k, v in a.items():
            w_ = b[k]
            if isinstance(v, float):
                same = (math.isnan(v) and math.isnan(w_)) or v == w_ or (
                    math.isfinite(v) and abs(w_ - v) <= 5e-7 * max(1.0, abs(v)))
            else:
                same = v == w_
            if not same:
                raise Violation(f"{k}: wrote {v!r}, read back {w_!r}")
    return "accepted"


@st.composite
def ulog_bytes(draw: Any) -> bytes:
    from ulog_writer import make_ulog

    from ibsmc_offboard.report.ulog import ULOG_MAGIC

    if draw(st.integers(0, 4)) == 0:                 # the magic, then anything
        return ULOG_MAGIC + draw(st.binary(max_size=4000))
    data = bytearray(_base_ulog(make_ulog))
    for _ in range(draw(st.integers(1, 6))):
        i = draw(st.integers(0, len(data) - 1))
        op = draw(st.sampled_from(["flip", "set", "insert", "delete", "cut", "size"]))
        if op == "flip":
            data[i] ^= 1 << draw(st.integers(0, 7))
        elif op == "set":
            data[i] = draw(st.sampled_from([0, 0xFF, ord("F"), ord("A"), ord("D"), ord("I")]))
        elif op == "insert":
            data[i:i] = draw(st.binary(min_size=1, max_size=64))
        elif op == "delete":
            del data[i:i + draw(st.integers(1, 64))]
        elif op == "cut":
            del data[max(16, i):]
        elif op == "size" and i + 2 < len(data):       # a message size of its own
            data[i:i + 2] = draw(st.integers(0, 65535)).to_bytes(2, "little")
        if not data:
            break
    return bytes(data)


_ULOG: list[bytes] = []


def _base_ulog(make: Callable[[], bytes]) -> bytes:
    if not _ULOG:
        _ULOG.append(make())
    return _ULOG[0]


def check_ulog(data: bytes) -> str:
    """What ibsmc-report does with a file: load it, then its metrics."""
    from ibsmc_offboard.flightlog import FlightLogError
    from ibsmc_offboard.report import label_flights, load_flight
    from ibsmc_offboard.report.metrics import format_metrics

    path = _file("flight.ulg", data)
    try:
        flight = load_flight(path)
    except FlightLogError as exc:
        one_line(exc, "ulog")
        return "refused"
    label_flights([flight])
    format_metrics([flight])
    return "accepted"


# ------------------------------------------------------------------- keys and URLs


@st.composite
def key_bytes(draw: Any) -> bytes:
    kind = draw(st.integers(0, 3))
    if kind == 0:
        return draw(st.binary(max_size=80))
    hexdigits = "0123456789abcdefABCDEF"
    text = draw(st.text(alphabet=hexdigits, min_size=60, max_size=68))
    if kind == 2:
        text = draw(st.sampled_from(["", " ", "\n", "\r\n", "\x00"])) + text \
            + draw(st.sampled_from(["", "\n", " \n", "\n\n", "zz", "\x00"]))
    if kind == 3:
        raw = bytearray(text.encode())
        raw[draw(st.integers(0, len(raw) - 1))] = draw(st.integers(0, 255))
        return bytes(raw)
    return text.encode()


def check_key(data: bytes) -> str:
    from ibsmc_offboard.errors import ConfigError, UsageError
    from ibsmc_offboard.mavlink.signing import load_signing_key

    path = _file("signing.key", data)
    try:
        key = load_signing_key(path)
    except (ConfigError, UsageError) as exc:
        one_line(exc, "key")
        return "refused"
    if not (isinstance(key, bytes) and len(key) == 32):
        raise Violation(f"key accepted that is not 32 bytes: {key!r}")
    return "accepted"


def url_text() -> st.SearchStrategy[str]:
    scheme = st.sampled_from(["udp", "udpin", "udpout", "tcp", "tcpout", "tcpin",
                              "tcpserver", "serial", "UDP", "bogus", ""])
    host = st.one_of(st.sampled_from(["", "127.0.0.1", "0.0.0.0", "[::1]", "[::1", "::1",
                                      "localhost", "a..b", "999.1.1.1", "a" * 300, "-a",
                                      "h\x00st", "é.com", "/dev/ttyUSB0", "COM3"]),
                     st.text(max_size=20))
    port = st.one_of(st.integers(-5, 70000).map(str), st.sampled_from(
        ["", "1e400", "0x10", " 14540", "14540 ", "nan"]), st.text(max_size=6))
    tail = st.sampled_from(["", "", "/x", "?a=1", ":1", "\n"])
    return st.one_of(st.builds(lambda s, h, p, t: f"{s}://{h}:{p}{t}", scheme, host, port,
                               tail),
                     st.text(max_size=40))


def check_url(text: str) -> str:
    from ibsmc_offboard.errors import UsageError
    from ibsmc_offboard.mavlink.transport import parse_url

    try:
        ep = parse_url(text)
    except UsageError as exc:
        one_line(exc, "url")
        return "refused"
    if ep.scheme == "serial":
        ok = bool(ep.device) and ep.baud > 0
    else:
        ok = 0 <= ep.port <= 65535 and "\x00" not in ep.host and len(ep.host) <= 253
    if not ok:
        raise Violation(f"URL accepted with a bad endpoint: {ep}")
    return "accepted"


SURFACES_A: list[Surface] = [
    Surface("mission", yaml_edit(MISSIONS), check_mission),
    Surface("gains", yaml_edit(GAINS), lambda t: _check_config(t, "gains")),
    Surface("airframe", yaml_edit(AIRFRAMES), lambda t: _check_config(t, "airframe")),
    Surface("flight_log", flight_log_text(), check_flight_log),
    Surface("log_write", log_rows(), check_log_write),
    Surface("ulog", ulog_bytes(), check_ulog),
    Surface("key", key_bytes(), check_key),
    Surface("url", url_text(), check_url),
    Surface("plan", plan_text(), check_plan),
]


def quiet() -> contextlib.AbstractContextManager[Any]:
    """stdout and stderr captured (argparse and the commands print)."""
    stack = contextlib.ExitStack()
    buf = io.StringIO()
    stack.enter_context(contextlib.redirect_stdout(io.StringIO()))
    stack.enter_context(contextlib.redirect_stderr(buf))
    stack.buf = buf  # type: ignore[attr-defined]
    return stack


def all_surfaces() -> list[Surface]:
    """Every surface: the files' (here) and the links' (tests/fuzz_links.py)."""
    from fuzz_links import SURFACES_B

    return SURFACES_A + SURFACES_B
