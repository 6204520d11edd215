"""Setpoints of the mock's own modes: PX4's navigator and flight tasks, simplified.

Each mode produces a PX4 ``trajectory_setpoint`` (position, velocity, acceleration with
NaN for "not set", yaw, yaw rate) that the P-PID cascade
(:mod:`sitl_mock.position_control`) flies, plus ``want_takeoff`` for mc_pos_control's
takeoff handling:

* **Hold** (AUTO.LOITER): brake to a stop, then hold that point and heading; a
  ``DO_REPOSITION`` target is flown to in a straight line at ``MPC_XY_CRUISE``.
* **Takeoff** (AUTO.TAKEOFF): climb over the takeoff point to the command's altitude, at
  least ``MIS_TAKEOFF_ALT`` above the current altitude (a lower one is raised with PX4's
  "Using minimum takeoff altitude" warning), at ``MPC_TKO_SPEED``; done within ``NAV_MC_ALT_RAD``,
  then Hold at the takeoff target (Commander switches the mode).
* **Land** (AUTO.LAND): brake, hold the horizontal position and descend at
  ``MPC_Z_V_AUTO_DN`` above ``MPC_LAND_ALT1``, ``MPC_LAND_SPEED`` below ``MPC_LAND_ALT2``
  (linear in between), down to the ground.
* **Return** (AUTO.RTL): climb to ``RTL_RETURN_ALT`` above home if lower, fly home at
  ``MPC_XY_CRUISE``, descend to ``RTL_DESCEND_ALT`` if higher, wait ``RTL_LAND_DELAY``,
  land. (PX4's cone and rally points are not modelled.)
* **Mission** (AUTO.MISSION): the stored mission (:mod:`sitl_mock.mission`) as PX4's
  navigator (``mission_base.cpp``, ``mission_block.cpp``) and FlightTaskAuto fly it, see
  :class:`MissionFlight`.
* **Position** (POSCTL), **Altitude** (ALTCTL): the pilot's sticks from MANUAL_CONTROL, or
  centred sticks without a joystick (brake and hold). Stabilized/Manual/Acro are flown in
  attitude/rate terms by the vehicle, not here.

Straight moves follow a trapezoidal speed profile (half of ``MPC_ACC_HOR`` /
``MPC_ACC_UP_MAX``) with position, velocity and acceleration feed-forward (PX4 smooths its
auto trajectories with a jerk limit; the trapezoid is the simpler stand-in).

Size: over 600 lines because the modes (:class:`Navigator`) and the mission flown in
AUTO.MISSION (:class:`MissionFlight`, about 340 lines) are one navigator, as PX4's is: the
mission flight holds the navigator and reads its state (hold point and heading, the
cruise speeds), and both produce the same setpoint; each class alone is under 350 lines.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass

from .mission import (
    DO_CHANGE_SPEED,
    NAV_LAND,
    NAV_LOITER_TIME,
    NAV_LOITER_TO_ALT,
    NAV_LOITER_UNLIM,
    NAV_RETURN_TO_LAUNCH,
    NAV_TAKEOFF,
    NAV_WAYPOINT,
    MissionStore,
    StoredItem,
)
from .params import ParamStore
from .px4_defs import PX4Mode

NAN = float("nan")
Vec3 = tuple[float, float, float]
NAN3: Vec3 = (NAN, NAN, NAN)


@dataclass
class TrajectorySetpoint:
    p: Vec3 = NAN3
    v: Vec3 = NAN3
    a: Vec3 = NAN3
    yaw: float = NAN
    yawspeed: float = NAN
    want_takeoff: bool = False


@dataclass
class ManualInput:
    """MANUAL_CONTROL sticks, normalised: pitch/roll/yaw in [-1, 1], throttle in [0, 1]."""

    x: float = 0.0     # pitch stick, forward positive
    y: float = 0.0     # roll stick, right positive
    z: float = 0.5     # throttle, centre 0.5
    r: float = 0.0     # yaw stick
    t: float = -1e9    # vehicle time of the last message, s


class LineMove:
    """Straight move from ``p0`` to ``p1`` with a trapezoidal speed profile."""

    def __init__(self, p0: Vec3, p1: Vec3, v_max: float, a_max: float, t0: float) -> None:
        self.p0, self.p1, self.t0 = p0, p1, t0
        d = (p1[0] - p0[0], p1[1] - p0[1], p1[2] - p0[2])
        self.length = math.sqrt(d[0] ** 2 + d[1] ** 2 + d[2] ** 2)
        self.u = (d[0] / self.length, d[1] / self.length, d[2] / self.length) \
            if self.length > 1e-6 else (0.0, 0.0, 0.0)
        v = max(0.1, v_max)
        a = max(0.1, a_max)
        if self.length < v * v / a:
            v = math.sqrt(self.length * a)
        self.v, self.a = v, a
        self.ta = v / a
        self.duration = (self.length / v + self.ta) if self.length > 1e-6 else 0.0

    def sample(self, t: float) -> tuple[Vec3, Vec3, Vec3, bool]:
        """(position, velocity, acceleration, done) at vehicle time ``t``."""
        tau = t - self.t0
        if tau >= self.duration:
            return self.p1, (0.0, 0.0, 0.0), (0.0, 0.0, 0.0), True
        tau = max(0.0, tau)
        v, a, ta, T = self.v, self.a, self.ta, self.duration
        if tau < ta:
            s, sd, sdd = 0.5 * a * tau * tau, a * tau, a
        elif tau < T - ta:
            s, sd, sdd = 0.5 * a * ta * ta + v * (tau - ta), v, 0.0
        else:
            r = T - tau
            s, sd, sdd = self.length - 0.5 * a * r * r, a * r, -a
        u = self.u
        p = (self.p0[0] + u[0] * s, self.p0[1] + u[1] * s, self.p0[2] + u[2] * s)
        return (p, (u[0] * sd, u[1] * sd, u[2] * sd), (u[0] * sdd, u[1] * sdd, u[2] * sdd),
                False)


class Navigator:
    """Per-mode setpoint generation; ``update`` is called at the position-control rate."""

    def __init__(self, params: ParamStore) -> None:
        self.params = params
        self.mode: PX4Mode | None = None
        self.hold_point: Vec3 | None = None
        self.pending_hold: Vec3 | None = None     # where the next mode starts holding
        self.hold_yaw = NAN
        self.move: LineMove | None = None
        self.takeoff_target: Vec3 | None = None
        self.takeoff_alt_amsl: float | None = None   # from NAV_TAKEOFF param7
        self.takeoff_done = False
        self.rtl_phase = ""
        self.rtl_z = 0.0
        self.rtl_wait_until = 0.0
        self.reposition: Vec3 | None = None
        self.reposition_yaw = NAN
        self.landing = False       # descending to the ground (Land, RTL's last phase)
        self.speed_override: float | None = None   # DO_CHANGE_SPEED
        self.mission: MissionFlight | None = None  # set by the vehicle (it owns the store)
        self.say: Callable[[int, str], None] | None = None   # STATUSTEXT (mavlink_log_*)

    def enter(self, mode: PX4Mode, t: float) -> None:
        """Called on every change of the active mode (nav_state)."""
        self.mode = mode
        self.hold_point, self.pending_hold = self.pending_hold, None
        self.move = None
        self.landing = False
        if mode == PX4Mode.AUTO_TAKEOFF:
            self.takeoff_target = None
            self.takeoff_done = False
        if mode == PX4Mode.AUTO_RTL:
            self.rtl_phase = "start"
        if mode != PX4Mode.AUTO_LOITER:
            self.reposition = None
        if self.mission is not None:
            self.mission.active = False

    # ----------------------------------------------------------------------- helpers

    def text(self, severity: int, message: str) -> None:
        if self.say is not None:
            self.say(severity, message)

    def _cruise(self) -> float:
        return self.speed_override or self.params.get("MPC_XY_CRUISE")

    def _brake_then_hold(self, p: Vec3, v: Vec3, yaw: float, z_hold: float | None = None
                         ) -> TrajectorySetpoint:
        """Zero velocity until (almost) stopped, then hold where it stopped."""
        if self.hold_point is None:
            if math.hypot(v[0], v[1]) > 0.3 or abs(v[2]) > 0.3:
                if math.isnan(self.hold_yaw):
                    self.hold_yaw = yaw
                return TrajectorySetpoint(v=(0.0, 0.0, 0.0), yaw=self.hold_yaw)
            self.hold_point = (p[0], p[1], p[2] if z_hold is None else z_hold)
            self.hold_yaw = yaw if math.isnan(self.hold_yaw) else self.hold_yaw
        return TrajectorySetpoint(p=self.hold_point, v=(0.0, 0.0, 0.0), yaw=self.hold_yaw)

    def _landing_speed(self, alt_above_home: float) -> float:
        hi = self.params.get("MPC_LAND_ALT1")
        lo = self.params.get("MPC_LAND_ALT2")
        v_land = self.params.get("MPC_LAND_SPEED")
        v_fast = self.params.get("MPC_Z_V_AUTO_DN")
        if alt_above_home >= hi:
            return v_fast
        if alt_above_home <= lo or hi <= lo:
            return v_land
        return v_land + (v_fast - v_land) * (alt_above_home - lo) / (hi - lo)

    def _land(self, p: Vec3, v: Vec3, yaw: float, home_z: float) -> TrajectorySetpoint:
        sp = self._brake_then_hold(p, v, yaw)
        if self.hold_point is None:
            return sp
        self.landing = True
        speed = self._landing_speed(home_z - p[2])
        return TrajectorySetpoint(p=(self.hold_point[0], self.hold_point[1], NAN),
                                  v=(0.0, 0.0, speed), yaw=self.hold_yaw)

    def _go(self, target: Vec3, p: Vec3, t: float, horizontal: bool
            ) -> tuple[TrajectorySetpoint, bool]:
        """Fly a straight line to ``target``, started from ``p`` when the move is new."""
        if self.move is None or self.move.p1 != target:
            if horizontal:
                vmax, amax = self._cruise(), self.params.get("MPC_ACC_HOR")
            elif target[2] < p[2]:
                vmax, amax = self.params.get("MPC_Z_V_AUTO_UP"), self.params.get("MPC_ACC_UP_MAX")
            else:
                vmax = self.params.get("MPC_Z_V_AUTO_DN")
                amax = self.params.get("MPC_ACC_DOWN_MAX")
            self.move = LineMove(p, target, vmax, 0.5 * amax, t)
        ps, vs, acc, done = self.move.sample(t)
        return TrajectorySetpoint(p=ps, v=vs, a=acc, yaw=self.hold_yaw), done

    # ------------------------------------------------------------------------ update

    def update(self, t: float, mode: PX4Mode, p: Vec3, v: Vec3, yaw: float, landed: bool,
               home: Vec3 | None, manual: ManualInput | None) -> TrajectorySetpoint | None:
        """The setpoint for ``mode`` (None for modes not flown by the position loop)."""
        if mode != self.mode:
            keep_yaw = self.pending_hold is not None
            self.enter(mode, t)
            if not keep_yaw or math.isnan(self.hold_yaw):
                self.hold_yaw = yaw
        home_z = home[2] if home is not None else 0.0
        if mode == PX4Mode.AUTO_TAKEOFF:
            return self._takeoff(t, p, v, yaw, landed, home_z)
        if mode == PX4Mode.AUTO_MISSION and self.mission is not None:
            sp = self.mission.update(t, p, v, yaw, landed, home_z)
            if sp is not None:
                return sp
        if mode in (PX4Mode.AUTO_LOITER, PX4Mode.AUTO_MISSION):
            if landed:
                return TrajectorySetpoint(yaw=self.hold_yaw)
            if self.reposition is not None:
                sp, done = self._go(self.reposition, p, t, horizontal=True)
                if not math.isnan(self.reposition_yaw):
                    sp.yaw = self.reposition_yaw
                    self.hold_yaw = self.reposition_yaw
                if done:
                    self.hold_point = self.reposition
                    self.reposition = None
                    self.move = None
                return sp
            return self._brake_then_hold(p, v, yaw)
        if mode == PX4Mode.AUTO_LAND:
            if landed:
                return TrajectorySetpoint(yaw=self.hold_yaw)
            return self._land(p, v, yaw, home_z)
        if mode == PX4Mode.AUTO_RTL:
            return self._rtl(t, p, v, yaw, landed, home)
        if mode in (PX4Mode.POSCTL, PX4Mode.POSCTL_ORBIT, PX4Mode.POSCTL_SLOW):
            return self._posctl(p, v, yaw, manual)
        if mode == PX4Mode.ALTCTL:
            return self._altctl(p, v, yaw, manual)
        return None

    def _takeoff(self, t: float, p: Vec3, v: Vec3, yaw: float, landed: bool, home_z: float
                 ) -> TrajectorySetpoint:
        if self.takeoff_target is None:
            # takeoff.cpp Takeoff::set_takeoff_position: at least MIS_TAKEOFF_ALT above
            # the current altitude; a lower requested altitude is raised, with a warning
            mis = self.params.get("MIS_TAKEOFF_ALT")
            z_min = p[2] - mis
            if self.takeoff_alt_amsl is not None and math.isfinite(self.takeoff_alt_amsl):
                z = self._z_from_amsl(self.takeoff_alt_amsl)
                if z > z_min:
                    if z > z_min + 0.1:        # "don't complain if difference < 10cm"
                        self.text(2, f"Using minimum takeoff altitude: {mis:.2f} m")
                    z = z_min
            else:
                z = z_min
                self.text(6, f"Using minimum takeoff altitude: {mis:.2f} m")
            self.takeoff_alt_amsl = None
            if z > p[2]:
                z = p[2]
                self.text(2, "Already higher than takeoff altitude")
            self.takeoff_target = (p[0], p[1], z)
            self.hold_yaw = yaw
        tx, ty, tz = self.takeoff_target
        if abs(p[2] - tz) <= self.params.get("NAV_MC_ALT_RAD") and not landed:
            self.takeoff_done = True
        return TrajectorySetpoint(p=(tx, ty, tz), v=(NAN, NAN, NAN), yaw=self.hold_yaw,
                                  want_takeoff=True)

    # set by the vehicle: converts an AMSL altitude to local z
    _z_from_amsl_fn = None

    def _z_from_amsl(self, alt_amsl: float) -> float:
        fn = self._z_from_amsl_fn
        return fn(alt_amsl) if fn is not None else -alt_amsl

    def _rtl(self, t: float, p: Vec3, v: Vec3, yaw: float, landed: bool, home: Vec3 | None
             ) -> TrajectorySetpoint:
        if landed:
            return TrajectorySetpoint(yaw=self.hold_yaw)
        if home is None:
            return self._land(p, v, yaw, 0.0)
        hx, hy, hz = home
        if self.rtl_phase == "start":
            sp = self._brake_then_hold(p, v, yaw)
            if self.hold_point is None:
                return sp
            self.rtl_phase, self.move = "climb", None
        if self.rtl_phase == "climb":
            assert self.hold_point is not None
            ret_z = hz - self.params.get("RTL_RETURN_ALT")
            if self.move is None and p[2] <= ret_z + 0.3:
                self.rtl_phase = "return"          # already high enough: keep the altitude
                self.rtl_z = p[2]
            else:
                sp, done = self._go((self.hold_point[0], self.hold_point[1], ret_z),
                                    self.hold_point, t, horizontal=False)
                if not done:
                    return sp
                self.rtl_phase, self.move, self.rtl_z = "return", None, ret_z
        if self.rtl_phase == "return":
            sp, done = self._go((hx, hy, self.rtl_z), p, t, horizontal=True)
            if not done:
                return sp
            self.rtl_phase, self.move = "descend", None
        if self.rtl_phase == "descend":
            desc_z = hz - self.params.get("RTL_DESCEND_ALT")
            if self.move is None and self.rtl_z >= desc_z - 0.3:
                done = True
            else:
                sp, done = self._go((hx, hy, desc_z), p, t, horizontal=False)
                if not done:
                    return sp
                self.rtl_z = desc_z
            self.rtl_phase, self.move = "delay", None
            self.rtl_wait_until = t + max(0.0, self.params.get("RTL_LAND_DELAY"))
        if self.rtl_phase == "delay":
            if self.params.get("RTL_LAND_DELAY") < 0.0 or t < self.rtl_wait_until:
                return TrajectorySetpoint(p=(hx, hy, self.rtl_z), v=(0.0, 0.0, 0.0),
                                          yaw=self.hold_yaw)
            self.rtl_phase = "land"
        self.landing = True
        return TrajectorySetpoint(p=(hx, hy, NAN), v=(0.0, 0.0, self._landing_speed(hz - p[2])),
                                  yaw=self.hold_yaw)

    def _posctl(self, p: Vec3, v: Vec3, yaw: float, m: ManualInput | None
                ) -> TrajectorySetpoint:
        if m is None or (abs(m.x) < 0.05 and abs(m.y) < 0.05 and abs(m.z - 0.5) < 0.05
                         and abs(m.r) < 0.05):
            return self._brake_then_hold(p, v, yaw)
        self.hold_point = None
        vmax = self.params.get("MPC_VEL_MANUAL")
        cy, sy = math.cos(yaw), math.sin(yaw)
        vx_b, vy_b = m.x * vmax, m.y * vmax
        vz = -(m.z - 0.5) * 2.0 * (self.params.get("MPC_Z_VEL_MAX_UP") if m.z > 0.5
                                   else self.params.get("MPC_Z_VEL_MAX_DN"))
        self.hold_yaw = yaw
        y_rate = m.r * math.radians(self.params.get("MPC_MAN_Y_MAX"))
        return TrajectorySetpoint(v=(cy * vx_b - sy * vy_b, sy * vx_b + cy * vy_b, vz),
                                  yaw=NAN, yawspeed=y_rate)

    def _altctl(self, p: Vec3, v: Vec3, yaw: float, m: ManualInput | None
                ) -> TrajectorySetpoint:
        mx = my = 0.0
        mz, mr = 0.5, 0.0
        if m is not None:
            mx, my, mz, mr = m.x, m.y, m.z, m.r
        tilt = math.tan(math.radians(self.params.get("MPC_MAN_TILT_MAX"))) * 9.80665
        cy, sy = math.cos(yaw), math.sin(yaw)
        ax, ay = cy * mx * tilt - sy * my * tilt, sy * mx * tilt + cy * my * tilt
        y_rate = mr * math.radians(self.params.get("MPC_MAN_Y_MAX"))
        if abs(mr) < 0.05:
            y_rate = NAN
        else:
            self.hold_yaw = yaw
        if abs(mz - 0.5) < 0.05:
            if self.hold_point is None:
                if abs(v[2]) > 0.3:
                    return TrajectorySetpoint(v=(NAN, NAN, 0.0), a=(ax, ay, NAN),
                                              yaw=self.hold_yaw, yawspeed=y_rate)
                self.hold_point = (NAN, NAN, p[2])
            return TrajectorySetpoint(p=(NAN, NAN, self.hold_point[2]), v=(NAN, NAN, 0.0),
                                      a=(ax, ay, NAN), yaw=self.hold_yaw, yawspeed=y_rate)
        self.hold_point = None
        vz = -(mz - 0.5) * 2.0 * (self.params.get("MPC_Z_VEL_MAX_UP") if mz > 0.5
                                  else self.params.get("MPC_Z_VEL_MAX_DN"))
        return TrajectorySetpoint(v=(NAN, NAN, vz), a=(ax, ay, NAN), yaw=NAN,
                                  yawspeed=mr * math.radians(self.params.get("MPC_MAN_Y_MAX")))


# ------------------------------------------------------------------------------ missions


def max_speed_from_distance(jerk: float, accel: float, distance: float,
                            final_speed: float) -> float:
    """TrajMath.hpp ``computeMaxSpeedFromDistance``: the fastest speed from which a
    constant deceleration ``accel`` (after a 2 accel/jerk delay) reaches ``final_speed``
    within ``distance``."""
    b = 4.0 * accel * accel / jerk
    c = -2.0 * accel * distance - final_speed * final_speed
    return max(0.5 * (-b + math.sqrt(b * b - 4.0 * c)), final_speed)


def max_speed_in_waypoint(alpha: float, accel: float, d: float) -> float:
    """TrajMath.hpp ``computeMaxSpeedInWaypoint``: tangential speed on the circle tangent
    to two legs of length ``d`` meeting at angle ``alpha``."""
    return math.sqrt(max(0.0, accel * d * math.tan(alpha / 2.0)))


#: How far the takeoff setpoint may run above the vehicle while it spools up and lifts
#: off (PX4's takeoff ramp holds the climb back the same way; the mock's own bound)
TAKEOFF_LEAD_M = 1.0

_POSITION_CMDS = (NAV_WAYPOINT, NAV_LOITER_UNLIM, NAV_LOITER_TIME, NAV_LOITER_TO_ALT,
                  NAV_TAKEOFF, NAV_LAND)


class MissionFlight:
    """AUTO.MISSION for a multicopter, as PX4 flies it.

    * Items (``MissionBase::set_mission_items``, ``MissionBlock``): TAKEOFF climbs
      vertically over the current point to the item's altitude, at least ``MIS_TAKEOFF_ALT``
      above the ground (``calculate_takeoff_altitude``), then flies to the item's position
      if it has one further than the acceptance radius; a WAYPOINT / LOITER item first
      gets that vertical takeoff when the mission starts on the ground
      (``do_need_vertical_takeoff``); a waypoint is reached when the vehicle is within its
      acceptance radius (param2, or ``NAV_ACC_RAD`` when 0) horizontally and
      ``NAV_MC_ALT_RAD`` vertically (``is_mission_item_reached_or_completed``), then held
      for its hold time (param1); LOITER_UNLIM holds for ever; LAND flies to the point at
      the current altitude, descends at the Land mode's speeds and is reached on touchdown;
      RETURN_TO_LAUNCH hands over to Return (``issue_command``); DO_CHANGE_SPEED sets the
      cruise speed (param2 > 0); other DO items are passed. After the last item: "Mission
      finished, loitering" (or "..., landed") and Commander switches to Hold.
    * Setpoints (FlightTaskAuto, PositionSmoothing): a reference point runs towards the
      item at up to ``MPC_XY_CRUISE`` (or the changed speed) with ``MPC_ACC_HOR``,
      slowing as ``computeMaxSpeedFromDistance`` (``MPC_JERK_AUTO``) allows to the speed
      it may pass the item at: 0 before a hold, a stop or an altitude change, else the
      cornering speed ``computeMaxSpeedInWaypoint(angle, MPC_XY_TRAJ_P * MPC_ACC_HOR,
      acceptance radius)`` (``computeStartXYSpeedFromWaypoints``); it is pulled back to the
      vehicle when more than ``MPC_XY_ERR_MAX`` ahead. The setpoint is its position,
      velocity and acceleration. Yaw (``MPC_YAW_MODE`` 0, ``_set_heading_from_mode``):
      towards the item while further than the acceptance radius, the item's yaw when it
      has one, turning at most ``MPC_YAWRAUTO_MAX``.

    Departures: PositionSmoothing's jerk-limited S-curve is replaced by an
    acceleration-limited one (its speed limits are PX4's); DO_JUMP, ROI and camera items
    are stored and passed, not acted on; the mission feasibility checks are reduced to
    "has items".
    """

    def __init__(self, nav: Navigator, store: MissionStore) -> None:
        self.nav = nav
        self.store = store
        self.params = nav.params
        self.active = False
        self.gen = -1
        self.seq = -1
        self.phase = ""
        self.takeoff_target: Vec3 | None = None
        self.anchor: Vec3 = NAN3          # where the vehicle was when the item began
        self.last_target: Vec3 | None = None
        self.hold_until = 0.0
        self.ref_p: Vec3 = NAN3
        self.ref_v: Vec3 = (0.0, 0.0, 0.0)
        self.ref_t = 0.0
        self.yaw_sp = NAN
        # set by the vehicle: item -> local NED (None without an origin / home)
        self.item_local = None
        # set by the vehicle: "rtl" (hand over to Return), "finished" (to Hold)
        self.event = None

    # ------------------------------------------------------------------ helpers

    def _p(self, name: str) -> float:
        return self.params.get(name)

    def _item(self, seq: int) -> StoredItem | None:
        items = self.store.items
        return items[seq] if 0 <= seq < len(items) else None

    def _local(self, it: StoredItem) -> Vec3 | None:
        """The item in local NED; a missing latitude/longitude or altitude is where the
        vehicle was when the item began (PX4: "current position")."""
        fn = self.item_local
        loc = fn(it) if fn is not None else None   # type: ignore[operator]
        if loc is None:
            return None
        a = self.anchor
        return (loc[0] if loc[0] == loc[0] else a[0], loc[1] if loc[1] == loc[1] else a[1],
                loc[2] if loc[2] == loc[2] else a[2])

    def _emit(self, what: str) -> None:
        fn = self.event
        if fn is not None:
            fn(what)   # type: ignore[operator]

    def _radius(self, it: StoredItem) -> float:
        r = it.acceptance_radius if it.nav_cmd == NAV_WAYPOINT else 0.0
        return r if r > 1e-3 else self._p("NAV_ACC_RAD")

    def _cruise(self) -> float:
        return self.nav._cruise()

    def _reached(self, seq: int) -> None:
        self.store.reach(seq)

    def _advance(self, t: float, p: Vec3, landed: bool) -> None:
        """The next item, or the end of the mission."""
        self._start(self.seq + 1, t, p, landed)

    def _finish(self, landed: bool) -> None:
        """mission_base.cpp: the end of the mission ("finished" makes Commander switch to
        Hold while flying, at the last setpoint)."""
        self.store.finished = True
        self.phase = "done"
        self.nav.text(6, "Mission finished, landed" if landed
                      else "Mission finished, loitering")
        if not landed:
            self.nav.pending_hold = self.last_target
            self._emit("finished")

    def _takeoff_z(self, z_item: float, p: Vec3, landed: bool, home_z: float) -> float:
        """calculate_takeoff_altitude: at least MIS_TAKEOFF_ALT above ground or home."""
        floor = (p[2] if landed else home_z) - self._p("MIS_TAKEOFF_ALT")
        return min(z_item, floor)

    def _start(self, seq: int, t: float, p: Vec3, landed: bool) -> None:
        """Begin item ``seq``: DO items act and pass at once, as PX4's do."""
        s = self.store
        while True:
            it = self._item(seq)
            if it is None:
                self.seq = seq - 1
                self._finish(landed)
                return
            s.current_seq = seq
            self.seq = seq
            if it.nav_cmd in _POSITION_CMDS:
                self.anchor = p
                self.takeoff_target = None
                loc = self._local(it)
                self.last_target = loc
                break
            if it.nav_cmd == DO_CHANGE_SPEED:
                if math.isfinite(it.params[1]) and it.params[1] > 0:
                    self.nav.speed_override = it.params[1]
            elif it.nav_cmd == NAV_RETURN_TO_LAUNCH:
                self._reached(seq)
                self.phase = "rtl"
                self._emit("rtl")
                return
            self._reached(seq)
            seq += 1
        self.phase = "goto"
        self.hold_until = 0.0
        self.yaw_sp = NAN if not math.isfinite(it.yaw) else it.yaw
        if it.nav_cmd == NAV_TAKEOFF or landed:
            self.phase = "takeoff"
        elif it.nav_cmd == NAV_LAND:
            self.phase = "land_move"

    def _next_position(self) -> Vec3 | None:
        """The following position item when the vehicle may pass the current one
        without stopping (no hold, not a land, next at the same altitude)."""
        it = self._item(self.seq)
        if it is None or it.nav_cmd not in (NAV_WAYPOINT,) or it.time_inside > 0:
            return None
        for k in range(self.seq + 1, self.store.count):
            nxt = self._item(k)
            assert nxt is not None
            if nxt.nav_cmd in _POSITION_CMDS:
                if nxt.nav_cmd not in (NAV_WAYPOINT, NAV_LOITER_TIME, NAV_LOITER_UNLIM):
                    return None
                return self._local(nxt)
            if nxt.nav_cmd not in (DO_CHANGE_SPEED,):
                return None
        return None

    def _ref_step(self, t: float, p: Vec3, v: Vec3, target: Vec3, v_end_xy: float,
                  vmax_xy: float, v_up: float, v_dn: float) -> tuple[Vec3, Vec3, Vec3]:
        dt = min(0.1, max(0.0, t - self.ref_t))
        self.ref_t = t
        if any(x != x for x in self.ref_p):
            self.ref_p, self.ref_v = p, v
        r, rv = self.ref_p, self.ref_v
        ex, ey = r[0] - p[0], r[1] - p[1]
        err_max = self._p("MPC_XY_ERR_MAX")
        e = math.hypot(ex, ey)
        if e > err_max:       # too far ahead of the vehicle: pull back to the limit
            r = (p[0] + ex / e * err_max, p[1] + ey / e * err_max, r[2])
        jerk, acc = self._p("MPC_JERK_AUTO"), self._p("MPC_ACC_HOR")
        dx, dy, dz = target[0] - r[0], target[1] - r[1], target[2] - r[2]
        d = math.hypot(dx, dy)
        if d > 1e-3:
            sp = min(vmax_xy, max_speed_from_distance(jerk, acc, d, v_end_xy))
            if v_end_xy <= 0.0:
                sp = min(sp, d / max(dt, 1e-3))
            wx, wy = dx / d * sp, dy / d * sp
        else:
            wx = wy = 0.0
        a_up, a_dn = self._p("MPC_ACC_UP_MAX"), self._p("MPC_ACC_DOWN_MAX")
        az_lim = a_up if dz < 0 else a_dn
        if abs(dz) > 1e-3:
            vz_max = v_up if dz < 0 else v_dn
            spz = min(vz_max, max_speed_from_distance(jerk, az_lim, abs(dz), 0.0),
                      abs(dz) / max(dt, 1e-3))
            wz = math.copysign(spz, dz)
        else:
            wz = 0.0
        ax, ay = wx - rv[0], wy - rv[1]
        na = math.hypot(ax, ay)
        lim = acc * dt
        if na > lim > 0:
            ax, ay = ax / na * lim, ay / na * lim
        azv = max(-a_up * dt, min(a_dn * dt, wz - rv[2]))
        nv = (rv[0] + ax, rv[1] + ay, rv[2] + azv)
        np_ = (r[0] + 0.5 * (rv[0] + nv[0]) * dt, r[1] + 0.5 * (rv[1] + nv[1]) * dt,
               r[2] + 0.5 * (rv[2] + nv[2]) * dt)
        a = (ax / dt, ay / dt, azv / dt) if dt > 0 else (0.0, 0.0, 0.0)
        self.ref_p, self.ref_v = np_, nv
        return np_, nv, a

    def _yaw(self, t: float, p: Vec3, target: Vec3, radius: float, yaw: float,
             dt: float) -> float:
        want = self.yaw_sp
        if want != want:
            if math.hypot(target[0] - p[0], target[1] - p[1]) > radius \
                    and self.params.get_int("MPC_YAW_MODE") == 0:
                want = math.atan2(target[1] - p[1], target[0] - p[0])
            else:
                want = self.nav.hold_yaw if self.nav.hold_yaw == self.nav.hold_yaw else yaw
        cur = self.nav.hold_yaw if self.nav.hold_yaw == self.nav.hold_yaw else yaw
        err = (want - cur + math.pi) % (2 * math.pi) - math.pi
        step = math.radians(self._p("MPC_YAWRAUTO_MAX")) * dt
        if abs(err) > step:
            err = math.copysign(step, err)
        self.nav.hold_yaw = (cur + err + math.pi) % (2 * math.pi) - math.pi
        return self.nav.hold_yaw

    # ------------------------------------------------------------------- update

    def update(self, t: float, p: Vec3, v: Vec3, yaw: float, landed: bool,
               home_z: float) -> TrajectorySetpoint | None:
        """The setpoint in AUTO.MISSION (None: no valid mission, hold as Hold does)."""
        s = self.store
        if not s.valid:
            return None
        dt = min(0.1, max(0.0, t - self.ref_t)) if self.active else 0.0
        if not self.active or self.gen != s.generation:
            # activation, a new mission or a new current item: from the current item on
            self.active = True
            self.gen = s.generation
            self.ref_p, self.ref_v, self.ref_t = p, v, t
            if s.finished:
                s.current_seq, s.finished = 0, False
            self._start(s.current_seq, t, p, landed)
        if self.phase in ("done", "rtl"):
            return None
        it = self._item(self.seq)
        if it is None:
            return None
        tgt = self._local(it)
        if tgt is None:
            return None
        radius = self._radius(it)
        vup, vdn = self._p("MPC_Z_V_AUTO_UP"), self._p("MPC_Z_V_AUTO_DN")
        alt_rad = self._p("NAV_MC_ALT_RAD")
        if self.phase == "takeoff":
            if self.takeoff_target is None:
                z = self._takeoff_z(tgt[2], p, landed, home_z)
                self.takeoff_target = (p[0], p[1], z)
                if landed:
                    self.ref_p, self.ref_v = p, (0.0, 0.0, 0.0)
            target = self.takeoff_target
            if self.ref_p[2] < p[2] - TAKEOFF_LEAD_M:   # still on the ground, spooling up
                self.ref_p = (self.ref_p[0], self.ref_p[1], p[2] - TAKEOFF_LEAD_M)
                self.ref_v = (self.ref_v[0], self.ref_v[1], max(self.ref_v[2], v[2]))
            ps, vs, acc = self._ref_step(t, p, v, target, 0.0, 0.0,
                                         self._p("MPC_TKO_SPEED"), vdn)
            sp = TrajectorySetpoint(p=(target[0], target[1], ps[2]), v=(0.0, 0.0, vs[2]),
                                    yaw=self._yaw(t, p, p, radius, yaw, dt),
                                    want_takeoff=True)
            if abs(p[2] - target[2]) <= alt_rad and not landed:
                far = math.hypot(tgt[0] - p[0], tgt[1] - p[1]) > radius
                if it.nav_cmd == NAV_TAKEOFF and not far:
                    self._reached(self.seq)
                    self._advance(t, p, landed)
                else:
                    self.phase = "land_move" if it.nav_cmd == NAV_LAND else "goto"
                    if it.nav_cmd == NAV_TAKEOFF:
                        self.yaw_sp = NAN      # "ignore yaw here" (Mission, after takeoff)
            return sp
        if self.phase == "land_move":
            target = (tgt[0], tgt[1], self.anchor[2])     # at the current altitude
            ps, vs, acc = self._ref_step(t, p, v, target, 0.0, self._cruise(), vup, vdn)
            if math.hypot(tgt[0] - p[0], tgt[1] - p[1]) <= radius \
                    and math.hypot(vs[0], vs[1]) < 0.3:
                self.phase = "land"
            return TrajectorySetpoint(p=ps, v=vs, a=acc,
                                      yaw=self._yaw(t, p, target, radius, yaw, dt))
        if self.phase == "land":
            if landed:
                self._reached(self.seq)
                self._advance(t, p, landed)
                return TrajectorySetpoint(yaw=self.nav.hold_yaw)
            self.nav.landing = True
            speed = self.nav._landing_speed(home_z - p[2])
            return TrajectorySetpoint(p=(tgt[0], tgt[1], NAN), v=(0.0, 0.0, speed),
                                      yaw=self.nav.hold_yaw)
        # goto / hold
        if self.phase == "hold":
            if it.nav_cmd != NAV_LOITER_UNLIM and t >= self.hold_until:
                self._reached(self.seq)
                self._advance(t, p, landed)
                return self.update(t, p, v, yaw, landed, home_z)
            ps, vs, acc = self._ref_step(t, p, v, tgt, 0.0, self._cruise(), vup, vdn)
            return TrajectorySetpoint(p=ps, v=vs, a=acc,
                                      yaw=self._yaw(t, p, tgt, radius, yaw, dt))
        nxt = self._next_position()
        v_end = 0.0
        if nxt is not None:
            v_end = self._corner_speed(p, tgt, nxt, radius, alt_rad)
        ps, vs, acc = self._ref_step(t, p, v, tgt, v_end, self._cruise(), vup, vdn)
        sp = TrajectorySetpoint(p=ps, v=vs, a=acc, yaw=self._yaw(t, p, tgt, radius, yaw, dt))
        if math.hypot(tgt[0] - p[0], tgt[1] - p[1]) <= radius \
                and abs(tgt[2] - p[2]) <= alt_rad:
            hold = it.time_inside if it.nav_cmd in (NAV_WAYPOINT, NAV_LOITER_TIME) else 0.0
            if it.nav_cmd == NAV_LOITER_UNLIM or hold > 0:
                self.phase = "hold"
                self.hold_until = t + max(0.0, hold)
                if it.nav_cmd == NAV_LOITER_UNLIM:
                    self._reached(self.seq)
            else:
                self._reached(self.seq)
                self._advance(t, p, landed)
        return sp

    def _corner_speed(self, p: Vec3, tgt: Vec3, nxt: Vec3, radius: float,
                      alt_rad: float) -> float:
        """computeStartXYSpeedFromWaypoints: the speed to pass ``tgt`` at."""
        dn = math.hypot(nxt[0] - tgt[0], nxt[1] - tgt[1])
        if dn < max(radius, 1e-3) or abs(nxt[2] - tgt[2]) >= alt_rad \
                or abs(tgt[2] - p[2]) >= alt_rad:
            return 0.0
        start = self.ref_p if self.ref_p[0] == self.ref_p[0] else p
        ux, uy = tgt[0] - start[0], tgt[1] - start[1]
        n1 = math.hypot(ux, uy)
        if n1 < 1e-6:
            return 0.0
        wx, wy = (tgt[0] - nxt[0]) / dn, (tgt[1] - nxt[1]) / dn
        cosa = max(-1.0, min(1.0, ux / n1 * wx + uy / n1 * wy))
        alpha = min(math.acos(cosa), math.pi - 1e-6)
        acc = self._p("MPC_XY_TRAJ_P") * self._p("MPC_ACC_HOR")
        return min(max_speed_in_waypoint(alpha, acc, radius), self._cruise())
