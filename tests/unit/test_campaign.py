"""The robustness campaign's draws, summary and table (``bench.campaign``), no flights: the
draws are fixed by the campaign seed and stay within their ranges; the summary counts what
the rows hold and the table says it. The statistics themselves (percentiles, pairing, the
bootstrap) are tests/unit/test_campaign_stats.py's."""

from __future__ import annotations

import dataclasses
import math
from typing import Any

import pytest

from bench import campaign as cp
from bench import campaign_stats as st


def test_draws_are_fixed_by_the_campaign_seed() -> None:
    a, b = cp.make_draws(7, 30), cp.make_draws(7, 30)
    assert a == b
    assert cp.make_draws(7, 10) == a[:10]          # draw i does not depend on how many
    assert cp.make_draws(8, 30) != a
    assert len({d.seed for d in a}) == 30           # every draw its own mock seed


def test_draws_stay_in_their_ranges_and_cover_them() -> None:
    ds = cp.make_draws(2021, 400)
    for d in ds:
        assert 0.0 <= d.wind_m_s <= 5.0 and 0.0 <= d.wind_from_deg < 360.0
        assert math.hypot(*d.wind_ned()[:2]) == pytest.approx(d.wind_m_s)
        assert d.wind_ned()[2] == 0.0
        assert 0.0 <= d.gust_sigma_m_s <= 1.0
        assert 0.8 <= d.mass_scale <= 1.2 and 0.8 <= d.hover_scale <= 1.2
        assert d.motor_index in (0, 1, 2, 3) and 0.7 <= d.motor_eff <= 1.0
    assert {d.motor_index for d in ds} == {0, 1, 2, 3}
    assert 150 < sum(d.gps_noise for d in ds) < 250
    assert 150 < sum(d.paper_disturbances for d in ds) < 250
    assert max(d.wind_m_s for d in ds) > 4.8 and min(d.wind_m_s for d in ds) < 0.2
    assert max(d.mass_scale for d in ds) > 1.18 and min(d.mass_scale for d in ds) < 0.82


def test_wind_blows_from_where_it_says() -> None:
    d = cp.make_draws(1, 1)[0]
    north = cp.Draw(**{**d.__dict__, "wind_m_s": 3.0, "wind_from_deg": 0.0})
    east = cp.Draw(**{**d.__dict__, "wind_m_s": 3.0, "wind_from_deg": 90.0})
    assert north.wind_ned() == pytest.approx((-3.0, 0.0, 0.0))     # toward the south
    assert east.wind_ned() == pytest.approx((0.0, -3.0, 0.0), abs=1e-12)


def test_a_draw_becomes_the_mocks_options() -> None:
    d = cp.Draw(index=0, seed=5, wind_m_s=2.0, wind_from_deg=180.0, gust_sigma_m_s=0.5,
                mass_scale=1.1, hover_scale=0.9, motor_index=2, motor_eff=0.75,
                gps_noise=False, paper_disturbances=True)
    args = d.mock_args()
    assert "--wind=2.0000,-0.0000,0.0000" in args
    assert args[args.index("--mass-scale") + 1] == "1.1000"
    hover = float(args[args.index("--param") + 1].split("=")[1])
    assert hover == pytest.approx(0.9 * cp.hover_nominal(), abs=1e-5)
    assert args[args.index("--fault") + 1] == "t=arm+0:motor=0.7500,index=2"
    assert args[args.index("--gps-noise") + 1] == "off" and "--paper-disturbances" in args
    from sitl_mock.cli import build_parser, config_from_args

    cfg = config_from_args(build_parser().parse_args(args))     # the mock accepts them
    assert cfg.mass_scale == pytest.approx(1.1) and cfg.wind_ned_m_s[0] == pytest.approx(2.0)


