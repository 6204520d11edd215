"""Fault injection in the mock (docs/reliability.md C1, D1, D3-D4 on the vehicle's side): the
control channel and ``--fault`` act in vehicle time, and the mock reacts as PX4 does.

Mock instances 35-36; real processes and sockets; times are the mock's own.
"""

from __future__ import annotations

import time
from pathlib import Path

import pytest
from _relrig import LOCAL, RawClient, rel_mock

from ibsmc_offboard.errors import UsageError
from sitl_mock.faults import parse_fault

VELOCITY_ONLY_MASK = 1 | 2 | 4 | 64 | 128 | 256 | 1024 | 2048


def test_fault_grammar_parses_and_refuses_with_the_spec_named() -> None:
    f = parse_fault("t=20:link_drop=1.5s")
    assert (f.kind, f.anchor, f.delay_s, f.duration_s) == ("link_drop", "boot", 20.0, 1.5)
    g = parse_fault("t=offboard+4:gps_glitch,n=10,e=-2,for=10s")
    assert (g.anchor, g.delay_s, g.get("n"), g.get("e"), g.duration_s) == \
        ("offboard", 4.0, 10.0, -2.0, 10.0)
    assert parse_fault("t=arm+5:motor=0.7,index=2").get("index") == 2
    assert parse_fault("link,latency=20ms,jitter=130ms,loss=5%").get("loss") == "5%"
    assert parse_fault("mode=hold").get("mode") == "AUTO.LOITER"
    assert parse_fault("battery=15%").get("pct") == 15.0
    assert parse_fault("link_drop=500ms").duration_s == 0.5
    for bad, frag in [("bogus", "unknown kind"), ("link_drop", "needs a duration"),
                      ("motor=1.5", "eff within 0..1"), ("gps_glitch,x=1", "no key 'x'"),
                      ("t=soon:battery=5", "not a duration"), ("mode=flying", "unknown PX4"),
                      ("link,loss=200%", "bad value"), ("estimator_reset,n=nan", "finite"),
                      ("battery=120", "within 0..100"), ("link_drop=1s,link=wifi", "link")]:
        with pytest.raises(UsageError, match=frag) as info:
            parse_fault(bad)
        assert repr(bad) in str(info.value)


def _stream(c: RawClient, sysid: int, until: float, last: list[float],
            period_s: float = 0.05, each: object = None) -> None:
    """Velocity-zero setpoints every ``period_s`` of vehicle time until vehicle ``until``."""
    while c.time_boot_ms / 1000.0 < until:
        c.poll(0.003)
        t = c.time_boot_ms / 1000.0
        if t - last[0] >= period_s:
            last[0] = t
            c.send(c.mav.set_position_target_local_ned_encode(
                int(t * 1000), sysid, 1, 1, VELOCITY_ONLY_MASK, 0, 0, 0, 0.0, 0.0, 0.0,
                0, 0, 0, 0.0, 0.0))


@pytest.mark.parametrize("loss_t", [0.5, 1.0, 2.0])
def test_offboard_loss_reaction_within_com_of_loss_t_plus_100_ms(tmp_path: Path,
                                                                 loss_t: float) -> None:
    """C1: setpoints stop (a link drop) at t0; the mock leaves OFFBOARD at t0 +
    COM_OF_LOSS_T, no earlier and at most 100 ms later, for COM_OF_LOSS_T's Position."""
    with rel_mock(tmp_path, 35, 5.0, "--param", f"COM_OF_LOSS_T={loss_t}", "--param",
                  "COM_DISARM_PRFLT=-1", "--gps-noise", "off") as mock:
        c = RawClient(mock.client_port, (LOCAL, mock.offboard_port))
        try:
            c.wait(lambda m: m.get_type() == "HEARTBEAT", what="heartbeat")
            mock.ctl.wait(lambda s: s["estimate"]["xy_valid"], what="a position estimate")
            last = [-1e9]
            _stream(c, mock.sysid, c.time_boot_ms / 1000.0 + 1.5, last)
            assert c.command(mock.sysid, 176, 1, 6, 0) == 0          # OFFBOARD
            assert c.command(mock.sysid, 400, 1) == 0                # armed
            _stream(c, mock.sysid, c.time_boot_ms / 1000.0 + 1.0, last)
            drop = 3.0 * loss_t
            mock.ctl.fault(f"link_drop={drop}s,link=offboard")
            st = mock.ctl.wait(lambda s: any(e["failsafe"] for e in s["nav_events"]),
                               timeout_s=20, what="the offboard-loss failsafe")
            ev = next(e for e in st["nav_events"] if e["failsafe"])
            reaction = ev["t"] - ev["last_setpoint_t"]
            print(f"COM_OF_LOSS_T {loss_t}: offboard loss reaction {reaction:.3f} s "
                  f"(-> {ev['mode']})")
            assert loss_t <= reaction <= loss_t + 0.1 + 1e-6
            assert ev["mode"] == "POSCTL"       # COM_OBL_RC_ACT 0: Position
            # the link comes back: setpoints again bring OFFBOARD back (PX4: the user's
            # mode was never changed); the mock counts what the drop swallowed
            _stream(c, mock.sysid, c.time_boot_ms / 1000.0 + drop + 0.5, last)
            st = mock.ctl.wait(lambda s: s["mode"] == "OFFBOARD", timeout_s=10,
                               what="OFFBOARD again")
            link = st["links"]["offboard"]
            assert link["fault_dropped_in"] > 0 and link["fault_dropped_out"] > 0
        finally:
            c.close()


