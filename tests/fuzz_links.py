"""The surfaces of tests/fuzz_surfaces.py a command line or a link reaches: every option of
every command (``cli``), MAVLink frames with a valid CRC and hostile fields into
ibsmc-fly's codec and VehicleState (``frames_client``) and into the mock
(``frames_mock``, in process, flying OFFBOARD), and the envelope check every setpoint
passes before it is sent (``envelope``). Same property as there."""

from __future__ import annotations

import argparse
import math
from collections.abc import Callable
from typing import Any

from fuzz_surfaces import ROOT, Surface, Violation, one_line, quiet
from hypothesis import strategies as st

NAN, INF = math.nan, math.inf

# -------------------------------------------------------------------------- the CLI

NUMBERS = ["nan", "inf", "-inf", "1e999", "9" * 400, "-1", "0", "0.5", "1", "5", "50",
           "500", "1e-300", "", "x", "0x10", " 3", "1,2,3", "nan,0,0", "24.9,121.1,30",
           "91,0,0", "0,181,0", "1e6"]
PATHS = ["/dev/full", "/dev/zero", "/dev/null", "/nonexistent/dir/f.csv", "", ".", "x" * 5000,
         str(ROOT / "missions" / "hover.yaml"), str(ROOT / "configs" / "gains_flight.yaml"),
         str(ROOT / "README.md"), "auto"]
URLS = ["udp://:0", "udpout://127.0.0.1:9", "tcp://a..b:1", "udp://:99999", "bogus://x",
        "serial:///dev/null:1e400", "udp://[::1:14540", "serial:///dev/null:57600", ""]
HOSTS = ["127.0.0.1", "0.0.0.0", "::1", "localhost", "999.1.1.1", "", "a..b", "1.2.3"]
FAULTS = ["t=20:link_drop=1.5s", "t=arm+5:motor=0.7,index=2", "link,latency=50ms,loss=5%",
          "t=nan:link_drop=1s", "t=1e999:gps_loss", "t=arm+1:motor=9,index=99",
          "link,latency=-5ms", "t=offboard+4:gps_glitch,n=1e308,for=10s", "garbage", "",
          "t=1:battery=-5", "t=1:wind=nan,0,0", "t=1:estimator_reset,n=inf"]


def _commands() -> dict[str, Callable[[], argparse.ArgumentParser]]:
    from ibsmc_offboard.cli import fly, gcs, keytool, replicate, report
    from sitl_mock import cli as sim

    return {"ibsmc-fly": fly.build_parser, "ibsmc-sim": sim.build_parser,
            "ibsmc-gcs": gcs.build_parser, "ibsmc-report": report.build_parser,
            "ibsmc-replicate": replicate.build_parser, "keytool": keytool.build_parser}


_PARSERS: dict[str, argparse.ArgumentParser] = {}


def parser(cmd: str) -> argparse.ArgumentParser:
    if cmd not in _PARSERS:
        _PARSERS[cmd] = _commands()[cmd]()
    return _PARSERS[cmd]


def _options(p: argparse.ArgumentParser) -> list[argparse.Action]:
    return [a for a in p._actions if a.option_strings
            and not isinstance(a, (argparse._HelpAction, argparse._VersionAction))]


def _value(draw: Any, action: argparse.Action) -> list[str]:
    if action.nargs == 0:
        return []
    dest = action.dest
    if action.choices is not None and draw(st.integers(0, 3)):
        pool = [str(c) for c in action.choices] + ["bogus"]
    elif "host" in dest:
        pool = HOSTS             # literals only: a name would be handed to the resolver
    elif dest in ("connect", "url", "link") or "url" in dest:
        pool = URLS
    elif dest == "fault":
        pool = FAULTS
    else:
        pool = NUMBERS + PATHS
    if draw(st.integers(0, 5)) == 0 and "host" not in dest:
        return [draw(st.text(max_size=12).filter(lambda s: not s.startswith("-")))]
    n = 3 if action.nargs == 3 else 1
    return [draw(st.sampled_from(pool)) for _ in range(n)]


