"""The mock's honest clock (:mod:`sitl_mock.clock`): pacing that gives way instead of
catching up, inputs read before every step, and lockstep with a stamping client.

The rules are tested directly; the process tests stop the mock with SIGSTOP (a host that
starves it) while a client keeps sending, and fly ``ibsmc-fly`` in lockstep beside two
CPU-bound processes, judging only what the mock reports in vehicle time.
"""

from __future__ import annotations

import contextlib
import os
import signal
import subprocess
import sys
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import pytest
from _relrig import LOCAL, RawClient, rel_mock

from bench.campaign import lockstep_held
from sitl_mock.clock import (
    HELLO_TS1,
    MAX_CATCH_UP_S,
    TICK_MAX_S,
    Lockstep,
    LockstepConfig,
    Pacer,
)

ROOT = Path(__file__).resolve().parents[2]

# ------------------------------------------------------------------------ pacing


def test_pacer_without_a_ceiling_never_waits() -> None:
    p = Pacer(0.0, now=100.0, t=0.0)
    assert p.wait_s(50.0, 100.0) == 0.0 and p.slips == 0


def test_pacer_waits_for_the_wall_clock_when_ahead() -> None:
    p = Pacer(5.0, now=100.0, t=0.0)
    # the step ending at vehicle 1.0 s is due 0.2 s of wall after the anchor
    assert p.wait_s(1.0, 100.1) == pytest.approx(0.1)
    assert p.slips == 0


def test_pacer_catches_up_a_little_and_gives_way_beyond() -> None:
    p = Pacer(5.0, now=100.0, t=0.0)
    # 10 ms of vehicle time behind: caught up (no wait, no slip)
    assert p.wait_s(1.0, 100.2 + 0.01 / 5.0) == 0.0 and p.slips == 0
    # 1 s of wall behind (5 s of vehicle time): the clock gives way, nothing is run in a burst
    assert p.wait_s(1.0, 101.2) == 0.0
    assert p.slips == 1 and p.yielded_s == pytest.approx(5.0)
    # the anchor moved: the next step is due one step later on the wall clock, not at once
    assert p.wait_s(1.002, 101.2) == pytest.approx(0.002 / 5.0)
    assert MAX_CATCH_UP_S <= 0.05       # at most a control period of vehicle time


def test_pacer_hold_restarts_from_a_lockstep_wait() -> None:
    p = Pacer(1.0, now=0.0, t=0.0)
    p.hold(now=10.0, t=0.5)                       # vehicle time stood at 0.5 s for 9.5 s
    assert p.wait_s(0.502, 10.0) == pytest.approx(0.002) and p.slips == 0


# ---------------------------------------------------------------------- lockstep


def test_lockstep_waits_at_t0_and_engages_on_the_answered_hello() -> None:
    ls = Lockstep(LockstepConfig(delay_s=0.01), link="offboard")
    assert ls.waiting and ls.holds("offboard") and not ls.holds("gcs")
    ls.hold("offboard", "heartbeat", now=1.0)
    assert ls.answer("offboard", 12345, 0.0) is None       # not the hello's ts1
    # a ground station's MAVSDK answers the hello too: it does not take the clock
    assert ls.answer("gcs", HELLO_TS1, 0.0) is None and ls.waiting
    got = ls.answer("offboard", HELLO_TS1, 0.0)
    assert got == (0.01, ["heartbeat"]) and ls.engaged and ls.link == "offboard"
    assert ls.stats.engaged == 1


def _engaged(delay_s: float = 0.01) -> Lockstep:
    ls = Lockstep(LockstepConfig(delay_s=delay_s))
    ls.answer("offboard", HELLO_TS1, 0.0)
    return ls


