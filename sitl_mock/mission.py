"""PX4's mission protocol (MavlinkMissionManager) and mission storage (dataman) for the mock.

Follows ``src/modules/mavlink/mavlink_mission.cpp`` (v1.14-v1.16):

* **One store, one manager per link.** The stored mission, its count, checksum and current
  item are shared by every link (PX4 keeps them in dataman and in static members); each
  link has its own transfer state machine (IDLE / SENDLIST / GETLIST), partner and
  ``_int_mode``. Only one upload runs at a time across links (``_transfer_in_progress``):
  a MISSION_COUNT on another link meanwhile gets MISSION_ACK ``MAV_MISSION_ERROR``.
* **Upload** (``handle_mission_count``, ``handle_mission_item_both``): MISSION_COUNT 0
  clears; more than ``NUM_MISSIONS_SUPPORTED`` items is ``MAV_MISSION_NO_SPACE``; items are
  requested in order (MISSION_REQUEST until the client shows it speaks MISSION_ITEM_INT,
  then MISSION_REQUEST_INT), re-requested every 250 ms (``MAVLINK_MISSION_RETRY_TIMEOUT_
  DEFAULT``), out-of-order items are ignored, an item PX4 cannot parse ends the transfer
  with its result (``parse_mavlink_mission_item``: UNSUPPORTED_FRAME, UNSUPPORTED,
  INVALID_PARAM1), fence/rally commands in a mission are ``MAV_MISSION_ERROR``; the last
  item is answered with ``MAV_MISSION_ACCEPTED`` and the new mission replaces the old one
  whole (PX4 writes to the inactive dataman slot). A transfer with no message for 5 s
  (``MAVLINK_MISSION_PROTOCOL_TIMEOUT_DEFAULT``) ends with "Operation timeout".
* **Download** (``handle_mission_request_list``, ``handle_mission_request_both``):
  MISSION_COUNT, then each item as PX4 formats it back from its stored form
  (``format_mavlink_mission_item``: a waypoint's param3 is not stored, yaw comes back
  wrapped to [0, 360) degrees, the frame says INT or not as the request did).
* **Clear** (``handle_mission_clear_all``), **set current** (``handle_mission_set_current``).
* ``send()``: MISSION_CURRENT at 1 Hz and on every change of the current item, and
  MISSION_ITEM_REACHED on each newly reached item, repeated with the 1 Hz MISSION_CURRENT
  up to 10 more times.

Fence and rally (mission types 1 and 2) are not implemented, and the mock does not
advertise MISSION_FENCE or MISSION_RALLY (``sitl_mock.streams.CAPABILITIES``): their
uploads are answered ``MAV_MISSION_UNSUPPORTED``, their downloads with a count of 0.

Timers run on vehicle time, as PX4's hrt does in lockstep SITL.

Size: over 600 lines because it is one protocol, as mavlink_mission.cpp is: the item
codec, the store and the per-link transfer state machine (``MissionManager``, about 320
lines) that uses both, each read against the same PX4 file.
"""

from __future__ import annotations

import math
import struct
import zlib
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

# MAV_MISSION_RESULT
MISSION_ACCEPTED = 0
MISSION_ERROR = 1
MISSION_UNSUPPORTED_FRAME = 2
MISSION_UNSUPPORTED = 3
MISSION_NO_SPACE = 4
MISSION_INVALID = 5
MISSION_INVALID_PARAM1 = 6
MISSION_OPERATION_CANCELLED = 15

# MAV_MISSION_TYPE
TYPE_MISSION = 0
TYPE_FENCE = 1
TYPE_RALLY = 2
TYPE_ALL = 255

# MAV_FRAME
FRAME_GLOBAL = 0
FRAME_MISSION = 2
FRAME_GLOBAL_RELATIVE_ALT = 3
FRAME_GLOBAL_INT = 5
FRAME_GLOBAL_RELATIVE_ALT_INT = 6

# MAV_MISSION_STATE (MISSION_CURRENT.mission_state; get_mission_state())
STATE_UNKNOWN = 0
STATE_NO_MISSION = 1
STATE_NOT_STARTED = 2
STATE_ACTIVE = 3
STATE_PAUSED = 4
STATE_COMPLETE = 5

