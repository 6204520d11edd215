"""The mock's honest clock (:mod:`sitl_mock.clock`): pacing that gives way instead of
catching up, inputs read before every step, and lockstep with a stamping client.

The rules are tested directly; the process tests stop the mock with SIGSTOP (a host that
starves it) while a client keeps sending, and fly ``ibsmc-fly`` in lockstep beside two
CPU-bound processes, judging only what the mock reports in vehicle time.
"""

from __future__ import annotations

import contextlib
import math
import os
import signal
import subprocess
import sys
import time
from collections.abc import Iterator
from pathlib import Path

import pytest
from _relrig import LOCAL, RawClient, rel_mock

from sitl_mock.clock import MAX_CATCH_UP_S, Lockstep, LockstepConfig, Pacer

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


def test_lockstep_engages_only_on_an_answer_to_a_sample_it_sent() -> None:
    ls = Lockstep(LockstepConfig(delay_s=0.01, grace_s=2.0))
    ls.note_sample("offboard", 1000, 1.0)
    assert not ls.engaged and not ls.gate(5.0)    # nobody stamps yet: free-running
    assert ls.answer("offboard", 0, 1.0) is None             # MAVSDK: time_boot_ms 0
    assert ls.answer("offboard", 999, 1.0) is None           # not a sample of ours
    assert ls.answer("gcs", 1000, 1.0) is None               # another link's stamp
    assert not ls.engaged
    assert ls.answer("offboard", 1000, 1.003) == pytest.approx(1.01)
    assert ls.engaged and ls.link == "offboard" and ls.stats.engaged == 1


def test_lockstep_gates_each_delivered_sample_until_answered() -> None:
    ls = Lockstep(LockstepConfig(delay_s=0.01, grace_s=2.0))
    ls.note_sample("offboard", 1000, 1.0)
    ls.answer("offboard", 1000, 1.0)
    ls.note_sample("offboard", 1020, 1.025)       # delivered 5 ms late (a link model)
    ls.note_sample("gcs", 1020, 1.02)             # the GCS link's copy owes nothing
    assert not ls.gate(1.02)                      # not delivered yet: time runs on
    assert ls.gate(1.025)                         # delivered, unanswered: time stops
    due = ls.answer("offboard", 1020, 1.025)
    assert due == pytest.approx(1.035)            # delivery + the compute delay
    assert not ls.gate(1.025)
    assert ls.answer("offboard", 1020, 1.03) is None       # a repeat is no answer
    assert ls.stats.answered == 1 and ls.stats.samples == 1


def test_an_answer_to_a_later_sample_answers_the_earlier_ones() -> None:
    ls = Lockstep(LockstepConfig(delay_s=0.0, grace_s=2.0))
    ls.note_sample("offboard", 100, 0.1)
    ls.answer("offboard", 100, 0.1)
    for k in range(1, 4):
        ls.note_sample("offboard", 100 + 20 * k, 0.1 + 0.02 * k)
    assert ls.answer("offboard", 160, 0.16) == pytest.approx(0.16)
    assert not ls.gate(1.0) and ls.stats.answered == 3


def test_release_and_reboot_free_the_clock() -> None:
    ls = Lockstep(LockstepConfig())
    ls.note_sample("offboard", 100, 0.1)
    ls.answer("offboard", 100, 0.1)
    ls.note_sample("offboard", 120, 0.12)
    ls.wait_began(50.0)
    assert ls.is_waiting and ls.waited(51.5) == pytest.approx(1.5)
    ls.release("no answer within 2 s")
    assert not ls.engaged and not ls.gate(0.12) and not ls.is_waiting
    assert ls.stats.released == {"no answer within 2 s": 1}
    ls.note_sample("offboard", 140, 0.14)
    ls.answer("offboard", 140, 0.14)              # the client is back: engaged again
    assert ls.engaged and ls.stats.engaged == 2
    ls.reset()                                    # a reboot: old stamps mean nothing
    assert not ls.engaged and ls.answer("offboard", 140, 0.2) is None


# ------------------------------------------------------------------ process tests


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
    with rel_mock(tmp_path, 30, 5.0) as mock:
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


