"""``ibsmc-fly --controller px4-mission``: PX4's own mission mode flies the mission (the
third flight kind, beside the two setpoint streams of :mod:`.runtime`).

The third way to fly a mission, beside the IB-SMC and PX4's offboard P-PID: the same
waypoints, placed about the vehicle's local origin as for the other two
(:func:`ibsmc_offboard.mission.plan`: the same projection, geofence and limits), are
uploaded as a PX4 mission and flown by PX4's navigator in AUTO.MISSION:

    connect -> pin the autopilot -> streams -> local origin and home -> plan -> upload
    (MISSION_COUNT / MISSION_REQUEST(_INT) / MISSION_ITEM_INT / MISSION_ACK) -> AUTO.MISSION
    -> arm -> follow MISSION_CURRENT to the land item -> touchdown -> auto-disarm -> summary

Mission items: TAKEOFF to the takeoff height over where the vehicle stands; LOITER_TIME
there for the takeoff hold; per waypoint a DO_CHANGE_SPEED when its leg's speed differs
from the last, and a WAYPOINT (hold = the waypoint's ``hold_s``, acceptance radius = its
blend radius, yaw = its yaw in ``waypoint`` / ``fixed`` yaw modes, else PX4's heading
along the leg); LAND at the last waypoint. Altitudes are AMSL (MAV_FRAME_GLOBAL_INT):
the origin's altitude plus the height.

The flight log has the columns of the other controllers (docs/contracts.md). "Desired"
is the setpoint PX4's position controller is flying, as POSITION_TARGET_LOCAL_NED
reports it (position, velocity, acceleration); the attitude setpoint and thrust are
ATTITUDE_TARGET's. The phase follows MISSION_CURRENT: takeoff (items up to the takeoff
hold), track (the waypoints; ``waypoint_index`` the one flown to), land, landed. The
client sends no setpoints: its failsafes are PX4's own. It stops (exit 5) when the
vehicle leaves AUTO.MISSION for anything but PX4's own end of the mission, and gives up
(exit 3) on a link silent for longer than ``telemetry_timeout_s``.
"""

from __future__ import annotations

import asyncio
import contextlib
import logging
import math
import time
from collections.abc import Callable
from typing import Any

from .. import __version__
from ..errors import CommandRejected, FlightAborted, LinkError, LinkTimeout
from ..failsafe import EXIT_ABORTED, EXIT_LINK
from ..flightlog import FlightLogWriter, SummaryAccumulator
from ..frames import quat_to_euler
from ..geodesy import reproject
from ..mavlink.codec import MavCodec
from ..mavlink.px4 import (
    MavCmd,
    PX4Mode,
    do_set_mode_params,
)
from ..mavlink.transport import Link
from ..mission import Mission, Plan
from ..mission import plan as make_plan
from ..params import Airframe
from ..vehicle import VehicleState
from .config import FlightConfig
from .result import FlightResult

log = logging.getLogger(__name__)

NAN = float("nan")
MAV_AUTOPILOT_INVALID = 8
MAV_STATE_ACTIVE = 4
MAV_FRAME_GLOBAL_INT = 5
MAV_FRAME_MISSION = 2
MAV_CMD_NAV_WAYPOINT = 16
MAV_CMD_NAV_LOITER_TIME = 19
MAV_CMD_NAV_LAND = 21
MAV_CMD_NAV_TAKEOFF = 22
MAV_CMD_DO_CHANGE_SPEED = 178
MAV_CMD_REQUEST_MESSAGE = 512
MAV_CMD_SET_MESSAGE_INTERVAL = 511
MSG_LOCAL_POSITION_NED = 32
MSG_ATTITUDE_QUATERNION = 31
MSG_POSITION_TARGET_LOCAL_NED = 85
MSG_ATTITUDE_TARGET = 83
MSG_GPS_GLOBAL_ORIGIN = 49
MSG_HOME_POSITION = 242
MSG_EXTENDED_SYS_STATE = 245
ON_GROUND = 1
#: MAVSDK's and QGC's retry pace for a mission item that does not come (wall s)
ITEM_TIMEOUT_S = 1.5
UPLOAD_ATTEMPTS = 5


