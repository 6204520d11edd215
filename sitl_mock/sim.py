"""The mock autopilot's run loop: its parts wired together, the links, the clock.

One asyncio loop does everything. The world advances one physics step at a time so that
vehicle time runs ``speed`` times faster than the wall clock at most (``speed`` 0: as fast
as the CPU allows); every link is read before each step, so a message is acted on at the
vehicle time it had arrived by (in an engaged lockstep at each tick's wait, where the
client's messages are held to its answer anyway). Streams are scheduled per physics step
in vehicle time and leave at the end of the step, batched per link. If the host cannot
keep up, the clock gives way rather than run in a burst; in lockstep vehicle time waits
for the client's answer (:mod:`sitl_mock.clock`).

The rooms around the loop: :mod:`sitl_mock.handlers` (incoming MAVLink, each handler told
which link and system a message came from), :mod:`sitl_mock.power` (reboots,
docs/reliability.md E3), :mod:`sitl_mock.status` (the counters and the status report),
:mod:`sitl_mock.endpoints` and :mod:`sitl_mock.serverlinks` (the links).
Malformed, truncated, bad-CRC and unknown-id frames are dropped and counted.

Signing (:mod:`sitl_mock.signing`): with a key every link signs and (by default) requires
signatures; SETUP_SIGNING provisions, changes or removes the key as PX4 v1.18 does.
Faults (:mod:`sitl_mock.faults`) come from ``--fault`` and from the JSON control channel
(:mod:`sitl_mock.controlport`), which also reports the vehicle's state to tests.

Size: over 600 lines because the run loop and its lockstep side (hello, tick, wait,
release, goodbye: ``_lockstep_*``, ``_tick``, ``_release``, ``_goodbye``) act on the loop's
state step by step (the pacer, the endpoints, the messages held to a tick); the lockstep's
bookkeeping itself is :mod:`sitl_mock.clock`.
"""

from __future__ import annotations

import asyncio
import contextlib
import functools
import heapq
import logging
import math
import time
from collections import deque
from typing import Any

from ibsmc_offboard.errors import IbsmcError, LinkError
from ibsmc_offboard.mavlink.codec import MavCodec
from ibsmc_offboard.mavlink.transport import Link, TcpServerEndpoint

from . import status as report
from .airframe import load_airframe
from .clock import (
    HELLO_ANSWER_S,
    HELLO_PERIOD_S,
    HELLO_TS1,
    SLEEP_MIN_S,
    Lockstep,
    Pacer,
)
from .config import SimConfig
from .controlport import ControlProtocol, open_control_port
from .endpoints import STATUSTEXT_MAX_AGE_S, MavEndpoint
from .faults import DEFAULT_BOOT_S, FaultInjector, parse_fault
from .handlers import COMP_ID, Inbound, MessageHandlers
from .mission import MissionProtocol
from .power import PowerCycle
from .serverlinks import PtyMasterLink, PtyPair, UdpPeerEndpoint, close_pty_pair, open_pty_pair
from .signing import VehicleSigning
from .status import SimStats
from .streams import NORMAL_RATES, ONBOARD_RATES, Telemetry
from .truth import TruthWriter
from .vehicle import Vehicle
from .world import NoiseStreams

log = logging.getLogger("sitl_mock")

NAN = float("nan")
#: MAVLink MAV_STATE_POWEROFF: "will shut down now" (a lockstep client's goodbye)
MAV_STATE_POWEROFF = 7
#: a lockstep run's Unix time at boot: 2021-11-01 00:00:00 UTC (the paper's publication
#: month), so that nothing it sends depends on when it ran
LOCKSTEP_UNIX_EPOCH_US = 1_635_724_800_000_000
#: how often (vehicle s) the digest of the random streams is noted
STREAM_CHECKPOINT_S = 10.0
#: STATUSTEXT, signing state and paced parameter lists are served this often (vehicle s)
SERVICE_PERIOD_S = 0.01
#: the run loop lets the event loop run (control port, TCP and pty links) this often (wall s)
YIELD_EVERY_S = 0.002
#: datagrams read from one UDP link before one physics step, at most (a flood beyond it
#: waits in the socket; its buffer, not the mock, drops the excess)
POLL_LIMIT = 2048


