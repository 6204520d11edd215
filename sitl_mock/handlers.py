"""The mock autopilot's incoming MAVLink: one handler per message kind.

PX4 mavlink_receiver.cpp and Commander.cpp (v1.16): commands for another system id or
component are ignored; every command for us gets one COMMAND_ACK on the link it came in
on (unsupported ones: 3); SET_ATTITUDE_TARGET / SET_POSITION_TARGET_* are parsed with
PX4's type_mask rules, and setpoints that are non-finite or out of range (|position| >
1e4 m, |velocity| > 100 m/s, |acceleration| > 100 m/s^2, |rate| > 50 rad/s, thrust
outside [-1, 1], a quaternion of norm outside [0.5, 2]) are rejected and counted; the
parameter protocol; TIMESYNC requests answered; MANUAL_CONTROL; PX4's mission protocol
on every link (:mod:`sitl_mock.mission`); SETUP_SIGNING (:mod:`sitl_mock.signing`).
Messages that are not addressed to us are forwarded between the offboard and GCS links as
PX4's ``-f`` does (NAMED_VALUE_FLOAT, DEBUG_VECT, ...).

Every handler is called as ``handler(rx, msg)``: :class:`Inbound` says which link the
message came in on, which system sent it and the vehicle time it counts at. Everything a
message made the vehicle do (a command accepted, a setpoint used, a parameter or the key
changed) is counted per sending system id in ``acted``.
"""

from __future__ import annotations

import logging
import math
import time
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

from ibsmc_offboard.mavlink.codec import mavlink2 as mav
from ibsmc_offboard.mavlink.signing import SigningState

from .commander import Severity
from .controlport import finite
from .endpoints import MavEndpoint
from .mission import MISSION_MESSAGES, MissionProtocol
from .params import INT32
from .power import PowerCycle
from .px4_defs import (
    MAV_TYPE_GCS,
    MAV_TYPE_ONBOARD_CONTROLLER,
    MavCmd,
    MavResult,
    param_from_wire,
    param_id_str,
    param_to_wire,
)
from .setpoints import (
    MAX_RATE_RAD_S,
    all_finite,
    check_trajectory,
    no_inf,
    thrust_body,
    trajectory_from_masks,
)
from .signing import VehicleSigning
from .status import SimStats
from .streams import SILENT_STREAMS, STREAM_NAMES, Telemetry
from .vehicle import Vehicle

log = logging.getLogger("sitl_mock")

NAN = float("nan")
COMP_ID = 1
_GLOBAL_FRAMES = (0, 3, 5, 6, 10, 11)


@dataclass(slots=True)
class Inbound:
    """The context of the message being handled."""

    ep: MavEndpoint          # the link it came in on (replies go back on it)
    src: int                 # the sending system id (what it made happen is counted so)
    t_ref: float             # the vehicle time it counts at: its arrival, or held to