@st.composite
def command_line(draw: Any) -> tuple[str, list[str]]:
    cmd = draw(st.sampled_from(sorted(_commands())))
    p = parser(cmd)
    argv: list[str] = {"ibsmc-fly": [str(ROOT / "missions" / "hover.yaml")],
                       "ibsmc-report": [str(ROOT / "README.md")]}.get(cmd, [])
    if cmd == "keytool":
        argv = draw(st.sampled_from([["gen", "/nonexistent/k"], ["fingerprint", "/dev/zero"],
                                     ["provision", "/dev/null", "--connect", "udp://:0"]]))
        sub = next(a for a in p._actions if isinstance(a, argparse._SubParsersAction))
        p = sub.choices[argv[0]]
    opts = _options(p)
    for _ in range(draw(st.integers(1, 5)) if opts else 0):
        a = draw(st.sampled_from(opts))
        argv += [draw(st.sampled_from(a.option_strings)), *_value(draw, a)]
    return cmd, argv


def check_cli(case: tuple[str, list[str]]) -> str:
    """Parsed as the command parses it; ibsmc-sim's options also built into its
    configuration (faults, links, parameters, the remote host): refused in one line
    (argparse's exit 2, or the command's own error), never a traceback."""
    from ibsmc_offboard.errors import IbsmcError

    cmd, argv = case
    with quiet() as q:
        try:
            args = parser(cmd).parse_args(argv)
            if cmd == "ibsmc-sim":
                from sitl_mock.cli import config_from_args

                config_from_args(args)
        except SystemExit as exc:
            err = q.buf.getvalue().strip()          # type: ignore[attr-defined]
            if exc.code != 2 or len(err.splitlines()) != 1 or "Traceback" in err:
                raise Violation(f"{cmd} {argv!r}: exit {exc.code}, stderr {err[:300]!r}") \
                    from None
            return "refused"
        except (IbsmcError, ValueError) as exc:
            one_line(exc, f"{cmd} {argv!r}")
            return "refused"
    return "accepted"


# ---------------------------------------------------------------- MAVLink frames

_INT = {"uint8_t": (0, 255), "int8_t": (-128, 127), "uint16_t": (0, 65535),
        "int16_t": (-32768, 32767), "uint32_t": (0, 2**32 - 1),
        "int32_t": (-2**31, 2**31 - 1), "uint64_t": (0, 2**64 - 1),
        "int64_t": (-2**63, 2**63 - 1)}
HOSTILE_FLOATS = [NAN, INF, -INF, 1e30, -1e30, 3.4e38, -3.4e38, 1e5, -1e5, 1e-45, 0.0,
                  -0.0, 1.0, 2.0, -1.0, 0.5]


def _float() -> st.SearchStrategy[float]:
    """Hostile values, plausible ones (what a setpoint holds) and any float32."""
    return st.one_of(st.sampled_from(HOSTILE_FLOATS), st.floats(-2.0, 2.0, width=32),
                     st.floats(width=32))


def _int(ftype: str) -> st.SearchStrategy[int]:
    lo, hi = _INT[ftype]
    edges = sorted({lo, hi, 0, 1, min(hi, 255), min(hi, 65535)} & set(range(lo, hi + 1))
                   if hi < 2**17 else {lo, hi, 0, 1, 255, 65535, 2**31 - 1})
    return st.one_of(st.sampled_from(edges), st.integers(lo, hi))


def _field(ftype: str, n: int, name: str, target: int) -> st.SearchStrategy[Any]:
    if ftype == "char":
        return st.binary(max_size=max(1, n))
    if name == "target_system":
        return st.sampled_from([target, target, 0, 1, 255, (target % 250) + 2])
    if name == "target_component":
        return st.sampled_from([1, 1, 0, 190, 191, 255])
    one = _float() if ftype in ("float", "double") else _int(ftype)
    return st.lists(one, min_size=n, max_size=n) if n else one


#: what each side reads (the rest of the dialect is drawn too, less often)
CLIENT_READS = ["HEARTBEAT", "LOCAL_POSITION_NED", "ATTITUDE_QUATERNION", "ODOMETRY",
                "EXTENDED_SYS_STATE", "COMMAND_ACK", "BATTERY_STATUS", "SYS_STATUS",
                "STATUSTEXT", "PARAM_VALUE", "GPS_GLOBAL_ORIGIN", "HOME_POSITION",
                "ATTITUDE_TARGET", "TIMESYNC", "POSITION_TARGET_LOCAL_NED", "ATTITUDE",
                "MISSION_CURRENT", "MISSION_ITEM_REACHED", "MISSION_REQUEST_INT",
                "MISSION_ACK", "GLOBAL_POSITION_INT", "GPS_RAW_INT"]
