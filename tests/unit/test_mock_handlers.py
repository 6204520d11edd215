"""The mock's MAVLink handlers in process: real encoded frames through the real codec.

PX4's type_mask rules for SET_ATTITUDE_TARGET and SET_POSITION_TARGET_* (PX4 mavlink_receiver.cpp),
targets, rejection of non-finite and out-of-range setpoints, COMMAND_INT, PARAM_SET.
No sockets: a recording stand-in for the transport link collects what the mock sends.
"""

from __future__ import annotations

import math
import struct
from typing import Any

import pytest
from pymavlink.generator import mavcrc

from ibsmc_offboard.mavlink.codec import MavCodec, mavlink2
from sitl_mock.config import SimConfig
from sitl_mock.endpoints import MavEndpoint
from sitl_mock.px4_defs import PX4Mode
from sitl_mock.sim import Simulator

NAN = float("nan")


class RecordingLink:
    def __init__(self) -> None:
        self.sent: list[bytes] = []

    def send(self, data: bytes) -> None:
        self.sent.append(data)


class Harness:
    def __init__(self, **cfg: Any) -> None:
        self.sim = Simulator(SimConfig(gps_noise=False, **cfg))
        self.link = RecordingLink()
        self.ep = MavEndpoint("offboard", self.link, MavCodec(1, 1), {}, None,  # type: ignore[arg-type]
                              self.sim.streams.link_rng("offboard"), datagram=True, forwarding=True)
        self.sim.endpoints.append(self.ep)
        self.client = MavCodec(250, 190)
        self.v = self.sim.vehicle

    def feed(self, msg: Any) -> None:
        self.sim.on_data(self.ep, self.client.encode(msg))

    def feed_raw(self, frame: bytes) -> None:
        self.sim.on_data(self.ep, frame)

    def replies(self) -> list[Any]:
        out = []
        dec = MavCodec(250, 190)
        for data in self.link.sent:
            out += dec.decode(data, datagram=True)
        self.link.sent.clear()
        return out

    def run(self, seconds: float) -> None:
        for _ in range(int(round(seconds / self.v.dt))):
            self.v.step()

    @property
    def m(self) -> Any:
        return self.client.mav


def flying_offboard(h: Harness) -> None:
    h.run(3.5)
    c = h.v.commander
    h.feed(h.m.set_attitude_target_encode(0, 1, 1, 7, (1, 0, 0, 0), 0, 0, 0, 0.5))
    assert c.request_mode(PX4Mode.OFFBOARD, h.v.t)
    assert c.arm(h.v.t).result == 0


def test_attitude_setpoints_count_as_signal_but_act_only_in_offboard() -> None:
    h = Harness()
    h.run(3.5)
    h.feed(h.m.set_attitude_target_encode(0, 1, 1, 7, (1, 0, 0, 0), 0, 0, 0, 0.9))
    assert h.v.commander.offboard_available(h.v.t)
    assert h.v.ob_sp is None and h.v.thrust_sp == 0.0        # not in OFFBOARD: not used
    assert h.v.commander.request_mode(PX4Mode.OFFBOARD, h.v.t)
    h.feed(h.m.set_attitude_target_encode(0, 1, 1, 7, (2, 0, 0, 0), 0, 0, 0, 0.9))
    assert h.v.ob_sp is not None and h.v.ob_sp.kind == "attitude"
    assert h.v.att_q_sp == (1.0, 0.0, 0.0, 0.0)              # normalised as PX4 does later
    assert h.v.thrust_sp == pytest.approx(0.9)


