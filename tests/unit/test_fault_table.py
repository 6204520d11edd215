"""The generated fault table (bench/fault_table.py): every observed fault is in it, a fault
without an observation says so, and the doc's table is replaced between its markers only."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from bench import fault_table as ft


def test_rows_carry_what_the_tests_observed(tmp_path: Path) -> None:
    obs = tmp_path / "o.jsonl"
    obs.write_text(json.dumps({"fault": "drop_long", "observed": "1.5 s: PX4 1.02 s"}) + "\n"
                   + json.dumps({"fault": "drop_long", "observed": "15 s: PX4 1.05 s"}) + "\n")
    table = ft.render(ft.read_observations(obs))
    lines = table.splitlines()
    assert len(lines) == 2 + len(ft.FAULTS)
    row = next(ln for ln in lines if ln.startswith("| link drop 1.5 s"))
    assert "1.5 s: PX4 1.02 s; 15 s: PX4 1.05 s" in row and "fromOffboardLossActParam" in row
    assert sum("not observed" in ln for ln in lines) == len(ft.FAULTS) - 1


def test_an_observation_of_an_unknown_fault_is_refused(tmp_path: Path) -> None:
    with pytest.raises(SystemExit, match="not in the table"):
        ft.render({"no_such_fault": ["x"]})


def test_the_doc_is_rewritten_between_the_markers_only(tmp_path: Path) -> None:
    doc = tmp_path / "r.md"
    doc.write_text(f"head\n{ft.BEGIN}\nold table\n{ft.END}\ntail\n")
    ft.write_doc("| new |", doc)
    assert doc.read_text() == f"head\n{ft.BEGIN}\n| new |\n{ft.END}\ntail\n"
    ft.write_doc("| newer |", doc)
    assert doc.read_text().count("| newer |") == 1 and "| new |" not in doc.read_text()


def test_the_fuzz_row_comes_from_the_bench_figures(tmp_path: Path) -> None:
    fig = {"properties": {"minutes": 10, "surfaces": {
        "mission": {"tried": 1200, "failures": 0, "first_failure": None},
        "url": {"tried": 30, "failures": 1, "first_failure": "Violation: x"}}}}
    p = tmp_path / "f.json"
    p.write_text(json.dumps(fig))
    cell = ft.fuzz_observation(p)
    assert cell is not None and "**1,230 inputs, 1 failures**" in cell
    assert "url: Violation: x" in cell


def test_every_fault_test_file_exists() -> None:
    root = Path(ft.__file__).resolve().parents[1]
    assert all((root / t).exists() for t in ft.FAULT_TESTS)
    named = {f.tests for f in ft.FAULTS}
    assert {Path(t).name for t in ft.FAULT_TESTS} >= {n for n in named if n.endswith(".py")
                                                      and "/" not in n}
