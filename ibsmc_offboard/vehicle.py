"""The vehicle as its telemetry describes it: ``VehicleState``.

Sans-I/O: :meth:`VehicleState.update` takes one decoded MAVLink message and the
monotonic time it arrived, and keeps the latest sample of each kind with both clocks:
the vehicle's own timestamp (``time_boot_ms`` / ``time_usec``, which the controller uses
for dt and trajectory time, so a mock running faster than real time flies the same) and
the monotonic arrival time (which the watchdogs use for ages and health).

Only messages from the pinned autopilot (system id found in its first PX4 heartbeat,
component 1) are accepted; a sample with a non-finite value, or one older than the one
held (UDP reordering), is rejected and counted. So is one no PX4 sends (docs/reliability.md
A4/A5; a corrupted or forged frame with a valid CRC): a position beyond 1e4 m or a speed
beyond 100 m/s (the ranges PX4 and the mock validate setpoints against), body rates
beyond 50 rad/s, a heartbeat with a custom mode PX4 does not have; a battery charge
outside 0..100 % is taken as unknown.

A vehicle reboot (docs/reliability.md E3) is told by its clock: a timestamped sample
(LOCAL_POSITION_NED, ATTITUDE, ATTITUDE_QUATERNION, ODOMETRY) more than
:data:`REBOOT_TOLERANCE_S` older than the newest one held, confirmed by the next such
sample on the same new clock (one corrupt or forged frame is not a reboot: it is refused
as out of order). Then everything from the old boot that a new boot replaces is dropped
(position, odometry, attitude, attitude target, landed state, local origin and home:
EKF2 picks a new origin), counted in ``stats.reboots`` and ``stats.stale_dropped``,
described in :attr:`VehicleState.last_reboot`, and the confirming sample starts the new
boot's state.

``position`` is what the telemetry said (the newest LOCAL_POSITION_NED taken, raw, by
vehicle time): the flight never writes into this state. A LOCAL_POSITION_NED stamped at
or before the one held is not kept but still returned (counted in ``stats.behind``): which
samples the flight flies on, in which order, is its estimate guard's to judge
(:meth:`ibsmc_offboard.flight.tracker.Tracker.admit`: a sample not newer than the last one
admitted is out of order), since only the guard knows which sample it refused. So a frame
forged up to FORWARD_TOLERANCE_S ahead, which passes the clock checks and becomes the
newest held, does not make the genuine samples after it look late (docs/reliability.md
A4): they come back from :meth:`VehicleState.update` and are flown on.

Size: over 600 lines, on purpose: :class:`VehicleState` is one sans-I/O class whose rules
(the pinned autopilot, reordering, plausibility, a reboot told by the clock) act on each
other in :meth:`~VehicleState.update`; the sample types above it are its vocabulary. Split,
one message would have to be followed through several files.
"""

from __future__ import annotations

import math
from collections import deque
from collections.abc import Sequence
from dataclasses import dataclass, field
from math import isfinite
from typing import Any

from .estimate import plausible
from .frames import euler_to_quat, quat_to_euler, quat_to_matrix
from .geodesy import origin_of
from .mavlink.px4 import (
    MAV_AUTOPILOT_PX4,
    MAV_TYPE_GCS,
    decode_custom_mode,
    param_id_str,
    param_value_to_float,
)

MAV_MODE_FLAG_SAFETY_ARMED = 128
MAV_FRAME_LOCAL_NED = 1
MAV_FRAME_BODY_FRD = 12
MAV_FRAME_BODY_NED = 8
MAV_LANDED_STATE_UNDEFINED = 0
MAV_LANDED_STATE_ON_GROUND = 1
MAV_LANDED_STATE_IN_AIR = 2
AUTOPILOT_COMPONENT_ID = 1
MAX_RATE_RAD_S = 50.0         # the mock's (PX4-like) limit on body rates
#: A vehicle timestamp this much older than the newest held (s) is a reboot, not UDP
#: reordering. Reordering is bounded by a link's jitter (the worst radio bursts the
#: reliability battery uses are 131 ms; loopback and serial links keep order) and a
#: sample that waited anywhere near this long would already have tripped the telemetry
#: timeout (0.75 s) and PX4's COM_OF_LOSS_T (1 s); a rebooted PX4 restarts time_boot_ms
#: at 0 and has flown for minutes, so the step back is far larger.
REBOOT_TOLERANCE_S = 1.0
#: A timestamped sample may lead the newest one held by what the arrival clock explains
#: plus this (vehicle s); more is held back until a second sample confirms it. Below the
#: telemetry-gap rule of ibsmc-fly (COM_OF_LOSS_T - 0.2 s = 0.8 s), above the mock's
#: chunking and a radio's bursts (131 ms at worst in the reliability battery).
FORWARD_TOLERANCE_S = 0.3
#: Vehicle seconds per arrival second assumed before the rate is measured (the mock runs
#: flat out at about 35x), and the least bound once it is (a real vehicle: 1x).
MAX_CLOCK_RATE = 100.0
MIN_CLOCK_RATE_BOUND = 1.5
#: The vehicle clock's rate is measured over this much arrival time.
CLOCK_RATE_WINDOW_S = 2.0

