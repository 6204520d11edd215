"""PX4's Commander as a client sees it: modes, arming, failsafes, vehicle commands.

Rules (PX4 Commander.cpp, failsafe.cpp; v1.16 where versions differ):

* **Mode changes** (``UserModeIntention::change``): always allowed while disarmed; while
  armed only if the mode can run (its requirements hold, manual control included); Land
  is forced; nothing leaves Termination. On disarm the mode returns to the last requested
  mode that does not prevent arming (Land -> Hold, ...). Boot mode: Hold (AUTO.LOITER).
* **Mode requirements** (``mode_requirements.cpp``, multicopter): attitude and angular
  velocity for all flying modes; local altitude for Altitude and up; local position for
  Position, Hold, Takeoff, Return, Mission; global position for Hold, Return, Mission;
  home for Return; the offboard signal for Offboard; manual control for Manual,
  Stabilized, Acro, Altitude, Position; Return, Land and Termination prevent arming.
* **Arming** runs the checks even when forced (21196) and refuses with COMMAND_ACK 1 and
  STATUSTEXTs: the failing check's message ("No offboard signal", "Navigation error: No
  valid position estimate", "Mode not suitable for arming", ...), then "Arming denied:
  Resolve system health failures first". (PX4 sends the check messages as events; the
  mock has no events protocol, so they go out as STATUSTEXT, without PX4's trailing tab.)
  Disarming while flying is refused ("Disarming denied: not landed") unless forced.
* **Offboard signal**: present while the last usable setpoint is younger than
  ``COM_OF_LOSS_T`` and the estimates it needs are valid; checked at 10 Hz and at once when
  a setpoint arrives while the signal is flagged lost.
* **Failsafe**: while armed in Offboard without a signal the active mode becomes
  ``COM_OBL_RC_ACT``'s (0 Position, 1 Altitude, 2 Stabilized, 3 Return, 4 Land, 5 Hold,
  6 Terminate, 7 Disarm) at once (no ``COM_FAIL_ACT_T`` delay), falling through Position
  -> Altitude -> Stabilized -> Hold -> Return -> Land -> Descend -> Terminate when one
  cannot run (manual control is not required of a fallback). The user's mode stays
  Offboard: when the signal returns, so does Offboard. STATUSTEXT "Failsafe activated".
* **Auto-disarm**: ``COM_SPOOLUP_TIME + COM_DISARM_PRFLT`` after arming if it never took
  off, ``COM_DISARM_LAND`` after landing.
* **Status texts** (INFO, ``mavlink_log_info``): "Armed by external command", "Disarmed by
  external command | landing | auto preflight disarming | failsafe" (Commander::arm /
  disarm, ``arm_disarm_reason_str``), "Takeoff detected" and "Landing detected" when the
  land detector changes while armed.
* **Mission mode** needs a valid mission (``auto_mission_missing``: the stored mission has
  items); while disarmed a mode change is always accepted, as in PX4
  (``UserModeIntention::change``), and arming in Mission without one is then refused
  with "No valid mission available".
* **Home**: set when the position first becomes valid (disarmed, landed) and on arming.

Size: over 600 lines because it is one state machine, as Commander.cpp is: modes,
arming, failsafe and the commands all read and change the same state (armed, user and
active mode, the offboard signal, home); split, each part would reach into the others.
"""

from __future__ import annotations

import logging
import math
import time
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass
from enum import IntEnum
from typing import Protocol

from .mission import MissionStore
from .navigator import Navigator
from .params import ParamStore
from .px4_defs import (
    ARM_FORCE_MAGIC,
    MAV_COMP_ID_MISSIONPLANNER,
    MavCmd,
    MavModeFlag,
    MavResult,
    PX4Mode,
    mode_from_do_set_mode,
)
from .sensors import Battery, Sensors

log = logging.getLogger(__name__)

NAN = float("nan")
MAV_CMD_DO_SET_MISSION_CURRENT = 224


