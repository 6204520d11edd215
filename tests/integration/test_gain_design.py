"""The gain design (control/gain_design.py), the attitude-loop identification
(identify.py) and ``ibsmc-fly --gains auto`` flying the stadium against the mock."""

from __future__ import annotations

import json
import math
import re
from pathlib import Path

import numpy as np
import pytest

from ibsmc_offboard.autogains import softer
from ibsmc_offboard.control.gain_design import (
    InnerLoop,
    MarginRule,
    MeasuredLoop,
    design_gains,
    margins,
    pid_of,
)
from ibsmc_offboard.identify import excitation, fit_attitude_loop, loop_from_params
from ibsmc_offboard.params import CONFIG_DIR, load_gains

MOCK_LOOP = InnerLoop(attitude_p=6.5, rate_bw_rad_s=76.0, motor_tau_s=0.02)
FLIGHT = load_gains(CONFIG_DIR / "gains_flight.yaml").translational


def _axis(g, i):  # type: ignore[no-untyped-def]
    return g.A[i], g.J[i], g.Q[i], g.eps[i], g.delta


def test_margins_of_the_flight_set_are_the_ones_docs_state() -> None:
    # docs/flight_gains.md: xy GM 3.45, PM 32 deg, DM 153 ms, Ms 2.13, wc 3.7 rad/s;
    # z GM 6.0, PM 56 deg, DM 154 ms, Ms 1.34 (modelled delay 10 ms ZOH + 20 ms)
    xy = margins(*_axis(FLIGHT, 0), loop=MOCK_LOOP, motor_tau_s=0.02, tau_s=0.03)
    assert xy.gain_margin == pytest.approx(3.45, abs=0.1)
    assert xy.phase_margin_deg == pytest.approx(32.2, abs=1.0)
    assert xy.delay_margin_s == pytest.approx(0.153, abs=0.005)
    assert xy.peak_sensitivity == pytest.approx(2.13, abs=0.03)
    assert xy.crossover_rad_s == pytest.approx(3.7, abs=0.1)
    z = margins(*_axis(FLIGHT, 2), loop=None, motor_tau_s=0.02, tau_s=0.03)
    assert z.gain_margin == pytest.approx(6.0, abs=0.1)
    assert z.phase_margin_deg == pytest.approx(56.0, abs=1.0)
    assert z.delay_margin_s == pytest.approx(0.154, abs=0.005)


def test_table2_is_unstable_behind_px4() -> None:
    t2 = load_gains(CONFIG_DIR / "gains_paper.yaml").translational
    xy = margins(*_axis(t2, 0), loop=MOCK_LOOP, motor_tau_s=0.02, tau_s=0.03)
    z = margins(*_axis(t2, 2), loop=None, motor_tau_s=0.02, tau_s=0.03)
    assert xy.phase_margin_deg == pytest.approx(-75, abs=3)
    assert z.phase_margin_deg == pytest.approx(-41, abs=3)
    rule = MarginRule()
    assert not xy.meets(rule, rule.delay_margin_s(MeasuredLoop(0.02), 50.0))


def test_pid_of_is_the_law_inside_the_boundary_layer() -> None:
    # eq 52 with S2 = ev + (A+J) ep + A J chi; Q' = Q + eps/Delta
    assert pid_of(2.0, 0.5, 1.0, 0.5, 1.0) == pytest.approx((4.0, 1.0 + 1.5 * 2.5, 1.5))


def test_the_flight_set_is_the_rules_design_for_a_jittery_link() -> None:
    # docs/flight_gains.md: the shipped set is the one rule's design for the mock's loop
    # behind a link measured at a median of 20 ms and a 95th percentile of 110 ms
    d = design_gains(MOCK_LOOP, MeasuredLoop(0.02, 0.11), rate_hz=50.0)
    assert d.ok, d.why
    # stable at 1.5 x (110 + 10) ms = 180 ms: 150 ms beyond the modelled 30 ms
    assert d.need_s == pytest.approx(0.15)
    for ax in (d.xy, d.z):
        assert ax is not None
        assert ax.margins.meets(d.rule, d.need_s)
        assert ax.margins.delay_margin_s >= 0.15
    g = d.translational()
    assert d.xy is not None and d.z is not None
    assert g.A[0] == g.A[1] == d.xy.A and g.A[2] == d.z.A
    assert (g.A, g.J, g.Q, g.eps, g.delta) == (FLIGHT.A, FLIGHT.J, FLIGHT.Q, FLIGHT.eps,
                                               FLIGHT.delta)