def test_a_tick_gates_at_its_delivery_until_answered() -> None:
    ls = _engaged()
    ls.note_tick(20_000_000, 0.020, 0.025)          # sent at 20 ms, delivered at 25 ms
    assert not ls.gate(0.020) and ls.gate(0.025)
    assert ls.answer("offboard", 20_000_000, 0.025) == (pytest.approx(0.035), [])
    assert not ls.gate(0.025) and ls.stats.answered == 1


def test_messages_act_together_at_the_tick_their_answer_names() -> None:
    """What the client sent before an answer acts at the answered tick's delivery + the
    delay, in its order, however late the answer came in vehicle time."""
    ls = _engaged()
    ls.note_tick(20_000_000, 0.02, 0.02)
    ls.note_tick(40_000_000, 0.04, 0.04)
    for m in ("setpoint", "command"):
        ls.hold("offboard", m, now=0.0)
    assert ls.answer("offboard", 20_000_000, 0.04) == (pytest.approx(0.04), ["setpoint",
                                                                            "command"])
    ls.hold("offboard", "setpoint 2", now=0.0)
    # an answer to the later tick answers the earlier ones too
    assert ls.answer("offboard", 40_000_000, 0.04) == (pytest.approx(0.05), ["setpoint 2"])


def test_a_stale_or_foreign_answer_is_no_boundary() -> None:
    ls = _engaged()
    ls.note_tick(20_000_000, 0.02, 0.02)
    assert ls.answer("offboard", 10_000_000, 0.02) is None      # answers no pending tick
    assert ls.answer("gcs", 20_000_000, 0.02) is None           # another link
    assert ls.gate(0.02) and ls.stats.stale == 1


def test_a_lost_tick_is_not_waited_for_and_ticks_come_at_least_every_tick_max() -> None:
    ls = _engaged()
    assert ls.tick_due(0.0)
    ls.note_tick(1, 0.0, None)                 # lost on the way (the link model)
    assert not ls.gate(1.0) and not ls.tick_due(TICK_MAX_S / 2) and ls.tick_due(TICK_MAX_S)


def test_release_serves_what_was_held_and_is_for_good() -> None:
    ls = _engaged()
    ls.note_tick(20_000_000, 0.02, 0.02)
    ls.hold("offboard", "setpoint", now=0.0)
    assert ls.release("no answer", 0.02) == [("offboard", ["setpoint"])]
    assert ls.free and not ls.engaged and not ls.gate(0.02) and not ls.holds("offboard")
    assert ls.answer("offboard", HELLO_TS1, 0.02) is None and ls.release("again", 0.02) == []
    assert ls.stats.released == {"no answer": 1}


def test_a_reboot_forgets_the_old_boots_ticks_and_stays_engaged() -> None:
    ls = _engaged()
    ls.note_tick(20_000_000, 0.02, 0.02)
    ls.reset()
    assert ls.engaged and not ls.gate(0.02) and ls.tick_due(0.0)


def _setpoint(c: RawClient, sysid: int, thrust: float, stamp_ms: int = 0) -> None:
    c.send(c.mav.set_attitude_target_encode(stamp_ms, sysid, 1, 0b0000_0111,
                                            [1.0, 0.0, 0.0, 0.0], 0.0, 0.0, 0.0, thrust))