MOCK_READS = ["SET_ATTITUDE_TARGET", "SET_POSITION_TARGET_LOCAL_NED",
              "SET_POSITION_TARGET_GLOBAL_INT", "COMMAND_LONG", "COMMAND_INT", "SET_MODE",
              "PARAM_SET", "PARAM_REQUEST_READ", "PARAM_REQUEST_LIST", "MANUAL_CONTROL",
              "TIMESYNC", "SETUP_SIGNING", "HEARTBEAT", "MISSION_COUNT", "MISSION_ITEM_INT",
              "MISSION_REQUEST_LIST", "MISSION_REQUEST_INT", "MISSION_CLEAR_ALL",
              "MISSION_SET_CURRENT", "MISSION_ACK", "REQUEST_DATA_STREAM"]


def _classes(names: list[str]) -> list[Any]:
    from ibsmc_offboard.mavlink.codec import mavlink2

    by = {c.msgname: c for c in mavlink2.mavlink_map.values()}
    return [by[n] for n in names if n in by]


#: commands a sane frame carries (arm, mode, land, takeoff, RTL, reboot, intervals, ...)
COMMANDS = [400, 176, 21, 22, 20, 246, 511, 512, 179, 192, 300, 3000, 17, 183, 519]


def _sane(ftype: str, n: int, name: str, target: int) -> st.SearchStrategy[Any]:
    """What a plausible frame holds: small numbers, a known command."""
    if ftype == "char" or name in ("target_system", "target_component"):
        return _field(ftype, n, name, target)
    if name == "command":
        one: st.SearchStrategy[Any] = st.sampled_from(COMMANDS)
    elif ftype in ("float", "double"):
        one = st.sampled_from([0.0, 0.5, 1.0, -1.0, 0.1, 2.0])
    else:
        one = st.sampled_from([0, 1, 2, 3, 4, 7, 8])
    return st.lists(one, min_size=n, max_size=n) if n else one


@st.composite
def hostile_message(draw: Any, names: list[str], target: int) -> Any:
    """A message of the dialect (mostly one that side reads): every field hostile, or a
    plausible frame with one or two hostile fields (what gets past the first checks)."""
    from ibsmc_offboard.mavlink.codec import mavlink2

    pool = _classes(names) if draw(st.integers(0, 5)) else list(mavlink2.mavlink_map.values())
    cls = draw(st.sampled_from(sorted(pool, key=lambda c: c.msgname)))
    fields = list(zip(cls.fieldnames, cls.fieldtypes, strict=True))
    bad = set(range(len(fields))) if draw(st.booleans()) else set(
        draw(st.lists(st.integers(0, len(fields) - 1), min_size=1, max_size=2)))
    values = []
    for i, (name, ftype) in enumerate(fields):
        n = cls.array_lengths[cls.ordered_fieldnames.index(name)]
        maker = _field if i in bad else _sane
        values.append(draw(maker(ftype, n, name, target)))
    return cls(*values)


def frames(names: list[str], target: int) -> st.SearchStrategy[list[Any]]:
    return st.lists(hostile_message(names, target), min_size=1, max_size=12)


def _encode(codec: Any, msg: Any) -> bytes | None:
    try:
        return bytes(codec.encode(msg))
    except Exception:       # a value pymavlink cannot pack (struct.error, ...): no frame
        return None


VEHICLE = 1


def check_frames_client(msgs: list[Any]) -> str:
    """Into ibsmc-fly's codec and VehicleState from the pinned autopilot's own ids: never
    an exception, and every sample held is finite (what the control is computed from)."""
    from ibsmc_offboard.mavlink.codec import MavCodec
    from ibsmc_offboard.vehicle import VehicleState

    tx, rx = MavCodec(VEHICLE, 1), MavCodec(VEHICLE, 191)
    state = VehicleState()
    t = 100.0
    hb = tx.mav.heartbeat_encode(2, 12, 129 | 16 | 8, 6 << 16, 4)
    for m in rx.decode(tx.encode(hb), datagram=True):
        state.update(m, t)
    if not state.pinned:
        raise Violation("the autopilot's heartbeat did not pin it")
    accepted = 0
    for msg in msgs:
        frame = _encode(tx, msg)
        if frame is None:
            continue
        for m in rx.decode(frame, datagram=True):
            t += 0.01
            accepted += state.update(m, t) is not None
    _finite_state(state)
    return "accepted" if accepted else "refused"


