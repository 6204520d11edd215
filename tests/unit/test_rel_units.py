"""The pure pieces of issue 6: the estimate guard, telemetry plausibility, the summary in
constant memory, raw-frame signing for relays, the mock's SETUP_SIGNING rules and its
shared timestamp, and the UDP peer lock. Fast; no processes."""

from __future__ import annotations

import asyncio
import math
import socket
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from ibsmc_offboard.estimate import EstimateGuard, GuardConfig, plausible
from ibsmc_offboard.flightlog import ErrorStats, SummaryAccumulator, summarize
from ibsmc_offboard.mavlink.codec import MavCodec
from ibsmc_offboard.mavlink.framing import sign_raw, split_frames, strip_signature
from ibsmc_offboard.mavlink.signing import (
    PERSIST_PERIOD,
    RESUME_MARGIN,
    SigningConfig,
    SigningState,
    frame_signature_fields,
    unix_to_signing_timestamp,
)
from ibsmc_offboard.mavlink.transport import open_link
from ibsmc_offboard.vehicle import Telemetry, VehicleState
from sitl_mock.signing import VehicleSigning

KEY = bytes(range(1, 33))
NOW = 1_750_000_000.0


# ------------------------------------------------------------------ estimate guard


def _hover(guard: EstimateGuard, t0: float, n: int, p: tuple[float, float, float],
           counter: int = 0, dt: float = 0.02) -> list[bool]:
    return [guard.update(t0 + i * dt, p, (0.0, 0.0, 0.0), counter).use for i in range(n)]


def test_a_persistent_step_is_one_reset_re_based_not_chased() -> None:
    g = EstimateGuard()
    assert all(_hover(g, 0.0, 10, (1.0, 2.0, -3.0)))
    first = g.update(0.2, (11.0, -4.0, -3.0), (0.0, 0.0, 0.0), 0)
    assert not first.use and first.step is None           # held: not flown toward
    second = g.update(0.22, (11.0, -4.0, -3.0), (0.0, 0.0, 0.0), 0)
    assert second.use and second.step == pytest.approx((10.0, -6.0, 0.0))
    assert g.offset == pytest.approx((10.0, -6.0, 0.0))
    assert g.corrected((11.0, -4.0, -3.0)) == pytest.approx((1.0, 2.0, -3.0))
    assert g.resets == 1 and all(_hover(g, 0.24, 5, (11.0, -4.0, -3.0)))


def test_a_reset_counter_change_confirms_a_step_at_once() -> None:
    g = EstimateGuard()
    _hover(g, 0.0, 5, (0.0, 0.0, -2.0))
    r = g.update(0.1, (2.0, -1.0, -2.0), (0.0, 0.0, 0.0), 1)
    assert r.use and r.step == pytest.approx((2.0, -1.0, 0.0)) and r.why == "reset_counter"


def test_a_stray_sample_is_dropped_and_motion_is_not_a_reset() -> None:
    g = EstimateGuard()
    _hover(g, 0.0, 5, (0.0, 0.0, -2.0))
    assert not g.update(0.1, (40.0, 0.0, -2.0), (0.0, 0.0, 0.0), 0).use
    back = g.update(0.12, (0.0, 0.0, -2.0), (0.0, 0.0, 0.0), 0)
    assert back.use and back.step is None and g.outliers == 1 and g.offset == (0.0, 0.0, 0.0)
    # flying at 5 m/s, and a 0.5 s telemetry gap while flying: prediction, not a step
    v = (5.0, 0.0, 0.0)
    for i in range(20):
        assert g.update(0.2 + 0.02 * i, (0.02 * 5 * i, 0.0, -2.0), v, 0).use
    assert g.update(0.58 + 0.5, (0.02 * 5 * 19 + 2.5, 0.0, -2.0), v, 0).use
    assert g.resets == 0
    assert not g.update(2.0, (1e5, 0.0, 0.0), v, 0).use and g.implausible == 1


def test_an_estimate_that_keeps_jumping_is_declared_unusable() -> None:
    g = EstimateGuard(GuardConfig(max_hold_s=0.3))
    _hover(g, 0.0, 5, (0.0, 0.0, -2.0))
    results = [g.update(0.1 + 0.02 * i, (10.0 * (-1) ** i * (i + 1), 0.0, -2.0),
                        (0.0, 0.0, 0.0), 0) for i in range(30)]
    assert not any(r.use for r in results)
    assert any(r.failed for r in results)


