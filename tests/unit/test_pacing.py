"""The reference's time-scaling (ibsmc_offboard/trajectory/pacing.py) and the tracker's use
of it: a vehicle that falls behind slows the path down, and stays on it."""

from __future__ import annotations

import math
from collections.abc import Callable

import numpy as np
import pytest
from test_tracker import DT, Line, Recording, fly_to, make, sample

from ibsmc_offboard.flight.controllers import IbsmcControl, Px4PassThrough
from ibsmc_offboard.flight.tracker import Phase, Sample, Tracker
from ibsmc_offboard.flightcontrol import (
    AttitudeSetpoint,
    Envelope,
    IbsmcOffboardController,
    Vec3,
)
from ibsmc_offboard.params import CONFIG_DIR, load_airframe, load_gains
from ibsmc_offboard.trajectory.pacing import ReferencePacer, scaled_sample
from ibsmc_offboard.vehicle import MAV_LANDED_STATE_IN_AIR


def test_the_path_time_runs_at_sigma_and_sigma_follows_the_error() -> None:
    p = ReferencePacer(duty_limit=2.0)          # (never degraded: the next test's rule)
    p.start(10.0)
    assert p.at(11.0) == pytest.approx(1.0)
    # 2 m behind: sigma falls (at most down_per_s per s) to error_slow_m / error = 0.5
    for _ in range(100):
        p.feed(0.02, saturated=False, error_m=2.0)
    assert p.sigma == pytest.approx(0.5)
    assert p.at(12.0) == pytest.approx(1.5)          # 1 s at 0.5
    # saturated: down to sigma_min; then back up at up_per_s
    for _ in range(100):
        p.feed(0.02, saturated=True, error_m=0.0)
    assert p.sigma == pytest.approx(p.sigma_min)
    p.feed(1.0, saturated=False, error_m=0.0)
    assert p.sigma == pytest.approx(p.sigma_min + p.up_per_s)
    assert p.slowest == pytest.approx(p.sigma_min) and p.slowed_s == pytest.approx(1.0)
    assert p.at(11.5) == p.tau                       # time never runs back
    with pytest.raises(ValueError):
        ReferencePacer(sigma_min=0.0)


def test_a_slowed_sample_is_the_same_point_slower() -> None:
    s = Line().sample(4.0)
    h = scaled_sample(s, 0.5)
    assert np.allclose(h.p, s.p) and np.allclose(h.v, 0.5 * np.asarray(s.v))
    assert np.allclose(h.a, 0.25 * np.asarray(s.a)) and scaled_sample(s, 1.0) is s


def _ibsmc() -> IbsmcControl:
    af = load_airframe(CONFIG_DIR / "airframe_x.yaml")
    gains = load_gains(CONFIG_DIR / "gains_flight.yaml").translational
    return IbsmcControl(IbsmcOffboardController(gains, af, Envelope(), 0.5))


def _fly_ibsmc_path(until_s: float, vehicle_at: Callable[[float, Vec3], Sample]
                    ) -> tuple[Tracker, list]:
    """The IB-SMC tracker from its takeoff on the path to until_s, every DT, the vehicle
    as vehicle_at(t, the reference's position) says; the tracker and its steps."""
    tr, _ = make(controller=_ibsmc(), max_error_m=50.0)
    tr.step(sample(0.0))
    tr.start_stream(0.0)
    tr.take_off(0.0)
    t, steps = 0.0, []
    while t < until_s:
        t = round(t + DT, 6)
        assert tr.trajectory is not None
        ref = tr.trajectory.sample(t - tr.t0)
        at = vehicle_at(t, (float(ref.p[0]), float(ref.p[1]), float(ref.p[2])))
        steps.append(tr.step(at, engaged=True))
    return tr, steps


def test_a_vehicle_left_behind_slows_the_ibsmc_path_not_px4s() -> None:
    """The vehicle stays on the ground while the reference climbs at 1 m/s: with the
    IB-SMC the path slows down (the reference waits near the vehicle: after 3 s it is
    about 1 m up, not 2 m and beyond), with PX4's pass-through it runs on in time."""
    tr, _ = make(controller=_ibsmc(), max_error_m=50.0)
    tr.step(sample(0.0))
    tr.start_stream(0.0)
    tr.take_off(0.0)
    _, steps = fly_to(tr, 3.0, 0.0, ref_follow=False, landed=MAV_LANDED_STATE_IN_AIR)
    assert tr.phase == Phase.TRAJECTORY and tr.pacer is not None
    up = -steps[-1].desired[2]
    assert 0.8 < up < 1.5, up
    assert tr.pacer.sigma < 0.8 and any("path slowed" in n for s in steps for n in s.notes)
    px, _ = make(controller=Recording(Px4PassThrough(0.5, 10.0)), max_error_m=50.0)
    px.step(sample(0.0))
    px.start_stream(0.0)
    px.take_off(0.0)
    _, steps = fly_to(px, 3.0, 0.0, ref_follow=False)
    assert px.pacer is None and -steps[-1].desired[2] == pytest.approx(2.0, abs=DT)