class MessageHandlers:
    """The handlers of one simulator, by message kind (:meth:`handle`).

    They act on the simulator's parts, given here: the vehicle, its telemetry, the mission
    protocol, signing, the links (the simulator's list, as it grows), the counters, the
    power (a pending reboot silences Commander) and ``texts_now`` (send the pending
    STATUSTEXT at once)."""

    def __init__(self, sysid: int, vehicle: Vehicle, telemetry: Telemetry,
                 missions: MissionProtocol, signing: VehicleSigning,
                 endpoints: list[MavEndpoint], power: PowerCycle, *, stats: SimStats,
                 acted: dict[int, dict[str, int]], boot_commands: deque[dict[str, Any]],
                 texts_now: Callable[[float], None]) -> None:
        self.sysid = sysid
        self.vehicle = vehicle
        self.telemetry = telemetry
        self.missions = missions
        self.signing = signing
        self.endpoints = endpoints
        self.power = power
        self.stats = stats
        self.acted = acted
        self.boot_commands = boot_commands
        self.texts_now = texts_now
        #: the vehicle time of the setpoint acted on since the last physics step (NaN:
        #: none); the run loop reads and clears it (the input age)
        self.sp_ref_t = NAN
        self._last_signing_text = -1e9
        self.table: dict[str, Callable[[Inbound, Any], None]] = {
            "HEARTBEAT": self._on_heartbeat, "COMMAND_LONG": self._on_command_long,
            "COMMAND_INT": self._on_command_int, "SET_MODE": self._on_set_mode,
            "SET_ATTITUDE_TARGET": self._on_set_attitude_target,
            "SET_POSITION_TARGET_LOCAL_NED": self._on_set_position_target_local_ned,
            "SET_POSITION_TARGET_GLOBAL_INT": self._on_set_position_target_global_int,
            "PARAM_REQUEST_LIST": self._on_param_request_list,
            "PARAM_REQUEST_READ": self._on_param_request_read, "PARAM_SET": self._on_param_set,
            "TIMESYNC": self._on_timesync, "MANUAL_CONTROL": self._on_manual_control,
            "SETUP_SIGNING": self._on_setup_signing,
        }
        for kind in MISSION_MESSAGES:
            self.table[kind] = self._on_mission

    def handle(self, rx: Inbound, msg: Any) -> None:
        """Act on one message (forward it if no handler takes its kind); an error in a
        handler is counted, never raised."""
        kind = msg.get_type()
        handler = self.table.get(kind)
        try:
            if handler is not None:
                handler(rx, msg)
            else:
                self._maybe_forward(rx, msg)
        except Exception:  # never crash on a message: count it and go on
            self.stats.handler_errors += 1
            log.debug("error handling %s", kind, exc_info=True)

    def _acted(self, rx: Inbound, kind: str) -> None:
        by = self.acted.setdefault(rx.src, {})
        by[kind] = by.get(kind, 0) + 1
        if kind == "setpoint":
            if self.sp_ref_t == self.sp_ref_t:
                self.stats.setpoints_superseded += 1   # replaced before a step used it
            self.sp_ref_t = rx.t_ref

    def _maybe_forward(self, rx: Inbound, msg: Any) -> None:
        """PX4 ``-f`` (mavlink_main.cpp ``Mavlink::forward_message``): pass on every
        message except one addressed to the autopilot alone (target system and component
        both ours), whoever sent it: the onboard controller shares the vehicle's system
        id, and its status must reach the ground station."""
        ep = rx.ep
        if not ep.forwarding:
            return
        if getattr(msg, "target_system", 0) == self.sysid \
                and getattr(msg, "target_component", 0) == COMP_ID:
            return
        frame = bytes(msg.get_msgbuf())
        t = self.vehicle.t
        for other in self.endpoints:
            if other is not ep and other.forwarding:
                other.send_frame(frame, t)
                ep.stats.forwarded += 1
                self._acted(rx, "forwarded")

    def _for_us(self, ep: MavEndpoint, msg: Any, *, allow_broadcast: bool) -> bool:
        ts = getattr(msg, "target_system", 0)
        tc = getattr(msg, "target_component", 0)
        ok = (ts == self.sysid or (allow_broadcast and ts == 0)) and tc in (COMP_ID, 0)
        if not ok:
            ep.stats.ignored += 1
        return ok

    # ------------------------------------------------------- heartbeat, commands

    def _on_heartbeat(self, rx: Inbound, msg: Any) -> None:
        """PX4's MavlinkReceiver::handle_message_heartbeat: a heartbeat counts only from
        the vehicle's own system id or with type GCS, and is filed by its type: GCS ->
        the ground-station link (NAV_DLL_ACT), ONBOARD_CONTROLLER -> the onboard computer
        (COM_OBC_LOSS_T); Commander::dataLinkCheck watches both."""
        if msg.type == MAV_TYPE_GCS or msg.get_srcSystem() == self.sysid:
            rx.ep.gcs_heartbeat_wall = rx.ep.link_clock()
            log.debug("heartbeat type %d on %s from %d/%d", msg.type, rx.ep.name,
                      msg.get_srcSystem(), msg.get_srcComponent())
            c = self.vehicle.commander
            if msg.type == MAV_TYPE_GCS:
                c.gcs_heartbeat(time.monotonic())         # ground stations beat in wall time
            elif msg.type == MAV_TYPE_ONBOARD_CONTROLLER:
                c.onboard_heartbeat(c.link_clock())
        self._maybe_forward(rx, msg)

    def _ack(self, ep: MavEndpoint, msg: Any, command: int, result: int) -> None:
        ack = self.telemetry.m.command_ack_encode(command, int(result), 0, 0,
                                                  msg.get_srcSystem(), msg.get_srcComponent())
        ep.send(ack, self.vehicle.t)

    def _on_command_long(self, rx: Inbound, msg: Any) -> None:
        params = [msg.param1, msg.param2, msg.param3, msg.param4, msg.param5, msg.param6,
                  msg.param7]
        self._command(rx, msg, msg.command, params, frame=None)

    def _on_command_int(self, rx: Inbound, msg: Any) -> None:
        if msg.frame in _GLOBAL_FRAMES:
            x, y = msg.x * 1e-7, msg.y * 1e-7
        else:
            x, y = float(msg.x), float(msg.y)
        params = [msg.param1, msg.param2, msg.param3, msg.param4, x, y, msg.z]
        self._command(rx, msg, msg.command, params, frame=msg.frame)

    def _command(self, rx: Inbound, msg: Any, cmd: int, p: list[float],
                 frame: int | None) -> None:
        ep = rx.ep
        broadcast_ok = cmd in (MavCmd.REQUEST_AUTOPILOT_CAPABILITIES,
                               MavCmd.REQUEST_PROTOCOL_VERSION)
        if not self._for_us(ep, msg, allow_broadcast=broadcast_ok):
            return                      # v1.16: mis-targeted commands are ignored
        self.stats.commands += 1
        v = self.vehicle
        t = v.t
        if cmd == MavCmd.SET_MESSAGE_INTERVAL:
            result = self._set_message_interval(ep, p)
        elif cmd == MavCmd.REQUEST_MESSAGE:
            result = self._request_message(ep, p)
        elif cmd == MavCmd.REQUEST_AUTOPILOT_CAPABILITIES:
            ep.send(self.telemetry.autopilot_version(), t)
            result = MavResult.ACCEPTED
        elif cmd == MavCmd.GET_HOME_POSITION:
            home = self.telemetry.home_position(ep.streams)
            if home is not None:
                ep.send(home, t)
            result = MavResult.ACCEPTED if home is not None else MavResult.FAILED
        elif self.power.pending:
            # an accepted reboot is pending: PX4's Commander spins in its reboot loop and
            # answers nothing more (the mavlink module, above, still does)
            self._note_command(msg, cmd, p, None)
            return
        elif cmd == MavCmd.PREFLIGHT_REBOOT_SHUTDOWN:
            result = self.power.reboot_command(p, t)
        else:
            if cmd == MavCmd.DO_REPOSITION and frame in (3, 6):
                home = v.commander.home        # relative altitude -> AMSL
                p[6] = p[6] + home.alt if home is not None and math.isfinite(p[6]) else p[6]
            result = v.commander.command(cmd, p, t, msg.get_srcComponent()).result
        if result in (MavResult.ACCEPTED, MavResult.IN_PROGRESS):
            self._acted(rx, "command")
        self._note_command(msg, cmd, p, int(result))
        self.texts_now(t)
        self._ack(ep, msg, cmd, result)

    def _note_command(self, msg: Any, cmd: int, p: list[float], result: int | None) -> None:
        self.boot_commands.append({"t": self.vehicle.t, "src": msg.get_srcSystem(),
                                   "command": int(cmd), "params": [finite(x) for x in p[:3]],
                                   "result": result})

    def _set_message_interval(self, ep: MavEndpoint, p: list[float]) -> int:
        if not all_finite(p[0], p[1]):
            return MavResult.FAILED
        msg_id = int(round(p[0]))
        name = STREAM_NAMES.get(msg_id)
        if name is None:
            silent = SILENT_STREAMS.get(msg_id)
            if silent is None:
                return MavResult.FAILED  # PX4 has no such stream
            ep.streams.silent[silent] = p[1] * 1e-6 if p[1] > 0 else None
            return MavResult.ACCEPTED
        if name == "HEARTBEAT":
            return MavResult.FAILED     # PX4: HEARTBEAT is a constant-rate stream
        ep.streams.set_interval(name, p[1], self.vehicle.t)
        return MavResult.ACCEPTED

    def _request_message(self, ep: MavEndpoint, p: list[float]) -> int:
        if not math.isfinite(p[0]):
            return MavResult.DENIED
        msg_id = int(round(p[0]))
        t = self.vehicle.t
        tm = self.telemetry
        if msg_id == mav.MAVLINK_MSG_ID_AUTOPILOT_VERSION:
            ep.send(tm.autopilot_version(), t)
            return MavResult.ACCEPTED
        if msg_id == mav.MAVLINK_MSG_ID_MESSAGE_INTERVAL:
            other = int(round(p[1])) if math.isfinite(p[1]) else -1
            name = STREAM_NAMES.get(other) or SILENT_STREAMS.get(other)
            interval = ep.streams.interval_us(name) if name else 0
            ep.send(tm.m.message_interval_encode(other, interval), t)
            return MavResult.ACCEPTED
        name = STREAM_NAMES.get(msg_id)
        if name is None:
            return MavResult.DENIED
        msg = tm.build(name, ep.streams, forced=True)
        if msg is None:
            return MavResult.DENIED     # no data yet (e.g. HOME_POSITION before a fix)
        ep.send(msg, t)
        return MavResult.ACCEPTED

    def _on_set_mode(self, rx: Inbound, msg: Any) -> None:
        if msg.target_system != self.sysid:
            rx.ep.stats.ignored += 1
            return
        main = (msg.custom_mode >> 16) & 0xFF
        sub = (msg.custom_mode >> 24) & 0xFF
        v = self.vehicle
        params = [float(msg.base_mode), float(main), float(sub), NAN, NAN, NAN, NAN]
        if self.power.pending:
            self._note_command(msg, MavCmd.DO_SET_MODE, params, None)
            return                       # Commander in its reboot loop (see _command)
        res = v.commander.command(MavCmd.DO_SET_MODE, params, v.t, msg.get_srcComponent())
        self._note_command(msg, MavCmd.DO_SET_MODE, params, int(res.result))
        if res.result == MavResult.ACCEPTED:
            self._acted(rx, "command")
        self._ack(rx.ep, msg, MavCmd.DO_SET_MODE, res.result)

    # --------------------------------------------------------------- setpoints

    def _reject(self, why: str) -> None:
        self.stats.rejected_setpoints += 1
        log.debug("setpoint rejected: %s", why)

    def _setpoints_allowed(self, ep: MavEndpoint, msg: Any) -> bool:
        return self._for_us(ep, msg, allow_broadcast=True) \
            and self.vehicle.params.get_int("MAV_FWDEXTSP") == 1

    def _loop_delay(self, msg: Any) -> None:
        """Vehicle time from the telemetry sample a setpoint was computed from (its
        time_boot_ms, as ibsmc-fly stamps it) to the setpoint's arrival: the whole loop
        delay (downlink, client, uplink), for the status report."""
        tb = getattr(msg, "time_boot_ms", 0)
        if tb <= 0:
            return
        d = self.vehicle.time_boot - tb / 1000.0
        if -0.1 < d < 60.0:
            st = self.stats
            st.loop_delay_n += 1
            st.loop_delay_sum += d
            st.loop_delay_max = max(st.loop_delay_max, d)
            if d > 0.5:
                st.loop_delay_over_500ms += 1

    def _on_set_attitude_target(self, rx: Inbound, msg: Any) -> None:
        if not self._setpoints_allowed(rx.ep, msg):
            return
        self._loop_delay(msg)
        mask = msg.type_mask
        attitude = not mask & 128
        body_rates = not mask & 1 and not mask & 2
        thrust_body_set = bool(mask & 32)
        if not (attitude or body_rates):
            return                          # PX4 publishes nothing: not a signal either
        q = tuple(msg.q)
        rates = (msg.body_roll_rate, msg.body_pitch_rate, msg.body_yaw_rate)
        thrust = msg.thrust
        if attitude:
            n = math.sqrt(sum(c * c for c in q)) if all_finite(*q) else NAN
            if not 0.5 <= n <= 2.0:
                return self._reject(f"quaternion {q} (norm {n})")
            qn = (q[0] / n, q[1] / n, q[2] / n, q[3] / n)
            yawspeed = NAN if mask & 4 else rates[2]
            if not (no_inf(yawspeed) and (yawspeed != yawspeed
                                           or abs(yawspeed) <= MAX_RATE_RAD_S)):
                return self._reject(f"yaw rate {yawspeed}")
            if thrust_body_set:
                tb = thrust_body(msg)
                if not (all_finite(*tb) and all(abs(c) <= 1.0 for c in tb)):
                    return self._reject(f"thrust_body {tb}")
                collective = -tb[2]         # a multicopter uses the z component only
            elif mask & 64:
                collective = 0.0            # throttle ignored: PX4 flies with zero thrust
            else:
                if not (math.isfinite(thrust) and -1.0 <= thrust <= 1.0):
                    return self._reject(f"thrust {thrust}")
                collective = thrust
            self.vehicle.offboard_attitude(self.vehicle.t, qn, min(1.0, max(0.0, collective)),
                                           yawspeed, rates if body_rates else None)
            self._acted(rx, "setpoint")
            return
        r = tuple(NAN if mask & bit else x for bit, x in zip((1, 2, 4), rates, strict=True))
        if not all(x != x or (math.isfinite(x) and abs(x) <= MAX_RATE_RAD_S) for x in r):
            return self._reject(f"body rates {r}")
        if mask & 64:
            collective = 0.0
        else:
            if not (math.isfinite(thrust) and -1.0 <= thrust <= 1.0):
                return self._reject(f"thrust {thrust}")
            collective = thrust             # thrust_body is ignored in the rate branch
        self.vehicle.offboard_rates(self.vehicle.t, (r[0], r[1], r[2]),
                                    min(1.0, max(0.0, collective)))
        self._acted(rx, "setpoint")

    def _publish_trajectory(self, rx: Inbound, p: tuple[float, ...], vel: tuple[float, ...],
                            acc: tuple[float, ...], yaw: float, yaw_rate: float) -> None:
        why = check_trajectory(p, vel, acc, yaw, yaw_rate)
        if why is not None:
            return self._reject(why)
        self.vehicle.offboard_trajectory(self.vehicle.t, (p[0], p[1], p[2]),
                                         (vel[0], vel[1], vel[2]), (acc[0], acc[1], acc[2]),
                                         yaw, yaw_rate)
        self._acted(rx, "setpoint")

    def _on_set_position_target_local_ned(self, rx: Inbound, msg: Any) -> None:
        if not self._setpoints_allowed(rx.ep, msg):
            return
        self._loop_delay(msg)
        mask = msg.type_mask
        if mask & 512 and not (mask & 64 and mask & 128 and mask & 256):
            return self._reject("FORCE_SET with acceleration is not supported")
        yaw = NAN if mask & 1024 else msg.yaw
        yaw_rate = NAN if mask & 2048 else msg.yaw_rate
        raw_p = (msg.x, msg.y, msg.z)
        raw_v = (msg.vx, msg.vy, msg.vz)
        raw_a = (msg.afx, msg.afy, msg.afz)
        if msg.coordinate_frame == mav.MAV_FRAME_LOCAL_NED:
            p, vel, acc = trajectory_from_masks(mask, raw_p, raw_v, raw_a)
        elif msg.coordinate_frame == mav.MAV_FRAME_BODY_NED:
            est = self.vehicle.sensors.out
            psi = self.vehicle.yaw_estimate()
            p = (NAN, NAN, NAN)
            if mask & 0x38 == 0x38:
                vel = (NAN, NAN, NAN)
            else:
                bx, by, bz = (0.0 if mask & (8 << k) else raw_v[k] for k in range(3))
                c, s = math.cos(psi), math.sin(psi)
                # yaw only (PX4 mavlink_receiver.cpp handle_message_set_position_target_local_ned)
                vel = (c * bx - s * by, s * bx + c * by, bz)
            if mask & 0x1C0 == 0x1C0:
                acc = (NAN, NAN, NAN)
            else:
                ax, ay, az = (0.0 if mask & (64 << k) else raw_a[k] for k in range(3))
                w, x, y, z = est.q
                acc = ((1 - 2 * (y * y + z * z)) * ax + 2 * (x * y - w * z) * ay
                       + 2 * (x * z + w * y) * az,
                       2 * (x * y + w * z) * ax + (1 - 2 * (x * x + z * z)) * ay
                       + 2 * (y * z - w * x) * az,
                       2 * (x * z - w * y) * ax + 2 * (y * z + w * x) * ay
                       + (1 - 2 * (x * x + y * y)) * az)
        else:
            return self._reject(f"coordinate frame {msg.coordinate_frame} unsupported")
        self._publish_trajectory(rx, p, vel, acc, yaw, yaw_rate)

    def _on_set_position_target_global_int(self, rx: Inbound, msg: Any) -> None:
        if not self._setpoints_allowed(rx.ep, msg):
            return
        mask = msg.type_mask
        if mask & 512 and not (mask & 64 and mask & 128 and mask & 256):
            return self._reject("FORCE_SET with acceleration is not supported")
        v = self.vehicle
        p: tuple[float, ...] = (NAN, NAN, NAN)
        if not mask & 7:
            origin = v.sensors.origin
            if origin is None:
                return self._reject("global position setpoint without a local origin")
            frame = msg.coordinate_frame
            x, y, _ = v.sensors.global_to_local(msg.lat_int * 1e-7, msg.lon_int * 1e-7, 0.0)
            if frame == mav.MAV_FRAME_GLOBAL_INT:
                z = origin[2] - msg.alt
            elif frame == mav.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT:
                home_alt = v.commander.home.alt if v.commander.home else origin[2]
                # verbatim PX4 (mavlink_receiver.cpp handle_message_set_position_target_global_int)
                z = (home_alt - msg.alt) - origin[2]
            else:
                return self._reject(f"coordinate frame {frame} unsupported")
            p = (x, y, z)
        _, vel, acc = trajectory_from_masks(mask | 7, (0.0, 0.0, 0.0),
                                            (msg.vx, msg.vy, msg.vz),
                                            (msg.afx, msg.afy, msg.afz))
        yaw = NAN if mask & 1024 else msg.yaw
        yaw_rate = NAN if mask & 2048 else msg.yaw_rate
        self._publish_trajectory(rx, p, vel, acc, yaw, yaw_rate)

    # ------------------------------------------------------------------ params

    def param_msg(self, index: int) -> Any:
        """PARAM_VALUE of the parameter at ``index`` (the paced lists send these too)."""
        store = self.vehicle.params
        prm = store.by_index(index)
        assert prm is not None
        value = param_to_wire(prm.value, prm.ptype)
        return self.telemetry.m.param_value_encode(prm.name.encode("ascii"), value, prm.ptype,
                                                   len(store), index)

    def _on_param_request_list(self, rx: Inbound, msg: Any) -> None:
        ep = rx.ep
        if not self._for_us(ep, msg, allow_broadcast=True):
            return
        ep.param_queue.clear()
        ep.param_queue.extend(range(len(self.vehicle.params)))

    def _on_param_request_read(self, rx: Inbound, msg: Any) -> None:
        if not self._for_us(rx.ep, msg, allow_broadcast=True):
            return
        store = self.vehicle.params
        if msg.param_index >= 0:
            if store.by_index(msg.param_index) is None:
                return
            index = msg.param_index
        else:
            name = param_id_str(msg.param_id)
            if name not in store:
                return
            index = store.index_of(name)
        rx.ep.send(self.param_msg(index), self.vehicle.t)

    def _on_param_set(self, rx: Inbound, msg: Any) -> None:
        if not self._for_us(rx.ep, msg, allow_broadcast=False):
            return
        store = self.vehicle.params
        name = param_id_str(msg.param_id)
        if name not in store:
            log.info("PARAM_SET for unknown parameter %r ignored", name)
            return
        value = param_from_wire(msg.param_value, msg.param_type)
        if store.param(name).ptype == INT32 and msg.param_type != INT32 \
                and not float(value).is_integer():
            log.info("PARAM_SET %s: %r is not an integer", name, value)
        before = store.get(name)
        if store.set(name, value) and store.get(name) != before:
            self._acted(rx, "param_set")
        index = store.index_of(name)
        t = self.vehicle.t
        for other in self.endpoints:           # PX4 announces a change on every link
            other.send(self.param_msg(index), t)

    # -------------------------------------------------------------------- misc

    def _on_timesync(self, rx: Inbound, msg: Any) -> None:
        if msg.tc1 == 0:
            rx.ep.send(self.telemetry.m.timesync_encode(int(self.vehicle.time_boot * 1e9),
                                                        msg.ts1), self.vehicle.t)

    def _on_manual_control(self, rx: Inbound, msg: Any) -> None:
        if msg.target != self.sysid:
            rx.ep.stats.ignored += 1
            return
        vals = (msg.x / 1000.0, msg.y / 1000.0, msg.z / 1000.0, msg.r / 1000.0)
        if not all(math.isfinite(x) and -1.0 <= x <= 1.0 for x in vals):
            return self._reject(f"manual control {vals}")
        self.vehicle.manual_control(self.vehicle.t, *vals)
        self._acted(rx, "manual_control")

    def _on_mission(self, rx: Inbound, msg: Any) -> None:
        """The mission protocol (:class:`sitl_mock.mission.MissionProtocol`), per link."""
        t = self.vehicle.t
        ep = rx.ep
        gen = self.vehicle.missions.generation
        self.missions.handle(ep.name, msg.get_type(), msg, lambda m: ep.send(m, t), t)
        if self.vehicle.missions.generation != gen:
            self._acted(rx, "mission")
        self.texts_now(t)

    # ----------------------------------------------------------------- signing

    def _on_setup_signing(self, rx: Inbound, msg: Any) -> None:
        """SETUP_SIGNING (PX4 v1.18 rules, :mod:`sitl_mock.signing`); never forwarded."""
        res = self.signing.setup(
            key=bytes(bytearray(msg.secret_key)), initial_timestamp=int(msg.initial_timestamp),
            signed=bool(getattr(msg, "_signed", False)), armed=self.vehicle.commander.armed,
            target_system=int(msg.target_system), target_component=int(msg.target_component),
            own_system=self.sysid)
        if res.applied:
            self._acted(rx, "setup_signing")
            self._rekey()
        elif res.reason == "not addressed to this vehicle":
            return                  # another vehicle's business: ignored, as PX4 does
        # the reason names no key material, only its fingerprint; refusals are told at
        # most once a second (vehicle time), so a flood cannot become a STATUSTEXT flood
        t = self.vehicle.t
        if res.applied or t - self._last_signing_text >= 1.0:
            self._last_signing_text = t
            self.vehicle.commander.text(Severity.INFO if res.applied else Severity.WARNING,
                                        f"Signing: {res.reason}" if res.applied
                                        else f"SETUP_SIGNING rejected: {res.reason}")

    def _rekey(self) -> None:
        for ep in self.endpoints:
            config = self.signing.config_for(ep.name)
            ep.codec.signing = SigningState(config) if config is not None else None
            self.signing.attach(ep.name, ep.codec.signing)
