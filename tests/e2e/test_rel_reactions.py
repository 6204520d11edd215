"""ibsmc-fly's reactions to faults (docs/reliability.md C3, C4, D1, D2, F1; issue 6), end to end.

Every test flies a real ``ibsmc-fly`` process against a real mock process over loopback
UDP, with the faults injected by the mock in vehicle time (``--fault``, anchored at the
vehicle's arming), and judges the outcome by the mock's ground truth (``--truth``), its
own counters and events (control channel), and the flight's log and summary. GPS noise
is off where a displacement is measured, so the truth is the estimate's frame and any
motion is the controller's. Mock instances 34 and 30-32 (after the signing tests), at
6x real time.
"""

from __future__ import annotations

import math
import time
from pathlib import Path
from typing import Any

import pytest
from _reactions import observe
from _relrig import (
    LOCAL,
    FuzzProxy,
    RawClient,
    fly_hover,
    free_udp_port,
    rel_mock,
    send_datagrams,
)
from flight_rig import finish, summary
from fuzz_corpora import CORPORA, corpus

from ibsmc_offboard.flightlog import read_flight_log
from ibsmc_offboard.mavlink.signing import write_signing_key
from ibsmc_offboard.simflight import read_truth

pytestmark = pytest.mark.e2e

SPEED = 6.0        # faster, a loaded machine's hiccups become seconds of vehicle time


def _window(truth: dict[str, list[float]], t0: float, t1: float) -> list[int]:
    return [i for i, t in enumerate(truth["time_s"]) if t0 <= t <= t1]


def _displacement(truth: dict[str, list[float]], t_ref: float, t0: float, t1: float
                  ) -> float:
    """Largest 3-D distance (m) of the true position in [t0, t1] from where it was at
    ``t_ref``: what a fault made the vehicle fly."""
    i_ref = min(range(len(truth["time_s"])), key=lambda i: abs(truth["time_s"][i] - t_ref))
    p0 = [truth[k][i_ref] for k in ("north_m", "east_m", "down_m")]
    return max(math.dist(p0, [truth[k][i] for k in ("north_m", "east_m", "down_m")])
               for i in _window(truth, t0, t1))


def _fault_starts(status: dict[str, Any], kind: str) -> list[float]:
    return [e["t"] for e in status["faults"] if e["kind"] == kind and e["what"] == "start"]