class Simulator:
    """A mock PX4: construct, ``await start()``, ``await run()``, ``await close()``."""

    def __init__(self, cfg: SimConfig) -> None:
        self.cfg = cfg
        self.airframe = load_airframe(cfg.airframe)
        # every random stream seeded on its own from the run's seed (sitl_mock.world)
        self.streams = NoiseStreams(cfg.seed)
        self.vehicle = Vehicle(cfg, self.airframe, self.streams)
        self.sysid = cfg.system_id
        self.telemetry = Telemetry(self.vehicle, MavCodec(self.sysid, COMP_ID).mav)
        if cfg.lockstep is not None:
            # SYSTEM_TIME's Unix time from a fixed boot epoch: nothing a lockstep run
            # sends depends on when it ran
            self.telemetry.unix_at_boot_us = LOCKSTEP_UNIX_EPOCH_US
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
        self._hello_since = math.nan     # wall time the lockstep's hello began
        self.orphaned = False            # ended: no client left (LockstepConfig.orphan_s)
        #: (vehicle time, digest of every random stream drawn so far) every
        #: STREAM_CHECKPOINT_S: two runs that met the same noise agree on them
        self.stream_checkpoints: list[tuple[float, str]] = []
        self._truth_until_disarm = False    # a goodbye in the air: the truth runs on
        self._next_checkpoint_t = STREAM_CHECKPOINT_S
        self._rx_seen = False              # a datagram came since the last _rx_clear
        self._rx_wake: asyncio.Future[None] | None = None
        self._arrival_t = NAN       # vehicle time the bytes being handled arrived at
        self._step_walls: deque[float] = deque(maxlen=256)   # when the last steps ended
        self.vehicle.commander.on_statustext = self._on_statustext
        #: the clock of the link rules (heartbeat loss, COM_DL_LOSS_T, COM_OBC_LOSS_T,
        #: STATUSTEXT age): in lockstep the vehicle's, as PX4's hrt is the simulator's
        #: time in lockstep SITL (its clients beat in vehicle time); free-running the
        #: wall clock, which real ground stations beat in
        self.link_clock = self._vehicle_clock if cfg.lockstep is not None else time.monotonic
        self.vehicle.commander.link_clock = self.link_clock
        self.signing = VehicleSigning(cfg.signing_key, require=cfg.signing_require,
                                      timestamp_path=cfg.signing_timestamp)
        self.faults = FaultInjector(self)
        for text in cfg.faults:
            self.faults.add(parse_fault(text), 0.0)
        #: sending system id -> what its messages made the vehicle do -> count
        self.acted: dict[int, dict[str, int]] = {}
        #: commands received since the current boot (any result): what a client asked
        self.boot_commands: deque[dict[str, Any]] = deque(maxlen=64)
        self._control: asyncio.DatagramTransport | None = None
        self._control_proto: ControlProtocol | None = None
        self.missions = MissionProtocol(
            self.vehicle.missions, self.telemetry.m, self.sysid, COMP_ID,
            lambda sev, text: self.vehicle.commander.text(sev, text),
            lambda: self.vehicle.commander.nav_state.px4_name)
        self.power = PowerCycle(self.vehicle, self.telemetry, self.missions, self.signing,
                                self.endpoints, acted=self.acted,
                                boot_commands=self.boot_commands,
                                on_power_off=self._powered_off)
        self.handlers = MessageHandlers(
            self.sysid, self.vehicle, self.telemetry, self.missions, self.signing,
            self.endpoints, self.power, stats=self.stats, acted=self.acted,
            boot_commands=self.boot_commands, texts_now=self.texts_now)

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
        if self.lockstep is not None:
            # offered on the offboard link (an offboard client's); without one, the
            # TCP or serial link
            names = [ep.name for ep in self.endpoints]
            others = [n for n in names if n not in ("offboard", "gcs")]
            self.lockstep.offered = "offboard" if "offboard" in names else \
                (others[0] if others else names[0] if names else "offboard")
            # the lockstep link's rules on vehicle time (its client beats in it); every
            # other link's on the wall clock, which real ground stations beat in
            for ep in self.endpoints:
                ep.link_clock = self._vehicle_clock if ep.name == self.lockstep.offered \
                    else time.monotonic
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
        ep = MavEndpoint(name, link, codec, rates, self.cfg.links.get(name),
                         self.streams.link_rng(name),
                         datagram=datagram, forwarding=forwarding)
        self.endpoints.append(ep)
        link.on_received(self._on_rx)     # wakes a lockstep wait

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
                ep.flush(self.vehicle.t, force=True)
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
        acts on at vehicle time t is what had arrived by then; in an engaged lockstep at
        each tick's wait), what the step sends leaves at once, and the step runs no
        earlier than the pacing (``--speed``, a ceiling) and, in lockstep, the client's
        answer allow (:mod:`sitl_mock.clock`)."""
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
        handlers = self.handlers
        power = self.power
        step_walls = self._step_walls
        while not self._stop.is_set():
            t = v.t
            # the sockets read before every step; in an engaged lockstep at each tick's
            # wait only (_lockstep_wait; between, what the event loop has read is taken):
            # the lockstep link's messages are held to the answers anyway, the other
            # links are on the wall clock
            self._inputs(t, read=ls is None or not ls.engaged)
            if ls is not None and not ls.free:
                if ls.waiting:
                    await self._lockstep_hello(t)
                    pacer.hold(mono(), t)
                    continue
                if ls.gate(t):
                    if ls.goodbye:
                        self._goodbye(t)
                        continue
                    await self._lockstep_wait(t)
                    pacer.hold(mono(), t)       # vehicle time stood still meanwhile
                    continue
                if ls.is_waiting:
                    ls.wait_ended(mono())
            wait = pacer.wait_s(t + dt, mono())
            if wait >= SLEEP_MIN_S:
                self._flush(t, force=True)
                await asyncio.sleep(min(wait, 0.02))
                last_yield = mono()
                continue
            # ---- one physics step
            if t + 1e-9 >= faults.next_t:
                faults.poll(t)
            v.step()
            t = v.t
            step_walls.append(mono())
            if handlers.sp_ref_t == handlers.sp_ref_t:    # a setpoint acted on in this step
                age = t - dt - handlers.sp_ref_t
                if age > self.stats.input_age_max_s:
                    self.stats.input_age_max_s = age
                handlers.sp_ref_t = NAN
            if t + 1e-9 >= faults.next_t:
                faults.poll(t)
            if t + 1e-9 >= power.next_t:
                power.events(t)
            if v.powered:       # while the autopilot is off it sends nothing
                tick_link = ls.link if ls is not None and ls.engaged else None
                for ep in endpoints:
                    st = ep.streams
                    ticked = False
                    if t + 1e-9 >= st.next_any:
                        for name in st.due(t):
                            if ep.name == tick_link and name == "TIMESYNC":
                                continue        # the ticks are this link's TIMESYNC
                            msg = telemetry.build(name, st)
                            if msg is not None:
                                ep.send(msg, t)
                                if name == "LOCAL_POSITION_NED" and ep.name == tick_link:
                                    self._tick(ep, t)
                                    ticked = True
                    if ep.name == tick_link and not ticked and ls is not None \
                            and ls.tick_due(t):
                        self._tick(ep, t)
            if truth is not None and t + 1e-9 >= truth.next_t:
                truth.write(v)
            # the streams' digests while the flight is deterministic (in lockstep, until
            # its release: after it, where they go depends on when the mock is stopped)
            if t + 1e-9 >= self._next_checkpoint_t and (ls is None or not ls.free):
                self.stream_checkpoints.append((round(t, 3), self.streams.digests()["all"]))
                self._next_checkpoint_t += STREAM_CHECKPOINT_S
            k += 1
            if k % service_every == 0:
                faults.watch(t)
                self._service(t, service_every)
                if ls is not None and ls.free and ls.orphaned(mono()):
                    self._end_orphaned(t)
            else:
                self._flush(t, force=not v.powered)   # the last of a boot: now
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
        self._flush(v.t, force=True)

    def _inputs(self, t: float, *, read: bool = True) -> None:
        """Take what every link has received (its socket read now when ``read``, else what
        the event loop has read) and act on what is due at vehicle time ``t``."""
        for ep in self.endpoints:
            link = ep.link
            if read and isinstance(link, UdpPeerEndpoint):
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

    def _flush(self, t: float, *, force: bool = False) -> None:
        for ep in self.endpoints:
            ep.flush(t, force=force)

    def _tick(self, ep: MavEndpoint, t: float) -> None:
        """A lockstep tick on ``ep``: a TIMESYNC request stamped with the vehicle's boot
        time (ns), after the step's sample; vehicle time stops at its delivery until the
        client answers it (:mod:`sitl_mock.clock`)."""
        ls = self.lockstep
        assert ls is not None
        ts1 = int(round(self.vehicle.time_boot * 1e9))
        arrives = ep.send(self.telemetry.m.timesync_encode(0, ts1), t)
        ls.note_tick(ts1, t, arrives)

    async def _lockstep_hello(self, t: float) -> None:
        """At t = 0, waiting for a lockstep client: a hello (HEARTBEAT, TIMESYNC request
        ts1 0) on every link every HELLO_PERIOD_S of wall time; released when a client
        that spoke does not answer within the grace, or nobody within ``wait_s``."""
        ls = self.lockstep
        assert ls is not None
        now = time.monotonic()
        if not math.isfinite(self._hello_since):
            self._hello_since = now
        for link, heard in list(ls.first_heard.items()):
            if now - heard >= min(HELLO_ANSWER_S, ls.cfg.grace_s):
                self._release(f"{link} client does not answer the lockstep hello"
                              if link == ls.offered else
                              f"a client on the {link} link (the lockstep is offered on "
                              f"the {ls.offered} link)", t)
                return
        if now - self._hello_since >= ls.cfg.wait_s:
            self._release(f"no lockstep client within {ls.cfg.wait_s:g} s", t)
            return
        if now - ls.last_hello_wall >= HELLO_PERIOD_S and self.vehicle.powered:
            ls.last_hello_wall = now
            ls.stats.hellos += 1
            m = self.telemetry.m
            for ep in self.endpoints:
                # outside vehicle time, no link model; the heartbeat on every link (a
                # ground station's MAVSDK speaks only once it has heard the vehicle),
                # the TIMESYNC request only where the lockstep is offered
                ep.send_now(self.telemetry.build("HEARTBEAT", ep.streams) or
                            m.heartbeat_encode(2, 12, 0, 0, 3))
                if ep.name == ls.offered:
                    ep.send_now(m.timesync_encode(0, HELLO_TS1))
        self._rx_seen = False
        self._inputs(t)
        if not ls.waiting:
            return
        await self._wait_rx(0.05)

    async def _lockstep_wait(self, t: float) -> None:
        """Vehicle time stands at ``t`` until the lockstep client answers the tick it
        was sent, or the wall-clock grace runs out and the lockstep is released."""
        ls = self.lockstep
        assert ls is not None
        self._flush(t, force=True)          # what the client must have by the tick
        self.texts_now(t)
        now = time.monotonic()
        ls.wait_began(now)
        if ls.waited(now) >= ls.cfg.grace_s:
            ls.wait_ended(now)
            self._release(f"no answer within {ls.cfg.grace_s:g} s", t)
            return
        self._rx_seen = False
        self._inputs(t)                      # anything that came while we were busy
        if not ls.gate(t) or ls.goodbye:
            return
        await self._wait_rx(0.05)

    def _on_rx(self) -> None:
        self._rx_seen = True
        w = self._rx_wake
        if w is not None and not w.done():
            w.set_result(None)

    async def _wait_rx(self, timeout_s: float) -> None:
        """Until a datagram arrives on any link (or ``timeout_s`` of wall): a future and
        a timer, no task per wait (a lockstep flight waits thousands of times)."""
        if self._rx_seen:
            return
        loop = asyncio.get_running_loop()
        w = self._rx_wake = loop.create_future()
        timer = loop.call_later(timeout_s, _resolve, w)
        try:
            await w
        finally:
            timer.cancel()
            self._rx_wake = None

    def _goodbye(self, t: float) -> None:
        """The lockstep client has left (its goodbye): the lockstep flight ends at this
        tick and the mock free-runs. The ground truth ends here too when the vehicle is
        disarmed (a flight that landed: the same bytes whenever the mock is stopped);
        while it is still armed (the client gave up in the air, PX4's failsafe flies it)
        the truth goes on until it disarms, what PX4 did being the point of the file."""
        if self.truth is not None:
            if self.vehicle.commander.armed:
                self._truth_until_disarm = True
            else:
                self.truth.next_t = math.inf
        log.info("t=%.2f the lockstep client said goodbye: the lockstep flight ends here%s",
                 t, "" if self.truth is None else
                 "; the ground truth goes on until disarmed" if self._truth_until_disarm
                 else ", the ground truth with it")
        self._release("the client said goodbye", t, warn=False)

    def _end_orphaned(self, t: float) -> None:
        """Released and silent for ``orphan_s``: the lockstep client is gone (a campaign
        whose parent was killed); a mock at ``--speed 0`` would run on, a core's worth,
        for ever. It stops (the closing line as ever; exit ``EXIT_ORPHANED``)."""
        ls = self.lockstep
        assert ls is not None
        log.warning("t=%.2f no datagram from any client for %g s of wall since the "
                    "lockstep's release: the lockstep client is gone, ending "
                    "(--lockstep-orphan)", t, ls.cfg.orphan_s)
        self.orphaned = True
        self._stop.set()

    def _release(self, why: str, t: float, *, warn: bool = True) -> None:
        """Free-running for good: what was held is served now."""
        ls = self.lockstep
        if ls is None or ls.free:
            return
        held = ls.release(why, t)
        ls.released_wall = time.monotonic()
        for e in self.endpoints:
            e.deferred = False
        self.pacer.hold(time.monotonic(), t)
        by_name = {ep.name: ep for ep in self.endpoints}
        for name, msgs in held:
            ep = by_name.get(name)
            if ep is None:
                continue
            for msg in msgs:
                self._dispatch(ep, msg, held_to=t)
        log.log(logging.WARNING if warn else logging.INFO,
                "t=%.2f lockstep released (%s): free-running, no longer deterministic",
                t, why)

    def _schedule(self, ep: MavEndpoint, msgs: list[Any], due: float, t: float) -> None:
        """Client messages held to the lockstep, to act at vehicle time ``due``, in their
        order (through the link model's uplink when there is one)."""
        for msg in msgs:
            if ep.rx is not None:
                ep.rx.submit(due, msg.get_msgbuf(), msg)
            elif due > t + 1e-9:
                self._held_seq += 1
                heapq.heappush(self._held, (due, self._held_seq, ep, msg))
            else:
                self._dispatch(ep, msg, held_to=t)

    def _service(self, t: float, steps: int) -> None:
        """End of a chunk: STATUSTEXT, paced parameter lists, then flush every link."""
        if self._truth_until_disarm and not self.vehicle.commander.armed \
                and self.truth is not None:
            self._truth_until_disarm = False
            self.truth.next_t = math.inf          # after a goodbye in the air: landed now
        self.texts_now(t)
        self.signing.sync()
        powered = self.vehicle.powered
        handlers = self.handlers
        for ep in self.endpoints:
            if powered:
                self.missions.service(ep.name, functools.partial(ep.send, t=t), t)
            if ep.param_queue:
                for _ in range(max(2, steps // 2)):
                    if not ep.param_queue:
                        break
                    ep.send(handlers.param_msg(ep.param_queue.popleft()), t)
            ep.flush(t)

    def clock_summary(self) -> str:
        """The clock as it was held (:func:`sitl_mock.status.clock_summary`)."""
        return report.clock_summary(self)

    def clock_status(self) -> dict[str, Any]:
        return report.clock_status(self)

    def summary(self) -> str:
        return report.summary(self)

    def status(self) -> dict[str, Any]:
        """The vehicle as a test wants to see it (:func:`sitl_mock.status.status`)."""
        return report.status(self)

    # ------------------------------------------------------------------ receive

    def on_data(self, ep: MavEndpoint, data: bytes, t_arrival: float | None = None,
                arrival_wall: float | None = None) -> None:
        """Bytes from a link, read at vehicle time ``t_arrival`` (default now);
        ``arrival_wall`` (monotonic s) is when they reached the socket, for input ages."""
        t = self.vehicle.t
        ta = t if t_arrival is None else t_arrival
        if self.lockstep is not None:      # a client is there (LockstepConfig.orphan_s)
            self.lockstep.heard_wall = time.monotonic()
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
            if ls is not None and ls.waiting and ep.name not in (ls.offered, "gcs") \
                    and msg.get_type() != "HEARTBEAT":
                # a client flying on another link (TCP, serial) while the lockstep waits
                # for one on its own: it is not coming there; released after the grace
                ls.first_heard.setdefault(ep.name, time.monotonic())
            if ls is not None and ls.holds(ep.name):
                # the lockstep: a client's messages act together, at the vehicle time
                # the answer that follows them gives (the answered tick's delivery +
                # the modelled compute delay; sitl_mock.clock)
                if msg.get_type() == "TIMESYNC" and msg.tc1 != 0:
                    got = ls.answer(ep.name, int(msg.ts1), t)
                    if got is not None:
                        due, held = got
                        self._schedule(ep, held, due, t)
                        # engaged: the link's output waits for each tick's wait, where
                        # the client must have had it (one datagram a tick; the client
                        # acts on each message in order, however they are batched)
                        ep.deferred = ls.link == ep.name
                        if ls.link == ep.name:
                            by_name = {e.name: e for e in self.endpoints}
                            for name, msgs in ls.other_windows():
                                self._schedule(by_name[name], msgs, t, t)
                        continue
                if msg.get_type() == "HEARTBEAT" and msg.system_status == MAV_STATE_POWEROFF:
                    ls.goodbye = True
                ls.hold(ep.name, msg, time.monotonic())
                continue
            if ep.rx is not None:
                ep.rx.submit(t, msg.get_msgbuf(), msg)
            else:
                self._dispatch(ep, msg)
        self._arrival_t = NAN
        ep.flush(t)

    def _dispatch(self, ep: MavEndpoint, msg: Any, held_to: float | None = None) -> None:
        if not self.vehicle.powered:
            self.stats.dropped_powered_off += 1    # nobody home: the autopilot is off
            return
        if held_to is not None:
            t_ref = held_to
        else:
            arr = self._arrival_t
            t_ref = arr if arr == arr else self.vehicle.t
        self.handlers.handle(Inbound(ep, msg.get_srcSystem(), t_ref), msg)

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

    # ------------------------------------------------------------------- reboot

    @property
    def reboots(self) -> list[dict[str, Any]]:
        """A record per reboot (:class:`sitl_mock.power.PowerCycle`)."""
        return self.power.reboots

    def reboot(self, t: float, cause: str, *, down_s: float = DEFAULT_BOOT_S,
               delay_s: float = 0.0) -> bool:
        """Reset the autopilot at ``t + delay_s`` and boot it ``down_s`` later (simulation
        time); False if one is already under way. The vehicle (the world) is untouched."""
        return self.power.reboot(t, cause, down_s=down_s, delay_s=delay_s)

    def _powered_off(self) -> None:
        """The autopilot went down: the lockstep and the answers held for later go."""
        if self.lockstep is not None:
            self.lockstep.reset()
        self._held.clear()

    # -------------------------------------------------------------- statustext

    def _vehicle_clock(self) -> float:
        return self.vehicle.t

    def _on_statustext(self, severity: int, text: str) -> None:
        for ep in self.endpoints:
            ep.texts.append((ep.link_clock(), severity, text))

    def texts_now(self, t: float) -> None:
        """Send pending STATUSTEXT on links with a GCS or onboard computer (PX4's rule)."""
        for ep in self.endpoints:
            if ep.texts and ep.gcs_connected():
                while ep.texts:
                    t0, sev, text = ep.texts.popleft()
                    if ep.link_clock() - t0 <= STATUSTEXT_MAX_AGE_S:
                        for m in self.telemetry.statustext(sev, text):
                            ep.send(m, t)


def _resolve(fut: asyncio.Future[None]) -> None:
    if not fut.done():
        fut.set_result(None)
