"""The shape of the code, checked: what the package does at import time."""

from __future__ import annotations

import ast
import os
import re
import subprocess
import sys
from pathlib import Path


def test_importing_the_package_sets_no_environment_variable() -> None:
    """No module changes the process environment when imported (MAVLINK20 in particular:
    the codec imports ``pymavlink.dialects.v20.common`` itself)."""
    code = ("import importlib, os, pkgutil\n"
            "before = dict(os.environ)\n"
            "import ibsmc_offboard, sitl_mock\n"
            "for pkg in (ibsmc_offboard, sitl_mock):\n"
            "    for m in pkgutil.walk_packages(pkg.__path__, pkg.__name__ + '.'):\n"
            "        if not m.name.endswith('__main__'):  # that one runs the mock\n"
            "            importlib.import_module(m.name)\n"
            "changed = sorted(k for k in set(before) | set(os.environ)\n"
            "                 if before.get(k) != os.environ.get(k))\n"
            "print(changed)\n")
    env = {k: v for k, v in os.environ.items() if k != "MAVLINK20"}
    r = subprocess.run([sys.executable, "-c", code], env=env, capture_output=True, text=True,
                       timeout=120)
    assert r.returncode == 0, r.stderr
    assert r.stdout.strip() == "[]"


# ------------------------------------------------------------------ the import graph

REPO = Path(__file__).resolve().parents[2]
PACKAGES = ("ibsmc_offboard", "sitl_mock")


def _modules() -> dict[str, Path]:
    """Every module of the two packages by dotted name (a package by its ``__init__``)."""
    mods: dict[str, Path] = {}
    for pkg in PACKAGES:
        for f in sorted((REPO / pkg).rglob("*.py")):
            parts = list(f.relative_to(REPO).with_suffix("").parts)
            if parts[-1] == "__init__":
                parts.pop()
            mods[".".join(parts)] = f
    return mods


def import_graph() -> dict[str, set[str]]:
    """Module -> the project modules it imports, read with :mod:`ast`: every ``import`` and
    ``from ... import`` anywhere in the file (at the top, inside a function, under
    ``TYPE_CHECKING``), relative ones resolved; ``from p import name`` is an edge to
    ``p.name`` when that is a module, else to ``p``. Importing a module of another
    package runs that package's ``__init__`` first: an edge to each of its packages that
    does not hold the importer too (so a loop through a package's ``__init__``, such as
    ``px4mission`` -> ``flight.config`` -> ``flight`` -> ``flight.runtime`` ->
    ``px4mission``, is a circle here, as it is for Python)."""
    mods = _modules()
    graph: dict[str, set[str]] = {}
    for name, path in mods.items():
        is_pkg = path.name == "__init__.py"
        here = name.split(".") if is_pkg else name.split(".")[:-1]
        edges: set[str] = set()
        for node in ast.walk(ast.parse(path.read_text(), str(path))):
            if isinstance(node, ast.Import):
                for a in node.names:
                    parts = a.name.split(".")
                    while parts and ".".join(parts) not in mods:
                        parts.pop()
                    if parts:
                        edges.add(".".join(parts))
            elif isinstance(node, ast.ImportFrom):
                if node.level:
                    base = here[:len(here) - (node.level - 1)]
                    target = ".".join(base + ([node.module] if node.module else []))
                else:
                    target = node.module or ""
                if target not in mods:
                    continue
                for a in node.names:
                    sub = f"{target}.{a.name}"
                    edges.add(sub if sub in mods else target)
        for target in list(edges):
            parts = target.split(".")
            for k in range(2, len(parts)):
                pkg = ".".join(parts[:k])
                if pkg in mods and not name.startswith(pkg + ".") and name != pkg:
                    edges.add(pkg)
        edges.discard(name)
        graph[name] = edges
    return graph