def test_a_vehicle_on_the_path_flies_it_at_full_speed() -> None:
    """Following the reference exactly, the IB-SMC's path is never slowed: the same
    reference times as without the pacer (the tracking figures do not change)."""
    tr, _ = make(controller=_ibsmc(), max_error_m=50.0)
    tr.step(sample(0.0))
    tr.start_stream(0.0)
    tr.take_off(0.0)
    t, steps = fly_to(tr, 9.0, 0.0)
    assert tr.pacer is not None and tr.pacer.slowest == 1.0
    assert tr.pacer.at(t) == pytest.approx(t - tr.t0)
    assert not any("path slowed" in n for s in steps for n in s.notes)
    assert math.isfinite(steps[-1].desired[0])


def test_sustained_saturation_slows_the_path_for_good() -> None:
    """Saturated 2 s out of 2: the saturated share of the last 5 s passes 30 %, the path
    is flown at half speed from then on (a weak motor or a payload), and said once; a
    short saturation (0.5 s) does not."""
    short = ReferencePacer()
    short.start(0.0)
    for _ in range(25):
        short.feed(0.02, saturated=True, error_m=0.0)
    for _ in range(500):
        short.feed(0.02, saturated=False, error_m=0.0)
    assert not short.degraded and short.sigma == pytest.approx(1.0)
    p = ReferencePacer()
    p.start(0.0)
    for _ in range(100):
        p.feed(0.02, saturated=True, error_m=0.0)
    assert "thrust-limited" in p.degraded and p.cap == 0.5
    for _ in range(1000):
        p.feed(0.02, saturated=False, error_m=0.0)
    assert p.sigma == pytest.approx(0.5)


def test_near_the_ground_the_landing_tilt_limit_does_not_slow_the_path() -> None:
    """may_slow False (the tracker: below 1 m under MPC_TILTMAX_LND, the thrust not
    limited): neither the saturation nor the error slows the path, but a thrust-limited
    one still counts toward lost effectiveness. A takeoff in a 4.9 m/s wind (campaign
    seed 2021, draw 2) slowed there stayed low, drifted and met the 5 m Hold."""
    p = ReferencePacer()
    p.start(0.0)
    for _ in range(50):                                  # 1 s saturated, 3 m behind
        p.feed(0.02, saturated=True, error_m=3.0, may_slow=False)
    assert p.sigma == 1.0 and p.duty > 0.15
    for _ in range(150):                                 # 3 s more: degraded, capped
        p.feed(0.02, saturated=True, error_m=3.0, may_slow=False)
    assert p.degraded and p.sigma == pytest.approx(p.degraded_sigma)
    q = ReferencePacer()
    q.start(0.0)
    for _ in range(50):
        q.feed(0.02, saturated=True, error_m=3.0)        # in the air: slowed at once
    assert q.sigma < 0.3 + 1e-9


def test_only_the_thrust_limit_counts_as_lost_effectiveness() -> None:
    """A command at its tilt limit (``thrust_limited`` False) slows the path while it
    lasts but never degrades it for good: 4 s at the tilt limit, then the path is back to
    full speed. The same 4 s at the thrust limit fly the rest at half speed. (Session 8:
    22 of 92 campaign pairs' IB-SMC flew the stadium at half speed after a takeoff held
    at MPC_TILTMAX_LND in the wind, its motors whole.)"""
    tilt = ReferencePacer()
    tilt.start(0.0)
    for _ in range(200):
        tilt.feed(0.02, saturated=True, error_m=0.0, thrust_limited=False)
    assert tilt.sigma == pytest.approx(tilt.sigma_min) and tilt.duty == 0.0
    for _ in range(500):
        tilt.feed(0.02, saturated=False, error_m=0.0, thrust_limited=False)
    assert not tilt.degraded and tilt.cap == 1.0 and tilt.sigma == pytest.approx(1.0)
    thrust = ReferencePacer()
    thrust.start(0.0)
    for _ in range(200):
        thrust.feed(0.02, saturated=True, error_m=0.0, thrust_limited=True)
    for _ in range(500):
        thrust.feed(0.02, saturated=False, error_m=0.0, thrust_limited=False)
    assert thrust.degraded.startswith("thrust-limited")
    assert thrust.sigma == pytest.approx(thrust.degraded_sigma)


