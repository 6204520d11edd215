"""The flight's inputs: :class:`FlightConfig` (what ``ibsmc-fly`` asks for), the constants
the flight runs by (PX4's parameters it reads, the watchdogs' limits, the streams it sets)
and the uplink budget of a radio link (docs/reliability.md C8)."""

from __future__ import annotations

import math
import signal
from dataclasses import dataclass
from pathlib import Path
from typing import Literal

from .. import publish
from ..errors import UsageError
from ..failsafe import HEARTBEAT_TIMEOUT_S, Action, FailsafeConfig
from ..flightcontrol import MPC_THR_XY_MARG_DEFAULT
from ..mavlink.codec import MavCodec
from ..mavlink.px4 import (
    MAV_COMP_ID_MISSIONPLANNER,
    MAV_COMP_ID_ONBOARD_COMPUTER,
    MAV_TYPE_GCS,
    MAV_TYPE_ONBOARD_CONTROLLER,
    QGC_SYSTEM_ID,
)
from ..mavlink.signing import SigningConfig, load_signing_key
from ..mavlink.transport import parse_url
from ..params import CONFIG_DIR
from .controllers import CONTROLLERS, controller_names, longest_setpoint_message
from .tracker import COM_OF_LOSS_T_DEFAULT_S, MPC_TILTMAX_LND_DEFAULT_DEG

#: ``--identity gcs``: a ground station's ids (QGroundControl's own 255/190)
GCS_SYSTEM_ID = QGC_SYSTEM_ID
GCS_COMPONENT_ID = MAV_COMP_ID_MISSIONPLANNER
#: ``--identity onboard`` (the default): PX4's MavlinkReceiver::handle_message_heartbeat
#: takes a heartbeat only from the vehicle's own system id or of type GCS, and files it
#: by type: type 18 from the vehicle's system id is the onboard computer
#: (Commander::dataLinkCheck, COM_OBC_LOSS_T), type 6 the ground-station link that
#: NAV_DLL_ACT watches. A companion that says GCS hides a real ground station's loss.
ONBOARD_COMPONENT_ID = MAV_COMP_ID_ONBOARD_COMPUTER
MAV_AUTOPILOT_INVALID = 8
MAV_STATE_ACTIVE = 4
MAV_FRAME_LOCAL_NED = 1
POSITION_MASK_YAW_RATE_IGNORE = 2048