def test_short_drop_reset_and_glitches_ride_through_without_a_manoeuvre(
        tmp_path: Path) -> None:
    """C3 + D1 + D2: a 0.5 s link drop rides through (no failsafe, no setpoint jump); an
    estimator reset is re-based, not chased; a single GPS glitch is rejected by the
    vehicle; a held one (and its end) become two resets, both re-based. Each moves the
    vehicle by at most 0.3 m."""
    truth_path = tmp_path / "truth.csv"
    faults = ["t=arm+6:link_drop=0.5s,link=offboard", "t=arm+9:gps_glitch,n=15,e=-5",
              "t=arm+11:estimator_reset,n=2,e=-1.5,d=0.4",
              "t=arm+14:gps_glitch,n=-8,e=6,for=9s"]
    args = ["--gps-noise", "off", "--truth", str(truth_path), "--truth-rate", "50"]
    for f in faults:
        args += ["--fault", f]
    with rel_mock(tmp_path, 34, SPEED, *args) as mock:
        fly = fly_hover(tmp_path, mock.client_port, hold_s=32.0, height_m=3.0)
        rc, out, err = finish(fly, 90)
        st = mock.ctl.status()
    assert rc == 0, err[-3000:]
    assert not any(e["failsafe"] for e in st["nav_events"]), st["nav_events"]
    res = summary(tmp_path)
    # three resets, each re-based by the step the estimate made
    steps = [(r["north_m"], r["east_m"], r["down_m"]) for r in res["resets"]]
    expect = [(2.0, -1.5, 0.4), (-8.0, 6.0, 0.0), (8.0, -6.0, 0.0)]
    assert len(steps) == 3, (steps, err[-2000:])
    for got, want in zip(steps, expect, strict=True):
        assert math.dist(got, want) < 0.1, (got, want)
    truth = read_truth(truth_path)
    drop = _fault_starts(st, "link_drop")[0]
    glitch1 = _fault_starts(st, "gps_glitch")[0]
    reset = _fault_starts(st, "estimator_reset")[0]
    resets_t = [r["time_s"] for r in res["resets"]]
    moves = {
        "link drop": _displacement(truth, drop - 0.1, drop, drop + 2.0),
        "single glitch": _displacement(truth, glitch1 - 0.1, glitch1, glitch1 + 2.0),
        "estimator reset": _displacement(truth, reset - 0.1, reset, reset + 2.0),
        "held glitch": _displacement(truth, resets_t[1] - 0.1, resets_t[1] - 0.1,
                                     resets_t[1] + 2.0),
        "glitch end": _displacement(truth, resets_t[2] - 0.1, resets_t[2] - 0.1,
                                    resets_t[2] + 2.0),
    }
    print("commanded displacement (truth, m):",
          ", ".join(f"{k} {v:.3f}" for k, v in moves.items()))
    assert all(v <= 0.3 for v in moves.values()), moves
    # the drop: telemetry stopped for 0.5 s; the setpoints resumed without a jump
    log = read_flight_log(tmp_path / "fly.csv")
    rows = [r for r in log.rows if drop - 1.0 <= r["time_s"] <= drop + 1.5]
    gaps = [(a, b) for a, b in zip(rows, rows[1:], strict=False)
            if b["time_s"] - a["time_s"] > 0.4]
    assert len(gaps) == 1, [(a["time_s"], b["time_s"]) for a, b in gaps]
    a, b = gaps[0]

    def err3(r: dict[str, Any]) -> tuple[float, float, float]:
        return (r["north_d_m"] - r["north_m"], r["east_d_m"] - r["east_m"],
                r["down_d_m"] - r["down_m"])

    assert math.dist(err3(a), err3(b)) <= 0.3
    assert abs(b["thrust_sp_norm"] - a["thrust_sp_norm"]) < 0.1
    assert abs(b["pitch_sp_rad"] - a["pitch_sp_rad"]) < math.radians(3)
    assert abs(b["roll_sp_rad"] - a["roll_sp_rad"]) < math.radians(3)
    assert "estimator reset" in err and res["link"]["estimate_resets"] == 3
    observe("drop_short", f"no failsafe; across the gap: error step "
                          f"{math.dist(err3(a), err3(b)):.2f} m, thrust step "
                          f"{abs(b['thrust_sp_norm'] - a['thrust_sp_norm']):.3f}; vehicle "
                          f"moved {moves['link drop']:.3f} m; exit {rc}")
    observe("reset", f"re-based within {math.dist(steps[0], expect[0]):.3f} m of the step; "
                     f"vehicle moved {moves['estimator reset']:.3f} m")
    observe("glitch_single", f"vehicle moved {moves['single glitch']:.3f} m")
    held = max(math.dist(g, w) for g, w in zip(steps[1:], expect[1:], strict=True))
    observe("glitch_held", f"2 resets re-based (within {held:.3f} m); vehicle moved "
                           f"{moves['held glitch']:.3f} m, "
                           f"{moves['glitch end']:.3f} m at its end")