def _all_finite(*xs: Any) -> bool:
    return all(isinstance(x, (int, float)) and math.isfinite(x) for x in xs)


def _finite_state(s: Any) -> None:
    for name in ("position", "odometry"):
        p = getattr(s, name)
        if p is not None and not _all_finite(p.time_s, *p.p_ned, *p.v_ned):
            raise Violation(f"VehicleState holds a non-finite {name}: {p}")
    a = s.attitude
    if a is not None and not _all_finite(*a.q_ned_frd, a.roll_rad, a.pitch_rad, a.yaw_rad):
        raise Violation(f"VehicleState holds a non-finite attitude: {a}")
    for o in (s.gps_origin, s.home, s.home_origin):
        if o is not None and not (_all_finite(o.lat_deg, o.lon_deg, o.alt_m)
                                  and abs(o.lat_deg) <= 90 and abs(o.lon_deg) <= 180):
            raise Violation(f"VehicleState holds an impossible origin: {o}")


class MockHarness:
    """The mock in process (tests/unit/test_mock_handlers.py's way): a Simulator, one
    endpoint whose replies are dropped, flying OFFBOARD on an attitude setpoint."""

    def __init__(self) -> None:
        from ibsmc_offboard.mavlink.codec import MavCodec
        from sitl_mock.config import SimConfig
        from sitl_mock.endpoints import MavEndpoint
        from sitl_mock.sim import Simulator

        class _Drop:
            def send(self, data: bytes) -> None:
                pass

        self.sim = Simulator(SimConfig(gps_noise=False))
        self.ep = MavEndpoint("offboard", _Drop(), MavCodec(1, 1), {}, None,  # type: ignore[arg-type]
                              self.sim.streams.link_rng("offboard"), datagram=True, forwarding=True)
        self.sim.endpoints.append(self.ep)
        self.client = MavCodec(250, 190)
        self.v = self.sim.vehicle
        self.uses = 0
        self.run(3.5)

    def run(self, seconds: float) -> None:
        for _ in range(int(round(seconds / self.v.dt))):
            self.v.step()

    def offboard(self) -> bool:
        # the mock's own mode numbers drive the mock's Commander (the witness line: the
        # client's ibsmc_offboard.mavlink.px4.PX4Mode is the client's reading of PX4)
        from sitl_mock.px4_defs import PX4Mode

        c = self.v.commander
        m = self.client.mav
        self.sim.on_data(self.ep, self.client.encode(
            m.set_attitude_target_encode(0, VEHICLE, 1, 7, (1, 0, 0, 0), 0, 0, 0, 0.5)))
        if c.nav_state != PX4Mode.OFFBOARD:
            c.request_mode(PX4Mode.OFFBOARD, self.v.t)
        if not c.armed:
            c.arm(self.v.t)
        return bool(c.armed and c.nav_state == PX4Mode.OFFBOARD and self.v.powered
                    and self.sim.signing.key is None)


_MOCK: list[MockHarness] = []


def _harness() -> MockHarness:
    if not _MOCK or _MOCK[0].uses >= 60 or not _MOCK[0].offboard():
        _MOCK[:] = [MockHarness()]
        _MOCK[0].offboard()
    _MOCK[0].uses += 1
    return _MOCK[0]


