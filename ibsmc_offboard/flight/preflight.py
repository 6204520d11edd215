"""The pre-flight handshake and the plan (:class:`Preflight`): pin the PX4 autopilot,
set the message intervals, read the parameters, wait for the local origin and a healthy
estimate, project the waypoints about PX4's origin (docs/math.md §8) and plan, open the
log, start the setpoint stream, and judge the control rate before OFFBOARD (the loop
delay is judged by :class:`~.timing.LoopDelay`). The origin check also runs in flight (a
moved origin stops the flight).

A collaborator of the flight, not a part of it: :class:`~.runtime.Flight` builds it with
what it needs (the link and codec, the telemetry and the flight's view of it, the tracker,
the supervisor, the parameters' dict the tracker reads too, the clock, ``send`` and
``until``, ``command`` to send a COMMAND_LONG, ``decide`` the flight's trigger, ``hello``
and ``take_identity`` for the heartbeat, the streams its flight kind asks for) and reads
what it found (``origin``, ``plan``, ``controller``, ``hover_thrust_norm``, ``rate_hz``,
``origin_error``); the log it opens is returned.
"""

from __future__ import annotations

import contextlib
import math
from collections.abc import Awaitable, Callable
from dataclasses import asdict
from typing import Any

from .. import __version__
from ..autogains import AUTO_PARAM_DEFAULTS, AUTO_PARAMS, AutoGains, IdentifyingController
from ..errors import (
    CommandRejected,
    FlightAborted,
    LinkError,
    LinkTimeout,
)
from ..failsafe import (
    EXIT_ABORTED,
    Action,
    Decision,
    Supervisor,
)
from ..feasibility import preflight_refusal
from ..flightcontrol import (
    Envelope,
    IbsmcOffboardController,
)
from ..flightlog import FlightLogWriter
from ..geodesy import geodetic_to_ned
from ..mavlink.codec import MavCodec
from ..mavlink.command_tracker import CommandOutcome
from ..mavlink.px4 import (
    MavCmd,
    mode_name,
)
from ..mavlink.transport import Link, UdpListenLink, UdpOutLink
from ..mission import Mission, Plan
from ..mission import plan as make_plan
from ..params import Airframe, Gains
from ..vehicle import Origin, VehicleState
from .config import (
    GCS_SYSTEM_ID,
    MSG_ATTITUDE_QUATERNION,
    MSG_ATTITUDE_TARGET,
    MSG_EXTENDED_SYS_STATE,
    MSG_GPS_GLOBAL_ORIGIN,
    MSG_HOME_POSITION,
    MSG_LOCAL_POSITION_NED,
    MSG_ODOMETRY,
    ODOMETRY_RATE_HZ,
    ORIGIN_SHIFT_MAX_M,
    ORIGIN_WAIT_S,
    PARAM_DEFAULTS,
    PARAMS,
    UNUSED_STREAMS,
    WRONG_KEY_FRAMES,
    FlightConfig,
)
from .controllers import CONTROLLERS, LawInputs
from .tracker import Tracker
from .view import EstimateView


def offboard_streams(config: FlightConfig, autogains: AutoGains | None
                     ) -> list[tuple[int, float]]:
    """(message id, Hz; -1: off) of the streams a setpoint-streaming flight sets."""
    rate = config.rate_hz
    wanted: list[tuple[int, float]] = [
        (MSG_LOCAL_POSITION_NED, rate), (MSG_ATTITUDE_QUATERNION, rate),
        (MSG_EXTENDED_SYS_STATE, 10.0), (MSG_ODOMETRY, ODOMETRY_RATE_HZ)]
    kind = CONTROLLERS[config.controller]
    if kind.attitude_target_hz is not None:     # what PX4 flies, for the log
        wanted.append((MSG_ATTITUDE_TARGET, kind.attitude_target_hz))
    elif autogains is not None:     # what PX4 flies, for the identification
        wanted.append((MSG_ATTITUDE_TARGET, rate))
    else:
        wanted.append((MSG_ATTITUDE_TARGET, -1.0))
    return wanted + [(msg_id, -1.0) for msg_id in UNUSED_STREAMS]


