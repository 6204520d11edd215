"""Failsafe rules of the flight, as pure decisions (no I/O; the flight carries them out).

==========================  =========================================  =========  ====
condition                   reaction                                   reason     exit
==========================  =========================================  =========  ====
position estimate older     stop streaming, command Hold (``--failsafe``  stale      3
than ``--telemetry-timeout``  land: Land); PX4 falls back by itself if
(monotonic clock)           the command cannot reach it
no heartbeat for 2.5 s      as above                                   stale      3
vehicle leaves OFFBOARD     stop streaming at once, send nothing,      takeover   5
(pilot, GCS, PX4 failsafe)  never re-request OFFBOARD
disarmed in flight          stop at once                               disarmed   5
vehicle rebooted (its       stop at once, send nothing more, never     reboot     5
time_boot went back > 1 s,  re-request OFFBOARD or arming; overrides
confirmed by a 2nd sample;  any decision being carried out
also before arming)
outside the geofence        stop streaming, command Land               geofence   5
radius or above the
height limit
battery below the limit     stop streaming, command Land               battery    5
tracking error (desired -   stop streaming, command Hold               tracking   5
estimate) above the limit
a setpoint fails its check  not sent; stop streaming, command Hold     setpoint   5
lost effectiveness: > 3 m   controlled landing by the controller       effective- 5
behind even the slowed      (descend in place, touchdown, disarm;      ness
path for 2 s (IB-SMC)       effectiveness.py)
first Ctrl-C                controlled landing by the controller       interrupt  130
                            (descend in place, touchdown, disarm)
second Ctrl-C               stop streaming, command Hold, exit         interrupt  130
==========================  =========================================  =========  ====

The supervisor is consulted on every fresh state sample and every heartbeat (and by a
watchdog timer when samples stop); it returns at most one :class:`Decision`, which is
final: once a decision is taken the flight never resumes its mission. The one exception
is a reboot (:meth:`Supervisor.rebooted`, docs/reliability.md E3): it replaces whatever decision
was being carried out, since that was addressed to a vehicle that no longer exists; it
only ever stops.
"""

from __future__ import annotations

import enum
import math
from collections.abc import Callable
from dataclasses import dataclass
from typing import Protocol

# ---------------------------------------------------------------- what the rules read
# A narrow snapshot of the vehicle (``ibsmc_offboard.vehicle.VehicleState`` is one; the
# flight passes ``ibsmc_offboard.flight.view.EstimateView``, whose position is its admitted
# estimate): the rules import neither the vehicle's state nor the wire's mode names.


class _Position(Protocol):
    @property
    def time_s(self) -> float: ...
    @property
    def p_ned(self) -> tuple[float, float, float]: ...


class _Attitude(Protocol):
    @property
    def time_s(self) -> float: ...


class _Heartbeat(Protocol):
    @property
    def custom_mode(self) -> int: ...
    @property
    def armed(self) -> bool: ...
    @property
    def vehicle_time_s(self) -> float: ...     # the newest sample's time at its arrival


class _Battery(Protocol):
    @property
    def remaining_pct(self) -> float: ...


class VehicleView(Protocol):
    """What the failsafe rules read of the vehicle: the newest samples and their ages."""

    @property
    def position(self) -> _Position | None: ...
    @property
    def attitude(self) -> _Attitude | None: ...
    @property
    def attitude_since_s(self) -> float: ...
    @property
    def heartbeat(self) -> _Heartbeat | None: ...
    @property
    def battery(self) -> _Battery | None: ...

    def age_s(self, kind: str, now_s: float) -> float: ...

    def newest_time_s(self) -> float: ...


def _custom_mode_hex(custom_mode: int) -> str:
    return f"custom mode 0x{custom_mode:08x}"

HEARTBEAT_TIMEOUT_S = 2.5   # PX4's HEARTBEAT_TIMEOUT_US (msg/TelemetryStatus.msg)

EXIT_LINK = 3
EXIT_ABORTED = 5
EXIT_INTERRUPTED = 130


class Action(enum.Enum):
    """What the flight does about a failsafe condition."""

    STOP = "stop"                   # stop streaming at once; send nothing more
    HOLD = "hold"                   # stop streaming; command AUTO.LOITER
    LAND = "land"                   # stop streaming; command AUTO.LAND
    CONTROLLED_LAND = "controlled"  # keep OFFBOARD; descend in place; disarm


@dataclass(frozen=True)
class Decision:
    action: Action
    reason: str          # one line, for the user
    cause: str           # machine-readable: stale, takeover, disarmed, geofence, ...
    exit_code: int