Vec3 = tuple[float, float, float]
Quat = tuple[float, float, float, float]


#: A gap this long (vehicle time) in the attitude stream is a gap in the link, not in
#: the estimate (the position-loss rule asks for an attitude that kept coming).
ATTITUDE_GAP_S = 0.3


@dataclass(frozen=True)
class PositionSample:
    """Local position and velocity estimate (LOCAL_POSITION_NED or ODOMETRY), NED."""

    time_s: float            # vehicle time since boot, s
    p_ned: Vec3              # m, about the local origin
    v_ned: Vec3              # m/s
    arrival_s: float         # monotonic arrival time, s
    source: str              # "LOCAL_POSITION_NED" or "ODOMETRY"
    reset_counter: int = 0   # ODOMETRY.reset_counter (estimator resets), 0 if unknown

    @property
    def time_boot_ms(self) -> int:
        return int(round(self.time_s * 1000.0))


@dataclass(frozen=True)
class AttitudeSample:
    """Attitude estimate, body FRD to NED (ATTITUDE or ATTITUDE_QUATERNION)."""

    time_s: float
    q_ned_frd: Quat          # (w, x, y, z)
    roll_rad: float
    pitch_rad: float
    yaw_rad: float
    omega_frd: Vec3          # body rates, rad/s
    arrival_s: float
    source: str = "ATTITUDE_QUATERNION"     # or "ATTITUDE"

    def R_ned_frd(self) -> Any:
        return quat_to_matrix(self.q_ned_frd)


@dataclass(frozen=True)
class AttitudeTargetSample:
    """The attitude and thrust setpoint PX4 reports flying (ATTITUDE_TARGET)."""

    time_s: float
    q_ned_frd: Quat
    thrust_norm: float
    arrival_s: float


@dataclass(frozen=True)
class HeartbeatSample:
    base_mode: int
    custom_mode: int
    system_status: int
    vehicle_type: int
    arrival_s: float
    #: the vehicle time of the newest telemetry sample when it arrived (heartbeats carry
    #: no time of their own): how current the mode is against the rest of the telemetry
    vehicle_time_s: float = math.nan

    @property
    def armed(self) -> bool:
        return bool(self.base_mode & MAV_MODE_FLAG_SAFETY_ARMED)

    @property
    def main_mode(self) -> int:
        return (self.custom_mode >> 16) & 0xFF

    @property
    def sub_mode(self) -> int:
        return (self.custom_mode >> 24) & 0xFF


@dataclass(frozen=True)
class Origin:
    """PX4's local origin: the reference of its local NED frame."""

    lat_deg: float
    lon_deg: float
    alt_m: float             # AMSL
    source: str              # "GPS_GLOBAL_ORIGIN" or HOME_ORIGIN_SOURCE
    arrival_s: float


#: Where an origin taken from HOME_POSITION came from (the log and the report say so).
HOME_ORIGIN_SOURCE = "HOME_POSITION moved back by its local x, y, z"


@dataclass(frozen=True)
class BatterySample:
    remaining_pct: float     # 0..100, NaN if unknown
    voltage_v: float         # NaN if unknown
    source: str
    arrival_s: float


@dataclass(frozen=True)
class StatusText:
    severity: int
    text: str
    arrival_s: float


@dataclass(frozen=True)
class TextChunk:
    """A STATUSTEXT chunk taken, its text not complete yet (MAVLink 2 chunking)."""

    text_id: int
    arrival_s: float


@dataclass(frozen=True)
class LandedState:
    """EXTENDED_SYS_STATE's landed state (MAV_LANDED_STATE_*)."""

    landed_state: int
    arrival_s: float


@dataclass(frozen=True)
class Timesync:
    """A TIMESYNC from the vehicle: a request of its own (tc1 0) or an answer (tc1 its
    boot time, ns; ts1 the request's)."""

    tc1: int
    ts1: int
    arrival_s: float


@dataclass(frozen=True)
class CommandAck:
    command: int
    result: int
    progress: int
    result_param2: int
    target_system: int
    target_component: int
    arrival_s: float


