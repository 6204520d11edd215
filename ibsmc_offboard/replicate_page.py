"""Every reading of the paper's simulation side by side: one table, Figures 4-7 each.

``ibsmc-replicate --all-readings --out DIR`` runs every reading of
``replicate.READINGS`` with the same seed and options and writes

* ``DIR/<reading>/``: that run's ``summary.json``, ``timeseries.csv`` and Figures 4-7;
* ``DIR/readings.md``: the table below (Markdown), ``DIR/readings.json``: the summaries;
* ``DIR/index.html``: the readings in one line each, the table, and each reading's four
  figures, in one page (the figures are linked from the reading directories).

The table holds, per reading and beside the paper's figures (section 4.1): the error at
5 s per axis, the largest error before and after 5 s, the peak attitude, the 5th-95th
percentile of each commanded torque, the thrust peak, and whether the run diverged or
the vehicle tumbled. Cells the paper does not state say so.
"""

from __future__ import annotations

import html
import json
import multiprocessing
import os
import time
from collections.abc import Sequence
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path
from typing import Any, TextIO

from .errors import UsageError
from .progress import Progress
from .replicate import (
    PAPER_ERROR_AT_5S_M,
    PAPER_THRUST_AS_PRINTED,
    PAPER_TORQUE_RANGE_N_M,
    READING_NAMES,
    READINGS,
    ReplicationResult,
    config_for_reading,
    run,
    write_outputs,
)

COLUMNS = ("reading", "error at 5 s, x / y / z", "max error 0-5 s", "max error 5-10 s",
           "peak roll / pitch / yaw (deg)", "M 5th..95th percentile, roll; pitch; yaw (N m)",
           "median size of M 5-10 s, roll / pitch / yaw (N m)",
           "T peak, commanded / applied (N)",
           "diverged / tumbled")
NOT_STATED = "not stated"


def _length(values: Sequence[float | None], signed: bool = False) -> str:
    """Lengths in m, written in one unit (mm below 1 m, else m) with 3 significant digits."""
    if any(v is None for v in values):
        return "n/a"
    vals = [float(v) for v in values if v is not None]
    big = max(abs(v) for v in vals) >= 1.0
    scale, unit = (1.0, "m") if big else (1e3, "mm")
    sign = "+" if signed else ""
    return " / ".join(f"{v * scale:{sign}.3g}" for v in vals) + f" {unit}"


def table_row(summary: dict[str, Any]) -> list[str]:
    """One reading's cells, in ``COLUMNS`` order."""
    xyz = ("x", "y", "z")
    rpy = ("roll", "pitch", "yaw")
    w = summary.get("windows", {})
    before = w.get("0-5s", {}).get("max_abs_error_m")
    after = w.get("5-10s", {}).get("max_abs_error_m")
    med = w.get("5-10s", {}).get("torque_cmd_median_abs_n_m")
    tp = summary["torque_percentiles_n_m"]["commanded"]
    th = summary["thrust_peak_n"]
    div = summary["diverged_at_s"]
    return [
        summary["reading"],
        _length([summary["error_at_5s_m"][a] for a in xyz], signed=True),
        _length([max(before.values())]) if before else "n/a",
        _length([max(after.values())]) if after else "n/a",
        " / ".join(f"{summary['peak_attitude_deg'][a]:.3g}" for a in rpy),
        "; ".join(f"{tp[a]['p05']:.2g}..{tp[a]['p95']:.2g}" for a in rpy),
        (" / ".join(f"{med[a]:.2g}" for a in rpy) if med else "n/a"),
        f"{th['commanded']:.4g} / {th['applied']:.4g}",
        ("diverged at " + f"{div:.2f} s" if div is not None else "no")
        + " / " + (f"tumbled (tilt {summary['peak_tilt_deg']:.0f} deg)"
                   if summary["tumbled"] else "no"),
    ]