class MissionItem:
    """One item to upload (MISSION_ITEM_INT fields) and what it is in the flight."""

    def __init__(self, command: int, frame: int, params: tuple[float, float, float, float],
                 lat: float, lon: float, alt: float, phase: str, waypoint_index: int) -> None:
        self.command, self.frame, self.params = command, frame, params
        self.lat, self.lon, self.alt = lat, lon, alt
        self.phase, self.waypoint_index = phase, waypoint_index


def mission_items(mission: Mission, plan: Plan, start_ned: tuple[float, float, float],
                  waypoint_radius_m: float) -> list[MissionItem]:
    """The PX4 mission for ``plan`` (see the module docstring)."""
    lat0, lon0, alt0 = plan.origin_lat_deg, plan.origin_lon_deg, plan.origin_alt_m
    slat, slon = reproject(start_ned[0], start_ned[1], lat0, lon0)
    items = [MissionItem(MAV_CMD_NAV_TAKEOFF, MAV_FRAME_GLOBAL_INT, (0.0, 0.0, 0.0, NAN),
                         slat, slon, alt0 + mission.takeoff_height_m, "takeoff", 0)]
    if mission.takeoff_hold_s > 0:
        items.append(MissionItem(MAV_CMD_NAV_LOITER_TIME, MAV_FRAME_GLOBAL_INT,
                                 (mission.takeoff_hold_s, 0.0, 0.0, 0.0), slat, slon,
                                 alt0 + mission.takeoff_height_m, "takeoff", 0))
    speed = NAN
    last = (slat, slon)
    for k, (wp, (_name, n, e, d)) in enumerate(zip(mission.waypoints, plan.waypoints_ned,
                                                  strict=True)):
        if wp.speed_m_s != speed:
            speed = wp.speed_m_s
            items.append(MissionItem(MAV_CMD_DO_CHANGE_SPEED, MAV_FRAME_MISSION,
                                     (1.0, speed, -1.0, 0.0), 0.0, 0.0, 0.0, "track", k))
        lat, lon = reproject(n, e, lat0, lon0)
        if mission.yaw_mode == "fixed":
            yaw = mission.yaw_deg
        elif mission.yaw_mode == "waypoint" and wp.yaw_deg is not None:
            yaw = wp.yaw_deg
        else:
            yaw = NAN                   # PX4: heading along the leg (MPC_YAW_MODE 0)
        radius = wp.blend_radius_m if wp.blend_radius_m > 0 else waypoint_radius_m
        items.append(MissionItem(MAV_CMD_NAV_WAYPOINT, MAV_FRAME_GLOBAL_INT,
                                 (wp.hold_s, radius, 0.0, yaw), lat, lon, alt0 - d, "track",
                                 k))
        last = (lat, lon)
    items.append(MissionItem(MAV_CMD_NAV_LAND, MAV_FRAME_GLOBAL_INT, (0.0, 0.0, 0.0, NAN),
                             last[0], last[1], alt0 - start_ned[2], "land",
                             len(mission.waypoints) - 1))
    return items