# commands (MAV_CMD)
NAV_WAYPOINT = 16
NAV_LOITER_UNLIM = 17
NAV_LOITER_TIME = 19
NAV_RETURN_TO_LAUNCH = 20
NAV_LAND = 21
NAV_TAKEOFF = 22
NAV_LOITER_TO_ALT = 31
DO_CHANGE_SPEED = 178
DO_JUMP = 177

#: navigation.h NUM_MISSIONS_SUPPORTED (DM_KEY_WAYPOINTS_OFFBOARD_0_MAX, not memory-constrained)
NUM_MISSIONS_SUPPORTED = 2000
#: mavlink_mission.h MAVLINK_MISSION_RETRY_TIMEOUT_DEFAULT (250 ms)
RETRY_TIMEOUT_S = 0.25
#: mavlink_mission.h MAVLINK_MISSION_PROTOCOL_TIMEOUT_DEFAULT (5 s)
PROTOCOL_TIMEOUT_S = 5.0
#: MavlinkMissionManager::_slow_rate_limiter (1 Hz MISSION_CURRENT)
CURRENT_INTERVAL_S = 1.0
#: MavlinkMissionManager::send(): MISSION_ITEM_REACHED "another 10 times"
REACHED_REPEATS = 10

# parse_mavlink_mission_item, MAV_FRAME_MISSION branch: the commands PX4 accepts there
_MISSION_FRAME_CMDS = {DO_JUMP, 42600, 211, DO_CHANGE_SPEED, 179, 189, 2003, 203, 204, 205,
                       1000, 532, 1001, 2000, 2001, 2500, 2501, 200, 206, 260, 214, 530, 534,
                       3000, 93, NAV_RETURN_TO_LAUNCH, 196, 197, 112, 114, 187}
_FENCE_RALLY_CMDS = {5001, 5002, 5003, 5004, 5100}


@dataclass
class StoredItem:
    """PX4's ``mission_item_s`` for the fields the mock keeps (parsed, not the raw message)."""

    nav_cmd: int
    frame: int                       # FRAME_MISSION, or the global frame it came in
    autocontinue: int = 1
    lat: float = math.nan
    lon: float = math.nan
    altitude: float = math.nan
    altitude_is_relative: bool = False
    time_inside: float = 0.0         # s (waypoint param1, loiter time param1)
    acceptance_radius: float = 0.0   # m (waypoint param2)
    yaw: float = math.nan            # rad, wrap_2pi(radians(param4))
    loiter_radius: float = 0.0
    force_heading: bool = False
    loiter_exit_xtrack: bool = False
    land_precision: float = 0.0
    params: tuple[float, ...] = (0.0,) * 7     # FRAME_MISSION items: param1-7

    @property
    def is_global(self) -> bool:
        return self.frame != FRAME_MISSION


def _wrap_2pi(x: float) -> float:
    if not math.isfinite(x):
        return x
    return x % (2 * math.pi)