def test_summary_counts_failsafes_failures_and_the_table_says_them() -> None:
    rows = []
    for i in range(4):
        for c, rms in (("ibsmc", 0.1 * (i + 1)), ("px4", 0.2 * (i + 1))):
            rows.append({"index": i, "controller": c, "rms_3d_m": rms, "max_3d_m": 3 * rms,
                         "est_rms_3d_m": rms, "failsafe": c == "px4" and i == 0,
                         "failed": "True" if c == "px4" and i < 2 else "False",
                         "offboard_t_s": 22.0})
    s = st.summarize(rows)
    assert s["controllers"]["px4"]["failsafes"] == 1
    assert s["controllers"]["px4"]["failures"] == 2
    assert s["controllers"]["ibsmc"]["failures"] == 0
    assert s["controllers"]["ibsmc"]["rms_3d_m"]["worst"] == pytest.approx(0.4)
    assert s["controllers"]["px4"]["rms_3d_m"]["worst"] == math.inf     # failed ones rank last
    assert s["controllers"]["px4"]["rms_3d_m"]["median"] == math.inf
    assert s["ratio_rms_3d_m"]["geomean"] == pytest.approx(0.5)
    # the ratio over the two draws both flew through (a failed flight's figures are of
    # part of the path, or of one that ended on the ground)
    assert s["ratio_rms_3d_m"]["pairs"] == 2 and s["ratio_rms_3d_m"]["ibsmc_better"] == 2
    assert s["pairs_started_apart"] == 0
    table = cp.format_table(s)
    assert "| IB-SMC | 4 | 0.250 |" in table and "| P-PID (PX4) | 4 | failed |" in table
    assert "0.500 (bootstrap" in table


# ------------------------------------------------------------------ the draw classes


def _draw(**kw: object) -> cp.Draw:
    base: dict[str, Any] = dict(index=0, seed=1, wind_m_s=0.0, wind_from_deg=0.0,
                                gust_sigma_m_s=0.0, mass_scale=1.0, hover_scale=1.0,
                                motor_index=0, motor_eff=1.0, gps_noise=False,
                                paper_disturbances=False)
    base.update(kw)
    return cp.Draw(**base)


def test_a_draw_is_classed_from_its_airframe_payload_motor_and_wind() -> None:
    """Golden classes on the stadium: a sound vehicle is flyable; 120 % payload on a 55 %
    rotor cannot even hover (infeasible, at any speed); on a 68 % rotor the takeoff's
    peak asks 2 % more than the rotor gives, for a moment: centimetres of lag, so within
    reach but without headroom (marginal; such a draw flew the stadium with 0.04 m RMS);
    a 5 m/s wind with 1 m/s gusts on a light vehicle needs more tilt than the mission's
    25 deg (marginal, tilt)."""
    from bench import campaign_classes as cl

    ok = cl.draw_feasibility(_draw(), cp.STADIUM)
    assert ok["feas_class"] == "flyable" and ok["feas_util"] == pytest.approx(0.571, abs=0.01)
    bad = cl.draw_feasibility(_draw(mass_scale=1.2, motor_eff=0.55, motor_index=2),
                              cp.STADIUM)
    assert bad["feas_class"] == "infeasible" and bad["feas_time_scale"] == 0.0, bad
    peak = cl.draw_feasibility(_draw(mass_scale=1.2, motor_eff=0.68, motor_index=2),
                               cp.STADIUM)
    assert peak["feas_class"] == "marginal" and peak["feas_util"] > 1.0, peak
    assert 0.0 <= peak["feas_lag_m"] < 0.1 and peak["feas_segment"] == "takeoff to P1"
    assert 0.3 < peak["feas_time_scale"] < 1.0
    mid = cl.draw_feasibility(_draw(mass_scale=1.15, motor_eff=0.72, motor_index=1),
                              cp.STADIUM)
    assert mid["feas_class"] == "marginal" and mid["feas_lag_m"] == 0.0, mid
    windy = cl.draw_feasibility(_draw(wind_m_s=5.0, gust_sigma_m_s=1.0, mass_scale=0.8),
                                cp.STADIUM)
    assert windy["feas_class"] == "marginal" and windy["feas_binding"] == "tilt", windy


def test_a_d2_yaw_the_rotors_cannot_cancel_is_marginal() -> None:
    """Campaign draw 34 of seed 2021 (payload 0.89, rotor 0 at 79 %, a 4.5 m/s wind, the
    paper's disturbances): within the rotors with yaw let go (utilisation 0.84), but
    cancelling d2's yaw too asks 1.15 of rotor 0, so the vehicle spins up while d2 acts
    (both controllers reached 4-5 rad/s): marginal, binding "yaw". The same draw with
    the weak motor on rotor 2 holds the yaw: flyable."""
    from bench import campaign_classes as cl

    d34 = cp.make_draws(2021, 35)[34]
    assert d34.motor_index == 0 and d34.paper_disturbances
    got = cl.draw_feasibility(d34, cp.STADIUM)
    assert got["feas_class"] == "marginal" and got["feas_binding"] == "yaw", got
    assert got["feas_util"] < 0.9
    moved = cl.draw_feasibility(dataclasses.replace(d34, motor_index=2), cp.STADIUM)
    assert moved["feas_class"] == "flyable", moved