def _cycles(graph: dict[str, set[str]]) -> list[list[str]]:
    """The strongly connected components with more than one module (Tarjan)."""
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    stack: list[str] = []
    on: set[str] = set()
    out: list[list[str]] = []

    def visit(v: str) -> None:
        index[v] = low[v] = len(index)
        stack.append(v)
        on.add(v)
        for w in sorted(graph[v]):
            if w not in index:
                visit(w)
                low[v] = min(low[v], low[w])
            elif w in on:
                low[v] = min(low[v], index[w])
        if low[v] == index[v]:
            comp = []
            while True:
                w = stack.pop()
                on.discard(w)
                comp.append(w)
                if w == v:
                    break
            if len(comp) > 1:
                out.append(sorted(comp))

    for v in sorted(graph):
        if v not in index:
            visit(v)
    return out


def test_the_graph_reader_sees_a_circle() -> None:
    assert _cycles({"a": {"b"}, "b": {"c"}, "c": {"a"}, "d": {"a"}}) == [["a", "b", "c"]]
    graph = import_graph()
    assert "ibsmc_offboard.errors" in graph["sitl_mock.config"]
    assert "ibsmc_offboard.cli" in graph["ibsmc_offboard.cli.fly"]      # from . import name
    assert "ibsmc_offboard.cli.fleet" in graph["ibsmc_offboard.cli.fly"]
    # a module of another package: its package's __init__ runs first
    assert "ibsmc_offboard.flight" in graph["ibsmc_offboard.cli.fly"]
    assert "ibsmc_offboard.flight" not in graph["ibsmc_offboard.flight.runtime"]


#: Circles known and not yet cut, each with its reason. None is left: the last one
#: (``flight`` <-> ``px4mission``) was cut by moving ``FlightResult`` into
#: ``flight/result.py`` (issue 14 step 1). Nothing may join this list; the test fails too
#: once a circle here is cut.
KNOWN_CIRCLES: list[list[str]] = []


def test_the_import_graph_has_no_circle() -> None:
    assert _cycles(import_graph()) == KNOWN_CIRCLES


#: The client's floors, bottom first (docs/architecture.md, "The floors"): a module may
#: import its own floor and those below, never one above (no upward arrow). Each room is
#: ``ibsmc_offboard``'s module or package of that name; a new room must be given a floor.
FLOORS: list[tuple[str, set[str]]] = [
    ("base", {"ibsmc_offboard", "errors", "data", "frames", "paramtypes", "geodesy",
              "progress"}),
    ("files", {"fileio", "yamlio"}),
    ("wire, plant and laws", {"mavlink", "ulogformat", "model", "control", "trajectory",
                              "params", "flightlog", "estimate", "publish", "failsafe",
                              "effectiveness", "ground_contact", "impact", "identify",
                              "flightcontrol", "simproc"}),
    ("mission and telemetry", {"mission", "vehicle", "feasibility", "autogains"}),
    ("flights", {"flight", "fleet", "gcs"}),
    ("readers of flights", {"report", "replicate", "replicate_page", "simflight",
                            "ulogwrite"}),
    ("commands", {"cli", "demo"}),
]


def _room(module: str) -> str:
    parts = module.split(".")
    return parts[1] if len(parts) > 1 else parts[0]


def _upward_arrows(graph: dict[str, set[str]]) -> list[str]:
    floor = {room: k for k, (_, rooms) in enumerate(FLOORS) for room in rooms}
    bad = []
    for m, deps in graph.items():
        if m.split(".")[0] != "ibsmc_offboard":
            continue
        for d in deps:
            if d.split(".")[0] == "ibsmc_offboard" and floor[_room(d)] > floor[_room(m)]:
                bad.append(f"{m} -> {d} ({FLOORS[floor[_room(m)]][0]} -> "
                           f"{FLOORS[floor[_room(d)]][0]})")
    return sorted(bad)


