"""Failsafes end to end: ``ibsmc-fly`` against the mock, each fault provoked mid-flight.

* offboard loss (the setpoints stop reaching the vehicle): PX4 falls back to Position;
  ``ibsmc-fly`` stops at once and exits 5; OFFBOARD never comes back, even when the link
  is restored.
* ground-station takeover (a mavutil GCS switches the vehicle to Hold): the same.
* stale telemetry (nothing arrives from the vehicle): streaming stops, Hold is commanded,
  exit 3.
* Ctrl-C: a controlled landing, touchdown, disarm, exit 130.
* a refusal (arming without an offboard signal): shown with PX4's reason, exit 4.

Faults are triggered from the vehicle's own telemetry (height reached), not wall time.
A fresh mock per test, on free ports, free-running (these are timing tests: the mock
slows its clock rather than run ahead of its inputs when the host is busy).
"""

from __future__ import annotations

import contextlib
import signal
import subprocess
import threading
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import pytest
from _reactions import observe
from flight_rig import (
    Gcs,
    UdpProxy,
    finish,
    free_udp_port,
    hover_mission,
    mock,
    start_fly,
    summary,
    truth_modes,
)

from ibsmc_offboard.flightlog import read_flight_log

pytestmark = pytest.mark.e2e

SPEED = 5.0
OFFBOARD, POSCTL, HOLD = "OFFBOARD", "POSCTL", "AUTO.LOITER"


def climbed(height_m: float, event: threading.Event) -> Any:
    def watch(m: Any) -> None:
        if m.get_type() == "LOCAL_POSITION_NED" and -m.z > height_m:
            event.set()
    return watch


def modes_after(rows: list[tuple[float, str, int]], t0: float) -> list[str]:
    return [mode for t, mode, _ in rows if t >= t0]


def first_time(rows: list[tuple[float, str, int]], mode: str, after: str = OFFBOARD
               ) -> float:
    """When the vehicle first shows ``mode`` after it first showed ``after``."""
    t0 = next(t for t, m, _ in rows if m == after)
    return next(t for t, m, _ in rows if m == mode and t >= t0)


@contextlib.contextmanager
def airborne(tmp_path: Path, inst: int, *fly_args: str
             ) -> Iterator[tuple[UdpProxy, subprocess.Popen[str]]]:
    """Mock ``inst`` behind a proxy, and ibsmc-fly on a hover climbed past 2.5 m."""
    port = free_udp_port()
    with mock(inst, tmp_path, speed=SPEED) as sim, UdpProxy(sim.client_port, port) as proxy:
        up = threading.Event()
        proxy.watch = climbed(2.5, up)
        fly = start_fly(hover_mission(tmp_path), port, tmp_path, *fly_args)
        assert up.wait(60), "never climbed"
        yield proxy, fly


def test_offboard_loss_stops_and_never_re_engages(tmp_path: Path) -> None:
    inst = 3
    with airborne(tmp_path, inst) as (proxy, fly):
        proxy.cut_setpoints = True
        code, out, err = finish(fly)
        proxy.cut_setpoints = False          # the link is back: nothing may re-engage
        restored = threading.Event()
        proxy.watch = lambda m: restored.set() if m.get_type() == "HEARTBEAT" else None
        for _ in range(3):                   # a few more heartbeats, simulated seconds
            restored.clear()
            assert restored.wait(10)
    assert code == 5, err
    assert "left OFFBOARD for POSCTL" in err and "not re-engaging" in err
    log = read_flight_log(tmp_path / "fly.csv")
    assert log.rows[-1]["phase"] == "failsafe"
    # the rows PX4 flew in Position before ibsmc-fly heard of it (its heartbeat comes at
    # 1 Hz) are the tail, all logged as failsafe: none of them counts as tracking
    phases = [r["phase"] for r in log.rows]
    assert set(phases[phases.index("failsafe"):]) == {"failsafe"}
    rows = truth_modes(tmp_path, inst)
    t_loss = first_time(rows, POSCTL)
    after = modes_after(rows, t_loss)
    assert OFFBOARD not in after
    assert all(armed for t, _, armed in rows if t >= t_loss)     # PX4 holds it in the air


def test_gcs_takeover_stops_at_once(tmp_path: Path) -> None:
    inst = 3
    with mock(inst, tmp_path, speed=SPEED, gcs=True) as sim:
        gcs = Gcs(sim)
        try:
            fly = start_fly(hover_mission(tmp_path), sim.client_port, tmp_path)
            gcs.wait(lambda m: m.get_type() == "LOCAL_POSITION_NED" and -m.z > 2.5, 60)
            assert gcs.set_mode(4, 3) == 0   # Hold, accepted
            code, out, err = finish(fly)
            gcs.wait(lambda m: m.get_type() == "HEARTBEAT" and m.custom_mode == 50593792, 10)
        finally:
            gcs.close()
    assert code == 5, err
    assert f"left OFFBOARD for {HOLD}" in err
    rows = truth_modes(tmp_path, inst)
    assert OFFBOARD not in modes_after(rows, first_time(rows, HOLD))
    s = summary(tmp_path)
    assert s["exit_code"] == 5 and not s["landed"]