class PX4MissionFlight:
    """One PX4-mission flight over an open link."""

    def __init__(self, config: FlightConfig, link: Link, mission: Mission,
                 airframe: Airframe, report: Callable[[str], None] | None = None) -> None:
        self.config = config
        self.link = link
        self.mission = mission
        self.airframe = airframe
        self.report = report or (lambda _s: None)
        # the ids and MAV_TYPE ibsmc-fly's other controllers send as (FlightConfig.own_ids:
        # onboard, the vehicle's system id once pinned, component 191, type 18), so PX4
        # files this client as its onboard computer, not as a ground station (type 6
        # would hide a real ground station's loss from NAV_DLL_ACT)
        own_sys, own_comp, self._own_type = config.own_ids(None)
        self.codec = MavCodec(own_sys, own_comp, signing=config.signing_config())
        self.state = VehicleState(system_id=config.system_id)
        self.writer: FlightLogWriter | None = None
        self.waypoints: list[tuple[str, float, float, float]] = []
        self._msgs: asyncio.Queue[Any] = asyncio.Queue()
        self.mission_current = -1
        self.mission_total = -1
        self.reached: set[int] = set()
        self.target: Any = None          # the latest POSITION_TARGET_LOCAL_NED
        self.items: list[MissionItem] = []
        self.acc = SummaryAccumulator()
        self.closest: list[float] = []
        self._last_row_t = -math.inf
        self._t0: float | None = None

    # ------------------------------------------------------------------ link

    def send(self, msg: Any) -> None:
        self.link.send(self.codec.encode(msg))

    async def _rx(self) -> None:
        while True:
            data = await self.link.recv()
            now = time.monotonic()
            for msg in self.codec.decode(data, datagram=self.link.datagram):
                kind = self.state.update(msg, now)
                if self.state.pinned and msg.get_srcSystem() == self.state.system_id:
                    self._on_message(msg, kind)
                    self._msgs.put_nowait(msg)
                if self.config.lockstep and msg.get_type() == "TIMESYNC" and msg.tc1 == 0:
                    # a lockstep simulator's tick (sitl_mock.clock): answered once the
                    # tasks this telemetry woke have run. PX4's mission flight keeps its
                    # wall-clock waits, so it is held to the vehicle's time but not
                    # made deterministic by it
                    await asyncio.sleep(0)
                    self.send(self.codec.mav.timesync_encode(max(1, time.monotonic_ns()),
                                                             msg.ts1))

    def _on_message(self, msg: Any, kind: str | None) -> None:
        t = msg.get_type()
        if t == "MISSION_CURRENT":
            self.mission_current, self.mission_total = int(msg.seq), int(msg.total)
        elif t == "MISSION_ITEM_REACHED":
            self.reached.add(int(msg.seq))
        elif t == "POSITION_TARGET_LOCAL_NED":
            self.target = msg
        elif kind == "LOCAL_POSITION_NED":
            self._row()

    def _take_identity(self) -> None:
        """Once the vehicle is pinned: send as its onboard controller (its system id)."""
        sysid, compid, _ = self.config.own_ids(self.state.system_id)
        self.codec.mav.srcSystem, self.codec.mav.srcComponent = sysid, compid

    def _heartbeat(self) -> None:
        self.send(self.codec.mav.heartbeat_encode(self._own_type, MAV_AUTOPILOT_INVALID,
                                                  0, 0, MAV_STATE_ACTIVE))

    async def _beat(self) -> None:
        while True:
            self._heartbeat()
            await asyncio.sleep(1.0)

    async def _wait(self, pred: Callable[[Any], bool], timeout_s: float, what: str) -> Any:
        end = time.monotonic() + timeout_s
        while True:
            left = end - time.monotonic()
            if left <= 0:
                raise LinkTimeout(f"timed out waiting for {what}")
            try:
                msg = await asyncio.wait_for(self._msgs.get(), left)
            except asyncio.TimeoutError:
                continue
            if pred(msg):
                return msg

    async def _until(self, cond: Callable[[], bool], timeout_s: float, what: str) -> None:
        end = time.monotonic() + timeout_s
        while not cond():
            if time.monotonic() > end:
                raise LinkTimeout(f"timed out waiting for {what}")
            await asyncio.sleep(0.02)

    async def command(self, cmd: int, params: tuple[float, ...], what: str) -> None:
        sysid, compid = self.state.system_id, self.state.component_id
        assert sysid is not None and compid is not None
        p = list(params) + [0.0] * (7 - len(params))
        for attempt in range(self.config.command_retries):
            sent = time.monotonic()
            self.send(self.codec.mav.command_long_encode(sysid, compid, cmd, attempt, *p))
            with contextlib.suppress(LinkTimeout):
                ack = await self._wait(lambda m: m.get_type() == "COMMAND_ACK"
                                       and m.command == cmd, self.config.command_timeout_s,
                                       "COMMAND_ACK")
                if ack.result == 0:
                    return
                reason = self.state.recent_statustext(sent - 0.05)
                raise CommandRejected(cmd, int(ack.result), reason)
        raise LinkTimeout(f"{what}: no COMMAND_ACK for command {cmd}")

    # --------------------------------------------------------------- mission upload

    def _item_msg(self, seq: int) -> Any:
        it = self.items[seq]
        sysid, compid = self.state.system_id, self.state.component_id
        assert sysid is not None and compid is not None
        x = int(round(it.lat * 1e7)) if it.frame != MAV_FRAME_MISSION else 0
        y = int(round(it.lon * 1e7)) if it.frame != MAV_FRAME_MISSION else 0
        return self.codec.mav.mission_item_int_encode(
            sysid, compid, seq, it.frame, it.command, 1 if seq == 0 else 0, 1, *it.params,
            x, y, it.alt if it.frame != MAV_FRAME_MISSION else 0.0, 0)

    async def upload(self) -> None:
        """The mission protocol's upload, as a ground station runs it."""
        sysid, compid = self.state.system_id, self.state.component_id
        assert sysid is not None and compid is not None
        n = len(self.items)
        kinds = ("MISSION_REQUEST", "MISSION_REQUEST_INT", "MISSION_ACK")
        for _attempt in range(UPLOAD_ATTEMPTS):
            self.send(self.codec.mav.mission_count_encode(sysid, compid, n, 0))
            try:
                while True:
                    msg = await self._wait(lambda m: m.get_type() in kinds
                                           and getattr(m, "mission_type", 0) == 0,
                                           ITEM_TIMEOUT_S, "a mission item request")
                    if msg.get_type() == "MISSION_ACK":
                        if msg.type == 0:
                            return
                        raise CommandRejected(0, int(msg.type),
                                              f"mission upload refused: MISSION_ACK "
                                              f"{int(msg.type)}")
                    if 0 <= msg.seq < n:
                        self.send(self._item_msg(int(msg.seq)))
            except LinkTimeout:
                continue                # start over with MISSION_COUNT
        raise LinkTimeout("mission upload: no answer from the vehicle")

    # --------------------------------------------------------------------- log

    def _phase(self) -> tuple[str, int]:
        if not self.state.armed:
            return ("landed" if self._t0 is not None else "preflight"), -1
        seq = self.mission_current
        if 0 <= seq < len(self.items):
            it = self.items[seq]
            if self.state.on_ground and it.phase != "land":
                return "takeoff", it.waypoint_index
            return it.phase, it.waypoint_index
        return "hold", -1

    def _row(self) -> None:
        st = self.state
        pos, att = st.position, st.attitude
        if pos is None or self.writer is None:
            return
        if pos.time_s - self._last_row_t < 1.0 / self.config.rate_hz - 1e-6:
            return
        self._last_row_t = pos.time_s
        phase, wpi = self._phase()
        if phase != "preflight" and self._t0 is None:
            self._t0 = pos.time_s
        tgt = self.target
        nan3 = (NAN, NAN, NAN)
        pd, vd, ad = nan3, nan3, nan3
        if tgt is not None:
            mask = int(tgt.type_mask)
            pd = nan3 if mask & 7 == 7 else (tgt.x, tgt.y, tgt.z)
            vd = nan3 if mask & 56 == 56 else (tgt.vx, tgt.vy, tgt.vz)
            ad = nan3 if mask & 448 == 448 else (tgt.afx, tgt.afy, tgt.afz)
        roll = pitch = yaw = NAN
        if att is not None:
            roll, pitch, yaw = att.roll_rad, att.pitch_rad, att.yaw_rad
        q_sp = (NAN, NAN, NAN, NAN)
        thrust = NAN
        rsp = psp = ysp = NAN
        at = st.attitude_target
        if at is not None:
            q_sp, thrust = at.q_ned_frd, at.thrust_norm
            rsp, psp, ysp = quat_to_euler(q_sp)
        mass_g = self.airframe.mass_kg * 9.80665
        hover = st.params.get("MPC_THR_HOVER")
        hover_norm = hover.value if hover is not None else NAN
        thrust_n = thrust / hover_norm * mass_g if hover_norm == hover_norm and hover_norm \
            else NAN
        row = {
            "time_s": pos.time_s,          # vehicle time since boot, as the other logs
            "time_boot_ms": pos.time_boot_ms, "phase": phase, "waypoint_index": wpi,
            "north_d_m": pd[0], "east_d_m": pd[1], "down_d_m": pd[2],
            "north_m": pos.p_ned[0], "east_m": pos.p_ned[1], "down_m": pos.p_ned[2],
            "vn_d_m_s": vd[0], "ve_d_m_s": vd[1], "vd_d_m_s": vd[2],
            "vn_m_s": pos.v_ned[0], "ve_m_s": pos.v_ned[1], "vd_m_s": pos.v_ned[2],
            "an_d_m_s2": ad[0], "ae_d_m_s2": ad[1], "ad_d_m_s2": ad[2],
            "an_cmd_m_s2": NAN, "ae_cmd_m_s2": NAN, "ad_cmd_m_s2": NAN,
            "roll_rad": roll, "pitch_rad": pitch, "yaw_rad": yaw,
            "roll_sp_rad": rsp, "pitch_sp_rad": psp, "yaw_sp_rad": ysp,
            "q_sp_w": q_sp[0], "q_sp_x": q_sp[1], "q_sp_y": q_sp[2], "q_sp_z": q_sp[3],
            "thrust_sp_norm": thrust, "thrust_sp_n": thrust_n,
            "hover_thrust_norm": hover_norm,
            "s2_n": NAN, "s2_e": NAN, "s2_d": NAN, "chi_n": NAN, "chi_e": NAN, "chi_d": NAN,
            "saturated": 0, "controller": "px4-mission",
        }
        self.writer.write(row)
        self.acc.add(row)
        if phase in ("track", "hold", "land"):
            for k, (_n, n, e, d) in enumerate(self.waypoints):
                dist = math.dist(pos.p_ned, (n, e, d))
                self.closest[k] = min(self.closest[k], dist)

    # --------------------------------------------------------------------- run

    async def run(self) -> FlightResult:
        cfg = self.config
        tasks = [asyncio.create_task(self._rx()), asyncio.create_task(self._beat())]
        result = FlightResult(EXIT_LINK, "no vehicle")
        try:
            await self._until(lambda: self.state.pinned, cfg.timeout_s,
                              f"a PX4 heartbeat on {cfg.connect}")
            self._take_identity()
            self._heartbeat()
            self.report(f"PX4 autopilot {self.state.system_id}/{self.state.component_id}; "
                        f"ibsmc-fly is {self.codec.mav.srcSystem}/"
                        f"{self.codec.mav.srcComponent}")
            rate_us = 1e6 / cfg.rate_hz
            for msg_id, interval in ((MSG_LOCAL_POSITION_NED, rate_us),
                                     (MSG_ATTITUDE_QUATERNION, rate_us),
                                     (MSG_POSITION_TARGET_LOCAL_NED, rate_us),
                                     (MSG_ATTITUDE_TARGET, rate_us),
                                     (MSG_EXTENDED_SYS_STATE, 2e5)):
                await self.command(MAV_CMD_SET_MESSAGE_INTERVAL, (msg_id, interval),
                                   "message interval")
            self.send(self.codec.mav.param_request_read_encode(
                self.state.system_id or 1, self.state.component_id or 1, b"MPC_THR_HOVER",
                -1))
            for msg_id in (MSG_GPS_GLOBAL_ORIGIN, MSG_HOME_POSITION):
                with contextlib.suppress(CommandRejected, LinkTimeout):
                    await self.command(MAV_CMD_REQUEST_MESSAGE, (msg_id,), "request")
            await self._until(lambda: self.state.origin is not None
                              and self.state.home is not None
                              and self.state.position is not None, cfg.timeout_s,
                              "the local origin, home and a position estimate")
            origin = self.state.origin
            pos = self.state.position
            assert origin is not None and pos is not None
            p = make_plan(self.mission, origin.lat_deg, origin.lon_deg, origin.alt_m,
                          pos.p_ned)
            self.waypoints = list(p.waypoints_ned)
            self.closest = [math.inf] * len(self.waypoints)
            self.items = mission_items(self.mission, p, pos.p_ned, cfg.waypoint_radius_m)
            self.report(f"plan: {len(self.waypoints)} waypoints as {len(self.items)} PX4 "
                        "mission items; uploading")
            await self.upload()
            meta = {"mission": self.mission.name, "source": self.mission.source,
                    "controller": "px4-mission", "version": __version__,
                    "origin": {"lat_deg": origin.lat_deg, "lon_deg": origin.lon_deg,
                               "alt_m": origin.alt_m},
                    "items": len(self.items)}
            if cfg.log_path is not None:
                self.writer = FlightLogWriter(cfg.log_path, meta).open()
            if cfg.start_at_s is not None:   # the same vehicle time as the other flights
                start = cfg.start_at_s
                self.report(f"waiting for vehicle time {start:g} s")
                await self._until(lambda: self.state.position is not None
                                  and self.state.position.time_s >= start,
                                  cfg.timeout_s + start, f"vehicle time {start:g} s")
            await self.command(MavCmd.DO_SET_MODE, do_set_mode_params(PX4Mode.AUTO_MISSION),
                               "AUTO.MISSION")
            await self.command(MavCmd.COMPONENT_ARM_DISARM, (1.0,), "arm")
            self.report("AUTO.MISSION, armed: PX4 flies the mission")
            await self._until(lambda: self.state.armed, 5.0, "armed")
            result = await self._follow()
        except CommandRejected as exc:
            result = FlightResult(4, str(exc))
        except FlightAborted as exc:
            result = FlightResult(EXIT_ABORTED, str(exc))
        except (LinkTimeout, LinkError) as exc:
            result = FlightResult(EXIT_LINK, str(exc))
        finally:
            for t in tasks:
                t.cancel()
            for t in tasks:
                with contextlib.suppress(asyncio.CancelledError, Exception):
                    await t
            if self.writer is not None:
                self.writer.close()
        result.summary = self.acc.result() if len(self.acc) else None
        result.log_path = cfg.log_path
        result.vehicle = f"{self.state.system_id}/{self.state.component_id}"
        result.rate_hz = cfg.rate_hz
        radius = cfg.waypoint_radius_m
        result.waypoints = [
            {"name": name, "north_m": n, "east_m": e, "down_m": d,
             "closest_m": self.closest[k] if k < len(self.closest) else math.inf,
             "radius_m": (self.mission.waypoints[k].blend_radius_m or 0.0) + radius,
             "passed": k < len(self.closest) and self.closest[k]
             <= (self.mission.waypoints[k].blend_radius_m or 0.0) + radius}
            for k, (name, n, e, d) in enumerate(self.waypoints)]
        return result

    async def _follow(self) -> FlightResult:
        """Watch PX4 fly: to the land item, touchdown and its auto-disarm."""

        cfg = self.config
        land_seq = len(self.items) - 1
        last_seen = time.monotonic()
        was_airborne = False
        while True:
            try:
                await self._wait(lambda m: True, cfg.telemetry_timeout_s * 4, "telemetry")
                last_seen = time.monotonic()
            except LinkTimeout:
                if time.monotonic() - last_seen > max(5.0, cfg.telemetry_timeout_s * 4):
                    raise LinkTimeout("telemetry lost while PX4 flies the mission") from None
            st = self.state
            hb = st.heartbeat
            if hb is None:
                continue
            if not st.on_ground:
                was_airborne = True
            if not st.armed:
                if was_airborne and st.on_ground and self.mission_current >= land_seq:
                    self.report("landed and disarmed (PX4's auto-disarm)")
                    return FlightResult(0, "mission flown by PX4, landed", landed=True,
                                        disarmed=True)
                raise FlightAborted("the vehicle disarmed before the end of the mission")
            mode = hb.custom_mode
            if mode != int(PX4Mode.AUTO_MISSION) and was_airborne:
                if mode == int(PX4Mode.AUTO_LOITER) and self.mission_current >= land_seq:
                    continue            # PX4's end of mission (not reached with a land)
                raise FlightAborted(f"vehicle left AUTO.MISSION (custom mode {mode}): "
                                    "pilot, ground station or PX4 failsafe")


async def fly_px4_mission(config: FlightConfig, link: Link, mission: Mission,
                          airframe: Airframe, report: Callable[[str], None] | None = None
                          ) -> FlightResult:
    return await PX4MissionFlight(config, link, mission, airframe, report).run()