class Preflight:
    """The steps before OFFBOARD (see the module docstring). ``streams``: (message id,
    Hz; -1: off) of the streams to set (default :func:`offboard_streams`)."""

    def __init__(self, *, config: FlightConfig, mission: Mission, airframe: Airframe,
                 gains: Gains, link: Link, codec: MavCodec, state: VehicleState,
                 view: EstimateView, tracker: Tracker, supervisor: Supervisor,
                 params: dict[str, float], autogains: AutoGains | None,
                 clock: Callable[[], float], send: Callable[[Any], None],
                 until: Callable[[Callable[[], bool], float, str], Awaitable[None]],
                 command: Callable[[int, tuple[float, ...], str], Awaitable[CommandOutcome]],
                 decide: Callable[[Decision], None], hello: Callable[[float, float], None],
                 take_identity: Callable[[], None], report: Callable[[str], None],
                 streams: list[tuple[int, float]] | None = None) -> None:
        self.config, self.mission, self.airframe, self.gains = config, mission, airframe, gains
        self.link, self.codec, self.state, self.view = link, codec, state, view
        self.tracker, self.supervisor, self.params = tracker, supervisor, params
        self.autogains = autogains
        self.clock, self._send, self._until, self.command = clock, send, until, command
        self._trigger, self._hello, self._take_identity = decide, hello, take_identity
        self.report = report
        self.streams = streams if streams is not None else offboard_streams(config, autogains)
        #: the local origin the waypoints are projected about, and why the flight must
        #: not start when it moved before the vehicle was armed
        self.origin: Origin | None = None
        self.origin_error: str | None = None
        self.plan: Plan | None = None
        #: the IB-SMC law (None: PX4 flies its own position loop); the gain design sets
        #: its gains before takeoff
        self.controller: IbsmcOffboardController | None = None
        self.hover_thrust_norm = airframe.hover_thrust_norm
        self.rate_hz = math.nan                 # setpoints/s before OFFBOARD

    # ======================================================= the vehicle

    async def meet_vehicle(self) -> None:
        """What every flight kind does first: the heartbeat, the stream rates, PX4's
        parameters, a position estimate."""
        await self.connect()
        await self.set_intervals()
        await self.read_params()
        await self.wait_estimate()

    async def connect(self) -> None:
        cfg = self.config
        self.report(f"waiting for a PX4 heartbeat on {cfg.connect}")
        if cfg.identity == "gcs":
            self.report("warning: --identity gcs: ibsmc-fly says it is a ground station "
                        f"({GCS_SYSTEM_ID}/{self.codec.component_id}, type 6); PX4 takes its "
                        "heartbeat for the ground-station link, so a real ground station's "
                        "loss goes unseen (NAV_DLL_ACT) while it runs")
        # a udpout link only: the vehicle sends to a port of its own choosing and learns
        # where we are from our first frame, so we speak first, with the ids we will keep
        # when they are known (--system-id); everywhere else nothing is sent before the
        # vehicle is heard and pinned (its system id is then ours)
        if isinstance(self.link, UdpOutLink):
            self._hello(self.clock(), -math.inf)
        st = self.codec.stats
        # frames keep failing their signature and none passes: the other key (said at
        # once, not after the whole timeout)
        def wrong_key() -> bool:
            # another key, or (signing required) a vehicle that does not sign: no signed
            # heartbeat will ever pin it, so say so as soon as its frames show it
            return (self.codec.signing is not None and st.signed_ok == 0
                    and (st.signature_failures >= WRONG_KEY_FRAMES
                         or (self.codec.signing.config.require
                             and st.rejected_unsigned >= WRONG_KEY_FRAMES)))

        try:
            await self._until(lambda: self.state.heartbeat is not None or wrong_key(),
                              cfg.timeout_s, "a PX4 heartbeat")
            if self.state.heartbeat is None:
                self._signing_mismatch()
        except LinkTimeout:
            raise LinkTimeout(f"no PX4 heartbeat on {cfg.connect} within "
                              f"{cfg.timeout_s:.0f} s") from None
        hb = self.state.heartbeat
        assert hb is not None
        self._take_identity()
        self._hello(self.clock(), -math.inf)
        self.report(f"PX4 autopilot {self.state.system_id}/{self.state.component_id}: "
                    f"{mode_name(hb.custom_mode)}, {'armed' if hb.armed else 'disarmed'}; "
                    f"ibsmc-fly is {self.codec.system_id}/{self.codec.component_id} "
                    f"({'onboard controller' if cfg.identity == 'onboard' else 'GCS'})")
        if hb.armed:
            raise FlightAborted("the vehicle is already armed: refusing to take over a "
                                "flight in progress")
        # a UDP listener replies to the peer last heard: from now on only the vehicle's
        # address is heard, so a stranger on the port can neither feed the flight nor
        # divert its setpoints (docs/reliability.md A1, fuzzing from another address)
        if isinstance(self.link, UdpListenLink):
            self.link.lock_peer()

    async def set_intervals(self) -> None:
        """The streams the flight needs at its rates, and the onboard-mode defaults it does
        not use switched off: PX4's onboard link sends about 400 messages/s by default,
        about 16 kB/s, more than a 57600-baud radio carries (docs/math.md §7) and a large share of
        a companion computer's CPU; the flight needs about 120 messages/s."""
        for msg_id, hz in self.streams:
            interval_us = 1e6 / hz if hz > 0 else -1.0
            what = f"SET_MESSAGE_INTERVAL {msg_id} " + (f"at {hz:.0f} Hz" if hz > 0 else "off")
            try:
                await self.command(MavCmd.SET_MESSAGE_INTERVAL, (float(msg_id), interval_us),
                                   what)
            except (CommandRejected, LinkTimeout) as exc:
                if isinstance(exc, LinkTimeout):
                    self._signing_mismatch()
                if hz > 0:      # a stream we need; one we switch off may not exist at all
                    self.report(f"warning: {what} not set: {exc}")

    def _signing_mismatch(self) -> None:
        """A command went unanswered: when the two sides disagree on signing, say so at
        once (LinkError) instead of waiting out every command of the preflight."""
        st = self.codec.stats
        if self.codec.signing is None and st.signed_unverified > 0:
            raise LinkError("the vehicle signs its MAVLink messages and does not answer "
                            "unsigned commands: give --signing-key with its key")
        if self.codec.signing is not None and st.rejected_unsigned > 0 and st.signed_ok == 0:
            raise LinkError("the vehicle's messages are unsigned and it does not answer: "
                            "provision the key (ibsmc-gcs --setup-signing) or fly without "
                            "--signing-key")
        if self.codec.signing is not None and st.signature_failures > 0 and st.signed_ok == 0:
            raise LinkError("the vehicle signs with another key (every signature failed): "
                            "check --signing-key")

    async def read_params(self) -> None:
        cfg = self.config
        sysid, compid = self.state.system_id or 0, self.state.component_id or 0
        names = PARAMS + (AUTO_PARAMS if self.autogains is not None else ())
        for name in names:
            got = False
            for _ in range(cfg.command_retries + 1):
                self._send(self.codec.mav.param_request_read_encode(
                    sysid, compid, name.encode(), -1))
                with contextlib.suppress(LinkTimeout):
                    await self._until(lambda n=name: n in self.state.params,  # type: ignore[misc]
                                      cfg.command_timeout_s, f"parameter {name}")
                    got = True
                    break
            if got:
                self.params[name] = self.state.params[name].value
            elif name in PARAM_DEFAULTS or name in AUTO_PARAMS:
                default = PARAM_DEFAULTS[name] if name in PARAM_DEFAULTS \
                    else AUTO_PARAM_DEFAULTS[name]
                self.params[name] = default
                self.report(f"warning: {name} not read, using PX4's default {default}")
            else:
                self.report(f"warning: {name} not read, using the airframe's hover thrust "
                            f"{self.airframe.hover_thrust_norm:.3f}")
        thr_min, thr_max = self.params["MPC_THR_MIN"], self.params["MPC_THR_MAX"]
        hover = self.params.get("MPC_THR_HOVER", self.airframe.hover_thrust_norm)
        if not (0.0 <= thr_min < hover < thr_max <= 1.0):
            raise FlightAborted(f"vehicle parameters inconsistent: MPC_THR_MIN {thr_min}, "
                                f"MPC_THR_HOVER {hover}, MPC_THR_MAX {thr_max}")
        margin = self.params["MPC_THR_XY_MARG"]
        if not 0.0 <= margin <= thr_max:
            raise FlightAborted(f"vehicle parameters inconsistent: MPC_THR_XY_MARG "
                                f"{margin:.3g} outside [0, MPC_THR_MAX {thr_max:.3g}]")
        self.hover_thrust_norm = hover
        loss_t = self.params["COM_OF_LOSS_T"]
        if 1.0 / cfg.rate_hz > loss_t / 4:
            raise FlightAborted(f"control rate {cfg.rate_hz} Hz too slow for COM_OF_LOSS_T "
                                f"{loss_t} s")
        self.report("parameters: " + ", ".join(f"{k} {v:g}" for k, v in self.params.items()))
        if self.autogains is not None:
            self.autogains.take_params(self.params)

    # =============================================== origin and estimate

    async def wait_estimate(self) -> None:
        cfg = self.config
        sysid, compid = self.state.system_id or 0, self.state.component_id or 0
        deadline = self.clock() + cfg.timeout_s
        last_request = -math.inf
        while True:
            now = self.clock()
            problem = self.view.estimate_problem(now, max(cfg.telemetry_timeout_s, 0.5))
            if problem is None:
                break
            if now > deadline:
                raise LinkTimeout(f"no healthy estimate within {cfg.timeout_s:.0f} s: "
                                  f"{problem}")
            if self.state.origin is None and now - last_request > 1.0:
                last_request = now
                self.request_origin(sysid, compid)
            with contextlib.suppress(LinkTimeout):
                await self._until(lambda: False, 0.1, "estimate")
        if self.state.gps_origin is None:
            # PX4's own origin is what the waypoints must be projected about: ask for it
            # and wait (at most ORIGIN_WAIT_S) before falling back to home moved back
            deadline = self.clock() + ORIGIN_WAIT_S
            while self.state.gps_origin is None and self.clock() < deadline:
                self.request_origin(sysid, compid)
                with contextlib.suppress(LinkTimeout):
                    await self._until(lambda: self.state.gps_origin is not None, 0.5,
                                      "GPS_GLOBAL_ORIGIN")
        origin = self.state.origin
        assert origin is not None
        self.origin = origin
        if origin.source != "GPS_GLOBAL_ORIGIN":
            home, ned = self.state.home, self.state.home_ned
            assert home is not None and ned is not None
            self.report(f"warning: no GPS_GLOBAL_ORIGIN within {ORIGIN_WAIT_S:g} s: the local "
                        f"origin is HOME_POSITION ({home.lat_deg:.7f}, {home.lon_deg:.7f}, "
                        f"{home.alt_m:.2f} m) moved back by its local x, y, z ({ned[0]:+.2f}, "
                        f"{ned[1]:+.2f}, {ned[2]:+.2f}) m")
        self.report(f"local origin ({origin.source}): {origin.lat_deg:.7f}, "
                    f"{origin.lon_deg:.7f}, {origin.alt_m:.2f} m")

    def request_origin(self, sysid: int, compid: int) -> None:
        for msg_id in (MSG_GPS_GLOBAL_ORIGIN, MSG_HOME_POSITION):
            self._send(self.codec.mav.command_long_encode(
                sysid, compid, MavCmd.REQUEST_MESSAGE, 0, float(msg_id), 0, 0, 0, 0, 0, 0))

    def _origin_shift_m(self) -> float:
        """How far (m, 3-D) the vehicle's local origin now is from the one the waypoints
        were projected about (0 before the plan)."""
        now, used = self.state.origin, self.origin
        if now is None or used is None:
            return 0.0
        n, e, d = geodetic_to_ned(now.lat_deg, now.lon_deg, now.alt_m, used.lat_deg,
                                  used.lon_deg, used.alt_m)
        return math.sqrt(n * n + e * e + d * d)

    def check_origin(self) -> None:
        """PX4 reset its EKF origin (a new GPS_GLOBAL_ORIGIN, or home's implied origin
        moved): the local frame the waypoints were projected in is gone. Before takeoff
        the flight refuses (no OFFBOARD, no arming); once streaming it stops and hands
        the vehicle to Hold (or Land, ``--failsafe``), which holds where it is."""
        shift = self._origin_shift_m()
        if shift <= ORIGIN_SHIFT_MAX_M:
            return
        now = self.state.origin
        assert now is not None and self.origin is not None
        why = (f"the local origin moved {shift:.2f} m ({self.origin.source} -> "
               f"{now.source}: PX4 reset its EKF origin); the waypoints were projected about "
               "the old one")
        if self.tracker.watch:
            self._trigger(Decision(self.supervisor.config.stale_action, why + ": stopped",
                                   "origin", EXIT_ABORTED))
        else:
            self.origin_error = why

    # ============================================== the plan and the log

    def make_plan(self) -> None:
        origin = self.origin
        pos = self.tracker.estimate
        att = self.state.attitude
        assert origin is not None and pos is not None and att is not None
        # a step before the flight is not a frame change to fly in: the flight's frame
        # is PX4's (the waypoints are projected about PX4's origin)
        pos = self.tracker.estimate = self.tracker.fold_offset(pos)
        self.plan = make_plan(self.mission, origin.lat_deg, origin.lon_deg, origin.alt_m,
                              start_ned=pos.p_ned, start_yaw_rad=att.yaw_rad)
        wps = [(str(w[0]), float(w[1]), float(w[2]), float(w[3]))
               for w in self.plan.waypoints_ned]
        radii = [float(w.blend_radius_m) + self.config.waypoint_radius_m
                 for w in self.mission.waypoints]
        envelope = self._envelope()
        # a mission the rotors cannot fly with the margin is refused before arming, from
        # the airframe and the hover thrust the vehicle says (MPC_THR_HOVER, when read)
        measured = self.params.get("MPC_THR_HOVER")
        refusal = preflight_refusal(self.plan, self.airframe, hover_thrust_norm=measured,
                                    tilt_max_rad=envelope.tilt_max_rad,
                                    thrust_max_norm=envelope.thrust_max_norm)
        if refusal is not None:
            raise refusal
        self.supervisor.config = self.config.failsafe_config(
            geofence_radius_m=envelope.geofence_radius_m, height_max_m=envelope.height_max_m)
        kind = CONTROLLERS[self.config.controller]
        assert kind.build is not None
        auto = self.autogains
        control = kind.build(LawInputs(
            self.airframe, self.gains, envelope, self.hover_thrust_norm,
            estimate_hover=self.config.estimate_hover,
            identify=None if auto is None else lambda law: IdentifyingController(
                law, auto, lambda: (self.state.attitude_target, self.state.attitude),
                self._auto_done)))
        #: the law's core whose gains the design sets (a law that designs its gains)
        self.controller = getattr(control, "law", None) if kind.designs_gains else None
        self.tracker.plan(self.plan.trajectory, pos, att.yaw_rad, wps, radii,
                          envelope=envelope, controller=control,
                          descent_speed_m_s=float(self.mission.descent_speed_m_s),
                          hover_thrust_norm=self.hover_thrust_norm)
        self.report(f"plan: {len(wps)} waypoints, {self.plan.duration_s:.1f} s, peak "
                    f"{self.plan.peak_speed_m_s:.2f} m/s, {self.plan.peak_accel_m_s2:.2f} m/s^2, "
                    f"{self.plan.peak_tilt_deg:.1f} deg")

    def _param(self, name: str) -> float:
        """A parameter as read from the vehicle, else PX4's default (``PARAM_DEFAULTS``)."""
        return float(self.params.get(name, PARAM_DEFAULTS[name]))

    def _envelope(self) -> Envelope:
        lim = self.mission.limits
        tilt_deg = min(float(lim.max_tilt_deg), self.params.get("MPC_TILTMAX_AIR", 45.0))
        return Envelope(
            tilt_max_rad=math.radians(tilt_deg),
            thrust_min_norm=self._param("MPC_THR_MIN"),
            thrust_max_norm=self._param("MPC_THR_MAX"),
            thrust_xy_margin_norm=self._param("MPC_THR_XY_MARG"),
            speed_max_m_s=float(lim.max_speed_m_s) * 1.5 + 0.5,
            accel_max_m_s2=max(10.0, 2.0 * float(lim.max_accel_m_s2)),
            geofence_radius_m=float(lim.geofence_radius_m),
            height_max_m=float(lim.max_height_m))

    def _auto_done(self, why: str) -> None:
        """--gains auto has designed (``why`` empty) or cannot: PX4 lands the vehicle."""
        assert self.autogains is not None
        with contextlib.suppress(OSError):
            self.autogains.write(self.config.log_path)
        if why:
            self._trigger(Decision(Action.LAND, why, "gains", EXIT_ABORTED))
        else:
            self.report("gains auto: flying the designed gains")

    def open_log(self) -> FlightLogWriter | None:
        """The flight log, opened with its header (None: no ``log_path``)."""
        if self.config.log_path is None:
            return None
        origin, plan = self.origin, self.plan
        assert plan is not None
        meta = {
            "type": "ibsmc-flight-log", "version": 1, "software": __version__,
            "mission": str(self.config.mission),
            "mission_name": self.mission.name,
            "origin": asdict(origin) if origin is not None else None,
            "waypoints_ned": [{"name": n, "north_m": a, "east_m": b, "down_m": c}
                              for n, a, b, c in self.tracker.waypoints.waypoints],
            "start_ned": list(self.tracker.idle_p),
            "airframe": asdict(self.airframe), "gains": asdict(self.gains),
            "controller": self.config.controller, "rate_hz": self.config.rate_hz,
            "params": self.params, "vehicle_system_id": self.state.system_id,
            "plan": {"duration_s": plan.duration_s,
                     "peak_speed_m_s": plan.peak_speed_m_s,
                     "peak_accel_m_s2": plan.peak_accel_m_s2,
                     "peak_tilt_deg": plan.peak_tilt_deg},
            "time_s": "vehicle time since boot, s (time_boot_ms / 1000)",
        }
        # --gains auto: the header waits for the design (FlightLogWriter.write_header)
        return FlightLogWriter(self.config.log_path, meta, on_error=self._log_failed,
                               header_later=self.autogains is not None).open()

    def _log_failed(self, exc: OSError) -> None:
        """A flight-log write failed (a full disk): said once; the flight goes on, rows
        wait in a bounded buffer (:class:`FlightLogWriter`) and the exit code tells."""
        self.report(f"warning: the flight log cannot be written ({exc.strerror or exc}): "
                    "flying on, rows kept in memory for the end of the flight")

    # =================================================== before OFFBOARD

    def check_control_rate(self, setpoints_sent: int) -> None:
        """A warning when the preflight stream (``setpoints_sent`` so far) ran well below
        ``--rate``: the control runs on each position sample, and PX4 slows its streams on
        a slow link (half the baud, ``Mavlink::update_rate_mult``) or a busy one."""
        pos = self.tracker.estimate
        if pos is None or not math.isfinite(self.tracker.stream_start_s):
            return
        span = pos.time_s - self.tracker.stream_start_s
        if span <= 0.0:
            return
        hz = setpoints_sent / span
        self.rate_hz = hz
        if hz < 0.8 * self.config.rate_hz:
            self.report(f"warning: the control runs at {hz:.1f} Hz, not the {self.config.rate_hz:g}"
                        " Hz asked for: the vehicle sends its position no faster (a slow or "
                        "busy link)")

    def start_stream(self) -> None:
        pos = self.tracker.estimate
        assert pos is not None
        self.tracker.start_stream(pos.time_s)