def test_the_delay_margin_comes_from_the_measured_loop() -> None:
    rule = MarginRule()
    # measured exactly (no spread): stable at 1.5 x the modelled delay
    exact = MeasuredLoop.of([0.02] * 20)
    assert (exact.delay_s, exact.high_s, exact.jitter_s) == (0.02, 0.02, 0.0)
    assert rule.delay_margin_s(exact, 50.0) == pytest.approx(0.5 * 0.03)
    # a spread: the 95th percentile of the delays and the latency's p99 - median on top
    delays = [0.02] * 18 + [0.06, 0.10]
    lat = [0.001] * 98 + [0.011, 0.021]
    m = MeasuredLoop.of(delays, lat)
    assert m.delay_s == pytest.approx(0.02)
    assert m.high_s == pytest.approx(float(np.percentile(delays, 95)))
    assert m.jitter_s == pytest.approx(float(np.percentile(lat, 99)) - 0.001)
    assert m.samples == 20
    need = rule.delay_margin_s(m, 50.0)
    assert need == pytest.approx(1.5 * (m.high_s + m.jitter_s + 0.01) - 0.03)
    # the wider the link's spread, the larger the margin asked and the softer the gains
    a, b = design_gains(MOCK_LOOP, exact), design_gains(MOCK_LOOP, m)
    assert a.ok and b.ok and a.xy is not None and b.xy is not None
    assert a.z is not None and b.z is not None
    assert b.need_s > a.need_s
    assert b.xy.kp <= a.xy.kp and b.z.kp < a.z.kp
    assert b.z.margins.delay_margin_s >= b.need_s
    with pytest.raises(ValueError, match="no delays"):
        MeasuredLoop.of([])
    with pytest.raises(ValueError, match="below the median"):
        MeasuredLoop(0.05, 0.01)


def test_no_second_rule_in_the_code() -> None:
    # the old rule kept a flat 150 ms delay-margin floor, and the bench a rule without
    # it: neither constant nor a rule of the bench's own is left anywhere
    import bench.bench_rotorpy as rp

    root = Path(__file__).resolve().parents[2]
    for sub in ("ibsmc_offboard", "bench"):
        for path in (root / sub).rglob("*.py"):
            text = path.read_text()
            assert "delay_margin_min" not in text, path
            # a rule of its own: MarginRule with other margins than the one rule's
            assert not re.search(r"MarginRule\(\s*\w", text), path
    assert not hasattr(rp, "RULE")


def test_longer_delay_softer_gains_and_then_a_refusal() -> None:
    kps = []
    for delay in (0.02, 0.15, 0.3):
        d = design_gains(MOCK_LOOP, delay)
        assert d.ok, (delay, d.why)
        assert d.xy is not None
        kps.append(d.xy.kp)
    assert kps[0] > kps[1] > kps[2]
    d = design_gains(MOCK_LOOP, 0.8)
    assert not d.ok
    assert "horizontal" in d.why and "misses" in d.why
    with pytest.raises(ValueError, match="no design"):
        d.translational()


def test_faster_inner_loop_stiffer_horizontal_gains() -> None:
    slow = design_gains(InnerLoop(rate_bw_rad_s=20.0), 0.02)
    fast = design_gains(InnerLoop(attitude_p=15.0, rate_bw_rad_s=150.0), 0.02)
    assert slow.xy is not None and fast.xy is not None
    assert fast.xy.kp > 1.5 * slow.xy.kp
    # the vertical axis does not depend on the attitude loop
    assert slow.z == fast.z


def test_bad_inputs_are_refused() -> None:
    with pytest.raises(ValueError):
        InnerLoop(rate_bw_rad_s=0.0)
    with pytest.raises(ValueError):
        design_gains(MOCK_LOOP, -0.1)
    with pytest.raises(ValueError):
        design_gains(MOCK_LOOP, math.nan)