def check_frames_mock(msgs: list[Any]) -> str:
    """Into the mock flying OFFBOARD: no handler error, and a setpoint it takes holds no
    infinity (NaN is PX4's "not set"), an attitude's quaternion and thrust are finite;
    the simulated vehicle stays finite."""
    h = _harness()
    errors = h.sim.stats.handler_errors
    taken = 0
    for msg in msgs:
        frame = _encode(h.client, msg)
        if frame is None:
            continue
        before = h.v.ob_sp
        h.sim.on_data(h.ep, frame)
        sp = h.v.ob_sp
        if sp is not None and sp is not before:
            taken += 1
            _finite_setpoint(sp)
    if h.sim.stats.handler_errors != errors:
        raise Violation(f"{h.sim.stats.handler_errors - errors} handler errors")
    h.run(0.05)
    s = h.v.world.state
    if not all(math.isfinite(float(x)) for x in [*s.p, *s.v, *s.q, *s.w]):
        raise Violation(f"the simulated vehicle went non-finite: p {s.p}, q {s.q}")
    return "accepted" if taken else "refused"


def _finite_setpoint(sp: Any) -> None:
    vals: dict[str, Any] = {k: getattr(sp, k) for k in ("q", "thrust", "rates", "p", "v", "a",
                                                        "yaw", "yawspeed")
                            if getattr(sp, k, None) is not None}
    flat = {k: (list(v) if isinstance(v, (tuple, list)) or hasattr(v, "tolist") else [v])
            for k, v in vals.items()}
    for k, xs in flat.items():
        for x in xs:
            if math.isinf(float(x)):
                raise Violation(f"the mock took a {sp.kind} setpoint with {k} infinite: {sp}")
    if sp.kind == "attitude" and not _all_finite(*sp.q, sp.thrust):
        raise Violation(f"the mock took a non-finite attitude setpoint: {sp}")
    if sp.kind in ("attitude", "rates") and not 0.0 <= float(sp.thrust) <= 1.0:
        raise Violation(f"the mock took a thrust outside 0..1: {sp}")


# ------------------------------------------------------------------ the envelope


@st.composite
def setpoint(draw: Any) -> Any:
    from ibsmc_offboard.flightcontrol import AttitudeSetpoint, PositionSetpoint

    f = _float()
    v3 = st.tuples(f, f, f)
    if draw(st.booleans()):
        q = draw(st.one_of(st.tuples(f, f, f, f), st.just((1.0, 0.0, 0.0, 0.0)),
                           st.tuples(st.floats(-1, 1), st.floats(-1, 1), st.floats(-1, 1),
                                     st.floats(-1, 1))))
        return AttitudeSetpoint(q, draw(f), NAN, NAN, NAN, NAN, (NAN, NAN, NAN), False,
                                (NAN, NAN, NAN), (NAN, NAN, NAN), NAN,
                                idle=draw(st.booleans()))
    return PositionSetpoint(draw(v3), draw(v3), draw(v3), draw(f))


def check_envelope(sp: Any) -> str:
    """A setpoint the check lets through is finite and inside the envelope."""
    from ibsmc_offboard.flightcontrol import (
        AttitudeSetpoint,
        Envelope,
        check_attitude_setpoint,
        check_position_setpoint,
        tilt_of_quat,
    )

    env = Envelope(geofence_radius_m=50.0, height_max_m=30.0)
    if isinstance(sp, AttitudeSetpoint):
        why = check_attitude_setpoint(sp, env)
        if why is None:
            n = math.sqrt(sum(c * c for c in sp.q_ned_frd))
            ok = (_all_finite(*sp.q_ned_frd, sp.thrust_norm) and abs(n - 1) <= 1e-3
                  and -1e-9 <= sp.thrust_norm <= 1.0 + 1e-9
                  and tilt_of_quat(sp.q_ned_frd) <= env.tilt_max_rad + math.radians(0.6))
            if not ok:
                raise Violation(f"attitude setpoint let through: {sp}")
    else:
        why = check_position_setpoint(sp, env)
        if why is None and not (_all_finite(*sp.p_ned, *sp.v_ned, *sp.a_ned, sp.yaw_rad)
                                and math.hypot(*sp.p_ned[:2]) <= 50.0):
            raise Violation(f"position setpoint let through: {sp}")
    return "refused" if why else "accepted"


SURFACES_B: list[Surface] = [
    Surface("cli", command_line(), check_cli),
    Surface("frames_client", frames(CLIENT_READS, VEHICLE), check_frames_client),
    Surface("frames_mock", frames(MOCK_READS, VEHICLE), check_frames_mock),
    Surface("envelope", setpoint(), check_envelope),
]