def test_attitude_type_mask_bits() -> None:
    h = Harness()
    flying_offboard(h)
    v = h.v
    h.feed(h.m.set_attitude_target_encode(0, 1, 1, 7 | 64, (1, 0, 0, 0), 0, 0, 0, 0.9))
    assert v.thrust_sp == 0.0                                 # throttle ignore: zero thrust
    h.feed(h.m.set_attitude_target_encode(0, 1, 1, 3, (1, 0, 0, 0), 0, 0, 0.7, 0.6))
    assert v.yawrate_ff == pytest.approx(0.7)                 # yaw rate kept as feed-forward
    h.feed(h.m.set_attitude_target_encode(0, 1, 1, 128 | 4, (1, 0, 0, 0), 0.1, -0.2, 0.3,
                                          0.55))
    assert v.control == "rates"
    assert v.rate_sp_ob[:2] == pytest.approx((0.1, -0.2)) and math.isnan(v.rate_sp_ob[2])
    assert v.thrust_sp == pytest.approx(0.55)
    n = h.v.commander.offboard.t
    h.run(0.05)
    h.feed(h.m.set_attitude_target_encode(0, 1, 1, 128 | 1 | 2, (1, 0, 0, 0), 0, 0, 0, 0.5))
    assert h.v.commander.offboard.t == n                      # nothing usable: no signal


def _with_thrust_body(codec: MavCodec, tb: tuple[float, float, float]) -> bytes:
    """SET_ATTITUDE_TARGET with the thrust_body extension (absent from this pymavlink)."""
    msg = codec.mav.set_attitude_target_encode(0, 1, 1, 32 | 7, (1, 0, 0, 0), 0, 0, 0, 0.0)
    raw = codec.encode(msg)
    payload = raw[10:10 + raw[1]].ljust(39, b"\0") + struct.pack("<3f", *tb)
    hdr = bytearray(raw[:10])
    hdr[1] = len(payload)
    crc = mavcrc.x25crc(bytes(hdr[1:]) + payload)
    crc.accumulate(bytes([mavlink2.MAVLink_set_attitude_target_message.crc_extra]))
    return bytes(hdr) + payload + struct.pack("<H", crc.crc)


def test_thrust_body_sets_the_collective_from_its_z() -> None:
    h = Harness()
    flying_offboard(h)
    h.feed_raw(_with_thrust_body(h.client, (0.3, 0.0, -0.62)))
    assert h.v.thrust_sp == pytest.approx(0.62)               # thrust_body[2] = -thrust


@pytest.mark.parametrize("q, thrust, mask, rates", [
    ((NAN, 0, 0, 0), 0.5, 7, (0, 0, 0)),
    ((0, 0, 0, 0), 0.5, 7, (0, 0, 0)),
    ((9, 0, 0, 0), 0.5, 7, (0, 0, 0)),
    ((1, 0, 0, 0), math.inf, 7, (0, 0, 0)),
    ((1, 0, 0, 0), 1.5, 7, (0, 0, 0)),
    ((1, 0, 0, 0), 0.5, 128, (80.0, 0, 0)),
    ((1, 0, 0, 0), 0.5, 3, (0, 0, math.inf)),
])
def test_bad_attitude_setpoints_are_rejected(q: tuple[float, ...], thrust: float, mask: int,
                                             rates: tuple[float, ...]) -> None:
    h = Harness()
    h.run(1.0)
    h.feed(h.m.set_attitude_target_encode(0, 1, 1, mask, q, *rates, thrust))
    assert h.sim.stats.rejected_setpoints == 1
    assert not h.v.commander.offboard_available(h.v.t)        # and they are no signal


def test_a_nan_rate_without_its_ignore_bit_is_no_correction_as_in_px4() -> None:
    h = Harness()
    flying_offboard(h)
    h.feed(h.m.set_attitude_target_encode(0, 1, 1, 128, (1, 0, 0, 0), NAN, 0.1, 0, 0.5))
    assert h.sim.stats.rejected_setpoints == 0
    assert math.isnan(h.v.rate_sp_ob[0]) and h.v.rate_sp_ob[1] == pytest.approx(0.1)