def test_every_room_has_a_floor() -> None:
    rooms = {_room(m) for m in import_graph() if m.split(".")[0] == "ibsmc_offboard"}
    placed = set().union(*(r for _, r in FLOORS))
    assert sorted(rooms - placed) == [] and sorted(placed - rooms) == []


def test_no_upward_arrow() -> None:
    assert _upward_arrows(import_graph()) == []
    # the rule sees one: the failsafe rules reaching up to the flight
    assert _upward_arrows({"ibsmc_offboard.failsafe": {"ibsmc_offboard.flight.runtime"}}) \
        == ["ibsmc_offboard.failsafe -> ibsmc_offboard.flight.runtime "
            "(wire, plant and laws -> flights)"]


def test_nothing_in_ibsmc_offboard_imports_the_mock() -> None:
    bad = sorted((m, d) for m, deps in import_graph().items() if m.startswith("ibsmc_offboard")
                 for d in deps if d.split(".")[0] == "sitl_mock")
    assert bad == []


# ------------------------------------------------------------------ docs that stand alone

_OUTSIDE = re.compile(r"\bSPEC \d|px4_facts|(?<!docs/)reliability(?:\.md)? [A-F]?\d|STYLE \d"
                      r"|DESIGN\.md|reference/\w+\.md")


def _sources() -> list[Path]:
    """Every Python file of the repository but this one (which spells the patterns out)."""
    return [f for d in (*PACKAGES, "tests", "bench", "examples")
            for f in sorted((REPO / d).rglob("*.py")) if f != Path(__file__).resolve()]


def test_no_comment_points_outside_the_repository() -> None:
    bad = [f"{f.relative_to(REPO)}:{i}: {line.strip()}" for f in _sources()
           for i, line in enumerate(f.read_text().splitlines(), 1) if _OUTSIDE.search(line)]
    assert bad == []


def test_every_docs_citation_resolves() -> None:
    """``docs/X.md`` exists; ``docs/math.md §N`` is a section; ``docs/reliability.md ID`` a
    case of that page."""
    math = (REPO / "docs/math.md").read_text()
    sections = set(re.findall(r"^## (\d+)\.", math, re.M))
    cases = set(re.findall(r"^\| ([A-F]\d+) \|", (REPO / "docs/reliability.md").read_text(),
                           re.M))
    assert sections and cases
    bad = []
    for f in _sources():
        text = f.read_text()
        for name in re.findall(r"docs/([\w-]+\.md)", text):
            if not (REPO / "docs" / name).is_file():
                bad.append(f"{f.name}: docs/{name}")
        for a, b in re.findall(r"docs/math\.md §(\d)(?:-(\d))?", text):
            bad += [f"{f.name}: §{n}" for n in (a, b) if n and n not in sections]
        for ids in re.findall(r"docs/reliability\.md ([A-F]\d+(?:-[A-F]?\d+)?"
                              r"(?:, [A-F]\d+(?:-[A-F]?\d+)?)*)", text):
            for one in re.findall(r"[A-F]\d+", ids):
                if one not in cases:
                    bad.append(f"{f.name}: {one}")
    assert bad == []


# ------------------------------------------------------------------ the floors

_READS = {"open", "read_text", "read_bytes", "safe_load", "load_document", "read_text_file"}


def _reads_files(path: Path) -> bool:
    """The module opens or reads a file itself (``open``, ``Path.read_text``/``read_bytes``,
    ``yaml.safe_load``, the project's readers) or imports ``yaml``."""
    for node in ast.walk(ast.parse(path.read_text(), str(path))):
        if isinstance(node, ast.Call):
            f = node.func
            name = f.id if isinstance(f, ast.Name) else f.attr if isinstance(f, ast.Attribute) \
                else ""
            if name in _READS:
                return True
        if isinstance(node, ast.Import) and any(a.name == "yaml" for a in node.names):
            return True
    return False


