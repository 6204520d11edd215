"""Time and identity that one frame cannot fake; replay windows closed across restarts.

* a sample whose vehicle time jumps ahead of what the arrival clock allows is held back
  until a second sample confirms it (as a jump back already was): one forged
  LOCAL_POSITION_NED stamped 2 s or 1000 s ahead never ends a flight;
* with a signing key, once the vehicle has been seen signing, state (mode, armed, the
  clock that tells a reboot) is taken from signed frames only: an unsigned HEARTBEAT with
  the vehicle's ids claiming POSCTL is counted, warned about and ignored;
* the signing timestamp is stored every 2 s and resumed 60 s past it, and no new stream
  may start at or below the resumed value: frames captured before a SIGKILL and replayed
  to the restarted mock are all refused.

Sans-I/O parts first; then real processes (mock instances 3-4 with ibsmc-fly, 36 alone).
"""

from __future__ import annotations

import signal
import threading
import time
from pathlib import Path
from typing import Any

import pytest
from _reactions import observe
from _relrig import LOCAL, RawClient, rel_mock
from flight_rig import (
    UdpProxy,
    finish,
    free_udp_port,
    hover_mission,
    mock,
    start_fly,
    summary,
    truth_modes,
)

from ibsmc_offboard.mavlink.codec import MavCodec
from ibsmc_offboard.mavlink.signing import (
    PERSIST_PERIOD,
    RESUME_MARGIN,
    SigningConfig,
    SigningState,
    Verdict,
    frame_signature_fields,
    write_signing_key,
)
from ibsmc_offboard.vehicle import FORWARD_TOLERANCE_S, VehicleState

KEY = bytes(range(7, 39))
POSCTL = 196608
OFFBOARD = 393216
SPEED = 5.0


def _vehicle_codec(key: bytes | None = None) -> MavCodec:
    return MavCodec(1, 1, signing=SigningConfig(key, link_id=0) if key else None)


def _rx(key: bytes | None = None, require: bool = True) -> MavCodec:
    return MavCodec(255, 190, signing=SigningConfig(key, link_id=1, require=require)
                    if key else None)


def _msg(rx: MavCodec, frame: bytes) -> Any:
    out = rx.decode(frame)
    assert len(out) == 1
    return out[0]


def _pos(tx: MavCodec, ms: int, x: float = 0.0) -> bytes:
    return tx.encode(tx.mav.local_position_ned_encode(ms, x, 0.0, -3.0, 0.0, 0.0, 0.0))


def _hb(tx: MavCodec, mode: int, armed: bool = True) -> bytes:
    return tx.encode(tx.mav.heartbeat_encode(2, 12, 1 | (128 if armed else 0), mode, 4))


def _stream(st: VehicleState, rx: MavCodec, tx: MavCodec, t0: float, ms0: int, n: int,
            *, rate: float = 1.0) -> tuple[float, int]:
    """n samples at 50 Hz of arrival time, vehicle clock at ``rate`` x."""
    t, ms = t0, ms0
    for _ in range(n):
        t += 0.02
        ms += int(20 * rate)
        assert st.update(_msg(rx, _pos(tx, ms)), t) is st.position is not None
    return t, ms


@pytest.mark.parametrize("rate", [1.0, 12.5])
@pytest.mark.parametrize("ahead_s", [2.0, 1000.0])
def test_one_sample_stamped_ahead_is_held_and_the_clock_goes_on(rate, ahead_s):
    tx, rx = _vehicle_codec(), _rx()
    st = VehicleState()
    assert st.update(_msg(rx, _hb(tx, OFFBOARD)), 0.0) is st.heartbeat is not None
    t, ms = _stream(st, rx, tx, 0.0, 10_000, 200, rate=rate)        # 4 s: rate measured
    assert st.clock_rate == pytest.approx(rate, rel=0.05)
    forged = _msg(rx, _pos(tx, ms + int(ahead_s * 1000), x=50.0))
    assert st.update(forged, t + 0.001) is None                    # held back
    assert st.position is not None and st.position.time_s == ms / 1000
    assert st.stats.ahead_held == 1
    t, ms = _stream(st, rx, tx, t, ms, 10, rate=rate)              # the genuine clock
    assert st.position.time_s == ms / 1000 and st.position.p_ned[0] == 0.0
    assert st.stats.clock_jumps == 0 and st.stats.reboots == 0


