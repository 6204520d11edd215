"""One flight of ``ibsmc-fly`` against the mock, both as real processes: the path the
demo (:mod:`ibsmc_offboard.demo`), the end-to-end tests, the benches and the examples all
run (no second code path for a figure).

:func:`run_flight` starts the mock on free ports (:func:`ibsmc_offboard.simproc.
launch_mock`), runs ``ibsmc-fly`` against it and reads the result back: the flight's
summary, its error against the mock's ground truth (:func:`truth_errors`) and the mock's
closing line. The stadium mission of the paper (section 4.2) and its home are the
defaults (:data:`STADIUM`, :data:`STADIUM_HOME`).
"""

from __future__ import annotations

import bisect
import contextlib
import csv
import json
import math
import subprocess
import sys
from collections.abc import Sequence
from pathlib import Path
from typing import Any

from .data import MISSIONS_DIR
from .flightlog import ErrorStats, read_flight_log
from .geodesy import project, reproject
from .simproc import child_env, launch_mock, mock_args, stop_process

__all__ = ["FLY_NICE", "STADIUM", "STADIUM_HOME", "contact_in_flight", "contact_text",
           "flight_outputs", "flight_result", "fly_command", "ground_contacts",
           "judged_truth", "lockstep_until", "log_phases", "mock_closing_line",
           "mock_command", "read_truth", "run_flight", "stop_process", "truth_errors"]

STADIUM = MISSIONS_DIR / "stadium.yaml"
# The stadium's P1 (paper section 4.2) at the mock's assumed 30 m AMSL (sitl_mock.config).
STADIUM_HOME = (24.0 + 58 / 60 + 5.9 / 3600, 121.0 + 11 / 60 + 25.2 / 3600, 30.0)
#: The flight client runs at a raised priority: on a busy machine a starved client leaves
#: a faster-than-real-time vehicle on stale setpoints (the mock, if starved, just slows).
FLY_NICE = -10


def mock_command(instance: int, speed: float, truth: Path | None, *, seed: int = 1,
                 home: tuple[float, float, float] = STADIUM_HOME,
                 extra: Sequence[str] = (), remote_port: int, gcs: bool = True,
                 lockstep: bool = False) -> list[str]:
    """The mock's command line on ephemeral ports, its offboard link sending to
    ``remote_port`` (:func:`ibsmc_offboard.simproc.launch_mock` starts it and reads the
    ports back; this is for callers that start the process themselves)."""
    return mock_args(speed=speed, seed=seed, instance=instance, client_port=remote_port,
                     gcs_client_port=14550 if gcs else None, lockstep=lockstep, truth=truth,
                     home=home, extra=extra)


def fly_command(mission: Path, log: Path, summary: Path, *, port: int,
                gains: Path | None = None, controller: str = "ibsmc",
                extra: Sequence[str] = (), lockstep: bool = False) -> list[str]:
    """``ibsmc-fly`` listening on ``port`` (where the mock's offboard link sends);
    ``lockstep``: against a lockstep mock (``ibsmc-fly --lockstep``)."""
    cmd = [sys.executable, "-m", "ibsmc_offboard.cli.fly", str(mission),
           "--connect", f"udp://127.0.0.1:{port}",
           "--log", str(log), "--summary-json", str(summary), "--controller", controller,
           "--nice", str(FLY_NICE)]
    if gains is not None:
        cmd += ["--gains", str(gains)]
    if lockstep:
        cmd.append("--lockstep")
    return cmd + list(extra)


def read_truth(path: Path) -> dict[str, list[float]]:
    """The mock's ground-truth CSV as columns (docs/contracts.md)."""
    cols: dict[str, list[float]] = {}
    with open(path, newline="") as f:
        reader = csv.DictReader(row for row in f if not row.startswith("#"))
        for rec in reader:
            for k, v in rec.items():
                if k is None:
                    continue
                try:
                    cols.setdefault(k, []).append(float(v))
                except (TypeError, ValueError):
                    cols.setdefault(k, []).append(math.nan)
    return cols


