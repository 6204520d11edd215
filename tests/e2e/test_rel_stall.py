"""A stalled client (docs/reliability.md C6): ``ibsmc-fly`` frozen in mid-flight, then woken.

``ibsmc-fly`` computes and talks from one asyncio loop, so a hung compute stage is a hung
process: nothing of it keeps talking (no "zombie heartbeat" keeps PX4 in OFFBOARD while
the setpoints are stale). The freeze is a real one, SIGSTOP on the real process; the mock
(instance 38) judges the outcome in vehicle time over its control channel.
"""

from __future__ import annotations

import os
import signal
import time
from pathlib import Path

import pytest
from _reactions import observe
from _relrig import fly_hover, rel_mock
from flight_rig import finish

pytestmark = pytest.mark.e2e

SPEED = 6.0
COM_OF_LOSS_T = 1.0      # s, PX4's default (commander_params.yaml); the mock's too


def test_a_frozen_client_leaves_it_to_px4_and_flies_on_nothing_when_it_wakes(
        tmp_path: Path) -> None:
    """PX4 leaves OFFBOARD COM_OF_LOSS_T after the last setpoint (+ at most 0.1 s); woken
    to seconds of queued telemetry, ibsmc-fly flies on none of it: no setpoint reaches
    the vehicle, OFFBOARD is never asked for again, and it ends as a failsafe."""
    with rel_mock(tmp_path, 38, SPEED) as mock:
        fly = fly_hover(tmp_path, mock.client_port, hold_s=20.0)
        woken = False
        try:
            st = mock.ctl.wait(lambda s: s["mode"] == "OFFBOARD" and s["armed"]
                               and not s["landed"], timeout_s=60, what="an OFFBOARD hover")
            t_air = st["t"]
            mock.ctl.wait(lambda s: s["t"] >= t_air + 3.0, what="3 s of hover")
            os.kill(fly.pid, signal.SIGSTOP)
            t_freeze = mock.ctl.status()["t"]
            st = mock.ctl.wait(lambda s: any(e["failsafe"] for e in s["nav_events"]),
                               timeout_s=30, what="PX4's offboard-loss failsafe")
            # frozen a while longer: its socket fills with telemetry it has not read
            time.sleep(1.5)
            os.kill(fly.pid, signal.SIGCONT)
            woken = True
            rc, out, err = finish(fly, 90)
        finally:
            if not woken:
                os.kill(fly.pid, signal.SIGCONT)
        fs = next(e for e in st["nav_events"] if e["failsafe"])
        end = mock.ctl.wait(lambda s: s["t"] >= fs["t"] + 5.0, timeout_s=30,
                            what="5 s after the failsafe")
    reaction = fs["t"] - fs["last_setpoint_t"]
    print(f"frozen at t={t_freeze:.2f} s; last setpoint {fs['last_setpoint_t']:.2f} s; "
          f"PX4 failsafe {reaction:.3f} s later -> {fs['mode']}; ibsmc-fly exit {rc}: "
          f"{err.strip().splitlines()[-1] if err.strip() else ''}")
    assert fs["last_setpoint_t"] <= t_freeze + 0.1       # the stream stopped at the freeze
    assert COM_OF_LOSS_T <= reaction <= COM_OF_LOSS_T + 0.1 + 1e-6
    assert rc in (3, 5), err[-2000:]
    assert "Traceback" not in err
    after = [e["mode"] for e in end["nav_events"] if e["t"] >= fs["t"]]
    assert "OFFBOARD" not in after, after
    # and PX4's choice stands: ibsmc-fly woke to it and commanded nothing over it
    assert set(after) == {fs["mode"]}, after
    assert "Hold not commanded" in err
    # nothing computed from the stale backlog ever reached the vehicle
    assert end["offboard_setpoint_t"] <= fs["t"], (end["offboard_setpoint_t"], fs["t"])
    assert end["armed"] and not end["landed"]          # still flying, on PX4's own
    observe("frozen", f"last setpoint at the freeze; PX4 failsafe {reaction:.2f} s later -> "
                      f"{fs['mode']}, kept; no setpoint after it; ibsmc-fly exit {rc}")