def test_failures_are_counted_by_the_draws_class_and_noise_class() -> None:
    rows = []
    for i in range(6):
        cls = ("flyable", "infeasible", "marginal")[i % 3]
        for c, rms, fail in (("ibsmc", 0.1, i == 1), ("px4", 0.2, i in (0, 1))):
            rows.append({"index": i, "controller": c, "rms_3d_m": rms, "max_3d_m": rms,
                         "est_rms_3d_m": rms / 2, "failsafe": False, "failed": str(fail),
                         "offboard_t_s": 22.0, "feas_class": cls, "gps_noise": i < 3,
                         "estimate_error_rms_m": 0.5 if i < 3 else 0.0})
    s = st.summarize(rows)
    ib, px = s["classes"]["ibsmc"], s["classes"]["px4"]
    assert ib["failures_by_class"] == {"flyable": 0, "marginal": 0, "infeasible": 1,
                                       "unknown": 0}
    assert ib["controller_failures"] == 0 and ib["successes"] == 5
    assert px["failures_by_class"]["flyable"] == 1 and px["controller_failures"] == 1
    assert px["flights_by_class"]["flyable"] == 2
    assert ib["rms_3d_m_median"] == pytest.approx(0.1)
    # the pairs both of whose flights went through (draws 0 and 1 failed one)
    assert s["noise"]["on"]["ratio_rms_3d_m"]["pairs"] == 1
    assert s["noise"]["off"]["ratio_est_rms_3d_m"]["geomean"] == pytest.approx(0.5)
    assert s["noise"]["on"]["estimate_error_median_m_ibsmc"] == pytest.approx(0.5)
    assert s["noise"]["on"]["pairs_same_estimate"] == 1
    table = cp.format_table(s)
    assert "| IB-SMC | 6 | 5 | 1 of 2 | 0 of 2 | 0 of 2 | 0 |" in table, table
    assert "| on | 6 |" in table


def test_the_median_and_its_bootstrap_interval() -> None:
    from bench import campaign_classes as cl

    med, lo, hi = cl.median_ci([1.0, 2.0, 3.0, 4.0, 100.0])
    assert med == 3.0 and lo <= med <= hi and hi <= 100.0
    assert cl.median_ci([1.0, math.inf, math.inf])[0] == math.inf
    assert all(math.isnan(x) for x in cl.median_ci([]))


def test_a_pairs_estimator_error_is_compared_over_the_vehicle_time_both_flew() -> None:
    """The two flights of a draw meet the same GPS noise at the same vehicle times, but
    one slowed down flies longer: over their own track phases their estimator errors
    differ (campaign draw 31: 13 %), over the 5 s bins both flew whole they agree. Bins
    one flight only began (fewer samples) are left out; a row without bins falls back to
    its own RMS."""
    from ibsmc_offboard.simflight import estimate_error_common

    # the same error (1 m^2 per sample) over 4 common bins; the longer flight goes on at
    # 4 m^2 for 3 more bins; the shorter one's last bin is cut short
    short = "4:250:250 5:250:250 6:250:250 7:250:250 8:40:40"
    long_ = "4:250:250 5:250:250 6:250:250 7:250:250 8:1000:250 9:1000:250 10:1000:250"
    a, b, n = estimate_error_common(long_, short)
    assert (a, b, n) == (pytest.approx(1.0), pytest.approx(1.0), 4)
    assert math.isnan(estimate_error_common("", short)[0])

    def row(i: int, c: str, bins: str, own: float) -> dict[str, object]:
        return {"index": i, "controller": c, "rms_3d_m": 0.1, "max_3d_m": 0.1,
                "est_rms_3d_m": 0.1, "failsafe": False, "failed": "False",
                "offboard_t_s": 22.0, "feas_class": "flyable", "gps_noise": True,
                "estimate_error_rms_m": own, "estimate_error_bins": bins}

    rows = [row(0, "ibsmc", long_, 1.6), row(0, "px4", short, 1.0),      # same over bins
            row(1, "ibsmc", "", 1.6), row(1, "px4", "", 1.0)]             # no bins: apart
    s = st.summarize(rows)
    assert s["noise"]["on"]["pairs_estimate"] == 2
    assert s["noise"]["on"]["pairs_same_estimate"] == 1