@pytest.mark.e2e
def test_lockstep_flights_agree_idle_and_beside_two_cpu_hogs(tmp_path: Path) -> None:
    """The stadium with one seed, in lockstep, flown on the idle machine and beside two
    CPU-bound processes: the tracking RMS agree within 5 % and the vehicle never climbs
    over the mission's height limit (the free-running mock once climbed to 140 m so)."""
    from ibsmc_offboard.demo import STADIUM, run_flight
    from ibsmc_offboard.mission import load_mission

    limit = load_mission(STADIUM).limits.max_height_m
    results = {}
    for name in ("idle", "loaded"):
        with cpu_hogs(HOGS if name == "loaded" else 0):
            # a ceiling of 5x: flat out, the free-running preflight of an idle host runs
            # past --start-at (the flights then start at different vehicle times and meet
            # different noise); at 5x both reach vehicle time 12 s before they start
            res = run_flight(STADIUM, tmp_path / name, speed=5.0, lockstep=True, seed=7,
                             quiet=True, timeout_s=300.0, fly_args=["--start-at", "12"])
        assert res["exit_code"] == 0, (name, res.get("reason"), res["mock_clock"])
        assert res["true_height_max_m"] <= limit + 1.0, (name, res["true_height_max_m"])
        assert "lockstep engaged" in res["mock_clock"] or "lockstep free" in res["mock_clock"]
        results[name] = res
        print(f"\n[{name}] tracking RMS 3-D {res['summary']['tracking']['rms_3d_m']:.4f} m, "
              f"true height max {res['true_height_max_m']:.2f} m; mock: {res['mock_clock']}")
    a = results["idle"]["summary"]["tracking"]["rms_3d_m"]
    b = results["loaded"]["summary"]["tracking"]["rms_3d_m"]
    assert math.isfinite(a) and math.isfinite(b)
    assert abs(a - b) <= 0.05 * a, (a, b)


def test_after_a_release_on_purpose_the_link_engages_only_after_the_grace() -> None:
    ls = Lockstep(LockstepConfig(grace_s=2.0))
    ls.note_sample("offboard", 100, 0.1)
    ls.answer("offboard", 100, 0.1, now=10.0)
    ls.release("disarmed", 10.0, on_purpose=True)
    ls.note_sample("offboard", 120, 0.12)
    assert ls.answer("offboard", 120, 0.12, now=11.0) is None and not ls.engaged
    ls.note_sample("offboard", 140, 0.14)
    assert ls.answer("offboard", 140, 0.14, now=12.5) is not None and ls.engaged


def test_a_sample_left_unanswered_is_passed_over_and_the_lockstep_stays() -> None:
    ls = Lockstep(LockstepConfig(delay_s=0.0, grace_s=2.0, answer_wait_s=0.3))
    ls.note_sample("offboard", 100, 0.1)
    ls.answer("offboard", 100, 0.1, now=10.0)
    ls.note_sample("offboard", 120, 0.12)
    assert ls.gate(0.12)
    ls.pass_over()                                # the client chose not to answer it
    assert not ls.gate(0.12) and ls.engaged and ls.stats.passed_over == 1
    ls.note_sample("offboard", 140, 0.14)
    assert ls.answer("offboard", 140, 0.14, now=10.4) == pytest.approx(0.14)
    assert ls.last_answer_wall == 10.4


def test_a_burst_of_samples_the_client_never_got_costs_one_wait() -> None:
    """Samples lost in a flooded client socket (the kernel drops the newest) are owed no
    answer each in turn: one wait without an answer passes over every sample delivered
    by the vehicle time the wait holds (the fleet test's stalled preflight: 0.3 s of
    standing vehicle time per lost sample, no telemetry meanwhile, the client's 0.75 s
    watchdog tripped). A sample not yet delivered (a link latency) is still owed."""
    ls = Lockstep(LockstepConfig(delay_s=0.0, grace_s=2.0, answer_wait_s=0.3))
    ls.note_sample("offboard", 100, 0.10)
    for k in range(1, 8):                      # free-running ahead: 7 more delivered
        ls.note_sample("offboard", 100 + 20 * k, 0.10 + 0.02 * k)
    ls.note_sample("offboard", 260, 0.30)      # on its way (delivered later)
    assert ls.answer("offboard", 100, 0.24, now=10.0) is not None and ls.engaged
    ls.answer("offboard", 140, 0.24, now=10.01)                # the client got these ...
    assert ls.gate(0.24)                       # ... 160..240 it never got
    ls.wait_began(10.01)
    assert ls.quiet_s(10.2) == pytest.approx(0.19)
    ls.pass_over(0.24)
    assert not ls.gate(0.24) and ls.engaged and ls.stats.passed_over == 5
    assert ls.gate(0.30)                       # 260 is owed once delivered
    assert ls.answer("offboard", 260, 0.30, now=10.5) == pytest.approx(0.30)


def test_the_answer_wait_counts_from_the_last_answer() -> None:
    """A client answering its backlog (slowly, on a busy host) is not passed over."""
    ls = Lockstep(LockstepConfig(delay_s=0.0, grace_s=2.0, answer_wait_s=0.3))
    for k in range(5):
        ls.note_sample("offboard", 100 + 20 * k, 0.10 + 0.02 * k)
    ls.answer("offboard", 100, 0.18, now=10.0)
    ls.wait_began(10.0)
    ls.answer("offboard", 120, 0.18, now=10.25)
    assert ls.waited(10.4) == pytest.approx(0.4) and ls.quiet_s(10.4) == pytest.approx(0.15)
    assert ls.quiet_s(10.6) == pytest.approx(0.35)