def test_a_jump_the_arrival_clock_explains_is_taken_at_once():
    """A link gap of 1.5 s: the vehicle time moved on as the arrival time did."""
    tx, rx = _vehicle_codec(), _rx()
    st = VehicleState()
    st.update(_msg(rx, _hb(tx, OFFBOARD)), 0.0)
    t, ms = _stream(st, rx, tx, 0.0, 10_000, 200)
    assert st.update(_msg(rx, _pos(tx, ms + 1500)), t + 1.5) is st.position is not None
    assert st.stats.ahead_held == 0


def test_a_real_jump_is_confirmed_by_the_second_sample():
    tx, rx = _vehicle_codec(), _rx()
    st = VehicleState()
    st.update(_msg(rx, _hb(tx, OFFBOARD)), 0.0)
    t, ms = _stream(st, rx, tx, 0.0, 10_000, 200)
    jump = ms + 5000
    assert st.update(_msg(rx, _pos(tx, jump)), t + 0.02) is None
    assert st.update(_msg(rx, _pos(tx, jump + 20)), t + 0.04) is st.position is not None
    assert st.stats.clock_jumps == 1 and st.position is not None
    assert st.position.time_s == (jump + 20) / 1000
    assert FORWARD_TOLERANCE_S < 0.8      # below ibsmc-fly's telemetry-gap rule


def test_with_a_key_an_unsigned_heartbeat_never_changes_the_mode():
    vehicle = _vehicle_codec(KEY)
    forger = _vehicle_codec()                         # the vehicle's ids, no key
    rx = _rx(KEY)
    st = VehicleState(signed_state=True)
    assert st.update(_msg(rx, _hb(vehicle, OFFBOARD)), 0.0) is st.heartbeat is not None
    assert st.seen_signing
    forged = _msg(rx, _hb(forger, POSCTL, armed=False))   # HEARTBEAT passes the codec
    assert not getattr(forged, "_signed", False)
    assert st.update(forged, 0.1) is None
    assert st.heartbeat is not None and st.heartbeat.custom_mode == OFFBOARD
    assert st.heartbeat.armed
    assert st.stats.unsigned_heartbeats == 1
    # without signing_state (no key) the same heartbeat is the vehicle's word
    plain = VehicleState()
    plain.update(_msg(_rx(), _hb(_vehicle_codec(), OFFBOARD)), 0.0)
    plain.update(_msg(_rx(), _hb(forger, POSCTL)), 0.1)
    assert plain.heartbeat is not None and plain.heartbeat.custom_mode == POSCTL


def test_with_signing_required_only_a_signed_heartbeat_pins_the_vehicle():
    """An unsigned PX4 heartbeat passes the codec (it is exempt), but it cannot choose
    which system ibsmc-fly flies: a forger heard first pins nothing."""
    vehicle, rx = _vehicle_codec(KEY), _rx(KEY)
    forger = MavCodec(77, 1)                          # another system, no key
    st = VehicleState(signed_state=True, pin_signed_only=True)
    assert st.update(_msg(rx, _hb(forger, OFFBOARD, armed=True)), 0.0) is None
    assert not st.pinned and st.stats.foreign == 1
    assert st.update(_msg(rx, _hb(vehicle, OFFBOARD, armed=False)), 0.1) is st.heartbeat is not None
    assert st.system_id == 1 and st.heartbeat is not None and not st.heartbeat.armed


def test_unsigned_state_is_ignored_even_when_unsigned_frames_are_accepted():
    """--no-signing-require: unsigned frames pass the codec; once the vehicle signs, no
    unsigned frame from its ids is state (a forged reboot clock included)."""
    vehicle, forger, rx = _vehicle_codec(KEY), _vehicle_codec(), _rx(KEY, require=False)
    st = VehicleState(signed_state=True)
    st.update(_msg(rx, _hb(vehicle, OFFBOARD)), 0.0)
    assert st.update(_msg(rx, _pos(vehicle, 60_000)), 0.01) is st.position is not None
    for i in range(3):                               # a clock back at 0: a "reboot"
        assert st.update(_msg(rx, _pos(forger, 10 + 20 * i)), 0.02 + 0.02 * i) is None
    assert st.stats.reboots == 0 and st.stats.unsigned_ignored == 3