@dataclass(frozen=True)
class RebootEvent:
    """A vehicle reboot told by its clock going back (see the module docstring)."""

    from_s: float            # the old boot's newest vehicle time held, s
    to_s: float              # the first vehicle time of the new boot seen, s
    source: str              # the message type that confirmed it
    arrival_s: float         # monotonic arrival of the confirming sample
    position: PositionSample | None      # the old boot's last samples (dropped)
    attitude: AttitudeSample | None


@dataclass(frozen=True)
class ParamValue:
    name: str
    value: float             # decoded: ints as their integer value
    param_type: int
    arrival_s: float


#: What :meth:`VehicleState.update` returns for an accepted message: the typed sample it
#: made (a position's and an attitude's ``source`` names the message).
Telemetry = (HeartbeatSample | PositionSample | AttitudeSample | AttitudeTargetSample
             | LandedState | Origin | BatterySample | StatusText | TextChunk | ParamValue
             | CommandAck | Timesync)


@dataclass
class TelemetryStats:
    accepted: int = 0
    foreign: int = 0          # from a system/component other than the pinned autopilot
    non_finite: int = 0       # rejected: a NaN or infinity in a field we use
    out_of_order: int = 0     # rejected: older than the sample held
    reboots: int = 0          # vehicle reboots told by its clock (REBOOT_TOLERANCE_S)
    stale_dropped: int = 0    # samples of an old boot dropped on a reboot
    implausible: int = 0      # rejected: a value no PX4 sends (huge, unknown mode, ...)
    ignored: int = 0          # kinds this state does not keep
    ahead_held: int = 0       # held back: ahead of what the arrival clock allows
    behind: int = 0           # positions stamped at or before the one held: returned,
    #                           not kept (the flight's guard judges their order)
    clock_jumps: int = 0      # forward jumps confirmed by a second sample
    unsigned_ignored: int = 0     # unsigned frames with the vehicle's ids, the vehicle signing
    unsigned_heartbeats: int = 0  # ... of them HEARTBEATs (mode, armed: never taken)
    by_type: dict[str, int] = field(default_factory=dict)


def _all_finite(values: Sequence[float]) -> bool:
    for v in values:  # noqa: SIM110 (a loop, not all() over a generator: half the time)
        if not isfinite(v):
            return False
    return True


def _text(value: Any) -> str:
    if isinstance(value, bytes):
        value = value.decode("utf-8", errors="replace")
    return str(value).split("\x00", 1)[0].strip()