@settings(max_examples=60, deadline=None)
@given(step=st.tuples(*[st.floats(-50, 50)] * 3), v=st.tuples(*[st.floats(-8, 8)] * 3),
       seed=st.integers(0, 2**16))
def test_any_step_is_re_based_exactly_once_and_the_corrected_track_is_continuous(
        step: tuple[float, float, float], v: tuple[float, float, float], seed: int) -> None:
    """Property: flying straight at v with 2 cm of noise, a reset of any size above the
    tolerance yields one reset whose offset equals the step (to the noise), and the
    corrected track never jumps by more than the tolerance."""
    if math.dist(step, (0, 0, 0)) < 1.0:
        return
    rng = np.random.default_rng(seed)
    g = EstimateGuard()
    dt = 0.02
    last = None
    for i in range(60):
        t = i * dt
        p = [v[k] * t + 0.02 * float(rng.standard_normal()) for k in range(3)]
        if i >= 30:
            p = [p[k] + step[k] for k in range(3)]
        r = g.update(t, (p[0], p[1], p[2]), v, 0)
        if r.use:
            c = g.corrected((p[0], p[1], p[2]))
            if last is not None:
                expect = [last[1][k] + v[k] * (t - last[0]) for k in range(3)]
                assert math.dist(c, expect) <= 0.3
            last = (t, c)
    assert g.resets == 1
    assert math.dist(g.offset, step) < 0.2


def test_plausibility_ranges() -> None:
    assert plausible((1e4, 0.0, 0.0), (100.0, 0.0, 0.0))
    assert not plausible((1e4 + 1, 0.0, 0.0), (0.0, 0.0, 0.0))
    assert not plausible((0.0, 0.0, 0.0), (0.0, 0.0, -101.0))
    assert not plausible((math.nan, 0.0, 0.0), (0.0, 0.0, 0.0))


def test_vehicle_state_refuses_what_no_px4_sends() -> None:
    c = MavCodec(1, 1)
    rx = MavCodec(255, 190)
    s = VehicleState()
    m = c.mav

    def up(msg: object, t: float) -> Telemetry | None:
        return s.update(rx.decode(c.encode(msg))[0], t)

    assert up(m.heartbeat_encode(2, 12, 129, 6 << 16, 4), 0.0) is s.heartbeat is not None
    # an invalid custom mode (main mode 200) is refused: it would look like a takeover
    assert up(m.heartbeat_encode(2, 12, 129, 200 << 16, 4), 0.1) is None
    assert s.heartbeat is not None and s.heartbeat.custom_mode == 6 << 16
    assert up(m.local_position_ned_encode(10, 3e38, 0, 0, 0, 0, 0), 0.2) is None
    assert up(m.local_position_ned_encode(11, 1.0, 2.0, -3.0, 0, 0, 0), 0.3) \
        is s.position is not None
    assert up(m.attitude_quaternion_encode(12, 1, 0, 0, 0, 99.0, 0, 0, (0, 0, 0, 0)),
              0.4) is None
    up(m.sys_status_encode(0, 0, 0, 0, 12000, 100, 127, 0, 0, 0, 0, 0, 0), 0.5)
    assert s.battery is not None and math.isnan(s.battery.remaining_pct)
    assert s.stats.implausible == 4


# ------------------------------------------------------------------ summary


