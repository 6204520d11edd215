"""Reliability E3: the autopilot reboots (time_boot_ms goes back, sequence numbers restart).

* The mock's side, seen by a pymavlink ``mavutil`` client: MAV_CMD_PREFLIGHT_REBOOT_SHUTDOWN
  (246) is refused while armed and accepted on the ground as PX4's Commander does; the
  vehicle then goes silent, comes back on the same port with its clock from 0, its
  sequence numbers from 0 and its default streams.
* ``ibsmc-fly``'s side: a reset in flight (the mock's ``reboot`` fault) is told from the
  new boot's first samples, within one HEARTBEAT of the boot; the flight stops for good
  (exit 5, "vehicle rebooted (time_boot went from X s to Y s): not re-engaging") and
  never asks the rebooted vehicle for OFFBOARD or arming, nor sends it a setpoint. Also
  when the silence was long enough to be called stale telemetry first, and when the
  reboot comes during the pre-flight handshake.

Real processes, loopback UDP; what is measured is vehicle time (the mock's clock, read on
its control channel). Mock instance 39.
"""

from __future__ import annotations

import re
import time
from pathlib import Path
from typing import Any

import pytest
from _mockproc import Client
from _reactions import observe
from _relrig import LOCAL, RelMock, fly_hover, rel_mock
from flight_rig import finish, summary

pytestmark = pytest.mark.e2e

INSTANCE = 39
CMD_REBOOT, CMD_ARM, CMD_SET_MODE, CMD_INTERVAL = 246, 400, 176, 511
OFFBOARD_MAIN = 6
REBOOTED = re.compile(r"vehicle rebooted \(time_boot went from ([0-9.]+) s to ([0-9.]+) s\)")


def _wait_exit(fly: Any, mock: RelMock, timeout_s: float = 90.0) -> dict[str, Any]:
    """Wait for ``ibsmc-fly`` to exit; the mock's status right after (its clock then)."""
    end = time.monotonic() + timeout_s
    while fly.poll() is None:
        if time.monotonic() > end:
            raise AssertionError("ibsmc-fly did not exit")
        time.sleep(0.003)
    return mock.ctl.status()


def _never_re_engaged(end: dict[str, Any], t_boot: float, *, hold_allowed: bool,
                      fly_sysid: int) -> None:
    """Nothing after the boot asked for OFFBOARD or arming, and no setpoint arrived
    (``fly_sysid``: ibsmc-fly's system id, the vehicle's own as its onboard controller)."""
    asked = [c for c in end["commands_since_boot"] if c["src"] == fly_sysid]
    offboard = [c for c in asked if c["command"] == CMD_SET_MODE
                and c["params"][1] == OFFBOARD_MAIN]
    arm = [c for c in asked if c["command"] == CMD_ARM and c["params"][0] == 1]
    assert not offboard and not arm, asked
    if not hold_allowed:
        assert not asked, asked
    assert "OFFBOARD" not in [e["mode"] for e in end["nav_events"] if e["t"] >= t_boot]
    assert not end["armed"]
    before = end["reboots"][0]["acted_at_boot"].get(str(fly_sysid), {})
    assert before.get("setpoint", 0) > 0                  # it did fly the old boot
    assert end["acted"].get(str(fly_sysid), {}).get("setpoint", 0) \
        == before.get("setpoint", 0)
    assert end["offboard_setpoint_t"] < t_boot       # the new boot never had a setpoint


# ---------------------------------------------------------------- the mock's command