class Severity(IntEnum):
    """MAV_SEVERITY."""

    EMERGENCY = 0
    ALERT = 1
    CRITICAL = 2
    ERROR = 3
    WARNING = 4
    NOTICE = 5
    INFO = 6
    DEBUG = 7


# mode_util::nav_state_names (the names PX4 prints in "Switching to %s ...")
MODE_NAMES: dict[PX4Mode, str] = {
    PX4Mode.MANUAL: "Manual", PX4Mode.ALTCTL: "Altitude", PX4Mode.POSCTL: "Position",
    PX4Mode.POSCTL_ORBIT: "Orbit", PX4Mode.POSCTL_SLOW: "Position Slow",
    PX4Mode.AUTO_MISSION: "Mission", PX4Mode.AUTO_LOITER: "Hold", PX4Mode.AUTO_RTL: "Return",
    PX4Mode.ACRO: "Acro", PX4Mode.TERMINATION: "Termination", PX4Mode.OFFBOARD: "Offboard",
    PX4Mode.STABILIZED: "Stabilized", PX4Mode.AUTO_TAKEOFF: "Takeoff",
    PX4Mode.AUTO_LAND: "Land", PX4Mode.AUTO_FOLLOW_TARGET: "Follow Target",
    PX4Mode.AUTO_PRECLAND: "Precision Land", PX4Mode.AUTO_VTOL_TAKEOFF: "VTOL Takeoff",
    PX4Mode.AUTO_READY: "Mission", PX4Mode.RATTITUDE_LEGACY: "Rattitude",
}

# requirement letters: a attitude, w angular velocity, z local altitude, l local position,
# g global position, h home, o offboard signal, m manual control, M mission, P prevents
# arming, X not possible on a multicopter
_REQ: dict[PX4Mode, str] = {
    PX4Mode.MANUAL: "awm", PX4Mode.STABILIZED: "awm", PX4Mode.ACRO: "wm",
    PX4Mode.ALTCTL: "awzm", PX4Mode.POSCTL: "awzlm", PX4Mode.POSCTL_SLOW: "awzlm",
    PX4Mode.POSCTL_ORBIT: "awzlgP", PX4Mode.AUTO_MISSION: "awzlgM",
    PX4Mode.AUTO_LOITER: "awzlg", PX4Mode.AUTO_RTL: "awzlghP", PX4Mode.AUTO_TAKEOFF: "awzl",
    PX4Mode.AUTO_LAND: "awzP", PX4Mode.OFFBOARD: "awo", PX4Mode.TERMINATION: "P",
    PX4Mode.AUTO_FOLLOW_TARGET: "awzlgP", PX4Mode.AUTO_PRECLAND: "awzlgP",
    PX4Mode.AUTO_VTOL_TAKEOFF: "X", PX4Mode.AUTO_READY: "X", PX4Mode.RATTITUDE_LEGACY: "X",
}

# (requirement, failure message) in modeCheck.cpp's order
_CHECKS: tuple[tuple[str, str], ...] = (
    ("w", "Angular velocity not valid"),
    ("a", "No valid attitude estimate"),
    ("l", "Navigation error: No valid position estimate"),
    ("g", "Navigation error: No valid global position estimate"),
    ("z", "Navigation error: No valid altitude estimate"),
    ("M", "No valid mission available"),
    ("o", "No offboard signal"),
    ("h", "Home position not set"),
    ("m", "No manual control input"),
    ("X", "Mode not supported"),
)

# failsafe fallback chain (failsafe/framework.cpp); DESCEND is reported as AUTO.LAND
_CHAIN = ("posctl", "altctl", "stab", "hold", "rtl", "land", "descend", "terminate")
_CHAIN_MODE = {"posctl": PX4Mode.POSCTL, "altctl": PX4Mode.ALTCTL,
               "stab": PX4Mode.STABILIZED, "hold": PX4Mode.AUTO_LOITER,
               "rtl": PX4Mode.AUTO_RTL, "land": PX4Mode.AUTO_LAND,
               "descend": PX4Mode.AUTO_LAND, "terminate": PX4Mode.TERMINATION}