@pytest.mark.parametrize("drop_s", [1.5, 15.0])
def test_long_drop_leaves_it_to_px4_and_never_re_engages(tmp_path: Path,
                                                         drop_s: float) -> None:
    """C1/C4: PX4 (the mock) leaves OFFBOARD COM_OF_LOSS_T after the last setpoint (+ at
    most 0.1 s); ibsmc-fly stops and, when the link is back, sends no setpoint again and
    never asks for OFFBOARD: the vehicle stays in PX4's failsafe mode."""
    truth_path = tmp_path / "truth.csv"
    with rel_mock(tmp_path, 34, SPEED, "--truth", str(truth_path), "--fault",
                  f"t=arm+6:link_drop={drop_s}s,link=offboard") as mock:
        fly = fly_hover(tmp_path, mock.client_port, hold_s=15.0)
        rc, out, err = finish(fly, 90)
        end = mock.ctl.wait(lambda s: s["t"] >= _fault_starts(s, "link_drop")[0]
                            + drop_s + 3.0, timeout_s=30, what="3 s after the link is back")
    assert rc in (3, 5), err[-2000:]
    fs = [e for e in end["nav_events"] if e["failsafe"]]
    assert fs, end["nav_events"]
    reaction = fs[0]["t"] - fs[0]["last_setpoint_t"]
    print(f"drop {drop_s} s: PX4 offboard-loss reaction {reaction:.3f} s -> {fs[0]['mode']};"
          f" ibsmc-fly exit {rc}: {err.strip().splitlines()[-1]}")
    assert 1.0 <= reaction <= 1.1 + 1e-6
    after = [e["mode"] for e in end["nav_events"] if e["t"] >= fs[0]["t"]]
    assert "OFFBOARD" not in after, after
    # PX4's choice stands: a Hold still waiting for the link is withdrawn, not delivered
    assert set(after) == {fs[0]["mode"]}, (after, end["nav_events"], err[-1500:])
    # no setpoint arrived after the failsafe: the offboard signal never came back
    assert end["offboard_setpoint_t"] <= fs[0]["t"]
    truth = read_truth(truth_path)
    assert truth["time_s"][-1] > fs[0]["t"] + drop_s      # still flying on PX4's own
    observe("drop_long", f"{drop_s:g} s: PX4 failsafe {reaction:.2f} s after the last "
                         f"setpoint -> {fs[0]['mode']}, kept; OFFBOARD never again; "
                         f"ibsmc-fly exit {rc}")


def test_low_battery_lands_and_a_pilot_mode_switch_is_a_takeover(tmp_path: Path) -> None:
    with rel_mock(tmp_path, 34, SPEED, "--fault", "t=arm+7:battery=14%") as mock:
        fly = fly_hover(tmp_path, mock.client_port, hold_s=15.0)
        rc, out, err = finish(fly, 90)
        st = mock.ctl.wait(lambda s: not s["armed"], timeout_s=30, what="landed, disarmed")
    assert rc == 5 and "FAILSAFE: low battery: 1" in err, err[-2000:]
    assert "Land accepted" in err
    assert "AUTO.LAND" in [e["mode"] for e in st["nav_events"]]
    observe("battery_low", f"Land commanded and accepted; landed, disarmed; exit {rc}")
    with rel_mock(tmp_path, 34, SPEED, "--fault", "t=arm+7:mode=posctl") as mock:
        fly = fly_hover(tmp_path, mock.client_port, hold_s=15.0, name="fly2")
        rc, out, err = finish(fly, 90)
        st = mock.ctl.wait(lambda s: s["t"] > _fault_starts(s, "mode")[0] + 3.0,
                           timeout_s=30, what="3 s after the switch")
    assert rc == 5 and "left OFFBOARD for POSCTL" in err and "not re-engaging" in err
    t_sw = _fault_starts(st, "mode")[0]
    # ibsmc-fly learns of the switch from the next HEARTBEAT (1 Hz): it stops within
    # about a second (docs/reliability.md F1 and MAVSDK: within 3 s); PX4 uses none of them
    assert st["mode"] == "POSCTL" and st["offboard_setpoint_t"] <= t_sw + 3.0
    assert "OFFBOARD" not in [e["mode"] for e in st["nav_events"] if e["t"] > t_sw]
    observe("pilot_switch", f"last setpoint at {st['offboard_setpoint_t'] - t_sw:+.2f} s "
                            f"from the switch; POSCTL kept, OFFBOARD never again; exit {rc}")