@pytest.mark.e2e
def test_a_starved_mock_slows_its_clock_and_acts_on_the_newest_setpoint(
        tmp_path: Path) -> None:
    """SIGSTOP the mock for 0.6 s (a host that gives it no CPU) while a client sends 60
    setpoints: on waking, vehicle time does not race ahead (the clock gives way), the 60
    are read before the next step and only the newest acts (the rest are superseded), and
    no setpoint waited more than a step of vehicle time for its use."""
    with rel_mock(tmp_path, 30, 5.0, lockstep=False) as mock:
        c = RawClient(mock.client_port, (LOCAL, mock.offboard_port))
        try:
            c.wait(lambda m: m.get_type() == "HEARTBEAT", 10)
            st0 = mock.ctl.status()
            os.kill(mock.proc.proc.pid, signal.SIGSTOP)
            try:
                for k in range(60):
                    _setpoint(c, mock.sysid, 0.01 * (k % 50))
                    time.sleep(0.01)
            finally:
                os.kill(mock.proc.proc.pid, signal.SIGCONT)
            wall_woke = time.monotonic()
            # the control port may answer on waking before the run loop's next step (its
            # own task): ask again until vehicle time has moved past the first answer, so
            # at least one step after the wake has been taken
            first = mock.ctl.status()
            st = first
            while st["t"] <= first["t"] and time.monotonic() - wall_woke < 5.0:
                time.sleep(0.02)
                st = mock.ctl.status()
            wall_asked = time.monotonic() - wall_woke
        finally:
            c.close()
    clock = st["clock"]
    acted = st["acted"].get("250", {}).get("setpoint", 0)
    assert acted == 60, st["acted"]
    assert clock["setpoints_superseded"] >= 50, clock
    assert clock["gave_way"] >= 1 and clock["yielded_s"] >= 2.0, clock   # 0.6 s x 5
    # one count of the clock giving way, the clock's: no stats counter that stays 0
    assert "slips" not in st["stats"], st["stats"]
    assert clock["input_age_max_s"] <= 0.01, clock
    # vehicle time across the stall: what the wall clock allowed outside it, not 3 s
    ran = st["t"] - st0["t"]
    assert ran <= (0.6 + 0.3 + wall_asked) * 5.0 and st["clock"]["rtf"] < 5.0


HOGS = 2


@contextlib.contextmanager
def cpu_hogs(n: int) -> Iterator[list[subprocess.Popen[bytes]]]:
    """``n`` CPU-bound processes beside the test (a shared CI runner)."""
    procs = [subprocess.Popen([sys.executable, "-c", "while True: pass"]) for _ in range(n)]
    try:
        yield procs
    finally:
        for p in procs:
            p.kill()
            p.wait()


def _short_flight(mission: Path, out: Path, seed: int) -> tuple[dict[str, Any], bytes, bytes]:
    from ibsmc_offboard.simflight import run_flight

    res = run_flight(mission, out, speed=0.0, lockstep=True, seed=seed, quiet=True,
                     timeout_s=240.0)
    assert res["exit_code"] == 0, (res.get("reason"), res["mock_clock"])
    paths = res["paths"]
    return res, Path(paths["truth"]).read_bytes(), Path(paths["log"]).read_bytes()


@pytest.mark.e2e
def test_one_seed_one_flight_idle_and_beside_two_cpu_hogs(tmp_path: Path) -> None:
    """A short mission with one seed in lockstep, flat out (--speed 0), flown on the idle
    machine and beside two CPU-bound processes: the mock's truth and ibsmc-fly's flight
    log are the same bytes (GPS noise on: any shift of a noise stream or of a command's
    vehicle time shows). Another seed flies other bytes (the comparison can fail)."""
    from flight_rig import hover_mission

    mission = hover_mission(tmp_path, hold_s=2.0)     # one file: its path is in the log
    runs = {}
    for name, hogs, seed in (("idle", 0, 7), ("loaded", HOGS, 7), ("other seed", 0, 8)):
        with cpu_hogs(hogs):
            res, truth, log = _short_flight(mission, tmp_path / name.replace(" ", "_"), seed)
        assert lockstep_held(res["mock_clock"]), res["mock_clock"]
        runs[name] = (truth, log)
        print(f"\n[{name}] truth {len(truth)} B, log {len(log)} B; mock: {res['mock_clock']}")
    assert runs["idle"][0] == runs["loaded"][0], "truth differs"
    assert runs["idle"][1] == runs["loaded"][1], "flight log differs"
    assert runs["idle"][0] != runs["other seed"][0] and runs["idle"][1] != runs["other seed"][1]


