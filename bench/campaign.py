"""The robustness campaign: ``python -m bench.campaign --out out/campaign``.

Flies the stadium mission (``missions/stadium.yaml``) many times over real MAVLink, each
flight a real ``ibsmc-sim --lockstep`` process and a real ``ibsmc-fly`` process on free
ports, with the IB-SMC and with PX4's P-PID (``ibsmc-fly --controller px4``) on the same
random draws. A draw is everything the world holds against the vehicle:

* the mock's seed (sensor noise, gusts, the paper's disturbances' phases);
* a steady wind of 0-5 m/s from any direction (horizontal);
* gusts: the mock's first-order turbulence with sigma 0-1 m/s (``--gust``);
* a payload: the plant's mass 80-120 % of the airframe's (``--mass-scale``), which the
  autopilot does not know of;
* a wrong hover thrust: ``MPC_THR_HOVER`` 80-120 % of the airframe's true value;
* one motor (any of the four) at 70-100 % of its thrust from arming on (``--fault``);
* GPS noise on or off, the paper's disturbances (its d1, d2) on or off, each half the time.

The draws come from one campaign seed (``--seed``): the same seed gives the same draws,
whatever the order the flights run in or the machine. Both controllers start at the same
vehicle time (``ibsmc-fly --start-at``), and in lockstep from the mock's first step they
meet the same noise (the mock's stream digests, in ``results.csv``, say so); each pair is
flown side by side (two flights in parallel, ``--jobs``, one per core), the loop-delay
check on as in every user's flight. ``ibsmc-fly`` is started first, listening, and the
mock second (:func:`run_flight_client_first`): the mock waits at t = 0 for its answer.

Out (``--out DIR``): ``results.csv`` (one row per flight: the draw and the outcome),
``table.md`` (median, 95th percentile and worst tracking RMS and max against the mock's
ground truth per controller, failsafes and failures counted, the IB-SMC/P-PID ratio of the
tracking RMS with a bootstrap 95 % interval over the paired draws), ``cdf.png`` (the
tracking RMS's distribution per controller), ``campaign.json`` (the same figures, the
command, the machine's load, flights per minute, CPU seconds per flight: the mock's, the
client's, the campaign's own).

A study that outgrows one machine goes through Dask unchanged (``pip install -e
'.[dask]'``): ``--dask`` runs every flight as a Dask task on a local cluster (one worker
process per job), ``--scheduler ADDRESS`` on a running cluster of many machines; each task
starts its own mock and client on free ports, in a temporary folder on its worker, and
returns the row.

Nothing here is tuned toward a result: the ranges above are fixed before any run, and the
table reports what the flights did.

Size: about 700 lines, one subject: the campaign end to end (the draws, one flight of a
draw, the table, CSV and CDF, and the Dask path), kept in one file so a study's rules can
be read in one place; the flight itself is :mod:`ibsmc_offboard.simflight`'s, the
statistics (percentiles, pairs, the bootstrap, the summary) :mod:`bench.campaign_stats`',
the draws' feasibility classes :mod:`bench.campaign_classes`.
"""

from __future__ import annotations

import argparse
import concurrent.futures
import contextlib
import csv
import json
import math
import os
import platform
import shutil
import subprocess
import sys
import tempfile
import time
from collections.abc import Callable, Sequence
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

import numpy as np

from ibsmc_offboard.progress import Progress

from . import campaign_classes as classes
from .campaign_stats import CONTROLLERS, summarize
from .campaign_stats import as_bool as _bool
from .campaign_stats import as_float as _num

ROOT = Path(__file__).resolve().parent.parent
STADIUM = ROOT / "missions" / "stadium.yaml"

# ---- the draw's ranges (fixed before any run; the module docstring says why each)
WIND_MAX_M_S = 5.0
GUST_SIGMA_MAX_M_S = 1.0
MASS_SCALE_RANGE = (0.8, 1.2)
HOVER_SCALE_RANGE = (0.8, 1.2)
MOTOR_EFF_RANGE = (0.7, 1.0)
#: the airframe's true hover thrust (configs/airframe_x.yaml: weight / maximum thrust), the
#: mock's MPC_THR_HOVER default; read from the airframe so that it cannot drift
_HOVER_NOMINAL: float | None = None

