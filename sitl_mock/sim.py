"""The mock autopilot's run loop and its MAVLink side: endpoints, handlers, timing.

One asyncio loop does everything. The world advances in chunks so that vehicle time runs
``speed`` times faster than the wall clock (``speed`` 0: as fast as the CPU allows);
between chunks the loop receives, so a message is acted on at the vehicle time of the
chunk boundary (at most 50 ms of vehicle time late). Streams are scheduled per physics
step in vehicle time and leave at the end of the chunk, batched per link. If the host
cannot keep up, the debt is dropped after 0.25 s of vehicle time ("slips" are counted)
rather than run in a burst.

Incoming MAVLink (PX4 mavlink_receiver.cpp, Commander.cpp; v1.16): commands for another system id or
component are ignored; every command for us gets one COMMAND_ACK on the link it came in
on (unsupported ones: 3); SET_ATTITUDE_TARGET / SET_POSITION_TARGET_* are parsed with
PX4's type_mask rules, and setpoints that are non-finite or out of range (|position| >
1e4 m, |velocity| > 100 m/s, |acceleration| > 100 m/s^2, |rate| > 50 rad/s, thrust
outside [-1, 1], a quaternion of norm outside [0.5, 2]) are rejected and counted; the
parameter protocol; TIMESYNC requests answered; MANUAL_CONTROL; PX4's mission protocol
on every link (:mod:`sitl_mock.mission`). Messages that are not addressed to us are
forwarded between the offboard and GCS links as PX4's ``-f`` does (NAMED_VALUE_FLOAT,
DEBUG_VECT, ...).
Malformed, truncated, bad-CRC and unknown-id frames are dropped and counted.

Signing (:mod:`sitl_mock.signing`): with a key every link signs and (by default) requires
signatures; SETUP_SIGNING provisions, changes or removes the key as PX4 v1.18 does.
Faults (:mod:`sitl_mock.faults`) come from ``--fault`` and from the JSON control channel
(:mod:`sitl_mock.controlport`), which also reports the vehicle's state to tests.
Everything a message made the vehicle do (a command accepted, a setpoint used, a
parameter or the key changed) is counted per sending system id in ``acted``.

Reboots (docs/reliability.md E3; :meth:`Simulator.reboot`): MAV_CMD_PREFLIGHT_REBOOT_SHUTDOWN
(246) as PX4's Commander answers it, and the ``reboot`` fault (a reset even in flight).
While the autopilot is off nothing is sent and everything received is dropped; at boot
time_boot restarts at 0, every link's sequence numbers at 0 and its streams at their
defaults, on the same sockets (PX4 SITL comes back on the same ports).
"""

from __future__ import annotations

import asyncio
import contextlib
import functools
import heapq
import logging
import math
import struct
import time
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import numpy as np

from ibsmc_offboard.control.ppid import setpoint_valid
from ibsmc_offboard.errors import IbsmcError, LinkError
from ibsmc_offboard.mavlink.codec import MavCodec
from ibsmc_offboard.mavlink.codec import mavlink2 as mav
from ibsmc_offboard.mavlink.px4 import (
    MAV_TYPE_GCS,
    MAV_TYPE_ONBOARD_CONTROLLER,
    MavCmd,
    MavResult,
    PX4Mode,
    float_to_param_value,
    param_id_str,
    param_value_to_float,
)
from ibsmc_offboard.mavlink.signing import SigningState
from ibsmc_offboard.mavlink.transport import Link, TcpServerEndpoint
from ibsmc_offboard.params import load_airframe

from .clock import SLEEP_MIN_S, Lockstep, Pacer
from .commander import Severity
from .config import SimConfig
from .controlport import ControlProtocol, finite, open_control_port
from .endpoints import STATUSTEXT_MAX_AGE_S, MavEndpoint
from .faults import DEFAULT_BOOT_S, FaultInjector, parse_fault
from .mission import MISSION_MESSAGES, MissionProtocol
from .params import INT32
from .serverlinks import PtyMasterLink, PtyPair, UdpPeerEndpoint, close_pty_pair, open_pty_pair
from .signing import VehicleSigning
from .streams import (
    NORMAL_RATES,
    ONBOARD_RATES,
    SILENT_STREAMS,
    STREAM_NAMES,
    StreamState,
    Telemetry,
)
from .truth import TruthWriter
from .vehicle import Vehicle

log = logging.getLogger("sitl_mock")

NAN = float("nan")
COMP_ID = 1
MAX_POS_M = 1e4
MAX_VEL_M_S = 100.0
MAX_ACC_M_S2 = 100.0
MAX_RATE_RAD_S = 50.0
_GLOBAL_FRAMES = (0, 3, 5, 6, 10, 11)
_SET_ATT_BASE_LEN = 39      # SET_ATTITUDE_TARGET payload before the thrust_body extension
#: PX4 Commander answers an accepted reboot and resets 400 ms later
#: (``px4_reboot_request(REBOOT_REQUEST, 400_ms)``, Commander.cpp)
REBOOT_DELAY_S = 0.4
#: STATUSTEXT, signing state and paced parameter lists are served this often (vehicle s)
SERVICE_PERIOD_S = 0.01
#: the run loop lets the event loop run (control port, TCP and pty links) this often (wall s)
YIELD_EVERY_S = 0.002
#: datagrams read from one UDP link before one physics step, at most (a flood beyond it
#: waits in the socket; its buffer, not the mock, drops the excess)
POLL_LIMIT = 2048
_SETPOINT_KINDS = frozenset(("SET_ATTITUDE_TARGET", "SET_POSITION_TARGET_LOCAL_NED",
                             "SET_POSITION_TARGET_GLOBAL_INT"))


@dataclass
class SimStats:
    rejected_setpoints: int = 0
    handler_errors: int = 0
    commands: int = 0
    slips: int = 0
    wall_s: float = 0.0
    loop_delay_n: int = 0            # setpoints with a time_boot_ms (see _loop_delay)
    loop_delay_sum: float = 0.0
    loop_delay_max: float = 0.0
    loop_delay_over_500ms: int = 0
    sim_s: float = 0.0
    dropped_powered_off: int = 0     # messages that arrived while the autopilot was off
    #: the largest vehicle time from a setpoint's arrival (or the time a link model or the
    #: lockstep delivers it at) to the first physics step that uses it
    input_age_max_s: float = 0.0
    setpoints_superseded: int = 0    # setpoints replaced by a newer one before any step

    @property
    def rtf(self) -> float:
        return self.sim_s / self.wall_s if self.wall_s > 0 else 0.0