def parse_item(msg: Any, int_mode: bool) -> tuple[int, StoredItem | None]:
    """``parse_mavlink_mission_item``: (MAV_MISSION_RESULT, item)."""
    frame = int(msg.frame)
    cmd = int(msg.command)
    p1, p2, p3, p4 = float(msg.param1), float(msg.param2), float(msg.param3), \
        float(msg.param4)
    is_int = msg.get_type() == "MISSION_ITEM_INT"
    global_frames = (FRAME_GLOBAL, FRAME_GLOBAL_RELATIVE_ALT) + (
        (FRAME_GLOBAL_INT, FRAME_GLOBAL_RELATIVE_ALT_INT) if int_mode else ())
    if frame in global_frames:
        lat = msg.x * 1e-7 if is_int else float(msg.x)
        lon = msg.y * 1e-7 if is_int else float(msg.y)
        it = StoredItem(nav_cmd=cmd, frame=frame, lat=lat, lon=lon, altitude=float(msg.z),
                        altitude_is_relative=frame in (FRAME_GLOBAL_RELATIVE_ALT,
                                                       FRAME_GLOBAL_RELATIVE_ALT_INT))
        if cmd == NAV_WAYPOINT:
            it.time_inside, it.acceptance_radius = p1, p2
            it.yaw = _wrap_2pi(math.radians(p4))
        elif cmd == NAV_LOITER_UNLIM:
            it.loiter_radius, it.yaw = p3, _wrap_2pi(math.radians(p4))
        elif cmd == NAV_LOITER_TIME:
            it.time_inside, it.force_heading, it.loiter_radius = p1, p2 > 0, p3
            it.loiter_exit_xtrack = p4 > 0
            it.yaw = _wrap_2pi(math.radians(p4))
        elif cmd == NAV_LAND:
            it.yaw, it.land_precision = _wrap_2pi(math.radians(p4)), p2
        elif cmd in (NAV_TAKEOFF, 84, 85):
            it.yaw = _wrap_2pi(math.radians(p4))
        elif cmd == NAV_LOITER_TO_ALT:
            it.force_heading, it.loiter_radius, it.loiter_exit_xtrack = p1 > 0, p2, p4 > 0
        elif cmd in (80, 201):          # NAV_ROI / DO_SET_ROI
            if int(p1) not in (0, 3):   # MAV_ROI_NONE, MAV_ROI_LOCATION
                return MISSION_INVALID_PARAM1, None
        elif cmd in _FENCE_RALLY_CMDS or cmd in (195, 4501, 5000):
            pass
        else:
            return MISSION_UNSUPPORTED, None
    elif frame == FRAME_MISSION:
        x = float(msg.x)
        y = float(msg.y)
        params = (p1, p2, p3, p4, x, y, float(msg.z))
        if cmd in (80, 201):
            if int(p1) not in (0, 1, 2):    # MAV_ROI_NONE, WPNEXT, WPINDEX
                return MISSION_INVALID_PARAM1, None
        elif cmd not in _MISSION_FRAME_CMDS:
            return MISSION_UNSUPPORTED, None
        it = StoredItem(nav_cmd=cmd, frame=FRAME_MISSION, params=params)
    else:
        return MISSION_UNSUPPORTED_FRAME, None
    it.autocontinue = int(msg.autocontinue)
    return MISSION_ACCEPTED, it


def format_item(mav: Any, it: StoredItem, seq: int, current: bool, int_mode: bool,
                target: tuple[int, int]) -> Any:
    """``format_mavlink_mission_item`` + ``send_mission_item``: the message for ``it``."""
    if not it.is_global:
        p = it.params
        x: float = p[4]
        y: float = p[5]
        frame = FRAME_MISSION
        p1, p2, p3, p4, z = p[0], p[1], p[2], p[3], p[6]
    else:
        p1 = p2 = p3 = p4 = 0.0
        x, y, z = it.lat, it.lon, it.altitude
        if it.altitude_is_relative:
            frame = FRAME_GLOBAL_RELATIVE_ALT_INT if int_mode else FRAME_GLOBAL_RELATIVE_ALT
        else:
            frame = FRAME_GLOBAL_INT if int_mode else FRAME_GLOBAL
        deg = math.degrees(it.yaw) if math.isfinite(it.yaw) else it.yaw
        if it.nav_cmd == NAV_WAYPOINT:
            p1, p2, p4 = it.time_inside, it.acceptance_radius, deg
        elif it.nav_cmd == NAV_LOITER_UNLIM:
            p3, p4 = it.loiter_radius, deg
        elif it.nav_cmd == NAV_LOITER_TIME:
            p1, p2 = it.time_inside, float(it.force_heading)
            p3, p4 = it.loiter_radius, float(it.loiter_exit_xtrack)
        elif it.nav_cmd == NAV_LAND:
            p2, p4 = it.land_precision, deg
        elif it.nav_cmd in (NAV_TAKEOFF, 84, 85):
            p4 = deg
        elif it.nav_cmd == NAV_LOITER_TO_ALT:
            p1, p2, p4 = float(it.force_heading), it.loiter_radius, \
                float(it.loiter_exit_xtrack)
        if int_mode:
            x, y = x * 1e7, y * 1e7
    ts, tc = target
    if int_mode:
        return mav.mission_item_int_encode(ts, tc, seq, frame, it.nav_cmd, int(current),
                                           it.autocontinue, p1, p2, p3, p4,
                                           _i32(x), _i32(y), z, TYPE_MISSION)
    return mav.mission_item_encode(ts, tc, seq, frame, it.nav_cmd, int(current),
                                   it.autocontinue, p1, p2, p3, p4, x, y, z, TYPE_MISSION)