MSG_ATTITUDE_QUATERNION = 31
MSG_LOCAL_POSITION_NED = 32
MSG_GPS_GLOBAL_ORIGIN = 49
MSG_ATTITUDE_TARGET = 83
MSG_HOME_POSITION = 242
MSG_EXTENDED_SYS_STATE = 245
#: Onboard-mode streams the flight does not use (PX4 Mavlink::configure_streams_to_default),
#: switched off on the link:
#: ATTITUDE (ATTITUDE_QUATERNION is used), HIGHRES_IMU, GLOBAL_POSITION_INT, ALTITUDE,
#: VFR_HUD, TIMESYNC, POSITION_TARGET_LOCAL_NED, ESTIMATOR_STATUS, NAV_CONTROLLER_OUTPUT,
#: SERVO_OUTPUT_RAW, GPS_RAW_INT, POSITION_TARGET_GLOBAL_INT. ODOMETRY (30 Hz by
#: default, a third of the datagrams the client woke for) is slowed to 5 Hz: only its
#: reset_counter is used (estimator resets, :mod:`ibsmc_offboard.estimate`).
UNUSED_STREAMS = (30, 105, 33, 141, 74, 111, 85, 230, 62, 36, 24, 87)
MSG_ODOMETRY = 331
ODOMETRY_RATE_HZ = 5.0
#: Before a failsafe command, read what waits in the inbox for at most this long (wall):
#: the newest heartbeat says whether PX4 has already left OFFBOARD by itself.
CATCH_UP_S = 0.5
#: A heartbeat is the vehicle's current mode while the telemetry is at most this much
#: vehicle time newer than it (PX4 sends it at 1 Hz); older, the next one (waited for at
#: most HEARTBEAT_WAIT_S, wall) decides whether to command a failsafe mode.
HEARTBEAT_CURRENT_S = 1.3
HEARTBEAT_WAIT_S = 1.5
#: Wait this long (wall) for GPS_GLOBAL_ORIGIN (requested every 0.5 s) before taking
#: HOME_POSITION moved back by its local x, y, z as the origin.
ORIGIN_WAIT_S = 3.0
#: The local origin moving more than this (m) is an EKF origin reset: the waypoints'
#: frame is gone (home's implied origin carries ~1 cm of lat/lon rounding, 1e-7 deg).
ORIGIN_SHIFT_MAX_M = 0.5
#: TIMESYNC answers needed to judge the loop delay before OFFBOARD, and how long (wall)
#: the check waits for them.
MIN_RTT_SAMPLES = 3
DELAY_SAMPLES_WAIT_S = 3.0
#: The pre-OFFBOARD judgement is of the loop as it is now: the newest DELAY_JUDGED
#: answers, once they are all within what the gains tolerate or DELAY_SETTLE_S of wall
#: time has passed (a simulator that ran ahead of the client during its preflight, then
#: waits for it in lockstep, answers late until the client has caught up; a slow link
#: never settles and is judged as it is)
DELAY_JUDGED = 5
DELAY_SETTLE_S = 3.0
#: A TIMESYNC request goes out every this much vehicle time, before and during the flight
#: (PX4 sends its own at 10 Hz on an onboard link; 28 bytes each); over a radio (a baud
#: rate known) every RADIO_TIMESYNC_PERIOD_S, to leave the uplink to the setpoints.
TIMESYNC_PERIOD_S = 0.1
RADIO_TIMESYNC_PERIOD_S = 0.5
#: The loop delay may exceed what the gains tolerate for at most this long in flight
#: before the flight stops, in vehicle time and in wall time: one late answer is not a
#: slow link, and a simulator stalled by its host jumps its clock (300 ms of wall time
#: are 1.8 s of vehicle time at 6x) while a radio's delay lasts.
DELAY_GRACE_S = 0.3
DELAY_GRACE_WALL_S = 0.5
#: This many frames failing their signature with none passing: the vehicle signs with
#: another key (a few: a corrupted frame or two on a radio must not decide it).
WRONG_KEY_FRAMES = 20
#: After a takeover or disarm decision, wait at most this long (wall) for the next
#: timestamped sample before ending: a rebooted vehicle's first HEARTBEAT (Hold,
#: disarmed) may come before its first sample on the new clock, and the flight should end
#: saying what happened (docs/reliability.md E3). Normally the next sample comes within 20 ms.
REBOOT_SETTLE_S = 0.3

#: Signals that mean "stop": SIGINT (Ctrl-C), SIGTERM (systemd, a container stop, a
#: supervisor) and SIGHUP (the terminal went away) all do what Ctrl-C does, counted
#: together: the first a controlled landing, the second Hold and exit (130).
INTERRUPT_SIGNALS = (signal.SIGINT, signal.SIGTERM, signal.SIGHUP)
SIGNAL_NAMES = {signal.SIGINT: "Ctrl-C", signal.SIGTERM: "SIGTERM", signal.SIGHUP: "SIGHUP"}

PARAMS = ("MPC_THR_HOVER", "MPC_THR_MIN", "MPC_THR_MAX", "MPC_THR_XY_MARG", "MPC_TILTMAX_AIR",
          "MPC_TILTMAX_LND", "COM_OF_LOSS_T")
PARAM_DEFAULTS = {"MPC_THR_MIN": 0.12, "MPC_THR_MAX": 1.0,
                  "MPC_THR_XY_MARG": MPC_THR_XY_MARG_DEFAULT, "MPC_TILTMAX_AIR": 45.0,
                  "MPC_TILTMAX_LND": MPC_TILTMAX_LND_DEFAULT_DEG,
                  "COM_OF_LOSS_T": COM_OF_LOSS_T_DEFAULT_S}   # PX4's defaults