def _truth(heights: list[tuple[float, float]]) -> dict[str, list[float]]:
    """Truth columns of a vertical flight: (time, height) rows, the sink speed between
    rows (the mock's ground holds ``down_m`` at exactly 0)."""
    ts = [t for t, _ in heights]
    downs = [0.0 if h <= 0.0 else -h for _, h in heights]
    vds = [0.0] + [(downs[i] - downs[i - 1]) / (ts[i] - ts[i - 1]) for i in range(1, len(ts))]
    return {"time_s": ts, "down_m": downs, "vd_m_s": vds}


def test_a_fall_onto_the_ground_outside_the_landing_is_a_crash() -> None:
    """Campaign draw 92's P-PID flight: the vehicle fell from 4.6 m onto the mock's ground
    at 8.8 m/s in the takeoff, the ground levelled it, it flew on and landed: counted a
    success until the truth's ground contacts were judged. A hop of the spool-up (below
    0.5 m) and the landing's touchdown are no crash; a fall in the takeoff is, with the
    sink speed and the phase in the reason."""
    from ibsmc_offboard.simflight import contact_in_flight, ground_contacts

    heights = [(0.0, 0.0), (0.5, 0.2), (1.0, 0.0),              # a spool-up hop
               (2.0, 3.0), (3.0, 4.6), (3.5, 0.2), (3.52, 0.0),  # the fall: 10 m/s
               (5.0, 5.0), (9.0, 5.0), (10.0, 0.3), (10.5, 0.15),  # on, and the landing
               (11.0, 0.0)]
    phases = [(0.0, "preflight"), (0.4, "takeoff"), (6.0, "track"), (9.0, "land"),
              (11.2, "landed")]
    contacts = ground_contacts(_truth(heights), phases)
    assert [(c["t_s"], c["phase"], c["in_flight"]) for c in contacts] == [
        (3.52, "takeoff", True), (11.0, "land", False)]
    assert contacts[0]["sink_m_s"] == pytest.approx(8.8) and \
        contacts[1]["sink_m_s"] == pytest.approx(0.3)
    res = {"exit_code": 0, "landed": True, "disarmed": True, "true_height_max_m": 5.0,
           "reason": "landed and disarmed", "ground_contacts": contacts}
    assert contact_in_flight(res) is contacts[0]
    row = cp.outcome(res, max_height_m=10.0)
    assert row["failed"] and row["landed"], row
    assert row["reason"].startswith("hit the ground at 8.8 m/s in the takeoff (t=3.5 s)")
    assert row["ground_contact"] == "3.52:8.80:takeoff"
    # the same flight without the fall: a success, no contact in flight
    clean = [h for h in heights if not 3.0 < h[0] < 5.0]
    res["ground_contacts"] = ground_contacts(_truth(clean), phases)
    row = cp.outcome(res, max_height_m=10.0)
    assert not row["failed"] and row["ground_contact"] == "", row


def test_the_truth_is_judged_up_to_the_lockstep_goodbye() -> None:
    """After the client's goodbye the mock free-runs, and a vehicle left in PX4's Hold goes
    on in the truth for as long as the host keeps the mock running (campaign draw 39's
    P-PID: its fall onto the ground at 29.4 s was in one run's truth and not in the next):
    a judged figure covers the truth up to the closing line's ``until t=``."""
    from ibsmc_offboard.simflight import ground_contacts, judged_truth, lockstep_until

    clock = ("ibsmc-sim: stopped at t=30.46 s, lockstep free (engaged 1, ticks 1503, "
             "until t=30.03, released: the client said goodbye 1), faults 1")
    assert lockstep_until(clock) == pytest.approx(30.03)
    assert math.isnan(lockstep_until("ibsmc-sim: stopped at t=30.46 s, faults 0"))
    truth = _truth([(0.0, 0.0), (20.0, 5.0), (30.0, 5.0), (30.03, 4.9), (30.4, 0.1),
                    (30.45, 0.0)])
    phases = [(0.0, "preflight"), (1.0, "takeoff"), (29.0, "failsafe")]
    assert [c["t_s"] for c in ground_contacts(truth, phases)] == [30.45]
    cut = judged_truth(truth, lockstep_until(clock))
    assert cut["time_s"][-1] == 30.03 and ground_contacts(cut, phases) == []
    assert judged_truth(truth, math.nan) is truth