#: vehicle time (s since boot) both controllers switch to OFFBOARD at: past the end of the
#: preflight handshake (the row records when each flight did start; the table counts the
#: pairs that did not start together)
START_AT_S = 20.0
#: the mock's --speed (0: as fast as the two processes go; in lockstep a ceiling)
SPEED_CEILING = 0.0
#: a flight that has not ended after this much wall time is stopped (and counted failed)
FLIGHT_TIMEOUT_S = 600.0
#: the true height may exceed the mission's max_height_m by this much (issue 11's rule)
HEIGHT_MARGIN_M = 1.0


def hover_nominal() -> float:
    global _HOVER_NOMINAL
    if _HOVER_NOMINAL is None:
        from ibsmc_offboard.params import load_airframe

        _HOVER_NOMINAL = load_airframe(ROOT / "configs" / "airframe_x.yaml").hover_thrust_norm
    return _HOVER_NOMINAL


@dataclass(frozen=True)
class Draw:
    """One random world, flown by each controller."""

    index: int
    seed: int                    # the mock's --seed
    wind_m_s: float              # steady horizontal wind speed
    wind_from_deg: float         # where it blows from (0 north, 90 east)
    gust_sigma_m_s: float
    mass_scale: float            # plant mass / airframe mass
    hover_scale: float           # MPC_THR_HOVER / the true hover thrust
    motor_index: int             # the weak motor (0-3, PX4's order)
    motor_eff: float             # its share of full thrust
    gps_noise: bool
    paper_disturbances: bool

    def wind_ned(self) -> tuple[float, float, float]:
        """The air's velocity, NED (wind from the north blows toward the south)."""
        a = math.radians(self.wind_from_deg)
        return (-self.wind_m_s * math.cos(a), -self.wind_m_s * math.sin(a), 0.0)

    def mock_args(self) -> list[str]:
        n, e, d = self.wind_ned()
        args = [f"--wind={n:.4f},{e:.4f},{d:.4f}", "--gust", f"{self.gust_sigma_m_s:.4f}",
                "--mass-scale", f"{self.mass_scale:.4f}",
                "--param", f"MPC_THR_HOVER={hover_nominal() * self.hover_scale:.5f}",
                "--gps-noise", "on" if self.gps_noise else "off"]
        if self.motor_eff < 1.0:
            args += ["--fault",
                     f"t=arm+0:motor={self.motor_eff:.4f},index={self.motor_index}"]
        if self.paper_disturbances:
            args.append("--paper-disturbances")
        return args


def make_draws(campaign_seed: int, n: int) -> list[Draw]:
    """``n`` draws from ``campaign_seed`` (the same seed, the same draws, in order: draw
    ``i`` does not depend on ``n``)."""
    out = []
    for i in range(n):
        rng = np.random.default_rng([campaign_seed, i])
        u = rng.random(9)
        out.append(Draw(
            index=i, seed=int(rng.integers(1, 2**31 - 1)),
            wind_m_s=float(WIND_MAX_M_S * u[0]), wind_from_deg=float(360.0 * u[1]),
            gust_sigma_m_s=float(GUST_SIGMA_MAX_M_S * u[2]),
            mass_scale=float(MASS_SCALE_RANGE[0]
                             + (MASS_SCALE_RANGE[1] - MASS_SCALE_RANGE[0]) * u[3]),
            hover_scale=float(HOVER_SCALE_RANGE[0]
                              + (HOVER_SCALE_RANGE[1] - HOVER_SCALE_RANGE[0]) * u[4]),
            motor_index=int(4 * u[5]) % 4,
            motor_eff=float(MOTOR_EFF_RANGE[0] + (MOTOR_EFF_RANGE[1] - MOTOR_EFF_RANGE[0])
                            * u[6]),
            gps_noise=bool(u[7] < 0.5), paper_disturbances=bool(u[8] < 0.5)))
    return out


# ------------------------------------------------------------------------ one flight