def test_the_summary_accumulator_equals_the_list_version() -> None:
    rng = np.random.default_rng(6)
    rows: list[dict[str, Any]] = []
    for i in range(500):
        rows.append({"time_s": i * 0.02, "phase": ["preflight", "takeoff", "track", "hold",
                                                   "land", "landed"][i // 90],
                     "north_d_m": float(rng.normal()), "east_d_m": float(rng.normal()),
                     "down_d_m": -2.0, "north_m": float(rng.normal()),
                     "east_m": float(rng.normal()), "down_m": float(rng.normal()) - 2.0,
                     "roll_rad": 0.1 * float(rng.normal()),
                     "pitch_rad": 0.1 * float(rng.normal()),
                     "thrust_sp_norm": float(rng.random()), "thrust_sp_n": float(rng.random()),
                     "saturated": int(rng.random() < 0.1), "controller": "ibsmc"})
    acc = SummaryAccumulator()
    for r in rows:
        acc.add(r)
    assert acc.result() == summarize(rows) and len(acc) == 500
    errs = [(r["north_d_m"] - r["north_m"], r["east_d_m"] - r["east_m"],
             r["down_d_m"] - r["down_m"]) for r in rows if r["phase"] == "track"]
    assert acc.result().tracking == ErrorStats.of(errs)


# ------------------------------------------------------------------ relay signing


def test_relay_signing_and_stripping_round_trip() -> None:
    plain = MavCodec(245, 190)
    frames = [plain.encode(plain.mav.heartbeat_encode(6, 8, 0, 0, 4)),
              plain.encode(plain.mav.command_long_encode(1, 1, 176, 0, 1, 4, 3, 0, 0, 0, 0))]
    data = b"".join(frames) + b"\xfd\x05"            # and a fragment
    assert list(split_frames(data)) == frames
    state = SigningState(SigningConfig(KEY, link_id=1, clock=lambda: NOW))
    signed = [sign_raw(state, f) for f in frames]
    assert all(s is not None for s in signed)
    rx = MavCodec(1, 1, signing=SigningConfig(KEY, require=True, clock=lambda: NOW))
    got = [m for s in signed for m in rx.decode(s or b"")]
    assert [m.get_type() for m in got] == ["HEARTBEAT", "COMMAND_LONG"]
    assert all(m._signed for m in got)
    stripped = [strip_signature(bytes(m.get_msgbuf())) for m in got]
    assert stripped == frames                         # byte for byte the unsigned frame
    v1 = plain.mav.heartbeat_encode(6, 8, 0, 0, 4).pack(plain.mav, force_mavlink1=True)
    assert sign_raw(state, v1) is None and strip_signature(v1) == v1


# ------------------------------------------------------------------ mock signing


def test_vehicle_signing_setup_rules(tmp_path: Path) -> None:
    key_file = tmp_path / "k.bin"
    vs = VehicleSigning(key_file, clock=lambda: NOW)
    assert not vs.enabled and vs.config_for("offboard") is None
    kw = {"target_system": 1, "target_component": 1, "own_system": 1, "initial_timestamp": 5}
    assert not vs.setup(key=KEY, signed=False, armed=True, **kw).applied
    assert not vs.setup(key=bytes(32), signed=False, armed=False, **kw).applied
    assert not vs.setup(key=KEY, signed=False, armed=False,
                        **{**kw, "target_system": 7}).applied
    assert vs.setup(key=KEY, signed=False, armed=False, **kw).applied    # first time
    assert key_file.read_text().strip() == KEY.hex()
    cfg = vs.config_for("gcs")
    assert cfg is not None and cfg.link_id == 1 and cfg.require
    other = bytes(range(50, 82))
    assert not vs.setup(key=other, signed=False, armed=False, **kw).applied
    assert vs.setup(key=other, signed=True, armed=False, **kw).applied
    off = {**kw, "initial_timestamp": 0}
    assert vs.setup(key=bytes(32), signed=True, armed=False, **off).applied
    assert not vs.enabled and not key_file.exists()
    assert vs.setups_applied == 3 and vs.setups_refused == 4
    assert KEY.hex() not in vs.describe() and "signing off" in vs.describe()


def test_vehicle_signing_keeps_every_link_above_the_persisted_timestamp(
        tmp_path: Path) -> None:
    clock = [NOW]
    key_file = tmp_path / "k.bin"
    key_file.write_text(KEY.hex())
    vs = VehicleSigning(key_file, clock=lambda: clock[0])
    states = {}
    for name in ("offboard", "gcs"):
        cfg = vs.config_for(name)
        assert cfg is not None
        states[name] = SigningState(cfg)
        vs.attach(name, states[name])
    codec = MavCodec(1, 1)
    frame = codec.encode(codec.mav.heartbeat_encode(2, 12, 0, 0, 4))
    used = 0
    for i in range(200):
        clock[0] = NOW + 0.6 * i            # two minutes of clock
        s = states["offboard" if i % 2 else "gcs"]
        used = max(used, frame_signature_fields(s.sign(frame, 50))[1])
        vs.sync()
    assert vs.store is not None
    vs.store.drain()                            # the background write in progress lands
    stored = int((tmp_path / "k.bin.ibsmc-sim.ts").read_text())
    assert used < stored + PERSIST_PERIOD + 60_000    # stored every 2 s (+ one step)
    assert used < stored + RESUME_MARGIN        # a restart (stored + 60 s) is above all
    clock[0] = 0.0                              # restart with the clock at 1970
    vs2 = VehicleSigning(key_file, clock=lambda: clock[0])
    assert vs2.timestamp >= used
    assert unix_to_signing_timestamp(0.0) == 0


# ------------------------------------------------------------------ peer lock


def test_a_locked_udp_listener_ignores_strangers() -> None:
    async def main() -> None:
        link = await open_link("udp://127.0.0.1:0")
        assert link.local_address is not None
        port = link.local_address[1]
        vehicle = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        stranger = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        try:
            vehicle.sendto(b"v1", ("127.0.0.1", port))
            assert await asyncio.wait_for(link.recv(), 2) == b"v1"
            link.lock_peer()                                   # type: ignore[attr-defined]
            for _ in range(5):
                stranger.sendto(b"s", ("127.0.0.1", port))
            vehicle.sendto(b"v2", ("127.0.0.1", port))
            assert await asyncio.wait_for(link.recv(), 2) == b"v2"
            assert link.stats.foreign_in == 5
            link.send(b"reply")
            vehicle.settimeout(2)
            assert vehicle.recv(100) == b"reply"           # still to the vehicle
        finally:
            vehicle.close()
            stranger.close()
            await link.close()

    asyncio.run(main())


# ------------------------------------------------------------------ vehicle texts


def test_vehicle_texts_are_rate_limited_so_a_flood_cannot_block_the_loop() -> None:
    from ibsmc_offboard.flight import Flight, FlightConfig
    from ibsmc_offboard.mission import load_mission
    from ibsmc_offboard.params import CONFIG_DIR, load_airframe, load_gains

    root = Path(__file__).resolve().parents[2]
    cfg = FlightConfig(mission=root / "missions" / "hover.yaml")
    said: list[str] = []

    class _Link:
        datagram = True

        def send(self, data: bytes) -> None:
            pass

    flight = Flight(cfg, _Link(), load_mission(cfg.mission),  # type: ignore[arg-type]
                    load_airframe(CONFIG_DIR / "airframe_x.yaml"),
                    load_gains(CONFIG_DIR / "gains_flight.yaml"), report=said.append)
    for i in range(1000):
        flight._vehicle_says("SETUP_SIGNING rejected: x" if i % 2 else f"text {i}", i * 1e-4)
    assert len(said) == 5 and flight.texts_suppressed == 995
    flight._vehicle_says("later", 2.0)
    assert said[-1] == "vehicle says: later"


# ------------------------------------------------------------------ backlog rule


def test_the_backlog_rule_counts_only_queued_position_samples() -> None:
    """On a real UDP link: datagrams of attitude and status waiting in the inbox are no
    newer position to control on (PX4 sends one message a datagram, so one often waits
    right behind a LOCAL_POSITION_NED); a queued LOCAL_POSITION_NED is. The flight's
    count (``FlightBase._newer_positions``) reads the queue and leaves it whole."""
    from types import SimpleNamespace

    from ibsmc_offboard.flight.base import FlightBase
    from ibsmc_offboard.mavlink.codec import MavCodec

    async def main() -> None:
        link = await open_link("udp://127.0.0.1:0")
        assert link.local_address is not None
        port = link.local_address[1]
        c = MavCodec(1, 1)
        vehicle = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        flight = SimpleNamespace(link=link)
        try:
            assert FlightBase._newer_positions(flight) == 0     # type: ignore[arg-type]
            for msg in (c.mav.attitude_encode(1, 0, 0, 0, 0, 0, 0),
                        c.mav.sys_status_encode(0, 0, 0, 0, 12000, -1, -1, 0, 0, 0, 0, 0, 0)):
                vehicle.sendto(c.encode(msg), ("127.0.0.1", port))
            for _ in range(100):
                if link.backlog == 2:
                    break
                await asyncio.sleep(0.01)
            assert link.backlog == 2
            assert FlightBase._newer_positions(flight) == 0     # type: ignore[arg-type]
            vehicle.sendto(c.encode(c.mav.local_position_ned_encode(2, 1, 2, 3, 0, 0, 0)),
                           ("127.0.0.1", port))
            for _ in range(100):
                if link.backlog == 3:
                    break
                await asyncio.sleep(0.01)
            assert FlightBase._newer_positions(flight) == 1     # type: ignore[arg-type]
            assert link.backlog == 3                            # a look, not a read
        finally:
            vehicle.close()
            await link.close()

    asyncio.run(main())
