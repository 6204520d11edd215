"""One simulated PX4 quadrotor: plant, sensors, estimator, PX4's loops, commander.

:meth:`Vehicle.step` advances one physics step (``1 / physics_rate`` s of vehicle time):

* every ``position_rate`` tick (100 Hz): sensors and estimator, battery, land detector,
  Commander's 10 Hz checks, the navigator's setpoint and PX4's P-PID position cascade
  (with ``mc_pos_control``'s takeoff handling);
* every ``control_rate`` tick (250 Hz): attitude P, rate PID, control allocation;
* then the plant (:class:`~sitl_mock.world.World`) with the rotor commands held.

Offboard setpoints enter through :meth:`offboard_attitude`, :meth:`offboard_rates` and
:meth:`offboard_trajectory`; as in PX4 they always count as the offboard signal but are
used by the controllers only while the active mode is OFFBOARD (PX4 mavlink_receiver.cpp,
offboard setpoint handlers).

Reboots (docs/reliability.md E3): :meth:`power_off` stops the autopilot (its outputs go to zero at
once; the airframe flies on under the plant's dynamics alone, rotors spinning down) and
:meth:`boot` starts it again as at power-up: Commander, navigator, estimator and
controllers new (disarmed, Hold, no origin), parameters kept (PX4 stores them). ``t``
stays the simulation's clock (continuous, what faults, the truth CSV and the control
channel use); the autopilot's own clock, which its messages carry, is :attr:`time_boot`
(``t - boot_t``: back to 0 at every boot).
"""

from __future__ import annotations

import math
from collections import deque
from dataclasses import dataclass, replace

from ibsmc_offboard.errors import UsageError

from .airframe import Airframe
from .commander import Commander
from .config import SimConfig
from .control import Allocator, AttitudeControl, RateControl
from .geo import euler_to_quat, quat_to_euler
from .land_detector import LandDetector
from .mission import MissionStore, StoredItem
from .mission_flight import MissionFlight
from .navigator import NAN, ManualInput, Navigator, TrajectorySetpoint
from .params import ParamStore, default_params
from .position_control import PositionModule, PositionParams
from .px4_defs import PX4Mode
from .sensors import Battery, Sensors
from .world import NoiseStreams, WindConfig, World

Vec3 = tuple[float, float, float]
Quat = tuple[float, float, float, float]
NAN3: Vec3 = (NAN, NAN, NAN)

_TAKEOFF_STATES = ("disarmed", "spoolup", "ready", "rampup", "flight")


@dataclass
class OffboardSetpoint:
    """The last setpoint published while in OFFBOARD (PX4's uORB setpoint topics)."""

    kind: str                   # "attitude" | "rates" | "trajectory"
    t: float
    q: Quat = (1.0, 0.0, 0.0, 0.0)
    thrust: float = 0.0         # collective, normalised 0..1
    rates: Vec3 = NAN3          # rad/s, NaN = no correction on that axis
    yawspeed: float = NAN       # rad/s, world z feed-forward
    p: Vec3 = NAN3
    v: Vec3 = NAN3
    a: Vec3 = NAN3
    yaw: float = NAN


@dataclass
class PositionTarget:
    """What POSITION_TARGET_LOCAL_NED reports (vehicle_local_position_setpoint)."""

    t: float
    p: Vec3
    v: Vec3
    a: Vec3
    yaw: float
    yawspeed: float


def yaw_of(q: Quat) -> float:
    """Heading (rad) of an attitude quaternion (ZYX yaw)."""
    return quat_to_euler(q)[2]