def paper_row() -> list[str]:
    """The paper's own figures (section 4.1), for the same columns."""
    lo, hi = PAPER_TORQUE_RANGE_N_M
    return [
        "paper (section 4.1)",
        _length([PAPER_ERROR_AT_5S_M[a] for a in ("x", "y", "z")], signed=True),
        NOT_STATED, NOT_STATED, NOT_STATED,
        f"{lo:g}..{hi:g} (axis and statistic not stated)",
        NOT_STATED,
        f"{PAPER_THRUST_AS_PRINTED} commanded; applied less (rotor speed limited)",
        "no (\"robust against disturbance\")",
    ]


def markdown_table(summaries: Sequence[dict[str, Any]]) -> str:
    rows = [paper_row()] + [table_row(s) for s in summaries]
    lines = ["| " + " | ".join(COLUMNS) + " |", "|" + " --- |" * len(COLUMNS)]
    lines += ["| " + " | ".join(r) + " |" for r in rows]
    return "\n".join(lines) + "\n"


def run_readings(names: Sequence[str] = READING_NAMES, **overrides: Any
                 ) -> list[ReplicationResult]:
    """Run each reading in ``names`` with the same ``overrides`` (seed, duration, ...)."""
    return [run(config_for_reading(n, **overrides)) for n in names]


def _run_and_write(name: str, overrides: dict[str, Any], out_dir: str, figures: bool
                   ) -> tuple[dict[str, Any], list[str]]:
    """One reading: run it, write its directory; (summary, files). A worker's job."""
    res = run(config_for_reading(name, **overrides))
    try:
        files = write_outputs(res, str(Path(out_dir) / name), figures=figures)
    except OSError as exc:
        raise UsageError(f"cannot write to {out_dir}: {exc.strerror or exc}") from None
    return res.summary(), files


def _html_page(summaries: Sequence[dict[str, Any]], figures: dict[str, list[str]],
               wall_s: float) -> str:
    esc = html.escape
    rows = [paper_row()] + [table_row(s) for s in summaries]
    head = "".join(f"<th>{esc(c)}</th>" for c in COLUMNS)
    body = "".join("<tr>" + "".join(f"<td>{esc(c)}</td>" for c in r) + "</tr>" for r in rows)
    opts = summaries[0]["options"] if summaries else {}
    readings = "".join(f"<li><b>{esc(s['reading'])}</b>: "
                       f"{esc(READINGS[s['reading']].statement)}</li>"
                       for s in summaries if s["reading"] in READINGS)
    sections = []
    for s in summaries:
        name = s["reading"]
        imgs = "".join(f"<a href=\"{esc(f)}\"><img alt=\"{esc(name)} {esc(Path(f).stem)}\" "
                       f"src=\"{esc(f)}\"></a>" for f in figures.get(name, []))
        notes = "".join(f"<li>{esc(n)}</li>" for n in s["notes"])
        sections.append(
            f"<h2 id=\"{esc(name)}\">{esc(name)}</h2>"
            f"<p>{esc(READINGS[name].statement) if name in READINGS else ''}</p>"
            f"<ul>{notes}</ul><p><a href=\"{esc(name)}/summary.json\">summary.json</a>, "
            f"<a href=\"{esc(name)}/timeseries.csv\">timeseries.csv</a></p>"
            f"<div class=\"figs\">{imgs}</div>")
    return f"""<!DOCTYPE html>
<html lang="en"><head><meta charset="utf-8">
<title>IB-SMC replication: the paper's simulation under each reading</title>
<style>
body {{ font-family: sans-serif; margin: 2em auto; max-width: 1400px; color: #222; }}
table {{ border-collapse: collapse; margin: 1em 0; font-size: 90%; }}
td, th {{ border: 1px solid #ccc; padding: 3px 8px; text-align: right; }}
td:first-child {{ text-align: left; font-weight: bold; }}
th {{ background: #eee; }}
.figs img {{ width: 49%; }}
</style></head><body>
<h1>Tsai et al. 2021, section 4.1, under each reading</h1>
<p>Each reading is one choice the paper leaves open, fixed before its result was seen;
nothing is tuned toward the paper's figures. Same seed ({opts.get('seed', 0)}),
control {opts.get('control_rate_hz', 0):g} Hz, physics {opts.get('physics_rate_hz', 0):g} Hz
RK4 and {opts.get('duration_s', 0):g} s for every reading. Errors are desired minus
actual position (paper z-up frame); "tumbled" means the tilt passed 90 deg; "diverged"
means the run was stopped (non-finite, or an error above 1000 m). Runs and figures took
{wall_s:.1f} s of wall time.</p>
<ul>{readings}</ul>
<table><tr>{head}</tr>{body}</table>
{''.join(sections)}
</body></html>
"""


