"""AUTO.MISSION for a multicopter: the stored mission (:mod:`sitl_mock.mission`) flown as
PX4's navigator (``mission_base.cpp``, ``mission_block.cpp``) and FlightTaskAuto fly it,
item by item, into the same ``trajectory_setpoint`` the other modes produce
(:mod:`sitl_mock.navigator`); :class:`MissionFlight` says what it does and where it
departs from PX4.

The mission flight holds the navigator and reads and sets its state (the hold point and
heading, the cruise speed a DO_CHANGE_SPEED sets, the landing flag and speed), as PX4's
mission is one of its navigator's modes; the navigator knows it only as the executor it
calls in AUTO.MISSION (:class:`sitl_mock.navigator.MissionExecutor`), so the import runs
one way.
"""

from __future__ import annotations

import math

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
from .navigator import NAN, NAN3, Navigator, TrajectorySetpoint, Vec3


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
        return self.nav.cruise_speed()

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
            speed = self.nav.landing_speed(home_z - p[2])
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
