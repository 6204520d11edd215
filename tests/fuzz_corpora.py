"""Fuzz corpora of docs/reliability.md A1-A5, seeded and pure: frames to throw at a link.

Two directions: ``toward="vehicle"`` (what a hostile or broken sender puts on the mock's
ports: setpoints, commands, parameters, mode and key changes) and ``toward="client"``
(what a corrupted radio link delivers to ``ibsmc-fly``: position, attitude, heartbeat,
acks). Each corpus item is one datagram holding one fuzzed frame (``truncated`` items may
carry a valid, harmless HEARTBEAT behind the cut, to check that decoding resumes).

Corpora (:data:`CORPORA`):

* ``random``        random bytes (1-300, start markers sprinkled in);
* ``bitflip``       a valid frame with 1-3 bits flipped (the CRC must catch it);
* ``truncated``     a valid frame cut short (A3);
* ``bad_crc``       a valid frame with a wrong checksum;
* ``poison``        a valid CRC on a handled message whose values are NaN, infinite, huge
                    or out of range (A4/A5): a setpoint with a NaN quaternion, |x| 1e30,
                    thrust 3; a command whose key parameter is NaN; a PARAM_SET to NaN;
                    an invalid PX4 custom mode; a count beyond its array;
* ``wrong_target``  a valid frame with sensible values but addressed to another system or
                    component, or (toward the client) sent by another system;
* ``unknown_id``    a frame with a random 24-bit message id the dialect does not know.

Every frame a fuzzer builds itself carries the sender ids :data:`FUZZ_SYSID` /
:data:`FUZZ_COMPID` (toward the client: the vehicle's own ids, since that is what a
corrupted link delivers), so whatever the receiver does with them can be counted. None of
them may be acted on: the base frames that are corrupted *would* be acted on if delivered
intact (a mode change, an arming command, a setpoint), so a corruption that slipped
through would show.
"""

from __future__ import annotations

import math
import struct
from collections.abc import Callable
from typing import Any

import numpy as np

from ibsmc_offboard.flight import ONBOARD_COMPONENT_ID
from ibsmc_offboard.mavlink.codec import MavCodec, mavlink2

CORPORA = ("random", "bitflip", "truncated", "bad_crc", "poison", "wrong_target", "unknown_id")
FUZZ_SYSID = 66
FUZZ_COMPID = 66
#: the component ibsmc-fly sends as (``--identity onboard``, the default: the vehicle's
#: own system id, MAV_COMP_ID_ONBOARD_COMPUTER); its system id is the vehicle's, so an ack
#: toward the client is addressed to ``(vehicle_sysid, CLIENT_COMPID)``
#: (:meth:`FrameFactory.client_ids`)
CLIENT_COMPID = ONBOARD_COMPONENT_ID

NAN = float("nan")
INF = float("inf")
#: values no sane setpoint or estimate holds (float32-representable, so they survive)
POISON = (NAN, INF, -INF, 1e30, -1e30, 3.0e38, 1e5, -1e5)
#: non-finite only: where NaN/Inf is the only wrong value PX4 would refuse
NON_FINITE = (NAN, INF, -INF)

Builder = Callable[[Any, np.random.Generator], Any]


def _pick(rng: np.random.Generator, values: tuple[float, ...]) -> float:
    return float(values[int(rng.integers(len(values)))])