def _i32(x: float) -> int:
    if not math.isfinite(x):
        return 0
    return int(max(-2147483648, min(2147483647, round(x))))


def crc32_for_item(msg: Any, prev: int) -> int:
    """``crc32_for_mission_item``: PX4's crc32part (no pre/post inversion) over frame,
    command, autocontinue and param1-7 (x, y as the message's raw 32 bits)."""
    xy = struct.pack("<ii", msg.x, msg.y) if msg.get_type() == "MISSION_ITEM_INT" \
        else struct.pack("<ff", msg.x, msg.y)
    raw = struct.pack("<BHB4f", msg.frame, msg.command, msg.autocontinue, msg.param1,
                      msg.param2, msg.param3, msg.param4) + xy + struct.pack("<f", msg.z)
    return (~zlib.crc32(raw, ~prev & 0xFFFFFFFF)) & 0xFFFFFFFF


@dataclass
class MissionStore:
    """The active mission as PX4's dataman and ``mission`` topic hold it, shared by all
    links, plus the navigator's ``mission_result`` (current, reached, finished)."""

    items: list[StoredItem] = field(default_factory=list)
    crc32: int = 0
    current_seq: int = 0
    #: mission_result: the last reached item (-1 none), finished, valid
    seq_reached: int = -1
    #: every item reached, in order (PX4's navigator passes DO items one cycle apart, so
    #: each gets its MISSION_ITEM_REACHED; the mock may pass several in one step)
    reached_log: list[int] = field(default_factory=list)
    finished: bool = False
    #: bumped on every new mission / set-current, so the navigator restarts its item
    generation: int = 0
    transfer_in_progress: bool = False

    @property
    def count(self) -> int:
        return len(self.items)

    @property
    def valid(self) -> bool:
        """mission_result.valid: the mock's feasibility check is "has items"."""
        return bool(self.items)

    def replace(self, items: list[StoredItem], current: int, crc: int) -> None:
        self.items = items
        self.crc32 = crc
        self.current_seq = current if 0 <= current < len(items) else 0
        self.seq_reached = -1
        self.reached_log.clear()
        self.finished = False
        self.generation += 1

    def reach(self, seq: int) -> None:
        self.seq_reached = seq
        self.reached_log.append(seq)
        if len(self.reached_log) > 4096:
            del self.reached_log[:2048]

    def clear(self) -> None:
        self.replace([], 0, 0)

    def set_current(self, seq: int) -> bool:
        if not 0 <= seq < len(self.items):
            return False
        self.current_seq = seq
        self.finished = False
        self.generation += 1
        return True


Sender = Callable[[Any], object]     # sends one message (what it returns is ignored)