@dataclass(frozen=True)
class FailsafeConfig:
    telemetry_timeout_s: float = 0.5
    #: no heartbeat for this long is stale telemetry (PX4's HEARTBEAT_TIMEOUT_US 2.5 s;
    #: over a lossy radio up to COM_OBC_LOSS_T, 5 s: two heartbeats lost in a row)
    heartbeat_timeout_s: float = HEARTBEAT_TIMEOUT_S
    stale_action: Action = Action.HOLD
    geofence_radius_m: float = math.inf    # horizontal, about the local origin
    height_max_m: float = math.inf         # above the local origin
    battery_min_pct: float = 20.0          # land below this (NaN battery: no check)
    tracking_error_max_m: float = 5.0      # 3-D, desired minus estimate, in flight

    def __post_init__(self) -> None:
        if not self.telemetry_timeout_s > 0:
            raise ValueError("telemetry_timeout_s must be > 0")
        if not self.heartbeat_timeout_s > 0:
            raise ValueError("heartbeat_timeout_s must be > 0")
        if self.stale_action not in (Action.HOLD, Action.LAND):
            raise ValueError("stale_action must be HOLD or LAND")


class Supervisor:
    """Watches a flight in progress and decides when it must end (see the module table).

    ``expect_mode(custom_mode)`` is called once the vehicle has confirmed OFFBOARD (from
    then on any other mode is a takeover); ``in_flight`` once armed for the flight.
    """

    def __init__(self, config: FailsafeConfig, *,
                 mode_name: Callable[[int], str] = _custom_mode_hex) -> None:
        self.config = config
        #: a HEARTBEAT ``custom_mode`` as the user reads it (the flight passes PX4's names)
        self.mode_name = mode_name
        self.expected_mode: int | None = None
        self.in_flight = False
        self.decision: Decision | None = None
        self.interrupts = 0

    def expect_mode(self, custom_mode: int) -> None:
        self.expected_mode = custom_mode & 0xFFFF0000

    def _decide(self, d: Decision) -> Decision:
        if self.decision is None:
            self.decision = d
        return d

    def rebooted(self, from_s: float, to_s: float, *, engaged: bool) -> Decision:
        """The vehicle rebooted (:class:`~ibsmc_offboard.vehicle.RebootEvent`): stop for
        good. ``engaged``: the flight had asked for OFFBOARD (else it was still in the
        pre-flight handshake, whose streams, parameters and origin are all stale now)."""
        went = f"vehicle rebooted (time_boot went from {from_s:.3f} s to {to_s:.3f} s)"
        reason = (f"{went}: not re-engaging" if engaged else
                  f"{went} during the pre-flight handshake: stopped (run ibsmc-fly again "
                  "once the vehicle is ready)")
        d = Decision(Action.STOP, reason, "reboot", EXIT_ABORTED)
        self.decision = d                 # overrides any decision (module docstring)
        return d

    def check(self, state: VehicleView, now_s: float) -> Decision | None:
        """The decision the state calls for at monotonic time ``now_s``, or None."""
        if self.decision is not None and self.decision.action != Action.CONTROLLED_LAND:
            return None
        cfg = self.config
        pos_age = state.age_s("position", now_s)
        if pos_age > cfg.telemetry_timeout_s:
            return self._decide(Decision(
                cfg.stale_action,
                f"telemetry stale: no position estimate for {pos_age:.2f} s "
                f"(limit {cfg.telemetry_timeout_s:.2f} s)", "stale", EXIT_LINK))
        # the position stopped while the attitude kept coming, without a gap (PX4 stops
        # LOCAL_POSITION_NED when the estimate is invalid, e.g. GPS lost; after a gap in
        # the link the attitude may simply arrive first, and the gap rule decides): in
        # vehicle time, so at any simulation speed this fires before PX4's own
        # COM_OF_LOSS_T failsafe would
        pos, att = state.position, state.attitude
        if pos is not None and att is not None \
                and att.time_s - pos.time_s > cfg.telemetry_timeout_s \
                and state.attitude_since_s <= pos.time_s:
            return self._decide(Decision(
                cfg.stale_action,
                f"position estimate lost: none for {att.time_s - pos.time_s:.2f} s of vehicle "
                "time while the attitude still arrives", "estimate_lost", EXIT_LINK))
        hb_age = state.age_s("heartbeat", now_s)
        hb = state.heartbeat
        hb_limit = max(cfg.heartbeat_timeout_s, cfg.telemetry_timeout_s)
        if hb_age > hb_limit:
            # PX4 sends its heartbeat at 1 Hz of its own clock: while the rest of the
            # telemetry keeps coming, a vehicle clock slower than the wall (a simulator in
            # lockstep on a loaded host) is not a lost heartbeat. The heartbeat is stale
            # when it is in wall time and also in the vehicle time the newest samples
            # carry (no samples: the position rule above has already decided)
            vt_age = state.newest_time_s() - hb.vehicle_time_s if hb is not None else math.nan
            if not vt_age <= hb_limit:
                return self._decide(Decision(
                    cfg.stale_action, f"telemetry stale: no heartbeat for {hb_age:.2f} s",
                    "stale", EXIT_LINK))
        if hb is not None and self.expected_mode is not None:
            if (hb.custom_mode & 0xFFFF0000) != self.expected_mode:
                return self._decide(Decision(
                    Action.STOP,
                    f"vehicle left OFFBOARD for {self.mode_name(hb.custom_mode)} (pilot or "
                    "ground station takeover, or PX4 failsafe): stopped, not re-engaging",
                    "takeover", EXIT_ABORTED))
            if self.in_flight and not hb.armed:
                return self._decide(Decision(
                    Action.STOP, "vehicle disarmed in flight: stopped", "disarmed",
                    EXIT_ABORTED))
        if self.decision is not None:
            return None     # controlled landing in progress: only the rules above apply
        pos = state.position
        if pos is not None and self.in_flight:
            n, e, d = pos.p_ned
            dist = math.hypot(n, e)
            if dist > cfg.geofence_radius_m:
                return self._decide(Decision(
                    Action.LAND, f"geofence breach: {dist:.1f} m from the origin (radius "
                    f"{cfg.geofence_radius_m:.1f} m): landing", "geofence", EXIT_ABORTED))
            if -d > cfg.height_max_m:
                return self._decide(Decision(
                    Action.LAND, f"height breach: {-d:.1f} m (limit {cfg.height_max_m:.1f}"
                    " m): landing", "geofence", EXIT_ABORTED))
        bat = state.battery
        if bat is not None and self.in_flight and math.isfinite(bat.remaining_pct) \
                and bat.remaining_pct < cfg.battery_min_pct:
            return self._decide(Decision(
                Action.LAND, f"low battery: {bat.remaining_pct:.0f} % (limit "
                f"{cfg.battery_min_pct:.0f} %): landing", "battery", EXIT_ABORTED))
        return None

    def check_tracking(self, err_3d_m: float) -> Decision | None:
        """The controller has lost the reference (e.g. gains too fast for the vehicle)."""
        if self.decision is not None or not self.in_flight:
            return None
        limit = self.config.tracking_error_max_m
        if not err_3d_m <= limit:       # also catches NaN
            return self._decide(Decision(
                Action.HOLD, f"tracking error {err_3d_m:.2f} m above the limit {limit:.2f} m:"
                " holding", "tracking", EXIT_ABORTED))
        return None

    def land_here(self, reason: str, cause: str) -> Decision | None:
        """A controlled landing where the vehicle is (the flight's own judgment, e.g.
        lost effectiveness: :mod:`ibsmc_offboard.effectiveness`); ends as a failure."""
        if self.decision is not None or not self.in_flight:
            return None
        return self._decide(Decision(Action.CONTROLLED_LAND, reason, cause, EXIT_ABORTED))

    def setpoint_rejected(self, why: str) -> Decision:
        """A computed setpoint failed its envelope check: it was not sent."""
        return self._decide(Decision(Action.HOLD, f"setpoint not sent ({why}): holding",
                                     "setpoint", EXIT_ABORTED))

    def interrupt(self, what: str = "Ctrl-C") -> Decision:
        """Ctrl-C, SIGTERM or SIGHUP (``what``), counted together: the first asks for a
        controlled landing, the second for Hold and exit."""
        self.interrupts += 1
        if self.decision is not None and self.decision.cause == "reboot":
            return self.decision          # nothing to land or hold: the vehicle rebooted
        if self.interrupts == 1 and self.in_flight:
            d = Decision(Action.CONTROLLED_LAND,
                         f"interrupted ({what}): controlled landing; Ctrl-C (or SIGTERM) "
                         "again to hold", "interrupt", EXIT_INTERRUPTED)
            self.decision = d
            return d
        d = Decision(Action.HOLD if self.in_flight else Action.STOP,
                     f"interrupted ({what})" + (": holding" if self.in_flight else ""),
                     "interrupt", EXIT_INTERRUPTED)
        self.decision = d
        return d