def test_behind_even_the_slowed_path_lands_where_it_is() -> None:
    """The vehicle cannot climb at all (it stays on the ground, though airborne by the
    land detector): the IB-SMC's command saturates, the path slows for good ("lost
    effectiveness"), and still the vehicle falls behind; more than 3 m behind for 2 s
    the flight decides a controlled landing where it is (not the 5 m Hold), once, with
    the reason. Short of the dwell, no landing; PX4's pass-through (no pacer) never."""
    from ibsmc_offboard.effectiveness import EffectivenessWatch
    from ibsmc_offboard.failsafe import Action

    tr, _ = make(controller=_ibsmc(), max_error_m=50.0)
    tr.step(sample(0.0))
    tr.start_stream(0.0)
    tr.take_off(0.0)
    _, steps = fly_to(tr, 30.0, 0.0, ref_follow=False, landed=MAV_LANDED_STATE_IN_AIR)
    assert tr.pacer is not None and tr.pacer.degraded
    lands = [(i, d) for i, s in enumerate(steps) for d in s.decisions]
    assert len(lands) == 1, lands
    i, d = lands[0]
    assert d.action == Action.CONTROLLED_LAND and d.cause == "effectiveness"
    assert "lost effectiveness" in d.reason and "landing where it is" in d.reason
    behind = [math.dist(s.desired, (0.0, 0.0, 0.0)) for s in steps[:i + 1]]
    assert behind[i] > 3.0 and max(behind) < 5.0
    assert tr.streaming           # the runtime descends in place (as for Ctrl-C), streaming
    w = EffectivenessWatch()
    assert w.check(0.0, 4.0, "slow") is None and w.check(1.9, 4.0, "slow") is None
    assert w.check(2.0, 2.9, "slow") is None                # back under 3 m: restarts
    assert w.check(2.1, 4.0, "") is None                    # not degraded: never
    px, _ = make(controller=Recording(Px4PassThrough(0.5, 10.0)), max_error_m=50.0)
    px.step(sample(0.0))
    px.start_stream(0.0)
    px.take_off(0.0)
    _, steps = fly_to(px, 30.0, 0.0, ref_follow=False)
    assert not any(s.decisions for s in steps)


def test_a_vehicle_closing_in_on_the_path_does_not_land() -> None:
    """3 m behind for the dwell lands only a vehicle that is not coming back: one whose
    error falls at 0.25 m/s or more (over the last 0.5 s) waits (campaign draw 53: pushed
    off by the wind in a takeoff held to MPC_TILTMAX_LND, and returning at 1.7 m/s)."""
    from ibsmc_offboard.effectiveness import LAND_DWELL_S, EffectivenessWatch

    w = EffectivenessWatch()
    t, e = 0.0, 4.5
    while t < LAND_DWELL_S + 1.0:                  # closing at 0.5 m/s: never
        assert w.check(t, e, "slow") is None, t
        t, e = t + 0.02, e - 0.5 * 0.02
    assert not w.fired and w.closing() == pytest.approx(0.5)
    why = None
    while why is None and t < 10.0:                # stalled at 3 m + : lands
        why = w.check(t, e, "slow")
        t += 0.02
    assert why is not None and "landing where it is" in why and w.fired
    assert t < LAND_DWELL_S + 1.0 + 0.6             # within the closing window


def test_the_hover_thrust_estimate_slows_a_path_the_rotors_no_longer_fit() -> None:
    """Headroom MPC_THR_MAX (1 - 10 %) / estimate against (g + a_peak) / g: a light
    vehicle flies at full speed; a hover estimate of 0.8 leaves 1.125x hover, and the
    path's 1.5 m/s^2 (1.153x) is flown at the time scale whose sigma^2 a fits; once; not
    before the estimator has measured anything."""
    from ibsmc_offboard.effectiveness import HoverThrustWatch

    w = HoverThrustWatch(0.5, 1.0, 1.5)
    assert w.check(0.6, 10) is None and not w.fired
    assert w.check(0.8, 0) is None                     # nothing measured yet
    fit = w.check(0.8, 10)
    assert fit is not None and w.fired
    sigma, why = fit
    assert sigma == pytest.approx(math.sqrt((0.9 / 0.8 - 1.0) * 9.81 / 1.5))
    assert w.need(sigma) == pytest.approx(0.9 / 0.8)
    assert "hover thrust estimated 0.80" in why and "MPC_THR_HOVER 0.50" in why
    assert w.check(0.9, 10) is None                    # once
    assert HoverThrustWatch(0.5, 1.0, 1.5).check(1.0, 10)[0] == 0.3   # sigma_min
    p = ReferencePacer()
    p.degrade("hte", sigma)
    assert p.cap == pytest.approx(sigma) and p.degraded == "hte"
    for _ in range(400):                               # the duty's rule adds its cap
        p.feed(0.02, saturated=True, error_m=0.0)
    assert p.cap == p.degraded_sigma and p.degraded.startswith("hte; thrust-limited")