def test_a_previous_run_s_frames_are_refused_after_a_crash(tmp_path):
    """ibsmc-fly's side (the same SigningState as the mock's links): run 1 accepts a
    peer's frames and dies without closing; run 2, from the same timestamp file, refuses
    every one of them replayed, and takes the peer's new frames once it has caught up."""
    store = tmp_path / "fly.ts"
    clock = [1.8e9]
    peer = SigningState(SigningConfig(KEY, link_id=4, clock=lambda: clock[0]))
    run1 = SigningState(SigningConfig(KEY, link_id=0, timestamp_store=store,
                                      clock=lambda: clock[0]))
    tx = MavCodec(1, 1)
    raw = tx.encode(tx.mav.heartbeat_encode(2, 12, 1, OFFBOARD, 4))
    captured = []
    for _ in range(300):                              # 30 s of frames at 10 Hz
        clock[0] += 0.1
        f = peer.sign(raw, 50)
        assert run1.check(f, 1, 1) == Verdict.ACCEPT_SIGNED
        run1.sign(raw, 50)                            # run 1 sends too (persists)
        captured.append(f)
    assert run1.store is not None
    run1.store.drain()           # the write in progress lands (ms); then the "SIGKILL"
    clock[0] += 1.35                                  # SIGKILL, restarted 1.35 s later
    run2 = SigningState(SigningConfig(KEY, link_id=0, timestamp_store=store,
                                      clock=lambda: clock[0]))
    assert run2.floor > max(frame_signature_fields(f)[1] for f in captured)
    assert run2.floor >= run1.timestamp + RESUME_MARGIN - PERSIST_PERIOD
    assert [run2.check(f, 1, 1) for f in captured] == [Verdict.PREVIOUS_RUN] * 300
    # the peer hears run 2's first frame and moves past it: its next frames are taken
    assert peer.check(run2.sign(raw, 50), 255, 190) == Verdict.ACCEPT_SIGNED
    assert run2.check(peer.sign(raw, 50), 1, 1) == Verdict.ACCEPT_SIGNED


# -------------------------------------------------------------------- real processes


class ForgeProxy(UdpProxy):
    """Forwards; once the vehicle is above ``height_m``, injects ``forge(m)``'s frames
    (as from the vehicle's address) after the triggering datagram, once."""

    def __init__(self, vehicle_side_port: int, client_port: int, height_m: float,
                 forge: Any) -> None:
        super().__init__(vehicle_side_port, client_port)
        self.height_m = height_m
        self.forge = forge
        self.sent = threading.Event()

    def on_telemetry(self, data: bytes) -> bool:
        ok = super().on_telemetry(data)
        if not self.sent.is_set():
            for m in self._codec.decode(data):
                if m.get_type() == "LOCAL_POSITION_NED" and -m.z > self.height_m:
                    self.b.sendto(data, self.client)      # the genuine one first
                    for f in self.forge(m):
                        self.b.sendto(f, self.client)
                    self.sent.set()
                    return False
        return ok


def _fly_forged(tmp_path: Path, inst: int, forge: Any, *args: str) -> tuple[int, str]:
    port = free_udp_port()
    # in lockstep: the flight is the controller's, not the loaded host's
    with mock(inst, tmp_path, speed=SPEED, extra=list(args), lockstep=True) as sim, \
            ForgeProxy(sim.client_port, port, 2.5, forge) as proxy:
        fly = start_fly(hover_mission(tmp_path, hold_s=3.0), port, tmp_path, *args)
        code, out, err = finish(fly)
        assert proxy.sent.is_set(), err
    return code, err


@pytest.mark.e2e
def test_forged_samples_stamped_ahead_never_end_a_flight(tmp_path: Path) -> None:
    inst = 3
    forger = MavCodec(inst + 1, 1)

    def forge(m: Any) -> list[bytes]:
        return [forger.encode(forger.mav.local_position_ned_encode(
            m.time_boot_ms + ahead_ms, 40.0, 0.0, -20.0, 0.0, 0.0, 0.0))
            for ahead_ms in (2000, 1_000_000)]

    code, err = _fly_forged(tmp_path, inst, forge)
    assert code == 0, err
    s = summary(tmp_path)
    assert s["landed"] and s["disarmed"]
    assert s["link"]["telemetry_ahead_held"] >= 2
    assert "telemetry gap" not in err and "Traceback" not in err
    observe("ahead", f"landed and disarmed (exit {code}); "
                     f"{s['link']['telemetry_ahead_held']} held; no telemetry gap")


