"""The ground station's I/O: the link, our codec and MAVSDK (native v4 API).

What the safety pilot and the researcher watch beside ``ibsmc-fly``: a live terminal
view of the vehicle (mode, arming, GPS, position, speed, battery, link health, the
IB-SMC's phase and tracking error as ``ibsmc-fly`` publishes them, plain warnings), abort
keys and one-shot abort commands that put PX4 in Hold, Land or Return and confirm the
acknowledgement, and a telemetry CSV of its own.

How it is put together:

* The link is the project's transport (:func:`~ibsmc_offboard.mavlink.transport.open_link`:
  ``udp://:14550`` listens like QGroundControl, ``udpout://host:port``, ``tcp://``,
  ``serial://``). Every received chunk goes both to our codec (link statistics: rates,
  age, sequence-gap drops, which MAVSDK does not expose; the vehicle HEARTBEAT for the
  exact PX4 custom mode and ``system_status``; the forwarded ``ib_*`` status, whatever
  system id sent it) and to MAVSDK through a ``raw://`` connection; what MAVSDK sends
  (its GCS heartbeat, requests, commands) goes out on the same link.
* MAVSDK finds the vehicle (``first_autopilot``), streams telemetry (GPS, position,
  velocity, attitude, battery, status texts: the Telemetry plugin) and sends the
  mode commands with retries, waiting for the final COMMAND_ACK (MavlinkDirect's
  ``send_command``, which returns the raw MAV_RESULT).
* Signing (``--signing-key``): our codec signs every frame MAVSDK hands us before it goes
  out (:func:`~ibsmc_offboard.mavlink.framing.sign_raw`) and verifies every frame that
  comes in; only the frames it accepted reach MAVSDK, their signature block stripped
  (MAVSDK never holds the key). With ``--signing-require`` (the default) unsigned frames
  other than HEARTBEAT and RADIO_STATUS, replays and MAVLink 1 are refused and counted.
* Abort = ``MAV_CMD_DO_SET_MODE`` (1, main, sub) for AUTO.LOITER / AUTO.LAND / AUTO.RTL,
  straight to the autopilot on its GCS link, so it works whether or not ``ibsmc-fly`` is
  alive; ``ibsmc-fly`` sees the mode change as a pilot takeover and stops.

The state (:mod:`.state`: :class:`VehicleView`, :class:`LinkMonitor`, :class:`IbStatus`,
the warnings) and the screen (:mod:`.screen`) are pure and tested without a terminal; this
module holds them and feeds them.
"""
from __future__ import annotations

import asyncio
import contextlib
import json
import logging
import math
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from ..errors import LinkError, UsageError
from ..mavlink.codec import MavCodec
from ..mavlink.framing import sign_raw, split_frames, strip_signature
from ..mavlink.px4 import (
    MAV_AUTOPILOT_INVALID,
    MAV_COMP_ID_MISSIONPLANNER,
    MAV_TYPE_GCS,
    MAVSDK_GCS_SYSTEM_ID,
    MavCmd,
    MavResult,
    do_set_mode_params,
    result_name,
)
from ..mavlink.signing import SigningConfig, load_signing_key
from ..mavlink.transport import Link, UdpListenLink, UdpOutLink, open_link, parse_url
from .recorder import record_row
from .screen import render, status_line
from .state import Abort, IbStatus, LinkMonitor, VehicleView, WarningLimits, apply_status

log = logging.getLogger(__name__)

#: MAVSDK's own ground-station identity (Configuration GROUND_STATION: 245/190).
GCS_SYSTEM_ID = MAVSDK_GCS_SYSTEM_ID
GCS_COMPONENT_ID = MAV_COMP_ID_MISSIONPLANNER

# -------------------------------------------------------------------------- the station