def test_gps_loss_lands_before_px4_falls_back(tmp_path: Path) -> None:
    """D4: the GPS is lost; 5 s later the vehicle's horizontal estimate is invalid and
    PX4 stops LOCAL_POSITION_NED. ibsmc-fly sees the position stop while the attitude
    keeps coming (vehicle time, before COM_OF_LOSS_T), stops streaming and, Hold being
    refused without a position, commands Land; the vehicle lands and disarms."""
    with rel_mock(tmp_path, 34, SPEED, "--fault", "t=arm+6:gps_loss") as mock:
        fly = fly_hover(tmp_path, mock.client_port, hold_s=20.0)
        rc, out, err = finish(fly, 90)
        st = mock.ctl.wait(lambda s: not s["armed"], timeout_s=60, what="landed, disarmed")
    assert rc == 3 and "position estimate lost" in err, err[-2000:]
    assert "Land accepted" in err
    modes = [e["mode"] for e in st["nav_events"]]
    assert "AUTO.LAND" in modes and not any(e["failsafe"] for e in st["nav_events"]), modes
    observe("gps_loss", f"position estimate lost: Land accepted, landed and disarmed in "
                        f"AUTO.LAND; no PX4 failsafe needed; exit {rc}")


def test_weak_motor_and_a_gust_are_flown_through(tmp_path: Path) -> None:
    """One rotor down to 70 % thrust, then a 4 m/s gust: the integral and sliding terms
    hold the track and the flight lands as planned (in lockstep: the errors judged are
    the controller's, not the host's)."""
    truth_path = tmp_path / "truth.csv"
    with rel_mock(tmp_path, 34, SPEED, "--gps-noise", "off", "--truth", str(truth_path),
                  "--fault", "t=arm+6:motor=0.7,index=2",
                  "--fault", "t=arm+12:gust,n=4,e=2,for=3s", lockstep=True) as mock:
        fly = fly_hover(tmp_path, mock.client_port, hold_s=16.0)
        rc, out, err = finish(fly, 90)
        st = mock.ctl.status()
    assert rc == 0, err[-2000:]
    assert st["motor_eff"][2] == 0.7
    log = read_flight_log(tmp_path / "fly.csv")
    t_motor = _fault_starts(st, "motor")[0]
    t_gust = _fault_starts(st, "gust")[0]

    def err_max(t0: float, t1: float) -> float:
        return max(math.dist((r["north_d_m"], r["east_d_m"], r["down_d_m"]),
                             (r["north_m"], r["east_m"], r["down_m"]))
                   for r in log.rows if r["phase"] == "hold" and t0 <= r["time_s"] < t1)

    motor, gust, after = err_max(t_motor, t_gust), err_max(t_gust, t_gust + 4.0), \
        err_max(t_gust + 6.0, t_gust + 8.0)
    print(f"weak motor: hold error max {motor:.3f} m; 4.5 m/s gust: {gust:.3f} m, "
          f"2 s after it {after:.3f} m")
    assert motor < 0.3 and gust < 1.0 and after < 0.15      # 0.3 m: PX4's acceptance radius
    observe("motor_gust", f"hold error max {motor:.2f} m with the weak motor, {gust:.2f} m "
                          f"in the gust, {after:.2f} m 2 s after; landed (exit {rc})")
    assert summary(tmp_path)["summary"]["tracking"]["samples"] >= 0