def test_position_target_masks_frames_and_limits() -> None:
    h = Harness()
    flying_offboard(h)
    v = h.v
    m = h.m
    # position + yaw (2552): velocity/acceleration NaN
    h.feed(m.set_position_target_local_ned_encode(0, 1, 1, 1, 2552, 1, 2, -3, 9, 9, 9,
                                                  9, 9, 9, 0.5, 9))
    sp = v.ob_sp
    assert sp is not None and sp.kind == "trajectory"
    assert sp.p == (1.0, 2.0, -3.0) and all(math.isnan(x) for x in (*sp.v, *sp.a))
    assert sp.yaw == 0.5 and math.isnan(sp.yawspeed)
    # BODY_NED velocity is rotated by the yaw only; position is always ignored
    yaw = v.yaw_estimate()
    h.feed(m.set_position_target_local_ned_encode(0, 1, 1, 8, 0b110111000111, 5, 5, 5,
                                                  1.0, 0.0, -0.5, 0, 0, 0, 0, 0))
    sp = v.ob_sp
    assert sp is not None and all(math.isnan(x) for x in sp.p)
    assert sp.v == pytest.approx((math.cos(yaw), math.sin(yaw), -0.5))
    rejected = h.sim.stats.rejected_setpoints
    for frame, mask, x in ((12, 2552, 1.0), (1, 2552, 2e4), (1, 512 | 2048, 1.0),
                           (1, 0b111111111, 1.0), (1, 2552 | 2, 1.0)):
        h.feed(m.set_position_target_local_ned_encode(0, 1, 1, frame, mask, x, 0, -3, 0, 0, 0,
                                                      0, 0, 0, 0, 0))
    # LOCAL_FRD unsupported, |x| > 1e4, FORCE_SET with acceleration, nothing set, x without y
    assert h.sim.stats.rejected_setpoints == rejected + 5


def test_global_setpoint_is_projected_about_the_origin() -> None:
    h = Harness()
    flying_offboard(h)
    s = h.v.sensors
    lat, lon, alt = s.local_to_global((10.0, -4.0, -6.0))
    h.feed(h.m.set_position_target_global_int_encode(0, 1, 1, 5, 0b110111111000,
                                                      int(round(lat * 1e7)),
                                                      int(round(lon * 1e7)), alt, 0, 0, 0,
                                                      0, 0, 0, 0, 0))
    sp = h.v.ob_sp
    assert sp is not None
    assert sp.p == pytest.approx((10.0, -4.0, -6.0), abs=0.02)   # 1e-7 deg ~ 1 cm


def test_targets_and_component_rules() -> None:
    h = Harness()
    h.run(1.0)
    h.feed(h.m.command_long_encode(2, 1, 512, 0, 148, 0, 0, 0, 0, 0, 0))   # another system
    h.feed(h.m.command_long_encode(1, 5, 512, 0, 148, 0, 0, 0, 0, 0, 0))   # another comp
    assert not [r for r in h.replies() if r.get_type() == "COMMAND_ACK"]
    h.feed(h.m.command_long_encode(0, 0, 520, 0, 1, 0, 0, 0, 0, 0, 0))     # broadcast ok
    kinds = [r.get_type() for r in h.replies()]
    assert "AUTOPILOT_VERSION" in kinds and "COMMAND_ACK" in kinds
    h.feed(h.m.set_attitude_target_encode(0, 3, 1, 7, (1, 0, 0, 0), 0, 0, 0, 0.5))
    assert not h.v.commander.offboard_available(h.v.t)       # setpoint for system 3


def test_command_int_and_ack_addressing() -> None:
    h = Harness()
    h.run(1.0)
    h.feed(h.m.command_int_encode(1, 1, 0, 176, 0, 0, 1, 3, 0, 0, 0, 0, 0))
    acks = [r for r in h.replies() if r.get_type() == "COMMAND_ACK"]
    assert len(acks) == 1 and acks[0].command == 176 and acks[0].result == 0
    assert (acks[0].target_system, acks[0].target_component) == (250, 190)
    assert h.v.commander.nav_state == PX4Mode.POSCTL


def test_param_set_changes_the_controller() -> None:
    h = Harness()
    h.feed(h.m.param_set_encode(1, 1, b"MPC_XY_P", 1.5, 9))
    values = [r for r in h.replies() if r.get_type() == "PARAM_VALUE"]
    assert values and values[0].param_value == pytest.approx(1.5)
    assert h.v.pos.params.xy_p == pytest.approx(1.5)
    h.feed(h.m.param_set_encode(1, 1, b"MC_ROLL_P", 4.0, 9))
    assert h.v.att.gain[0] == pytest.approx(4.0)
    assert [r.param_id for r in h.replies()] == ["MC_ROLL_P"]
    h.feed(h.m.param_set_encode(1, 1, b"NOT_A_PARAM", 4.0, 9))
    assert not h.replies()