@dataclass(frozen=True)
class GcsConfig:
    """What ``ibsmc-gcs`` was asked for."""

    url: str = "udp://:14550"
    abort: Abort | None = None
    record: Path | None = None
    record_rate_hz: float = 5.0
    refresh_hz: float = 4.0
    timeout_s: float = 10.0          # how long a one-shot abort waits for the vehicle
    ack_timeout_s: float = 5.0
    duration_s: float | None = None  # live view: quit after this long (scripts, tests)
    limits: WarningLimits = WarningLimits()
    signing_key: Path | None = None  # MAVLink 2 signing key file (never printed)
    signing_require: bool = True
    signing_timestamp: Path | None = None   # default: the key file + ".ibsmc-gcs.ts"

    def __post_init__(self) -> None:
        parse_url(self.url)  # UsageError naming the URL
        if not self.refresh_hz >= 2.0:
            raise UsageError("--refresh must be at least 2 Hz")
        if not self.record_rate_hz > 0:
            raise UsageError("--record-rate must be positive")

    def signing_config(self) -> SigningConfig | None:
        """The codec's signing (ConfigError naming the key file if it is unusable)."""
        if self.signing_key is None:
            return None
        ts = self.signing_timestamp or self.signing_key.with_name(
            self.signing_key.name + ".ibsmc-gcs.ts")
        return SigningConfig(load_signing_key(self.signing_key), link_id=1,
                             require=self.signing_require, timestamp_store=ts)


@dataclass(frozen=True)
class CommandOutcome:
    """The vehicle's answer to a mode command."""

    action: Abort
    result: int | None              # MAV_RESULT; None = no acknowledgement
    reason: str = ""                # STATUSTEXT near a refusal, or why no ack
    confirmed_mode: str | None = None  # the mode the next heartbeat showed
    sent: bool = True               # False: there was no vehicle to send it to

    @property
    def accepted(self) -> bool:
        return self.result == MavResult.ACCEPTED

    def describe(self) -> str:
        what = f"{self.action.name.lower()} ({self.action.mode.px4_name})"
        if not self.sent:
            return f"{what}: not sent: {self.reason}"
        if self.result is None:
            return f"{what}: no acknowledgement: {self.reason}"
        if self.accepted:
            if self.confirmed_mode == self.action.mode.px4_name:
                return f"{what}: ACCEPTED, vehicle now in {self.confirmed_mode}"
            shown = self.confirmed_mode or "?"
            return f"{what}: ACCEPTED, but the vehicle still reports {shown}"
        text = f"{what}: refused: {result_name(self.result)}"
        return text + (f" ({self.reason})" if self.reason else "")


_SEVERITY = {0: "DEBUG", 1: "INFO", 2: "NOTICE", 3: "WARNING", 4: "ERROR", 5: "CRITICAL",
             6: "ALERT", 7: "EMERGENCY"}  # MAVSDK's StatusTextType order


