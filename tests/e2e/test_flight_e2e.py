"""The stadium mission end to end: ``ibsmc-fly`` against ``python -m sitl_mock`` (real
processes, real loopback UDP), sensor noise on, faster than real time.

The tracking error is desired minus the vehicle's own position estimate (as PX4's tests
measure it) during the tracking phase; the error against the mock's ground truth is
printed beside it. The P-PID baseline flies the same reference with the same noise and
seed, and both RMS errors and their ratio are printed.
"""

from __future__ import annotations

import math
from pathlib import Path
from typing import Any

import pytest
from flight_rig import finish, hover_mission, mock, start_fly

from ibsmc_offboard.flightlog import read_flight_log
from ibsmc_offboard.mission import load_mission
from ibsmc_offboard.params import CONFIG_DIR, load_airframe
from ibsmc_offboard.simflight import run_flight

pytestmark = pytest.mark.e2e

ROOT = Path(__file__).resolve().parents[2]
STADIUM = ROOT / "missions" / "stadium.yaml"
#: in lockstep (``run_flight``'s default) the mock runs as fast as both processes allow
#: and waits at each sample for ibsmc-fly's answer: what is flown does not depend on the host
SPEED = 0.0
DISTURB = ["--paper-disturbances"]
_results: dict[str, dict[str, Any]] = {}


START_AT = ["--start-at", "12"]     # same vehicle time: same noise and disturbances


def fly(name: str, instance: int, tmp: Path, *, controller: str = "ibsmc",
        mock_args: list[str] | None = None) -> dict[str, Any]:
    res = run_flight(STADIUM, tmp / name, instance=instance, speed=SPEED,
                     controller=controller, mock_args=mock_args or [], seed=7, quiet=True,
                     timeout_s=240.0, fly_args=START_AT)
    _results[name] = res
    t = res.get("summary", {}) or {}
    tr = res.get("truth", {})
    print(f"\n[{name}] exit {res['exit_code']}: {res.get('reason')}")
    if t:
        tk = t["tracking"]
        print(f"[{name}] tracking vs estimate: RMS n/e/d/3d {tk['rms_n_m']:.3f} "
              f"{tk['rms_e_m']:.3f} {tk['rms_d_m']:.3f} {tk['rms_3d_m']:.3f} m, max "
              f"{tk['max_n_m']:.3f} {tk['max_e_m']:.3f} {tk['max_d_m']:.3f} "
              f"{tk['max_3d_m']:.3f} m")
    if "tracking_vs_truth" in tr:
        tt, est = tr["tracking_vs_truth"], tr["estimate_minus_truth"]
        print(f"[{name}] tracking vs truth:    RMS n/e/d/3d {tt['rms_n_m']:.3f} "
              f"{tt['rms_e_m']:.3f} {tt['rms_d_m']:.3f} {tt['rms_3d_m']:.3f} m, max 3d "
              f"{tt['max_3d_m']:.3f} m; estimate - truth RMS 3d {est['rms_3d_m']:.3f} m")
    return res


def check_landed(res: dict[str, Any]) -> None:
    assert res["exit_code"] == 0, (res.get("reason"), Path(res["paths"]["fly_log"]).read_text()
                                   [-3000:])
    assert res["landed"] and res["disarmed"]
    # every waypoint of the mission in the result, each passed (an empty list is a
    # result that lost its waypoint book, not a mission flown)
    assert len(res["waypoints"]) == len(load_mission(STADIUM).waypoints), res["waypoints"]
    missed = [w for w in res["waypoints"] if not w["passed"]]
    assert not missed, missed
    assert res["all_waypoints_passed"]
    assert res["setpoints_refused"] == 0


def test_stadium_with_noise_tracks_within_the_limits(tmp_path: Path) -> None:
    res = fly("ibsmc", 0, tmp_path)
    check_landed(res)
    tk = res["summary"]["tracking"]
    assert tk["samples"] > 1000
    assert tk["rms_3d_m"] <= 0.15
    assert tk["max_3d_m"] <= 0.5
    # the log is the contract's and the truth says the same story: the vehicle ended
    # on the ground, disarmed
    log = read_flight_log(res["paths"]["log"])
    assert log.rows[-1]["phase"] == "landed"
    assert {r["phase"] for r in log.rows} >= {"preflight", "takeoff", "track", "land",
                                               "landed"}
    tr = res["truth"]
    assert math.isfinite(tr["tracking_vs_truth"]["rms_3d_m"])


def test_stadium_with_the_papers_disturbances(tmp_path: Path) -> None:
    res = fly("ibsmc_disturbed", 1, tmp_path, mock_args=DISTURB)
    check_landed(res)
    assert res["summary"]["tracking"]["rms_3d_m"] <= 0.3


def test_px4_baseline_flies_the_same_reference_and_lands(tmp_path: Path) -> None:
    res = fly("px4_disturbed", 2, tmp_path, controller="px4", mock_args=DISTURB)
    check_landed(res)
    ib = _results.get("ibsmc_disturbed")
    px = res["summary"]["tracking"]["rms_3d_m"]
    if ib is not None and ib.get("summary"):
        rms = ib["summary"]["tracking"]["rms_3d_m"]
        print(f"\n[compare] same reference, noise, seed and disturbances: IB-SMC RMS 3-D "
              f"{rms:.3f} m, PX4 P-PID {px:.3f} m, ratio P-PID / IB-SMC {px / rms:.2f}")
    else:
        print(f"\n[compare] PX4 P-PID RMS 3-D {px:.3f} m (IB-SMC run not in this session)")


def test_hover_thrust_estimate_corrects_a_wrong_mpc_thr_hover(tmp_path: Path) -> None:
    """The vehicle claims MPC_THR_HOVER 0.40; the airframe really hovers at 0.50."""
    true_hover = load_airframe(CONFIG_DIR / "airframe_x.yaml").hover_thrust_norm
    with mock(0, tmp_path, speed=SPEED, extra=["--param", "MPC_THR_HOVER=0.4"],
              lockstep=True) as sim:
        code, _, err = finish(start_fly(hover_mission(tmp_path, hold_s=20.0), sim.client_port,
                                        tmp_path))
    assert code == 0, err
    rows = [r for r in read_flight_log(tmp_path / "fly.csv").rows if r["phase"] == "hold"]
    assert rows[0]["hover_thrust_norm"] < 0.46
    assert abs(rows[-1]["hover_thrust_norm"] - true_hover) < 0.02
    print(f"\n[hover thrust] MPC_THR_HOVER 0.40 -> estimate {rows[-1]['hover_thrust_norm']:.3f}"
          f" (true {true_hover:.3f})")
