"""Whose heartbeat is the vehicle's (docs/reliability.md F2): spoofed HEARTBEATs from another
system heard first, from another component of the vehicle's system, and from the
vehicle's own ids claiming to be a GCS or another autopilot. ``ibsmc-fly`` pins one
(system, component 1) PX4 autopilot (``--system-id`` names it) and reads the mode and
arming from that autopilot's heartbeats alone. Spoofs that share the vehicle's address
(injected by a proxy in front of ibsmc-fly, as a rogue node on a radio would be heard)
get past the UDP peer lock, so these tests are of the id rules themselves. Forged
heartbeats from the pinned ids and the autopilot's own type are caught only by signing
(tests/integration/test_rel_signing.py). Mock instance 38.
"""

from __future__ import annotations

import threading
import time
from pathlib import Path

import pytest
from _reactions import observe
from _relrig import FuzzProxy, fly_hover, free_udp_port, rel_mock
from flight_rig import finish, summary

from ibsmc_offboard.mavlink.codec import MavCodec
from ibsmc_offboard.mavlink.px4 import MAV_AUTOPILOT_PX4, MAV_TYPE_GCS, MAV_TYPE_QUADROTOR, PX4Mode
from ibsmc_offboard.vehicle import Telemetry, VehicleState

MAV_AUTOPILOT_ARDUPILOTMEGA = 3
CUSTOM, ARMED = 1, 128                  # MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, _SAFETY_ARMED
STANDBY = 3                             # MAV_STATE_STANDBY
SPEED = 6.0


def _hb(sysid: int, compid: int, mav_type: int, autopilot: int, mode: PX4Mode,
        armed: bool = False) -> bytes:
    c = MavCodec(sysid, compid)
    return c.encode(c.mav.heartbeat_encode(mav_type, autopilot,
                                           CUSTOM | (ARMED if armed else 0), int(mode),
                                           STANDBY))


def _feed(s: VehicleState, frame: bytes, t: float) -> Telemetry | None:
    return s.update(MavCodec(255, 190).decode(frame)[0], t)


def test_the_pin_and_the_mode_come_from_the_named_autopilot_only() -> None:
    s = VehicleState(system_id=1)
    # another system's PX4 autopilot heard first: not pinned with --system-id 1
    assert _feed(s, _hb(77, 1, MAV_TYPE_QUADROTOR, MAV_AUTOPILOT_PX4, PX4Mode.POSCTL), 0.0) \
        is None
    assert not s.pinned
    # the vehicle's other components and a GCS with its ids do not pin either
    assert _feed(s, _hb(1, 191, MAV_TYPE_QUADROTOR, MAV_AUTOPILOT_PX4, PX4Mode.POSCTL),
                 0.1) is None
    assert _feed(s, _hb(1, 1, MAV_TYPE_GCS, MAV_AUTOPILOT_PX4, PX4Mode.POSCTL), 0.2) is None
    assert not s.pinned
    assert _feed(s, _hb(1, 1, MAV_TYPE_QUADROTOR, MAV_AUTOPILOT_PX4, PX4Mode.OFFBOARD,
                        armed=True), 0.3) is s.heartbeat is not None
    assert (s.system_id, s.component_id) == (1, 1)
    # pinned: none of the spoofs changes the mode or the arming the flight reads
    for frame in (_hb(77, 1, MAV_TYPE_QUADROTOR, MAV_AUTOPILOT_PX4, PX4Mode.POSCTL),
                  _hb(1, 191, MAV_TYPE_QUADROTOR, MAV_AUTOPILOT_PX4, PX4Mode.POSCTL),
                  _hb(1, 1, MAV_TYPE_GCS, MAV_AUTOPILOT_PX4, PX4Mode.POSCTL),
                  _hb(1, 1, MAV_TYPE_QUADROTOR, MAV_AUTOPILOT_ARDUPILOTMEGA,
                      PX4Mode.POSCTL)):
        assert _feed(s, frame, 0.4) is None
    assert s.heartbeat is not None and s.heartbeat.custom_mode == PX4Mode.OFFBOARD
    assert s.heartbeat.base_mode & ARMED
    assert s.stats.foreign == 2 + 3 and s.stats.ignored == 2
    # without --system-id the first PX4 autopilot heard is the one (mavutil's rule)
    free = VehicleState()
    _feed(free, _hb(77, 1, MAV_TYPE_QUADROTOR, MAV_AUTOPILOT_PX4, PX4Mode.POSCTL), 0.0)
    assert free.system_id == 77


@pytest.mark.e2e
def test_spoofed_heartbeats_take_neither_the_pin_nor_the_flight(tmp_path: Path) -> None:
    """Heartbeats of a system 77 autopilot from before ibsmc-fly starts, and during the
    flight the vehicle's other component, a GCS and an ArduPilot with the vehicle's ids,
    all claiming POSCTL: ibsmc-fly flies the mock's system and lands normally."""
    with rel_mock(tmp_path, 38, SPEED, "--seed", "4") as mock:
        sysid = mock.sysid
        assert sysid != 77
        spoofs = [_hb(77, 1, MAV_TYPE_QUADROTOR, MAV_AUTOPILOT_PX4, PX4Mode.POSCTL, True),
                  _hb(sysid, 191, MAV_TYPE_QUADROTOR, MAV_AUTOPILOT_PX4, PX4Mode.POSCTL),
                  _hb(sysid, 1, MAV_TYPE_GCS, MAV_AUTOPILOT_PX4, PX4Mode.POSCTL),
                  _hb(sysid, 1, MAV_TYPE_QUADROTOR, MAV_AUTOPILOT_ARDUPILOTMEGA,
                      PX4Mode.POSCTL)]
        fport = free_udp_port()
        stop = threading.Event()
        sent = [0]
        with FuzzProxy(mock.client_port, fport) as px:

            def spoof() -> None:
                # system 77 every 5 ms from the start (heard long before the vehicle's
                # own heartbeat), the other three every 50 ms
                i = 0
                while not stop.is_set():
                    px.inject(spoofs if i % 10 == 0 else spoofs[:1])
                    sent[0] += 4 if i % 10 == 0 else 1
                    i += 1
                    time.sleep(0.005)

            th = threading.Thread(target=spoof, daemon=True)
            th.start()
            try:
                time.sleep(0.2)
                fly = fly_hover(tmp_path, fport, "--system-id", str(sysid), hold_s=10.0)
                rc, out, err = finish(fly, 90)
            finally:
                stop.set()
                th.join(2.0)
        st = mock.ctl.status()
    assert rc == 0, err[-3000:]
    assert "left OFFBOARD" not in err and "Traceback" not in err
    res = summary(tmp_path)
    assert res["vehicle"] == f"{sysid}/1"
    assert px.injected >= 1000
    assert res["link"]["telemetry_foreign"] >= 0.5 * px.injected
    assert not any(e["failsafe"] for e in st["nav_events"])
    observe("spoof", f"{px.injected} spoofs injected: pinned {res['vehicle']}, landed "
                     f"(exit {rc}); {res['link']['telemetry_foreign']} foreign frames "
                     "ignored")