PREFLIGHT_STREAM_S = 1.0        # stream >= 1 s before OFFBOARD (offboardCheck.cpp), vehicle time
GROUND_IDLE_S = 0.3             # idle thrust this long before the disarm command
STATUS_PERIOD_S = 1.0 / publish.PUBLISH_RATE_HZ
#: Longest sleep of the command/watchdog task: it wakes at the next command retry and at
#: the moment the latest telemetry would go stale, and at least this often (a timer
#: wake-up costs about 0.1 ms of CPU on a small VM: polling at 100 Hz was 1.3 % of a core).
PUMP_MAX_SLEEP_S = 0.05
#: in lockstep, wall seconds without a datagram from the vehicle before the link counts
#: as lost (the flight's clock is the vehicle's, which a dead simulator stops)
LOCKSTEP_SILENCE_S = 10.0
#: in lockstep, the frames of one answer gathered into a datagram up to this size (bytes;
#: under an Ethernet MTU of 1500 less the IP and UDP headers)
CORK_BYTES = 1200
#: MAVLink MAV_STATE_POWEROFF: the heartbeat's "will shut down now" (a lockstep goodbye)
MAV_STATE_POWEROFF = 7
#: in lockstep, a wall-clock gap this long in this process's own event loop (it was
#: stopped or starved) means the simulator has given up waiting for it (ibsmc-sim
#: --lockstep-grace, 5 s) and flown on: the telemetry held is stale
LOCKSTEP_STALL_S = 4.0
#: in lockstep, how often (wall s) the loop notes that it runs and wakes the waits
LOCKSTEP_WATCH_S = 0.25
#: in lockstep, loop iterations a settle may take at most (sitl_mock.clock: a tick is
#: answered once what it set off has run)
SETTLE_MAX_ROUNDS = 200

#: a name of the controller registry (:data:`.controllers.CONTROLLERS`)
ControllerName = str