class FrameFactory:
    """Valid frames of both directions, encoded by a codec with the given sender ids."""

    def __init__(self, vehicle_sysid: int, toward: str, rng: np.random.Generator,
                 fuzz_sysid: int = FUZZ_SYSID) -> None:
        if toward not in ("vehicle", "client"):
            raise ValueError(toward)
        self.vehicle = vehicle_sysid
        self.toward = toward
        self.rng = rng
        if toward == "vehicle":
            self.codec = MavCodec(fuzz_sysid, FUZZ_COMPID)
        else:
            self.codec = MavCodec(vehicle_sysid, 1)
        self.other = MavCodec(42, 1)          # another system on the link
        self.m = self.codec.mav

    def client_ids(self) -> tuple[int, int]:
        """(system, component) ibsmc-fly sends as, so an ack toward it is its own: the
        vehicle's system id and the onboard computer's component (onboard identity)."""
        return self.vehicle, CLIENT_COMPID

    def encode(self, msg: Any, *, v1: bool = False, codec: MavCodec | None = None) -> bytes:
        c = codec or self.codec
        if v1:
            data: bytes = msg.pack(c.mav, force_mavlink1=True)
            c.mav.seq = (c.mav.seq + 1) % 256
            return data
        return c.encode(msg)

    # ---------------------------------------------------------------- vehicle-bound

    def vehicle_base(self, target: int, tcomp: int = 1) -> list[Any]:
        """Frames the vehicle would act on if they arrived intact."""
        m = self.m
        rng = self.rng
        z = float(-1.0 - 2.0 * rng.random())
        return [
            m.set_attitude_target_encode(0, target, tcomp, 7, [1.0, 0.0, 0.0, 0.0],
                                         0.0, 0.0, 0.0, 0.4 + 0.2 * float(rng.random())),
            m.set_position_target_local_ned_encode(0, target, tcomp, 1, 2552,
                                                   float(rng.normal()), float(rng.normal()),
                                                   z, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0),
            m.command_long_encode(target, tcomp, 176, 0, 1, 4, 3, 0, 0, 0, 0),   # Hold
            m.command_long_encode(target, tcomp, 400, 0, 1, 0, 0, 0, 0, 0, 0),   # arm
            m.command_long_encode(target, tcomp, 21, 0, 0, 0, 0, 0, 0, 0, 0),    # land
            m.command_int_encode(target, tcomp, 0, 176, 0, 0, 1, 4, 6, 0, 0, 0, 0.0),
            m.set_mode_encode(target, 1, (4 << 16) | (3 << 24)),
            m.param_set_encode(target, tcomp, b"COM_OF_LOSS_T", 5.0, 9),
            m.manual_control_encode(target, 300, -200, 500, 100, 0),
            m.setup_signing_encode(target, tcomp, list(rng.integers(0, 256, 32).tolist()),
                                   1),
        ]

    def vehicle_poison(self) -> Any:
        """A valid-CRC frame for the vehicle whose values must be refused."""
        m, rng, t = self.m, self.rng, self.vehicle
        k = int(rng.integers(9))
        if k == 0:      # attitude setpoint: bad quaternion or thrust
            q = [1.0, 0.0, 0.0, 0.0]
            thrust = 0.5
            if rng.random() < 0.5:
                q[int(rng.integers(4))] = _pick(rng, POISON)
            else:
                thrust = _pick(rng, (NAN, INF, -INF, 1e30, 3.0, -2.0, 1.5))
            return m.set_attitude_target_encode(0, t, 1, 7, q, 0.0, 0.0, 0.0, thrust)
        if k == 1:      # body rates (type_mask 128: attitude ignored) out of range
            r = [0.1, 0.1, 0.1]
            r[int(rng.integers(3))] = _pick(rng, POISON[1:] + (60.0, -60.0))
            return m.set_attitude_target_encode(0, t, 1, 128, [1.0, 0.0, 0.0, 0.0],
                                                r[0], r[1], r[2], 0.5)
        if k == 2:      # local NED setpoint: something infinite or huge
            vals = [0.0, 0.0, -2.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0]
            i = int(rng.integers(11))
            vals[i] = _pick(rng, (INF, -INF, 1e30, -1e30, 3.0e38, 1e5, -1e5))
            return m.set_position_target_local_ned_encode(0, t, 1, 1, 0, *vals)
        if k == 3:      # local NED: x without y, all NaN, or an unsupported frame
            choice = int(rng.integers(3))
            if choice == 0:
                return m.set_position_target_local_ned_encode(0, t, 1, 1, 0, 1.0, NAN, -2.0,
                                                              *([NAN] * 6), 0.0, 0.0)
            if choice == 1:
                return m.set_position_target_local_ned_encode(0, t, 1, 1, 0, *([NAN] * 9),
                                                              NAN, NAN)
            return m.set_position_target_local_ned_encode(0, t, 1, 7, 2552, 0.0, 0.0, -2.0,
                                                          *([0.0] * 8))
        if k == 4:      # global setpoint with an infinite altitude / velocity
            alt = _pick(rng, (INF, -INF, 1e30))
            return m.set_position_target_global_int_encode(0, t, 1, 5, 0, 249683056,
                                                           1211903333, alt, 0.0, 0.0, 0.0,
                                                           0.0, 0.0, 0.0, 0.0, 0.0)
        if k == 5:      # a command whose key parameter is not a number
            cmd = int(rng.choice([400, 176, 511, 512]))
            p = [1.0, 4.0, 3.0, 0.0, 0.0, 0.0, 0.0]
            p[int(rng.integers(3)) if cmd == 176 else 0] = _pick(rng, NON_FINITE)
            return m.command_long_encode(t, 1, cmd, 0, *p)
        if k == 6:      # PARAM_SET to NaN or infinity
            name = [b"COM_OF_LOSS_T", b"MPC_THR_HOVER", b"COM_OBL_RC_ACT", b"MC_ROLL_P"][
                int(rng.integers(4))]
            return m.param_set_encode(t, 1, name, _pick(rng, NON_FINITE), 9)
        if k == 7:      # sticks beyond full deflection
            axes = [0, 0, 500, 0]
            axes[int(rng.integers(4))] = int(rng.choice([32767, -32768, 1001, -1001]))
            return m.manual_control_encode(t, *axes, 0)
        # SET_MODE to a custom mode PX4 does not have
        return m.set_mode_encode(t, 1, int(rng.integers(200, 255)) << 16)

    # ----------------------------------------------------------------- client-bound

    def client_base(self) -> list[Any]:
        """Vehicle telemetry as ibsmc-fly receives it (plausible values)."""
        m, rng = self.m, self.rng
        tb = int(rng.integers(10_000, 100_000))
        off = 6 << 16                     # PX4 custom_mode OFFBOARD (main mode 6)
        return [
            m.heartbeat_encode(2, 12, 129 | 8 | 16, off, 4),
            m.local_position_ned_encode(tb, float(rng.normal()), float(rng.normal()),
                                        -2.0, 0.0, 0.0, 0.0),
            m.attitude_quaternion_encode(tb, 1.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0,
                                         (0.0, 0.0, 0.0, 0.0)),
            m.odometry_encode(tb * 1000, 1, 1, 0.0, 0.0, -2.0, [1.0, 0.0, 0.0, 0.0],
                              0.0, 0.0, 0.0, 0.0, 0.0, 0.0, [NAN] * 21, [NAN] * 21, 0, 1, 0),
            m.extended_sys_state_encode(0, 2),
            m.command_ack_encode(176, 0, 0, 0, *self.client_ids()),
            m.battery_status_encode(0, 0, 1, 32767, [4000, 4000, 4000] + [65535] * 7,
                                    500, 100, 100, 80, 0, 1),
            m.statustext_encode(4, b"Failsafe activated", 0, 0),
        ]

    def client_poison(self) -> Any:
        m, rng = self.m, self.rng
        tb = int(rng.integers(10_000, 100_000))
        k = int(rng.integers(6))
        if k == 0:
            vals = [0.0, 0.0, -2.0, 0.0, 0.0, 0.0]
            vals[int(rng.integers(6))] = _pick(rng, POISON)
            return m.local_position_ned_encode(tb, *vals)
        if k == 1:
            q = [1.0, 0.0, 0.0, 0.0]
            q[int(rng.integers(4))] = _pick(rng, POISON)
            return m.attitude_quaternion_encode(tb, *q, 0.0, 0.0, 0.0, (0.0, 0.0, 0.0, 0.0))
        if k == 2:
            p = [0.0, 0.0, -2.0]
            p[int(rng.integers(3))] = _pick(rng, POISON)
            return m.odometry_encode(tb * 1000, 1, 1, *p, [1.0, 0.0, 0.0, 0.0], 0.0, 0.0, 0.0,
                                     0.0, 0.0, 0.0, [NAN] * 21, [NAN] * 21, 0, 1, 0)
        if k == 3:      # a heartbeat with a custom mode PX4 does not have
            return m.heartbeat_encode(2, 12, 129 | 8 | 16, int(rng.integers(200, 255)) << 16, 4)
        if k == 4:      # a battery reading beyond any range
            return m.battery_status_encode(0, 0, 1, 32767, [65535] * 10, -1, -1, -1,
                                           int(rng.choice([-100, 127, 101])), 0, 1)
        return m.command_ack_encode(int(rng.integers(0, 65535)), int(rng.integers(10, 255)),
                                    0, 0, *self.client_ids())

    def client_wrong_target(self) -> Any:
        """Sensible frames from another system, or acks addressed to another client."""
        rng = self.rng
        if rng.random() < 0.3:
            return ("self", self.m.command_ack_encode(176, 0, 0, 0, 77, 190))
        o = self.other.mav
        tb = int(rng.integers(10_000, 100_000))
        choices = [
            o.heartbeat_encode(2, 12, 129 | 16, (3 << 16) | (0 << 24), 4),  # POSCTL
            o.local_position_ned_encode(tb, 50.0, -40.0, -10.0, 5.0, 0.0, 0.0),
            o.attitude_quaternion_encode(tb, 0.7071, 0.7071, 0.0, 0.0, 0.0, 0.0, 0.0,
                                         (0.0, 0.0, 0.0, 0.0)),
            o.extended_sys_state_encode(0, 1),
        ]
        return ("other", choices[int(rng.integers(len(choices)))])


