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
  :class:`sitl_mock.mission_flight.MissionFlight` (the vehicle gives it to the navigator,
  which calls it as its :class:`MissionExecutor`).
* **Position** (POSCTL), **Altitude** (ALTCTL): the pilot's sticks from MANUAL_CONTROL, or
  centred sticks without a joystick (brake and hold). Stabilized/Manual/Acro are flown in
  attitude/rate terms by the vehicle, not here.

Straight moves follow a trapezoidal speed profile (half of ``MPC_ACC_HOR`` /
``MPC_ACC_UP_MAX``) with position, velocity and acceleration feed-forward (PX4 smooths its
auto trajectories with a jerk limit; the trapezoid is the simpler stand-in).
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass
from typing import Protocol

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


class MissionExecutor(Protocol):
    """What the navigator asks of the mission it flies in AUTO.MISSION
    (:class:`sitl_mock.mission_flight.MissionFlight`)."""

    active: bool   # cleared on every mode change: the mission restarts its item

    def update(self, t: float, p: Vec3, v: Vec3, yaw: float, landed: bool,
               home_z: float) -> TrajectorySetpoint | None:
        """The setpoint in AUTO.MISSION (None: no valid mission, hold as Hold does)."""
        ...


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
        self.mission: MissionExecutor | None = None  # set by the vehicle (it owns the store)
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

    def cruise_speed(self) -> float:
        """The horizontal speed of auto moves: DO_CHANGE_SPEED's, else MPC_XY_CRUISE."""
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

    def landing_speed(self, alt_above_home: float) -> float:
        """The descent speed of Land at this height (the module docstring's Land)."""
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
        speed = self.landing_speed(home_z - p[2])
        return TrajectorySetpoint(p=(self.hold_point[0], self.hold_point[1], NAN),
                                  v=(0.0, 0.0, speed), yaw=self.hold_yaw)

    def _go(self, target: Vec3, p: Vec3, t: float, horizontal: bool
            ) -> tuple[TrajectorySetpoint, bool]:
        """Fly a straight line to ``target``, started from ``p`` when the move is new."""
        if self.move is None or self.move.p1 != target:
            if horizontal:
                vmax, amax = self.cruise_speed(), self.params.get("MPC_ACC_HOR")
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
        return TrajectorySetpoint(p=(hx, hy, NAN), v=(0.0, 0.0, self.landing_speed(hz - p[2])),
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