@dataclass(frozen=True)
class FlightConfig:
    """Everything ``ibsmc-fly`` needs (the CLI builds it; tests build it directly)."""

    mission: Path
    connect: str = "udp://:14540"
    airframe: Path = CONFIG_DIR / "airframe_x.yaml"
    gains: Path = CONFIG_DIR / "gains_flight.yaml"
    rate_hz: float = 50.0
    log_path: Path | None = None
    controller: ControllerName = "ibsmc"
    # 0.75 s (wall): a 0.5 s link drop rides through even at real time; PX4's own
    # COM_OF_LOSS_T (1 s, vehicle time) is the backstop
    telemetry_timeout_s: float = 0.75
    heartbeat_timeout_s: float = HEARTBEAT_TIMEOUT_S
    failsafe: Literal["hold", "land"] = "hold"
    timeout_s: float = 30.0            # wall: find the vehicle, preflight
    battery_min_pct: float = 20.0
    max_error_m: float = 5.0           # tracking-error failsafe (desired - estimate, 3-D)
    start_at_s: float | None = None    # vehicle time (since boot) to switch to OFFBOARD at
    estimate_hover: bool = True
    waypoint_radius_m: float = 0.5     # tolerance beyond each waypoint's blend radius
    command_timeout_s: float = 0.5
    command_retries: int = 5
    handle_sigint: bool = True
    laps: int = 1                      # fly the mission's waypoints this many times
    signing_key: Path | None = None    # MAVLink 2 signing key file (never printed)
    signing_require: bool = True
    signing_timestamp: Path | None = None   # default: the key file + ".ibsmc-fly.ts"
    #: the radio's baud rate when the link runs over one (serial URLs carry their own);
    #: the uplink must fit half of it (:meth:`check_link_budget`). None: not a radio
    link_baud: int | None = None
    #: fly only this system id (None: the first PX4 autopilot heard on the link)
    system_id: int | None = None
    #: refuse to fly when the measured loop delay exceeds the gains' loop_delay_max_s,
    #: and stop (Hold, or Land) when it does in flight
    delay_check: bool = True
    #: design the position gains for this vehicle and link (``--gains auto``,
    #: :mod:`ibsmc_offboard.autogains`); ``gains`` then only gives the rotational set
    auto_gains: bool = False
    #: with auto_gains: measure the loop, design, print, exit 0 before OFFBOARD (i23)
    show_design: bool = False
    #: what ibsmc-fly says it is: "onboard" (the vehicle's system id, component 191,
    #: MAV_TYPE_ONBOARD_CONTROLLER) or "gcs" (255/190, MAV_TYPE_GCS: a bench without any
    #: ground station where NAV_DLL_ACT > 0 would deny arming; it masks PX4's
    #: data-link-loss failsafe)
    identity: Literal["onboard", "gcs"] = "onboard"
    #: the component id it sends from (None: 191 onboard, 190 gcs)
    component_id: int | None = None
    #: the vehicle is a lockstep simulator (``ibsmc-sim --lockstep``): the flight's clock
    #: (timeouts, retries, heartbeat, watchdogs, the log) is the vehicle's time, each of
    #: the vehicle's TIMESYNC requests is answered once what the telemetry before it set
    #: off has run, and the design runs inline: the same seed flies the same flight on any
    #: host load. Never against a real vehicle: its clock would then be the only watchdog
    lockstep: bool = False

    def __post_init__(self) -> None:
        if not (math.isfinite(self.rate_hz) and 5.0 <= self.rate_hz <= 500.0):
            raise ValueError(f"control rate {self.rate_hz} Hz outside 5..500 Hz")
        if not (math.isfinite(self.telemetry_timeout_s) and self.telemetry_timeout_s > 0):
            raise ValueError("telemetry timeout must be > 0 s")
        if not (math.isfinite(self.heartbeat_timeout_s) and self.heartbeat_timeout_s > 0):
            raise ValueError("heartbeat timeout must be > 0 s")
        if not (math.isfinite(self.timeout_s) and self.timeout_s > 0):
            raise ValueError("timeout must be > 0 s")
        if not self.max_error_m > 0:
            raise ValueError("max error must be > 0 m")
        if self.controller not in CONTROLLERS:
            raise ValueError(f"unknown controller {self.controller!r} "
                             f"({controller_names()})")
        if self.failsafe not in ("hold", "land"):
            raise ValueError(f"unknown failsafe {self.failsafe!r} (hold or land)")
        if not 1 <= self.laps <= 10_000:
            raise ValueError(f"laps {self.laps} outside 1..10000")
        if self.system_id is not None and not 1 <= self.system_id <= 255:
            raise ValueError(f"system id {self.system_id} outside 1..255")
        if self.link_baud is not None and not 1200 <= self.link_baud <= 10_000_000:
            raise ValueError(f"link baud {self.link_baud} outside 1200..10000000")
        if self.identity not in ("onboard", "gcs"):
            raise ValueError(f"unknown identity {self.identity!r} (onboard or gcs)")
        if self.component_id is not None and not 1 <= self.component_id <= 255:
            raise ValueError(f"component id {self.component_id} outside 1..255")
        if self.component_id == 1:
            raise ValueError("component id 1 is the autopilot's own (MAV_COMP_ID_AUTOPILOT1)")

    def failsafe_config(self, *, geofence_radius_m: float = math.inf,
                        height_max_m: float = math.inf) -> FailsafeConfig:
        """The failsafe rules' settings (:class:`~ibsmc_offboard.failsafe.FailsafeConfig`),
        built here only: at the start of a flight, and at the plan with the mission's
        geofence and height limit (its envelope)."""
        return FailsafeConfig(
            telemetry_timeout_s=self.telemetry_timeout_s,
            heartbeat_timeout_s=self.heartbeat_timeout_s,
            stale_action=Action.LAND if self.failsafe == "land" else Action.HOLD,
            geofence_radius_m=geofence_radius_m, height_max_m=height_max_m,
            battery_min_pct=self.battery_min_pct, tracking_error_max_m=self.max_error_m)

    def own_ids(self, vehicle_system_id: int | None) -> tuple[int, int, int]:
        """(system id, component id, MAV_TYPE) ibsmc-fly sends as. Onboard: the vehicle's
        system id once it is known (before: ``system_id``, else 1; PX4 ignores a type-18
        heartbeat from another system, so the first hello is harmless either way)."""
        if self.identity == "gcs":
            return (GCS_SYSTEM_ID, self.component_id or GCS_COMPONENT_ID, MAV_TYPE_GCS)
        sysid = vehicle_system_id or self.system_id or 1
        return (sysid, self.component_id or ONBOARD_COMPONENT_ID, MAV_TYPE_ONBOARD_CONTROLLER)

    def radio_baud(self) -> int:
        """The baud rate the uplink is budgeted against (0: none known)."""
        if self.link_baud is not None:
            return self.link_baud
        endpoint = parse_url(self.connect)
        return endpoint.baud if endpoint.scheme == "serial" else 0

    def check_link_budget(self) -> float | None:
        """The share of the radio's serial capacity the uplink needs (None: no radio);
        UsageError if more than UPLINK_SHARE, naming the largest rate that fits."""
        baud = self.radio_baud()
        if baud <= 0:
            return None
        signed = self.signing_key is not None
        capacity = baud / 10.0                          # bytes/s, 8N1
        need = uplink_bytes_per_s(self.rate_hz, self.controller, signed)
        if need > UPLINK_SHARE * capacity:
            fits = max_rate_for(UPLINK_SHARE * capacity, self.controller, signed)
            hint = (f"use --rate {math.floor(fits)} or less" if fits >= 5.0 else
                    "this link is too slow for a setpoint stream of 5 Hz")
            raise UsageError(
                f"--rate {self.rate_hz:g} Hz needs {need:.0f} B/s of uplink"
                f"{' (signed)' if signed else ''}, {100 * need / capacity:.0f} % of a "
                f"{baud}-baud link; at most {100 * UPLINK_SHARE:.0f} % may be used: {hint}")
        return need / capacity

    def signing_config(self) -> SigningConfig | None:
        """The codec's signing (ConfigError naming the key file if it is unusable)."""
        if self.signing_key is None:
            return None
        ts = self.signing_timestamp or self.signing_key.with_name(
            self.signing_key.name + ".ibsmc-fly.ts")
        return SigningConfig(load_signing_key(self.signing_key), link_id=0,
                             require=self.signing_require, timestamp_store=ts)