def test_reboot_command_refused_while_armed_accepted_on_the_ground(tmp_path: Path) -> None:
    with rel_mock(tmp_path, INSTANCE, 10.0) as mock:
        c = Client(f"udpin:{LOCAL}:{mock.client_port}", mock.sysid)
        try:
            c.wait_type("HOME_POSITION", timeout_s=30)      # origin set: Hold can arm
            assert c.command(CMD_REBOOT, 0) == 0            # 0: nothing for the autopilot
            assert c.command(CMD_REBOOT, 2) == 2            # shutdown: DENIED (SITL)
            assert c.command(CMD_REBOOT, 3) == 2            # bootloader: DENIED
            assert c.command(CMD_ARM, 1) == 0
            assert c.command(CMD_REBOOT, 1) == 2            # armed: DENIED, as PX4
            st = mock.ctl.status()
            assert st["armed"] and st["boots"] == 1 and st["reboots"] == []
            assert c.command(CMD_ARM, 0) == 0
            assert c.command(CMD_INTERVAL, 30, -1) == 0     # ATTITUDE off (not a default)
            c.wait_sim(1.0)
            c.drain()
            t_old = c.time_boot_ms
            seen: list[tuple[float, Any]] = []
            assert c.command(CMD_REBOOT, 1) == 0            # on the ground: ACCEPTED
            end = time.monotonic() + 20.0
            while time.monotonic() < end:
                m = c.recv(0.05)
                if m is None or m.get_srcSystem() != mock.sysid or m.get_srcComponent() != 1:
                    continue
                seen.append((time.monotonic(), m))
                tb = getattr(m, "time_boot_ms", None)
                if tb is not None and tb < t_old - 1000 and m.get_type() == "ATTITUDE":
                    break
            else:
                raise AssertionError("no ATTITUDE from a new boot")
            st = mock.ctl.status()
        finally:
            c.close()
    # the vehicle went quiet (2 s of vehicle time, 0.2 s wall at 10x) and came back
    gaps = [i for i in range(1, len(seen)) if seen[i][0] - seen[i - 1][0] > 0.1]
    assert gaps, "no silence between the boots"
    first = seen[gaps[-1]][1]
    assert first.get_type() == "HEARTBEAT" and first.get_seq() == 0     # seq restarts
    assert first.custom_mode == 50593792 and not first.base_mode & 128   # Hold, disarmed
    new = [m for _, m in seen[gaps[-1]:] if getattr(m, "time_boot_ms", None) is not None]
    assert new and new[0].time_boot_ms < 200                  # the clock restarted at 0
    assert all(m.time_boot_ms < t_old - 1000 for m in new)
    assert not any(m.get_type() == "ATTITUDE" for _, m in seen[:gaps[-1]])  # it was off
    assert new[-1].get_type() == "ATTITUDE"                   # default streams again
    (rb,) = st["reboots"]
    assert rb["cause"] == "command" and rb["armed"] is False
    assert rb["t_down"] - rb["t_request"] == pytest.approx(0.4, abs=0.06)
    assert rb["t_boot"] - rb["t_down"] == pytest.approx(2.0, abs=0.06)
    assert st["boots"] == 2 and st["boot_t"] == rb["t_boot"] and st["powered"]
    assert st["mode"] == "AUTO.LOITER" and not st["armed"]
    assert st["time_boot_s"] == pytest.approx(st["t"] - rb["t_boot"])
    # the old clock ended where the reset happened
    assert t_old / 1000.0 <= rb["t_down"] + 0.05


# ------------------------------------------------------------------- ibsmc-fly's side


