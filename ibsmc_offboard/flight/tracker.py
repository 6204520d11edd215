"""The tracker: the flight's pure core, one state sample in, one setpoint (or a decision)
and one log row out.

It owns the phase (:class:`Phase`), the estimate guard (estimator resets re-based, not
chased; the telemetry-gap rule), the choice of reference (the trajectory, the descent
that presses onto the ground, the ground idle), the touchdown check and the waypoint
bookkeeping (:mod:`ibsmc_offboard.trajectory.waypoint_book`). It holds no socket, no task
and no clock of its own: every time it reads is the sample's vehicle time, and what it
decides comes back in the :class:`Step` for the runtime (:mod:`.runtime`) to send, log
and carry out. The failsafe rules it consults (tracking error, a refused setpoint) are the pure
:class:`~ibsmc_offboard.failsafe.Supervisor`'s.

    OFF --start_stream--> IDLE --take_off--> TRAJECTORY --reference ended--> DESCENT
    TRAJECTORY/DESCENT --controlled_landing--> DESCENT --touchdown--> GROUND

One position sample takes one route, :meth:`Tracker.step`, the path that flies and the
one the tests drive: :meth:`Tracker.admit` (the estimate guard: the sample admitted is
:attr:`Tracker.estimate`), the supervision of the whole vehicle (the pure
:meth:`~ibsmc_offboard.failsafe.Supervisor.check` on the runtime's view, which reads the
estimate from here), the backlog rule (a process behind its telemetry controls on the
newest sample only), then :meth:`Tracker.control` (rate, reference, setpoint, row,
touchdown). The runtime sends the step's command and carries out its decisions
(:meth:`~.base.FlightBase._enact`).
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass, replace
from enum import Enum
from typing import Any

from ..effectiveness import EffectivenessWatch, HoverThrustWatch
from ..estimate import EstimateGuard, GuardResult
from ..failsafe import EXIT_ABORTED, EXIT_LINK, Action, Decision, Supervisor, VehicleView
from ..flightcontrol import AttitudeSetpoint, Envelope
from ..frames import wrap_pi
from ..ground_contact import GroundContact
from ..impact import ImpactWatch
from ..trajectory import DescentPlan, HoldReference, Trajectory
from ..trajectory.pacing import ReferencePacer, scaled_sample
from ..trajectory.waypoint_book import TRACKING_PHASES, WaypointBook
from ..vehicle import (
    MAV_LANDED_STATE_IN_AIR,
    MAV_LANDED_STATE_ON_GROUND,
    MAV_LANDED_STATE_UNDEFINED,
    AttitudeSample,
    AttitudeTargetSample,
    PositionSample,
)
from .controllers import SETPOINT_COLUMNS, Command, ControlInput, Controller, Reference
from .steps import Admission, Step, yaw_note

Vec3 = tuple[float, float, float]
#: the phases of the log whose rows are tracking (the tracking-error rule, waypoints)
#: A telemetry gap (vehicle time) this close to COM_OF_LOSS_T means PX4 may already have
#: left OFFBOARD (the control runs on telemetry: no sample, no setpoint): the flight stops
#: rather than resume, which would re-engage OFFBOARD by itself (docs/reliability.md C4).
GAP_MARGIN_S = 0.2
#: Below this height (m) over the ground while taking off or landing, and whenever PX4
#: reports the vehicle on the ground, the commanded tilt is limited to MPC_TILTMAX_LND
#: and the north/east integrals are frozen, as PX4's own position controller limits tilt
#: until it is flying (MulticopterPositionControl.cpp: MPC_TILTMAX_LND while the takeoff
#: state is below flight; FlightTaskAuto's land setpoints). 1 m: about a GPS's vertical
#: error, within which the estimate cannot tell a low hover from ground contact.
LAND_TILT_HEIGHT_M = 1.0
TOUCHDOWN_DWELL_S = 0.3         # ON_GROUND this long (vehicle time) = touchdown
PRESS_DEPTH_M = 3.0             # the landing reference may go this far below the ground
#: PX4's defaults of the parameters the tracker reads, when they were not read:
#: COM_OF_LOSS_T (commander_params.c) and MPC_TILTMAX_LND
#: (multicopter_position_control_params.c)
COM_OF_LOSS_T_DEFAULT_S = 1.0
MPC_TILTMAX_LND_DEFAULT_DEG = 12.0
#: While telemetry waits in the inbox, the control skips up to this many samples in a row
#: to control on the newest (the backlog rule, :meth:`Tracker._behind`).
MAX_BEHIND = 25


class Phase(Enum):
    """What the tracker flies (the log's ``phase`` column is finer: the trajectory's own
    takeoff / track / hold, then land, landed, failsafe)."""

    OFF = "off"                    # no setpoint stream yet
    IDLE = "idle"                  # streaming before takeoff: ground idle where it stands
    TRAJECTORY = "trajectory"      # the mission's reference, in vehicle time since t0
    DESCENT = "descent"            # a vertical descent pressing onto the ground
    GROUND = "ground"              # touchdown seen: ground idle (PX4: the descent's end)


@dataclass(frozen=True)
class Sample:
    """One state sample: the position estimate (its ``time_s`` is the vehicle time the
    tracker runs on) and what else the vehicle said last."""

    position: PositionSample
    attitude: AttitudeSample | None
    landed_state: int = MAV_LANDED_STATE_UNDEFINED
    attitude_target: AttitudeTargetSample | None = None
    #: datagrams waiting in the link's inbox when it was taken (0 in lockstep: the
    #: vehicle waits)
    backlog: int = 0

    @property
    def time_s(self) -> float:
        return self.position.time_s


class Tracker:
    """See the module docstring. ``params``: PX4's parameters as read (COM_OF_LOSS_T,
    MPC_TILTMAX_LND), shared with the preflight that fills them in."""

    def __init__(self, supervisor: Supervisor, *, rate_hz: float,
                 params: dict[str, float] | None = None, controller_name: str = "ibsmc",
                 report: Callable[[str], None] | None = None) -> None:
        self.supervisor = supervisor
        self.rate_hz = rate_hz
        self.params = params if params is not None else {}
        self.controller_name = controller_name
        self.controller: Controller | None = None
        self.guard = EstimateGuard()
        self.resets: list[dict[str, float]] = []
        self.phase = Phase.OFF
        self.streaming = False          # setpoints go out (a decision stops them at once)
        self.watch = False              # the failsafe rules are active (streaming began)
        self.stream_start_s = math.nan
        self.last_ctrl_s: float | None = None
        self.t0 = math.nan              # the reference's time zero (vehicle s)
        self.trajectory: Trajectory | None = None
        self.descent: DescentPlan | None = None
        self.descent_speed_m_s = 0.5
        self.envelope = Envelope()
        self.hover_thrust_norm = math.nan
        self.ground_down_m = 0.0
        self.idle_p: Vec3 = (0.0, 0.0, 0.0)
        self.idle_yaw = 0.0
        self.on_ground_since: float | None = None
        self.contact = GroundContact()    # attitude laws: pressing, still -> ground idle
        self.ground_since: float | None = None
        self.seen_airborne = False
        self.waypoints = WaypointBook()
        #: the reference's time-scaling (controllers that pace it: the IB-SMC), else None
        self.pacer: ReferencePacer | None = None
        self.effectiveness = EffectivenessWatch()
        #: the hover-thrust estimate against MPC_THR_MAX (with the pacer), else None
        self.hover_watch: HoverThrustWatch | None = None
        self.impact: ImpactWatch | None = None   # a fall onto the ground (impact.py)
        self._slowed = False
        self._yaw_countered = False      # the IB-SMC's yaw setpoint counters a runaway
        #: the last sample the estimate guard admitted (in the flight's frame), None
        #: before one: what the flight controls on and its failsafe rules judge
        self.estimate: PositionSample | None = None
        self._skipped = 0                 # samples skipped in a row (a backlog)
        self.ticks_skipped = 0
        #: samples refused for their order (not newer than the estimate)
        self.out_of_order = 0

    # ------------------------------------------------------------------ set-up

    def plan(self, trajectory: Trajectory, start: PositionSample, start_yaw_rad: float,
             waypoints: list[tuple[str, float, float, float]], radii: list[float], *,
             envelope: Envelope, controller: Controller, descent_speed_m_s: float,
             hover_thrust_norm: float) -> None:
        """The plan to fly from ``start`` (in PX4's frame: the guard's offset is folded
        in before the plan, a step before the flight is not a frame change to fly in)."""
        self.trajectory = trajectory
        self.ground_down_m = start.p_ned[2]
        self.idle_p = start.p_ned
        self.idle_yaw = start_yaw_rad
        self.waypoints = WaypointBook(waypoints, radii)
        self.envelope = envelope
        self.controller = controller
        self.descent_speed_m_s = float(min(max(descent_speed_m_s, 0.2), 1.0))
        self.hover_thrust_norm = hover_thrust_norm
        self.pacer = ReferencePacer() if getattr(controller, "paces_reference", False) \
            else None
        peak = getattr(trajectory, "peak_accel", None)
        self.hover_watch = None if self.pacer is None or peak is None else HoverThrustWatch(
            hover_thrust_norm, envelope.thrust_max_norm, float(peak()),
            sigma_min=self.pacer.sigma_min)
        self.impact = ImpactWatch.of(hover_thrust_norm, envelope.thrust_max_norm)

    def start_stream(self, tv: float) -> None:
        """OFF -> IDLE: setpoints (ground idle) stream from the sample at ``tv``."""
        self.phase = Phase.IDLE
        self.stream_start_s = tv
        self.last_ctrl_s = None
        self.streaming = True
        self.watch = True

    def take_off(self, tv: float) -> None:
        """IDLE -> TRAJECTORY: armed at the sample ``tv``; the reference starts a control
        period later."""
        self.t0 = tv + 1.0 / self.rate_hz
        self.phase = Phase.TRAJECTORY
        if self.pacer is not None:
            self.pacer.start(self.t0)
        if self.controller is not None:
            self.controller.reset_integral()

    def stop(self) -> None:
        """No more setpoints (a decision, the end of the flight, a reboot)."""
        self.streaming = False

    def controlled_landing(self, pos: PositionSample, yaw: float) -> None:
        """TRAJECTORY or DESCENT -> DESCENT from where the vehicle is (Ctrl-C, low
        battery): a descent at the mission's speed; ``yaw`` the last setpoint's."""
        if self.phase in (Phase.TRAJECTORY, Phase.DESCENT):
            self._start_descent(pos.time_s, HoldReference(pos.time_s, pos.p_ned, yaw=yaw),
                                press=False)

    # ------------------------------------------------------------------ the estimate

    def admit(self, pos: PositionSample, *, engaged: bool) -> Admission:
        """The estimate guard and the telemetry-gap rule on a new sample; ``engaged``:
        OFFBOARD was engaged by this flight (the gap rule applies). First the order: a
        sample not newer than the last one admitted is refused (the telemetry returns
        every sample its clock checks pass, :meth:`~ibsmc_offboard.vehicle.VehicleState.
        update`; the order is judged against what the flight flew on, so the genuine
        samples behind a frame forged ahead, which the guard refuses, are not late)."""
        tv = pos.time_s
        est = self.estimate
        if est is not None and tv <= est.time_s:
            self.out_of_order += 1
            return Admission(None, out_of_order=True)
        last = self.last_ctrl_s
        if self.streaming and last is not None and engaged:
            gap = tv - last
            limit = self.params.get("COM_OF_LOSS_T", COM_OF_LOSS_T_DEFAULT_S) - GAP_MARGIN_S
            if gap >= limit:
                return Admission(None, self._decide(Decision(
                    Action.STOP, f"telemetry gap of {gap:.2f} s (vehicle time) >= "
                    f"COM_OF_LOSS_T - {GAP_MARGIN_S:g} s: PX4's offboard-loss failsafe has "
                    "taken over (or is about to): stopped, not re-engaging", "gap",
                    EXIT_ABORTED)))
        g: GuardResult = self.guard.update(tv, pos.p_ned, pos.v_ned, pos.reset_counter)
        if g.failed and self.watch:
            return Admission(None, self._decide(Decision(
                self.supervisor.config.stale_action, f"position estimate unusable: {g.why}",
                "estimate", EXIT_LINK)))
        if not g.use:
            return Admission(None)
        reset = note = None
        if g.step is not None:
            st = g.step
            reset = {"time_s": tv, "north_m": st[0], "east_m": st[1], "down_m": st[2]}
            self.resets.append(reset)
            note = (f"estimator reset at t={tv:.2f} s ({g.why}): the estimate stepped "
                    f"({st[0]:+.2f}, {st[1]:+.2f}, {st[2]:+.2f}) m; re-based, not chased")
        if any(self.guard.offset):
            pos = replace(pos, p_ned=self.guard.corrected(pos.p_ned))
        return Admission(pos, None, reset, note)

    def fold_offset(self, pos: PositionSample) -> PositionSample:
        """Before the plan: the guard's offset folded back (the flight's frame is PX4's
        until it flies)."""
        if any(self.guard.offset):
            o = self.guard.offset
            pos = replace(pos, p_ned=(pos.p_ned[0] + o[0], pos.p_ned[1] + o[1],
                                      pos.p_ned[2] + o[2]))
            self.guard.offset = (0.0, 0.0, 0.0)
        return pos

    # ------------------------------------------------------------------ the reference

    def reference(self, tv: float) -> tuple[Reference, str, bool, bool]:
        """(reference sample, log phase, integrate allowed, ground idle) at vehicle time
        ``tv``. The trajectory's end starts the descent that presses onto the ground."""
        if self.phase == Phase.TRAJECTORY:
            traj = self.trajectory
            assert traj is not None
            pacer = self.pacer
            tau = tv - self.t0 if pacer is None else pacer.at(tv)
            if tau >= float(traj.duration_s):
                end = traj.sample(float(traj.duration_s))
                self._start_descent(tv, end, press=True)
            else:
                s = traj.sample(tau)
                if pacer is not None:
                    s = scaled_sample(s, pacer.sigma)
                return s, str(s.phase), True, False
        if self.phase == Phase.DESCENT:
            assert self.descent is not None
            ref = self.descent.sample(tv)
            above = self.ground_down_m - float(ref.p[2])
            return ref, "land", above > 0.3, False
        if self.phase == Phase.GROUND:
            if self.controller is not None and self.controller.follows_descent_on_ground \
                    and self.descent is not None:
                return self.descent.sample(tv), "landed", False, False
            return HoldReference(tv, self.idle_p, yaw=self.idle_yaw,
                                 phase="landed"), "landed", False, True
        return HoldReference(tv, self.idle_p, yaw=self.idle_yaw,
                             phase="preflight"), "preflight", False, True

    def _start_descent(self, tv: float, ref: Reference, *, press: bool) -> None:
        p = (float(ref.p[0]), float(ref.p[1]), float(ref.p[2]))
        v0 = max(0.0, float(ref.v[2]))
        speed = max(0.3, min(0.7, v0)) if press else self.descent_speed_m_s
        # keep descending past the planned ground until touchdown is seen: the estimate's
        # ground may be off by the GPS's vertical error (about 1 m on an M8N)
        self.descent = DescentPlan(tv, p, wrap_pi(float(ref.yaw)), self.ground_down_m,
                                   speed_m_s=speed, ramp_s=1.0, v0_down_m_s=v0,
                                   overshoot_m=PRESS_DEPTH_M)
        self.phase = Phase.DESCENT

    # ------------------------------------------------------------------ the control

    def due(self, tv: float) -> float | None:
        """The vehicle-time ``dt`` to control with at ``tv``, or None: too soon after the
        last control (the control rate caps the telemetry's)."""
        period = 1.0 / self.rate_hz
        last = self.last_ctrl_s
        if last is None or tv - last >= 0.75 * period:
            self.last_ctrl_s = tv
            return period if last is None else min(max(tv - last, 1e-3), 0.1)
        return None

    def step(self, sample: Sample, *, engaged: bool = False, view: VehicleView | None = None,
             now_s: float = math.nan) -> Step:
        """One position sample, the whole route (module docstring): :meth:`admit`; with a
        ``view`` (the rules are watched and the runtime is not stalled) the supervision at
        ``now_s`` (the sample's arrival); then, streaming, not behind and the control due,
        :meth:`control`. The step's ``decisions`` come in the order they were taken,
        ``notes`` likewise; ``admission.position`` None: held or refused (the estimate
        stays the last admitted one); ``admission.out_of_order``: refused for its order,
        and nothing else ran (no supervision: a late sample says nothing new)."""
        adm = self.admit(sample.position, engaged=engaged)
        out = Step(admission=adm)
        if adm.out_of_order:
            return out
        if adm.decision is not None:
            out.decisions.append(adm.decision)
        if adm.note is not None:
            out.notes.append(adm.note)
        if adm.position is not None:
            # the estimate is the last one admitted; a held or refused sample is not one:
            # nothing downstream sees it and the estimate's age keeps running
            self.estimate = adm.position
        if view is not None:
            d = self.supervisor.check(view, now_s)
            if d is not None:
                out.decisions.append(self._decide(d))
        if adm.position is None or not self.streaming or self._behind(sample.backlog):
            return out
        dt = self.due(sample.time_s)
        ctl = self.control(replace(sample, position=adm.position), dt) \
            if dt is not None else None
        if ctl is None:
            return out
        ctl.admission = adm
        ctl.decisions[:0] = out.decisions
        ctl.notes[:0] = out.notes
        ctl.controlled = True
        return ctl

    def _behind(self, backlog: int) -> bool:
        """True while newer position samples wait in the link's inbox (``backlog``: the
        flight counts them, :meth:`~.base.FlightBase._newer_positions`; the process fell
        behind the telemetry, e.g. starved of CPU): the control then runs on the newest sample
        only, instead of on each stale one in turn, which added the backlog to the loop
        delay (2.5 s of vehicle time in a soak on a loaded machine, and the vehicle
        diverged). At most :data:`MAX_BEHIND` samples in a row are skipped."""
        if backlog > 0 and self._skipped < MAX_BEHIND:
            self._skipped += 1
            self.ticks_skipped += 1
            return True
        self._skipped = 0
        return False

    def control(self, sample: Sample, dt: float) -> Step | None:
        """One control update on an admitted sample (None: no attitude estimate yet)."""
        pos, att = sample.position, sample.attitude
        if att is None:
            return None
        tv = pos.time_s
        ref, phase, integrate_ok, idle = self.reference(tv)
        airborne = self._airborne(sample) and not self.contact.pressing
        assert self.controller is not None
        idle = self.contact.keep_idle(pos.v_ned[2]) or idle
        low = self._near_ground(sample, phase)
        cmd = self.controller.command(ControlInput(
            ref, pos, att, sample.attitude_target, dt, idle, self.idle_p, self.idle_yaw,
            integrate_ok, airborne, low, self._tilt_land_rad, self.guard.offset))
        why = cmd.check(self.envelope)
        if why is not None:
            return Step(decisions=[self._decide(self.supervisor.setpoint_rejected(why))],
                        phase=phase, refused=True)
        step = self.row(sample, ref, phase, cmd.columns())
        step.command = cmd
        countered = bool(getattr(cmd.setpoint, "yaw_countered", False))
        if countered != self._yaw_countered:
            self._yaw_countered = countered
            step.notes.append(yaw_note(countered, tv - self.t0, att.omega_frd[2]))
        if self.pacer is not None and self.phase == Phase.TRAJECTORY:
            self._pace(step, cmd, dt, airborne, tv, low)
        if self.streaming:
            self._touchdown_check(sample, step)
            self._contact_check(sample, step, cmd)
            self._impact_check(sample, step)
        return step

    def _impact_check(self, sample: Sample, step: Step) -> None:
        """:mod:`ibsmc_offboard.impact` on the path (not its landing), once airborne: a fall
        onto the ground ends in a controlled landing where the vehicle is, any law."""
        on_path = self.phase == Phase.TRAJECTORY and step.phase in TRACKING_PHASES
        why = None if self.impact is None else self.impact.update(
            sample.time_s - self.t0, sample.position.v_ned[2], on_path and self.seen_airborne)
        d = None if why is None else self.supervisor.land_here(why, "impact")
        step.notes.extend([] if why is None else [why])
        step.decisions.extend([] if d is None else [self._decide(d)])

    def _contact_check(self, sample: Sample, step: Step, cmd: Command) -> None:
        """:mod:`ibsmc_offboard.ground_contact`, for the laws sending attitude setpoints."""
        sp, ctl = cmd.setpoint, self.controller
        if isinstance(sp, AttitudeSetpoint) and ctl and not ctl.follows_descent_on_ground:
            note = self.contact.update(sample.time_s - self.t0, sample.position.p_ned,
                                       sample.position.v_ned[2], sp.thrust_norm,
                                       sp.hover_thrust_norm, self._landing(step))
            step.notes.extend([note] if note else [])

    def _pace(self, step: Step, cmd: Command, dt: float, airborne: bool, tv: float,
              low: bool) -> None:
        """Feed the pacer what this command said (saturated in the air, the position
        error) and tell when the path slows down and when it is back to speed. Near the
        ground the tilt limit is MPC_TILTMAX_LND, PX4's on purpose, not the vehicle's:
        there only the thrust limit slows the path (slowed by the tilt limit or the drift
        it lets the wind cause, a takeoff would stay longer where it cannot lean into
        the wind). Only the thrust limit counts toward lost effectiveness, anywhere
        (:mod:`ibsmc_offboard.trajectory.pacing`)."""
        pacer = self.pacer
        assert pacer is not None
        err = math.sqrt(sum(e * e for e in step.error))
        sp = cmd.setpoint
        saturated = airborne and bool(getattr(sp, "saturated", False))
        thrust_limited = airborne and bool(getattr(sp, "thrust_limited", False))
        may_slow = not low or thrust_limited
        was = pacer.degraded
        hw = self.hover_watch
        hte = getattr(getattr(self.controller, "law", None), "hover", None)
        if hw is not None and hte is not None and airborne:
            fit = hw.check(float(hte.value), int(hte.updates))
            if fit is not None:
                pacer.degrade(fit[1], fit[0])
        sigma = pacer.feed(dt, saturated=saturated, error_m=err, may_slow=may_slow,
                           thrust_limited=thrust_limited)
        if pacer.degraded != was:
            new = pacer.degraded[len(was) + 2:] if was else pacer.degraded
            step.notes.append(f"lost effectiveness at t={tv - self.t0:.1f} s: {new}")
        why = self.effectiveness.check(tv, err, pacer.degraded)      # effectiveness.py
        if why is not None and self.streaming:
            d = self.supervisor.land_here(why, "effectiveness")
            if d is not None:
                step.decisions.append(self._decide(d))
        if sigma < 0.9 and not self._slowed:
            self._slowed = True
            step.notes.append(f"path slowed to {sigma:.2f} of its speed at "
                              f"t={tv - self.t0:.1f} s ({'saturated' if saturated else ''}"
                              f"{', ' if saturated and err > pacer.error_slow_m else ''}"
                              f"{f'{err:.2f} m behind' if err > pacer.error_slow_m else ''})")
        elif sigma >= 0.99 * pacer.cap and self._slowed and pacer.cap == 1.0:
            self._slowed = False
            step.notes.append(f"path back to full speed at t={tv - self.t0:.1f} s")

    def row(self, sample: Sample, ref: Reference, phase: str, columns: dict[str, Any]
            ) -> Step:
        """The log row of a sample against ``ref``, and the tracking-error rule."""
        pos, att = sample.position, sample.attitude
        assert att is not None
        p, v = pos.p_ned, pos.v_ned
        pd = (float(ref.p[0]), float(ref.p[1]), float(ref.p[2]))
        row = dict(columns)
        row.update({
            "time_s": pos.time_s, "time_boot_ms": pos.time_boot_ms, "phase": phase,
            "waypoint_index": int(ref.waypoint_index),
            "north_d_m": pd[0], "east_d_m": pd[1], "down_d_m": pd[2],
            "north_m": p[0], "east_m": p[1], "down_m": p[2],
            "vn_d_m_s": float(ref.v[0]), "ve_d_m_s": float(ref.v[1]),
            "vd_d_m_s": float(ref.v[2]),
            "vn_m_s": v[0], "ve_m_s": v[1], "vd_m_s": v[2],
            "an_d_m_s2": float(ref.a[0]), "ae_d_m_s2": float(ref.a[1]),
            "ad_d_m_s2": float(ref.a[2]),
            "roll_rad": att.roll_rad, "pitch_rad": att.pitch_rad, "yaw_rad": att.yaw_rad,
            "controller": self.controller_name,
        })
        err = (pd[0] - p[0], pd[1] - p[1], pd[2] - p[2])
        step = Step(row=row, desired=pd, error=err, phase=phase)
        if phase in TRACKING_PHASES and self.streaming:
            dec = self.supervisor.check_tracking(math.sqrt(err[0] ** 2 + err[1] ** 2
                                                           + err[2] ** 2))
            if dec is not None:
                step.decisions.append(self._decide(dec))
        return step

    def failsafe_row(self, sample: Sample) -> Step | None:
        """The ``failsafe`` row: the latest estimate against the last reference, no
        setpoint (none is sent any more). None before the stream began."""
        pos, att = sample.position, sample.attitude
        if att is None or not math.isfinite(self.stream_start_s):
            return None
        ref = self.reference(pos.time_s)[0] if self.phase != Phase.OFF \
            else HoldReference(pos.time_s, pos.p_ned)
        columns: dict[str, Any] = {k: math.nan for k in SETPOINT_COLUMNS}
        columns.update({"saturated": False, "hover_thrust_norm": self.hover_thrust_norm})
        step = self.row(sample, ref, "failsafe", columns)
        if self.streaming:
            self._touchdown_check(sample, step)
        return step

    def _decide(self, d: Decision) -> Decision:
        """A decision stops the stream at once (but a controlled landing, which flies on)."""
        if d.action != Action.CONTROLLED_LAND:
            self.streaming = False
        return d

    # ------------------------------------------------------------------ the ground

    @property
    def _tilt_land_rad(self) -> float:
        return math.radians(self.params.get("MPC_TILTMAX_LND", MPC_TILTMAX_LND_DEFAULT_DEG))

    def _near_ground(self, sample: Sample, phase: str) -> bool:
        """The touchdown zone (:data:`LAND_TILT_HEIGHT_M`): PX4 says the vehicle is on the
        ground (EXTENDED_SYS_STATE ON_GROUND: its land detector's ``landed``; PX4 sends
        neither ground contact nor maybe-landed over MAVLink), or it is taking off or
        landing less than LAND_TILT_HEIGHT_M above the ground it started from."""
        if sample.landed_state == MAV_LANDED_STATE_ON_GROUND:
            return True
        low = self.ground_down_m - sample.position.p_ned[2] < LAND_TILT_HEIGHT_M
        return low and (self.phase == Phase.DESCENT or phase in ("takeoff", "land"))

    def _airborne(self, sample: Sample) -> bool:
        height = self.ground_down_m - sample.position.p_ned[2]
        if sample.landed_state != MAV_LANDED_STATE_UNDEFINED:
            air = sample.landed_state >= MAV_LANDED_STATE_IN_AIR
        else:
            air = height > 0.15
        if air:
            self.seen_airborne = True
        return air

    def _landing(self, step: Step) -> bool:
        """The descent or the plan's own landing segment, after it was seen airborne."""
        return self.seen_airborne and (self.phase == Phase.DESCENT or (
            self.phase == Phase.TRAJECTORY and step.phase == "land"))

    def _touchdown_check(self, sample: Sample, step: Step) -> None:
        """DESCENT -> GROUND after ON_GROUND (or, with no land detector, at the ground and
        still) for TOUCHDOWN_DWELL_S (the runtime's wall-clock wait is only a backstop)."""
        tv = sample.time_s
        pos = sample.position
        # the trajectory's own landing segment counts too: with a GPS's vertical error the
        # vehicle may touch the ground before the plan does (the estimate 0.8 m above it),
        # and PX4 disarms COM_DISARM_LAND (2 s) after its land detector says landed
        # (Commander::handleAutoDisarm, _auto_disarm_landed): a touchdown seen only when
        # the plan ends came after that disarm, "disarmed in flight" (campaign draw 31)
        if self._landing(step):
            if sample.landed_state != MAV_LANDED_STATE_UNDEFINED:
                down = sample.landed_state == MAV_LANDED_STATE_ON_GROUND
            else:
                down = (abs(pos.p_ned[2] - self.ground_down_m) < 0.15
                        and math.sqrt(sum(c * c for c in pos.v_ned)) < 0.2)
            if not down:
                self.on_ground_since = None
            elif self.on_ground_since is None:
                self.on_ground_since = tv
            elif tv - self.on_ground_since >= TOUCHDOWN_DWELL_S:
                self.phase = Phase.GROUND
                self.ground_since = tv
                self.idle_p = pos.p_ned
                step.notes.append(
                    f"touchdown at t={tv - self.t0:.1f} s "
                    f"({pos.p_ned[0]:.2f}, {pos.p_ned[1]:.2f}, {pos.p_ned[2]:.2f}) m")