def fly(draw: Draw, controller: str, *, mission: Path = STADIUM, out: Path | None = None,
        start_at_s: float = START_AT_S, max_height_m: float | None = None,
        speed: float = SPEED_CEILING) -> dict[str, Any]:
    """Fly one draw with one controller; the CSV row (the draw, then the outcome).

    ``out``: keep the flight's files there (default: a temporary folder, removed)."""
    from ibsmc_offboard.mission import load_mission

    if max_height_m is None:
        max_height_m = float(load_mission(mission).limits.max_height_m)
    tmp = None
    if out is None:
        tmp = tempfile.mkdtemp(prefix=f"campaign-{draw.index}-{controller}-")
        out = Path(tmp)
    t0 = time.monotonic()
    try:
        res = run_flight_client_first(
            mission, out, speed=speed, controller=controller, seed=draw.seed,
            timeout_s=FLIGHT_TIMEOUT_S, mock_args=draw.mock_args(),
            # the loop-delay check on, as in every user's flight: in lockstep the loop
            # delay is the modelled one (ibsmc-sim --lockstep-delay), on any host
            fly_args=["--start-at", f"{start_at_s:g}", "--quiet"])
        wall = time.monotonic() - t0
        res["offboard_t_s"] = first_flight_time(out / "flight.csv")
        row = outcome(res, max_height_m)
        row["wall_s"] = round(wall, 2)
        if row["failed"]:           # what ibsmc-fly said last (its files are not kept)
            with contextlib.suppress(OSError):
                lines = (out / "fly.log").read_text(errors="replace").splitlines()
                row["fly_tail"] = " | ".join(lines[-3:])[:500]
    finally:
        if tmp is not None:
            shutil.rmtree(tmp, ignore_errors=True)
    return {**asdict(draw), **classes.draw_feasibility(draw, mission),
            "controller": controller, **row}


def run_flight_client_first(mission: Path, out: Path, *, speed: float, controller: str,
                            seed: int, timeout_s: float, mock_args: Sequence[str],
                            fly_args: Sequence[str]) -> dict[str, Any]:
    """:func:`ibsmc_offboard.simflight.run_flight` (lockstep, the stadium's home), with
    ``ibsmc-fly`` started first, listening on a free port, and the mock second, sending
    there: the same two processes and command lines, the same result dict.

    Why the order: until the setpoint stream begins the mock free-runs (no stamped
    setpoint to wait for), as fast as ``speed`` lets it. Started first, the mock ran
    on while ``ibsmc-fly`` was still importing (some 0.3 s of wall, 10-30 s of vehicle
    time at ``--speed 0``, more on a busy host): its CPU, and a handshake that ended past
    ``--start-at``, so the two flights of a draw switched to OFFBOARD at different
    vehicle times and met different noise. Started second, it finds the client
    waiting for its heartbeat; the handshake then takes what the mock's own preflight
    takes (its GPS fix, some 15 s of vehicle time) and the stream begins before
    ``--start-at``."""
    from ibsmc_offboard.simflight import STADIUM_HOME, flight_outputs, flight_result, fly_command
    from ibsmc_offboard.simproc import child_env, free_udp_port, launch_mock, stop_process

    log, summary, truth = flight_outputs(out)
    env = child_env()
    port = free_udp_port()
    stdout = ""
    mock_cpu = math.nan
    with open(out / "fly.log", "w") as fly_out:
        proc = subprocess.Popen(fly_command(mission, log, summary, port=port,
                                            controller=controller, extra=fly_args,
                                            lockstep=True),
                                stdout=subprocess.PIPE, stderr=fly_out, text=True, env=env)
        try:
            with launch_mock(out, name="mock", speed=speed, seed=seed, lockstep=True,
                             truth=truth, home=STADIUM_HOME, client_port=port,
                             extra=mock_args) as mock:
                try:
                    stdout, _ = proc.communicate(timeout=timeout_s)
                except subprocess.TimeoutExpired:
                    stop_process(proc)
                mock_cpu = process_cpu_s(mock.proc.pid)
        finally:
            stop_process(proc)
            if proc.stdout is not None:
                proc.stdout.close()
    result = flight_result(out, proc.returncode, stdout, STADIUM_HOME)
    result["mock_cpu_s"] = mock_cpu
    result["streams"] = mock_streams_line(out / "mock.log")
    return result


def mock_streams_line(path: Path) -> str:
    """The mock's random streams by vehicle time (its "ibsmc-sim: streams" line: ``t:digest``
    every 10 s), '' when there is none."""
    try:
        lines = [ln for ln in path.read_text(errors="replace").splitlines()
                 if ln.startswith("ibsmc-sim: streams ")]
    except OSError:
        return ""
    return lines[-1].removeprefix("ibsmc-sim: streams ").strip() if lines else ""


def process_cpu_s(pid: int) -> float:
    """CPU seconds (user + system) a running process has used so far, from
    ``/proc/PID/stat`` (NaN where there is none: not Linux, or the process is gone)."""
    try:
        with open(f"/proc/{pid}/stat") as f:
            fields = f.read().rsplit(")", 1)[1].split()
        return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")
    except (OSError, ValueError, IndexError):
        return math.nan


