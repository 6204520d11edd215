"""The mock's own PX4 table (sitl_mock/px4_defs.py) against PX4's numbers, and against the
client's table: two copies written from PX4's source must agree (issue 25)."""

from __future__ import annotations

import math

import pytest

from ibsmc_offboard.mavlink import px4 as client
from sitl_mock import px4_defs as mock

#: HEARTBEAT custom_mode values as a PX4 v1.14-v1.16 vehicle reports them (main << 16 |
#: sub << 24 from px4_custom_mode.h), written out as numbers
PX4_CUSTOM_MODES = {
    "MANUAL": 65536, "ALTCTL": 131072, "POSCTL": 196608, "AUTO_READY": 17039360,
    "AUTO_TAKEOFF": 33816576, "AUTO_LOITER": 50593792, "AUTO_MISSION": 67371008,
    "AUTO_RTL": 84148224, "AUTO_LAND": 100925440, "AUTO_FOLLOW_TARGET": 134479872,
    "AUTO_PRECLAND": 151257088, "ACRO": 327680, "OFFBOARD": 393216, "STABILIZED": 458752,
    "TERMINATION": 655360,
}


@pytest.mark.parametrize("name", sorted(PX4_CUSTOM_MODES))
def test_custom_mode_numbers_are_px4s(name: str) -> None:
    mode = mock.PX4Mode[name]
    assert int(mode) == PX4_CUSTOM_MODES[name]
    assert mock.decode_custom_mode(int(mode) | 0x1234) is mode    # reserved bytes ignored


def test_the_mock_and_the_client_tables_agree() -> None:
    assert {m.name: int(m) for m in mock.PX4Mode} == {m.name: int(m) for m in client.PX4Mode}
    for m in client.PX4Mode:
        mine = mock.PX4Mode(int(m))
        assert (mine.px4_name, mine.main, mine.sub) == (m.px4_name, m.main, m.sub)
        for armed in (False, True):
            for rate in (False, True):
                assert mock.reported_base_mode(mine, armed, offboard_body_rate=rate) == \
                    client.reported_base_mode(m, armed, offboard_body_rate=rate)


def test_base_mode_as_heartbeat_hpp_sends_it() -> None:
    assert mock.reported_base_mode(mock.PX4Mode.POSCTL, False) == 81
    assert mock.reported_base_mode(mock.PX4Mode.AUTO_LOITER, False) == 29
    assert mock.reported_base_mode(mock.PX4Mode.OFFBOARD, True) == 17 + 128
    assert mock.reported_base_mode(mock.PX4Mode.OFFBOARD, False, offboard_body_rate=True) == 1


def test_do_set_mode_reading() -> None:
    assert mock.mode_from_do_set_mode(1, 6, 0) is mock.PX4Mode.OFFBOARD
    assert mock.mode_from_do_set_mode(1, 4, 0) is mock.PX4Mode.AUTO_MISSION
    assert mock.mode_from_do_set_mode(1, 6, 3) is mock.PX4Mode.OFFBOARD      # sub ignored
    assert mock.mode_from_do_set_mode(0, 6, 0) is None                     # no custom bit
    assert mock.mode_from_do_set_mode(1, 4, 7) is None                     # reserved sub
    assert mock.mode_from_do_set_mode(1, math.nan, 0) is None
    for p1 in (0, 1):
        for main in range(12):
            for sub in range(12):
                assert mock.mode_from_do_set_mode(p1, main, sub) == \
                    client.mode_from_do_set_mode(p1, main, sub)


@pytest.mark.parametrize("value", [0, 1, 2, 255, -1, 100000, 2**31 - 1])
def test_int32_params_byte_wise(value: int) -> None:
    wire = mock.param_to_wire(value, mock.MAV_PARAM_TYPE_INT32)
    assert mock.param_from_wire(wire, mock.MAV_PARAM_TYPE_INT32) == value
    assert mock.param_to_wire(0.25, mock.MAV_PARAM_TYPE_REAL32) == 0.25


def test_mode_names() -> None:
    assert mock.mode_from_name("hold") is mock.PX4Mode.AUTO_LOITER
    assert mock.mode_from_name("AUTO.RTL") is mock.PX4Mode.AUTO_RTL
    assert mock.PX4Mode.POSCTL_SLOW.px4_name == "POSCTL.SLOW"
    with pytest.raises(ValueError, match="unknown PX4 mode"):
        mock.mode_from_name("warp")