def test_a_client_that_does_not_answer_the_hello_gets_a_free_running_mock(
        tmp_path: Path) -> None:
    """A pymavlink client on a lockstep mock: it hears the hello (a HEARTBEAT at t = 0),
    speaks, never answers, and the mock free-runs after --lockstep-grace, saying why."""
    with rel_mock(tmp_path, 31, 20.0, "--lockstep-grace", "0.5") as mock:
        c = RawClient(mock.client_port, (LOCAL, mock.offboard_port))
        try:
            hb = c.wait(lambda m: m.get_type() == "HEARTBEAT", 10)
            assert hb is not None
            c.send(c.mav.heartbeat_encode(6, 8, 0, 0, 4))
            st = mock.ctl.wait(lambda s: s["t"] > 1.0, timeout_s=10, what="free-running")
        finally:
            c.close()
        log = mock.proc.stderr()
    lock = st["clock"]["lockstep"]
    assert lock["free"] and not lock["engaged"] and lock["hellos"] >= 1, lock
    assert any("does not answer" in why for why in lock["released"]), lock
    # it had waited at t = 0 until then
    assert "t=0.00 lockstep released (offboard client does not answer" in log, log




def test_release_then_silence_ends_the_lockstep_mock() -> None:
    """Lockstep.orphaned: only once released, and only after orphan_s of wall with no
    datagram since the release or the last one heard (0: never)."""
    ls = Lockstep(LockstepConfig(orphan_s=2.0))
    ls.heard_wall = 100.0
    assert not ls.orphaned(1000.0)                 # engaged or waiting: never
    ls.release("no answer", 5.0)
    ls.released_wall = 101.0
    assert not ls.orphaned(102.9) and ls.orphaned(103.0)
    ls.heard_wall = 103.0                          # a client spoke after the release
    assert not ls.orphaned(104.9) and ls.orphaned(105.0)
    never = Lockstep(LockstepConfig(orphan_s=0.0))
    never.release("no answer", 5.0)
    assert not never.orphaned(1e9)


@pytest.mark.e2e
def test_a_lockstep_mock_whose_client_vanished_ends(tmp_path: Path) -> None:
    """A real mock at --speed 0 in lockstep; a client engages it (answers the hello and
    a few ticks), then vanishes (its socket closed, as a killed ibsmc-fly's): the mock is
    released after --lockstep-grace, hears nothing more, and ends after
    --lockstep-orphan with exit 7 and its reason, instead of free-running for ever. The
    30 s bound is a liveness check on a real process (grace 1 s + orphan 2 s), not a
    speed judgement."""
    with rel_mock(tmp_path, 32, 0.0, "--lockstep-grace", "1",
                  "--lockstep-orphan", "2") as mock:
        c = RawClient(mock.client_port, (LOCAL, mock.offboard_port))
        try:
            c.wait(lambda m: m.get_type() == "TIMESYNC" and m.tc1 == 0
                   and m.ts1 == HELLO_TS1, 10, "the hello")
            c.send(c.mav.timesync_encode(1, HELLO_TS1))            # engaged
            answered = 0
            end = time.monotonic() + 20.0
            while answered < 5 and time.monotonic() < end:
                for m in c.poll():
                    if m.get_type() == "TIMESYNC" and m.tc1 == 0 and m.ts1 > 0:
                        c.send(c.mav.timesync_encode(1, m.ts1))
                        answered += 1
            assert answered == 5, answered
        finally:
            c.close()                                    # the client is gone
        proc = mock.proc.proc
        try:
            code = proc.wait(30.0)
        except subprocess.TimeoutExpired:
            code = None
        log = mock.proc.stderr()
        assert code == 7, f"the mock still ran 30 s after its client vanished: {log[-800:]}"
    assert "lockstep released (no answer within 1 s)" in log, log
    assert "the lockstep client is gone, ending (--lockstep-orphan)" in log, log
    assert "ibsmc-sim: stopped at t=" in log, log       # the closing line as ever