class MissionManager:
    """One link's MavlinkMissionManager."""

    def __init__(self, store: MissionStore, mav: Any, sysid: int, compid: int,
                 text: Callable[[int, str], None], nav_state: Callable[[], str]) -> None:
        self.store = store
        self.m = mav
        self.sysid, self.compid = sysid, compid
        self._text = text
        self._nav_state = nav_state
        self.state = "idle"             # idle | sendlist | getlist
        self.mission_type = TYPE_MISSION
        self.int_mode = False
        self.partner = (0, 0)
        self.transfer_seq = 0
        self.transfer_count = 0
        self.transfer_current = -1
        self.transfer_crc = 0
        self._transfer_items: list[StoredItem] = []
        self.time_last_recv = 0.0
        self.time_last_sent = 0.0
        self._current_sent = store.current_seq
        self._last_reached = -1
        self._reached_sent = 0
        self._reached_n = len(store.reached_log)
        self._next_current_t = 0.0
        self._gen = store.generation

    # ------------------------------------------------------------------- helpers

    def _for_us(self, msg: Any) -> bool:
        """CHECK_SYSID_COMPID_MISSION: our system; our component, 190 or broadcast."""
        return msg.target_system == self.sysid and msg.target_component in (self.compid, 190,
                                                                            0)

    def _crit(self, text: str) -> None:
        self._text(2, text)

    def _ack(self, send: Sender, target: tuple[int, int], result: int) -> None:
        send(self.m.mission_ack_encode(target[0], target[1], result, self.mission_type))

    def _count_of(self, mission_type: int) -> int:
        return self.store.count if mission_type == TYPE_MISSION else 0

    def _request(self, send: Sender, t: float) -> None:
        self.time_last_sent = t
        ts, tc = self.partner
        if self.int_mode:
            send(self.m.mission_request_int_encode(ts, tc, self.transfer_seq,
                                                   self.mission_type))
        else:
            send(self.m.mission_request_encode(ts, tc, self.transfer_seq, self.mission_type))

    def mission_state(self) -> int:
        s = self.store
        if s.count == 0:
            return STATE_UNKNOWN          # mission_result not valid / no items
        if s.seq_reached < 0:
            return STATE_NOT_STARTED
        if s.finished:
            return STATE_COMPLETE
        mode = self._nav_state()
        if mode == "AUTO.MISSION":
            return STATE_ACTIVE
        if mode == "AUTO.LOITER":
            return STATE_PAUSED
        return STATE_UNKNOWN

    def _current_msg(self) -> Any:
        s = self.store
        total = s.count if s.count > 0 else 65535
        return self.m.mission_current_encode(s.current_seq, total, self.mission_state(), 0)

    # -------------------------------------------------------------------- send()

    def service(self, send: Sender, t: float) -> None:
        """``MavlinkMissionManager::send()``: called at the end of every chunk."""
        s = self.store
        changed = False
        if self._current_sent != s.current_seq or self._gen != s.generation:
            self._gen = s.generation
            if self._current_sent != s.current_seq:
                self._current_sent = s.current_seq
                if s.count > 0:
                    send(self._current_msg())
            changed = True
        if self._reached_n > len(s.reached_log):
            self._reached_n = 0              # a new mission
        if self._reached_n < len(s.reached_log):
            for seq in s.reached_log[self._reached_n:]:
                if s.count > 0:
                    send(self.m.mission_item_reached_encode(seq))
            self._reached_n = len(s.reached_log)
            self._last_reached = s.seq_reached
            self._reached_sent = 0
            changed = True
        if not changed and t + 1e-9 >= self._next_current_t:
            self._next_current_t = t + CURRENT_INTERVAL_S
            send(self._current_msg())
            if s.count > 0 and self._last_reached >= 0 \
                    and self._reached_sent < REACHED_REPEATS:
                send(self.m.mission_item_reached_encode(self._last_reached))
                self._reached_sent += 1
        if self.state == "getlist" and self.time_last_sent > 0 \
                and t - self.time_last_sent > RETRY_TIMEOUT_S:
            self._request(send, t)
        elif self.state != "idle" and self.time_last_recv > 0 \
                and t - self.time_last_recv > PROTOCOL_TIMEOUT_S:
            self._crit("Operation timeout")
            self.state = "idle"
            s.transfer_in_progress = False
        elif self.state == "idle":
            self.time_last_sent = self.time_last_recv = 0.0

    # ------------------------------------------------------------------ handlers

    def handle(self, kind: str, msg: Any, send: Sender, t: float) -> None:
        src = (msg.get_srcSystem(), msg.get_srcComponent())
        if not self._for_us(msg):
            return
        if kind == "MISSION_COUNT":
            self._on_count(msg, src, send, t)
        elif kind in ("MISSION_ITEM", "MISSION_ITEM_INT"):
            self.int_mode = kind == "MISSION_ITEM_INT"
            self._on_item(msg, src, send, t)
        elif kind in ("MISSION_REQUEST", "MISSION_REQUEST_INT"):
            self.int_mode = kind == "MISSION_REQUEST_INT"
            self._on_request(msg, src, send, t)
        elif kind == "MISSION_REQUEST_LIST":
            self._on_request_list(msg, src, send, t)
        elif kind == "MISSION_ACK":
            self._on_ack(msg, src, send, t)
        elif kind == "MISSION_CLEAR_ALL":
            self._on_clear(msg, src, send, t)
        elif kind == "MISSION_SET_CURRENT":
            self._on_set_current(msg, t)

    def _on_count(self, msg: Any, src: tuple[int, int], send: Sender, t: float) -> None:
        s = self.store
        mtype = int(getattr(msg, "mission_type", 0))
        if self.state == "idle":
            self.time_last_recv = t
            if s.transfer_in_progress:       # an upload on another link
                self.mission_type = mtype
                self._ack(send, src, MISSION_ERROR)
                return
            self.partner = src
            self.mission_type = mtype
            self.transfer_crc = 0
            if mtype not in (TYPE_MISSION,):
                # fence / rally are not implemented (and not advertised)
                self._ack(send, src, MISSION_UNSUPPORTED)
                return
            if msg.count > NUM_MISSIONS_SUPPORTED:
                self._ack(send, src, MISSION_NO_SPACE)
                return
            if msg.count == 0:
                s.clear()
                self._ack(send, src, MISSION_ACCEPTED)
                return
            s.transfer_in_progress = True
            self.state = "getlist"
            self.transfer_seq = 0
            self.transfer_count = int(msg.count)
            self.transfer_current = -1
            self._transfer_items = []
        elif self.state == "getlist":
            self.time_last_recv = t
            if src != self.partner:
                self._ack(send, src, MISSION_ERROR)
                return
            if self.transfer_seq != 0:
                self._crit("WPM: REJ. CMD: Busy")
                self._ack(send, self.partner, MISSION_ERROR)
                return
            # our MISSION_REQUEST was lost: ask again
        else:
            self._crit("WPM: IGN MISSION_COUNT: Busy")
            self._ack(send, src, MISSION_ERROR)
            return
        self._request(send, t)

    def _on_item(self, msg: Any, src: tuple[int, int], send: Sender, t: float) -> None:
        s = self.store
        if src != self.partner:
            self._crit("REJ. MIS ITEM: partner id mismatch")
            return
        if int(getattr(msg, "mission_type", 0)) != self.mission_type:
            self._ack(send, self.partner, MISSION_ERROR)
            return
        if self.state == "getlist":
            self.time_last_recv = t
            if msg.seq != self.transfer_seq:
                return                            # not the one we asked for: ignored
        elif self.state == "idle":
            if self.transfer_seq == msg.seq + 1:
                # the last item again: the client missed our ACK
                self._ack(send, self.partner, MISSION_ACCEPTED)
            else:
                self._crit("IGN MISSION_ITEM: No transfer")
                self._ack(send, self.partner, MISSION_ERROR)
            return
        else:
            self._crit("IGN MISSION_ITEM: Busy")
            self._ack(send, self.partner, MISSION_ERROR)
            return
        result, item = parse_item(msg, self.int_mode)
        if result != MISSION_ACCEPTED or item is None:
            self._crit("IGN MISSION_ITEM: Invalid item")
            self._ack(send, self.partner, result)
            self.state = "idle"
            s.transfer_in_progress = False
            return
        self.transfer_crc = crc32_for_item(msg, self.transfer_crc)
        if item.nav_cmd in _FENCE_RALLY_CMDS:
            self._ack(send, self.partner, MISSION_ERROR)     # check_failed
            self.state = "idle"
            s.transfer_in_progress = False
            return
        self._transfer_items.append(item)
        if msg.current:
            self.transfer_current = int(msg.seq)
        self.transfer_seq = int(msg.seq) + 1
        if self.transfer_seq == self.transfer_count:
            if self.transfer_crc != s.crc32 or s.count != self.transfer_count:
                s.replace(self._transfer_items, self.transfer_current, self.transfer_crc)
            self.state = "idle"
            self._ack(send, self.partner, MISSION_ACCEPTED)
            s.transfer_in_progress = False
        else:
            self._request(send, t)

    def _on_request_list(self, msg: Any, src: tuple[int, int], send: Sender,
                         t: float) -> None:
        mtype = int(getattr(msg, "mission_type", 0))
        if self.transfer_seq == self._count_of(self.mission_type):
            self.state = "idle"                 # all sent, the final ACK was lost
        if self.state == "idle" or (self.state == "sendlist" and mtype == self.mission_type
                                    and src == self.partner):
            self.time_last_recv = t
            self.state = "sendlist"
            self.mission_type = mtype
            self.transfer_seq = 0
            self.transfer_count = self._count_of(mtype)
            self.partner = src
            self.time_last_sent = t
            send(self.m.mission_count_encode(src[0], src[1], self.transfer_count, mtype))
        else:
            self._text(6, "Mission download request ignored, already active")

    def _on_request(self, msg: Any, src: tuple[int, int], send: Sender, t: float) -> None:
        if src != self.partner:
            self._crit("WPM: REJ. CMD: partner id mismatch")
            return
        if self.state == "sendlist":
            if int(getattr(msg, "mission_type", 0)) != self.mission_type:
                return
            self.time_last_recv = t
            seq = int(msg.seq)
            if seq == self.transfer_seq and self.transfer_seq < self.transfer_count:
                self.transfer_seq += 1
            elif seq == self.transfer_seq - 1:
                pass                             # asked again
            else:
                self.state = "idle"
                self._ack(send, self.partner, MISSION_ERROR)
                self._crit("WPM: REJ. CMD: Req. WP was unexpected")
                return
            if seq < self._count_of(self.mission_type):
                s = self.store
                self.time_last_sent = t
                send(format_item(self.m, s.items[seq], seq, s.current_seq == seq,
                                 self.int_mode, self.partner))
            else:
                self.state = "idle"
                self._ack(send, self.partner, MISSION_ERROR)
                self._crit("WPM: REJ. CMD: Req. WP was unexpected")
        elif self.state == "idle":
            return                   # "silently ignore": some OSDs are buggy
        else:
            self._crit("WPM: REJ. CMD: Busy")

    def _on_ack(self, msg: Any, src: tuple[int, int], send: Sender, t: float) -> None:
        if src != self.partner:
            self._crit("REJ. WP CMD: partner id mismatch")
            return
        if self.state == "sendlist" and int(getattr(msg, "mission_type", 0)) \
                == self.mission_type:
            self.time_last_recv = t
            self.state = "idle"
        elif self.state == "getlist":
            if msg.type == MISSION_UNSUPPORTED:     # the client wants the other encoding
                self.int_mode = not self.int_mode
                self._request(send, t)
            elif msg.type == MISSION_OPERATION_CANCELLED:
                self.state = "idle"
                self.store.transfer_in_progress = False

    def _on_clear(self, msg: Any, src: tuple[int, int], send: Sender, t: float) -> None:
        if self.state != "idle":
            self._crit("WPM: IGN CLEAR CMD: Busy")
            return
        self.time_last_recv = t
        self.mission_type = int(getattr(msg, "mission_type", 0))
        if self.mission_type in (TYPE_MISSION, TYPE_ALL):
            self.store.clear()
        self._ack(send, src, MISSION_ACCEPTED)

    def _on_set_current(self, msg: Any, t: float) -> None:
        if self.state != "idle":
            self._crit("WPM: IGN WP CURR CMD: Busy")
            return
        self.time_last_recv = t
        if not self.store.set_current(int(msg.seq)):
            self._crit("WPM: WP CURR CMD: Not in list")