def first_flight_time(log: Path) -> float:
    """Vehicle time of the flight log's first row past the preflight (NaN: none)."""
    try:
        with open(log, newline="") as f:
            for rec in csv.DictReader(row for row in f if not row.startswith("#")):
                if rec.get("phase") not in (None, "preflight"):
                    return _num(rec.get("time_s"))
    except OSError:
        pass
    return math.nan


def outcome(res: dict[str, Any], max_height_m: float) -> dict[str, Any]:
    """A flight's result (:func:`ibsmc_offboard.simflight.run_flight`) as the CSV's columns.
    Failed: ``ibsmc-fly`` exited non-zero, the vehicle did not land and disarm, its true
    height broke the mission's limit, or it hit the ground outside its landing
    (:func:`ibsmc_offboard.simflight.contact_in_flight`)."""
    from ibsmc_offboard.simflight import contact_in_flight, contact_text

    truth = res.get("truth") or {}
    tvt = truth.get("tracking_vs_truth") or {}
    est = truth.get("estimate_minus_truth") or {}
    summ = res.get("summary") or {}
    tk = summ.get("tracking") or {}
    phases = summ.get("phases") or {}
    code = res.get("exit_code")
    height = _num(res.get("true_height_max_m"))
    landed = bool(res.get("landed")) and bool(res.get("disarmed"))
    breach = not (height <= max_height_m + HEIGHT_MARGIN_M)      # NaN: no truth, a breach
    failsafe = bool(phases.get("failsafe", 0)) or code in (3, 5)
    reason = str(res.get("reason") or ("timed out" if code is None else ""))
    crash = contact_in_flight(res)
    if crash is not None:
        # the mock's ground lets a vehicle that fell onto it fly on: a crash all the same
        reason = f"{contact_text(crash)}; {reason}"
    started = _num(res.get("offboard_t_s"))
    return {
        "exit_code": -1 if code is None else int(code), "reason": reason[:200],
        "landed": landed, "failsafe": failsafe,
        "failed": bool(code != 0 or not landed or breach or crash is not None),
        "ground_contact": "" if crash is None else f"{crash['t_s']:.2f}:{crash['sink_m_s']:.2f}:"
                                                   f"{crash['phase']}",
        "true_height_max_m": height,
        "rms_3d_m": _num(tvt.get("rms_3d_m")), "max_3d_m": _num(tvt.get("max_3d_m")),
        "est_rms_3d_m": _num(tk.get("rms_3d_m")), "est_max_3d_m": _num(tk.get("max_3d_m")),
        "estimate_error_rms_m": _num(est.get("rms_3d_m")),
        "estimate_error_bins": str(truth.get("estimate_error_bins") or ""),
        "samples": int(tvt.get("samples") or 0),
        "all_waypoints_passed": bool(res.get("all_waypoints_passed")),
        "offboard_t_s": started,
        "mock_clock": str(res.get("mock_clock") or "").removeprefix("ibsmc-sim: "),
        "mock_cpu_s": round(_num(res.get("mock_cpu_s")), 2),
        "lockstep_held": lockstep_held(str(res.get("mock_clock") or "")),
        "sim_s": _stopped_at(str(res.get("mock_clock") or "")),
        "streams": str(res.get("streams") or ""),
    }


def lockstep_held(clock: str) -> bool:
    """Whether the mock's closing line says the lockstep held to the end: engaged, and
    released only by the client's goodbye (not by a wait it gave up on)."""
    if "engaged 1" not in clock or "released: " not in clock:
        return False
    why = clock.rsplit("released: ", 1)[1].split(")", 1)[0]
    return why in ("none", "the client said goodbye 1")


def _stopped_at(clock: str) -> float:
    """The vehicle time the flight took, from the mock's closing line: where the lockstep
    ended (``until t=``: the client's goodbye, deterministic), else where the mock
    stopped (NaN: neither; free-running, that depends on when it was stopped)."""
    from ibsmc_offboard.simflight import lockstep_until

    until = lockstep_until(clock)
    if until == until:
        return until
    head = clock.removeprefix("ibsmc-sim: ").removeprefix("stopped at t=")
    return _num(head.split(" ", 1)[0]) if head != clock else math.nan


def _m(x: float) -> str:
    return "failed" if x == math.inf else f"{x:.3f}"