class VehicleState:
    """The latest telemetry of one PX4 autopilot (sans-I/O; see the module docstring)."""

    def __init__(self, statustext_history: int = 32, *, system_id: int | None = None,
                 signed_state: bool = False, pin_signed_only: bool = False) -> None:
        #: pin only this system id (``--system-id``); None: the first PX4 autopilot heard
        self.expect_system_id = system_id
        self.system_id: int | None = None
        self.component_id: int | None = None
        self.position: PositionSample | None = None
        self.odometry: PositionSample | None = None
        self.attitude: AttitudeSample | None = None
        #: vehicle time since which the attitude has come without a gap of ATTITUDE_GAP_S
        self.attitude_since_s: float = math.nan
        self.attitude_target: AttitudeTargetSample | None = None
        self.heartbeat: HeartbeatSample | None = None
        self.landed_state: int = MAV_LANDED_STATE_UNDEFINED
        self.landed_state_arrival_s: float = math.nan
        self.gps_origin: Origin | None = None
        #: home's own lat/lon/alt (it moves at arming and with DO_SET_HOME) and its local
        #: x, y, z; ``home_origin`` is the local origin they imply
        self.home: Origin | None = None
        self.home_ned: Vec3 | None = None
        self.home_origin: Origin | None = None
        self.battery: BatterySample | None = None
        self.sensors_health: int | None = None
        self.statustexts: deque[StatusText] = deque(maxlen=statustext_history)
        self._chunks: dict[int, list[str]] = {}
        self.params: dict[str, ParamValue] = {}
        self.last_ack: CommandAck | None = None
        self.last_arrival_s: float = math.nan
        self.stats = TelemetryStats()
        self.last_reboot: RebootEvent | None = None
        self._newest_s = -math.inf          # the newest vehicle time held (any kind)
        #: the newer of the held position's and attitude's times (NaN: neither), kept as
        #: they are stored (each kind only ever replaced by a sample not older than it)
        self._held_newest_s = math.nan
        self._newest_arrival_s = -math.inf  # ... and when it arrived (monotonic)
        # a sample far behind the newest, waiting for a second to confirm a reboot:
        # (vehicle time, arrival)
        self._reboot_candidate: tuple[float, float] | None = None
        # a sample far ahead of what the arrival clock allows, waiting for a second
        self._ahead_candidate: tuple[float, float] | None = None
        #: vehicle seconds per arrival second, measured over CLOCK_RATE_WINDOW_S (NaN
        #: before): the mock runs faster than real time
        self.clock_rate = math.nan
        self._rate_anchor: tuple[float, float] | None = None
        #: with a signing key: state is taken from signed frames only once the vehicle has
        #: been seen signing (an unsigned HEARTBEAT passes the codec: PX4 and the signing
        #: spec exempt it)
        self.signed_state = signed_state
        self.seen_signing = False
        #: signing required: pin the autopilot on a signed heartbeat only
        self.pin_signed_only = pin_signed_only

    # ------------------------------------------------------------------ pinning

    @property
    def pinned(self) -> bool:
        return self.system_id is not None

    def pin(self, system_id: int, component_id: int = AUTOPILOT_COMPONENT_ID) -> None:
        self.system_id = system_id
        self.component_id = component_id

    def _from_autopilot(self, msg: Any) -> bool:
        src_sys, src_comp = msg.get_srcSystem(), msg.get_srcComponent()
        if self.system_id is None:
            hb_ok = (msg.get_type() == "HEARTBEAT" and msg.autopilot == MAV_AUTOPILOT_PX4
                     and msg.type != MAV_TYPE_GCS and src_comp == AUTOPILOT_COMPONENT_ID
                     and self.expect_system_id in (None, src_sys)
                     # signing required: an unsigned heartbeat (which the codec lets
                     # through) cannot choose the vehicle
                     and (not self.pin_signed_only or getattr(msg, "_signed", False)))
            if hb_ok:
                self.pin(src_sys, src_comp)
                return True
            return False
        return bool(src_sys == self.system_id and src_comp == self.component_id)

    # ------------------------------------------------------------------ update

    def update(self, msg: Any, arrival_s: float) -> Telemetry | None:
        """Take one decoded message; return the typed sample it made if it was accepted
        (:data:`Telemetry`), else None."""
        if not self._from_autopilot(msg):
            self.stats.foreign += 1
            return None
        kind: str = msg.get_type()
        if self.signed_state:
            if getattr(msg, "_signed", False):
                self.seen_signing = True
            elif self.seen_signing:
                # the vehicle signs: an unsigned frame with its ids is someone else's
                self.stats.unsigned_ignored += 1
                if kind == "HEARTBEAT":
                    self.stats.unsigned_heartbeats += 1
                return None
        handler = _HANDLERS.get(kind)
        if handler is None:
            self.stats.ignored += 1
            self.last_arrival_s = arrival_s
            return None
        taken: Telemetry | None = handler(self, msg, arrival_s)
        if taken is None:
            return None
        self.last_arrival_s = arrival_s
        self.stats.accepted += 1
        self.stats.by_type[kind] = self.stats.by_type.get(kind, 0) + 1
        return taken

    def _attitude_flow(self, time_s: float) -> None:
        """Track since when (vehicle time) the attitude has arrived without a gap."""
        if self.attitude is None or time_s - self.attitude.time_s > ATTITUDE_GAP_S:
            self.attitude_since_s = time_s

    def newest_time_s(self) -> float:
        """Vehicle time (s since boot) of the newest position or attitude sample (NaN
        before any)."""
        return self._held_newest_s

    def _held(self, time_s: float) -> None:
        """A position or attitude sample at ``time_s`` is now held (:meth:`newest_time_s`)."""
        if not time_s <= self._held_newest_s:       # NaN: the first one
            self._held_newest_s = time_s

    def _reject_non_finite(self) -> None:
        self.stats.non_finite += 1

    def _reject_implausible(self) -> None:
        self.stats.implausible += 1

    # ------------------------------------------------------------------ the clock

    def _clock(self, time_s: float, source: str, t: float) -> bool:
        """The clock checks of a timestamped sample at vehicle time ``time_s``; False:
        refuse it. Far behind the newest: counted as out of order (it may be the first of
        a new boot). Ahead of the newest by more than the arrival clock explains
        (:meth:`_lead_allowed_s`): held back until the next timestamped sample confirms the
        jump, counted in ``stats.ahead_held`` (one forged frame stamped seconds ahead is
        not a telemetry gap, docs/reliability.md A4)."""
        newest = self._newest_s
        if newest > -math.inf and time_s > newest + self._lead_allowed_s(t):
            ahead = self._ahead_candidate
            if ahead is not None and ahead[0] <= time_s \
                    <= ahead[0] + FORWARD_TOLERANCE_S + (t - ahead[1]) * MAX_CLOCK_RATE:
                self._ahead_candidate = None
                self.stats.clock_jumps += 1     # two in a row on the new clock: real
                self._reboot_candidate = None
                return True
            self._ahead_candidate = (time_s, t)
            self.stats.ahead_held += 1
            return False
        self._ahead_candidate = None
        if not time_s < newest - REBOOT_TOLERANCE_S:
            self._reboot_candidate = None
            return True
        cand = self._reboot_candidate
        if cand is None or abs(time_s - cand[0]) > REBOOT_TOLERANCE_S:
            self._reboot_candidate = (time_s, t)
            self.stats.out_of_order += 1
            return False
        self._rebooted(newest, cand[0], source, t)
        return True

    def _rebooted(self, from_s: float, to_s: float, source: str, t: float) -> None:
        """Drop what the old boot said that the new one will say anew."""
        self.last_reboot = RebootEvent(from_s, to_s, source, t, self.position, self.attitude)
        self.stats.reboots += 1
        self.stats.stale_dropped += sum(x is not None for x in (
            self.position, self.odometry, self.attitude, self.attitude_target,
            self.gps_origin, self.home))
        self.position = self.odometry = None
        self.attitude = None
        self._held_newest_s = math.nan
        self.attitude_target = None
        self.landed_state = MAV_LANDED_STATE_UNDEFINED
        self.landed_state_arrival_s = math.nan
        self.gps_origin = self.home = self.home_origin = None
        self.home_ned = None
        self._newest_s = -math.inf
        self._reboot_candidate = None
        self._ahead_candidate = None
        self._rate_anchor = None

    def _accepted_time(self, time_s: float, t: float) -> None:
        if time_s > self._newest_s:
            self._newest_s = time_s
            self._newest_arrival_s = t
        anchor = self._rate_anchor
        if anchor is None:
            self._rate_anchor = (time_s, t)
        elif t - anchor[1] >= CLOCK_RATE_WINDOW_S:
            self.clock_rate = max(0.0, (self._newest_s - anchor[0]) / (t - anchor[1]))
            self._rate_anchor = (self._newest_s, t)

    def _lead_allowed_s(self, t: float) -> float:
        """How far (vehicle s) a sample arriving at ``t`` may lead the newest one held: what
        the arrival clock explains at the vehicle clock's rate (twice the rate measured,
        MAX_CLOCK_RATE before one is), plus FORWARD_TOLERANCE_S."""
        rate = MAX_CLOCK_RATE if math.isnan(self.clock_rate) \
            else max(2.0 * self.clock_rate, MIN_CLOCK_RATE_BOUND)
        return FORWARD_TOLERANCE_S + max(0.0, t - self._newest_arrival_s) * rate

    def _on_heartbeat(self, msg: Any, t: float) -> HeartbeatSample | None:
        if msg.autopilot != MAV_AUTOPILOT_PX4 or msg.type == MAV_TYPE_GCS:
            # not the autopilot's own, even from its ids (a GCS never is the autopilot):
            # the flight's mode and arming are read from the autopilot's alone (F2)
            self.stats.ignored += 1
            return None
        if decode_custom_mode(int(msg.custom_mode)) is None:
            self._reject_implausible()
            return None
        self.heartbeat = HeartbeatSample(int(msg.base_mode), int(msg.custom_mode),
                                         int(msg.system_status), int(msg.type), t,
                                         self.newest_time_s())
        return self.heartbeat

    def _on_local_position(self, msg: Any, t: float) -> PositionSample | None:
        x, y, z, vx, vy, vz = msg.x, msg.y, msg.z, msg.vx, msg.vy, msg.vz
        if not (isfinite(x) and isfinite(y) and isfinite(z) and isfinite(vx)
                and isfinite(vy) and isfinite(vz)):     # _all_finite, written out
            self._reject_non_finite()
            return None
        if not plausible((x, y, z), (vx, vy, vz)):
            self._reject_implausible()
            return None
        time_s = msg.time_boot_ms / 1000.0
        if not self._clock(time_s, "LOCAL_POSITION_NED", t):
            return None
        reset = self.odometry.reset_counter if self.odometry is not None else 0
        sample = PositionSample(time_s, (float(msg.x), float(msg.y), float(msg.z)),
                                (float(msg.vx), float(msg.vy), float(msg.vz)), t,
                                "LOCAL_POSITION_NED", reset)
        if self.position is not None and time_s <= self.position.time_s:
            # not the newest: not kept, returned (the flight's guard judges its order)
            self.stats.behind += 1
            return sample
        self.position = sample
        self._held(time_s)
        self._accepted_time(time_s, t)
        return sample

    def _on_odometry(self, msg: Any, t: float) -> PositionSample | None:
        q = tuple(float(c) for c in msg.q)
        vals = (msg.x, msg.y, msg.z, msg.vx, msg.vy, msg.vz, *q)
        if not _all_finite(vals):
            self._reject_non_finite()
            return None
        if not plausible((msg.x, msg.y, msg.z), (msg.vx, msg.vy, msg.vz)):
            self._reject_implausible()
            return None
        if msg.frame_id != MAV_FRAME_LOCAL_NED:
            self.stats.ignored += 1
            return None
        time_s = msg.time_usec / 1e6
        body = msg.child_frame_id in (MAV_FRAME_BODY_FRD, MAV_FRAME_BODY_NED)
        if body and not any(q):
            self._reject_non_finite()
            return None
        if not self._clock(time_s, "ODOMETRY", t):
            return None
        if self.odometry is not None and time_s <= self.odometry.time_s:
            self.stats.out_of_order += 1
            return None
        v = (float(msg.vx), float(msg.vy), float(msg.vz))
        if body:
            R = quat_to_matrix(q)
            v = (float(R[0, 0] * v[0] + R[0, 1] * v[1] + R[0, 2] * v[2]),
                 float(R[1, 0] * v[0] + R[1, 1] * v[1] + R[1, 2] * v[2]),
                 float(R[2, 0] * v[0] + R[2, 1] * v[1] + R[2, 2] * v[2]))
        self.odometry = PositionSample(time_s, (float(msg.x), float(msg.y), float(msg.z)),
                                       v, t, "ODOMETRY", int(msg.reset_counter))
        self._accepted_time(time_s, t)
        return self.odometry

    def _on_attitude(self, msg: Any, t: float) -> AttitudeSample | None:
        vals = (msg.roll, msg.pitch, msg.yaw, msg.rollspeed, msg.pitchspeed, msg.yawspeed)
        if not _all_finite(vals):
            self._reject_non_finite()
            return None
        if any(abs(x) > MAX_RATE_RAD_S for x in vals):
            self._reject_implausible()
            return None
        time_s = msg.time_boot_ms / 1000.0
        if not self._clock(time_s, "ATTITUDE", t):
            return None
        if self.attitude is not None and time_s < self.attitude.time_s:
            self.stats.out_of_order += 1
            return None
        roll, pitch, yaw = float(msg.roll), float(msg.pitch), float(msg.yaw)
        self._attitude_flow(time_s)
        self.attitude = AttitudeSample(time_s, euler_to_quat(roll, pitch, yaw), roll, pitch,
                                       yaw, (float(msg.rollspeed), float(msg.pitchspeed),
                                             float(msg.yawspeed)), t, "ATTITUDE")
        self._held(time_s)
        self._accepted_time(time_s, t)
        return self.attitude

    def _on_attitude_quaternion(self, msg: Any, t: float) -> AttitudeSample | None:
        q = (float(msg.q1), float(msg.q2), float(msg.q3), float(msg.q4))
        rates = (float(msg.rollspeed), float(msg.pitchspeed), float(msg.yawspeed))
        q1, q2, q3, q4 = q
        wx, wy, wz = rates
        if not (isfinite(q1) and isfinite(q2) and isfinite(q3) and isfinite(q4)
                and isfinite(wx) and isfinite(wy) and isfinite(wz)):   # _all_finite
            self._reject_non_finite()
            return None
        lim = MAX_RATE_RAD_S
        if not (-lim <= wx <= lim and -lim <= wy <= lim and -lim <= wz <= lim):
            self._reject_implausible()      # (finite: only the bound can fail)
            return None
        norm = math.sqrt(q1 * q1 + q2 * q2 + q3 * q3 + q4 * q4)
        if not 0.5 < norm < 1.5:
            self._reject_non_finite()
            return None
        time_s = msg.time_boot_ms / 1000.0
        if not self._clock(time_s, "ATTITUDE_QUATERNION", t):
            return None
        if self.attitude is not None and time_s < self.attitude.time_s:
            self.stats.out_of_order += 1
            return None
        qn = (q[0] / norm, q[1] / norm, q[2] / norm, q[3] / norm)
        roll, pitch, yaw = quat_to_euler(qn)
        self._attitude_flow(time_s)
        self.attitude = AttitudeSample(time_s, qn, roll, pitch, yaw, rates, t,
                                       "ATTITUDE_QUATERNION")
        self._held(time_s)
        self._accepted_time(time_s, t)
        return self.attitude

    def _on_attitude_target(self, msg: Any, t: float) -> AttitudeTargetSample | None:
        q = tuple(float(c) for c in msg.q)
        if not _all_finite((*q, float(msg.thrust))):
            self._reject_non_finite()
            return None
        norm = math.sqrt(sum(c * c for c in q))
        if not 0.5 < norm < 1.5:
            self._reject_non_finite()
            return None
        qn = (q[0] / norm, q[1] / norm, q[2] / norm, q[3] / norm)
        self.attitude_target = AttitudeTargetSample(msg.time_boot_ms / 1000.0, qn,
                                                    float(msg.thrust), t)
        return self.attitude_target

    def _on_extended_sys_state(self, msg: Any, t: float) -> LandedState | None:
        self.landed_state = int(msg.landed_state)
        self.landed_state_arrival_s = t
        return LandedState(self.landed_state, t)

    def _origin(self, msg: Any, source: str, t: float) -> Origin | None:
        lat, lon, alt = msg.latitude / 1e7, msg.longitude / 1e7, msg.altitude / 1e3
        if not (_all_finite((lat, lon, alt)) and abs(lat) <= 90 and abs(lon) <= 180):
            self.stats.non_finite += 1
            return None
        if lat == 0 and lon == 0:
            return None
        return Origin(lat, lon, alt, source, t)

    def _on_gps_global_origin(self, msg: Any, t: float) -> Origin | None:
        origin = self._origin(msg, "GPS_GLOBAL_ORIGIN", t)
        if origin is None:
            return None
        self.gps_origin = origin
        return self.gps_origin

    def _on_home_position(self, msg: Any, t: float) -> Origin | None:
        home = self._origin(msg, "HOME_POSITION", t)
        if home is None:
            return None
        ned = (float(msg.x), float(msg.y), float(msg.z))
        if not _all_finite(ned) or max(abs(c) for c in ned) > 1e5:
            self._reject_implausible()
            return None
        self.home, self.home_ned = home, ned
        lat0, lon0, alt0 = origin_of(home.lat_deg, home.lon_deg, home.alt_m, *ned)
        self.home_origin = Origin(lat0, lon0, alt0, HOME_ORIGIN_SOURCE, t)
        return self.home

    def _on_sys_status(self, msg: Any, t: float) -> BatterySample | None:
        self.sensors_health = int(msg.onboard_control_sensors_health)
        remaining = float(msg.battery_remaining)
        volt = float(msg.voltage_battery)
        if remaining > 100:
            self.stats.implausible += 1
        self.battery = BatterySample(remaining if 0 <= remaining <= 100 else math.nan,
                                     volt / 1000.0 if volt != 0xFFFF else math.nan,
                                     "SYS_STATUS", t)
        return self.battery

    def _on_battery_status(self, msg: Any, t: float) -> BatterySample | None:
        remaining = float(msg.battery_remaining)
        cells = [v for v in msg.voltages if v != 0xFFFF]
        volt = sum(cells) / 1000.0 if cells else math.nan
        if remaining > 100:
            self.stats.implausible += 1
        self.battery = BatterySample(remaining if 0 <= remaining <= 100 else math.nan, volt,
                                     "BATTERY_STATUS", t)
        return self.battery

    def _on_statustext(self, msg: Any, t: float) -> StatusText | TextChunk | None:
        """MAVLink 2 splits texts over 50 characters into chunks sharing an ``id``
        (``chunk_seq`` 0, 1, ...); the last chunk is shorter than 50 characters."""
        raw = msg.text.decode("utf-8", "replace") if isinstance(msg.text, bytes) \
            else str(msg.text)
        raw = raw.split("\x00", 1)[0]
        text_id = int(getattr(msg, "id", 0) or 0)
        if text_id == 0:
            self.statustexts.append(StatusText(int(msg.severity), raw.strip(), t))
            return self.statustexts[-1]
        parts = self._chunks.setdefault(text_id, [])
        parts.append(raw)
        if len(raw) < 50 or len(parts) > 20:
            del self._chunks[text_id]
            self.statustexts.append(StatusText(int(msg.severity), "".join(parts).strip(), t))
            return self.statustexts[-1]
        return TextChunk(text_id, t)

    def _on_param_value(self, msg: Any, t: float) -> ParamValue | None:
        name = param_id_str(msg.param_id)
        value = param_value_to_float(float(msg.param_value), int(msg.param_type))
        if not math.isfinite(value):
            self._reject_non_finite()
            return None
        self.params[name] = ParamValue(name, value, int(msg.param_type), t)
        return self.params[name]

    def _on_command_ack(self, msg: Any, t: float) -> CommandAck | None:
        self.last_ack = CommandAck(int(msg.command), int(msg.result),
                                   int(getattr(msg, "progress", 0) or 0),
                                   int(getattr(msg, "result_param2", 0) or 0),
                                   int(getattr(msg, "target_system", 0) or 0),
                                   int(getattr(msg, "target_component", 0) or 0), t)
        return self.last_ack

    def _on_timesync(self, msg: Any, t: float) -> Timesync | None:
        """Taken for the flight's loop-delay measure (:mod:`ibsmc_offboard.flight`)."""
        tc1, ts1 = int(msg.tc1), int(msg.ts1)
        return Timesync(tc1, ts1, t) if tc1 >= 0 and ts1 >= 0 else None

    # ------------------------------------------------------------------ queries

    @property
    def origin(self) -> Origin | None:
        """PX4's local origin (its EKF origin): GPS_GLOBAL_ORIGIN, else HOME_POSITION moved
        back by its own local x, y, z. Never home itself: home moves at every arming and
        with DO_SET_HOME, the origin does not (Commander.cpp ``Commander::arm`` ->
        ``HomePosition::setHomePosition``; ekf2 sets its origin once, from GPS)."""
        return self.gps_origin if self.gps_origin is not None else self.home_origin

    @property
    def armed(self) -> bool:
        return self.heartbeat is not None and self.heartbeat.armed

    @property
    def on_ground(self) -> bool:
        return self.landed_state == MAV_LANDED_STATE_ON_GROUND

    def age_s(self, kind: str, now_s: float) -> float:
        """Monotonic age of the latest sample of ``kind`` (inf if none yet)."""
        sample: Any
        if kind == "position":
            sample = self.position
        elif kind == "attitude":
            sample = self.attitude
        elif kind == "heartbeat":
            sample = self.heartbeat
        elif kind == "landed_state":
            t = self.landed_state_arrival_s
            return now_s - t if math.isfinite(t) else math.inf
        else:
            sample = {"odometry": self.odometry, "battery": self.battery}.get(kind)
        if sample is None:
            return math.inf
        return now_s - float(sample.arrival_s)

    def estimate_problem(self, now_s: float, max_age_s: float) -> str | None:
        """Why the estimate is not healthy enough to fly on, or None if it is."""
        return estimate_problem(self, now_s, max_age_s)

    def recent_statustext(self, since_s: float, min_severity: int = 7) -> str:
        """The texts received since ``since_s`` (monotonic), joined; severity <= given."""
        texts = [s.text for s in self.statustexts
                 if s.arrival_s >= since_s and s.severity <= min_severity and s.text]
        return "; ".join(dict.fromkeys(texts))