#: A serial radio carries baud / 10 bytes a second (8N1). ibsmc-fly's uplink may take at
#: most half of it (docs/reliability.md C8): the rest is for resends, commands and the ground
#: station sharing a half-duplex radio.
UPLINK_SHARE = 0.5
SIGNATURE_LEN = 13              # bytes a MAVLink 2 signature adds to a frame
GCS_HEARTBEAT_HZ = 1.0


def _uplink_frames(controller: ControllerName) -> tuple[int, float, float]:
    """(bytes per control tick; bytes and frames per second besides), unsigned, at their
    longest (every field non-zero, so nothing is trimmed from a payload)."""
    codec = MavCodec(GCS_SYSTEM_ID, GCS_COMPONENT_ID)
    mav = codec.mav
    sp = longest_setpoint_message(mav, CONTROLLERS[controller])
    hb = mav.heartbeat_encode(MAV_TYPE_ONBOARD_CONTROLLER, MAV_AUTOPILOT_INVALID, 1, 1, 4)
    ts = mav.timesync_encode(0, 2 ** 63 - 1)
    status = publish.status_messages(mav, 1, "trajectory", (0.1, 0.1, 0.1), (1.0, 1.0, 1.0))
    per_s = GCS_HEARTBEAT_HZ * len(codec.encode(hb)) + publish.PUBLISH_RATE_HZ * sum(
        len(codec.encode(m)) for m in status) + len(codec.encode(ts)) / RADIO_TIMESYNC_PERIOD_S
    frames_per_s = GCS_HEARTBEAT_HZ + publish.PUBLISH_RATE_HZ * len(status) \
        + 1.0 / RADIO_TIMESYNC_PERIOD_S
    return len(codec.encode(sp)), per_s, frames_per_s


def uplink_bytes_per_s(rate_hz: float, controller: ControllerName, signed: bool) -> float:
    """What ibsmc-fly sends a second in flight: the setpoints at ``rate_hz``, its
    heartbeat and the status it publishes for the ground station (commands are rare)."""
    tick, rest, frames = _uplink_frames(controller)
    sig = SIGNATURE_LEN if signed else 0
    return rate_hz * (tick + sig) + rest + frames * sig


def max_rate_for(budget_bytes_s: float, controller: ControllerName, signed: bool) -> float:
    """The highest control rate whose uplink fits ``budget_bytes_s``."""
    base = uplink_bytes_per_s(0.0, controller, signed)
    per_tick = uplink_bytes_per_s(1.0, controller, signed) - base
    return max(0.0, (budget_bytes_s - base) / per_tick)