def format_table(s: dict[str, Any]) -> str:
    """The summary as a Markdown table."""
    names = {"ibsmc": "IB-SMC", "px4": "P-PID (PX4)"}
    lines = ["| controller | flights | RMS median (m) | RMS p95 (m) | RMS worst (m) "
             "| max median (m) | max p95 (m) | max worst (m) | failsafes | failures |",
             "|---|---|---|---|---|---|---|---|---|---|"]
    for c in CONTROLLERS:
        d = s["controllers"][c]
        r, m = d["rms_3d_m"], d["max_3d_m"]
        lines.append(f"| {names[c]} | {d['flights']} | {_m(r['median'])} | {_m(r['p95'])} | "
                     f"{_m(r['worst'])} | {_m(m['median'])} | {_m(m['p95'])} | "
                     f"{_m(m['worst'])} | {d['failsafes']} | {d['failures']} |")
    lines.append("")
    lines.append("Tracking error: desired minus the mock's true position, 3-D, over the "
                 "track phase; a failed flight ranks as the worst (\"failed\").")
    lines.append("")
    for key, what in (("rms_3d_m", "tracking RMS against the truth"),
                      ("est_rms_3d_m", "tracking RMS against the estimate (what the "
                                       "controller sees)")):
        q = s[f"ratio_{key}"]
        lines.append(f"IB-SMC / P-PID, {what}: {q['geomean']:.3f} (bootstrap 95 % interval "
                     f"{q['lo']:.3f}-{q['hi']:.3f}; geometric mean of the {q['pairs']} draws "
                     f"both flew through; IB-SMC lower in {q['ibsmc_better']} of them)")
        lines.append("")
    if s.get("classes"):
        lines.append(classes.format_classes(s))
    return "\n".join(lines).rstrip() + "\n"