def _closure(graph: dict[str, set[str]], start: str) -> set[str]:
    seen, todo = set(), [start]
    while todo:
        m = todo.pop()
        for d in graph[m]:
            if d not in seen:
                seen.add(d)
                todo.append(d)
    return seen


def test_the_pure_core_imports_no_module_that_reads_files() -> None:
    mods = _modules()
    readers = {m for m, p in mods.items() if _reads_files(p)}
    assert {"ibsmc_offboard.params", "ibsmc_offboard.yamlio"} <= readers
    graph = import_graph()
    core = [m for m in graph if m.split(".")[:2] in (["ibsmc_offboard", "control"],
                                                     ["ibsmc_offboard", "model"])]
    assert "ibsmc_offboard.control.ibsmc" in core and "ibsmc_offboard.model.plant" in core
    bad = {m: sorted(_closure(graph, m) & readers) for m in core}
    assert {m: r for m, r in bad.items() if r} == {}


def test_the_failsafe_rules_import_neither_the_vehicle_nor_the_wire() -> None:
    """The failsafe decisions read a narrow snapshot (``failsafe.VehicleView``) and are told
    how to name a mode: they import no vehicle state, no ``mavlink/`` and no loader."""
    graph = import_graph()
    mods = _modules()
    readers = {m for m, p in mods.items() if _reads_files(p)}
    reached = _closure(graph, "ibsmc_offboard.failsafe")
    assert not {m for m in reached if m == "ibsmc_offboard.vehicle"
                or m.startswith("ibsmc_offboard.mavlink") or m in readers}, sorted(reached)


# ------------------------------------------------------------------ rooms of a size

#: a module longer than this says why at its top: a paragraph of its docstring that
#: begins ``Size:`` (issue 14: "no module over ~600 lines without a reason at its top")
MAX_LINES = 600


def _oversized(package: str) -> list[str]:
    bad = []
    for name, path in _modules().items():
        if name.split(".")[0] != package:
            continue
        text = path.read_text()
        if len(text.splitlines()) <= MAX_LINES:
            continue
        doc = ast.get_docstring(ast.parse(text, str(path))) or ""
        if not re.search(r"^Size: \S", doc, re.M):
            bad.append(f"{name}: {len(text.splitlines())} lines")
    return bad


def test_no_module_is_long_without_saying_why() -> None:
    assert _oversized("sitl_mock") == []
    assert _oversized("ibsmc_offboard") == []
    bench = []
    for path in sorted((REPO / "bench").rglob("*.py")):
        text = path.read_text()
        doc = ast.get_docstring(ast.parse(text, str(path))) or ""
        if len(text.splitlines()) > MAX_LINES and not re.search(r"^Size: \S", doc, re.M):
            bench.append(f"{path.name}: {len(text.splitlines())} lines")
    assert bench == []


#: the rooms of ``flight/`` the tracker may reach: the laws it calls, and what a step gives
PURE_FLIGHT_ROOMS = ("ibsmc_offboard.flight.controllers", "ibsmc_offboard.flight.steps")


def test_the_tracker_is_pure() -> None:
    """The flight's core (``flight/tracker.py``, the controllers it calls, its steps) reaches no
    link, no loader and no room of the flight that runs tasks: it is tested sample by
    sample without a socket (tests/unit/test_tracker.py)."""
    graph = import_graph()
    mods = _modules()
    readers = {m for m, p in mods.items() if _reads_files(p)}
    for core in ("ibsmc_offboard.flight.tracker", "ibsmc_offboard.flight.controllers"):
        reached = _closure(graph, core)
        assert "ibsmc_offboard.flight.controllers" in _closure(
            graph, "ibsmc_offboard.flight.tracker")
        bad = {m for m in reached if m in readers or m in (
            "ibsmc_offboard.mavlink.transport", "ibsmc_offboard.mavlink.codec",
            "ibsmc_offboard.mavlink.commands") or (m.startswith("ibsmc_offboard.flight.")
                                                   and m not in PURE_FLIGHT_ROOMS)}
        assert bad == set(), (core, sorted(bad))
        tree = ast.parse(mods[core].read_text())
        stdlib = {a.name.split(".")[0] for n in ast.walk(tree) if isinstance(n, ast.Import)
                  for a in n.names} | {(n.module or "").split(".")[0] for n in ast.walk(tree)
                                       if isinstance(n, ast.ImportFrom) and not n.level}
        assert not stdlib & {"asyncio", "socket", "time", "threading", "selectors"}, core