def test_stale_telemetry_stops_streaming_and_commands_hold(tmp_path: Path) -> None:
    inst = 4
    with airborne(tmp_path, inst, "--telemetry-timeout", "0.3") as (proxy, fly):
        proxy.cut_telemetry = True
        code, out, err = finish(fly)
    assert code == 3, err
    assert "telemetry stale" in err
    assert "Hold" in err
    rows = truth_modes(tmp_path, inst)
    t_cut = next(t for t, m, _ in rows if m == OFFBOARD)
    after = [m for m in modes_after(rows, t_cut) if m != OFFBOARD]
    # the client stopped streaming and commanded Hold (the command got through; its ack
    # could not come back): the vehicle ends in Hold, or in Position first if PX4's own
    # offboard-loss fallback was quicker, and never back in OFFBOARD
    assert after and after[-1] == HOLD, after[-20:]
    seq = modes_after(rows, t_cut)
    left = next(i for i, m in enumerate(seq) if m != OFFBOARD)
    assert OFFBOARD not in seq[left:], seq[left:left + 20]      # once left, never again


# SIGTERM's first-is-a-landing is flown by test_second_ctrl_c_holds_and_exits[SIGTERM-SIGHUP]
@pytest.mark.parametrize("sig", [signal.SIGINT, signal.SIGHUP], ids=["SIGINT", "SIGHUP"])
def test_ctrl_c_lands_under_control(tmp_path: Path, sig: signal.Signals) -> None:
    """SIGTERM (systemd, a container stop) and SIGHUP (the terminal closed) do what the
    first Ctrl-C does: a controlled landing, not a process gone mid-air."""
    inst = 4
    with airborne(tmp_path, inst) as (proxy, fly):
        if sig == signal.SIGHUP:
            # the terminal went away: what ibsmc-fly writes to it from now fails (EPIPE)
            assert fly.stderr is not None
            fly.stderr.close()
            fly.stderr = None
        fly.send_signal(sig)
        code, out, err = finish(fly)
    err = err or ""
    assert code == 130, err
    assert "Traceback" not in err
    if sig != signal.SIGHUP:
        assert "controlled landing" in err
    assert "interrupted" in summary(tmp_path)["reason"]
    s = summary(tmp_path)
    assert s["landed"] and s["disarmed"]
    rows = truth_modes(tmp_path, inst)
    assert rows[-1][2] == 0                                  # disarmed on the ground
    t_ob = next(t for t, m, _ in rows if m == OFFBOARD)
    assert HOLD not in modes_after(rows, t_ob)                 # we landed it ourselves
    observe("signal", f"{sig.name}" + (" (its stderr closed)" if sig == signal.SIGHUP
                                       else "") + ": landed and disarmed, no Hold; exit "
                      f"{code}")


def test_a_refusal_is_shown_with_its_reason(tmp_path: Path) -> None:
    inst = 3
    port = free_udp_port()
    with mock(inst, tmp_path, speed=SPEED) as sim, UdpProxy(sim.client_port, port) as proxy:
        proxy.drop_msgids = {82}             # SET_ATTITUDE_TARGET never reaches PX4
        code, out, err = finish(start_fly(hover_mission(tmp_path), port, tmp_path))
    assert code == 4, err
    line = [ln for ln in err.splitlines() if "error:" in ln]
    assert len(line) == 1, err
    assert "arm: MAV_CMD_COMPONENT_ARM_DISARM (400) refused: TEMPORARILY_REJECTED" in line[0]
    assert "No offboard signal" in line[0]
    assert "Resolve system health failures first" in line[0]    # chunks reassembled
    assert "Traceback" not in err


def test_link_lost_mid_flight_is_exit_3(tmp_path: Path) -> None:
    """Over TCP: the vehicle's end closes (the mock is killed) while flying."""
    inst = 4
    tcp_port = free_udp_port()         # a free port number; TCP and UDP spaces coincide here
    with mock(inst, tmp_path, speed=SPEED, extra=["--tcp", str(tcp_port)], gcs=True) as sim:
        gcs = Gcs(sim)
        try:
            gcs.wait(lambda m: m.get_type() == "HEARTBEAT", 30)     # the mock is up
            fly = start_fly(hover_mission(tmp_path), 0, tmp_path, "--connect",
                            f"tcp://127.0.0.1:{tcp_port}")
            gcs.wait(lambda m: m.get_type() == "LOCAL_POSITION_NED" and -m.z > 2.0, 60)
            sim.proc.kill()              # the process this test started, by its handle
            code, out, err = finish(fly)
        finally:
            gcs.close()
    assert code == 3, err
    assert "cannot connect" not in err
    assert "link lost" in err or "telemetry stale" in err
    assert "Traceback" not in err