class Vehicle:
    """The whole simulated autopilot and airframe, stepped in vehicle time."""

    def __init__(self, cfg: SimConfig, airframe: Airframe, streams: NoiseStreams) -> None:
        self.cfg = cfg
        self.airframe = airframe
        self.dt = 1.0 / cfg.physics_rate_hz
        self.k_ctrl = max(1, round(cfg.physics_rate_hz / cfg.control_rate_hz))
        self.k_pos = max(1, round(cfg.physics_rate_hz / cfg.position_rate_hz))
        self.dt_ctrl = self.k_ctrl * self.dt
        self.dt_pos = self.k_pos * self.dt
        self.k_commander = max(1, round(0.1 / self.dt_pos))       # 10 Hz checks
        self.g = airframe.gravity_m_s2
        self.params = ParamStore(default_params(cfg.system_id, airframe.hover_thrust_norm))
        for name, value in cfg.params.items():
            if name not in self.params:
                raise UsageError(f"--param {name}: no such parameter in the mock")
            self.params.set(name, value)
        wind = WindConfig(cfg.wind_ned_m_s, cfg.gust_sigma_m_s)
        # --mass-scale: the plant carries a payload the autopilot does not know of (its
        # MPC_THR_HOVER default and allocation stay the airframe's)
        plant = airframe if cfg.mass_scale == 1.0 else \
            replace(airframe, mass_kg=airframe.mass_kg * cfg.mass_scale)
        self.world = World(plant, self.dt, streams, wind, cfg.paper_disturbances,
                           yaw0=math.radians(cfg.yaw_deg))
        self.sensors = Sensors(cfg.home[0], cfg.home[1], cfg.home[2], streams,
                               gps_noise=cfg.gps_noise, gps_rate_hz=cfg.gps_rate_hz,
                               gps_profile=cfg.gps_profile)
        self.battery = Battery()
        self.att = AttitudeControl()
        self.rate = RateControl()
        self.rate.filter_sample_rate_hz = 1.0 / self.dt_ctrl   # the gyro rate
        self.alloc = Allocator(airframe)
        self.pos = PositionModule()
        #: the stored mission (PX4's dataman: kept across reboots)
        self.missions = MissionStore()
        self.nav = Navigator(self.params)
        self._attach_nav()
        self.commander = Commander(self)
        self.params.on_change(self._param_changed)
        self._apply_params()

        self.t = 0.0
        self.steps = 0
        self._slow_ticks = 0
        self.landed = True
        self.ground_contact = True
        self.land_detector = LandDetector()
        self.takeoff_state = "disarmed"
        self._ramp = 0.0
        self.manual = ManualInput()
        # controller setpoints
        self.control = "off"           # "off" | "attitude" | "rates"
        self.att_q_sp: Quat = (1.0, 0.0, 0.0, 0.0)
        self.thrust_sp = 0.0
        self.yawrate_ff = NAN
        self.rate_sp_ob: Vec3 = NAN3
        self.rate_sp: Vec3 = (0.0, 0.0, 0.0)
        self.att_sp_t = -1.0           # when the attitude setpoint last changed
        self.ob_sp: OffboardSetpoint | None = None
        self.pos_target: PositionTarget | None = None
        self._stab_yaw = math.radians(cfg.yaw_deg)
        self.u = [0.0, 0.0, 0.0, 0.0]
        self.omega_cmd: tuple[float, float, float, float] = (0.0, 0.0, 0.0, 0.0)
        self.ever_offboard = False
        self.first_offboard_t: float | None = None
        # nav_state changes for the control channel's status: (t, mode, failsafe active,
        # the last offboard setpoint's time) -- what the offboard-loss reaction is timed by
        self.nav_events: deque[tuple[float, str, bool, float]] = deque(maxlen=256)
        # the autopilot's power: off between a reset and the next boot (docs/reliability.md E3)
        self.powered = True
        self.boot_t = 0.0              # simulation time of the current boot
        self.boots = 1                 # boots so far, this one included

    @property
    def time_boot(self) -> float:
        """The autopilot's clock (s since its current boot): ``time_boot_ms / 1000``."""
        return self.t - self.boot_t

    # ------------------------------------------------------------------- reboot

    def power_off(self) -> None:
        """The autopilot stops (reset, brown-out, commanded reboot): no more control
        outputs from now on; the airframe is left to the plant's dynamics. Nothing is
        armed any more (the truth CSV and the status say so); the rest of the dead
        autopilot's state is replaced at :meth:`boot`."""
        self.powered = False
        self.commander.armed = False
        self.control = "off"
        self.thrust_sp = 0.0
        self.u = [0.0, 0.0, 0.0, 0.0]
        self.omega_cmd = (0.0, 0.0, 0.0, 0.0)

    def boot(self) -> None:
        """The autopilot starts again at simulation time ``t``, as at power-up.

        New: Commander (disarmed, Hold, no home, not terminated), navigator, estimator (no
        attitude for 0.5 s, no GPS fix for 2 s, then a new local origin where the vehicle
        now is), controllers and every setpoint. Kept: the parameters (PX4 stores them),
        and what is not the autopilot: the airframe and its state (the world), the
        battery, the pilot's sticks, the GPS receiver's errors and sky (glitch, loss,
        drift), and the mock's own bookkeeping (nav_events, the first arming and OFFBOARD
        the fault anchors use).
        """
        t = self.t
        cfg = self.cfg
        old_sensors, old_commander = self.sensors, self.commander
        s = Sensors(cfg.home[0], cfg.home[1], cfg.home[2], self.world.streams,
                    gps_noise=cfg.gps_noise, gps_rate_hz=cfg.gps_rate_hz,
                    gps_profile=cfg.gps_profile, warmup_s=t + 2.0, attitude_init_s=t + 0.5)
        # the GPS receiver and the sky it sees are not the autopilot's: a glitch or an
        # outage in progress, and the receiver's slowly drifting error, go on
        for name in ("glitch", "_glitch_until", "_glitch_fixes", "_gps_off_from",
                     "_gps_off_until", "_gm"):
            if hasattr(old_sensors, name):
                setattr(s, name, getattr(old_sensors, name))
        s._next_fix = t
        self.sensors = s
        self.att = AttitudeControl()
        self.rate = RateControl()
        self.rate.filter_sample_rate_hz = 1.0 / self.dt_ctrl   # the gyro rate
        self.alloc = Allocator(self.airframe)
        self.pos = PositionModule()
        self.nav = Navigator(self.params)
        self._attach_nav()
        self.commander = Commander(self)
        self.commander.on_statustext = old_commander.on_statustext
        self._apply_params()
        self.boot_t = t
        self.boots += 1
        self.powered = True
        self._slow_ticks = 0
        self.land_detector.reset(t, self.world.on_ground)
        self.landed = True
        self.ground_contact = self.world.on_ground
        self.takeoff_state = "disarmed"
        self._ramp = 0.0
        self.control = "off"
        self.att_q_sp = (1.0, 0.0, 0.0, 0.0)
        self.thrust_sp = 0.0
        self.yawrate_ff = NAN
        self.rate_sp_ob = NAN3
        self.rate_sp = (0.0, 0.0, 0.0)
        self.att_sp_t = -1.0
        self.ob_sp = None
        self.pos_target = None
        x = self.world.x
        self._stab_yaw = yaw_of((x[6], x[7], x[8], x[9]))
        self.u = [0.0, 0.0, 0.0, 0.0]
        self.omega_cmd = (0.0, 0.0, 0.0, 0.0)
        c = self.commander
        self.nav_events.append((t, c.nav_state.px4_name, False, c.offboard.t))

    # ------------------------------------------------------------------- params

    def _param_changed(self, name: str, value: float) -> None:
        if name == "MPC_THR_HOVER":
            self.pos.set_hover_thrust(value)
        self._apply_params()

    def _apply_params(self) -> None:
        p = self.params.get
        self.att.set_gains(p("MC_ROLL_P"), p("MC_PITCH_P"), p("MC_YAW_P"), p("MC_YAW_WEIGHT"),
                           (p("MC_ROLLRATE_MAX"), p("MC_PITCHRATE_MAX"), p("MC_YAWRATE_MAX")))
        self.rate.set_gains(
            (p("MC_ROLLRATE_P"), p("MC_PITCHRATE_P"), p("MC_YAWRATE_P")),
            (p("MC_ROLLRATE_I"), p("MC_PITCHRATE_I"), p("MC_YAWRATE_I")),
            (p("MC_ROLLRATE_D"), p("MC_PITCHRATE_D"), p("MC_YAWRATE_D")),
            (p("MC_ROLLRATE_FF"), p("MC_PITCHRATE_FF"), p("MC_YAWRATE_FF")),
            (p("MC_ROLLRATE_K"), p("MC_PITCHRATE_K"), p("MC_YAWRATE_K")),
            (p("MC_RR_INT_LIM"), p("MC_PR_INT_LIM"), p("MC_YR_INT_LIM")),
            p("MC_YAW_TQ_CUTOFF"))
        try:
            pp = PositionParams(
                xy_p=p("MPC_XY_P"), z_p=p("MPC_Z_P"), xy_vel_p=p("MPC_XY_VEL_P_ACC"),
                xy_vel_i=p("MPC_XY_VEL_I_ACC"), xy_vel_d=p("MPC_XY_VEL_D_ACC"),
                z_vel_p=p("MPC_Z_VEL_P_ACC"), z_vel_i=p("MPC_Z_VEL_I_ACC"),
                z_vel_d=p("MPC_Z_VEL_D_ACC"), xy_vel_max=p("MPC_XY_VEL_MAX"),
                z_vel_max_up=p("MPC_Z_VEL_MAX_UP"), z_vel_max_dn=p("MPC_Z_VEL_MAX_DN"),
                tilt_max_rad=math.radians(min(89.0, p("MPC_TILTMAX_AIR"))),
                thr_min=p("MPC_THR_MIN"),
                thr_max=p("MPC_THR_MAX"), thr_hover=p("MPC_THR_HOVER"),
                thr_xy_margin=p("MPC_THR_XY_MARG"), veld_lp_hz=p("MPC_VELD_LP"),
                acc_decouple=self.params.get_int("MPC_ACC_DECOUPLE") != 0)
        except ValueError:
            return      # an inconsistent set (e.g. THR_MIN >= THR_MAX): keep the last good one
        self.pos.params = pp
        s = self.sensors
        s.req_eph, s.req_epv = p("EKF2_REQ_EPH"), p("EKF2_REQ_EPV")
        s.req_nsats = self.params.get_int("EKF2_REQ_NSATS")
        s.req_gps_h_s = p("EKF2_REQ_GPS_H")

    def _attach_nav(self) -> None:
        nav = self.nav
        nav._z_from_amsl_fn = self._z_from_amsl  # type: ignore[assignment]
        nav.say = lambda sev, text: self.commander.text(sev, text)
        nav.mission = MissionFlight(nav, self.missions)
        nav.mission.item_local = self._item_local   # type: ignore[assignment]
        nav.mission.event = self._mission_event     # type: ignore[assignment]

    def _item_local(self, it: StoredItem) -> Vec3 | None:
        """A stored mission item in local NED (NaN where the item leaves it open)."""
        origin = self.sensors.origin
        if origin is None:
            return None
        alt = it.altitude
        if it.altitude_is_relative:
            home = self.commander.home
            if home is None:
                return None
            alt = alt + home.alt
        if math.isfinite(it.lat) and math.isfinite(it.lon) and (it.lat, it.lon) != (0, 0):
            x, y, _ = self.sensors.global_to_local(it.lat, it.lon, 0.0)
        else:
            x = y = NAN
        return (x, y, -(alt - origin[2]) if math.isfinite(alt) else NAN)

    def _mission_event(self, what: str) -> None:
        """The mission hands over: to Return (an RTL item; MissionBlock::issue_command), or
        to Hold when it is finished in the air (Commander: mission_result.finished)."""
        c = self.commander
        if what == "rtl":
            c.request_mode(PX4Mode.AUTO_RTL, self.t, force=True)
        elif what == "finished" and c.user_mode == PX4Mode.AUTO_MISSION:
            c.request_mode(PX4Mode.AUTO_LOITER, self.t, force=True)

    def _z_from_amsl(self, alt_amsl: float) -> float:
        origin = self.sensors.origin
        return -(alt_amsl - origin[2]) if origin is not None else -alt_amsl

    # ------------------------------------------------------------------ queries

    def yaw_estimate(self) -> float:
        return yaw_of(self.sensors.out.q)

    def manual_present(self, t: float) -> bool:
        return t - self.manual.t < self.params.get("COM_RC_LOSS_T")

    @property
    def thrust_n(self) -> float:
        kt = self.airframe.thrust_coeff_n_s2
        r = self.world.rotor_speeds
        return kt * sum((r[0] * r[0], r[1] * r[1], r[2] * r[2], r[3] * r[3]))

    # ------------------------------------------------------------------- events

    def on_arm(self, t: float) -> None:
        self.takeoff_state = "spoolup"
        self._ramp = 0.0
        self.rate.reset()
        self.pos.reset()
        self._stab_yaw = self.yaw_estimate()

    def on_disarm(self, t: float) -> None:
        self.takeoff_state = "disarmed"
        self.control = "off"
        self.thrust_sp = 0.0
        self.rate.reset()

    def on_nav_state(self, mode: PX4Mode, t: float) -> None:
        # setpoints reach the controllers only once in OFFBOARD: a new mode starts afresh
        self.ob_sp = None
        self.nav_events.append((t, mode.px4_name, self.commander.failsafe_active,
                                self.commander.offboard.t))
        if mode == PX4Mode.OFFBOARD and not self.ever_offboard:
            self.ever_offboard = True
            self.first_offboard_t = t
            if self.world.paper is not None:
                self.world.paper_t0 = t          # the paper's experiment clock starts
        if mode in (PX4Mode.STABILIZED, PX4Mode.MANUAL, PX4Mode.ACRO):
            self._stab_yaw = self.yaw_estimate()

    # ------------------------------------------------------------ offboard input

    def offboard_attitude(self, t: float, q: Quat, thrust: float, yawspeed: float,
                          rates: Vec3 | None = None) -> None:
        """SET_ATTITUDE_TARGET with the attitude used (``rates`` also set: PX4's race)."""
        self.commander.offboard_setpoint(t, attitude=True, body_rate=rates is not None)
        if self.commander.nav_state == PX4Mode.OFFBOARD:
            self.ob_sp = OffboardSetpoint("attitude", t, q=q, thrust=thrust, yawspeed=yawspeed)
            self.control = "attitude"
            self.att_q_sp, self.thrust_sp, self.yawrate_ff = q, thrust, yawspeed
            self.att_sp_t = t

    def offboard_rates(self, t: float, rates: Vec3, thrust: float) -> None:
        self.commander.offboard_setpoint(t, body_rate=True)
        if self.commander.nav_state == PX4Mode.OFFBOARD:
            self.ob_sp = OffboardSetpoint("rates", t, rates=rates, thrust=thrust)
            self.control = "rates"
            self.rate_sp_ob, self.thrust_sp = rates, thrust
            self.att_sp_t = t

    def offboard_trajectory(self, t: float, p: Vec3, v: Vec3, a: Vec3, yaw: float,
                            yawspeed: float) -> None:
        has = (not all(x != x for x in p), not all(x != x for x in v),
               not all(x != x for x in a))
        self.commander.offboard_setpoint(t, position=has[0], velocity=has[1],
                                         acceleration=has[2])
        if self.commander.nav_state == PX4Mode.OFFBOARD:
            self.ob_sp = OffboardSetpoint("trajectory", t, p=p, v=v, a=a, yaw=yaw,
                                          yawspeed=yawspeed)

    def manual_control(self, t: float, x: float, y: float, z: float, r: float) -> None:
        """MANUAL_CONTROL (normalised sticks): makes manual control present."""
        self.manual = ManualInput(x, y, z, r, t)

    # ---------------------------------------------------------------------- step

    def step(self) -> None:
        """One physics step."""
        k = self.steps
        if self.powered:
            if k % self.k_pos == 0:
                self._slow(self.t)
            if k % self.k_ctrl == 0:
                self._inner()
        self.world.step(self.omega_cmd, self.t)
        self.steps = k + 1
        self.t = self.steps * self.dt

    def _slow(self, t: float) -> None:
        x = self.world.x
        self.sensors.update(t, self.dt_pos, (x[0], x[1], x[2]), (x[3], x[4], x[5]),
                            (x[6], x[7], x[8], x[9]), (x[10], x[11], x[12]),
                            self.world.accel_ned, self.g)
        armed = self.commander.armed
        self.battery.update(self.dt_pos, self.thrust_n, armed)
        # PX4's land detector (sitl_mock/land_detector.py: contact and low throttle)
        ld = self.land_detector
        self.landed = ld.update(t, on_ground=self.world.on_ground, armed=armed,
                                thrust_sp=self.thrust_sp, param=self.params.get,
                                climb_rate_control=self._climb_rate_control(),
                                tilt_rate_rad_s=math.hypot(x[10], x[11]))
        self.ground_contact = ld.ground_contact
        self._slow_ticks += 1
        if self._slow_ticks % self.k_commander == 0:
            self.commander.update(t)
        self._setpoints(t)

    def _climb_rate_control(self) -> bool:
        """PX4's ``vehicle_control_mode.flag_control_climb_rate_enabled``
        (``mode_util::getVehicleControlMode``, src/modules/commander/ModeUtil/
        control_mode.cpp): on in ALTCTL, POSCTL (and orbit), the AUTO modes, and in
        OFFBOARD with a position or velocity setpoint (rates, attitude or acceleration
        only: off); off in MANUAL, STAB, ACRO and TERMINATION."""
        mode = self.commander.nav_state
        if mode == PX4Mode.OFFBOARD:
            sp = self.ob_sp
            return sp is not None and sp.kind == "trajectory" and (
                any(x == x for x in sp.p) or any(x == x for x in sp.v))
        return mode not in (PX4Mode.MANUAL, PX4Mode.STABILIZED, PX4Mode.ACRO,
                            PX4Mode.TERMINATION)

    # ---------------------------------------------------------------- setpoints

    def _setpoints(self, t: float) -> None:
        c = self.commander
        mode = c.nav_state
        if not c.armed or c.terminated or mode == PX4Mode.TERMINATION:
            self.control = "off"
            return
        est = self.sensors.out
        if mode == PX4Mode.OFFBOARD:
            sp = self.ob_sp
            if sp is None or sp.kind != "trajectory":
                self._update_takeoff(t, want_takeoff=False, skip=True)
                if self.control == "off":
                    self.control = "attitude"
                return
            recent = t - sp.t < 1.0
            want = recent and ((sp.p[2] == sp.p[2] and sp.p[2] < est.p[2])
                               or (sp.v[2] == sp.v[2] and sp.v[2] < 0.0)
                               or (sp.a[2] == sp.a[2] and sp.a[2] < 0.0))
            p = self.params.get
            tsp = TrajectorySetpoint(sp.p, sp.v, sp.a, sp.yaw, sp.yawspeed, want)
            self._fly(t, tsp, p("MPC_Z_VEL_MAX_UP"), p("MPC_Z_VEL_MAX_DN"))
            return
        if mode in (PX4Mode.STABILIZED, PX4Mode.MANUAL, PX4Mode.ACRO):
            self._manual_attitude(t, mode)
            return
        tsp_nav = self.nav.update(t, mode, est.p, est.v, yaw_of(est.q), self.landed,
                                  self._home_local(), self.manual
                                  if self.manual_present(t) else None)
        if tsp_nav is None:
            tsp_nav = TrajectorySetpoint(v=(0.0, 0.0, 0.0), yaw=yaw_of(est.q))
        p = self.params.get
        if mode == PX4Mode.AUTO_TAKEOFF:
            up, dn = p("MPC_TKO_SPEED"), p("MPC_Z_V_AUTO_DN")
        elif mode in (PX4Mode.POSCTL, PX4Mode.ALTCTL, PX4Mode.POSCTL_SLOW):
            up, dn = p("MPC_Z_VEL_MAX_UP"), p("MPC_Z_VEL_MAX_DN")
        else:
            up, dn = p("MPC_Z_V_AUTO_UP"), p("MPC_Z_V_AUTO_DN")
            if not tsp_nav.want_takeoff:
                tsp_nav.want_takeoff = self._check_takeoff(tsp_nav, est.p[2])
        if mode in (PX4Mode.POSCTL, PX4Mode.ALTCTL):
            tsp_nav.want_takeoff = self._check_takeoff(tsp_nav, est.p[2])
        self._fly(t, tsp_nav, up, dn)

    def _home_local(self) -> Vec3 | None:
        h = self.commander.home
        return (h.x, h.y, h.z) if h is not None else None

    @staticmethod
    def _check_takeoff(sp: TrajectorySetpoint, z: float) -> bool:
        """PX4 ``FlightTask::_checkTakeoff``: a setpoint 0.2 m above, or climbing > 0.3 m/s."""
        pz, vz = sp.p[2], sp.v[2]
        return (pz == pz and pz < z - 0.2) or (vz == vz and vz < -0.3)

    def _update_takeoff(self, t: float, want_takeoff: bool, skip: bool) -> None:
        """mc_pos_control's TakeoffHandling state machine."""
        c = self.commander
        s = self.takeoff_state
        if not c.armed:
            self.takeoff_state = "disarmed"
            return
        if s == "disarmed":
            s = "spoolup"
        if s == "spoolup" and t - c.armed_at >= self.params.get("COM_SPOOLUP_TIME"):
            s = "ready"
        if s == "ready" and want_takeoff:
            s = "rampup"
            self._ramp = 0.0
        if s == "rampup" and self._ramp >= 1.0:
            s = "flight"
        if s == "flight" and self.landed:
            s = "ready"
        if skip:
            s = "flight"
        self.takeoff_state = s

    def _fly(self, t: float, tsp: TrajectorySetpoint, speed_up: float, speed_dn: float
             ) -> None:
        """Run PX4's position cascade on a trajectory setpoint, with takeoff handling."""
        est = self.sensors.out
        self._update_takeoff(t, tsp.want_takeoff, skip=False)
        state = self.takeoff_state
        p = self.params.get
        if state == "rampup":
            ramp_t = p("MPC_TKO_RAMP_T")
            self._ramp = 1.0 if ramp_t <= self.dt_pos else self._ramp + self.dt_pos / ramp_t
            up = speed_up * min(1.0, self._ramp)
            if tsp.v[2] == tsp.v[2]:
                tsp = replace(tsp, a=(tsp.a[0], tsp.a[1], NAN))
        elif state == "flight":
            up = speed_up
        else:
            up = 0.0
        flying = state == "flight"
        # not taken off yet, or down on the ground while not asked to climb: no thrust
        # (mc_pos_control: "not_taken_off || flying_but_ground_contact")
        if state in ("disarmed", "spoolup", "ready") or (
                flying and self.ground_contact and not self._check_takeoff(tsp, est.p[2])):
            tsp = TrajectorySetpoint(a=(0.0, 0.0, 100.0), yaw=tsp.yaw)
            self.pos.reset()
        tilt = p("MPC_TILTMAX_AIR") if flying else p("MPC_TILTMAX_LND")
        yaw = yaw_of(est.q)
        self.pos.update(self.dt_pos, est.p, est.v, tsp.p, tsp.v, tsp.a, tsp.yaw, yaw=yaw,
                        thr_min=p("MPC_THR_MIN") if flying else 0.0,
                        tilt_max_rad=math.radians(min(89.0, tilt)), vel_max_up=up,
                        vel_max_dn=speed_dn)
        out = self.pos.last
        assert out is not None
        self.control = "attitude"
        self.att_q_sp, self.thrust_sp = out.q_d, out.thrust_norm
        self.yawrate_ff = tsp.yawspeed
        self.att_sp_t = t
        self.pos_target = PositionTarget(t, tsp.p, out.v_sp, out.a_ned, out.yaw_sp,
                                         tsp.yawspeed)

    def _manual_attitude(self, t: float, mode: PX4Mode) -> None:
        """Stabilized/Manual/Acro from the sticks (centred without a joystick)."""
        m = self.manual if self.manual_present(t) else ManualInput()
        p = self.params.get
        hover = p("MPC_THR_HOVER")
        z = min(1.0, max(0.0, m.z))
        thr_min = 0.08                                  # MPC_MANTHR_MIN
        thrust = thr_min + (hover - thr_min) * 2.0 * z if z < 0.5 \
            else hover + (p("MPC_THR_MAX") - hover) * (2.0 * z - 1.0)
        self._update_takeoff(t, want_takeoff=False, skip=True)
        if mode == PX4Mode.ACRO:
            r = math.radians(100.0)                     # MC_ACRO_R_MAX / P_MAX / Y_MAX
            self.control = "rates"
            self.rate_sp_ob = (m.y * r, m.x * r, m.r * r)
            self.thrust_sp = thrust
            return
        tilt = math.radians(p("MPC_MAN_TILT_MAX"))
        self._stab_yaw += m.r * math.radians(p("MPC_MAN_Y_MAX")) * self.dt_pos
        self.control = "attitude"
        self.att_q_sp = euler_to_quat(m.y * tilt, -m.x * tilt, self._stab_yaw)
        self.thrust_sp = thrust
        self.yawrate_ff = NAN
        self.att_sp_t = t

    # ------------------------------------------------------------------- inner

    def _inner(self) -> None:
        c = self.commander
        if not c.armed or c.terminated or self.control == "off":
            if self.u[0] or self.u[1] or self.u[2] or self.u[3]:
                self.u = [0.0, 0.0, 0.0, 0.0]
            self.omega_cmd = (0.0, 0.0, 0.0, 0.0)
            return
        est = self.sensors.out
        if self.control == "rates":
            rsp = self.rate_sp_ob
        else:
            rsp = self.att.update(est.q, self.att_q_sp, self.yawrate_ff)
        self.rate_sp = rsp
        torque = self.rate.update(est.w, rsp, self.dt_ctrl, self.landed)
        self.u = self.alloc.allocate(torque, self.thrust_sp)
        pos_sat, neg_sat = self.alloc.saturation_flags()
        self.rate.sat_pos, self.rate.sat_neg = pos_sat, neg_sat
        self.omega_cmd = self.alloc.rotor_speeds(self.u)