def test_softer_takes_the_smaller_position_gain_per_axis() -> None:
    stiff = design_gains(InnerLoop(attitude_p=15.0, rate_bw_rad_s=150.0), 0.0).translational()
    mixed = softer(stiff, FLIGHT)
    for i in range(3):
        k = pid_of(*_axis(mixed, i))[1]
        assert k == pytest.approx(min(pid_of(*_axis(stiff, i))[1], pid_of(*_axis(FLIGHT, i))[1]))


def _simulate_mock_inner_loop(seed: int) -> tuple[list[float], list[tuple[float, float]],
                                                  list[float], list[tuple[float, float]]]:
    """The mock's own PX4-like attitude and rate loops (sitl_mock.control) on airframe_x,
    flying the identification's doublets; target and attitude sampled at 50 Hz."""
    from ibsmc_offboard.frames import euler_to_quat, quat_to_euler
    from ibsmc_offboard.model import hover_state, rk4_step
    from ibsmc_offboard.params import load_airframe
    from sitl_mock.airframe import load_airframe as load_mock_airframe
    from sitl_mock.control import Allocator, AttitudeControl, RateControl

    # the mock's controllers on the mock's reading of the airframe; the plant integrated
    # here is the client's model (ibsmc_offboard.model), on the client's reading
    af = load_airframe(CONFIG_DIR / "airframe_x.yaml")
    alloc = Allocator(load_mock_airframe(CONFIG_DIR / "airframe_x.yaml"))
    att, rc = AttitudeControl(), RateControl()
    hover = af.weight_n / alloc.max_thrust_n
    st = hover_state(af, frame="ned")
    dt = 1 / 500
    rate_sp = (0.0, 0.0, 0.0)
    rng = np.random.default_rng(seed)
    tt: list[float] = []
    tg: list[tuple[float, float]] = []
    ya: list[tuple[float, float]] = []
    for k in range(1300):
        t = k * dt
        r, p = excitation(t - 0.3, math.radians(3), 0.4)
        q = st.q.tolist()
        if k % 2 == 0:
            rate_sp = att.update((q[0], q[1], q[2], q[3]), euler_to_quat(r, p, 0.0))
        w = st.w.tolist()
        u = alloc.allocate(rc.update((w[0], w[1], w[2]), rate_sp, dt, landed=False), hover)
        rc.sat_pos, rc.sat_neg = alloc.saturation_flags()
        st = rk4_step(st, alloc.rotor_speeds(u), dt, af, "ned")
        if k % 10 == 0:
            e = quat_to_euler(st.q.tolist())
            tt.append(t)
            tg.append((r, p))
            ya.append((e[0] + rng.normal(0, 0.002), e[1] + rng.normal(0, 0.002)))
    return tt, tg, tt, ya


def test_identification_of_the_mocks_attitude_loop() -> None:
    tt, tg, ta, ya = _simulate_mock_inner_loop(1)
    fit = fit_attitude_loop(tt, tg, ta, ya, attitude_p=6.5, motor_tau_s=0.02)
    assert fit.trusted
    assert fit.r2 > 0.9
    # the rate loop of the mock's PX4 gains on airframe_x: a step fit gives 76 rad/s,
    # this doublet fit 50-60; far from the slow prior (20) and the grid's ends
    assert 40.0 < fit.loop.rate_bw_rad_s < 100.0
    assert fit.loop.attitude_delay_s <= 0.01