@pytest.mark.parametrize("first,second", [(signal.SIGINT, signal.SIGINT),
                                          (signal.SIGTERM, signal.SIGHUP)],
                         ids=["SIGINT-SIGINT", "SIGTERM-SIGHUP"])
def test_second_ctrl_c_holds_and_exits(tmp_path: Path, first: signal.Signals,
                                       second: signal.Signals) -> None:
    inst = 4
    with airborne(tmp_path, inst) as (proxy, fly):
        fly.send_signal(first)
        landing = threading.Event()

        def descending(m: Any) -> None:      # the controlled landing is under way
            if m.get_type() == "LOCAL_POSITION_NED" and m.vz > 0.2:
                landing.set()
        proxy.watch = descending
        assert landing.wait(30)
        fly.send_signal(second)
        code, out, err = finish(fly)
    assert code == 130, err
    assert "controlled landing" in err and "holding" in err
    rows = truth_modes(tmp_path, inst)
    assert rows[-1][1] == HOLD and rows[-1][2] == 1          # hovering in Hold, armed
    observe("signal", f"{first.name} then {second.name}: controlled descent, then Hold, "
                      f"armed; exit {code}")


def test_a_disk_that_fills_mid_flight_never_ends_the_flight(tmp_path: Path) -> None:
    """The flight log stops growing at 60 kB (RLIMIT_FSIZE on ibsmc-fly: every write past
    it fails, as on a full disk) a few seconds into the flight: ibsmc-fly says so once,
    flies the mission to its landing and disarm, commands no Hold or Land, and exits 6."""
    inst = 3
    port = free_udp_port()
    limit = 60_000
    # in lockstep: the flight is the controller's, not the loaded host's
    with mock(inst, tmp_path, speed=SPEED, lockstep=True) as sim, \
            UdpProxy(sim.client_port, port):
        fly = start_fly(hover_mission(tmp_path, hold_s=4.0), port, tmp_path,
                        file_size_limit=limit)
        code, out, err = finish(fly)
    assert code == 6, err
    assert err.count("the flight log cannot be written") == 1, err
    assert "landed and disarmed, but flight log" in err and "incomplete" in err
    assert "Traceback" not in err
    log_path = tmp_path / "fly.csv"
    assert log_path.stat().st_size <= limit
    log = read_flight_log(log_path)            # readable: only its last line is cut
    assert log.rows and log.rows[-1]["phase"] in ("takeoff", "track", "hold")
    rows = truth_modes(tmp_path, inst)
    assert rows[-1][2] == 0                      # landed and disarmed
    t_ob = next(t for t, m, _ in rows if m == OFFBOARD)
    assert set(modes_after(rows, t_ob)) <= {OFFBOARD}   # no Hold, no Land: ours to the end
    assert "landed" in out and "exit 6" in out
    observe("disk_fly", f"warned once; landed and disarmed, no Hold or Land; the log "
                        f"readable ({len(log.rows)} rows, {log_path.stat().st_size:,} B); "
                        f"exit {code}")


def test_a_lockstep_flight_whose_mock_dies_ends_on_its_own(tmp_path: Path) -> None:
    """The mock of a lockstep flight is killed in the air (a campaign's process group, a
    crash), then ibsmc-fly gets SIGTERM: its controlled landing finds the vehicle silent,
    it commands Land, and that command (whose retries and time-out run on the vehicle's
    stopped clock) ends too: ibsmc-fly exits with the reason and its flight log, instead of
    waiting for an ACK for ever. The 60 s bound is a liveness check on a real process
    (LOCKSTEP_SILENCE_S 10 s of wall time, twice), not a speed judgement."""
    inst = 5
    with mock(inst, tmp_path, speed=0.0, lockstep=True) as sim:
        fly = start_fly(hover_mission(tmp_path), sim.client_port, tmp_path, lockstep=True)
        assert fly.stderr is not None
        seen = []
        for line in fly.stderr:
            seen.append(line)
            if "taking off" in line:
                break
        assert any("taking off" in x for x in seen), "".join(seen)
        sim.proc.kill()                # the process this test started, by its handle
        fly.send_signal(signal.SIGTERM)
        code, _, err = finish(fly, timeout_s=60.0)
    err = "".join(seen) + err
    assert code == 3, err                  # the link lost, as over TCP above
    assert "interrupted (SIGTERM): controlled landing" in err, err
    assert "the lockstep vehicle has sent nothing for" in err, err
    assert "Traceback" not in err, err
    assert read_flight_log(tmp_path / "fly.csv").rows      # the record survives