def test_the_flight_rooms_stay_small() -> None:
    """Each module of ``flight/`` under 600 lines (the single flight.py was 1,715)."""
    sizes = {f.name: len(f.read_text().splitlines())
             for f in sorted((REPO / "ibsmc_offboard" / "flight").glob("*.py"))}
    assert {"tracker.py", "controllers.py", "base.py", "preflight.py", "failsafe_runner.py",
            "runtime.py", "config.py", "result.py", "flightio.py", "timing.py",
            "mission_mode.py"} <= set(sizes)
    assert {n: s for n, s in sizes.items() if s > 600} == {}


#: The flight's own line of classes, each on one base: no mixin (issue 25, point 4)
FLIGHT_LINE = ("MissionFlight", "Flight", "FlightBase", "object")
#: The collaborators a flight composes, each a plain class in its own room that imports
#: neither the flight's base nor its runtime: what it needs it is given when built
COLLABORATORS = {"ibsmc_offboard.flight.preflight": "Preflight",
                 "ibsmc_offboard.flight.failsafe_runner": "FailsafeRunner",
                 "ibsmc_offboard.flight.flightio": "FlightIO",
                 "ibsmc_offboard.flight.timing": "LoopDelay"}
FLIGHT_ITSELF = {"ibsmc_offboard.flight.base", "ibsmc_offboard.flight.runtime",
                 "ibsmc_offboard.flight.mission_mode"}


def _mixins(cls: type) -> list[str]:
    """What in ``cls``'s line of classes is not the flight's own single line (a class
    with two bases, or a base the line does not name: a mixin)."""
    mro = [c.__name__ for c in cls.__mro__]
    bad = [f"{c.__name__}({', '.join(b.__name__ for b in c.__bases__)})"
           for c in cls.__mro__ if len(c.__bases__) > 1]
    return bad + [n for n in mro if n not in FLIGHT_LINE]


def test_the_flight_has_no_mixins() -> None:
    """The flight is one line of classes (MissionFlight -> Flight -> FlightBase), and its
    parts are collaborators it composes: the preflight, the failsafe runner, the link and
    clock (``io``) and the time (``delay``, ``stall``), each built from ``object``, none
    importing the flight, none holding it (they get what they need, not the flight)."""
    from ibsmc_offboard.flight import FlightConfig
    from ibsmc_offboard.flight.base import FlightBase
    from ibsmc_offboard.flight.failsafe_runner import FailsafeRunner
    from ibsmc_offboard.flight.flightio import FlightIO
    from ibsmc_offboard.flight.mission_mode import MissionFlight
    from ibsmc_offboard.flight.preflight import Preflight
    from ibsmc_offboard.flight.runtime import Flight
    from ibsmc_offboard.flight.timing import LoopDelay, StallWatch
    from ibsmc_offboard.mission import MISSIONS_DIR, load_mission
    from ibsmc_offboard.params import load_airframe, load_gains

    assert [c.__name__ for c in MissionFlight.__mro__] == list(FLIGHT_LINE)
    assert _mixins(MissionFlight) == [] and FlightBase.__bases__ == (object,)
    # the rule sees one: the flight as it was, FlightBase on FlightIO and Flight on two
    mixed = type("Flight", (type("Preflight", (FlightBase,), {}),
                            type("FailsafeRunner", (FlightBase,), {})), {})
    assert _mixins(mixed) == ["Flight(Preflight, FailsafeRunner)", "Preflight",
                              "FailsafeRunner"]
    for cls in (Preflight, FailsafeRunner, FlightIO, LoopDelay, StallWatch):
        assert cls.__bases__ == (object,), cls
    graph = import_graph()
    assert set(COLLABORATORS) <= set(graph)
    assert {m: sorted(graph[m] & FLIGHT_ITSELF) for m in COLLABORATORS
            if graph[m] & FLIGHT_ITSELF} == {}
    cfg = FlightConfig(mission=MISSIONS_DIR / "hover.yaml", handle_sigint=False)
    for kind in (Flight, MissionFlight):
        f = kind(cfg, object(), load_mission(cfg.mission),  # type: ignore[arg-type]
                 load_airframe(cfg.airframe), load_gains(cfg.gains))
        parts = {"preflight": f.preflight, "ending": f.ending, "io": f.io,
                 "delay": f.delay, "stall": f.stall}
        assert {n: type(p).__name__ for n, p in parts.items()} == {
            "preflight": "Preflight", "ending": "FailsafeRunner", "io": "FlightIO",
            "delay": "LoopDelay", "stall": "StallWatch"}
        held = {n: k for n, p in parts.items() for k, v in vars(p).items() if v is f}
        assert held == {}, kind
        assert f.ending.px4_flies_on is (kind is MissionFlight)