def truth_errors(log_path: Path, truth_path: Path, home: tuple[float, float, float]
                 ) -> dict[str, Any]:
    """Tracking error against the mock's truth (desired minus true position).

    The truth is NED about the mock's home; the flight's frame is PX4's local frame about
    its own origin (the first good GPS fix): each true position goes through lat/lon/alt
    about home and back about the origin, as the vehicle's own projection does. Also the
    estimate's own error (estimate minus truth), which is what the GPS noise costs.
    """
    log = read_flight_log(log_path)
    origin = log.metadata.get("origin") or {}
    lat0, lon0, alt0 = origin["lat_deg"], origin["lon_deg"], origin["alt_m"]
    tr = read_truth(truth_path)
    ts = tr["time_s"]

    def true_local(t: float) -> tuple[float, float, float] | None:
        i = bisect.bisect_left(ts, t)
        if i <= 0 or i >= len(ts):
            return None
        t0, t1 = ts[i - 1], ts[i]
        w = 0.0 if t1 == t0 else (t - t0) / (t1 - t0)
        n = tr["north_m"][i - 1] * (1 - w) + tr["north_m"][i] * w
        e = tr["east_m"][i - 1] * (1 - w) + tr["east_m"][i] * w
        d = tr["down_m"][i - 1] * (1 - w) + tr["down_m"][i] * w
        lat, lon = reproject(n, e, home[0], home[1])
        nl, el = project(lat, lon, lat0, lon0)
        return nl, el, -((home[2] - d) - alt0)

    track: list[tuple[float, float, float]] = []
    overall: list[tuple[float, float, float]] = []
    est: list[tuple[float, float, float]] = []
    bins: dict[int, list[float]] = {}       # vehicle-time bin -> [sum of e^2, samples]
    for r in log.rows:
        if r["phase"] not in ("takeoff", "track", "hold", "land"):
            continue
        t = float(r["time_s"])
        p = true_local(t)
        if p is None:
            continue
        err = (r["north_d_m"] - p[0], r["east_d_m"] - p[1], r["down_d_m"] - p[2])
        overall.append(err)
        e = (r["north_m"] - p[0], r["east_m"] - p[1], r["down_m"] - p[2])
        b = bins.setdefault(int(t // ESTIMATE_BIN_S), [0.0, 0.0])
        b[0] += e[0] * e[0] + e[1] * e[1] + e[2] * e[2]
        b[1] += 1.0
        if r["phase"] == "track":
            track.append(err)
            est.append(e)
    return {"tracking_vs_truth": ErrorStats.of(track).__dict__,
            "overall_vs_truth": ErrorStats.of(overall).__dict__,
            "estimate_minus_truth": ErrorStats.of(est).__dict__,
            "estimate_error_bins": " ".join(f"{k}:{v[0]:.6g}:{int(v[1])}"
                                            for k, v in sorted(bins.items()))}


#: the height the vehicle must first have reached before a return to the ground counts as a
#: contact: a lift-off that settles back below it (a spool-up hop) is still the takeoff's
CONTACT_AFTER_HEIGHT_M = 0.5
#: the flight log's phases in which the vehicle is meant to meet the ground
LANDING_PHASES = ("land", "landed")


def log_phases(log_path: Path) -> list[tuple[float, str]]:
    """The flight log's (vehicle time, phase) rows; [] when it cannot be read."""
    with contextlib.suppress(OSError, KeyError, ValueError):
        return [(float(r["time_s"]), str(r["phase"])) for r in read_flight_log(log_path).rows]
    return []


def ground_contacts(truth: dict[str, list[float]], phases: Sequence[tuple[float, str]]
                    ) -> list[dict[str, Any]]:
    """Every time the vehicle came back onto the ground after its first climb past
    :data:`CONTACT_AFTER_HEIGHT_M`, from the mock's truth (its ground holds ``down_m`` at
    exactly 0: sitl_mock/world.py ``World._ground``): the vehicle time, the sink speed in
    the last row above the ground (m/s, downward) and the flight's phase then (``phases``:
    :func:`log_phases`, in time order).

    The mock's ground never breaks anything (it levels the vehicle and lets it fly on), so
    a fall onto it mid-mission can look like a flight that recovered; a contact outside
    :data:`LANDING_PHASES` is what a real airframe meets as a crash (``in_flight``)."""
    ts, downs, vds = truth["time_s"], truth["down_m"], truth["vd_m_s"]
    times = [t for t, _ in phases]
    out: list[dict[str, Any]] = []
    risen = False
    for i in range(1, len(ts)):
        if not risen:
            risen = -downs[i] >= CONTACT_AFTER_HEIGHT_M
            continue
        if downs[i] >= 0.0 > downs[i - 1]:
            k = bisect.bisect_right(times, ts[i]) - 1
            phase = phases[k][1] if k >= 0 else "preflight"
            out.append({"t_s": ts[i], "sink_m_s": vds[i - 1], "phase": phase,
                        "in_flight": phase not in LANDING_PHASES})
    return out


#: the estimator error's vehicle-time bins (s), airborne: two flights of one world are
#: compared over the bins both flew (their track phases cover different vehicle times
#: when one is slowed down, and the GPS's drift is slow)
ESTIMATE_BIN_S = 5.0


def estimate_error_common(a: str, b: str) -> tuple[float, float, int]:
    """Two flights' estimator error RMS (m) over the vehicle-time bins both flew whole
    (the same sample count: an edge bin one flight only began is left out), and how many
    bins; from :func:`truth_errors`' ``estimate_error_bins``."""
    def parse(text: str) -> dict[int, tuple[float, int]]:
        out = {}
        for item in text.split():
            k, sq, n = item.split(":")
            out[int(k)] = (float(sq), int(n))
        return out

    pa, pb = parse(a), parse(b)
    common = [k for k in pa if k in pb and pa[k][1] == pb[k][1] and pa[k][1] > 0]
    na = sum(pa[k][1] for k in common)
    if not common or na == 0:
        return math.nan, math.nan, 0
    ra = math.sqrt(sum(pa[k][0] for k in common) / na)
    rb = math.sqrt(sum(pb[k][0] for k in common) / na)
    return ra, rb, len(common)


def run_flight(mission: Path, out: Path, *, instance: int = 0, speed: float = 20.0,
               lockstep: bool = True, gains: Path | None = None, controller: str = "ibsmc",
               mock_args: Sequence[str] = (), fly_args: Sequence[str] = (), seed: int = 1,
               quiet: bool = False, timeout_s: float = 300.0,
               home: tuple[float, float, float] = STADIUM_HOME, gcs: bool = False
               ) -> dict[str, Any]:
    """Start the mock on free ports, fly ``mission`` with ``ibsmc-fly``, stop the mock;
    the result dict.

    ``lockstep`` (default): the mock waits at each position sample for ``ibsmc-fly``'s
    answer (``ibsmc-sim --lockstep``), so the flight does not depend on how fast the host
    is; ``speed`` is then a ceiling (0: as fast as both processes go). ``instance`` sets
    the mock's system id (instance + 1); its ports are always free ones.

    The dict is ``ibsmc-fly``'s ``--summary-json`` plus ``exit_code``, the error against
    the truth (``truth``), the mock's clock as it ran (``mock_clock``: its closing line)
    and the paths written. Both processes' output go to files in ``out`` (``mock.log``,
    ``fly.log``).
    """
    log, summary, truth = flight_outputs(out)
    env = child_env()
    with launch_mock(out, name="mock", speed=speed, seed=seed, instance=instance,
                     lockstep=lockstep, gcs=gcs, truth=truth, home=home, extra=mock_args
                     ) as mock, open(out / "fly.log", "w") as fly_out:
        fly = subprocess.Popen(fly_command(mission, log, summary, port=mock.client_port,
                                           gains=gains, controller=controller,
                                           extra=fly_args, lockstep=lockstep),
                               stdout=subprocess.PIPE, stderr=fly_out, text=True, env=env)
        try:
            stdout, _ = fly.communicate(timeout=timeout_s)
        except subprocess.TimeoutExpired:
            stop_process(fly)
            stdout = ""
        code = fly.returncode
    result = flight_result(out, code, stdout, home)
    result["paths"] = {"log": str(log), "truth": str(truth), "summary": str(summary),
                       "fly_log": str(out / "fly.log"), "mock_log": str(out / "mock.log")}
    if not quiet:
        print(stdout, end="")
    return result


def flight_outputs(out: Path) -> tuple[Path, Path, Path]:
    """``out`` made, and the flight log, summary and truth paths in it, emptied of an
    earlier flight's files (a result must never read a previous run's)."""
    out.mkdir(parents=True, exist_ok=True)
    paths = (out / "flight.csv", out / "summary.json", out / "truth.csv")
    for p in paths:
        with contextlib.suppress(FileNotFoundError):
            p.unlink()
    return paths


def flight_result(out: Path, exit_code: int | None, stdout: str,
                  home: tuple[float, float, float]) -> dict[str, Any]:
    """A flown flight's result from the files in ``out`` (:func:`flight_outputs`):
    ``ibsmc-fly``'s summary, its exit code and output, the mock's closing line, the true
    height's maximum, the vehicle's returns to the ground (``ground_contacts``:
    :func:`ground_contacts`) and the tracking error against the truth (``truth``: an
    ``error`` entry where the files cannot be compared)."""
    log, summary, truth = out / "flight.csv", out / "summary.json", out / "truth.csv"
    result: dict[str, Any] = {}
    if summary.exists():
        result = json.loads(summary.read_text())
    result["exit_code"] = exit_code
    result["stdout"] = stdout
    result["mock_clock"] = mock_closing_line(out / "mock.log")
    if truth.exists():
        with contextlib.suppress(KeyError, ValueError, OSError):
            cols = judged_truth(read_truth(truth), lockstep_until(result["mock_clock"]))
            result["true_height_max_m"] = -min(cols["down_m"]) if cols["down_m"] else None
            result["ground_contacts"] = ground_contacts(cols, log_phases(log))
    if log.exists() and truth.exists():
        try:
            result["truth"] = truth_errors(log, truth, home)
        except (KeyError, ValueError, OSError) as exc:
            result["truth"] = {"error": str(exc)}
    return result


def lockstep_until(clock: str) -> float:
    """The vehicle time the lockstep ended at, from the mock's closing line (``until t=``:
    the client's goodbye, the same in every run); NaN when it has none."""
    if ", until t=" not in clock:
        return math.nan
    try:
        return float(clock.rsplit(", until t=", 1)[1].split(",", 1)[0])
    except ValueError:
        return math.nan


def judged_truth(cols: dict[str, list[float]], until_s: float) -> dict[str, list[float]]:
    """The truth's rows up to ``until_s`` (all of them when NaN). After a lockstep ends
    the mock free-runs, and a vehicle left in the air (PX4's failsafe) goes on in the
    truth for as long as the mock is left running, which the host decides: a judged
    figure (the height, the ground contacts) covers the flight up to its goodbye."""
    if until_s != until_s:
        return cols
    n = bisect.bisect_right(cols["time_s"], until_s + 1e-6)
    return {k: v[:n] for k, v in cols.items()}


def contact_in_flight(result: dict[str, Any]) -> dict[str, Any] | None:
    """The first of a flight result's ground contacts outside its landing (a crash on a
    real airframe), None when there is none."""
    return next((c for c in result.get("ground_contacts") or () if c["in_flight"]), None)


def contact_text(c: dict[str, Any]) -> str:
    """A ground contact in words: "hit the ground at 8.8 m/s in the takeoff (t=30.3 s)"."""
    return f"hit the ground at {c['sink_m_s']:.1f} m/s in the {c['phase']} (t={c['t_s']:.1f} s)"


def mock_closing_line(path: Path) -> str:
    """The mock's last line ("ibsmc-sim: stopped at ...": its clock and counters)."""
    try:
        lines = [ln for ln in path.read_text(errors="replace").splitlines()
                 if ln.startswith("ibsmc-sim: stopped")]
    except OSError:
        return ""
    return lines[-1] if lines else ""


