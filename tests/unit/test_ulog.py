"""ULog out (``ibsmc_offboard.ulogwrite``), no flights: the files written are read back
with pyulog (a dependency of the project)."""

from __future__ import annotations

import io
from pathlib import Path

import pytest
from pyulog import ULog

from ibsmc_offboard.flight.controllers import CONTROLLERS, ControllerKind
from ibsmc_offboard.ulogwrite import NAV_STATE, write_flight_ulog


def _read(data: bytes, tmp_path: Path, name: str = "x.ulg") -> ULog:
    (tmp_path / name).write_bytes(data)
    return ULog(str(tmp_path / name))


def _flight(controller: str) -> bytes:
    rows = [{"time_boot_ms": 1000 + 20 * k, "phase": ph, "controller": controller,
             "north_m": 0.1 * k, "east_m": 0.0, "down_m": -1.0}
            for k, ph in enumerate(["preflight", "takeoff", "track", "track", "failsafe"])]
    out = io.BytesIO()
    assert write_flight_ulog(out, rows, {"controller": controller}) == 5
    return out.getvalue()


def test_the_logged_mode_is_the_one_the_controller_registry_implies(
        tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    """A flight flown by a controller that lets PX4 fly the mission (the registry's
    ``runs_mission``) is logged in AUTO.MISSION, any other in OFFBOARD; preflight and a
    failsafe the same for both. A law registered later counts as the shipped ones."""
    monkeypatch.setitem(CONTROLLERS, "test-mission",
                        ControllerKind("test-mission", "test", runs_mission=True))
    for controller, flying in (("ibsmc", "OFFBOARD"), ("px4", "OFFBOARD"),
                               ("px4-mission", "AUTO.MISSION"),
                               ("test-mission", "AUTO.MISSION"), ("unknown", "OFFBOARD")):
        ulog = _read(_flight(controller), tmp_path)
        st = next(d for d in ulog.data_list if d.name == "vehicle_status")
        # one status a phase: preflight, takeoff, track, failsafe
        assert list(st.data["nav_state"]) == [NAV_STATE["AUTO.LOITER"], NAV_STATE[flying],
                                              NAV_STATE[flying], NAV_STATE["AUTO.LOITER"]], \
            controller
        assert list(st.data["failsafe"]) == [0, 0, 0, 1]
        assert list(st.data["arming_state"]) == [1, 2, 2, 2]