@pytest.mark.e2e
def test_an_unsigned_forged_heartbeat_cannot_end_a_signed_flight(tmp_path: Path) -> None:
    inst = 4
    key = tmp_path / "vehicle.key"
    write_signing_key(key, KEY)
    forger = MavCodec(inst + 1, 1)                     # the vehicle's ids, unsigned

    def forge(m: Any) -> list[bytes]:
        return [forger.encode(forger.mav.heartbeat_encode(2, 12, 1 | 128, POSCTL, 4))
                for _ in range(3)]

    code, err = _fly_forged(tmp_path, inst, forge, "--signing-key", str(key))
    assert code == 0, err
    assert err.count("an unsigned HEARTBEAT with the vehicle's ids") == 1
    s = summary(tmp_path)
    assert s["landed"] and s["disarmed"]
    assert s["link"]["telemetry_unsigned_heartbeats"] == 3
    assert "left OFFBOARD" not in err
    assert "POSCTL" not in {m for _, m, _ in truth_modes(tmp_path, inst)}
    observe("unsigned_hb", f"landed and disarmed (exit {code}); "
                           f"{s['link']['telemetry_unsigned_heartbeats']} of 3 ignored, "
                           "warned once")


@pytest.mark.e2e
def test_frames_captured_before_a_sigkill_are_refused_by_the_restarted_mock(
        tmp_path: Path) -> None:
    """The mock is killed (SIGKILL: no clean shutdown) and restarted 0.5 s later with the
    same key; 200 signed commands captured from a client before the kill are replayed to
    it: not one is accepted. A genuine client, once it has heard the new run, is."""
    key = tmp_path / "vehicle.key"
    write_signing_key(key, KEY)
    cport = free_udp_port()
    captured: list[bytes] = []
    client: RawClient | None = None
    try:
        with rel_mock(tmp_path, 36, 5.0, "--signing-key", str(key),
                      client_port=cport, lockstep=False) as m:
            client = RawClient(cport, (LOCAL, m.offboard_port), sysid=205, key=KEY,
                               link_id=9)
            client.wait(lambda x: x.get_type() == "HEARTBEAT" and x._signed,
                        what="the vehicle's signed heartbeat")
            for i in range(200):
                f = client.codec.encode(client.mav.command_long_encode(
                    m.sysid, 1, 512, 0, 148, 0, 0, 0, 0, 0, 0))
                captured.append(f)
                client.send_bytes(f)
                if i % 20 == 0:
                    client.poll(0.01)
            m.ctl.wait(lambda s: s["acted"].get("205", {}).get("command", 0) >= 200,
                       what="the 200 genuine commands acted on")
            m.proc.proc.send_signal(signal.SIGKILL)     # this test's own mock, by handle
            m.proc.proc.wait(10)
        time.sleep(0.5)
        with rel_mock(tmp_path, 36, 5.0, "--signing-key", str(key),
                      client_port=cport, lockstep=False) as m2:
            client.remote = (LOCAL, m2.offboard_port)     # its new (free) port
            for f in captured:
                client.send_bytes(f)
            st = m2.ctl.wait(lambda s: s["links"]["offboard"]["codec"]["previous_run"]
                             + s["links"]["offboard"]["codec"]["replayed"] >= 200,
                             what="the 200 replays refused")
            assert st["acted"].get("205") is None                # none acted on
            assert st["links"]["offboard"]["codec"]["previous_run"] == 200
            # the genuine client: it hears the new run's signed heartbeat, moves past it
            client.wait(lambda x: x.get_type() == "HEARTBEAT" and x._signed,
                        what="the new run's heartbeat")
            assert client.command(m2.sysid, 512, 148) == 0
            observe("replay_restart", "0 of 200 replays acted on (200 counted "
                                      "previous_run); the genuine client answered")
    finally:
        if client is not None:
            client.close()


def test_a_first_run_takes_a_peer_frame_signed_just_before_it_started(tmp_path):
    """No stored timestamp (a first run): a peer's frame signed a moment before this
    process started, waiting in its socket, is a new stream, not a previous run's."""
    clock = [1.8e9]
    peer = SigningState(SigningConfig(KEY, link_id=4, clock=lambda: clock[0]))
    tx = MavCodec(1, 1)
    raw = tx.encode(tx.mav.heartbeat_encode(2, 12, 1, OFFBOARD, 4))
    early = peer.sign(raw, 50)
    clock[0] += 0.05                                  # the client starts 50 ms later
    first = SigningState(SigningConfig(KEY, link_id=0, timestamp_store=tmp_path / "new.ts",
                                       clock=lambda: clock[0]))
    assert first.floor == 0
    assert first.check(early, 1, 1) == Verdict.ACCEPT_SIGNED