def test_gps_glitch_loss_estimator_reset_battery_mode_and_motor_faults(
        tmp_path: Path) -> None:
    """D1 (single and held glitch), D3 (reset counter), D4 (GPS loss), battery, a pilot's
    mode switch and a weak motor, all from --fault and the control channel."""
    faults = ["--fault", "t=4:gps_glitch,n=10", "--fault", "t=5:estimator_reset,n=2,e=-1"]
    # no offboard client: free-running (a lockstep mock would wait at t = 0 for one)
    with rel_mock(tmp_path, 36, 10.0, "--gps-noise", "off", "--param",
                  "COM_DISARM_PRFLT=-1", *faults, lockstep=False) as mock:
        ctl = mock.ctl
        st = ctl.wait(lambda s: s["t"] > 5.5, what="t = 5.5 s")
        p = st["estimate"]["p"]
        # the single 10 m glitch is rejected by the gate: the estimate did not move; the
        # reset stepped it by (2, -1) and bumped reset_counter (origin = 1, reset = 2)
        assert p[0] == pytest.approx(2.0, abs=0.01) and p[1] == pytest.approx(-1.0, abs=0.01)
        assert st["estimate"]["reset_counter"] == 2
        assert st["gps"]["rejected_fixes"] >= 1 and st["gps"]["resets"] == 0
        # a held glitch: rejected, then after 5 s EKF2-style reset to the GPS (a 10 m step)
        t0 = ctl.fault("gps_glitch,n=10,for=12s")["t"]
        st = ctl.wait(lambda s: s["gps"]["resets"] >= 1, what="reset to the glitched GPS")
        # 5 s after the last fused fix (10 Hz), by the mock's own clock
        assert 4.85 <= st["gps"]["last_reset_t"] - t0 <= 5.15
        assert st["estimate"]["p"][0] == pytest.approx(12.0, abs=0.05)
        assert st["estimate"]["reset_counter"] == 3 and st["estimate"]["xy_valid"]
        # the glitch ends: rejected again, then reset back
        st = ctl.wait(lambda s: s["gps"]["resets"] >= 2, timeout_s=20, what="reset back")
        assert st["estimate"]["p"][0] == pytest.approx(2.0, abs=0.05)
        assert st["estimate"]["reset_counter"] == 4
        # GPS loss: after 5 s without a fix the horizontal estimate is invalid, and it
        # comes back (with a reset) when the fix does
        t1 = ctl.fault("gps_loss=6s")["t"]
        st = ctl.wait(lambda s: not s["estimate"]["xy_valid"], what="estimate invalid")
        assert st["gps"]["fix_type"] == 0 and 4.85 <= st["gps"]["invalid_since"] - t1 <= 5.15
        st = ctl.wait(lambda s: s["estimate"]["xy_valid"], what="estimate valid again")
        assert st["gps"]["last_reset_t"] - t1 >= 6.0 and st["estimate"]["reset_counter"] == 5
        # battery, the pilot's mode switch (force: the RC switch), a weak motor
        ctl.fault("battery=12%")
        ctl.fault("mode=posctl")
        ctl.fault("motor=0.6,index=2,for=2s")
        st = ctl.status()
        assert st["battery_pct"] == pytest.approx(12.0, abs=0.2)
        assert st["user_mode"] == "POSCTL" and st["motor_eff"] == [1.0, 1.0, 0.6, 1.0]
        st = ctl.wait(lambda s: s["motor_eff"][2] == 1.0, what="the motor restored")
        kinds = [(e["kind"], e["what"]) for e in st["faults"]]
        assert ("motor", "end") in kinds and ("gps_loss", "end") in kinds
        assert ctl({"fault": "warp=9"})["ok"] is False
        assert ctl({"cmd": "nope"})["ok"] is False
        ctl.sock.sendto(b"not json", ctl.addr)
        assert "error" in __import__("json").loads(ctl.sock.recv(4096))
        assert ctl({"cmd": "ping"})["ok"]
    assert "fault gps_glitch,n=10,for=12s" in mock.stderr()
    time.sleep(0)