def test_identification_recovers_a_known_loop() -> None:
    true = InnerLoop(attitude_p=5.0, rate_bw_rad_s=25.0, motor_tau_s=0.03,
                     attitude_delay_s=0.02)
    dt = 0.001
    t = np.arange(0.0, 2.6, dt)
    r = np.array([excitation(x - 0.2, 0.05, 0.5) for x in t])
    # the model's own dynamics, finely integrated: rate first order, motor lag, delay
    ang = np.zeros(2)
    rate = np.zeros(2)
    out = np.zeros(2)
    y = []
    lag = int(true.attitude_delay_s / dt)
    for k in range(t.size):
        u = r[max(0, k - lag)]
        rate += dt * true.rate_bw_rad_s * (true.attitude_p * (u - ang) - rate)
        ang += dt * rate
        out += dt / true.motor_tau_s * (ang - out)
        y.append(out.copy())
    idx = np.arange(0, t.size, 20)
    fit = fit_attitude_loop(t[idx], r[idx], t[idx], np.array(y)[idx], attitude_p=5.0,
                            motor_tau_s=0.03)
    assert fit.r2 > 0.98
    assert fit.loop.rate_bw_rad_s == pytest.approx(25.0, rel=0.2)
    assert fit.loop.attitude_delay_s == pytest.approx(0.02, abs=0.011)


def test_identification_refuses_a_record_too_short() -> None:
    with pytest.raises(ValueError, match="too few"):
        fit_attitude_loop([0.0, 0.1], [(0, 0), (0, 0)], [0.0, 0.1], [(0, 0), (0, 0)],
                          attitude_p=6.5, motor_tau_s=0.02)


def test_loop_from_params_takes_the_slower_axis() -> None:
    loop = loop_from_params({"MC_ROLL_P": 7.0, "MC_PITCH_P": 5.5}, 0.02)
    assert loop.attitude_p == 5.5
    assert loop.motor_tau_s == 0.02


@pytest.mark.e2e
def test_gains_auto_flies_the_stadium_against_the_mock(tmp_path: Path) -> None:
    from ibsmc_offboard.simflight import run_flight

    res = run_flight(Path(__file__).resolve().parents[2] / "missions" / "stadium.yaml",
                     tmp_path, instance=46, speed=5.0, fly_args=["--gains", "auto"],
                     seed=7, quiet=True, timeout_s=240.0)
    fly_log = Path(res["paths"]["fly_log"]).read_text()
    assert res["exit_code"] == 0, (res.get("reason"), fly_log[-3000:])
    tk = res["summary"]["tracking"]
    print(f"\n[gains auto] tracking RMS 3-D {tk['rms_3d_m']:.3f} m, max {tk['max_3d_m']:.3f} m")
    assert tk["rms_3d_m"] <= 0.15
    assert tk["max_3d_m"] <= 0.5
    # the identified loop, the designed gains and their margins are printed and logged
    assert "attitude loop identified" in fly_log
    assert "gains auto (designed): xy A" in fly_log and "PM" in fly_log
    assert "flying the designed gains" in fly_log
    gd = res["gain_design"]
    design = gd["design"]
    assert design["ok"] and gd["fit"]["r2"] >= 0.6
    assert 30.0 < design["loop"]["rate_bw_rad_s"] < 150.0
    for axis in ("xy", "z"):
        a = design[axis]
        assert a["phase_margin_deg"] >= 30 and a["gain_margin"] >= 2
        assert a["delay_margin_s"] >= design["delay_margin_needed_s"]
        assert a["peak_sensitivity"] <= 2.5
    side = json.loads((tmp_path / "flight.gains.json").read_text())
    assert side["design"]["xy"]["A"] == design["xy"]["A"]


def test_cli_refuses_gains_auto_with_px4(capsys: pytest.CaptureFixture[str]) -> None:
    from ibsmc_offboard.cli.fly import main

    assert main(["missions/hover.yaml", "--gains", "auto", "--controller", "px4"]) == 2
    assert "--gains auto" in capsys.readouterr().err


def test_autogains_prior_refuses_a_delay_no_gains_can_fly() -> None:
    from ibsmc_offboard.autogains import AutoGains
    from ibsmc_offboard.errors import FlightAborted

    said: list[str] = []
    auto = AutoGains(0.02, 50.0, report=said.append)
    auto.take_params({})                        # PX4's defaults
    assert auto.params["MC_ROLL_P"] == 6.5
    with pytest.raises(FlightAborted, match="no gains keep the margins.*misses"):
        auto.prior([0.8] * 5, FLIGHT)
    assert any("gains auto (take-off)" in s for s in said)
    # a short delay: the take-off flies, per axis, the softer of the design and the file
    flown = auto.prior([0.01] * 5, FLIGHT)
    for i in range(3):
        assert pid_of(*_axis(flown, i))[1] <= pid_of(*_axis(FLIGHT, i))[1] + 1e-9


