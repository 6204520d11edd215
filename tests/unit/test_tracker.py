"""The tracker (:mod:`ibsmc_offboard.flight.tracker`) without a socket: samples built by
hand, one ``step`` each; every phase transition and every failsafe decision it makes.

The vehicle starts on the ground at the origin; the reference (:class:`Line`) climbs to
2 m, flies north at 1 m/s and holds, 10 s in all.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np
import pytest

from ibsmc_offboard.failsafe import EXIT_ABORTED, EXIT_LINK, Action, FailsafeConfig, Supervisor
from ibsmc_offboard.flight.controllers import (
    SETPOINT_COLUMNS,
    AttitudeCommand,
    ControlInput,
    IbsmcControl,
    PositionCommand,
    Px4PassThrough,
)
from ibsmc_offboard.flight.tracker import (
    GAP_MARGIN_S,
    PRESS_DEPTH_M,
    TOUCHDOWN_DWELL_S,
    Phase,
    Sample,
    Step,
    Tracker,
    WaypointBook,
)
from ibsmc_offboard.flightcontrol import Envelope, IbsmcOffboardController
from ibsmc_offboard.frames import euler_to_quat
from ibsmc_offboard.mavlink.codec import MavCodec
from ibsmc_offboard.params import CONFIG_DIR, load_airframe, load_gains
from ibsmc_offboard.trajectory import Sample as RefSample
from ibsmc_offboard.vehicle import (
    MAV_LANDED_STATE_IN_AIR,
    MAV_LANDED_STATE_ON_GROUND,
    MAV_LANDED_STATE_UNDEFINED,
    AttitudeSample,
    AttitudeTargetSample,
    PositionSample,
)

RATE_HZ = 50.0
DT = 1.0 / RATE_HZ
Vec3 = tuple[float, float, float]


@dataclass(frozen=True)
class Line:
    """Takeoff to 2 m in 2 s, north at 1 m/s until 8 s (waypoint 1 at 6 m north), hold."""

    duration_s: float = 10.0

    def sample(self, t: float) -> RefSample:
        t = min(max(t, 0.0), self.duration_s)
        if t < 2.0:
            p, v, phase, wp = (0.0, 0.0, -t), (0.0, 0.0, -1.0), "takeoff", 0
        elif t < 8.0:
            p, v, phase, wp = (t - 2.0, 0.0, -2.0), (1.0, 0.0, 0.0), "track", 1
        else:
            p, v, phase, wp = (6.0, 0.0, -2.0), (0.0, 0.0, 0.0), "hold", 1
        return RefSample(t, np.array(p), np.array(v), np.zeros(3), 0.0, phase, wp)


def position(t: float, p: Vec3 = (0.0, 0.0, 0.0), v: Vec3 = (0.0, 0.0, 0.0),
             counter: int = 0) -> PositionSample:
    return PositionSample(t, p, v, t, "LOCAL_POSITION_NED", counter)


def attitude(t: float, yaw: float = 0.0) -> AttitudeSample:
    return AttitudeSample(t, euler_to_quat(0.0, 0.0, yaw), 0.0, 0.0, yaw, (0.0, 0.0, 0.0), t)


def sample(t: float, p: Vec3 = (0.0, 0.0, 0.0), v: Vec3 = (0.0, 0.0, 0.0), *,
           landed: int = MAV_LANDED_STATE_UNDEFINED, att: bool = True,
           target: AttitudeTargetSample | None = None, counter: int = 0) -> Sample:
    return Sample(position(t, p, v, counter), attitude(t) if att else None, landed, target)


class Recording:
    """A controller that records what the tracker asks of it (PX4 pass-through inside)."""

    def __init__(self, inner: Any | None = None, *, follows: bool = False) -> None:
        self.inner = inner or Px4PassThrough(0.5, 10.0)
        self.name = self.inner.name
        self.follows_descent_on_ground = follows
        self.inputs: list[ControlInput] = []
        self.resets = 0

    def command(self, u: ControlInput) -> Any:
        self.inputs.append(u)
        return self.inner.command(u)

    def reset_integral(self) -> None:
        self.resets += 1
        self.inner.reset_integral()


def make(*, controller: Any | None = None, envelope: Envelope | None = None,
         params: dict[str, float] | None = None, max_error_m: float = 5.0,
         stale: Action = Action.HOLD, in_flight: bool = True,
         waypoints: list[tuple[str, float, float, float]] | None = None
         ) -> tuple[Tracker, Recording | Any]:
    sup = Supervisor(FailsafeConfig(tracking_error_max_m=max_error_m, stale_action=stale))
    sup.in_flight = in_flight
    tr = Tracker(sup, rate_hz=RATE_HZ, params=params, controller_name="px4")
    ctl = controller if controller is not None else Recording()
    wps = waypoints if waypoints is not None else [("P1", 0.0, 0.0, -2.0),
                                                    ("P2", 6.0, 0.0, -2.0)]
    tr.plan(Line(), position(0.0), 0.0, wps, [1.0] * len(wps),
            envelope=envelope or Envelope(), controller=ctl, descent_speed_m_s=0.5,
            hover_thrust_norm=0.5)
    return tr, ctl


def streaming(**kw: Any) -> tuple[Tracker, Any]:
    """A tracker streaming ground idle since t = 0 (the first sample controlled)."""
    tr, ctl = make(**kw)
    tr.step(sample(-DT))                     # the sample before the stream (and t = 0)
    tr.start_stream(0.0)
    return tr, ctl


def fly_to(tr: Tracker, t_end: float, t: float, *, ref_follow: bool = True,
           landed: int = MAV_LANDED_STATE_IN_AIR) -> tuple[float, list[Step]]:
    """Samples every control period from ``t`` to ``t_end`` on the reference (the vehicle
    follows it exactly, down to the ground), or at rest at the origin."""
    steps = []
    while t < t_end - 1e-9:
        t = round(t + DT, 6)
        if ref_follow and tr.phase != Phase.IDLE:
            ref: Any       # a trajectory's sample or the descent's (HoldReference)
            if tr.phase == Phase.TRAJECTORY:
                assert tr.trajectory is not None
                ref = tr.trajectory.sample(t - tr.t0)
            else:
                ref = tr.descent.sample(t) if tr.descent is not None else None
            p = tuple(float(c) for c in ref.p) if ref is not None else (0.0, 0.0, 0.0)
            v = tuple(float(c) for c in ref.v) if ref is not None else (0.0, 0.0, 0.0)
            if p[2] >= 0.0:                  # the reference presses on: the ground stops it
                p, v = (p[0], p[1], 0.0), (0.0, 0.0, 0.0)
        else:
            p, v = (0.0, 0.0, 0.0), (0.0, 0.0, 0.0)
        steps.append(tr.step(sample(t, p, v, landed=landed), engaged=True))  # type: ignore[arg-type]
    return t, steps


# ------------------------------------------------------------------ the phases


def test_before_the_stream_nothing_is_sent_and_no_rule_applies() -> None:
    tr, ctl = make()
    assert tr.phase == Phase.OFF and not tr.streaming
    out = tr.step(sample(0.0))
    assert out.command is None and out.row is None and out.decisions == []
    assert ctl.inputs == []
    assert tr.failsafe_row(sample(0.0)) is None          # no stream began: no row either


def test_off_to_idle_streams_ground_idle_where_it_stands() -> None:
    tr, ctl = streaming()
    assert tr.phase == Phase.IDLE and tr.streaming and tr.watch
    out = tr.step(sample(0.02), engaged=False)
    assert isinstance(out.command, PositionCommand)
    assert out.command.setpoint.p_ned == (0.0, 0.0, 0.0)
    assert ctl.inputs[-1].idle and not ctl.inputs[-1].integrate
    assert out.row is not None and out.row["phase"] == "preflight"
    assert out.row["controller"] == "px4" and out.row["time_s"] == 0.02
    assert out.decisions == []


def test_idle_to_trajectory_at_takeoff_resets_the_integral_and_starts_a_period_later() -> None:
    tr, ctl = streaming()
    tr.step(sample(0.02))
    tr.take_off(0.02)
    assert tr.phase == Phase.TRAJECTORY and ctl.resets == 1
    assert tr.t0 == pytest.approx(0.02 + DT)
    out = tr.step(sample(0.06, landed=MAV_LANDED_STATE_ON_GROUND))
    assert out.row is not None and out.row["phase"] == "takeoff"
    assert out.row["down_d_m"] == pytest.approx(-(0.06 - tr.t0))   # the reference climbs
    u = ctl.inputs[-1]
    assert not u.idle and u.integrate and u.low and not u.airborne  # on the ground still


def test_trajectory_to_descent_when_the_reference_ends() -> None:
    tr, _ = streaming()
    tr.take_off(0.0)
    t, steps = fly_to(tr, tr.t0 + 9.98, 0.0)
    assert tr.phase == Phase.TRAJECTORY and steps[-1].row is not None
    assert steps[-1].row["phase"] == "hold"
    t, steps = fly_to(tr, tr.t0 + 10.02, t)
    assert tr.phase == Phase.DESCENT
    assert steps[-1].row is not None and steps[-1].row["phase"] == "land"
    d = tr.descent
    assert d is not None and d.start_ned == (6.0, 0.0, -2.0)
    assert d.speed_m_s == 0.3                 # pressed: the reference ended at rest
    assert d.ground_down_m == 0.0 and d.overshoot_m == PRESS_DEPTH_M


def test_descent_to_ground_after_on_ground_for_the_dwell() -> None:
    tr, _ = streaming()
    tr.take_off(0.0)
    t, _ = fly_to(tr, tr.t0 + 10.1, 0.0)       # airborne all the way: seen airborne
    assert tr.phase == Phase.DESCENT
    # on the ground, but not for the dwell: a bounce (IN_AIR) restarts it
    t, _ = fly_to(tr, t + TOUCHDOWN_DWELL_S - 0.1, t, landed=MAV_LANDED_STATE_ON_GROUND)
    t, _ = fly_to(tr, t + DT, t, landed=MAV_LANDED_STATE_IN_AIR)
    t, _ = fly_to(tr, t + TOUCHDOWN_DWELL_S - 0.02, t, landed=MAV_LANDED_STATE_ON_GROUND)
    assert tr.phase == Phase.DESCENT and tr.ground_since is None
    t, steps = fly_to(tr, t + 0.06, t, landed=MAV_LANDED_STATE_ON_GROUND)
    assert tr.phase == Phase.GROUND and tr.ground_since is not None
    assert any(n.startswith("touchdown at t=") for s in steps for n in s.notes)
    assert tr.idle_p[0] == pytest.approx(6.0)   # ground idle where it touched down


@dataclass(frozen=True)
class LineAndLand(Line):
    """:class:`Line`, then its own landing segment: down from 2 m at 0.2 m/s (10-20 s)."""

    duration_s: float = 20.0

    def sample(self, t: float) -> RefSample:
        if t < 10.0:
            return super().sample(t)
        t = min(t, self.duration_s)
        return RefSample(t, np.array((6.0, 0.0, -2.0 + 0.2 * (t - 10.0))),
                         np.array((0.0, 0.0, 0.2)), np.zeros(3), 0.0, "land", 1)


@pytest.mark.parametrize("plan_phase", ["land", "hold"])
def test_touchdown_in_the_trajectorys_own_landing_segment(plan_phase: str) -> None:
    """The vehicle on the ground (ON_GROUND) while the plan's landing segment still
    descends (a GPS's vertical error: the estimate above the ground) is a touchdown: it
    must not wait for the plan's end, past PX4's COM_DISARM_LAND auto-disarm (campaign
    draw 31: "vehicle disarmed in flight"). ON_GROUND before the landing segment (a
    hover that ground effect or a bad estimate calls landed) is no touchdown."""
    tr, _ = streaming()
    tr.trajectory = LineAndLand()
    tr.take_off(0.0)
    t_land = 12.0 if plan_phase == "land" else 9.0
    t, steps = fly_to(tr, tr.t0 + t_land, 0.0)
    assert tr.phase == Phase.TRAJECTORY and steps[-1].row is not None
    assert steps[-1].row["phase"] == plan_phase
    p = (6.0, 0.0, -1.2)                        # the estimate 1.2 m above the ground
    for _ in range(round(TOUCHDOWN_DWELL_S / DT) + 4):      # the dwell, and a few periods
        t = round(t + DT, 6)
        tr.step(sample(t, p, landed=MAV_LANDED_STATE_ON_GROUND), engaged=True)
    if plan_phase == "land":
        assert tr.phase == Phase.GROUND and tr.idle_p[:2] == pytest.approx(p[:2])
    else:
        assert tr.phase == Phase.TRAJECTORY and tr.ground_since is None


def test_descent_to_ground_without_a_land_detector_at_the_ground_and_still() -> None:
    tr, _ = streaming()
    tr.take_off(0.0)
    t, _ = fly_to(tr, tr.t0 + 10.1, 0.0, landed=MAV_LANDED_STATE_UNDEFINED)
    assert tr.seen_airborne and tr.phase == Phase.DESCENT
    assert tr.descent is not None
    while tr.descent.sample(t + DT).p[2] < -0.12:
        t, _ = fly_to(tr, t + DT, t, landed=MAV_LANDED_STATE_UNDEFINED)
    # 12 cm above the ground for a while but still descending at 0.3 m/s: not down
    assert tr.phase == Phase.DESCENT and tr.on_ground_since is None
    p = (6.0, 0.0, round(float(tr.descent.sample(t).p[2]), 3))
    for _ in range(int(TOUCHDOWN_DWELL_S / DT) + 1):          # still there
        t = round(t + DT, 6)
        tr.step(sample(t, p))
    assert tr.phase == Phase.GROUND and tr.idle_p == p


def test_no_touchdown_before_the_vehicle_was_seen_airborne() -> None:
    tr, _ = streaming()
    tr.take_off(0.0)
    tr.controlled_landing(position(0.1), 0.0)            # still on the ground
    assert tr.phase == Phase.DESCENT
    t = 0.1
    for _ in range(50):
        t = round(t + DT, 6)
        tr.step(sample(t, landed=MAV_LANDED_STATE_ON_GROUND))
    assert tr.phase == Phase.DESCENT and not tr.seen_airborne


@pytest.mark.parametrize("follows", [False, True])
def test_on_the_ground_ibsmc_idles_and_px4_follows_the_descent(follows: bool) -> None:
    tr, ctl = streaming(controller=Recording(follows=follows))
    tr.take_off(0.0)
    t, _ = fly_to(tr, tr.t0 + 10.1, 0.0)
    t, _ = fly_to(tr, t + 0.5, t, landed=MAV_LANDED_STATE_ON_GROUND)
    assert tr.phase == Phase.GROUND
    t, steps = fly_to(tr, t + 0.5, t, landed=MAV_LANDED_STATE_ON_GROUND)
    row = steps[-1].row
    assert row is not None and row["phase"] == "landed"
    u = ctl.inputs[-1]
    assert u.idle is not follows and not u.integrate
    if follows:      # PX4 presses on itself: the descent reference goes on down
        assert row["down_d_m"] > tr.idle_p[2] + 0.05
    else:
        assert row["down_d_m"] == pytest.approx(tr.idle_p[2])


def test_controlled_landing_descends_from_where_it_is_at_the_mission_speed() -> None:
    tr, _ = streaming()
    tr.take_off(0.0)
    t, _ = fly_to(tr, tr.t0 + 4.0, 0.0)
    here = position(t, (2.0, 0.0, -2.0))
    tr.controlled_landing(here, 0.7)
    assert tr.phase == Phase.DESCENT
    d = tr.descent
    assert d is not None and d.start_ned == (2.0, 0.0, -2.0)
    assert d.yaw == pytest.approx(0.7)
    assert d.speed_m_s == 0.5 and d.t0 == t
    # again during the descent: restarted from the new point
    tr.controlled_landing(position(t + 1.0, (2.0, 0.0, -1.5)), 0.7)
    assert tr.descent is not None and tr.descent.start_ned == (2.0, 0.0, -1.5)


@pytest.mark.parametrize("phase", [Phase.OFF, Phase.IDLE, Phase.GROUND])
def test_controlled_landing_on_the_ground_changes_nothing(phase: Phase) -> None:
    tr, _ = make()
    tr.phase = phase
    tr.controlled_landing(position(1.0, (0.0, 0.0, -2.0)), 0.0)
    assert tr.phase == phase and tr.descent is None


def test_the_descent_speed_is_bounded() -> None:
    tr, _ = make()
    tr.plan(Line(), position(0.0), 0.0, [], [], envelope=Envelope(),
            controller=Recording(), descent_speed_m_s=5.0, hover_thrust_norm=0.5)
    assert tr.descent_speed_m_s == 1.0
    tr.plan(Line(), position(0.0), 0.0, [], [], envelope=Envelope(),
            controller=Recording(), descent_speed_m_s=0.01, hover_thrust_norm=0.5)
    assert tr.descent_speed_m_s == 0.2


def test_the_control_rate_caps_the_telemetry_and_dt_is_vehicle_time() -> None:
    tr, ctl = streaming()
    assert tr.step(sample(0.0)).row is not None            # first: dt is one period
    assert ctl.inputs[-1].dt == pytest.approx(DT)
    assert tr.step(sample(0.01)).row is None               # too soon (< 0.75 period)
    assert tr.step(sample(0.016)).row is not None
    assert ctl.inputs[-1].dt == pytest.approx(0.016)
    tr.step(sample(0.5))                                   # a long gap: dt capped
    assert ctl.inputs[-1].dt == 0.1


def test_no_attitude_yet_no_control() -> None:
    tr, ctl = streaming()
    out = tr.step(sample(0.02, att=False))
    assert out.command is None and out.row is None and ctl.inputs == []


def test_the_touchdown_zone_limits_tilt_and_freezes_xy() -> None:
    tr, ctl = streaming(params={"MPC_TILTMAX_LND": 10.0})
    tr.take_off(0.0)
    tr.step(sample(0.1, (0.0, 0.0, -0.3), landed=MAV_LANDED_STATE_IN_AIR))   # takeoff, low
    u = ctl.inputs[-1]
    assert u.low and u.airborne and u.tilt_land_rad == pytest.approx(math.radians(10.0))
    t, _ = fly_to(tr, tr.t0 + 4.0, 0.1)                    # tracking at 2 m
    assert not ctl.inputs[-1].low
    tr.step(sample(t + DT, (2.0, 0.0, -2.0), landed=MAV_LANDED_STATE_ON_GROUND))
    assert ctl.inputs[-1].low                              # PX4 says on the ground
    # low, but tracking (not taking off or landing) and PX4 says in the air: not the zone
    tr2, ctl2 = streaming()
    tr2.take_off(0.0)
    _, steps = fly_to(tr2, tr2.t0 + 3.0, 0.0, ref_follow=False)
    assert steps[-1].row is not None and steps[-1].row["phase"] == "track"
    assert not ctl2.inputs[-1].low and steps[-1].decisions == []


def test_airborne_from_the_land_detector_or_else_the_height() -> None:
    tr, ctl = streaming()
    tr.take_off(0.0)
    tr.step(sample(0.1, (0.0, 0.0, -0.05), landed=MAV_LANDED_STATE_ON_GROUND))
    assert not ctl.inputs[-1].airborne and not tr.seen_airborne
    tr.step(sample(0.2, (0.0, 0.0, -0.1)))                 # no land detector, 10 cm up
    assert not ctl.inputs[-1].airborne
    tr.step(sample(0.3, (0.0, 0.0, -0.2)))                 # 20 cm up
    assert ctl.inputs[-1].airborne and tr.seen_airborne


# ------------------------------------------------------------------ the estimate guard


def test_an_estimator_reset_is_re_based_not_chased() -> None:
    tr, ctl = streaming(controller=Recording(follows=True))
    tr.step(sample(0.02))
    out = tr.step(sample(0.04, (2.0, 0.0, 0.0)))          # a step: held
    assert out.admission is not None and out.admission.position is None
    assert out.command is None and out.decisions == []
    out = tr.step(sample(0.06, (2.0, 0.0, 0.0)))          # it persists: a reset
    adm = out.admission
    assert adm is not None and adm.reset is not None and adm.reset["north_m"] == 2.0
    assert tr.resets == [adm.reset] and out.notes[0].startswith("estimator reset at t=0.06")
    assert adm.position is not None and adm.position.p_ned == (0.0, 0.0, 0.0)
    assert out.row is not None and out.row["north_m"] == 0.0   # the flight's frame
    # PX4 flies the setpoint in its own frame: the offset goes back on at the wire
    assert isinstance(out.command, PositionCommand) and out.command.offset == (2.0, 0.0, 0.0)
    msg = out.command.message(MavCodec(255, 190).mav, 60, 1, 1)
    assert (msg.x, msg.y, msg.z) == (2.0, 0.0, 0.0)


def test_an_outlier_is_dropped() -> None:
    tr, _ = streaming()
    tr.step(sample(0.02))
    assert tr.step(sample(0.04, (9.0, 0.0, 0.0))).admission.position is None  # type: ignore[union-attr]
    out = tr.step(sample(0.06))
    assert out.admission is not None and out.admission.position is not None
    assert out.admission.reset is None and tr.guard.offset == (0.0, 0.0, 0.0)


def test_a_reset_before_the_plan_is_folded_into_px4s_frame() -> None:
    tr, _ = make()
    tr.step(sample(0.0))
    tr.step(sample(0.02, (0.0, 3.0, 0.0)))
    adm = tr.step(sample(0.04, (0.0, 3.0, 0.0))).admission
    assert adm is not None and adm.position is not None and adm.position.p_ned[1] == 0.0
    folded = tr.fold_offset(adm.position)
    assert folded.p_ned == (0.0, 3.0, 0.0) and tr.guard.offset == (0.0, 0.0, 0.0)


@pytest.mark.parametrize("stale", [Action.HOLD, Action.LAND])
def test_an_estimate_departing_too_long_is_the_stale_action(stale: Action) -> None:
    tr, _ = streaming(stale=stale)
    tr.step(sample(0.02))
    out: Step = Step()
    for i, n in enumerate((9.0, -9.0, 9.0, -9.0, 9.0, -9.0, 9.0)):
        out = tr.step(sample(0.1 + 0.1 * i, (n, 0.0, 0.0)), engaged=False)
        if out.decisions:
            break
    (d,) = out.decisions
    assert d.action == stale and d.cause == "estimate" and d.exit_code == EXIT_LINK
    assert "position estimate unusable" in d.reason
    assert not tr.streaming and out.command is None


def test_an_unusable_estimate_before_the_stream_decides_nothing() -> None:
    tr, _ = make()
    tr.step(sample(0.0))
    for i, n in enumerate((9.0, -9.0, 9.0, -9.0, 9.0, -9.0, 9.0, -9.0)):
        out = tr.step(sample(0.1 + 0.1 * i, (n, 0.0, 0.0)))
        assert out.decisions == [] and out.admission is not None
        assert out.admission.position is None


def test_an_implausible_sample_is_not_an_estimate() -> None:
    tr, ctl = streaming()
    out = tr.step(sample(0.02, (math.nan, 0.0, 0.0)))
    assert out.admission is not None and out.admission.position is None
    assert out.decisions == [] and ctl.inputs == []


# ------------------------------------------------------------------ failsafe decisions


def test_a_telemetry_gap_at_com_of_loss_t_stops_once_offboard_is_engaged() -> None:
    tr, _ = streaming(params={"COM_OF_LOSS_T": 1.0})
    tr.step(sample(0.02), engaged=True)
    gap = 1.0 - GAP_MARGIN_S
    out = tr.step(sample(0.02 + gap - 0.01), engaged=True)    # just short: flown
    assert out.decisions == [] and out.command is not None
    out = tr.step(sample(0.01 + 2 * gap), engaged=True)
    (d,) = out.decisions
    assert d.action == Action.STOP and d.cause == "gap" and d.exit_code == EXIT_ABORTED
    assert "COM_OF_LOSS_T" in d.reason and not tr.streaming and out.command is None


def test_a_telemetry_gap_before_offboard_is_no_decision() -> None:
    tr, _ = streaming(params={"COM_OF_LOSS_T": 1.0})
    tr.step(sample(0.02))
    out = tr.step(sample(3.0), engaged=False)
    assert out.decisions == [] and out.command is not None


def test_a_longer_com_of_loss_t_allows_a_longer_gap() -> None:
    tr, _ = streaming(params={"COM_OF_LOSS_T": 3.0})
    tr.step(sample(0.02), engaged=True)
    out = tr.step(sample(2.0), engaged=True)
    assert out.decisions == [] and out.command is not None


def test_a_setpoint_outside_the_envelope_is_refused_and_holds() -> None:
    tr, _ = streaming(envelope=Envelope(geofence_radius_m=3.0))
    tr.take_off(0.0)
    t, steps = fly_to(tr, tr.t0 + 5.5, 0.0)               # the reference leaves the fence
    bad = [s for s in steps if s.refused]
    assert len(bad) == 1 and bad[0].command is None and bad[0].row is None
    (d,) = bad[0].decisions
    assert d.action == Action.HOLD and d.cause == "setpoint"
    assert "outside the fence" in d.reason and not tr.streaming
    after = steps[steps.index(bad[0]) + 1:]     # the stream stopped at once
    assert after and all(s.command is None and s.row is None for s in after)


def test_losing_the_reference_while_tracking_holds() -> None:
    tr, _ = streaming(max_error_m=1.0)
    tr.take_off(0.0)
    # the vehicle stays on the ground while the reference climbs 1 m/s
    _, steps = fly_to(tr, 2.0, 0.0, ref_follow=False)
    hit = [(i, s) for i, s in enumerate(steps) if s.decisions]
    assert len(hit) == 1
    i, out = hit[0]
    assert tr.phase == Phase.TRAJECTORY
    assert all(s.command is None and s.row is None for s in steps[i + 1:])
    (d,) = out.decisions
    assert d.action == Action.HOLD and d.cause == "tracking" and not tr.streaming
    assert out.command is not None and out.row is not None   # that setpoint still goes out
    assert out.row["phase"] == "takeoff" and 1.0 < -out.error[2] <= 1.0 + DT + 1e-9


def test_no_tracking_rule_while_landing_on_the_ground_or_before_flight() -> None:
    tr, _ = streaming(max_error_m=1.0)
    tr.take_off(0.0)
    tr.controlled_landing(position(0.0, (0.0, 0.0, -2.0)), 0.0)
    _, steps = fly_to(tr, 1.0, 0.0, ref_follow=False)        # 2 m below the reference
    assert steps[-1].row is not None and steps[-1].row["phase"] == "land"
    assert -steps[-1].error[2] > 1.0 and all(s.decisions == [] for s in steps)
    tr2, _ = streaming(max_error_m=1.0, in_flight=False)     # not armed for the flight
    tr2.take_off(0.0)
    _, steps = fly_to(tr2, 2.0, 0.0, ref_follow=False)
    assert steps[-1].row is not None and steps[-1].row["phase"] == "takeoff"
    assert -steps[-1].error[2] > 1.0 and all(s.decisions == [] for s in steps)


def test_the_failsafe_row_has_no_setpoint_and_keeps_the_reference() -> None:
    tr, _ = streaming()
    tr.take_off(0.0)
    t, _ = fly_to(tr, tr.t0 + 4.0, 0.0)
    tr.stop()
    out = tr.failsafe_row(sample(t + DT, (2.0, 0.0, -2.0)))
    assert out is not None and out.command is None and out.row is not None
    row = out.row
    assert row["phase"] == "failsafe" and row["saturated"] is False
    assert all(math.isnan(row[k]) for k in SETPOINT_COLUMNS if k != "hover_thrust_norm")
    assert row["hover_thrust_norm"] == 0.5
    assert row["north_d_m"] == pytest.approx(t + DT - tr.t0 - 2.0)
    assert out.decisions == []          # no rule judges a failsafe row


# ------------------------------------------------------------------ the waypoints


def test_waypoints_are_passed_in_order_only_while_tracking() -> None:
    book = WaypointBook([("P1", 0.0, 0.0, -2.0), ("P2", 6.0, 0.0, -2.0),
                         ("P1_return", 0.0, 0.0, -2.0)], [1.0, 1.0, 1.0])

    def row(n: float, phase: str, index: int) -> dict[str, Any]:
        return {"phase": phase, "waypoint_index": index, "north_m": n, "east_m": 0.0,
                "down_m": -2.0}

    book.see(row(0.0, "track", 0))
    assert book.passed == [True, False, False]
    book.see(row(6.0, "failsafe", 1))         # flown by PX4: counts for nothing
    assert book.passed == [True, False, False] and book.closest[1] == 6.0
    book.see(row(0.0, "track", 1))            # back at P1 on the way to P2: not P1_return
    assert book.passed == [True, False, False]
    book.see(row(6.0, "track", 1))
    book.see(row(0.3, "hold", 2))
    assert book.passed == [True, True, True]
    assert book.closest == [0.0, 0.0, 0.0]
    s = book.summary()
    # at P2 (flying to it) before P1 was passed: not passed either
    book2 = WaypointBook([("P1", 0.0, 0.0, -2.0), ("P2", 6.0, 0.0, -2.0)], [1.0, 1.0])
    book2.see(row(6.0, "track", 1))
    assert book2.passed == [False, False] and book2.closest == [6.0, 0.0]
    assert [w["name"] for w in s] == ["P1", "P2", "P1_return"] and s[2]["radius_m"] == 1.0


def test_a_flight_along_the_reference_passes_its_waypoints() -> None:
    tr, _ = streaming()
    tr.take_off(0.0)
    _, steps = fly_to(tr, tr.t0 + 9.0, 0.0)
    for s in steps:
        assert s.row is not None
        tr.waypoints.see(s.row)
    assert tr.waypoints.passed == [True, True]


# ------------------------------------------------------------------ the controllers


def test_ibsmc_idles_on_the_ground_and_flies_its_law_in_the_air() -> None:
    airframe = load_airframe(CONFIG_DIR / "airframe_x.yaml")
    gains = load_gains(CONFIG_DIR / "gains_flight.yaml")
    law = IbsmcOffboardController(gains.translational, airframe, Envelope(),
                                  airframe.hover_thrust_norm)
    tr, _ = streaming(controller=IbsmcControl(law))
    out = tr.step(sample(0.02))
    assert isinstance(out.command, AttitudeCommand) and out.command.setpoint.idle
    assert out.command.setpoint.thrust_norm == 0.0
    tr.take_off(0.02)
    t, steps = fly_to(tr, 3.0, 0.02)
    cmd = steps[-1].command
    assert isinstance(cmd, AttitudeCommand) and not cmd.setpoint.idle
    assert cmd.setpoint.thrust_norm > 0.1
    msg = cmd.message(MavCodec(255, 190).mav, 3000, 1, 1)
    assert msg.get_type() == "SET_ATTITUDE_TARGET"
    assert msg.thrust == pytest.approx(cmd.setpoint.thrust_norm)
    assert steps[-1].row is not None and steps[-1].row["thrust_sp_norm"] == msg.thrust


def test_px4_pass_through_logs_px4s_attitude_target() -> None:
    tr, _ = streaming()
    tgt = AttitudeTargetSample(0.02, euler_to_quat(0.0, 0.1, 0.0), 0.25, 0.02)
    out = tr.step(Sample(position(0.02), attitude(0.02), MAV_LANDED_STATE_UNDEFINED, tgt))
    row = out.row
    assert row is not None and row["pitch_sp_rad"] == pytest.approx(0.1)
    assert row["thrust_sp_n"] == pytest.approx(0.25 / 0.5 * 10.0)
    assert math.isnan(row["s2_n"])
    assert out.command is not None
    assert out.command.message(MavCodec(255, 190).mav, 20, 1, 1).get_type() \
        == "SET_POSITION_TARGET_LOCAL_NED"


# ------------------------------------------------------------------ the one route


class StaleView:
    """A vehicle view whose heartbeat and attitude are fine and whose position, the one
    the tracker admitted, is as old as ``age_s`` says (the supervisor's staleness rule)."""

    def __init__(self, tr: Tracker, age_s: float) -> None:
        self.tr, self.age = tr, age_s
        self.attitude = attitude(0.0)
        self.attitude_since_s = 0.0
        self.heartbeat = None
        self.battery = None
        self.origin = None

    @property
    def position(self) -> PositionSample | None:
        return self.tr.estimate

    def age_s(self, kind: str, now_s: float) -> float:
        return self.age if kind == "position" else 0.0

    def newest_time_s(self) -> float:
        return 0.0

    def estimate_problem(self, now_s: float, max_age_s: float) -> str | None:
        return None


def test_the_step_supervises_between_admission_and_control() -> None:
    """The supervision the flight runs on each sample is inside the step: a stale view
    stops the stream before the control, and the sample admitted is the estimate the
    view reads."""
    tr, ctl = streaming()
    fresh = tr.step(sample(0.02), view=StaleView(tr, 0.0), now_s=1.0)  # type: ignore[arg-type]
    assert fresh.controlled and fresh.command is not None and fresh.decisions == []
    assert tr.estimate is not None and tr.estimate.time_s == 0.02
    n = len(ctl.inputs)
    out = tr.step(sample(0.04), view=StaleView(tr, 10.0), now_s=2.0)  # type: ignore[arg-type]
    assert [d.cause for d in out.decisions] == ["stale"]
    assert out.command is None and not out.controlled and not tr.streaming
    assert len(ctl.inputs) == n                       # the controller was not asked


def test_a_refused_sample_is_supervised_and_leaves_the_estimate() -> None:
    """A sample the guard refuses is not the estimate, and the supervision still runs on
    its arrival; a later one not newer than the estimate is refused for its order, and
    nothing else of the step runs (no supervision, no control)."""
    tr, ctl = streaming()
    tr.step(sample(0.02), engaged=True)
    order: list[str] = []

    class Watching(StaleView):
        def age_s(self, kind: str, now_s: float) -> float:
            order.append("supervised")
            return 0.0

    # far outside what a vehicle can move in 20 ms: the guard refuses it
    out = tr.step(sample(0.04, (500.0, 0.0, 0.0)), engaged=True,
                  view=Watching(tr, 0.0), now_s=1.0)  # type: ignore[arg-type]
    assert out.admission is not None and out.admission.position is None
    assert not out.admission.out_of_order and order and set(order) == {"supervised"}
    assert tr.estimate is not None and tr.estimate.time_s == 0.02
    n, checks = len(ctl.inputs), len(order)
    for t in (0.02, 0.01):                      # at or before the estimate: out of order
        late = tr.step(sample(t), engaged=True, view=Watching(tr, 0.0),  # type: ignore[arg-type]
                       now_s=1.1)
        assert late.admission is not None and late.admission.out_of_order
        assert late.admission.position is None and not late.controlled
    assert len(order) == checks and len(ctl.inputs) == n and tr.out_of_order == 2
    assert tr.estimate.time_s == 0.02
    ok = tr.step(sample(0.06), engaged=True)    # newer than the estimate: flown on
    assert ok.controlled and tr.estimate.time_s == 0.06 and tr.out_of_order == 2


def test_a_backlog_skips_the_control_at_most_max_behind_times() -> None:
    from ibsmc_offboard.flight.tracker import MAX_BEHIND
    tr, _ = streaming()
    controlled = []
    for i in range(MAX_BEHIND + 1):
        s = sample(0.02 * (i + 1))
        out = tr.step(Sample(s.position, s.attitude, s.landed_state, None, backlog=3))
        controlled.append(out.controlled)
    assert controlled == [False] * MAX_BEHIND + [True]
    assert tr.ticks_skipped == MAX_BEHIND


def test_an_attitude_law_pressing_still_on_the_ground_idles_until_px4_says_landed() -> None:
    """PX4 calls a vehicle flown by attitude setpoints landed only at a thrust of
    MPC_MANTHR_MIN + 0.01 or less (MulticopterLandDetector::_get_maybe_landed_state), so
    the IB-SMC pressing onto the ground would never be called landed: once it presses
    (thrust at most CONTACT_THRUST_OF_HOVER of hover) and the vehicle is still for
    CONTACT_DWELL_S, it sends the ground idle (thrust 0), and no longer integrates or
    learns the hover thrust; moving again ends the idle."""
    from ibsmc_offboard.ground_contact import CONTACT_DWELL_S, CONTACT_THRUST_OF_HOVER

    airframe = load_airframe(CONFIG_DIR / "airframe_x.yaml")
    gains = load_gains(CONFIG_DIR / "gains_flight.yaml")
    law = IbsmcOffboardController(gains.translational, airframe, Envelope(),
                                  airframe.hover_thrust_norm)
    tr, _ = streaming(controller=IbsmcControl(law))
    tr.take_off(0.0)
    t, _ = fly_to(tr, tr.t0 + 10.1, 0.0)          # flown, then the descent presses on
    assert tr.phase == Phase.DESCENT and not tr.contact.held
    hover = law.hover_thrust_norm
    # down to the ground (the reference goes on down), PX4 still saying IN_AIR
    t, steps = fly_to(tr, t + 12.0, t, landed=MAV_LANDED_STATE_IN_AIR)
    assert tr.contact.held and tr.phase == Phase.DESCENT
    notes = [n for s in steps for n in s.notes]
    assert any(n.startswith("ground contact at t=") for n in notes)
    cmd = steps[-1].command
    assert isinstance(cmd, AttitudeCommand) and cmd.setpoint.idle
    assert cmd.setpoint.thrust_norm == 0.0
    assert law.hover_thrust_norm == pytest.approx(hover, abs=0.02)   # not learnt down
    # the contact took the dwell: the first pressing, still sample is not yet contact
    first = next(i for i, s in enumerate(steps)
                 if s.command is not None and s.command.setpoint.thrust_norm
                 <= CONTACT_THRUST_OF_HOVER * hover)
    contact = next(i for i, s in enumerate(steps)
                   if any(n.startswith("ground contact") for n in s.notes))
    assert (contact - first) * DT >= CONTACT_DWELL_S - DT
    # then PX4 says landed: touchdown as before
    t, steps = fly_to(tr, t + 0.5, t, landed=MAV_LANDED_STATE_ON_GROUND)
    assert tr.phase == Phase.GROUND
    # moving again (it was not the ground): the idle ends
    tr2, _ = streaming(controller=IbsmcControl(IbsmcOffboardController(
        gains.translational, airframe, Envelope(), airframe.hover_thrust_norm)))
    tr2.take_off(0.0)
    t2, _ = fly_to(tr2, tr2.t0 + 10.1, 0.0)
    t2, _ = fly_to(tr2, t2 + 12.0, t2, landed=MAV_LANDED_STATE_IN_AIR)
    assert tr2.contact.held
    step = tr2.step(sample(round(t2 + DT, 6), (6.0, 0.0, 0.0), (0.0, 0.0, 0.5),
                           landed=MAV_LANDED_STATE_IN_AIR), engaged=True)
    assert not tr2.contact.held
    assert isinstance(step.command, AttitudeCommand) and not step.command.setpoint.idle


def test_a_position_law_leaves_the_landing_to_px4() -> None:
    """P-PID (position setpoints, PX4's climb-rate modes) never takes the ground idle
    early: PX4's own land detector and position control end the landing."""
    tr, _ = streaming(controller=Recording(follows=True))
    tr.take_off(0.0)
    t, _ = fly_to(tr, tr.t0 + 10.1, 0.0)
    t, _ = fly_to(tr, t + 12.0, t, landed=MAV_LANDED_STATE_IN_AIR)
    assert not tr.contact.held