# ------------------------------------------------------------------------- corpora


def _flip(frame: bytes, rng: np.random.Generator) -> bytes:
    b = bytearray(frame)
    n = int(rng.integers(1, 4))
    bits = rng.choice(len(b) * 8, size=n, replace=False)
    for bit in bits:
        b[int(bit) // 8] ^= 1 << (int(bit) % 8)
    return bytes(b)


def _wrong_crc(frame: bytes, rng: np.random.Generator) -> bytes:
    crc = struct.unpack("<H", frame[-2:])[0]
    bad = (crc + int(rng.integers(1, 65535))) % 65536
    return frame[:-2] + struct.pack("<H", bad)


def _unknown_frame(rng: np.random.Generator, sysid: int, compid: int) -> bytes:
    known = mavlink2.mavlink_map
    while True:
        msgid = int(rng.integers(0, 1 << 24))
        if msgid not in known:
            break
    n = int(rng.integers(0, 80))
    payload = rng.integers(0, 256, n).astype(np.uint8).tobytes()
    header = bytes((0xFD, n, 0, 0, int(rng.integers(256)), sysid, compid,
                    msgid & 0xFF, (msgid >> 8) & 0xFF, msgid >> 16))
    return header + payload + rng.integers(0, 256, 2).astype(np.uint8).tobytes()


def corpus(name: str, n: int, *, vehicle_sysid: int, toward: str = "vehicle",
           seed: int = 0, fuzz_sysid: int = FUZZ_SYSID) -> list[bytes]:
    """``n`` datagrams of corpus ``name`` (see the module docstring), deterministic;
    ``fuzz_sysid`` is the sender id of the frames built toward the vehicle."""
    if name not in CORPORA:
        raise ValueError(f"unknown corpus {name!r} ({', '.join(CORPORA)})")
    rng = np.random.default_rng([seed, CORPORA.index(name), 0 if toward == "vehicle" else 1])
    f = FrameFactory(vehicle_sysid, toward, rng, fuzz_sysid)
    # a gimbal's heartbeat (type 26) from another component: nobody acts on it
    harmless = MavCodec(fuzz_sysid if toward == "vehicle" else vehicle_sysid, 154)
    out: list[bytes] = []
    check = MavCodec(vehicle_sysid, 1)

    def corrupt(data: bytes) -> bool:
        """True if no frame in ``data`` survived (but the harmless heartbeat): a cut can
        happen to end where the appended frame's first byte equals the lost CRC byte."""
        return all(m.get_srcComponent() == 154 for m in check.decode(data, datagram=True))

    def base() -> bytes:
        msgs = f.vehicle_base(vehicle_sysid) if toward == "vehicle" else f.client_base()
        msg = msgs[int(rng.integers(len(msgs)))]
        v1 = msg.id < 256 and rng.random() < 0.15
        return f.encode(msg, v1=v1)

    while len(out) < n:
        if name in ("random", "bitflip", "truncated", "bad_crc") and out \
                and not corrupt(out[-1]):
            out.pop()             # not corrupt after all: draw another
        if name == "random":
            k = int(rng.integers(1, 301))
            data = bytearray(rng.integers(0, 256, k).astype(np.uint8).tobytes())
            for _ in range(int(rng.integers(0, 4))):
                data[int(rng.integers(k))] = int(rng.choice([0xFD, 0xFE]))
            out.append(bytes(data))
        elif name == "bitflip":
            frame = base()
            flipped = _flip(frame, rng)
            out.append(flipped if flipped != frame else _wrong_crc(frame, rng))
        elif name == "truncated":
            frame = base()
            cut = frame[:int(rng.integers(1, len(frame)))]
            if rng.random() < 0.5:     # decoding must resume on this one (A3)
                cut += harmless.encode(harmless.mav.heartbeat_encode(26, 8, 0, 0, 4))
            out.append(cut)
        elif name == "bad_crc":
            out.append(_wrong_crc(base(), rng))
        elif name == "poison":
            msg = f.vehicle_poison() if toward == "vehicle" else f.client_poison()
            out.append(f.encode(msg))
        elif name == "wrong_target":
            if toward == "vehicle":
                other = int(rng.integers(2, 255))
                if other == vehicle_sysid:
                    other += 1
                tcomp = 1
                if rng.random() < 0.3:      # right system, wrong component
                    other, tcomp = vehicle_sysid, int(rng.integers(2, 256))
                msgs = f.vehicle_base(other, tcomp)
                if tcomp != 1:      # only messages that name a component can miss it
                    msgs = [x for x in msgs if "target_component" in x.get_fieldnames()]
                msg = msgs[int(rng.integers(len(msgs)))]
                out.append(f.encode(msg, v1=msg.id < 256 and rng.random() < 0.15))
            else:
                who, msg = f.client_wrong_target()
                out.append(f.encode(msg, codec=None if who == "self" else f.other))
        else:
            sysid, compid = (fuzz_sysid, FUZZ_COMPID) if toward == "vehicle" \
                else (vehicle_sysid, 1)
            out.append(_unknown_frame(rng, sysid, compid))
    if name in ("random", "bitflip", "truncated", "bad_crc") and not corrupt(out[-1]):
        out[-1] = out[0]
    return out


def all_finite(msg: Any) -> bool:
    """True if every float field of a decoded message is finite (arrays included)."""
    for name in msg.get_fieldnames():
        v = getattr(msg, name)
        vals = v if isinstance(v, (list, tuple)) else [v]
        for x in vals:
            if isinstance(x, float) and not math.isfinite(x):
                return False
    return True