class GroundStation:
    """The link, the codec, MAVSDK and the state; an async context manager.

    ``clock`` is the monotonic clock used for ages and rates (injectable for tests).
    """

    def __init__(self, cfg: GcsConfig, clock: Callable[[], float] = time.monotonic) -> None:
        self.cfg = cfg
        self.clock = clock
        self.view = VehicleView()
        self.link_monitor = LinkMonitor()
        self.ib = IbStatus()
        self.link: Link | None = None
        self.link_error: str | None = None
        self.codec = MavCodec(GCS_SYSTEM_ID, GCS_COMPONENT_ID, signing=cfg.signing_config())
        self.unsignable_out = 0          # MAVSDK frames that could not be signed (dropped)
        self.start_s = clock()
        self._mavsdk: Any = None
        self._system: Any = None
        self._direct: Any = None
        self._telemetry: Any = None
        self._tasks: set[asyncio.Task[Any]] = set()
        self._loop: asyncio.AbstractEventLoop | None = None
        self._vehicle_found = asyncio.Event()
        self._heartbeat_seen = asyncio.Event()
        self._datagram = False

    # -- lifecycle
    async def __aenter__(self) -> GroundStation:
        await self.open()
        return self

    async def __aexit__(self, *exc: object) -> None:
        await self.close()

    async def open(self) -> None:
        from mavsdk import ComponentType, Configuration, Mavsdk

        self._loop = asyncio.get_running_loop()
        self.link = await open_link(self.cfg.url)
        self._datagram = isinstance(self.link, UdpListenLink | UdpOutLink)
        config = Configuration.create_with_component_type(ComponentType.GROUND_STATION)
        self._mavsdk = Mavsdk(config)
        self._mavsdk.add_any_connection_with_handle("raw://")
        self._mavsdk.subscribe_raw_bytes_to_be_sent(self._outgoing)
        self._spawn(self._read_loop(), "reader")
        self._spawn(self._discover(), "discover")

    async def close(self) -> None:
        tasks = list(self._tasks)
        for t in tasks:
            t.cancel()
        for t in tasks:
            with contextlib.suppress(BaseException):
                await t
        # MAVSDK objects go down in order, on this thread: plugins, then the instance. (A
        # plugin collected by the GC while the instance is destroyed elsewhere aborts.)
        for plugin in (self._telemetry, self._direct):
            if plugin is not None:
                plugin.destroy()
        self._telemetry = self._direct = None
        if self._mavsdk is not None:
            mav, self._mavsdk = self._mavsdk, None
            mav.destroy()
        if self.link is not None:
            await self.link.close()
        self.codec.close()             # persists the signing timestamp

    def _spawn(self, coro: Any, name: str) -> asyncio.Task[Any]:
        task = asyncio.create_task(coro, name=f"gcs-{name}")
        self._tasks.add(task)
        task.add_done_callback(self._task_done)
        return task

    def _task_done(self, task: asyncio.Task[Any]) -> None:
        self._tasks.discard(task)
        if not task.cancelled() and task.exception() is not None:
            log.warning("%s ended: %r", task.get_name(), task.exception())

    # -- bytes both ways
    def _outgoing(self, data: bytes) -> None:
        """MAVSDK's bytes to send (called on MAVSDK's thread)."""
        loop, link = self._loop, self.link
        if loop is None or link is None:
            return
        send = link.send if self.codec.signing is None else self._send_signed
        with contextlib.suppress(RuntimeError):  # the loop is closing
            loop.call_soon_threadsafe(send, bytes(data))

    def _send_signed(self, data: bytes) -> None:
        """MAVSDK's frames, signed with our key (on the loop's thread: the signing state
        is not shared with MAVSDK's)."""
        assert self.codec.signing is not None and self.link is not None
        out = []
        for frame in split_frames(data):
            signed = sign_raw(self.codec.signing, frame)
            if signed is None:
                self.unsignable_out += 1
            else:
                out.append(signed)
        if out:
            self.link.send(b"".join(out))

    async def _read_loop(self) -> None:
        assert self.link is not None
        while True:
            try:
                data = await self.link.recv()
            except LinkError as exc:
                self.link_error = str(exc)
                return
            msgs = self.ingest(data, self.clock())
            if self._mavsdk is not None:
                if self.codec.signing is not None:
                    # only what our codec verified, unsigned again: MAVSDK holds no key
                    data = b"".join(strip_signature(bytes(m.get_msgbuf())) for m in msgs)
                if data:
                    self._mavsdk.pass_received_raw_bytes(data)

    def ingest(self, data: bytes, now_s: float) -> list[Any]:
        """Account for and decode one received chunk (link stats, heartbeat, ib status);
        returns the messages accepted."""
        before = self.codec.stats.bad_data
        msgs = self.codec.decode(data, datagram=self._datagram)
        self.link_monitor.bad_data(self.codec.stats.bad_data - before)
        for msg in msgs:
            self._message(msg, now_s)
        return msgs

    def _message(self, msg: Any, now_s: float) -> None:
        kind = msg.get_type()
        sysid, compid = msg.get_srcSystem(), msg.get_srcComponent()
        if kind == "HEARTBEAT" and msg.autopilot != MAV_AUTOPILOT_INVALID \
                and msg.type != MAV_TYPE_GCS:
            if self.view.system_id is None:
                self.view.system_id = sysid
            if sysid == self.view.system_id:
                self.view.heartbeat(int(msg.custom_mode), int(msg.base_mode),
                                    int(msg.system_status), now_s)
                self._heartbeat_seen.set()
        own = self.view.system_id is not None and sysid == self.view.system_id
        self.link_monitor.message(kind, sysid, compid, msg.get_seq(), now_s, count_drops=own)
        if kind == "HEARTBEAT":
            self.link_monitor.heartbeat(sysid, compid, int(msg.type), now_s)
        if kind in ("NAMED_VALUE_FLOAT", "DEBUG_VECT"):
            apply_status(self.ib, kind, msg.to_dict(), now_s, (sysid, compid))
        elif own and hasattr(msg, "time_boot_ms"):
            self.view.time_boot_ms = int(msg.time_boot_ms)

    # -- MAVSDK
    async def _discover(self) -> None:
        from mavsdk.asyncio.system import System

        assert self._mavsdk is not None and self._loop is not None
        loop = self._loop
        while True:
            fut: asyncio.Future[Any] = loop.create_future()

            def done(raw: Any, fut: asyncio.Future[Any] = fut) -> None:
                with contextlib.suppress(RuntimeError):
                    loop.call_soon_threadsafe(
                        lambda: None if fut.done() else fut.set_result(raw))

            handle = self._mavsdk.first_autopilot_async(5.0, done)
            try:
                raw = await fut
            finally:
                if self._mavsdk is not None:
                    self._mavsdk.cancel_first_autopilot(handle)
            if raw is not None:
                break
        self._system = System(raw)
        self.view.system_id = await self._system.get_system_id()
        self.view.found = True
        self._subscribe()
        self._vehicle_found.set()

    def _subscribe(self) -> None:
        from mavsdk.asyncio.plugins.mavlink_direct import MavlinkDirectAsync
        from mavsdk.asyncio.plugins.telemetry import TelemetryAsync

        tel = self._telemetry = TelemetryAsync(self._system)
        self._direct = MavlinkDirectAsync(self._system)
        v = self.view

        def gps(g: Any) -> None:
            v.gps_fix, v.gps_sats = int(g.fix_type), int(g.num_satellites)

        def position(p: Any) -> None:
            v.lat_deg, v.lon_deg = p.latitude_deg, p.longitude_deg
            v.alt_amsl_m, v.rel_alt_m = p.absolute_altitude_m, p.relative_altitude_m

        def pos_vel(pv: Any) -> None:
            v.north_m, v.east_m, v.down_m = (pv.position.north_m, pv.position.east_m,
                                             pv.position.down_m)
            v.vn_m_s, v.ve_m_s, v.vd_m_s = (pv.velocity.north_m_s, pv.velocity.east_m_s,
                                            pv.velocity.down_m_s)

        def attitude(a: Any) -> None:
            v.roll_rad, v.pitch_rad, v.yaw_rad = (math.radians(a.roll_deg),
                                                  math.radians(a.pitch_deg),
                                                  math.radians(a.yaw_deg))

        def battery(b: Any) -> None:
            v.battery_v, v.battery_pct = b.voltage_v, b.remaining_percent

        def status_text(s: Any) -> None:
            v.status_texts.append((self.clock(), _SEVERITY.get(int(s.type), "?"), s.text))

        for name, gen, fn in (
                ("gps", tel.subscribe_gps_info, gps),
                ("position", tel.subscribe_position, position),
                ("posvel", tel.subscribe_position_velocity_ned, pos_vel),
                ("attitude", tel.subscribe_attitude_euler, attitude),
                ("battery", tel.subscribe_battery, battery),
                ("statustext", tel.subscribe_status_text, status_text)):
            self._spawn(self._pump(gen, fn), name)

    @staticmethod
    async def _pump(gen: Callable[[], Any], fn: Callable[[Any], None]) -> None:
        async for item in gen():
            fn(item)

    async def wait_vehicle(self, timeout_s: float) -> bool:
        """True once MAVSDK has found the autopilot and its heartbeat was decoded."""
        try:
            await asyncio.wait_for(asyncio.gather(self._vehicle_found.wait(),
                                                  self._heartbeat_seen.wait()), timeout_s)
        except asyncio.TimeoutError:
            return False
        return True

    async def set_mode(self, action: Abort, confirm_s: float = 3.0) -> CommandOutcome:
        """Send DO_SET_MODE for ``action``'s mode; wait for the ack and the next heartbeat."""
        from mavsdk.plugins.mavlink_direct import MavlinkDirectError, MavlinkMessage

        if self._direct is None or self.view.system_id is None:
            outcome = CommandOutcome(action, None, "no vehicle found yet", sent=False)
            self.view.last_command = outcome.describe()
            return outcome
        mode = action.mode
        p1, p2, p3 = do_set_mode_params(mode)
        fields = {"target_system": self.view.system_id, "target_component": 1,
                  "command": int(MavCmd.DO_SET_MODE), "confirmation": 0, "param1": p1,
                  "param2": p2, "param3": p3, "param4": 0.0, "param5": 0.0, "param6": 0.0,
                  "param7": 0.0}
        msg = MavlinkMessage("COMMAND_LONG", GCS_SYSTEM_ID, GCS_COMPONENT_ID,
                             self.view.system_id, 1, json.dumps(fields))
        sent_s = self.clock()
        self.view.last_command = f"{action.name.lower()}: sent, waiting for the ack"
        try:
            ack = await asyncio.wait_for(self._direct.send_command(msg), self.cfg.ack_timeout_s)
        except MavlinkDirectError as exc:
            outcome = CommandOutcome(action, None, f"MAVSDK: {exc.result.name}")
            self.view.last_command = outcome.describe()
            return outcome
        except asyncio.TimeoutError:
            outcome = CommandOutcome(action, None, f"none within {self.cfg.ack_timeout_s:g} s")
            self.view.last_command = outcome.describe()
            return outcome
        try:
            result = int(json.loads(ack.fields_json)["result"])
        except (ValueError, KeyError, TypeError):
            result = None
        reason = ""
        confirmed: str | None = None
        if result == MavResult.ACCEPTED:
            self.view.commanded_mode = int(mode)
            deadline = self.clock() + confirm_s
            while self.clock() < deadline and self.view.custom_mode != int(mode):
                await asyncio.sleep(0.05)
            confirmed = self.view.mode
        elif result is not None:
            await asyncio.sleep(0.3)  # PX4 sends its reason as a STATUSTEXT
            texts = [t for ts, sev, t in self.view.status_texts
                     if ts >= sent_s and sev in ("WARNING", "ERROR", "CRITICAL", "ALERT",
                                                 "EMERGENCY", "NOTICE", "INFO")]
            reason = "; ".join(texts[-2:])
        outcome = CommandOutcome(action, result, reason or ("" if result is not None
                                                            else "unreadable ack"), confirmed)
        self.view.last_command = outcome.describe()
        return outcome

    def status_line(self) -> str:
        line = status_line(self.view, self.link_monitor, self.ib, self.clock(),
                           self.cfg.limits)
        return line if not self.link_error else f"LINK ERROR: {self.link_error} | {line}"

    def record_row(self) -> dict[str, Any]:
        return record_row(self.view, self.link_monitor, self.ib, self.clock(), self.start_s)

    def screen(self, keys: bool = True, width: int = 100) -> list[str]:
        lines = render(self.view, self.link_monitor, self.ib, self.clock(), self.cfg.url,
                       self.cfg.limits, keys=keys, width=width)
        if self.link_error:
            lines.insert(1, f"LINK ERROR: {self.link_error}")
        return lines