# ------------------------------------------------------------------ the mock, a witness

#: The wire package: the only part of the client the mock may import (issue 25). The
#: MAVLink codec and framing (the dialect, the frames and their CRCs), MAVLink 2 signing
#: (the signature and the key file), the link base (transport), the ULog file format's
#: encoder (ulogformat: a format as the wire is; what is logged stays on each side),
#: and what these import
#: themselves: the exception hierarchy the links raise and the bounded file reading of
#: the key store. PX4's numbers and rules are not in it: the mock has its own
#: (sitl_mock/px4_defs.py, position_control.py, px4_math.py, control.py) and the client
#: its own (mavlink/px4.py, control/ppid.py), so a mistake on either side shows up as a
#: disagreement in an end-to-end test. docs/architecture.md states the rule.
#: ``ibsmc_offboard.mavlink`` itself is in it because importing any of its modules runs
#: the package's ``__init__`` (a docstring only: it may import nothing outside the wire).
WIRE = {"ibsmc_offboard.mavlink", "ibsmc_offboard.mavlink.codec",
        "ibsmc_offboard.mavlink.framing",
        "ibsmc_offboard.mavlink.signing", "ibsmc_offboard.mavlink.transport",
        "ibsmc_offboard.mavlink.urls", "ibsmc_offboard.ulogformat",
        "ibsmc_offboard.errors", "ibsmc_offboard.fileio"}

#: What the mock still imports from the client beyond the wire, each with its reason.
#: None is left: the mock reads its airframe file itself (sitl_mock/airframe.py), owns its
#: physics (sitl_mock/plant.py: rigid body, rotors, mixer, the paper's disturbance), its
#: command-line pieces (sitl_mock/cliargs.py), its angle parser (sitl_mock/geo.py) and what
#: its truth ULog holds (sitl_mock/truthulog.py, written with the wire's ulogformat). The
#: list may only shrink (a stale entry fails).
MOCK_IMPORTS_NOT_YET_CUT: dict[str, str] = {}

#: Client modules that hold PX4's behaviour as the client understands it: the mock must
#: never import them (this is what issue 25 is about).
CLIENT_PX4_KNOWLEDGE = ("ibsmc_offboard.control", "ibsmc_offboard.mavlink.px4",
                        "ibsmc_offboard.mavlink.commands", "ibsmc_offboard.failsafe",
                        "ibsmc_offboard.frames", "ibsmc_offboard.flight",
                        "ibsmc_offboard.vehicle")