def _finite(*xs: float) -> bool:
    return all(math.isfinite(x) for x in xs)


def _no_inf(*xs: float) -> bool:
    return not any(x in (math.inf, -math.inf) for x in xs)


class Simulator:
    """A mock PX4: construct, ``await start()``, ``await run()``, ``await close()``."""

    def __init__(self, cfg: SimConfig) -> None:
        self.cfg = cfg
        self.airframe = load_airframe(cfg.airframe)
        seeds = np.random.SeedSequence(cfg.seed).spawn(3)
        self.vehicle = Vehicle(cfg, self.airframe, np.random.default_rng(seeds[0]))
        self._link_rng = np.random.default_rng(seeds[1])
        self.sysid = cfg.system_id
        self.telemetry = Telemetry(self.vehicle, MavCodec(self.sysid, COMP_ID).mav)
        self.endpoints: list[MavEndpoint] = []
        self.stats = SimStats()
        self.truth = TruthWriter(cfg.truth_path, cfg.truth_rate_hz) if cfg.truth_path else None
        self.pty: PtyPair | None = None
        self._stop = asyncio.Event()
        # honest time (sitl_mock.clock): pacing, lockstep, answers held to their time
        self.pacer = Pacer(cfg.speed, time.monotonic(), 0.0)
        self.lockstep = Lockstep(cfg.lockstep) if cfg.lockstep is not None else None
        self._held: list[tuple[float, int, MavEndpoint, Any]] = []
        self._held_seq = 0
        self._rx_event = asyncio.Event()
        self._arrival_t = NAN       # vehicle time the bytes being handled arrived at
        self._ref_t = NAN           # ... the message being handled (or its held time)
        self._sp_ref_t = NAN        # ... the setpoint acted on since the last step
        self._step_walls: deque[float] = deque(maxlen=256)   # when the last steps ended
        self.vehicle.commander.on_statustext = self._on_statustext
        self.signing = VehicleSigning(cfg.signing_key, require=cfg.signing_require,
                                      timestamp_path=cfg.signing_timestamp)
        self.faults = FaultInjector(self)
        for text in cfg.faults:
            self.faults.add(parse_fault(text), 0.0)
        #: sending system id -> what its messages made the vehicle do -> count
        self.acted: dict[int, dict[str, int]] = {}
        self._src = -1                    # the system id of the message being handled
        # reboots (docs/reliability.md E3): pending power-off / boot times and a record per reboot
        self._power_off_at = math.inf
        self._boot_at = math.inf
        self._power_next = math.inf
        self._reboot_down_s = DEFAULT_BOOT_S
        self.reboots: list[dict[str, Any]] = []
        #: commands received since the current boot (any result): what a client asked
        self.boot_commands: deque[dict[str, Any]] = deque(maxlen=64)
        self._last_signing_text = -1e9
        self._control: asyncio.DatagramTransport | None = None
        self._control_proto: ControlProtocol | None = None
        self._handlers: dict[str, Callable[[MavEndpoint, Any], None]] = {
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
        self.missions = MissionProtocol(
            self.vehicle.missions, self.telemetry.m, self.sysid, COMP_ID,
            lambda sev, text: self.vehicle.commander.text(sev, text),
            lambda: self.vehicle.commander.nav_state.px4_name)
        for kind in MISSION_MESSAGES:
            self._handlers[kind] = self._on_mission

    # ------------------------------------------------------------------ set-up

    async def start(self) -> None:
        cfg = self.cfg
        for name, (local, remote) in cfg.ports.items():
            link: Link = UdpPeerEndpoint(local, (cfg.remote_host, remote), host=cfg.host)
            rates = ONBOARD_RATES if name == "offboard" else NORMAL_RATES
            await self._add(name, link, rates, datagram=True, forwarding=True)
        if cfg.tcp_port is not None:
            await self._add("tcp", TcpServerEndpoint(cfg.tcp_port, host=cfg.host),
                            ONBOARD_RATES, datagram=False, forwarding=False)
        if cfg.serial:
            self.pty = open_pty_pair()
            await self._add("serial", PtyMasterLink(self.pty.master_fd, "pty",
                                                    exclusive_fd=self.pty.keeper_fd),
                            ONBOARD_RATES, datagram=False, forwarding=False)
        if cfg.control_port is not None:
            try:
                self._control, self._control_proto = await open_control_port(
                    cfg.host, cfg.control_port, self.control_request)
            except OSError as exc:
                for ep in self.endpoints:
                    await ep.link.close()
                raise LinkError(f"control port {cfg.host}:{cfg.control_port}: "
                                f"{exc.strerror or exc}") from exc

    async def _add(self, name: str, link: Link, rates: dict[str, float], *, datagram: bool,
                   forwarding: bool) -> None:
        try:
            await link.open()
        except LinkError:
            for ep in self.endpoints:
                await ep.link.close()
            raise
        codec = MavCodec(self.sysid, COMP_ID, signing=self.signing.config_for(name))
        self.signing.attach(name, codec.signing)
        ep = MavEndpoint(name, link, codec, rates, self.cfg.links.get(name), self._link_rng,
                         datagram=datagram, forwarding=forwarding)
        self.endpoints.append(ep)
        link.on_received(self._rx_event.set)     # wakes a lockstep wait

    def ready_line(self) -> str:
        parts = [f"ibsmc-sim ready: sysid {self.sysid}"]
        for ep in self.endpoints:
            link = ep.link
            if isinstance(link, UdpPeerEndpoint):
                remote = link.default_remote
                r = f"{remote[0]}:{remote[1]}" if remote else "-"
                bound = link.local_address         # the port really bound (--x-port 0)
                port = bound[1] if bound else link.bind_port
                parts.append(f"{ep.name} udp {link.host}:{port} -> {r}")
            elif isinstance(link, TcpServerEndpoint):
                addr = link.local_address
                parts.append(f"tcp {addr[0]}:{addr[1]}" if addr else "tcp ?")
        if self.pty is not None:
            parts.append(f"serial {self.pty.slave_path}")
        if self._control is not None:
            addr = self._control.get_extra_info("sockname")
            parts.append(f"control udp {addr[0]}:{addr[1]}")
        parts.append(self.signing.describe())
        h = self.cfg.home
        speed = "max" if self.cfg.speed == 0 else f"{self.cfg.speed:g}x"
        parts.append(f"speed {speed}")
        if self.lockstep is not None:
            parts.append(f"lockstep delay {self.lockstep.cfg.delay_s * 1e3:g} ms")
        parts.append(f"home {h[0]:.7f},{h[1]:.7f},{h[2]:.1f}")
        return ", ".join(parts)

    async def close(self) -> None:
        self._stop.set()
        for ep in self.endpoints:
            with contextlib.suppress(Exception):
                ep.flush(self.vehicle.t)
                await ep.link.close()
        self.signing.close()
        if self._control is not None:
            self._control.close()
            self._control = None
        if self.pty is not None:
            close_pty_pair(self.pty)
            self.pty = None
        if self.truth is not None:
            self.truth.close()

    def stop(self) -> None:
        self._stop.set()

    # -------------------------------------------------------------------- loop

    async def run(self) -> None:
        """Advance the world until stopped or ``duration`` of vehicle time has passed.

        One physics step at a time: every link is read before each step (what the vehicle
        acts on at vehicle time t is what had arrived by then), what the step sends leaves
        at once, and the step runs no earlier than the pacing (``--speed``, a ceiling) and,
        in lockstep, the client's answer allow (:mod:`sitl_mock.clock`)."""
        v = self.vehicle
        cfg = self.cfg
        dt = v.dt
        mono = time.monotonic
        pacer = self.pacer = Pacer(cfg.speed, mono(), v.t)
        ls = self.lockstep
        start_wall, start_sim = mono(), v.t
        stats_wall, stats_sim = start_wall, v.t
        last_yield = start_wall
        service_every = max(1, int(round(SERVICE_PERIOD_S / dt)))
        k = 0
        duration = cfg.duration_s
        endpoints = self.endpoints
        truth = self.truth
        telemetry = self.telemetry
        faults = self.faults
        c = v.commander
        was_offboard, was_armed = False, False
        step_walls = self._step_walls
        while not self._stop.is_set():
            t = v.t
            self._inputs(t)
            if ls is not None and ls.engaged:
                offboard = c.nav_state == PX4Mode.OFFBOARD
                if was_offboard and not offboard:
                    self._release("left OFFBOARD", t, on_purpose=True)
                elif was_armed and not c.armed:
                    self._release("disarmed", t, on_purpose=True)
                elif ls.gate(t):
                    await self._lockstep_wait(t)
                    pacer.hold(mono(), t)       # vehicle time stood still meanwhile
                    continue
                elif ls.is_waiting:
                    ls.wait_ended(mono())
            was_offboard, was_armed = c.nav_state == PX4Mode.OFFBOARD, c.armed
            wait = pacer.wait_s(t + dt, mono())
            if wait >= SLEEP_MIN_S:
                self._flush(t)
                await asyncio.sleep(min(wait, 0.02))
                last_yield = mono()
                continue
            # ---- one physics step
            if t + 1e-9 >= faults.next_t:
                faults.poll(t)
            v.step()
            t = v.t
            step_walls.append(mono())
            if self._sp_ref_t == self._sp_ref_t:      # a setpoint acted on in this step
                age = t - dt - self._sp_ref_t
                if age > self.stats.input_age_max_s:
                    self.stats.input_age_max_s = age
                self._sp_ref_t = NAN
            if t + 1e-9 >= faults.next_t:
                faults.poll(t)
            if t + 1e-9 >= self._power_next:
                self._power_events(t)
            if v.powered:       # while the autopilot is off it sends nothing
                for ep in endpoints:
                    st = ep.streams
                    if t + 1e-9 >= st.next_any:
                        for name in st.due(t):
                            msg = telemetry.build(name, st)
                            if msg is not None:
                                arrives = ep.send(msg, t)
                                if ls is not None and name == "LOCAL_POSITION_NED" \
                                        and arrives is not None:
                                    ls.note_sample(ep.name, msg.time_boot_ms, arrives)
            if truth is not None and t + 1e-9 >= truth.next_t:
                truth.write(v)
            k += 1
            if k % service_every == 0:
                faults.watch(t)
                self._service(t, service_every)
            else:
                self._flush(t)
            if duration is not None and t >= duration - 1e-9:
                self._stop.set()
            now = mono()
            self.stats.wall_s = now - start_wall
            self.stats.sim_s = t - start_sim
            if now - stats_wall >= cfg.stats_interval_s:
                log.info("t=%.1f s, real-time factor %.1f (last %.0f s), %s", t,
                         (t - stats_sim) / (now - stats_wall), now - stats_wall,
                         self.summary())
                stats_wall, stats_sim = now, t
            if now - last_yield >= YIELD_EVERY_S:
                await asyncio.sleep(0)          # the control port, TCP and pty links
                last_yield = mono()
        self._flush(v.t)

    def _inputs(self, t: float) -> None:
        """Read every link now and act on what is due at vehicle time ``t``."""
        for ep in self.endpoints:
            link = ep.link
            if isinstance(link, UdpPeerEndpoint):
                link.poll(POLL_LIMIT)
            for data, arrival in link.take_all():
                self.on_data(ep, data, t, arrival)
            if ep.rx is not None:
                for ep_msg in ep.rx.due(t):
                    if ep.blocked(t):      # in flight when the link went down
                        ep.stats.fault_dropped_in += 1
                    else:
                        self._dispatch(ep, ep_msg, held_to=t)
        held = self._held
        while held and held[0][0] <= t + 1e-9:
            _, _, ep, msg = heapq.heappop(held)
            self._dispatch(ep, msg, held_to=t)

    def _flush(self, t: float) -> None:
        for ep in self.endpoints:
            ep.flush(t)

    async def _lockstep_wait(self, t: float) -> None:
        """Vehicle time stands at ``t`` until the lockstep client answers the sample it
        was sent, or the wall-clock grace runs out and the lockstep is released."""
        ls = self.lockstep
        assert ls is not None
        self._flush(t)
        self._texts_now(t)
        now = time.monotonic()
        ls.wait_began(now)
        if now - ls.last_answer_wall >= ls.cfg.grace_s:
            ls.wait_ended(now)
            self._release(f"no answer within {ls.cfg.grace_s:g} s", t)
            return
        left = ls.cfg.answer_wait_s - ls.waited(now)
        if left <= 0:
            ls.wait_ended(now)
            ls.pass_over()                   # flies on its last setpoint, still engaged
            return
        self._rx_event.clear()
        self._inputs(t)                      # anything that came while we were busy
        if not ls.gate(t):
            return
        with contextlib.suppress(asyncio.TimeoutError):
            await asyncio.wait_for(self._rx_event.wait(), min(left, 0.05))

    def _release(self, why: str, t: float, *, on_purpose: bool = False) -> None:
        ls = self.lockstep
        if ls is None or not ls.engaged:
            return
        now = time.monotonic()
        ls.release(why, now, on_purpose=on_purpose)
        self.pacer.hold(now, t)
        level = logging.WARNING if why.startswith("no answer") else logging.DEBUG
        log.log(level, "t=%.2f lockstep released (%s): free-running", t, why)

    def _service(self, t: float, steps: int) -> None:
        """End of a chunk: STATUSTEXT, paced parameter lists, then flush every link."""
        self._texts_now(t)
        self.signing.sync()
        powered = self.vehicle.powered
        for ep in self.endpoints:
            if powered:
                self.missions.service(ep.name, functools.partial(ep.send, t=t), t)
            if ep.param_queue:
                for _ in range(max(2, steps // 2)):
                    if not ep.param_queue:
                        break
                    self._send_param(ep, ep.param_queue.popleft(), t)
            ep.flush(t)

    def clock_summary(self) -> str:
        """The clock as it was held: achieved real-time factor against the ceiling, the
        times it gave way, the largest input age, superseded setpoints, the lockstep."""
        ceiling = "max" if self.cfg.speed == 0 else f"{self.cfg.speed:g}"
        p = self.pacer
        text = (f"real-time factor {self.stats.rtf:.2f} (ceiling {ceiling}), clock gave way "
                f"{p.slips} times ({p.yielded_s:.2f} s), input age max "
                f"{self.stats.input_age_max_s * 1e3:.1f} ms, setpoints superseded "
                f"{self.stats.setpoints_superseded}")
        ls = self.lockstep
        if ls is not None:
            st = ls.stats
            rel = ", ".join(f"{k} {n}" for k, n in sorted(st.released.items())) or "none"
            text += (f", lockstep {'engaged' if ls.engaged else 'free'} (engaged "
                     f"{st.engaged}, answered {st.answered}, waits {st.waits}, "
                     f"released: {rel})")
        return text

    def clock_status(self) -> dict[str, Any]:
        p = self.pacer
        out: dict[str, Any] = {
            "speed_ceiling": self.cfg.speed, "rtf": self.stats.rtf, "wall_s": self.stats.wall_s,
            "sim_s": self.stats.sim_s, "gave_way": p.slips, "yielded_s": p.yielded_s,
            "input_age_max_s": self.stats.input_age_max_s,
            "setpoints_superseded": self.stats.setpoints_superseded, "lockstep": None}
        ls = self.lockstep
        if ls is not None:
            out["lockstep"] = {"engaged": ls.engaged, "link": ls.link,
                               "delay_s": ls.cfg.delay_s, "grace_s": ls.cfg.grace_s,
                               **ls.stats.as_dict()}
        return out

    def summary(self) -> str:
        bad = sum(ep.stats.bad_frames for ep in self.endpoints)
        unk = sum(ep.stats.unknown_ids for ep in self.endpoints)
        err = sum(ep.stats.decode_errors for ep in self.endpoints)
        ign = sum(ep.stats.ignored for ep in self.endpoints)
        text = (f"frames bad {bad}, unknown id {unk}, decode errors {err}, ignored {ign}, "
                f"rejected setpoints {self.stats.rejected_setpoints}, handler errors "
                f"{self.stats.handler_errors}, {self.clock_summary()}")
        if self.signing.enabled or self.signing.setups_applied:
            rej = sum(ep.codec.stats.rejected for ep in self.endpoints)
            text += f", signing rejected {rej}"
        if self.faults.events:
            text += f", faults {sum(1 for e in self.faults.events if e.what == 'start')}"
        return text

    # ------------------------------------------------------------------ receive

    def on_data(self, ep: MavEndpoint, data: bytes, t_arrival: float | None = None,
                arrival_wall: float | None = None) -> None:
        """Bytes from a link, read at vehicle time ``t_arrival`` (default now);
        ``arrival_wall`` (monotonic s) is when they reached the socket, for input ages."""
        t = self.vehicle.t
        ta = t if t_arrival is None else t_arrival
        if (ta < ep.blocked_until and ep.blocked(ta)) or (t < ep.blocked_until
                                                          and ep.blocked(t)):
            ep.stats.fault_dropped_in += 1     # a link_drop fault: it never arrived
            return
        # the vehicle time the bytes arrived at: the steps run since they reached the
        # socket (the kernel's receive time) had them waiting; the links are read before
        # every step, so that is at most one, unless reading fell behind
        self._arrival_t = ta
        if arrival_wall is not None:
            late = 0
            for w in reversed(self._step_walls):
                if w <= arrival_wall:
                    break
                late += 1
            self._arrival_t = ta - late * self.vehicle.dt
        ls = self.lockstep
        for msg in ep.decode(data):
            due = None
            if ls is not None and msg.get_type() in _SETPOINT_KINDS \
                    and getattr(msg, "target_system", 0) in (self.sysid, 0) \
                    and getattr(msg, "target_component", 0) in (COMP_ID, 0):
                # a lockstep answer opens the gate on arrival; it acts at its vehicle
                # time (the sample's delivery + the modelled compute delay), then
                # through the link model's latency (or is lost on the way, answered)
                due = ls.answer(ep.name, int(getattr(msg, "time_boot_ms", 0)), t,
                                time.monotonic())
            if ep.rx is not None:
                ep.rx.submit(t if due is None else due, msg.get_msgbuf(), msg)
            elif due is not None and due > t + 1e-9:
                self._held_seq += 1
                heapq.heappush(self._held, (due, self._held_seq, ep, msg))
            else:
                self._dispatch(ep, msg)
        self._arrival_t = NAN
        ep.flush(t)

    def _dispatch(self, ep: MavEndpoint, msg: Any, held_to: float | None = None) -> None:
        if not self.vehicle.powered:
            self.stats.dropped_powered_off += 1    # nobody home: the autopilot is off
            return
        kind = msg.get_type()
        handler = self._handlers.get(kind)
        self._src = msg.get_srcSystem()
        t = self.vehicle.t
        if held_to is not None:
            self._ref_t = held_to
        else:
            arr = self._arrival_t
            self._ref_t = arr if arr == arr else t
        try:
            if handler is not None:
                handler(ep, msg)
            else:
                self._maybe_forward(ep, msg)
        except Exception:  # never crash on a message: count it and go on
            self.stats.handler_errors += 1
            log.debug("error handling %s", kind, exc_info=True)

    def _maybe_forward(self, ep: MavEndpoint, msg: Any) -> None:
        """PX4 ``-f`` (mavlink_main.cpp ``Mavlink::forward_message``): pass on every
        message except one addressed to the autopilot alone (target system and component
        both ours), whoever sent it: the onboard controller shares the vehicle's system
        id, and its status must reach the ground station."""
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
                self._acted("forwarded")

    def _for_us(self, ep: MavEndpoint, msg: Any, *, allow_broadcast: bool) -> bool:
        ts = getattr(msg, "target_system", 0)
        tc = getattr(msg, "target_component", 0)
        ok = (ts == self.sysid or (allow_broadcast and ts == 0)) and tc in (COMP_ID, 0)
        if not ok:
            ep.stats.ignored += 1
        return ok

    # ----------------------------------------------------------------- handlers

    def _on_heartbeat(self, ep: MavEndpoint, msg: Any) -> None:
        """PX4's MavlinkReceiver::handle_message_heartbeat: a heartbeat counts only from
        the vehicle's own system id or with type GCS, and is filed by its type: GCS ->
        the ground-station link (NAV_DLL_ACT), ONBOARD_CONTROLLER -> the onboard computer
        (COM_OBC_LOSS_T); Commander::dataLinkCheck watches both."""
        if msg.type == MAV_TYPE_GCS or msg.get_srcSystem() == self.sysid:
            now = time.monotonic()
            ep.gcs_heartbeat_wall = now
            log.debug("heartbeat type %d on %s from %d/%d", msg.type, ep.name,
                      msg.get_srcSystem(), msg.get_srcComponent())
            if msg.type == MAV_TYPE_GCS:
                self.vehicle.commander.gcs_heartbeat(now)
            elif msg.type == MAV_TYPE_ONBOARD_CONTROLLER:
                self.vehicle.commander.onboard_heartbeat(now)
        self._maybe_forward(ep, msg)

    def _ack(self, ep: MavEndpoint, msg: Any, command: int, result: int) -> None:
        ack = self.telemetry.m.command_ack_encode(command, int(result), 0, 0,
                                                  msg.get_srcSystem(), msg.get_srcComponent())
        ep.send(ack, self.vehicle.t)

    def _on_command_long(self, ep: MavEndpoint, msg: Any) -> None:
        params = [msg.param1, msg.param2, msg.param3, msg.param4, msg.param5, msg.param6,
                  msg.param7]
        self._command(ep, msg, msg.command, params, frame=None)

    def _on_command_int(self, ep: MavEndpoint, msg: Any) -> None:
        if msg.frame in _GLOBAL_FRAMES:
            x, y = msg.x * 1e-7, msg.y * 1e-7
        else:
            x, y = float(msg.x), float(msg.y)
        params = [msg.param1, msg.param2, msg.param3, msg.param4, x, y, msg.z]
        self._command(ep, msg, msg.command, params, frame=msg.frame)

    def _command(self, ep: MavEndpoint, msg: Any, cmd: int, p: list[float],
                 frame: int | None) -> None:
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
        elif self._power_off_at < math.inf:
            # an accepted reboot is pending: PX4's Commander spins in its reboot loop and
            # answers nothing more (the mavlink module, above, still does)
            self._note_command(msg, cmd, p, None)
            return
        elif cmd == MavCmd.PREFLIGHT_REBOOT_SHUTDOWN:
            result = self._reboot_command(p, t)
        else:
            if cmd == MavCmd.DO_REPOSITION and frame in (3, 6):
                home = v.commander.home        # relative altitude -> AMSL
                p[6] = p[6] + home.alt if home is not None and math.isfinite(p[6]) else p[6]
            result = v.commander.command(cmd, p, t, msg.get_srcComponent()).result
        if result in (MavResult.ACCEPTED, MavResult.IN_PROGRESS):
            self._acted("command")
        self._note_command(msg, cmd, p, int(result))
        self._texts_now(t)
        self._ack(ep, msg, cmd, result)

    def _note_command(self, msg: Any, cmd: int, p: list[float], result: int | None) -> None:
        self.boot_commands.append({"t": self.vehicle.t, "src": msg.get_srcSystem(),
                                   "command": int(cmd), "params": [finite(x) for x in p[:3]],
                                   "result": result})

    def _reboot_command(self, p: list[float], t: float) -> int:
        """MAV_CMD_PREFLIGHT_REBOOT_SHUTDOWN as PX4's Commander handles it (Commander.cpp,
        ``handle_command``; v1.14-v1.16 ``!isArmed()``, older ``shutdown_if_allowed()``,
        which also refuses while armed): param1 0 (nothing for the autopilot) ACCEPTED;
        1 (reboot) ACCEPTED only while disarmed, the reset following 400 ms after the
        ACK; everything else DENIED: while armed, 2 (shutdown: SITL has no power
        control), 3 (bootloader: the mock has none), non-numbers. Param 2 (the companion
        computer) is other modules' business and ignored, as in Commander."""
        if not math.isfinite(p[0]):
            return MavResult.DENIED
        action = int(p[0])             # C's float -> int conversion truncates
        if action == 0:
            return MavResult.ACCEPTED
        if action == 1 and not self.vehicle.commander.armed:
            self.reboot(t, "command", down_s=DEFAULT_BOOT_S, delay_s=REBOOT_DELAY_S)
            return MavResult.ACCEPTED
        return MavResult.DENIED

    # ------------------------------------------------------------------- reboot

    def reboot(self, t: float, cause: str, *, down_s: float = DEFAULT_BOOT_S,
               delay_s: float = 0.0) -> bool:
        """Reset the autopilot at ``t + delay_s`` and boot it ``down_s`` later (simulation
        time); False if one is already under way. The vehicle (the world) is untouched."""
        if self._power_off_at < math.inf or not self.vehicle.powered:
            return False
        self._power_off_at = t + delay_s
        self._reboot_down_s = down_s
        self.reboots.append({"cause": cause, "t_request": t, "t_down": None, "t_boot": None,
                             "armed": bool(self.vehicle.commander.armed),
                             "acted_at_boot": None})
        self._power_next = self._power_off_at
        if delay_s <= 0:
            self._power_events(t)
        return True

    def _power_events(self, t: float) -> None:
        if t + 1e-9 >= self._power_off_at:
            self._power_off(t)
        if t + 1e-9 >= self._boot_at:
            self._boot(t)
        self._power_next = min(self._power_off_at, self._boot_at)

    def _power_off(self, t: float) -> None:
        v = self.vehicle
        log.warning("t=%.2f autopilot reset (%s, %s)", t, self.reboots[-1]["cause"],
                    "armed" if v.commander.armed else "disarmed")
        v.power_off()
        if self.lockstep is not None:
            self.lockstep.reset()
        self._held.clear()
        self.reboots[-1]["t_down"] = t
        self._power_off_at = math.inf
        self._boot_at = t + self._reboot_down_s
        for ep in self.endpoints:
            ep.param_queue.clear()
            ep.texts.clear()

    def _boot(self, t: float) -> None:
        """The autopilot is back: a new boot on the same sockets."""
        v = self.vehicle
        v.boot()
        self.telemetry.reboot()
        self.missions.reboot()
        self._boot_at = math.inf
        for ep in self.endpoints:
            ep.codec.mav.seq = 0                     # MAVLink sequence numbers restart
            st = ep.streams
            ep.streams = StreamState(st.defaults, t0=t, datarate=st.datarate)
            ep.param_queue.clear()
            ep.texts.clear()
            ep.gcs_heartbeat_wall = -1e9             # no GCS heard yet in this boot
        # the signing key and timestamp are stored; the table of incoming streams is RAM
        self.signing.streams.clear()
        self.boot_commands.clear()
        rec = self.reboots[-1]
        rec["t_boot"] = t
        rec["acted_at_boot"] = {str(k): dict(x) for k, x in self.acted.items()}
        log.warning("t=%.2f autopilot booted (boot %d)", t, v.boots)

    def _set_message_interval(self, ep: MavEndpoint, p: list[float]) -> int:
        if not _finite(p[0], p[1]):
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

    def _on_set_mode(self, ep: MavEndpoint, msg: Any) -> None:
        if msg.target_system != self.sysid:
            ep.stats.ignored += 1
            return
        main = (msg.custom_mode >> 16) & 0xFF
        sub = (msg.custom_mode >> 24) & 0xFF
        v = self.vehicle
        params = [float(msg.base_mode), float(main), float(sub), NAN, NAN, NAN, NAN]
        if self._power_off_at < math.inf:
            self._note_command(msg, MavCmd.DO_SET_MODE, params, None)
            return                       # Commander in its reboot loop (see _command)
        res = v.commander.command(MavCmd.DO_SET_MODE, params, v.t, msg.get_srcComponent())
        self._note_command(msg, MavCmd.DO_SET_MODE, params, int(res.result))
        if res.result == MavResult.ACCEPTED:
            self._acted("command")
        self._ack(ep, msg, MavCmd.DO_SET_MODE, res.result)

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

    def _on_set_attitude_target(self, ep: MavEndpoint, msg: Any) -> None:
        if not self._setpoints_allowed(ep, msg):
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
            n = math.sqrt(sum(c * c for c in q)) if _finite(*q) else NAN
            if not 0.5 <= n <= 2.0:
                return self._reject(f"quaternion {q} (norm {n})")
            qn = (q[0] / n, q[1] / n, q[2] / n, q[3] / n)
            yawspeed = NAN if mask & 4 else rates[2]
            if not (_no_inf(yawspeed) and (yawspeed != yawspeed
                                           or abs(yawspeed) <= MAX_RATE_RAD_S)):
                return self._reject(f"yaw rate {yawspeed}")
            if thrust_body_set:
                tb = self._thrust_body(msg)
                if not (_finite(*tb) and all(abs(c) <= 1.0 for c in tb)):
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
            self._acted("setpoint")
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
        self._acted("setpoint")

    @staticmethod
    def _thrust_body(msg: Any) -> tuple[float, float, float]:
        tb = getattr(msg, "thrust_body", None)
        if tb is not None:
            return (float(tb[0]), float(tb[1]), float(tb[2]))
        # this pymavlink's dialect predates the extension: read it from the raw payload
        buf = bytes(msg.get_msgbuf())
        if not buf or buf[0] != 0xFD:
            return (0.0, 0.0, 0.0)
        payload = buf[10:10 + buf[1]].ljust(_SET_ATT_BASE_LEN + 12, b"\0")
        x, y, z = struct.unpack_from("<3f", payload, _SET_ATT_BASE_LEN)
        return (x, y, z)

    def _trajectory_from_masks(self, mask: int, p: tuple[float, float, float],
                               vel: tuple[float, float, float],
                               acc: tuple[float, float, float]
                               ) -> tuple[tuple[float, ...], tuple[float, ...], tuple[float, ...]]:
        pp = tuple(NAN if mask & (1 << k) else p[k] for k in range(3))
        vv = tuple(NAN if mask & (8 << k) else vel[k] for k in range(3))
        aa = tuple(NAN if mask & (64 << k) else acc[k] for k in range(3))
        return pp, vv, aa

    def _check_trajectory(self, p: tuple[float, ...], vel: tuple[float, ...],
                          acc: tuple[float, ...], yaw: float, yaw_rate: float) -> str | None:
        if not _no_inf(*p, *vel, *acc, yaw, yaw_rate):
            return "infinite value"
        if any(abs(x) > MAX_POS_M for x in p if x == x):
            return f"position {p} beyond {MAX_POS_M:g} m"
        if any(abs(x) > MAX_VEL_M_S for x in vel if x == x):
            return f"velocity {vel}"
        if any(abs(x) > MAX_ACC_M_S2 for x in acc if x == x):
            return f"acceleration {acc}"
        if yaw == yaw and abs(yaw) > 4 * math.pi:
            return f"yaw {yaw}"
        if yaw_rate == yaw_rate and abs(yaw_rate) > MAX_RATE_RAD_S:
            return f"yaw rate {yaw_rate}"
        if all(x != x for x in (*p, *vel, *acc)):
            return "no position, velocity or acceleration set"
        if not setpoint_valid(p, vel, acc):
            return "an axis without setpoint, or x and y not in pairs"
        return None

    def _publish_trajectory(self, p: tuple[float, ...], vel: tuple[float, ...],
                            acc: tuple[float, ...], yaw: float, yaw_rate: float) -> None:
        why = self._check_trajectory(p, vel, acc, yaw, yaw_rate)
        if why is not None:
            return self._reject(why)
        self.vehicle.offboard_trajectory(self.vehicle.t, (p[0], p[1], p[2]),
                                         (vel[0], vel[1], vel[2]), (acc[0], acc[1], acc[2]),
                                         yaw, yaw_rate)
        self._acted("setpoint")

    def _on_set_position_target_local_ned(self, ep: MavEndpoint, msg: Any) -> None:
        if not self._setpoints_allowed(ep, msg):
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
            p, vel, acc = self._trajectory_from_masks(mask, raw_p, raw_v, raw_a)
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
        self._publish_trajectory(p, vel, acc, yaw, yaw_rate)

    def _on_set_position_target_global_int(self, ep: MavEndpoint, msg: Any) -> None:
        if not self._setpoints_allowed(ep, msg):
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
        _, vel, acc = self._trajectory_from_masks(mask | 7, (0.0, 0.0, 0.0),
                                                  (msg.vx, msg.vy, msg.vz),
                                                  (msg.afx, msg.afy, msg.afz))
        yaw = NAN if mask & 1024 else msg.yaw
        yaw_rate = NAN if mask & 2048 else msg.yaw_rate
        self._publish_trajectory(p, vel, acc, yaw, yaw_rate)

    # ----------------------------------------------------------------- params

    def _param_msg(self, index: int) -> Any:
        store = self.vehicle.params
        prm = store.by_index(index)
        assert prm is not None
        value = float_to_param_value(prm.value, prm.ptype)
        return self.telemetry.m.param_value_encode(prm.name.encode("ascii"), value, prm.ptype,
                                                   len(store), index)

    def _send_param(self, ep: MavEndpoint, index: int, t: float) -> None:
        ep.send(self._param_msg(index), t)

    def _on_param_request_list(self, ep: MavEndpoint, msg: Any) -> None:
        if not self._for_us(ep, msg, allow_broadcast=True):
            return
        ep.param_queue.clear()
        ep.param_queue.extend(range(len(self.vehicle.params)))

    def _on_param_request_read(self, ep: MavEndpoint, msg: Any) -> None:
        if not self._for_us(ep, msg, allow_broadcast=True):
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
        self._send_param(ep, index, self.vehicle.t)

    def _on_param_set(self, ep: MavEndpoint, msg: Any) -> None:
        if not self._for_us(ep, msg, allow_broadcast=False):
            return
        store = self.vehicle.params
        name = param_id_str(msg.param_id)
        if name not in store:
            log.info("PARAM_SET for unknown parameter %r ignored", name)
            return
        value = param_value_to_float(msg.param_value, msg.param_type)
        if store.param(name).ptype == INT32 and msg.param_type != INT32 \
                and not float(value).is_integer():
            log.info("PARAM_SET %s: %r is not an integer", name, value)
        before = store.get(name)
        if store.set(name, value) and store.get(name) != before:
            self._acted("param_set")
        index = store.index_of(name)
        t = self.vehicle.t
        for other in self.endpoints:           # PX4 announces a change on every link
            other.send(self._param_msg(index), t)

    # ------------------------------------------------------------------ misc

    def _on_timesync(self, ep: MavEndpoint, msg: Any) -> None:
        if msg.tc1 == 0:
            ep.send(self.telemetry.m.timesync_encode(int(self.vehicle.time_boot * 1e9), msg.ts1),
                    self.vehicle.t)

    def _on_manual_control(self, ep: MavEndpoint, msg: Any) -> None:
        if msg.target != self.sysid:
            ep.stats.ignored += 1
            return
        vals = (msg.x / 1000.0, msg.y / 1000.0, msg.z / 1000.0, msg.r / 1000.0)
        if not all(math.isfinite(x) and -1.0 <= x <= 1.0 for x in vals):
            return self._reject(f"manual control {vals}")
        self.vehicle.manual_control(self.vehicle.t, *vals)
        self._acted("manual_control")

    def _on_mission(self, ep: MavEndpoint, msg: Any) -> None:
        """The mission protocol (:class:`sitl_mock.mission.MissionProtocol`), per link."""
        t = self.vehicle.t
        gen = self.vehicle.missions.generation
        self.missions.handle(ep.name, msg.get_type(), msg, lambda m: ep.send(m, t), t)
        if self.vehicle.missions.generation != gen:
            self._acted("mission")
        self._texts_now(t)

    # ----------------------------------------------------------------- signing

    def _on_setup_signing(self, ep: MavEndpoint, msg: Any) -> None:
        """SETUP_SIGNING (PX4 v1.18 rules, :mod:`sitl_mock.signing`); never forwarded."""
        res = self.signing.setup(
            key=bytes(bytearray(msg.secret_key)), initial_timestamp=int(msg.initial_timestamp),
            signed=bool(getattr(msg, "_signed", False)), armed=self.vehicle.commander.armed,
            target_system=int(msg.target_system), target_component=int(msg.target_component),
            own_system=self.sysid)
        if res.applied:
            self._acted("setup_signing")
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

    def _acted(self, kind: str) -> None:
        by = self.acted.setdefault(self._src, {})
        by[kind] = by.get(kind, 0) + 1
        if kind == "setpoint":
            if self._sp_ref_t == self._sp_ref_t:
                self.stats.setpoints_superseded += 1   # replaced before a step used it
            self._sp_ref_t = self._ref_t

    # ----------------------------------------------------------- control port

    def control_request(self, req: dict[str, Any]) -> dict[str, Any]:
        """One control-channel request (:mod:`sitl_mock.controlport`)."""
        t = self.vehicle.t
        if "fault" in req:
            text = req["fault"]
            if not isinstance(text, str):
                return {"ok": False, "error": "fault must be a string"}
            try:
                spec = parse_fault(text)
            except IbsmcError as exc:
                return {"ok": False, "error": str(exc)}
            self.faults.add(spec, t)
            self.faults.poll(t)
            self._service(self.vehicle.t, 0)    # a fault due now acts before the reply
            return {"ok": True, "t": t, "fault": spec.as_dict()}
        cmd = req.get("cmd")
        if cmd == "ping":
            return {"ok": True, "t": t}
        if cmd == "status":
            return self.status()
        return {"ok": False, "error": f"unknown request {sorted(req)!r} "
                                      "(fault, cmd: status | ping)"}

    def status(self) -> dict[str, Any]:
        """The vehicle as a test wants to see it (JSON-safe: NaN goes out as null)."""
        v = self.vehicle
        c = v.commander
        est = v.sensors.out
        st = v.world.state
        fix = v.sensors.fix
        links = {}
        for ep in self.endpoints:
            links[ep.name] = {**vars(ep.stats), "codec": ep.codec.stats.as_dict(),
                              "signing": ep.codec.signing is not None,
                              "link_stats": {k: int(x) for k, x in vars(ep.link.stats).items()},
                              "blocked_until": ep.blocked_until}
        return {
            "ok": True, "t": v.t, "time_boot_s": v.time_boot, "powered": v.powered,
            "boots": v.boots, "boot_t": v.boot_t, "reboots": [dict(r) for r in self.reboots],
            "commands_since_boot": list(self.boot_commands),
            "mode": c.nav_state.px4_name, "user_mode": c.user_mode.px4_name,
            "armed": c.armed, "failsafe": c.failsafe_active, "landed": v.landed,
            "data_link": {"gcs_connection_lost": c.gcs_connection_lost,
                          "gcs_lost_count": c.gcs_lost_count, "obc_lost": c.obc_lost,
                          "obc_heard": c.obc_last_heartbeat > -1e9},
            "origin": None if v.sensors.origin is None else list(v.sensors.origin),
            "home": None if c.home is None else {
                "lat": c.home.lat, "lon": c.home.lon, "alt": c.home.alt,
                "x": c.home.x, "y": c.home.y, "z": c.home.z},
            "truth": {"p": [float(x) for x in st.p], "v": [float(x) for x in st.v]},
            "estimate": {"p": list(est.p), "v": list(est.v), "reset_counter": est.reset_counter,
                         "xy_valid": est.xy_valid},
            "gps": {"fix_type": fix.fix_type if fix is not None else None,
                    "rejected_fixes": v.sensors.rejected_fixes, "resets": v.sensors.gps_resets,
                    "last_reset_t": finite(v.sensors.last_reset_t),
                    "invalid_since": finite(v.sensors.invalid_since)},
            "offboard_setpoint_t": finite(c.offboard.t),
            "com_of_loss_t": v.params.get("COM_OF_LOSS_T"),
            "battery_pct": 100.0 * v.battery.remaining, "motor_eff": list(v.world.motor_eff),
            "nav_events": [{"t": e[0], "mode": e[1], "failsafe": e[2],
                            "last_setpoint_t": finite(e[3])} for e in v.nav_events],
            "faults": [e.as_dict() for e in self.faults.events],
            "pending_faults": len(self.faults.pending),
            "acted": {str(k): dict(x) for k, x in self.acted.items()},
            "stats": {"rejected_setpoints": self.stats.rejected_setpoints,
                      "handler_errors": self.stats.handler_errors,
                      "commands": self.stats.commands, "slips": self.stats.slips,
                      "loop_delay_mean_s": self.stats.loop_delay_sum
                      / max(1, self.stats.loop_delay_n),
                      "loop_delay_max_s": self.stats.loop_delay_max,
                      "loop_delay_over_500ms": self.stats.loop_delay_over_500ms,
                      "dropped_powered_off": self.stats.dropped_powered_off},
            "links": links,
            "clock": self.clock_status(),
            "signing": {"enabled": self.signing.enabled, "fingerprint": self.signing.fingerprint,
                        "require": self.signing.require, "setups_applied":
                        self.signing.setups_applied, "setups_refused":
                        self.signing.setups_refused, "timestamp": self.signing.timestamp},
        }

    # -------------------------------------------------------------- statustext

    def _on_statustext(self, severity: int, text: str) -> None:
        now = time.monotonic()
        for ep in self.endpoints:
            ep.texts.append((now, severity, text))

    def _texts_now(self, t: float) -> None:
        """Send pending STATUSTEXT on links with a GCS or onboard computer (PX4's rule)."""
        now = time.monotonic()
        for ep in self.endpoints:
            if ep.texts and ep.gcs_connected():
                while ep.texts:
                    t0, sev, text = ep.texts.popleft()
                    if now - t0 <= STATUSTEXT_MAX_AGE_S:
                        for m in self.telemetry.statustext(sev, text):
                            ep.send(m, t)
