"""Trajectories: the smooth waypoint flight (continuity, limits, blends, holds, yaw) and
the paper's piecewise-linear reference (docs/math.md §6)."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from ibsmc_offboard.frames import wrap_pi
from ibsmc_offboard.trajectory import (
    MotionLimits,
    Sample,
    Trajectory,
    WaypointTrajectory,
    plan_waypoints,
    sampled_peaks,
    tilt_deg,
    transition_distance_m,
    transition_time_s,
)
from ibsmc_offboard.trajectory.paper import PaperReference

STADIUM_NED = [(0.0, 0.0, -5.0), (30.9, -22.4, -5.0), (6.2, -39.2, -5.0), (-12.4, -19.6, -5.0),
               (0.0, 0.0, -5.0)]
LIM = MotionLimits(max_accel_m_s2=1.5, max_jerk_m_s3=2.0,
                   max_yaw_rate_rad_s=math.radians(30.0))


def flight(points=STADIUM_NED, speeds=2.0, holds=0.0, radius=2.0, limits=LIM, **kw):
    args = dict(blend_radius_m=radius, limits=limits, takeoff_from_ned=(0.0, 0.0, 0.0),
                climb_speed_m_s=1.0, takeoff_hold_s=1.0, land_down_m=0.0,
                descent_speed_m_s=0.7)
    args.update(kw)
    return plan_waypoints(points, speeds, holds, **args)


def dense(traj: Trajectory, n: int | None = None, dt: float = 0.002):
    if n is None:
        n = int(math.ceil(traj.duration_s / dt)) + 1
    ts = np.linspace(0.0, traj.duration_s, n)
    ss = [traj.sample(float(t)) for t in ts]
    return (ts, np.array([s.p for s in ss]), np.array([s.v for s in ss]),
            np.array([s.a for s in ss]), ss)


def assert_taylor_consistent(ts, p, v, a, jerk_max, tol=1e-7):
    """p, v, a are continuous and consistent: with |jerk| <= J, Taylor's theorem bounds
    p(t+h) - p - v h - a h^2/2 by J h^3/6, v(t+h) - v - a h by J h^2/2, and
    a(t+h) - a by J h. Any jump in p, v or a larger than these breaks them."""
    h = np.diff(ts)[:, None]
    dp = p[1:] - p[:-1] - v[:-1] * h - a[:-1] * h**2 / 2
    dv = v[1:] - v[:-1] - a[:-1] * h
    da = a[1:] - a[:-1]
    hh = h[:, 0]
    assert np.all(np.linalg.norm(dp, axis=1) <= jerk_max * hh**3 / 6 + tol)
    assert np.all(np.linalg.norm(dv, axis=1) <= jerk_max * hh**2 / 2 + tol)
    assert np.all(np.linalg.norm(da, axis=1) <= jerk_max * hh + tol)


def polyline_distance(points: np.ndarray, q: np.ndarray) -> float:
    best = math.inf
    for a, b in zip(points[:-1], points[1:], strict=True):
        d = b - a
        L2 = float(d @ d)
        s = 0.0 if L2 == 0 else min(1.0, max(0.0, float((q - a) @ d) / L2))
        best = min(best, float(np.linalg.norm(q - (a + s * d))))
    return best


# ---------------------------------------------------------------------------------------
# The 1-D profile


def test_transition_time_golden():
    # dv >= a^2/j: dv/a + a/j; else 2 sqrt(dv/j)
    assert transition_time_s(2.0, 1.0, 1.0) == pytest.approx(3.0)
    assert transition_time_s(0.5, 1.0, 1.0) == pytest.approx(2 * math.sqrt(0.5))
    assert transition_time_s(0.0, 1.0, 1.0) == 0.0
    # Symmetric profile: distance = T (v0 + v1) / 2.
    assert transition_distance_m(1.0, 3.0, 1.0, 1.0) == pytest.approx(3.0 * 2.0)


def test_single_transition_matches_closed_form():
    # Rest to rest over 10 m at 2 m/s, a = 1, j = 1: accelerating to 2 m/s takes 3 s and
    # 3 m; 4 m of cruise at 2 m/s take 2 s; total 8 s.
    tr = plan_waypoints([(0, 0, -5), (10, 0, -5)], 2.0, 0.0,
                        limits=MotionLimits(1.0, 1.0))
    assert tr.duration_s == pytest.approx(8.0)
    assert tr.sample(4.0).p[0] == pytest.approx(5.0)        # the middle, by symmetry
    assert np.linalg.norm(tr.sample(4.0).v) == pytest.approx(2.0)
    assert tr.sample(1.0).a[0] == pytest.approx(1.0)        # end of the jerk ramp
    assert tr.sample(0.5).a[0] == pytest.approx(0.5)


# ---------------------------------------------------------------------------------------
# Continuity and limits


def test_stadium_flight_is_continuous_and_within_limits():
    tr = flight()
    ts, p, v, a, ss = dense(tr, dt=0.002)
    assert_taylor_consistent(ts, p, v, a, LIM.max_jerk_m_s3)
    speed = np.linalg.norm(v, axis=1)
    acc = np.linalg.norm(a, axis=1)
    jerk = np.linalg.norm(np.diff(a, axis=0), axis=1) / np.diff(ts)
    assert speed.max() <= 2.0 + 1e-9
    assert acc.max() <= LIM.max_accel_m_s2 * (1 + 1e-9)
    assert jerk.max() <= LIM.max_jerk_m_s3 * (1 + 1e-6)
    # The exact peaks bound the sampled ones and are reached (limits are used, not wasted).
    assert tr.peak_speed() == pytest.approx(speed.max(), abs=1e-6)
    assert tr.peak_accel() == pytest.approx(acc.max(), abs=1e-3)
    assert tr.peak_jerk() == pytest.approx(LIM.max_jerk_m_s3)
    tilts = [tilt_deg(x) for x in a]
    assert tr.peak_tilt_deg() >= max(tilts) - 1e-9
    assert tr.peak_tilt_deg() == pytest.approx(max(tilts), abs=0.05)
    assert tr.peak_tilt_deg() <= math.degrees(math.asin(LIM.max_accel_m_s2 / 9.80665))


def test_central_differences_reproduce_v_and_a():
    tr = flight()
    h = 1e-4
    for t in np.linspace(0.05, tr.duration_s - 0.05, 997):
        s = tr.sample(float(t))
        sp, sm = tr.sample(float(t) + h), tr.sample(float(t) - h)
        # Errors of central differences: J h^2 / 6 for v, J h for a (jerk may switch).
        assert np.linalg.norm((sp.p - sm.p) / (2 * h) - s.v) < 1e-6
        assert np.linalg.norm((sp.v - sm.v) / (2 * h) - s.a) < 1e-3


def test_sampled_peaks_agree_with_exact_peaks():
    tr = flight(points=[(0, 0, -5), (5, 0, -5), (5, 5, -8), (0, 5, -5)], speeds=3.0,
                radius=1.5, limits=MotionLimits(2.0, 3.0))
    sp = sampled_peaks(tr, dt_s=0.002)
    assert sp.speed_m_s <= tr.peak_speed() + 1e-9
    assert sp.accel_m_s2 <= tr.peak_accel() + 1e-9
    assert sp.jerk_m_s3 <= tr.peak_jerk() * (1 + 1e-6)
    assert sp.tilt_deg <= tr.peak_tilt_deg() + 1e-9
    assert sp.speed_m_s == pytest.approx(tr.peak_speed(), abs=1e-3)


def test_per_leg_speeds():
    pts = [(0, 0, -5), (40, 0, -5), (40, 40, -5)]
    tr = flight(points=pts, speeds=[1.0, 1.0, 3.0], radius=0.0)
    ts, p, v, a, ss = dense(tr, dt=0.01)
    speed = np.linalg.norm(v, axis=1)
    east_leg = np.array([s.waypoint_index == 2 and s.phase == "track" for s in ss])
    north_leg = np.array([s.waypoint_index == 1 and s.phase == "track" for s in ss])
    assert speed[north_leg].max() == pytest.approx(1.0)
    assert speed[east_leg].max() == pytest.approx(3.0)


def test_short_legs_slow_the_corners_but_keep_the_limits():
    # A zig-zag of 1 m legs asked at 8 m/s: the planner lowers speeds to fit.
    pts = [(i * 1.0, (i % 2) * 1.0, -5.0) for i in range(8)]
    lim = MotionLimits(2.0, 4.0)
    tr = flight(points=pts, speeds=8.0, radius=0.5, limits=lim)
    ts, p, v, a, _ = dense(tr, dt=0.002)
    assert_taylor_consistent(ts, p, v, a, lim.max_jerk_m_s3)
    assert np.linalg.norm(a, axis=1).max() <= lim.max_accel_m_s2 * (1 + 1e-9)
    assert tr.peak_speed() < 8.0
    for wp in tr.waypoint_passes:
        assert np.linalg.norm(tr.sample(wp.t_s).p - np.array(pts[wp.index])) <= 0.5 + 1e-9


# ---------------------------------------------------------------------------------------
# Corners, holds, phases


def test_corners_are_blended_within_the_radius():
    tr = flight(radius=2.0)
    pts = np.array(STADIUM_NED)
    for wp in tr.waypoint_passes[1:-1]:
        assert not wp.stop
        assert wp.radius_m <= 2.0 + 1e-9
        s = tr.sample(wp.t_s)
        assert np.linalg.norm(s.p - pts[wp.index]) <= wp.radius_m + 1e-9
        assert np.linalg.norm(s.v) > 0.5          # it does not stop at the corner
    # The whole path stays within the blend radius of the polyline it smooths.
    ts, p, v, a, ss = dense(tr, dt=0.02)
    poly = np.vstack([[0.0, 0.0, 0.0], pts, [0.0, 0.0, 0.0]])
    assert max(polyline_distance(poly, q) for q in p) <= 2.0 + 1e-6
    # And it passes within the radius of every waypoint.
    for w in pts:
        assert np.min(np.linalg.norm(p - w, axis=1)) <= 2.0 + 1e-9


def test_zero_blend_radius_stops_exactly_at_each_waypoint():
    tr = flight(radius=0.0)
    for wp in tr.waypoint_passes:
        s = tr.sample(wp.t_s)
        assert wp.stop
        assert np.linalg.norm(s.p - np.array(STADIUM_NED[wp.index])) < 1e-9
        assert np.linalg.norm(s.v) < 1e-9 and np.linalg.norm(s.a) < 1e-9


def test_holds_hold():
    holds = [0.0, 0.0, 3.0, 0.0, 2.0]
    tr = flight(holds=holds)
    intervals = [iv for iv in tr.phase_intervals() if iv[0] == "hold"]
    assert [(iv[1], round(iv[3] - iv[2], 9)) for iv in intervals] == [(2, 3.0), (4, 2.0)]
    for _, index, t0, t1 in intervals:
        for t in np.linspace(t0, t1, 50, endpoint=False):
            s = tr.sample(float(t))
            assert np.linalg.norm(s.p - np.array(STADIUM_NED[index])) < 1e-9
            assert np.linalg.norm(s.v) < 1e-12 and np.linalg.norm(s.a) < 1e-12
            assert s.phase == "hold" and s.waypoint_index == index


def test_takeoff_track_land_phases():
    start = (1.0, -2.0, 0.3)
    tr = flight(takeoff_from_ned=start, land_down_m=0.3)
    ts, p, v, a, ss = dense(tr, dt=0.01)
    phases = [s.phase for s in ss]
    order = [ph for i, ph in enumerate(phases) if i == 0 or ph != phases[i - 1]]
    assert order == ["takeoff", "track", "hold", "land"] or order == ["takeoff", "track",
                                                                        "land"]
    assert set(phases) <= {"takeoff", "track", "hold", "land"}
    take = np.array([ph == "takeoff" for ph in phases])
    land = np.array([ph == "land" for ph in phases])
    # Takeoff: vertical above the start, no faster than the climb speed, up to 5 m.
    assert np.allclose(p[take][:, :2], start[:2], atol=1e-9)
    assert np.abs(v[take][:, 2]).max() <= 1.0 + 1e-9
    # Landing: vertical, no faster than the descent speed, ends on the ground at rest.
    assert np.abs(v[land][:, 2]).max() <= 0.7 + 1e-9
    assert np.ptp(p[land][:, 0]) < 1e-9 and np.ptp(p[land][:, 1]) < 1e-9
    end = tr.sample(tr.duration_s)
    assert end.p[2] == pytest.approx(0.3) and np.allclose(end.p[:2], [0, 0], atol=1e-9)
    # The first track sample after takeoff is at 5 m (the takeoff height).
    first_track = next(s for s in ss if s.phase == "track")
    assert first_track.p[2] == pytest.approx(-5.0, abs=1e-3)


def test_before_start_and_after_end():
    tr = flight(start_yaw_rad=0.3)
    s = tr.sample(-5.0)
    assert np.allclose(s.p, [0, 0, 0]) and not s.v.any() and not s.a.any()
    assert s.phase == "takeoff" and s.yaw == pytest.approx(0.3)
    e = tr.sample(tr.duration_s + 100.0)
    assert np.allclose(e.p, [0, 0, 0], atol=1e-9) and not e.v.any() and not e.a.any()
    assert e.phase == "land" and e.waypoint_index == len(STADIUM_NED) - 1
    with pytest.raises(ValueError):
        tr.sample(float("nan"))


def test_without_takeoff_and_landing_starts_and_ends_at_waypoints():
    tr = plan_waypoints(STADIUM_NED[:3], 2.0, limits=LIM)
    assert np.allclose(tr.sample(0.0).p, STADIUM_NED[0])
    assert np.allclose(tr.sample(tr.duration_s).p, STADIUM_NED[2], atol=1e-9)
    assert tr.sample(1.0).phase == "track"


def test_sample_is_a_protocol_trajectory():
    """A Trajectory whose samples are finite 3-vectors over its whole span (its cost
    shows in the lockstep pair's bench, bench/bench_lockstep.py, not in a timed test)."""
    tr: Trajectory = flight()
    s = tr.sample(10.0)
    assert isinstance(s, Sample) and s.p.shape == (3,) and s.v.shape == (3,)
    for t in np.linspace(0.0, tr.duration_s, 500):
        x = tr.sample(float(t))
        assert np.all(np.isfinite(x.p)) and np.all(np.isfinite(x.v)) and x.a.shape == (3,)


def test_sample_is_the_vector_form_bit_for_bit():
    """sample() works per axis on plain floats (WaypointTrajectory._pieces): the same
    bits as the vector form on the trajectory's own arrays, in every piece, for a float
    and a numpy time alike, and a fresh array each time."""
    import bisect

    tr = flight(holds=[0.0, 1.0, 0.0, 0.0, 0.0])
    assert len(tr._pieces) == len(tr.t0) and all(len(axes) == 3 for axes in tr._pieces)
    for t in np.linspace(1e-6, tr.duration_s - 1e-6, 3001):
        for tt in (float(t), t):
            i = bisect.bisect_right(tr.t0, tt) - 1
            tau = tt - tr.t0[i]
            v0, a0, jk = tr.v0[i], tr.a0[i], tr.jerk[i]
            want = (tr.p0[i] + tau * (v0 + tau * (a0 / 2.0 + tau * jk / 6.0)),
                    v0 + tau * (a0 + tau * jk / 2.0), a0 + tau * jk)
            s = tr.sample(tt)
            for got, exp in zip((s.p, s.v, s.a), want, strict=True):
                assert got.dtype == np.float64 and got.tobytes() == exp.tobytes()
    s = tr.sample(10.0)
    s.p[:] = 99.0
    assert not np.allclose(tr.sample(10.0).p, 99.0)


def test_a_planned_trajectory_is_frozen():
    """plan_waypoints returns a value: no attribute can be set, no array written, and a
    sample handed out is a copy (changing it leaves the trajectory as it was)."""
    import dataclasses

    tr = flight()
    assert isinstance(tr, WaypointTrajectory)
    with pytest.raises(dataclasses.FrozenInstanceError):
        tr.duration_s = 1.0  # type: ignore[misc]
    for name in ("points_ned", "p0", "v0", "a0", "jerk", "p_end", "start"):
        with pytest.raises(ValueError, match="read-only"):
            getattr(tr, name)[0] = 0.0
    end = tr.sample(tr.duration_s + 1.0)
    end.p[:] = 99.0
    assert not np.allclose(tr.sample(tr.duration_s + 1.0).p, 99.0)


def test_bad_inputs_raise():
    with pytest.raises(ValueError):
        plan_waypoints([], 1.0)
    with pytest.raises(ValueError):
        plan_waypoints([(0, 0, -1), (1, 0, -1)], 0.0)
    with pytest.raises(ValueError):
        plan_waypoints([(0, 0, -1), (1, 0, -1)], 1.0, -1.0)
    with pytest.raises(ValueError):
        plan_waypoints([(0, 0, -1), (1, 0, float("nan"))], 1.0)
    with pytest.raises(ValueError):   # takeoff would have to descend
        plan_waypoints([(0, 0, -1)], 1.0, takeoff_from_ned=(0, 0, -3))
    with pytest.raises(ValueError):
        MotionLimits(max_accel_m_s2=0.0)


# ---------------------------------------------------------------------------------------
# Yaw


def yaw_series(tr, dt=0.01):
    ts = np.arange(0.0, tr.duration_s + dt, dt)
    ss = [tr.sample(float(t)) for t in ts]
    return ts, np.array([s.yaw for s in ss]), np.array([s.yaw_rate for s in ss])


def test_yaw_wraps_the_short_way_across_pi():
    # Legs heading 170 deg then -170 deg (through south): a +20 deg turn, not -340.
    h1, h2 = math.radians(170.0), math.radians(-170.0)
    p1 = np.array([0.0, 0.0, -5.0])
    p2 = p1 + 20 * np.array([math.cos(h1), math.sin(h1), 0.0])
    p3 = p2 + 20 * np.array([math.cos(h2), math.sin(h2), 0.0])
    tr = plan_waypoints([p1, p2, p3], 2.0, limits=LIM, yaw_mode="track")
    ts, yaw, rate = yaw_series(tr)
    assert np.all(yaw > -math.pi) and np.all(yaw <= math.pi)
    assert yaw[0] == pytest.approx(h1)
    assert yaw[-1] == pytest.approx(h2)
    steps = np.array([wrap_pi(b - a) for a, b in zip(yaw[:-1], yaw[1:], strict=True)])
    assert np.all(steps >= -1e-12)                           # always turning one way
    assert steps.sum() == pytest.approx(math.radians(20.0))  # by 20 deg in all
    assert np.abs(steps / 0.01).max() <= LIM.max_yaw_rate_rad_s * (1 + 1e-3)
    assert np.abs(rate).max() <= LIM.max_yaw_rate_rad_s * (1 + 1e-9)


def test_fixed_yaw_from_a_start_yaw_across_pi():
    tr = flight(yaw_mode="fixed", yaw_rad=math.radians(-179.0),
                start_yaw_rad=math.radians(179.0))
    ts, yaw, rate = yaw_series(tr)
    assert yaw[0] == pytest.approx(math.radians(179.0))
    assert yaw[-1] == pytest.approx(math.radians(-179.0))
    unwrapped = np.unwrap(yaw)
    assert unwrapped[-1] - unwrapped[0] == pytest.approx(math.radians(2.0))
    # It turns only once the vehicle is at the takeoff height.
    climb_end = tr.phase_intervals()[0][3] - 1.0   # minus the takeoff hold
    assert np.allclose(yaw[ts < climb_end - 0.01], math.radians(179.0))


def test_track_yaw_follows_legs_rate_limited():
    tr = flight(start_yaw_rad=0.0)
    ts, yaw, rate = yaw_series(tr)
    assert np.abs(rate).max() <= LIM.max_yaw_rate_rad_s * (1 + 1e-9)
    fd = np.array([wrap_pi(b - a) for a, b in zip(yaw[:-1], yaw[1:], strict=True)]) / 0.01
    assert np.abs(fd).max() <= LIM.max_yaw_rate_rad_s * (1 + 1e-3)
    # In the middle of each leg the nose points along it.
    pts = np.array(STADIUM_NED)
    for k in range(1, len(pts) - 1):
        d = pts[k + 1] - pts[k]
        heading = math.atan2(d[1], d[0])
        t_mid = 0.5 * (tr.waypoint_passes[k].t_s + tr.waypoint_passes[k + 1].t_s)
        assert abs(wrap_pi(tr.sample(t_mid).yaw - heading)) < 1e-9


def test_waypoint_yaw_reached_during_holds():
    yaws = [math.radians(x) for x in (0.0, 90.0, -135.0)]
    tr = plan_waypoints([(0, 0, -5), (10, 0, -5), (10, 10, -5)], 2.0, [0.0, 10.0, 10.0],
                        limits=LIM, yaw_mode="waypoint", yaw_rad=yaws)
    holds = [iv for iv in tr.phase_intervals() if iv[0] == "hold"]
    assert [iv[1] for iv in holds] == [1, 2]
    for _, index, t0, t1 in holds:
        # Reached at the latest 3 s into each 10 s hold, then kept to its end: the turn
        # to -135 deg goes the short way (+135 deg from 90) and takes 15/8 * 135 / 30 =
        # 8.4 s from the departure at waypoint 1, the 10 m leg about 6.3 s.
        for t in np.linspace(t0 + 3.0, t1, 20, endpoint=False):
            assert abs(wrap_pi(tr.sample(float(t)).yaw - yaws[index])) < 1e-9
    _, _, rate = yaw_series(tr)
    assert np.abs(rate).max() <= LIM.max_yaw_rate_rad_s * (1 + 1e-9)


# ---------------------------------------------------------------------------------------
# Properties on random waypoint sets

coord = st.floats(-40.0, 40.0, allow_nan=False)
point = st.tuples(coord, coord, st.floats(-20.0, -2.0))


@settings(max_examples=40, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(points=st.lists(point, min_size=1, max_size=6),
       speed=st.floats(0.3, 8.0), radius=st.floats(0.0, 5.0),
       accel=st.floats(0.5, 5.0), jerk=st.floats(0.5, 10.0),
       hold=st.sampled_from([0.0, 0.0, 0.7]), yaw_mode=st.sampled_from(["track", "fixed"]))
def test_property_random_flights(points, speed, radius, accel, jerk, hold, yaw_mode):
    lim = MotionLimits(accel, jerk, math.radians(40.0))
    n = len(points)
    holds = [hold if i % 2 else 0.0 for i in range(n)]
    tr = plan_waypoints(points, speed, holds, blend_radius_m=radius, limits=lim,
                        yaw_mode=yaw_mode, yaw_rad=1.0 if yaw_mode == "fixed" else None,
                        start_yaw_rad=-3.0, takeoff_from_ned=(0.0, 0.0, 0.0),
                        climb_speed_m_s=1.5, takeoff_hold_s=0.5, land_down_m=0.0,
                        descent_speed_m_s=0.7)
    vmax = max(speed, 1.5, 0.7)
    # Exact peaks within every limit.
    assert tr.peak_speed() <= vmax * (1 + 1e-9)
    assert tr.peak_accel() <= accel * (1 + 1e-9)
    assert tr.peak_jerk() <= jerk * (1 + 1e-9)
    assert tr.peak_yaw_rate() <= lim.max_yaw_rate_rad_s * (1 + 1e-9)
    # Dense samples: continuity and limits.
    ts, p, v, a, ss = dense(tr, n=1500)
    assert_taylor_consistent(ts, p, v, a, jerk, tol=1e-6)
    assert np.linalg.norm(v, axis=1).max() <= vmax * (1 + 1e-9)
    assert np.linalg.norm(a, axis=1).max() <= accel * (1 + 1e-9)
    assert all(-math.pi < s.yaw <= math.pi for s in ss)
    # Every waypoint is passed within its bound, itself within the blend radius.
    pts = np.array(points, dtype=float)
    for wp in tr.waypoint_passes:
        assert wp.radius_m <= radius + 1e-9
        assert np.linalg.norm(tr.sample(wp.t_s).p - pts[wp.index]) <= wp.radius_m + 1e-6
    # The path stays inside the convex hull: never farther out or higher than a waypoint.
    reach = max(float(np.max(np.hypot(pts[:, 0], pts[:, 1]))), 0.0)
    assert np.hypot(p[:, 0], p[:, 1]).max() <= reach + 1e-6
    assert -p[:, 2].min() <= -pts[:, 2].min() + 1e-6
    # It ends on the ground at rest, after the descent.
    end = tr.sample(tr.duration_s)
    assert end.p[2] == pytest.approx(0.0, abs=1e-6)
    assert not np.any(tr.sample(tr.duration_s + 1).v)
    assert ss[-1].phase == "land"


# ---------------------------------------------------------------------------------------
# The paper's reference (docs/math.md §6)


@pytest.mark.parametrize("t, p, v", [
    (0.0, (0, 0, -5), (0, 0, 2.5)),
    (1.0, (0, 0, -2.5), (0, 0, 2.5)),
    (2.0, (0, 0, 0), (0, 0, 2.5)),
    (3.0, (1.5, 2, 0), (1.5, 2, 0)),
    (4.0, (3, 4, 0), (1.5, 2, 0)),
    (5.0, (1.5, 6, 0), (-1.5, 2, 0)),
    (7.0, (-1.5, 6, 0), (-1.5, -2, 0)),
    (9.0, (-1.5, 2, 0), (1.5, -2, 0)),
    (10.0, (0, 0, 0), (1.5, -2, 0)),
])
def test_paper_reference_golden(t, p, v):
    s = PaperReference().sample(t)
    assert type(s) is Sample and s.yaw_rate == 0.0   # one sample type for every reference
    assert np.allclose(s.p, p) and np.allclose(s.v, v) and not s.a.any()
    assert s.phase == ("takeoff" if t <= 2 else "track")


def test_paper_reference_outside_its_10_s():
    ref = PaperReference()
    assert ref.duration_s == 10.0
    assert np.allclose(ref.sample(-1).p, (0, 0, -5)) and not ref.sample(-1).v.any()
    after = ref.sample(12.0)
    assert np.allclose(after.p, (0, 0, 0)) and not after.v.any() and not after.a.any()


def test_a_leg_of_millimetres_sets_no_heading() -> None:
    """The origin 6 mm from P1 (a leg of 6 mm after the takeoff): that leg has no heading
    of its own, so the start yaw is the vehicle's, kept until the first real leg, and the
    yaw then turns along that leg only (0.5 m is the threshold; the blend radius too)."""
    from ibsmc_offboard.trajectory import HEADING_MIN_RUN_M

    start_yaw = math.radians(10.0)
    pts = [(-0.0049, 0.0034, -5.0), (30.0, -22.0, -5.0)]
    traj = plan_waypoints(pts, [2.0, 2.0], [1.0, 0.0], blend_radius_m=[2.0, 2.0],
                          yaw_mode="track", start_yaw_rad=start_yaw,
                          takeoff_from_ned=(0.0, 0.0, 0.0), takeoff_down_m=-5.0,
                          climb_speed_m_s=1.0, land_down_m=0.0, descent_speed_m_s=0.7)
    assert HEADING_MIN_RUN_M == 0.5
    yaws = [traj.sample(t).yaw for t in np.linspace(0.0, traj.duration_s, 400)]
    first_leg = math.atan2(-22.0 - 0.0034, 30.0 + 0.0049)
    # never near the 6 mm leg's own heading (145 deg) and never beyond the two yaws
    lo, hi = sorted((first_leg, start_yaw))
    assert all(lo - 1e-6 <= y <= hi + 1e-6 for y in yaws), (min(yaws), max(yaws))
    assert yaws[0] == pytest.approx(start_yaw)
    assert yaws[-1] == pytest.approx(first_leg, abs=1e-6)