def write_page(summaries: Sequence[dict[str, Any]], files: Sequence[str],
               out_dir: str | Path, started: float | None = None) -> list[str]:
    """Write ``readings.md``, ``readings.json`` and ``index.html`` for runs already
    written into ``out_dir/<reading>/`` (``files``); the three paths. ``started`` (a
    ``time.perf_counter()`` reading) dates the wall time the page prints."""
    t0 = time.perf_counter() if started is None else started
    out = Path(out_dir)
    figs: dict[str, list[str]] = {}
    for f in files:
        rel = Path(f).resolve().relative_to(out.resolve())
        if rel.suffix == ".png":
            figs.setdefault(rel.parts[0], []).append(rel.as_posix())
    md, js, page = out / "readings.md", out / "readings.json", out / "index.html"
    try:
        md.write_text(markdown_table(summaries), encoding="utf-8")
        js.write_text(json.dumps({s["reading"]: s for s in summaries}, indent=2) + "\n",
                      encoding="utf-8")
        page.write_text(_html_page(summaries, figs, time.perf_counter() - t0),
                        encoding="utf-8")
    except OSError as exc:
        raise UsageError(f"cannot write to {out}: {exc.strerror or exc}") from None
    return [str(md), str(js), str(page)]


def all_readings(out_dir: str | Path, figures: bool = True, jobs: int | None = None,
                 names: Sequence[str] = READING_NAMES, progress_stream: TextIO | None = None,
                 **overrides: Any) -> tuple[list[dict[str, Any]], list[str], float]:
    """Run every reading (or those in ``names``) with ``overrides``, write its directory,
    the table and the page; (summaries in ``names`` order, files, wall time in s).

    ``jobs`` worker processes (default: up to two, the machine's cores permitting) run
    the readings side by side; each run is deterministic for its seed, so the outputs do
    not depend on ``jobs``.
    """
    t0 = time.perf_counter()
    out = Path(out_dir)
    try:
        out.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise UsageError(f"cannot write to {out}: {exc.strerror or exc}") from None
    n_jobs = min(2, os.cpu_count() or 1) if jobs is None else jobs
    args = [(n, overrides, str(out), figures) for n in names]
    progress = Progress(len(args), "ibsmc-replicate", progress_stream)
    if n_jobs <= 1:
        done = []
        for a in args:
            done.append(_run_and_write(*a))
            progress.step(f"reading {a[0]}")
    else:
        # spawn, not fork: a caller with threads (a test runner, an application) cannot
        # hand a worker a lock some other thread held at the fork
        with ProcessPoolExecutor(max_workers=n_jobs,
                                 mp_context=multiprocessing.get_context("spawn")) as pool:
            futs = [pool.submit(_run_and_write, *a) for a in args]
            for fut, a in zip(futs, args, strict=True):   # in order: the outputs' order
                fut.result()
                progress.step(f"reading {a[0]}")
            done = [f.result() for f in futs]
    progress.close()
    summaries = [d[0] for d in done]
    files = [f for d in done for f in d[1]]
    files += write_page(summaries, files, out, started=t0)
    return summaries, files, time.perf_counter() - t0


__all__ = ["COLUMNS", "all_readings", "markdown_table", "paper_row", "run_readings",
           "table_row", "write_page"]