@pytest.mark.parametrize(("speed", "fault", "stale_first"), [
    (6.0, "t=arm+6:reboot", False),         # back within the telemetry timeout (wall)
    (2.0, "t=arm+5:reboot=4s", True),       # 2 s wall of silence: stale, Hold retried
], ids=["direct", "after-stale"])
def test_reboot_in_flight_stops_within_a_heartbeat_and_never_re_engages(
        tmp_path: Path, speed: float, fault: str, stale_first: bool) -> None:
    # free-running: the stale case is a silence of the wall clock (in lockstep the flight's
    # clock is the vehicle's, which a powered-off autopilot does not advance)
    with rel_mock(tmp_path, INSTANCE, speed, "--fault", fault, lockstep=False) as mock:
        fly = fly_hover(tmp_path, mock.client_port, hold_s=20.0, height_m=3.0)
        at_exit = _wait_exit(fly, mock)
        rc, out, err = finish(fly, 30)
        end = mock.ctl.wait(lambda s: s["t"] >= at_exit["t"] + 3.0, timeout_s=30,
                            what="3 s after ibsmc-fly stopped")
    assert rc == 5, err[-3000:]
    assert "Traceback" not in err
    (rb,) = end["reboots"]
    assert rb["cause"] == "fault" and rb["armed"] is True       # reset in flight
    t_boot = rb["t_boot"]
    found = REBOOTED.findall(err)
    assert found and "not re-engaging" in err.strip().splitlines()[-1], err[-2000:]
    from_s, to_s = (float(x) for x in found[-1])
    # the old boot's last sample came just before the reset; the first one of the new
    # boot is the one it sends at boot
    assert rb["t_down"] - 0.5 <= from_s <= rb["t_down"] + 0.05
    assert to_s < 0.1
    delay = at_exit["t"] - t_boot        # vehicle time from the boot to ibsmc-fly's exit
    print(f"reboot at {speed:g}x, down {t_boot - rb['t_down']:.1f} s: told at time_boot "
          f"{to_s:.3f} s; ibsmc-fly exited {delay:.3f} s (vehicle) after the boot; "
          "ibsmc-fly's last lines:\n  " + "\n  ".join(err.strip().splitlines()[-4:]))
    # one HEARTBEAT of vehicle time, plus 0.25 s of wall time for the process to exit
    assert 0.0 <= delay <= 1.0 + 0.25 * speed
    assert ("telemetry stale" in err) == stale_first
    _never_re_engaged(end, t_boot, hold_allowed=stale_first, fly_sysid=mock.sysid)
    assert end["truth"]["p"][2] == pytest.approx(0.0, abs=0.1)   # it fell; on the ground
    res = summary(tmp_path)
    assert res["exit_code"] == 5 and res["link"]["telemetry_reboots"] == 1
    assert res["link"]["telemetry_stale_dropped"] >= 3
    observe("reboot", f"{speed:g}x: told at time_boot {to_s:.3f} s of the new boot; exit "
                      f"{rc} {delay:.2f} s (vehicle) after the boot; nothing sent to the "
                      "new boot")


def test_reboot_during_the_pre_flight_handshake_stops(tmp_path: Path) -> None:
    """Streaming its pre-flight setpoints, waiting for ``--start-at``: the vehicle reboots.
    The handshake (stream rates, parameters, origin, plan) is stale: ibsmc-fly stops and
    says so rather than carry on; it never asks for OFFBOARD or arming."""
    with rel_mock(tmp_path, INSTANCE, 6.0, lockstep=False) as mock:   # a wall-clock fault
        fly = fly_hover(tmp_path, mock.client_port, "--start-at", "80", hold_s=5.0)
        mock.ctl.wait(lambda s: s["acted"].get(str(mock.sysid), {}).get("setpoint", 0) > 20,
                      timeout_s=60, what="the pre-flight setpoint stream")
        mock.ctl.fault("reboot=1s")
        at_exit = _wait_exit(fly, mock)
        rc, out, err = finish(fly, 30)
        end = mock.ctl.wait(lambda s: s["t"] >= at_exit["t"] + 2.0, timeout_s=30,
                            what="2 s after ibsmc-fly stopped")
    assert rc == 5, err[-3000:]
    assert "Traceback" not in err
    last = err.strip().splitlines()[-1]
    assert REBOOTED.search(last) and "during the pre-flight handshake" in last, last
    (rb,) = end["reboots"]
    assert rb["armed"] is False
    assert at_exit["t"] - rb["t_boot"] <= 1.0 + 0.25 * 6.0
    _never_re_engaged(end, rb["t_boot"], hold_allowed=False, fly_sysid=mock.sysid)
    assert "OFFBOARD" not in [e["mode"] for e in end["nav_events"]]