@pytest.mark.e2e
def test_gains_auto_refuses_a_link_too_slow_before_offboard(tmp_path: Path) -> None:
    from _relrig import fly_hover, rel_mock
    from flight_rig import finish

    with rel_mock(tmp_path, 38, 6.0, "--link-offboard", "latency=400ms") as mock:
        rc, out, err = finish(fly_hover(tmp_path, mock.client_port, "--gains", "auto",
                                        hold_s=2.0), 90)
        st = mock.ctl.status()
    assert rc == 5, err[-2000:]
    last = err.strip().splitlines()[-1]
    assert "gains auto: no gains keep the margins" in last and "delay margin" in last
    assert "Traceback" not in err
    assert not st["armed"] and "OFFBOARD" not in [e["mode"] for e in st["nav_events"]]


def test_the_schedule_follows_the_delay_smoothly_and_stops_past_its_end() -> None:
    from ibsmc_offboard.autogains import design_schedule
    from ibsmc_offboard.control.gain_schedule import BLEND_S, RELAX_S

    measured = MeasuredLoop(0.01)
    sched = design_schedule(MOCK_LOOP, measured, 50.0)
    # the first rung is the design for the loop as measured; the rest for slower links
    assert sched.rungs[0].gains == design_gains(MOCK_LOOP, measured).translational()
    worst = [r.worst_s for r in sched.rungs]
    assert worst == sorted(worst) and worst[0] == 0.01 and worst[-1] > 0.2
    assert sched.rungs[-1].design.need_s > sched.rungs[0].design.need_s

    def delay(t: float) -> float:        # 10 ms, up to 120 ms at 5-7 s, back at 15 s
        return 0.12 if 7.0 <= t < 15.0 else 0.01 + 0.11 * max(0.0, t - 5.0) / 2.0 \
            if 5.0 <= t < 7.0 else 0.01

    dt, flown, rung_at = 0.02, [], {}
    for k in range(int(30.0 / dt)):
        t = k * dt
        if k % 5 == 0:                                  # every 0.1 s, as TIMESYNC
            assert not sched.observe(t, delay(t), t).stop
        flown.append(sched.advance(dt))
        rung_at[round(t, 2)] = sched.index
    assert rung_at[4.9] == 0
    r = rung_at[14.0]
    assert sched.rungs[r].upper_s >= 0.12 > sched.rungs[r - 1].upper_s
    # a rung flies up to halfway to the next one's design point
    assert sched.rungs[0].upper_s == pytest.approx(0.5 * (worst[0] + worst[1]))
    assert rung_at[5.1] == 0                            # 15.5 ms: within rung 0's range
    assert rung_at[15.0 + RELAX_S + 2.5] == 0           # back once the delay fell
    kinds = [e["why"] for e in sched.events]
    assert "softer" in kinds and kinds[-1] == "stiffer"
    # no jump: between two updates no gain moves by more than a blend step allows
    every = [r.gains for r in sched.rungs]
    span = {n: max(max(getattr(g, n)[i] for g in every) - min(getattr(g, n)[i] for g in every)
                   for i in range(3)) for n in ("A", "J", "Q")}
    for a, b in zip(flown, flown[1:], strict=False):
        for n in ("A", "J", "Q"):
            for i in range(3):
                assert abs(getattr(b, n)[i] - getattr(a, n)[i]) \
                    <= span[n] * dt / BLEND_S + 1e-9, (n, i)
    # beyond the softest rung: the softest flies, and after the grace the flight stops
    stops = [sched.observe(30.0 + 0.1 * i, 0.6, 100.0 + 0.1 * i, grace_s=0.3,
                           grace_wall_s=0.5).stop for i in range(10)]
    assert sched.index == len(sched.rungs) - 1
    assert not stops[0] and not stops[4] and stops[-1]
    assert "no gains keep the margins" in stops[-1]