def plot_cdf(rows: Sequence[dict[str, Any]], path: Path) -> None:
    """The empirical CDF of the tracking RMS and max (against the truth) per controller,
    over all its flights: a failed flight counts as worse than any, so the curve stops
    short of 1 by the failed share."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, 2, figsize=(10, 4))
    for ax, key, what in ((axes[0], "rms_3d_m", "tracking RMS 3-D against the truth (m)"),
                          (axes[1], "max_3d_m", "tracking max 3-D against the truth (m)")):
        for c, label in (("ibsmc", "IB-SMC"), ("px4", "P-PID (PX4)")):
            rs = [r for r in rows if r["controller"] == c]
            v = np.sort([_num(r[key]) for r in rs if not _bool(r["failed"])
                         and math.isfinite(_num(r[key]))])
            if v.size:
                failed = len(rs) - v.size
                ax.step(v, np.arange(1, v.size + 1) / len(rs), where="post",
                        label=f"{label} ({len(rs)} flights, {failed} failed)")
        ax.set_xlabel(what)
        ax.set_ylabel("fraction of flights")
        ax.grid(True, alpha=0.3)
        ax.legend(loc="lower right")
    fig.suptitle("Stadium mission, random wind, gusts, payload, hover thrust, weak motor, "
                 "GPS noise, disturbances", fontsize=10)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


# ------------------------------------------------------------------------ running


#: results.csv: what a flight did, the same bytes for the same campaign seed with any
#: --jobs, on Dask, on any host load (the flights run in lockstep)
FIELDS = [*Draw.__dataclass_fields__, "controller", "exit_code", "reason", "landed",
          "failsafe", "failed", "true_height_max_m", "rms_3d_m", "max_3d_m", "est_rms_3d_m",
          "est_max_3d_m", "estimate_error_rms_m", "samples", "all_waypoints_passed",
          "offboard_t_s", "sim_s", "lockstep_held", "streams", "estimate_error_bins",
          "ground_contact", "fly_tail",
          *classes.FIELDS]
#: timing.csv: how the host ran it (wall, CPU, the mock's clock): not judged
TIMING_FIELDS = ["index", "controller", "wall_s", "mock_cpu_s", "sim_s", "done_s",
                 "mock_clock"]


def write_csv(rows: Sequence[dict[str, Any]], path: Path,
              fields: Sequence[str] = FIELDS) -> None:
    with open(path, "w", newline="") as f:
        w = csv.DictWriter(f, fieldnames=fields, extrasaction="ignore")
        w.writeheader()
        for r in sorted(rows, key=lambda r: (r["index"], r["controller"])):
            w.writerow(r)


def _task(draw: Draw, controller: str, mission: str, keep: str | None) -> dict[str, Any]:
    """One flight as a pickled task (threads here, Dask workers elsewhere)."""
    out = Path(keep) / f"d{draw.index:04d}_{controller}" if keep else None
    return fly(draw, controller, mission=Path(mission), out=out)


def jobs_of(draws: Sequence[Draw]) -> list[tuple[Draw, str]]:
    """The flights in order: each draw's two controllers next to each other (so a pair
    runs side by side, under the same load)."""
    return [(d, c) for d in draws for c in CONTROLLERS]


def run_local(jobs: Sequence[tuple[Draw, str]], n_jobs: int, mission: Path,
              keep: Path | None, on_row: Callable[[dict[str, Any]], None]) -> None:
    with concurrent.futures.ThreadPoolExecutor(max_workers=n_jobs) as ex:
        futs = [ex.submit(_task, d, c, str(mission), str(keep) if keep else None)
                for d, c in jobs]
        for fut in concurrent.futures.as_completed(futs):
            on_row(fut.result())


def run_dask(jobs: Sequence[tuple[Draw, str]], n_jobs: int, mission: Path,
             scheduler: str | None, on_row: Callable[[dict[str, Any]], None]) -> None:
    """Every flight a Dask task: a local cluster of ``n_jobs`` single-threaded worker
    processes, or the cluster at ``scheduler``."""
    try:
        from dask.distributed import Client, LocalCluster, as_completed
    except ImportError:
        raise SystemExit("campaign: --dask needs dask: pip install -e '.[dask]'") from None
    cluster = None
    if scheduler is None:
        cluster = LocalCluster(n_workers=n_jobs, threads_per_worker=1, processes=True,
                               dashboard_address=None, silence_logs=40)
        client = Client(cluster)
    else:
        client = Client(scheduler)
    try:
        futs = [client.submit(_task, d, c, str(mission), None, pure=False,
                              key=f"flight-{d.index}-{c}") for d, c in jobs]
        for fut in as_completed(futs):
            on_row(fut.result())
    finally:
        client.close()
        if cluster is not None:
            cluster.close()


def run_campaign(*, out: Path, draws: int, seed: int, n_jobs: int = 2,
                 mission: Path = STADIUM, dask: bool = False, scheduler: str | None = None,
                 keep: bool = False, log: Callable[[str], None] | None = None,
                 draw_ids: Sequence[int] | None = None) -> dict[str, Any]:
    """Fly ``draws`` draws with both controllers; write the outputs; the summary dict.

    ``draw_ids``: fly only these draws of the campaign seed (draw ``i`` is the same
    world as in the full campaign); ``draws`` is then their count."""
    out.mkdir(parents=True, exist_ok=True)
    if draw_ids:
        every = make_draws(seed, max(draw_ids) + 1)
        ds = [every[i] for i in sorted(set(draw_ids))]
        draws = len(ds)
    else:
        ds = make_draws(seed, draws)
    jobs = jobs_of(ds)
    rows: list[dict[str, Any]] = []
    load0 = os.getloadavg()
    cpu0 = _cpu_times()
    t0 = time.monotonic()

    meta = {"draws": draws, "campaign_seed": seed, "jobs": n_jobs, "loadavg_start": load0,
            "mission": str(mission), "command": " ".join(sys.argv)}
    (out / "campaign.json").write_text(json.dumps(meta, indent=2))

    progress = Progress(len(jobs), "campaign")      # stderr: one line, or every tenth

    def on_row(r: dict[str, Any]) -> None:
        r["done_s"] = round(time.monotonic() - t0, 1)
        rows.append(r)
        if log is not None:
            progress.step(f"draw {r['index']} {r['controller']}: "
                          f"RMS {r['rms_3d_m']:.3f} m, max {r['max_3d_m']:.3f} m, "
                          f"{'FAILED ' if r['failed'] else ''}{r['reason']} "
                          f"({r['wall_s']:.0f} s)")
        if len(rows) % 20 == 0:
            write_csv(rows, out / "results.csv")

    if dask or scheduler is not None:
        run_dask(jobs, n_jobs, mission, scheduler, on_row)
    else:
        run_local(jobs, n_jobs, mission, out / "flights" if keep else None, on_row)
    progress.close()
    wall = time.monotonic() - t0
    load1 = os.getloadavg()
    cpu1 = _cpu_times()
    write_csv(rows, out / "results.csv")
    write_csv(rows, out / "timing.csv", TIMING_FIELDS)
    s = summarize(rows, seed=seed)
    sim_total = sum(x for x in (_num(r.get("sim_s")) for r in rows) if math.isfinite(x))
    s["sim_s"] = round(sim_total, 1)
    s["rtf"] = round(sim_total / wall, 2) if wall > 0 else math.nan
    s["rtf_per_core"] = round(s["rtf"] / max(1, min(n_jobs, os.cpu_count() or 1)), 2)
    s["cpu"] = cpu_per_flight(rows, cpu1[0] - cpu0[0], cpu1[1] - cpu0[1],
                              local=not (dask or scheduler is not None))
    s.update({"flights": len(rows), "draws": draws, "campaign_seed": seed,
              "mission": str(mission.relative_to(ROOT) if mission.is_relative_to(ROOT)
                             else mission),
              "wall_s": round(wall, 1), "flights_per_min": round(len(rows) / wall * 60, 2),
              "jobs": n_jobs, "engine": "dask" if (dask or scheduler) else "threads",
              "cpus": os.cpu_count(), "loadavg_start": load0, "loadavg_end": load1,
              "python": platform.python_version(), "command": " ".join(sys.argv)})
    write_report(rows, s, out)
    return s


def _cpu_times() -> tuple[float, float]:
    """(CPU s of the finished child processes, CPU s of this process), user + system."""
    import resource

    c = resource.getrusage(resource.RUSAGE_CHILDREN)
    m = resource.getrusage(resource.RUSAGE_SELF)
    return c.ru_utime + c.ru_stime, m.ru_utime + m.ru_stime


def cpu_per_flight(rows: Sequence[dict[str, Any]], children_s: float, self_s: float, *,
                   local: bool) -> dict[str, float]:
    """CPU seconds per flight: the mock (its own figure, read before it is stopped), the
    client (all the children's CPU less the mocks': ``ibsmc-fly`` and the mocks'
    shutdowns) and this process (starting them, reading the results); the children's
    only when they ran here (not with Dask)."""
    n = max(1, len(rows))
    mock = [_num(r.get("mock_cpu_s")) for r in rows]
    mock_s = sum(x for x in mock if math.isfinite(x))
    known = all(math.isfinite(x) for x in mock) and local
    return {"flights": len(rows),
            "total_s": round((children_s + self_s) / n, 2) if local else math.nan,
            "mock_s": round(mock_s / n, 2),
            "client_s": round((children_s - mock_s) / n, 2) if known else math.nan,
            "campaign_s": round(self_s / n, 2) if local else math.nan}


def write_report(rows: Sequence[dict[str, Any]], s: dict[str, Any], out: Path) -> None:
    """table.md, campaign.json and cdf.png in ``out``."""
    wall, draws, seed, n_jobs = s["wall_s"], s["draws"], s["campaign_seed"], s["jobs"]
    load0, load1 = s["loadavg_start"], s["loadavg_end"]
    table = format_table(s)
    table += (f"\n{len(rows)} flights ({draws} draws x 2 controllers, campaign seed {seed}) "
              f"in {wall / 60:.1f} min: {s['flights_per_min']:.1f} flights/min on "
              f"{os.cpu_count()} cores, {n_jobs} at a time (load average "
              f"{load0[0]:.1f} at the start, {load1[0]:.1f} at the end)\n")
    cpu = s.get("cpu") or {}
    if math.isfinite(_num(cpu.get("total_s"))):
        table += (f"CPU per flight: {cpu['total_s']:.2f} s (the mock {cpu['mock_s']:.2f} s, "
                  f"ibsmc-fly {cpu['client_s']:.2f} s, the campaign's own "
                  f"{cpu['campaign_s']:.2f} s)\n")
    if math.isfinite(_num(s.get("rtf"))):
        table += (f"vehicle time {s['sim_s']:.0f} s in {wall:.0f} s of wall: real-time factor "
                  f"{s['rtf']:.1f} ({s['rtf_per_core']:.1f} per core)\n")
    table += (f"pairs that started apart (a handshake past --start-at): "
              f"{s['pairs_started_apart']}; ")
    ps = s.get("pairs_streams") or {}
    table += (f"pairs whose random streams agree: {ps.get('equal', 0)} of "
              f"{ps.get('pairs', 0)} (differ {ps.get('differ', 0)}); flights that left the "
              f"lockstep: {s.get('left_lockstep', 0)}\n")
    (out / "table.md").write_text(table)
    (out / "campaign.json").write_text(json.dumps(s, indent=2, default=str))
    plot_cdf(rows, out / "cdf.png")


def draw_of_row(r: dict[str, Any]) -> Draw:
    """The draw a results.csv row was flown on."""
    def conv(name: str, kind: Any) -> Any:
        v = r[name]
        return _bool(v) if kind in (bool, "bool") else (int(v) if kind in (int, "int")
                                                         else float(v))

    return Draw(**{name: conv(name, f.type) for name, f in Draw.__dataclass_fields__.items()})


def read_csv(path: Path) -> list[dict[str, Any]]:
    with open(path, newline="") as f:
        return list(csv.DictReader(f))


def main(argv: Sequence[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="python -m bench.campaign", description=__doc__,
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--out", type=Path, default=Path("out/campaign"))
    p.add_argument("--draws", type=int, default=100,
                   help="random worlds, each flown by both controllers (default 100: 200 "
                        "flights)")
    p.add_argument("--draw-ids", metavar="I,J,...",
                   help="fly only these draws of the campaign seed (e.g. 31,83: the same "
                        "worlds as in the full campaign)")
    p.add_argument("--seed", type=int, default=2021, help="the campaign seed (draws)")
    p.add_argument("--jobs", type=int, default=2,
                   help="flights at a time (default 2: one per core of a 2-core machine)")
    p.add_argument("--mission", type=Path, default=STADIUM)
    p.add_argument("--keep", action="store_true",
                   help="keep every flight's files in OUT/flights (not with Dask)")
    p.add_argument("--dask", action="store_true",
                   help="run the flights as Dask tasks on a local cluster (--jobs workers)")
    p.add_argument("--scheduler", metavar="ADDRESS",
                   help="the Dask scheduler of a cluster (implies --dask), e.g. "
                        "tcp://10.0.0.5:8786")
    p.add_argument("--from-csv", type=Path, metavar="CSV",
                   help="fly nothing: the table and plot again from a results.csv (the "
                        "figures of its campaign.json kept: wall time, load)")
    args = p.parse_args(argv)
    if args.from_csv is not None:
        # rows of a campaign before the draw classes: classified now (from their draws)
        rows = [r if r.get("feas_class") else
                {**r, **classes.draw_feasibility(draw_of_row(r), args.mission)}
                for r in read_csv(args.from_csv)]
        meta_path = args.from_csv.parent / "campaign.json"
        meta = json.loads(meta_path.read_text()) if meta_path.exists() else {}
        s = summarize(rows, seed=int(meta.get("campaign_seed", args.seed)))
        for k in ("draws", "campaign_seed", "wall_s", "jobs", "loadavg_start",
                  "loadavg_end", "flights_per_min", "mission", "engine", "cpus", "command"):
            s[k] = meta.get(k, math.nan if k not in ("loadavg_start", "loadavg_end")
                            else [math.nan])
        s["flights"] = len(rows)
        s["cpu"] = meta.get("cpu") or {}
        if not meta.get("wall_s"):      # a campaign cut short: its rows say how long
            s["wall_s"] = max((_num(r.get("done_s")) for r in rows), default=math.nan)
            s["flights_per_min"] = round(len(rows) / s["wall_s"] * 60, 2)
            s["loadavg_end"] = [math.nan]
        s["campaign_seed"] = meta.get("campaign_seed", args.seed)
        s["draws"] = meta.get("draws", len({r["index"] for r in rows}))
        s["jobs"] = meta.get("jobs", args.jobs)
        args.out.mkdir(parents=True, exist_ok=True)
        write_report(rows, s, args.out)
        print((args.out / "table.md").read_text(), end="")
        return 0
    if args.draws < 1 or args.jobs < 1:
        p.error("--draws and --jobs must be >= 1")
    draw_ids: list[int] | None = None
    if args.draw_ids:
        try:
            draw_ids = [int(x) for x in args.draw_ids.split(",") if x.strip()]
        except ValueError:
            p.error(f"--draw-ids: not a comma-separated list of draw numbers: "
                    f"{args.draw_ids!r}")
        if not draw_ids or min(draw_ids) < 0:
            p.error("--draw-ids: draw numbers are >= 0")
    s = run_campaign(out=args.out, draws=args.draws, seed=args.seed, n_jobs=args.jobs,
                     draw_ids=draw_ids,
                     mission=args.mission.resolve(), dask=args.dask, scheduler=args.scheduler,
                     keep=args.keep,
                     log=lambda m: print(f"campaign: {m}", file=sys.stderr, flush=True))
    print((args.out / "table.md").read_text(), end="")
    print(f"outputs in {args.out}: results.csv, table.md, cdf.png, campaign.json "
          f"({s['wall_s']:.0f} s wall)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