def estimate_problem(v: Any, now_s: float, max_age_s: float) -> str | None:
    """Why the estimate ``v`` holds (a :class:`VehicleState`, or the flight's view of it
    with its own admitted position, :class:`ibsmc_offboard.flight.view.EstimateView`) is
    not healthy enough to fly on, or None if it is."""
    if v.heartbeat is None:
        return "no heartbeat"
    if v.position is None:
        return "no local position estimate"
    if v.attitude is None:
        return "no attitude estimate"
    if v.age_s("position", now_s) > max_age_s:
        return f"local position is {v.age_s('position', now_s):.2f} s old"
    if v.age_s("attitude", now_s) > max_age_s:
        return f"attitude is {v.age_s('attitude', now_s):.2f} s old"
    if v.origin is None:
        return "no local origin (GPS_GLOBAL_ORIGIN / HOME_POSITION)"
    return None


_HANDLERS: dict[str, Any] = {
    "HEARTBEAT": VehicleState._on_heartbeat,
    "LOCAL_POSITION_NED": VehicleState._on_local_position,
    "ODOMETRY": VehicleState._on_odometry,
    "ATTITUDE": VehicleState._on_attitude,
    "ATTITUDE_QUATERNION": VehicleState._on_attitude_quaternion,
    "ATTITUDE_TARGET": VehicleState._on_attitude_target,
    "EXTENDED_SYS_STATE": VehicleState._on_extended_sys_state,
    "GPS_GLOBAL_ORIGIN": VehicleState._on_gps_global_origin,
    "HOME_POSITION": VehicleState._on_home_position,
    "SYS_STATUS": VehicleState._on_sys_status,
    "BATTERY_STATUS": VehicleState._on_battery_status,
    "STATUSTEXT": VehicleState._on_statustext,
    "PARAM_VALUE": VehicleState._on_param_value,
    "COMMAND_ACK": VehicleState._on_command_ack,
    "TIMESYNC": VehicleState._on_timesync,
}