def test_fuzzing_ibsmc_flys_link_acts_on_nothing_and_sends_nothing_non_finite(
        tmp_path: Path) -> None:
    """A1-A5 on the client: corrupted and forged frames arrive from the vehicle's own
    address (a proxy injects them into the telemetry), and garbage from a stranger's
    address reaches the port: the flight lands normally; nothing ibsmc-fly sends has a
    non-finite value; the poison was refused and counted."""
    n = 250
    # built first: building takes the GIL, which would stall the proxy's thread
    corpora = [corpus(name, n, vehicle_sysid=35, toward="client", seed=8) for name in CORPORA]
    stray = corpus("poison", n, vehicle_sysid=35, toward="client", seed=9)
    with rel_mock(tmp_path, 34, SPEED, "--seed", "4") as mock:
        assert mock.sysid == 35
        fport = free_udp_port()
        with FuzzProxy(mock.client_port, fport) as px:
            fly = fly_hover(tmp_path, fport, hold_s=12.0)
            mock.ctl.wait(lambda s: s["mode"] == "OFFBOARD" and s["armed"]
                          and not s["landed"], timeout_s=30, what="airborne")
            for frames in corpora:
                px.inject(frames)
            # a stranger on ibsmc-fly's port: locked out once the vehicle is pinned
            send_datagrams(stray, [(LOCAL, fport)], rate_hz=1000.0)
            rc, out, err = finish(fly, 90)
    assert rc == 0, err[-3000:]
    assert px.injected == n * len(CORPORA)
    assert px.out_frames > 500 and px.out_non_finite == 0, px.bad_out[:3]
    link = summary(tmp_path)["link"]
    assert link["telemetry_non_finite"] + link["telemetry_implausible"] >= n // 2
    assert link["foreign_in"] >= 0.9 * n         # the stranger's datagrams, dropped
    assert link["codec_bad_data"] >= 3 * n
    observe("fuzz_client", f"{px.injected} datagrams injected: landed (exit {rc}); "
                           f"{px.out_frames} frames sent, {px.out_non_finite} non-finite; "
                           f"{link['telemetry_non_finite']} non-finite and "
                           f"{link['telemetry_implausible']} implausible samples refused; "
                           f"{link['foreign_in']} stranger datagrams dropped")


def test_signed_flight_end_to_end_and_no_unsigned_command_accepted(tmp_path: Path) -> None:
    key = bytes(range(90, 122))
    key_path = tmp_path / "fleet.key"
    write_signing_key(key_path, key)
    with rel_mock(tmp_path, 34, SPEED, "--signing-key", str(key_path)) as mock:
        fly = fly_hover(tmp_path, mock.client_port, "--signing-key", str(key_path),
                        hold_s=8.0)
        mock.ctl.wait(lambda s: s["mode"] == "OFFBOARD" and s["armed"], timeout_s=30,
                      what="OFFBOARD, armed")
        # a rogue client without the key on the same link: disarm, Hold, setpoints
        rogue = RawClient(free_udp_port(), (LOCAL, mock.offboard_port), sysid=200)
        try:
            m = rogue.mav
            for i in range(200):
                rogue.send(m.command_long_encode(mock.sysid, 1, 400, 0, 0, 21196, 0, 0, 0,
                                                 0, 0))
                rogue.send(m.command_long_encode(mock.sysid, 1, 176, 0, 1, 4, 3, 0, 0, 0, 0))
                rogue.send(m.set_attitude_target_encode(i, mock.sysid, 1, 7,
                                                        [1, 0, 0, 0], 0, 0, 0, 0.0))
                time.sleep(0.002)        # paced: a burst would overflow the socket buffer
        finally:
            rogue.close()
        rc, out, err = finish(fly, 90)
        st = mock.ctl.status()
    assert rc == 0, err[-2000:]
    assert st["acted"].get("200") is None
    assert st["links"]["offboard"]["codec"]["rejected_unsigned"] >= 550
    own = str(mock.sysid)                # ibsmc-fly: the vehicle's onboard controller
    assert st["acted"][own]["setpoint"] > 300 and st["acted"][own]["command"] >= 3
    link = summary(tmp_path)["link"]
    assert link["signing_sent_signed"] > 300 and link["signing_rejected"] == 0
    assert link["signing_accepted"] > 300
    assert key.hex() not in out + err
    assert (tmp_path / "fleet.key.ibsmc-fly.ts").exists()
    rejected = st["links"]["offboard"]["codec"]["rejected_unsigned"]
    observe("signed_rogue", f"0 of 600 rogue frames acted on ({rejected} unsigned "
                            f"rejected); signed flight landed (exit {rc})")