MISSION_MESSAGES = ("MISSION_COUNT", "MISSION_ITEM", "MISSION_ITEM_INT", "MISSION_REQUEST",
                    "MISSION_REQUEST_INT", "MISSION_REQUEST_LIST", "MISSION_ACK",
                    "MISSION_CLEAR_ALL", "MISSION_SET_CURRENT")


class MissionProtocol:
    """Every link's manager over one store; the simulator registers :meth:`handlers` and
    calls :meth:`service` at the end of each chunk."""

    def __init__(self, store: MissionStore, mav: Any, sysid: int, compid: int,
                 text: Callable[[int, str], None], nav_state: Callable[[], str]) -> None:
        self.store = store
        self._args = (mav, sysid, compid, text, nav_state)
        self.managers: dict[str, MissionManager] = {}

    def manager(self, link: str) -> MissionManager:
        m = self.managers.get(link)
        if m is None:
            m = self.managers[link] = MissionManager(self.store, *self._args)
        return m

    def handle(self, link: str, kind: str, msg: Any, send: Sender, t: float) -> None:
        self.manager(link).handle(kind, msg, send, t)

    def service(self, link: str, send: Sender, t: float) -> None:
        self.manager(link).service(send, t)

    def reboot(self) -> None:
        """A new boot: every manager starts idle (the store, like dataman, is kept)."""
        self.managers.clear()
        self.store.transfer_in_progress = False
        self.store.seq_reached = -1
        self.store.finished = False