def _printed_gains(out: str, axis: str) -> tuple[float, float, float]:
    m = re.search(rf"^  {axis:2s} A (\S+) J (\S+) Q (\S+): crossover", out, re.M)
    assert m is not None, out
    return float(m.group(1)), float(m.group(2)), float(m.group(3))


@pytest.mark.e2e
def test_show_design_prints_the_librarys_design_and_arms_nothing(tmp_path: Path) -> None:
    # the CLI, the library and the bench design the same gains for the same measured loop
    from _relrig import fly_hover, rel_mock
    from flight_rig import finish, summary

    import bench.bench_rotorpy as rp
    from ibsmc_offboard.autogains import design_schedule
    from ibsmc_offboard.flightlog import read_flight_log

    with rel_mock(tmp_path, 39, 5.0) as mock:
        rc, out, err = finish(fly_hover(tmp_path, mock.client_port, "--gains", "auto",
                                        "--show-design", hold_s=2.0), 90)
        st = mock.ctl.status()
    assert rc == 0, err[-3000:]
    assert "Traceback" not in err
    assert not st["armed"] and "OFFBOARD" not in [e["mode"] for e in st["nav_events"]]
    gd = summary(tmp_path)["gain_design"]
    d = gd["takeoff"]
    m = MeasuredLoop(**d["measured"])
    assert m.samples >= 3 and m == MeasuredLoop(**gd["measured"])
    loop = InnerLoop(**d["loop"])
    lib = design_gains(loop, m, rate_hz=d["rate_hz"])
    assert lib.ok, lib.why
    bench = rp.design_for(loop, m).first
    assert bench.translational() == lib.translational()
    assert design_schedule(loop, m, d["rate_hz"]).first.translational() \
        == lib.translational()
    for name, ax in (("xy", lib.xy), ("z", lib.z)):
        assert ax is not None
        assert _printed_gains(out, name) == (ax.A, ax.J, ax.Q)
        assert d[name]["A"] == ax.A and d[name]["Q"] == ax.Q
        assert d[name]["delay_margin_s"] >= d["delay_margin_needed_s"]
    assert "gains auto (before flight): loop delay" in out and "schedule:" in out
    assert "designed, nothing armed (exit 0)" in out
    # the flight log's header carries the design
    header = read_flight_log(tmp_path / "fly.csv").metadata["gain_design"]
    assert lib.xy is not None and header["takeoff"]["xy"]["A"] == lib.xy.A
    assert header["measured"] == gd["measured"]


def test_show_design_needs_gains_auto(capsys: pytest.CaptureFixture[str]) -> None:
    from ibsmc_offboard.cli.fly import main

    assert main(["missions/hover.yaml", "--show-design"]) == 2
    err = capsys.readouterr().err
    assert "--show-design" in err and "--gains auto" in err and "Traceback" not in err
    assert main(["missions/hover.yaml", "--gains", "auto", "--show-design", "--fleet",
                 "2"]) == 2
    err = capsys.readouterr().err
    assert "--show-design designs for one vehicle" in err and "Traceback" not in err


@pytest.mark.e2e
def test_gains_auto_follows_a_link_that_slows_in_flight(tmp_path: Path) -> None:
    # the offboard link's delay grows by 2 x 60 ms once the designed gains fly: the
    # schedule moves to softer gains (blended, logged), the flight lands
    from _relrig import fly_hover, rel_mock
    from flight_rig import finish, summary

    with rel_mock(tmp_path, 37, 5.0, "--fault",
                  "t=arm+24:link,latency=60ms,link=offboard") as mock:
        rc, out, err = finish(fly_hover(tmp_path, mock.client_port, "--gains", "auto",
                                        hold_s=26.0), 150)
    assert rc == 0, err[-3000:]
    assert "flying the designed gains" in err
    gd = summary(tmp_path)["gain_design"]
    sw = gd["switches"]
    assert gd["design"]["ok"]
    assert sw and sw[-1]["why"] == "softer" and sw[-1]["delay_s"] >= 0.1, sw
    assert "softer gains, rung" in err and "blended over" in err
    side = json.loads((tmp_path / "fly.gains.json").read_text())
    assert side["switches"] == sw
