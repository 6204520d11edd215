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

It runs on the flight's own runtime (:class:`MissionFlight` is a
:class:`~.runtime.Flight`): the one reader loop (in lockstep, on the vehicle's clock), the
heartbeat as the vehicle's onboard controller (FlightConfig.own_ids), the pre-flight
handshake, streams, parameters and estimate of :mod:`.preflight`, the estimate guard and
the supervision of the tracker's step (no setpoint: the tracker never streams), the
command client with its retries, and the failsafe runner of :mod:`.failsafe_runner`.
What is its own, given to those collaborators as parameters: the streams it asks for
(:func:`mission_streams`, the preflight's ``streams``), how it ends (the failsafe
runner's ``px4_flies_on``: a decision, stale telemetry, Ctrl-C or a reboot, sends
nothing, since PX4 flies on and its failsafes are its own) and the waypoints of its
result (``waypoint_results``: the closest approach of each); and beside them the upload
(:class:`MissionUpload`, the strategy that answers PX4's item requests) and the log row
of each sample.

The flight log has the columns of the other controllers (docs/contracts.md). "Desired"
is the setpoint PX4's position controller is flying, as POSITION_TARGET_LOCAL_NED
reports it (position, velocity, acceleration); the attitude setpoint and thrust are
ATTITUDE_TARGET's. The phase follows MISSION_CURRENT: takeoff (items up to the takeoff
hold), track (the waypoints; ``waypoint_index`` the one flown to), land, landed. The
client sends no setpoints: its failsafes are PX4's own. It stops (exit 5) when the
vehicle leaves AUTO.MISSION for anything but PX4's own end of the mission, and gives up
(exit 3) on telemetry stale for longer than ``telemetry_timeout_s`` (the supervision).
"""

from __future__ import annotations

import logging
import math
from collections.abc import Callable
from typing import Any

from .. import __version__
from ..errors import CommandRejected, FlightAborted, LinkError, LinkTimeout
from ..failsafe import EXIT_ABORTED, EXIT_LINK
from ..flightlog import FlightLogWriter
from ..frames import quat_to_euler
from ..geodesy import reproject
from ..mavlink.px4 import (
    MavCmd,
    PX4Mode,
)
from ..mavlink.transport import Link
from ..mission import Mission, Plan
from ..mission import plan as make_plan
from ..params import Airframe, Gains
from ..vehicle import PositionSample
from .config import FlightConfig
from .result import FlightResult
from .runtime import Flight

log = logging.getLogger(__name__)

NAN = float("nan")
MAV_FRAME_GLOBAL_INT = 5
MAV_FRAME_MISSION = 2
MAV_CMD_NAV_WAYPOINT = 16
MAV_CMD_NAV_LOITER_TIME = 19
MAV_CMD_NAV_LAND = 21
MAV_CMD_NAV_TAKEOFF = 22
MAV_CMD_DO_CHANGE_SPEED = 178
MSG_LOCAL_POSITION_NED = 32
MSG_ATTITUDE_QUATERNION = 31
MSG_POSITION_TARGET_LOCAL_NED = 85
MSG_ATTITUDE_TARGET = 83
MSG_EXTENDED_SYS_STATE = 245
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


class MissionUpload:
    """The mission protocol's upload as a ground station runs it (MISSION_COUNT, then one
    MISSION_ITEM_INT per MISSION_REQUEST(_INT), until MISSION_ACK): the mission flight's
    upload strategy, sans-I/O. :meth:`on_message` takes each mission message of the
    vehicle's and returns the item to send, if any; ``heard`` counts the answers (a
    retry starts over when none comes for ITEM_TIMEOUT_S), ``ack`` is MISSION_ACK's
    type once it came."""

    KINDS = ("MISSION_REQUEST", "MISSION_REQUEST_INT", "MISSION_ACK")

    def __init__(self, items: list[MissionItem], item_msg: Callable[[int], Any]) -> None:
        self.items = items
        self._item_msg = item_msg
        self.heard = 0
        self.ack: int | None = None

    def on_message(self, msg: Any) -> Any | None:
        if msg.get_type() not in self.KINDS or getattr(msg, "mission_type", 0) != 0 \
                or self.ack is not None:
            return None
        self.heard += 1
        if msg.get_type() == "MISSION_ACK":
            self.ack = int(msg.type)
            return None
        if 0 <= msg.seq < len(self.items):
            return self._item_msg(int(msg.seq))
        return None


def mission_streams(rate_hz: float) -> list[tuple[int, float]]:
    """(message id, Hz) of the streams a mission flight sets (the preflight's
    ``streams``): what its log rows read."""
    return [(MSG_LOCAL_POSITION_NED, rate_hz), (MSG_ATTITUDE_QUATERNION, rate_hz),
            (MSG_POSITION_TARGET_LOCAL_NED, rate_hz), (MSG_ATTITUDE_TARGET, rate_hz),
            (MSG_EXTENDED_SYS_STATE, 5.0)]


class MissionFlight(Flight):
    """One PX4-mission flight over an open link, on the flight runtime (module
    docstring)."""

    def __init__(self, config: FlightConfig, link: Link, mission: Mission,
                 airframe: Airframe, gains: Gains, *,
                 report: Callable[[str], None] | None = None) -> None:
        super().__init__(config, link, mission, airframe, gains, report=report,
                         streams=mission_streams(config.rate_hz), px4_flies_on=True,
                         waypoint_results=self._waypoint_results_of_mission)
        self.waypoints: list[tuple[str, float, float, float]] = []
        self.mission_current = -1
        self.mission_total = -1
        self.reached: set[int] = set()
        self.target: Any = None          # the latest POSITION_TARGET_LOCAL_NED
        self.items: list[MissionItem] = []
        self.closest: list[float] = []
        self._upload: MissionUpload | None = None
        self._last_row_t = -math.inf
        self._t0: float | None = None
        self._airborne = False

    # ------------------------------------------------------------------ the messages

    def _on_unhandled(self, msg: Any, t: float) -> None:
        kind = msg.get_type()
        if kind == "MISSION_CURRENT":
            self.mission_current, self.mission_total = int(msg.seq), int(msg.total)
        elif kind == "MISSION_ITEM_REACHED":
            self.reached.add(int(msg.seq))
        elif kind == "POSITION_TARGET_LOCAL_NED":
            self.target = msg
        elif self._upload is not None:
            reply = self._upload.on_message(msg)
            if reply is not None:
                self._send(reply)

    def _on_position(self, pos: PositionSample, t_arrival: float) -> None:
        super()._on_position(pos, t_arrival)    # the estimate guard and the supervision
        self._row()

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
        """The upload (:class:`MissionUpload`), started over with MISSION_COUNT when the
        vehicle falls silent for ITEM_TIMEOUT_S, at most UPLOAD_ATTEMPTS times."""
        sysid, compid = self.state.system_id, self.state.component_id
        assert sysid is not None and compid is not None
        try:
            for _attempt in range(UPLOAD_ATTEMPTS):
                up = self._upload = MissionUpload(self.items, self._item_msg)
                self._send(self.codec.mav.mission_count_encode(sysid, compid,
                                                               len(self.items), 0))
                try:
                    while up.ack is None:
                        heard = up.heard
                        await self._until(lambda h=heard, u=up: u.heard > h,  # type: ignore[misc]
                                          ITEM_TIMEOUT_S, "a mission item request")
                except LinkTimeout:
                    continue                # start over with MISSION_COUNT
                if up.ack == 0:
                    return
                raise CommandRejected(0, up.ack, f"mission upload refused: MISSION_ACK "
                                      f"{up.ack}")
        finally:
            self._upload = None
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
        pos, att = self.estimate, st.attitude
        if pos is None or self.log is None:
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
            "saturated": 0, "controller": self.config.controller,
        }
        self.log.write(row)
        self.rows.add(row)
        if phase in ("track", "hold", "land"):
            for k, (_n, n, e, d) in enumerate(self.waypoints):
                dist = math.dist(pos.p_ned, (n, e, d))
                self.closest[k] = min(self.closest[k], dist)

    # --------------------------------------------------------------------- run

    async def _sequence(self) -> FlightResult:
        try:
            return await self._fly()
        except CommandRejected as exc:
            return self._result(4, str(exc))
        except FlightAborted as exc:
            return self._result(EXIT_ABORTED, str(exc))
        except (LinkTimeout, LinkError) as exc:
            return self._result(EXIT_LINK, str(exc))

    async def _fly(self) -> FlightResult:
        cfg, pf = self.config, self.preflight
        await pf.meet_vehicle()
        sysid, compid = self.state.system_id or 0, self.state.component_id or 0
        while self.state.home is None:      # the mission's altitudes are AMSL
            pf.request_origin(sysid, compid)
            await self._until(lambda: self.state.home is not None, cfg.timeout_s, "home")
        origin = pf.origin
        pos = self.estimate
        assert origin is not None and pos is not None
        pos = self.estimate = self.tracker.fold_offset(pos)
        p = make_plan(self.mission, origin.lat_deg, origin.lon_deg, origin.alt_m,
                      pos.p_ned)
        self.waypoints = list(p.waypoints_ned)
        self.closest = [math.inf] * len(self.waypoints)
        self.items = mission_items(self.mission, p, pos.p_ned, cfg.waypoint_radius_m)
        self.report(f"plan: {len(self.waypoints)} waypoints as {len(self.items)} PX4 "
                    "mission items; uploading")
        await self.upload()
        meta = {"mission": self.mission.name, "source": self.mission.source,
                "controller": cfg.controller, "version": __version__,
                "origin": {"lat_deg": origin.lat_deg, "lon_deg": origin.lon_deg,
                           "alt_m": origin.alt_m},
                "items": len(self.items)}
        if cfg.log_path is not None:
            self.log = FlightLogWriter(cfg.log_path, meta).open()
        if cfg.start_at_s is not None:   # the same vehicle time as the other flights
            start = cfg.start_at_s
            self.report(f"waiting for vehicle time {start:g} s")
            await self._until(lambda: self.estimate is not None
                              and self.estimate.time_s >= start,
                              cfg.timeout_s + start, f"vehicle time {start:g} s")
        await self.set_mode(PX4Mode.AUTO_MISSION, "AUTO.MISSION")
        await self.command(MavCmd.COMPONENT_ARM_DISARM, (1.0,), "arm")
        self.report("AUTO.MISSION, armed: PX4 flies the mission")
        await self._until(lambda: self.state.armed, 5.0, "armed")
        self._watch = True        # the supervision: stale telemetry ends the watch
        end: list[FlightResult | FlightAborted] = []
        await self._until(lambda: self._end(end), max(120.0, 3.0 * p.duration_s + 60.0),
                          "the end of the mission")
        if isinstance(end[0], FlightAborted):
            raise end[0]
        return end[0]

    def _end(self, end: list[FlightResult | FlightAborted]) -> bool:
        """PX4 flies: to the land item, touchdown and its auto-disarm (``end`` gets the
        result, or why the flight stops)."""
        if end:                          # decided (the wait asks once more)
            return True
        st = self.state
        hb = st.heartbeat
        if hb is None:
            return False
        land_seq = len(self.items) - 1
        if not st.on_ground:
            self._airborne = True
        if not st.armed:
            if self._airborne and st.on_ground and self.mission_current >= land_seq:
                self.report("landed and disarmed (PX4's auto-disarm)")
                end.append(self._result(0, "mission flown by PX4, landed", landed=True,
                                        disarmed=True))
            else:
                end.append(FlightAborted("the vehicle disarmed before the end of the "
                                         "mission"))
            return True
        mode = hb.custom_mode
        if mode != int(PX4Mode.AUTO_MISSION) and self._airborne:
            if mode == int(PX4Mode.AUTO_LOITER) and self.mission_current >= land_seq:
                return False            # PX4's end of mission (not reached with a land)
            end.append(FlightAborted(f"vehicle left AUTO.MISSION (custom mode {mode}): "
                                     "pilot, ground station or PX4 failsafe"))
            return True
        return False

    # ------------------------------------------------------------------ the end

    def _waypoint_results_of_mission(self) -> list[dict[str, Any]]:
        """The result's waypoints (the flight's ``waypoint_results``): the closest the
        vehicle came to each while PX4 flew the mission."""
        radius = self.config.waypoint_radius_m
        return [
            {"name": name, "north_m": n, "east_m": e, "down_m": d,
             "closest_m": self.closest[k] if k < len(self.closest) else math.inf,
             "radius_m": (self.mission.waypoints[k].blend_radius_m or 0.0) + radius,
             "passed": k < len(self.closest) and self.closest[k]
             <= (self.mission.waypoints[k].blend_radius_m or 0.0) + radius}
            for k, (name, n, e, d) in enumerate(self.waypoints)]