def test_the_tracker_slows_the_path_on_the_hover_thrust_estimate() -> None:
    """The IB-SMC's hover-thrust estimate at 0.8 (MPC_THR_HOVER 0.5) on a path whose peak
    acceleration is 1.5 m/s^2: the tracker's watch (built at the plan from the path's
    peak) says "lost effectiveness" once, with the estimate, and caps the path's speed;
    PX4's pass-through has no watch."""
    from test_tracker import position

    from ibsmc_offboard.effectiveness import HoverThrustWatch

    class PeakedLine(Line):
        def peak_accel(self) -> float:
            return 1.5

    ibsmc = _ibsmc()
    tr, _ = make(controller=ibsmc, max_error_m=50.0)
    wps = [("P1", 0.0, 0.0, -2.0), ("P2", 6.0, 0.0, -2.0)]
    tr.plan(PeakedLine(), position(0.0), 0.0, wps, [1.0, 1.0], envelope=Envelope(),
            controller=ibsmc, descent_speed_m_s=0.5, hover_thrust_norm=0.5)
    assert isinstance(tr.hover_watch, HoverThrustWatch) and tr.hover_watch.peak_accel == 1.5
    hover = ibsmc.law.hover
    hover.value, hover.upper, hover.updates = 0.8, 0.9, 10
    tr.step(sample(0.0))
    tr.start_stream(0.0)
    tr.take_off(0.0)
    _, steps = fly_to(tr, 3.0, 0.0, landed=MAV_LANDED_STATE_IN_AIR)
    notes = [n for s in steps for n in s.notes if n.startswith("lost effectiveness at")]
    assert len(notes) == 1 and "hover thrust estimated 0.8" in notes[0], notes
    assert tr.pacer is not None and tr.pacer.cap < 1.0
    passthrough = Recording(Px4PassThrough(0.5, 10.0))
    px, _ = make(controller=passthrough)
    px.plan(PeakedLine(), position(0.0), 0.0, wps, [1.0, 1.0], envelope=Envelope(),
            controller=passthrough, descent_speed_m_s=0.5, hover_thrust_norm=0.5)
    assert px.hover_watch is None


def test_the_tracker_counts_a_tilt_limited_command_as_no_lost_thrust() -> None:
    """A vehicle pushed 4 m east of the path after its takeoff (as by a wind the takeoff
    could not lean into), at 2 m/s (a step would be an estimator reset to the tracker):
    the IB-SMC's command sits at its tilt limit (the envelope's 35 deg), not its thrust
    limit, for 3 s and more; the tracker slows the path (the command saturated) but never says
    "lost effectiveness", and the pacer's cap stays 1."""
    def pushed_east(t: float, ref: Vec3) -> Sample:
        p = (ref[0], min(4.0, max(0.0, 2.0 * (t - 2.0))), ref[2])
        return sample(t, p, landed=MAV_LANDED_STATE_IN_AIR)

    tr, steps = _fly_ibsmc_path(6.0, pushed_east)
    sent = [s.command.setpoint for s in steps if s.command is not None]
    sps = [sp for sp in sent if isinstance(sp, AttitudeSetpoint)]
    assert len(sps) == len(sent) > 150
    assert all(sp.saturated for sp in sps[-150:])            # the last 3 s
    assert not any(sp.thrust_limited for sp in sps)
    assert tr.pacer is not None and tr.pacer.slowest < 0.9
    assert not tr.pacer.degraded and tr.pacer.cap == 1.0
    assert not any(n.startswith("lost effectiveness") for s in steps for n in s.notes)


def test_the_tracker_says_when_the_yaw_runs_away_and_when_it_is_back() -> None:
    """The IB-SMC on the path while the body yaw rate runs to -4 rad/s for 1 s (the
    paper's d2 on a weak rotor), then back to 0: one note when the yaw setpoint starts
    countering the spin, one when the path's heading is held again."""
    from test_tracker import attitude, position

    from ibsmc_offboard.vehicle import AttitudeSample

    def spinning(t: float, ref: Vec3) -> Sample:
        r = -4.0 if 3.0 <= t < 4.0 else 0.0
        a = attitude(t)
        att = AttitudeSample(a.time_s, a.q_ned_frd, 0.0, 0.0, 0.0, (0.0, 0.0, r), a.arrival_s)
        return Sample(position(t, ref), att, MAV_LANDED_STATE_IN_AIR, None)

    _, steps = _fly_ibsmc_path(5.0, spinning)
    notes = [n for s in steps for n in s.notes if n.startswith("yaw ")]
    assert len(notes) == 2, notes
    assert notes[0].startswith("yaw running away at t=3.0 s (-4.0 rad/s)")
    assert notes[1].startswith("yaw back under control at t=4.0 s")