_OBL_ACT = {0: "posctl", 1: "altctl", 2: "stab", 3: "rtl", 4: "land", 5: "hold",
            6: "terminate", 7: "disarm"}


@dataclass
class Home:
    lat: float
    lon: float
    alt: float          # AMSL, m
    x: float            # local NED, m
    y: float
    z: float
    yaw: float          # rad


@dataclass
class OffboardSignal:
    """The last ``offboard_control_mode`` (which setpoint kinds it carried)."""

    t: float = -1e9
    position: bool = False
    velocity: bool = False
    acceleration: bool = False
    attitude: bool = False
    body_rate: bool = False


@dataclass
class CommandResult:
    result: int             # MAV_RESULT for the COMMAND_ACK


class CommandedVehicle(Protocol):
    """What the commander reads and tells of the vehicle it commands
    (:class:`sitl_mock.vehicle.Vehicle` is one): a narrow view, so that this module does not
    import the vehicle that owns it."""

    t: float
    landed: bool
    sensors: Sensors
    params: ParamStore
    nav: Navigator
    missions: MissionStore
    battery: Battery

    def yaw_estimate(self) -> float: ...

    def manual_present(self, t: float) -> bool: ...

    def on_arm(self, t: float) -> None: ...

    def on_disarm(self, t: float) -> None: ...

    def on_nav_state(self, mode: PX4Mode, t: float) -> None: ...