def test_takeoff_below_the_minimum_is_raised_with_px4s_warning() -> None:
    """takeoff.cpp: 5 m AMSL (below the 30 m home) becomes MIS_TAKEOFF_ALT above the
    vehicle, with PX4's critical warning; it climbs there and holds."""
    h = Harness()
    h.run(3.5)
    c = h.v.commander
    assert c.arm(h.v.t).result == 0
    h.feed(h.m.command_long_encode(1, 1, 22, 0, 0, 0, 0, NAN, NAN, NAN, 5.0))
    acks = [r for r in h.replies() if r.get_type() == "COMMAND_ACK"]
    assert acks and acks[0].result == 0
    h.run(0.2)
    assert (2, "Using minimum takeoff altitude: 2.50 m") in [(s, x) for _, s, x in
                                                              c.statustexts]
    z0 = h.v.sensors.out.p[2]
    h.run(8.0)
    assert "Takeoff detected" in [x for _, _, x in c.statustexts]
    assert c.nav_state == PX4Mode.AUTO_LOITER          # done: Hold at the target
    assert h.v.sensors.out.p[2] == pytest.approx(z0 - 2.5, abs=0.4)
    # armed in the air, no mission: Mission mode is refused with PX4's words
    n = len(c.statustexts)
    h.feed(h.m.command_long_encode(1, 1, 176, 0, 1, 4, 4, 0, 0, 0, 0))
    acks = [r for r in h.replies() if r.get_type() == "COMMAND_ACK"]
    assert acks and acks[-1].result == 1                # TEMPORARILY_REJECTED
    assert [x for _, _, x in list(c.statustexts)[n:]] == [
        "Switching to Mission is currently not available"]
    assert c.nav_state == PX4Mode.AUTO_LOITER


def test_mission_start_and_set_mission_current_commands() -> None:
    """MAV_CMD_MISSION_START (Commander.cpp) and MAV_CMD_DO_SET_MISSION_CURRENT
    (navigator_main.cpp), after an upload through the mission protocol."""
    h = Harness()
    h.run(3.5)
    c = h.v.commander
    h.feed(h.m.command_long_encode(1, 1, 300, 0, 0, 0, 0, 0, 0, 0, 0))
    assert [r.result for r in h.replies() if r.get_type() == "COMMAND_ACK"] == [2]
    assert (2, "Mission start denied! No valid mission") in [(s, x) for _, s, x in
                                                              c.statustexts]
    lat, lon = 24.9683056, 121.1903333
    items = [h.m.mission_item_int_encode(1, 1, k, 6, cmd, 0, 1, 0, 0, 0, NAN,
                                         int(lat * 1e7), int((lon + 1e-4 * k) * 1e7), 4.0, 0)
             for k, cmd in enumerate((22, 16, 16))]
    h.feed(h.m.mission_count_encode(1, 1, 3, 0))
    for _ in range(3):
        req = [r for r in h.replies() if r.get_type().startswith("MISSION_REQUEST")]
        assert len(req) == 1
        h.feed(items[req[0].seq])
    assert [r.type for r in h.replies() if r.get_type() == "MISSION_ACK"] == [0]
    h.feed(h.m.command_long_encode(1, 1, 224, 0, 2, 0, 0, 0, 0, 0, 0))
    h.feed(h.m.command_long_encode(1, 1, 224, 0, 7, 0, 0, 0, 0, 0, 0))
    assert [r.result for r in h.replies() if r.get_type() == "COMMAND_ACK"] == [0, 2]
    assert h.v.missions.current_seq == 2
    h.feed(h.m.command_long_encode(1, 1, 300, 0, 0, 0, 0, 0, 0, 0, 0))
    assert [r.result for r in h.replies() if r.get_type() == "COMMAND_ACK"] == [0]
    assert c.armed and c.nav_state == PX4Mode.AUTO_MISSION
    assert h.v.missions.current_seq == 0
    assert "Armed by mission start" in [x for _, _, x in c.statustexts]