def _mock_imports_of_the_client(graph: dict[str, set[str]]) -> dict[str, set[str]]:
    """Client module -> the mock modules that import it."""
    out: dict[str, set[str]] = {}
    for m, deps in graph.items():
        if m.split(".")[0] == "sitl_mock":
            for d in deps:
                if d.split(".")[0] == "ibsmc_offboard":
                    out.setdefault(d, set()).add(m)
    return out


def _witness_violations(graph: dict[str, set[str]]) -> dict[str, list[str]]:
    """Client modules the mock imports that are neither the wire nor a listed exception,
    and any import of the client's PX4 knowledge (even if listed)."""
    used = _mock_imports_of_the_client(graph)
    return {d: sorted(ms) for d, ms in used.items()
            if (d not in WIRE and d not in MOCK_IMPORTS_NOT_YET_CUT)
            or any(d == k or d.startswith(k + ".") for k in CLIENT_PX4_KNOWLEDGE)}


def test_the_mock_imports_nothing_from_the_client_but_the_wire() -> None:
    graph = import_graph()
    assert _witness_violations(graph) == {}
    stale = sorted(set(MOCK_IMPORTS_NOT_YET_CUT) - set(_mock_imports_of_the_client(graph)))
    assert stale == [], "cut: remove from MOCK_IMPORTS_NOT_YET_CUT"


def test_the_wire_imports_nothing_else_of_the_client() -> None:
    graph = import_graph()
    assert set(graph) >= WIRE
    reached = set().union(*(_closure(graph, w) for w in WIRE))
    assert {m for m in reached if m.split(".")[0] == "ibsmc_offboard"} <= WIRE


def test_the_witness_rule_sees_a_forbidden_import() -> None:
    """The rule refuses the imports this issue cut: the client's P-PID, its PX4 modes, its
    quaternions; and accepts the wire."""
    graph = {"sitl_mock.vehicle": {"ibsmc_offboard.control.ppid", "ibsmc_offboard.errors"},
             "sitl_mock.streams": {"ibsmc_offboard.mavlink.px4",
                                   "ibsmc_offboard.mavlink.codec"},
             "sitl_mock.sensors": {"ibsmc_offboard.frames", "sitl_mock.geo"}}
    assert _witness_violations(graph) == {
        "ibsmc_offboard.control.ppid": ["sitl_mock.vehicle"],
        "ibsmc_offboard.mavlink.px4": ["sitl_mock.streams"],
        "ibsmc_offboard.frames": ["sitl_mock.sensors"]}


def _function_level_imports(path: Path) -> list[int]:
    """Lines of the project imports made inside a function of ``path``."""
    lines = []
    for fn in ast.walk(ast.parse(path.read_text(), str(path))):
        if isinstance(fn, ast.FunctionDef | ast.AsyncFunctionDef):
            for node in ast.walk(fn):
                if not isinstance(node, ast.Import | ast.ImportFrom):
                    continue
                names = [a.name for a in node.names] if isinstance(node, ast.Import) else \
                    [node.module or ""]
                if (isinstance(node, ast.ImportFrom) and node.level) \
                        or any(n.split(".")[0] in PACKAGES for n in names):
                    lines.append(node.lineno)
    return sorted(set(lines))


def test_the_flight_imports_at_the_top() -> None:
    """No room of ``flight/`` imports the project inside a function: such an import hid
    the loop ``px4mission`` -> ``flight`` -> ``flight.runtime`` -> ``px4mission`` from a
    reader (issue 25, point 3); at the top, the circle test sees every arrow."""
    mods = _modules()
    assert _function_level_imports(mods["ibsmc_offboard.cli.fly"])     # the rule sees one
    bad = {m: _function_level_imports(p) for m, p in mods.items()
           if m.startswith("ibsmc_offboard.flight")}
    assert {m: ls for m, ls in bad.items() if ls} == {}