class Commander:
    """Modes, arming and failsafes of one vehicle (vehicle time ``t`` in seconds)."""

    def __init__(self, vehicle: CommandedVehicle) -> None:
        self.v = vehicle
        #: the clock of the onboard computer's link rule (COM_OBC_LOSS_T): in lockstep the
        #: vehicle's (the simulator sets it: sitl_mock.sim); a ground station's
        #: (COM_DL_LOSS_T) is the wall clock, which real ground stations beat in
        self.link_clock: Callable[[], float] = time.monotonic
        self.armed = False
        self.user_mode = PX4Mode.AUTO_LOITER
        self.mode_after_disarm = PX4Mode.AUTO_LOITER
        self.nav_state = PX4Mode.AUTO_LOITER
        self.failsafe_active = False
        self._failsafe_kind = ""
        self.terminated = False
        self.armed_at = 0.0
        self.have_taken_off = False
        self._landed_since: float | None = None
        self.home: Home | None = None
        self.offboard = OffboardSignal()
        self.offboard_lost = True
        self.statustexts: deque[tuple[float, int, str]] = deque(maxlen=64)
        self.on_statustext: Callable[[int, str], None] | None = None
        self.mode_changes = 0
        # Commander::dataLinkCheck (wall clock: clients beat in wall time). PX4's
        # gcs_connection_lost starts true and clears with the first GCS heartbeat; it is
        # set again COM_DL_LOSS_T after the last one. The onboard computer's loss
        # (COM_OBC_LOSS_T) is only reported ("Connection to mission computer lost").
        self.gcs_last_heartbeat = -1e9
        self.gcs_connection_lost = True
        self.gcs_lost_count = 0
        self.obc_last_heartbeat = -1e9
        self.obc_lost = False
        self._dl_lost_since: float | None = None
        self._was_landed = True

    # ------------------------------------------------------------------ messaging

    def text(self, severity: int, message: str) -> None:
        """Queue a STATUSTEXT (PX4's mavlink_log_*)."""
        self.statustexts.append((self.v.t, severity, message))
        log.info("statustext [%d] %s", severity, message)
        if self.on_statustext is not None:
            self.on_statustext(severity, message)

    # --------------------------------------------------------------- requirements

    def _have(self, req: str, t: float) -> bool:
        est = self.v.sensors.out
        if req == "a":
            return est.attitude_valid
        if req == "w":
            return True
        if req == "z":
            return est.z_valid
        if req == "l":
            return est.xy_valid and est.v_xy_valid
        if req == "g":
            return est.global_valid
        if req == "h":
            return self.home is not None
        if req == "o":
            return self.offboard_available(t)
        if req == "m":
            return self.v.manual_present(t)
        if req == "M":     # auto_mission_missing: the navigator's mission_result.valid
            return self.v.missions.valid
        return req != "X"  # X: not a multicopter mode

    def failed_requirement(self, mode: PX4Mode, t: float, *, manual: bool = True
                           ) -> str | None:
        """The first failing check's message for ``mode`` (None: the mode can run)."""
        reqs = _REQ.get(mode, "X")
        for letter, message in _CHECKS:
            if letter in reqs and (manual or letter != "m") and not self._have(letter, t):
                return message
        return None

    def can_run(self, mode: PX4Mode, t: float, *, manual: bool = True) -> bool:
        return self.failed_requirement(mode, t, manual=manual) is None

    def prevents_arming(self, mode: PX4Mode) -> bool:
        return "P" in _REQ.get(mode, "X")

    def arming_failure(self, t: float) -> tuple[int, str] | None:
        """(severity, message) of the first reason arming is refused now, or None."""
        mode = self.nav_state
        if self.prevents_arming(mode):
            return (Severity.INFO, "Mode not suitable for arming")
        reason = self.failed_requirement(mode, t)
        if reason is not None:
            return (Severity.ERROR, reason)
        if self.v.params.get_int("NAV_DLL_ACT") > 0 and self.gcs_connection_lost:
            # HealthAndArmingChecks/checks/rcAndDataLinkCheck.cpp
            return (Severity.ERROR, "No connection to the ground control station")
        if self.v.battery.remaining < 0.07:
            return (Severity.CRITICAL, "Critical battery")
        return None

    def gcs_connected(self, t: float) -> bool:
        """A GCS heartbeat within PX4's 2.5 s (wall clock: clients beat in wall time)."""
        return time.monotonic() - self.gcs_last_heartbeat < 2.5   # HEARTBEAT_TIMEOUT_US

    def gcs_heartbeat(self, now: float) -> None:
        """A type-GCS heartbeat (Commander::dataLinkCheck, heartbeat_type_gcs)."""
        if self.gcs_connection_lost and self.gcs_last_heartbeat > -1e9:
            self.text(Severity.INFO, "Data link regained")
        self.gcs_connection_lost = False
        self.gcs_last_heartbeat = now

    def onboard_heartbeat(self, now: float) -> None:
        """A type-ONBOARD_CONTROLLER heartbeat from the vehicle's own system id."""
        if self.obc_lost:
            self.text(Severity.INFO, "Onboard controller regained")
        self.obc_lost = False
        self.obc_last_heartbeat = now

    def _data_link_check(self) -> None:
        """Commander::dataLinkCheck: the ground station lost COM_DL_LOSS_T after its last
        heartbeat (only once one was heard), the onboard computer COM_OBC_LOSS_T after
        its last."""
        now = time.monotonic()
        if not self.gcs_connection_lost and self.gcs_last_heartbeat > -1e9 \
                and now - self.gcs_last_heartbeat > self.v.params.get("COM_DL_LOSS_T"):
            self.gcs_connection_lost = True
            self.gcs_lost_count += 1
            self.text(Severity.INFO, "Connection to ground station lost")
        if not self.obc_lost and self.obc_last_heartbeat > -1e9 \
                and self.link_clock() - self.obc_last_heartbeat \
                > self.v.params.get("COM_OBC_LOSS_T"):
            self.obc_lost = True
            self.text(Severity.CRITICAL, "Connection to mission computer lost")

    # ------------------------------------------------------------------ offboard

    def offboard_available(self, t: float) -> bool:
        o = self.offboard
        if not (o.position or o.velocity or o.acceleration or o.attitude or o.body_rate):
            return False
        if not t < o.t + self.v.params.get("COM_OF_LOSS_T"):
            return False
        est = self.v.sensors.out
        if o.position and not (est.xy_valid and est.z_valid):
            return False
        if o.velocity and not est.v_xy_valid:
            return False
        return not (o.acceleration and not est.attitude_valid)

    def offboard_setpoint(self, t: float, *, position: bool = False, velocity: bool = False,
                          acceleration: bool = False, attitude: bool = False,
                          body_rate: bool = False) -> None:
        """A usable SET_ATTITUDE_TARGET / SET_POSITION_TARGET_* arrived (the heartbeat)."""
        self.offboard = OffboardSignal(t, position, velocity, acceleration, attitude, body_rate)
        if self.offboard_lost:
            self.update(t)      # Commander re-runs the checks at once when lost

    # --------------------------------------------------------------------- modes

    def _set_nav_state(self, mode: PX4Mode, t: float) -> None:
        if mode != self.nav_state:
            log.info("t=%.2f nav_state %s -> %s", t, self.nav_state.px4_name, mode.px4_name)
            self.nav_state = mode
            self.mode_changes += 1
            self.v.on_nav_state(mode, t)

    def request_mode(self, mode: PX4Mode, t: float, *, force: bool = False,
                     src_comp: int = 0) -> bool:
        """A user mode change (UserModeIntention::change); True if accepted."""
        allow = force or not self.armed
        if not allow:
            allow = self.can_run(mode, t)
            if not allow and mode == PX4Mode.POSCTL:
                allow = self.can_run(PX4Mode.ALTCTL, t)  # COM_POSCTL_NAVL = 0 fallback
        if self.nav_state == PX4Mode.TERMINATION:
            allow = False
        if not allow:
            if src_comp == MAV_COMP_ID_MISSIONPLANNER:
                self.text(Severity.CRITICAL, f"Switching to {MODE_NAMES.get(mode, mode.px4_name)}"
                          " is currently not available")
            return False
        self.user_mode = mode
        if not self.prevents_arming(mode) or mode == PX4Mode.TERMINATION:
            self.mode_after_disarm = mode
        if mode != PX4Mode.OFFBOARD:
            self._clear_failsafe()
        self.update_nav_state(t)
        return True

    def _clear_failsafe(self) -> None:
        self.failsafe_active = False
        self._failsafe_kind = ""

    def update_nav_state(self, t: float) -> None:
        self._evaluate_failsafe(t)

    def _fallback(self, start: str, t: float) -> str:
        """Walk PX4's fallback chain from ``start`` to the first mode that can run."""
        if start == "disarm":
            return "disarm"
        k = _CHAIN.index(start)
        for name in _CHAIN[k:]:
            if name == "terminate":
                return name
            mode = _CHAIN_MODE[name]
            if name == "descend":
                if self.v.sensors.out.attitude_valid:
                    return name
                continue
            if self.can_run(mode, t, manual=False):
                return name
        return "terminate"

    def _evaluate_failsafe(self, t: float) -> None:
        kind = ""
        if self.armed and not self.terminated:
            if self.user_mode == PX4Mode.OFFBOARD and not self.offboard_available(t):
                act = _OBL_ACT.get(self.v.params.get_int("COM_OBL_RC_ACT"), "posctl")
                kind = self._fallback(act, t)
            elif not self.can_run(self.user_mode, t, manual=False):
                start = "altctl" if self.user_mode == PX4Mode.POSCTL else "hold"
                kind = self._fallback(start, t)
            elif self._datalink_lost(t):
                kind = {1: "hold", 2: "rtl", 3: "land", 5: "terminate", 6: "disarm"}.get(
                    self.v.params.get_int("NAV_DLL_ACT"), "")
                if kind not in ("", "disarm", "terminate"):
                    kind = self._fallback(kind, t)
        if kind and kind != self._failsafe_kind:
            log.info("t=%.3f failsafe %s (last offboard setpoint at t=%.3f)", t, kind,
                     self.offboard.t)
            self.text(Severity.CRITICAL, "Failsafe activated")
        self._failsafe_kind = kind
        self.failsafe_active = bool(kind)
        if kind == "disarm":
            self.disarm(t, forced=True, reason="failsafe")
            return
        if kind == "terminate":
            self.terminate(t)
            return
        mode = _CHAIN_MODE[kind] if kind else self.user_mode
        self._set_nav_state(mode, t)

    def _datalink_lost(self, t: float) -> bool:
        """failsafe.cpp checkStateAndMode: gcs_connection_lost with NAV_DLL_ACT > 0, not
        while the user's mode is Land (nor Precland)."""
        if self.v.params.get_int("NAV_DLL_ACT") <= 0 or self.user_mode == PX4Mode.AUTO_LAND:
            return False
        return self.gcs_connection_lost

    # ------------------------------------------------------------------- arming

    def arm(self, t: float, reason: str = "external command") -> CommandResult:
        """Commander::arm; ``reason`` as arm_disarm_reason_str words it."""
        if self.armed:
            return CommandResult(MavResult.ACCEPTED)
        fail = self.arming_failure(t)
        if fail is not None:
            self.text(fail[0], fail[1])
            self.text(Severity.CRITICAL, "Arming denied: Resolve system health failures first")
            return CommandResult(MavResult.TEMPORARILY_REJECTED)
        self.armed = True
        self.armed_at = t
        self.have_taken_off = False
        self._landed_since = None
        self.set_home_here(t)
        self.v.on_arm(t)
        self.text(Severity.INFO, f"Armed by {reason}")
        self._was_landed = True
        self.update_nav_state(t)
        return CommandResult(MavResult.ACCEPTED)

    def disarm(self, t: float, *, forced: bool = False, reason: str = "external command"
               ) -> CommandResult:
        if not self.armed:
            return CommandResult(MavResult.ACCEPTED)
        if not forced and not self.v.landed:
            self.text(Severity.CRITICAL, "Disarming denied: not landed")
            return CommandResult(MavResult.TEMPORARILY_REJECTED)
        self.armed = False
        self._clear_failsafe()
        self.v.on_disarm(t)
        self.text(Severity.INFO, f"Disarmed by {reason}")
        if self.nav_state != PX4Mode.TERMINATION:
            self.user_mode = self.mode_after_disarm
        self.update_nav_state(t)
        return CommandResult(MavResult.ACCEPTED)

    def terminate(self, t: float) -> None:
        """Flight termination: motors off for good (until the mock restarts)."""
        self.terminated = True
        self.user_mode = PX4Mode.TERMINATION
        self.mode_after_disarm = PX4Mode.TERMINATION
        self._set_nav_state(PX4Mode.TERMINATION, t)

    # --------------------------------------------------------------------- home

    def set_home_here(self, t: float) -> None:
        est = self.v.sensors.out
        if not (est.xy_valid and est.z_valid and est.global_valid):
            return
        lat, lon, alt = self.v.sensors.local_to_global(est.p)
        self.home = Home(lat, lon, alt, est.p[0], est.p[1], est.p[2], self.v.yaw_estimate())

    def set_home_global(self, lat: float, lon: float, alt: float) -> bool:
        x, y, z = self.v.sensors.global_to_local(lat, lon, alt)
        if not all(math.isfinite(c) for c in (x, y, z)):
            return False
        self.home = Home(lat, lon, alt, x, y, z, self.v.yaw_estimate())
        return True

    # ------------------------------------------------------------------- periodic

    def update(self, t: float) -> None:
        """The 10 Hz checks: home, offboard signal, failsafe, auto-disarm."""
        self.offboard_lost = not self.offboard_available(t)
        self._data_link_check()
        if not self.armed and self.home is None and self.v.landed:
            self.set_home_here(t)
        if self.armed:
            landed = self.v.landed
            # Commander::run, land detector updates while armed
            if landed and not self._was_landed:
                self.text(Severity.INFO, "Landing detected")
            elif self._was_landed and not landed:
                self.text(Severity.INFO, "Takeoff detected")
            self._was_landed = landed
            if not landed:
                self.have_taken_off = True
            p = self.v.params
            if self.have_taken_off:
                if landed:
                    if self._landed_since is None:
                        self._landed_since = t
                    d = p.get("COM_DISARM_LAND")
                    if d > 0 and t - self._landed_since + 1e-6 >= d:
                        self.disarm(t, forced=True, reason="landing")
                        return
                else:
                    self._landed_since = None
            else:
                d = p.get("COM_DISARM_PRFLT")
                if d > 0 and t - self.armed_at + 1e-6 >= d + p.get("COM_SPOOLUP_TIME"):
                    self.disarm(t, forced=True, reason="auto preflight disarming")
                    return
        if self.nav_state == PX4Mode.AUTO_TAKEOFF and self.v.nav.takeoff_done \
                and self.user_mode == PX4Mode.AUTO_TAKEOFF:
            self.v.nav.pending_hold = self.v.nav.takeoff_target   # hold at the target
            self.request_mode(PX4Mode.AUTO_LOITER, t, force=True)
            return
        self.update_nav_state(t)

    # ------------------------------------------------------------------- commands

    def command(self, cmd: int, p: list[float], t: float, src_comp: int) -> CommandResult:
        """Vehicle commands (COMMAND_LONG/INT already unpacked to params 1-7)."""
        if cmd == MavCmd.DO_SET_MODE:
            return self._cmd_set_mode(p, t, src_comp)
        if cmd == MavCmd.COMPONENT_ARM_DISARM:
            if not math.isfinite(p[0]):
                return CommandResult(MavResult.UNSUPPORTED)
            arm = int(round(p[0]))
            forced = math.isfinite(p[1]) and int(round(p[1])) == ARM_FORCE_MAGIC
            if arm == 1:
                return self.arm(t)
            if arm == 0:
                return self.disarm(t, forced=forced)
            return CommandResult(MavResult.UNSUPPORTED)
        if cmd == MavCmd.NAV_TAKEOFF:
            if math.isfinite(p[6]):
                self.v.nav.takeoff_alt_amsl = p[6]
            ok = self.request_mode(PX4Mode.AUTO_TAKEOFF, t, src_comp=src_comp)
            return CommandResult(MavResult.ACCEPTED if ok else MavResult.TEMPORARILY_REJECTED)
        if cmd == MavCmd.NAV_LAND:
            self.request_mode(PX4Mode.AUTO_LAND, t, force=True)
            return CommandResult(MavResult.ACCEPTED)
        if cmd == MavCmd.NAV_RETURN_TO_LAUNCH:
            ok = self.request_mode(PX4Mode.AUTO_RTL, t, src_comp=src_comp)
            return CommandResult(MavResult.ACCEPTED if ok else MavResult.TEMPORARILY_REJECTED)
        if cmd == MavCmd.DO_REPOSITION:
            return self._cmd_reposition(p, t, src_comp)
        if cmd == MavCmd.DO_CHANGE_SPEED:
            if math.isfinite(p[1]) and p[1] > 0:
                self.v.nav.speed_override = p[1]
            return CommandResult(MavResult.ACCEPTED)
        if cmd == MavCmd.DO_SET_HOME:
            if p[0] >= 0.5:
                self.set_home_here(t)
                return CommandResult(MavResult.ACCEPTED if self.home else MavResult.DENIED)
            ok = self.set_home_global(p[4], p[5], p[6])
            return CommandResult(MavResult.ACCEPTED if ok else MavResult.DENIED)
        if cmd == MavCmd.MISSION_START:
            return self._cmd_mission_start(p, t, src_comp)
        if cmd == MAV_CMD_DO_SET_MISSION_CURRENT:
            # navigator_main.cpp, VEHICLE_CMD_DO_SET_MISSION_CURRENT: a valid index moves
            # the mission's current item
            ok = math.isfinite(p[0]) and self.v.missions.set_current(int(p[0]))
            return CommandResult(MavResult.ACCEPTED if ok else MavResult.DENIED)
        if cmd == MavCmd.DO_FLIGHTTERMINATION:
            if p[0] > 0.5:
                self.terminate(t)
            return CommandResult(MavResult.ACCEPTED)
        return CommandResult(MavResult.UNSUPPORTED)

    def _cmd_set_mode(self, p: list[float], t: float, src_comp: int) -> CommandResult:
        mode = mode_from_do_set_mode(p[0], p[1], p[2])
        if mode is None and math.isfinite(p[0]) and not int(p[0]) & 1:
            base = int(p[0])   # legacy base-mode mapping (Commander, DO_SET_MODE)
            if base & MavModeFlag.AUTO_ENABLED:
                mode = PX4Mode.AUTO_MISSION
            elif base & MavModeFlag.MANUAL_INPUT_ENABLED:
                if base & MavModeFlag.GUIDED_ENABLED:
                    mode = PX4Mode.POSCTL
                elif base & MavModeFlag.STABILIZE_ENABLED:
                    mode = PX4Mode.STABILIZED
                else:
                    mode = PX4Mode.MANUAL
        if mode is None or mode not in _REQ:
            return CommandResult(MavResult.TEMPORARILY_REJECTED)
        force = mode == PX4Mode.AUTO_LAND
        ok = self.request_mode(mode, t, force=force, src_comp=src_comp)
        return CommandResult(MavResult.ACCEPTED if ok else MavResult.TEMPORARILY_REJECTED)

    def _cmd_mission_start(self, p: list[float], t: float, src_comp: int) -> CommandResult:
        """Commander.cpp, VEHICLE_CMD_MISSION_START: with a valid mission and a first item
        in range (param1, -1 for the current one), Mission mode and arm ("Armed by
        mission start"); without a mission "Mission start denied! No valid mission"."""
        missions = self.v.missions
        if not missions.valid:
            self.text(Severity.CRITICAL, "Mission start denied! No valid mission")
            return CommandResult(MavResult.DENIED)
        if not (math.isfinite(p[0]) and -1 <= p[0] < missions.count):
            return CommandResult(MavResult.DENIED)
        if int(p[0]) >= 0:
            missions.set_current(int(p[0]))
        if self.request_mode(PX4Mode.AUTO_MISSION, t, src_comp=src_comp) \
                and self.arm(t, "mission start").result == MavResult.ACCEPTED:
            return CommandResult(MavResult.ACCEPTED)
        return CommandResult(MavResult.TEMPORARILY_REJECTED)

    def _cmd_reposition(self, p: list[float], t: float, src_comp: int) -> CommandResult:
        if math.isfinite(p[1]) and int(p[1]) & 1 and self.nav_state != PX4Mode.AUTO_LOITER \
                and not self.request_mode(PX4Mode.AUTO_LOITER, t, src_comp=src_comp):
            return CommandResult(MavResult.TEMPORARILY_REJECTED)
        if not (self.armed and not self.v.landed):
            return CommandResult(MavResult.ACCEPTED)     # PX4's navigator ignores it on ground
        est = self.v.sensors.out
        lat, lon, alt = p[4], p[5], p[6]
        x, y, z = est.p
        if math.isfinite(lat) and math.isfinite(lon):
            x, y, _ = self.v.sensors.global_to_local(lat, lon, 0.0)
        origin = self.v.sensors.origin
        if math.isfinite(alt) and origin is not None:
            z = -(alt - origin[2])
        if not all(math.isfinite(c) for c in (x, y, z)):
            return CommandResult(MavResult.DENIED)
        self.v.nav.reposition = (x, y, z)
        self.v.nav.move = None
        self.v.nav.reposition_yaw = math.radians(p[3]) if math.isfinite(p[3]) else NAN
        if math.isfinite(p[0]) and p[0] > 0:
            self.v.nav.speed_override = p[0]
        return CommandResult(MavResult.ACCEPTED)
